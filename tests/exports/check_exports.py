"""Reads every export xrcal wrote below DIR with the program a user would read it with and checks
its numbers against DIR/<case>/expected.json (written by server/tests/exports.rs).

Prints one "ok <case> <file>" per file read right; exits 1 at the first file read wrong.
"""

import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml
from urdf_parser_py.urdf import URDF

POSE_TOLERANCE = 1e-7  # matrix entries, metres and unitless
PIXEL_TOLERANCE = 1e-4  # pixels


def rpy_matrix(roll, pitch, yaw):
    """URDF's and ROS's fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def quaternion_matrix(x, y, z, w):
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def homogeneous(rotation, translation):
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = translation
    return m


def close(what, got, want, tolerance):
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    if got.shape != want.shape or not np.allclose(got, want, atol=tolerance, rtol=0):
        worst = np.max(np.abs(got - want)) if got.shape == want.shape else "shape"
        raise AssertionError(f"{what}: got\n{got}\nwant\n{want}\n(worst {worst})")


def project(points, camera_from_lidar, k, d, fisheye):
    """The points through the pose and the lens, as OpenCV projects them."""
    camera_from_lidar = np.asarray(camera_from_lidar, dtype=float)
    rvec, _ = cv2.Rodrigues(np.ascontiguousarray(camera_from_lidar[:3, :3]))
    tvec = np.ascontiguousarray(camera_from_lidar[:3, 3]).reshape(3, 1)
    k, d = np.asarray(k, dtype=float), np.asarray(d, dtype=float)
    if fisheye:
        pixels, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), rvec, tvec, k, d)
    else:
        pixels, _ = cv2.projectPoints(points, rvec, tvec, k, d)
    return pixels.reshape(-1, 2)


def check_opencv(path, want):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    camera_from_lidar = fs.getNode("camera_from_lidar").mat()
    k = fs.getNode("camera_matrix").mat()
    d = fs.getNode("distortion_coefficients").mat()
    model = fs.getNode("distortion_model").string()
    width = int(fs.getNode("image_width").real())
    fs.release()
    close("camera_from_lidar", camera_from_lidar, want["camera_from_lidar"], POSE_TOLERANCE)
    close("camera_matrix", k, want["camera_matrix"], 1e-9)
    assert model == want["distortion_model"], model
    assert width > 0
    pixels = project(want["points"], camera_from_lidar, k, d, model == "equidistant")
    close("pixels", pixels, want["pixels"], PIXEL_TOLERANCE)


def read_transform_stamped(path):
    """The one transform of a /tf_static YAML: parent, child, parent_from_child."""
    doc = yaml.safe_load(path.read_text())
    (transform,) = doc["transforms"]
    t, q = transform["transform"]["translation"], transform["transform"]["rotation"]
    parent_from_child = homogeneous(quaternion_matrix(q["x"], q["y"], q["z"], q["w"]),
                                    [t["x"], t["y"], t["z"]])
    return transform["header"]["frame_id"], transform["child_frame_id"], parent_from_child


def check_tf_static(path, want):
    parent, child, lidar_from_camera = read_transform_stamped(path)
    assert (parent, child) == (want["lidar_frame"], want["camera_frame"]), (parent, child)
    close("lidar_from_camera", lidar_from_camera, np.linalg.inv(want["camera_from_lidar"]),
          POSE_TOLERANCE)


def check_tf_static_mount(path, want):
    parent, child, parent_from_lidar = read_transform_stamped(path)
    assert (parent, child) == (want["lidar_parent_frame"], want["lidar_frame"]), (parent, child)
    # The camera keeps its place in the parent frame; the lidar moves to the result.
    close("parent_from_lidar", parent_from_lidar,
          np.asarray(want["parent_from_camera"]) @ np.asarray(want["camera_from_lidar"]),
          POSE_TOLERANCE)


def check_urdf(path, want):
    robot = URDF.from_xml_string(path.read_bytes())
    links = sorted(link.name for link in robot.links)
    assert links == sorted([want["lidar_frame"], want["camera_frame"]]), links
    (joint,) = robot.joints
    assert joint.type == "fixed" and joint.parent == want["lidar_frame"], joint
    assert joint.child == want["camera_frame"], joint
    lidar_from_camera = homogeneous(rpy_matrix(*joint.origin.rpy), joint.origin.xyz)
    close("lidar_from_camera", lidar_from_camera, np.linalg.inv(want["camera_from_lidar"]),
          POSE_TOLERANCE)


def check_kitti(path, want):
    lines = path.read_text().splitlines()
    # A devkit-style reader: `key: values` per line.
    calib = {}
    for line in lines:
        key, values = line.split(":", 1)
        calib[key] = np.array([float(v) for v in values.split()])
    assert list(calib) == ["P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"]
    # OpenPCDet's get_calib_from_file: by position, P2 third, R0 fifth, Tr_velo_to_cam sixth.
    p2 = np.array([float(v) for v in lines[2].split(" ")[1:]]).reshape(3, 4)
    r0 = np.array([float(v) for v in lines[4].split(" ")[1:]]).reshape(3, 3)
    velo_to_cam = np.array([float(v) for v in lines[5].split(" ")[1:]]).reshape(3, 4)
    close("P2", p2[:, :3], want["camera_matrix"], 1e-9)
    close("Tr_velo_to_cam", velo_to_cam, np.asarray(want["camera_from_lidar"])[:3], POSE_TOLERANCE)
    points = np.hstack([want["points"], np.ones((len(want["points"]), 1))])
    in_camera = (r0 @ velo_to_cam @ points.T)
    pixels = (p2[:, :3] @ in_camera).T
    pixels = pixels[:, :2] / pixels[:, 2:]
    if want["has_distortion"]:
        # Written with drop_distortion: the pixels are the pinhole's, not the lens's.
        pinhole = project(want["points"], np.asarray(want["camera_from_lidar"]),
                          want["camera_matrix"], np.zeros(5), False)
        close("pinhole pixels", pixels, pinhole, PIXEL_TOLERANCE)
    else:
        close("pixels", pixels, want["pixels"], PIXEL_TOLERANCE)


def check_autoware(path, want):
    doc = yaml.safe_load(path.read_text())
    ((parent, children),) = doc.items()
    assert parent == want["lidar_frame"], parent
    ((child, pose),) = children.items()
    assert child == "cam2_link", child
    lidar_from_link = homogeneous(rpy_matrix(pose["roll"], pose["pitch"], pose["yaw"]),
                                  [pose["x"], pose["y"], pose["z"]])
    # The optical frame hangs from the link turned by rpy (-pi/2, 0, -pi/2), as the comment says.
    link_from_optical = homogeneous(rpy_matrix(-math.pi / 2, 0, -math.pi / 2), [0, 0, 0])
    close("lidar_from_camera", lidar_from_link @ link_from_optical,
          np.linalg.inv(want["camera_from_lidar"]), POSE_TOLERANCE)


def check_dvlc(path, want):
    doc = json.loads(path.read_text())
    camera = doc["camera"]
    fx, fy, cx, cy = camera["intrinsics"]
    k = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    x, y, z, qx, qy, qz, qw = doc["results"]["T_lidar_camera"]
    lidar_from_camera = homogeneous(quaternion_matrix(qx, qy, qz, qw), [x, y, z])
    camera_from_lidar = np.linalg.inv(lidar_from_camera)
    close("camera_from_lidar", camera_from_lidar, want["camera_from_lidar"], POSE_TOLERANCE)
    assert camera["camera_model"] in ("plumb_bob", "fisheye"), camera
    pixels = project(want["points"], camera_from_lidar, k, camera["distortion_coeffs"],
                     camera["camera_model"] == "fisheye")
    close("pixels", pixels, want["pixels"], PIXEL_TOLERANCE)


CHECKS = {
    "-opencv.yaml": check_opencv,
    "-tf_static.yaml": check_tf_static,
    "-tf_static_mount.yaml": check_tf_static_mount,
    ".urdf": check_urdf,
    "-calib.txt": check_kitti,
    "-sensor_kit_calibration.yaml": check_autoware,
    "-calib.json": check_dvlc,
}


def main(root):
    for case in sorted(p for p in root.iterdir() if p.is_dir()):
        want = json.loads((case / "expected.json").read_text())
        want["points"] = np.asarray(want["points_in_lidar"], dtype=float)
        for path in sorted(case.iterdir()):
            if path.name == "expected.json":
                continue
            if path.suffix == ".json" and not path.name.endswith("-calib.json"):
                doc = json.loads(path.read_text())
                close("json camera_from_lidar", doc["camera_from_lidar"],
                      want["camera_from_lidar"], 0)
                print(f"ok {case.name} {path.name}")
                continue
            (check,) = [c for suffix, c in CHECKS.items() if path.name.endswith(suffix)]
            try:
                check(path, want)
            except Exception as e:  # the report names the file, then fails
                print(f"FAILED {case.name} {path.name}: {e}")
                return 1
            print(f"ok {case.name} {path.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
