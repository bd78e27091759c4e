//! Behaviour tests of the meshing on clouds from a tiny analytic ray caster: rays for ring
//! elevations × azimuth steps from the origin, intersected with planes, cylinders and boxes.

use super::*;
use glam::Vec3;

// ---------------------------------------------------------------------------------------------
// The ray caster.

#[derive(Debug, Clone, Copy)]
enum Shape {
    /// The plane `normal · p = offset`.
    Plane { normal: Vec3, offset: f32 },
    /// A vertical cylinder around `(x, y)`, between two heights.
    Cylinder {
        x: f32,
        y: f32,
        radius: f32,
        z_min: f32,
        z_max: f32,
    },
    /// An axis-aligned box.
    Cuboid { min: Vec3, max: Vec3 },
}

const GROUND_Z: f32 = -1.7;

fn ground() -> Shape {
    Shape::Plane {
        normal: Vec3::Z,
        offset: GROUND_Z,
    }
}

/// Distance along the unit ray `dir` from the origin to the shape, if it is hit.
fn hit(shape: &Shape, dir: Vec3) -> Option<f32> {
    match *shape {
        Shape::Plane { normal, offset } => {
            let denom = normal.dot(dir);
            let t = offset / denom;
            (denom.abs() > 1e-9 && t > 1e-6).then_some(t)
        }
        Shape::Cylinder {
            x,
            y,
            radius,
            z_min,
            z_max,
        } => {
            let a = dir.x * dir.x + dir.y * dir.y;
            if a < 1e-12 {
                return None;
            }
            let b = -2.0 * (dir.x * x + dir.y * y);
            let c = x * x + y * y - radius * radius;
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                return None;
            }
            let root = disc.sqrt();
            [(-b - root) / (2.0 * a), (-b + root) / (2.0 * a)]
                .into_iter()
                .find(|&t| t > 1e-6 && (z_min..=z_max).contains(&(t * dir.z)))
        }
        Shape::Cuboid { min, max } => {
            let (mut t_near, mut t_far) = (f32::NEG_INFINITY, f32::INFINITY);
            for k in 0..3 {
                if dir[k].abs() < 1e-12 {
                    if !(min[k]..=max[k]).contains(&0.0) {
                        return None;
                    }
                    continue;
                }
                let (t0, t1) = ((min[k]) / dir[k], (max[k]) / dir[k]);
                t_near = t_near.max(t0.min(t1));
                t_far = t_far.min(t0.max(t1));
            }
            (t_near <= t_far && t_near > 1e-6).then_some(t_near)
        }
    }
}

fn direction(azimuth_deg: f32, elevation_deg: f32) -> Vec3 {
    let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
}

fn cast(shapes: &[Shape], dir: Vec3) -> Option<f32> {
    shapes
        .iter()
        .filter_map(|s| hit(s, dir))
        .min_by(f32::total_cmp)
        .filter(|&t| t < 150.0)
}

/// A small deterministic generator (splitmix64) for noise and dropped returns.
struct Noise(u64);

impl Noise {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Roughly Gaussian (sum of uniforms), standard deviation `sigma`.
    fn gaussian(&mut self, sigma: f32) -> f32 {
        let s: f32 = (0..4).map(|_| self.uniform()).sum();
        (s - 2.0) * sigma * 3f32.sqrt()
    }
}

/// A simulated spinning lidar.
struct Lidar {
    /// Elevation of each ring, in the order the sensor lists its rings.
    elevations_deg: Vec<f32>,
    /// Azimuths of one ring's firings, in firing order.
    azimuths_deg: Vec<f32>,
    /// Standard deviation of the range noise.
    range_noise_m: f32,
    seed: u64,
}

/// A ring-major cloud (ring by ring, each ring in firing order) with its true ring per point.
/// `keep(ring, azimuth_deg, elevation_deg)` drops returns.
fn scan(
    lidar: &Lidar,
    shapes: &[Shape],
    keep: impl Fn(usize, f32, f32) -> bool,
) -> (PointCloud, Vec<u16>) {
    let mut noise = Noise(lidar.seed);
    let mut cloud = PointCloud {
        frame_id: "lidar".into(),
        intensities: Some(Vec::new()),
        ..Default::default()
    };
    let mut rings = Vec::new();
    for (ring, &el) in lidar.elevations_deg.iter().enumerate() {
        for &az in &lidar.azimuths_deg {
            if !keep(ring, az, el) {
                continue;
            }
            let dir = direction(az, el);
            let Some(t) = cast(shapes, dir) else {
                continue;
            };
            let p = dir * (t + noise.gaussian(lidar.range_noise_m));
            cloud.positions_m.push(p.to_array());
            if let Some(i) = &mut cloud.intensities {
                i.push((t * 10.0) % 100.0);
            }
            rings.push(ring as u16);
        }
    }
    cloud.rings = Some(rings.clone());
    (cloud, rings)
}

fn uniform_deg(from: f32, to: f32, count: usize) -> Vec<f32> {
    (0..count)
        .map(|k| from + (to - from) * k as f32 / (count - 1).max(1) as f32)
        .collect()
}

fn steps_deg(from: f32, step: f32, count: usize) -> Vec<f32> {
    (0..count).map(|k| from + step * k as f32).collect()
}

/// Nearest hit of the ray from the origin along `dir` with the mesh (Möller–Trumbore).
fn ray_mesh(mesh: &SurfaceMesh, dir: Vec3) -> Option<f32> {
    let mut best: Option<f32> = None;
    for tri in &mesh.triangles {
        let [a, b, c] = tri.map(|v| Vec3::from(mesh.vertices_m[v as usize]));
        let (e1, e2) = (b - a, c - a);
        let p = dir.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-12 {
            continue;
        }
        let inv = 1.0 / det;
        let s = -a;
        let u = s.dot(p) * inv;
        if !(0.0..=1.0).contains(&u) {
            continue;
        }
        let q = s.cross(e1);
        let v = dir.dot(q) * inv;
        if v < 0.0 || u + v > 1.0 {
            continue;
        }
        let t = e2.dot(q) * inv;
        if t > 0.0 && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    }
    best
}

fn vertex(mesh: &SurfaceMesh, v: u32) -> Vec3 {
    Vec3::from(mesh.vertices_m[v as usize])
}

fn azimuth_deg(p: Vec3) -> f32 {
    p.y.atan2(p.x).to_degrees()
}

/// Every triangle passes the grazing test and faces the sensor.
fn assert_triangles_pass_the_test(mesh: &SurfaceMesh, grazing_limit_rad: f32) {
    for tri in &mesh.triangles {
        let [a, b, c] = tri.map(|v| vertex(mesh, v).as_dvec3());
        let normal = (b - a).cross(c - a);
        let centroid = (a + b + c) / 3.0;
        let cos = normal.dot(centroid) / (normal.length() * centroid.length());
        assert!(
            cos < 0.0,
            "triangle {tri:?} faces away from the sensor: {a} {b} {c}"
        );
        let angle = cos.abs().min(1.0).acos();
        assert!(
            angle <= std::f64::consts::FRAC_PI_2 - f64::from(grazing_limit_rad) + 1e-4,
            "triangle {tri:?} is seen edge-on: {}° between normal and line of sight",
            angle.to_degrees()
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry tests.

/// 64 rings over ±15° (0.48° apart), 0.2° azimuth steps over ±40°: 1800 returns a turn, so the
/// default parameters give 360 sectors of 1°.
fn front_lidar(seed: u64) -> Lidar {
    Lidar {
        elevations_deg: uniform_deg(-15.0, 15.0, 64),
        azimuths_deg: steps_deg(-40.0 + 0.1, 0.2, 400),
        range_noise_m: 0.01,
        seed,
    }
}

const POLE_X: f32 = 5.0;
const POLE_RADIUS: f32 = 0.15;
const WALL_X: f32 = 15.0;

/// Ground, a wall 15 m ahead and a pole 5 m ahead at azimuth `pole_azimuth_deg`.
fn pole_scene(pole_azimuth_deg: f32) -> (Vec<Shape>, Vec3) {
    let pole = Vec3::new(POLE_X, POLE_X * pole_azimuth_deg.to_radians().tan(), 0.0);
    let shapes = vec![
        ground(),
        Shape::Plane {
            normal: Vec3::X,
            offset: WALL_X,
        },
        Shape::Cylinder {
            x: pole.x,
            y: pole.y,
            radius: POLE_RADIUS,
            z_min: GROUND_Z,
            z_max: 3.0,
        },
    ];
    (shapes, pole)
}

/// (triangles with a pole vertex and a wall vertex, triangles on the pole, largest range spread).
fn pole_wall_stats(mesh: &SurfaceMesh, pole: Vec3) -> (usize, usize, f32) {
    let is_on_pole = |p: Vec3| (p.x - pole.x).hypot(p.y - pole.y) < POLE_RADIUS + 0.05;
    let is_on_wall = |p: Vec3| p.x > WALL_X - 0.1;
    let (mut bridges, mut on_pole, mut spread) = (0, 0, 0f32);
    for tri in &mesh.triangles {
        let p = tri.map(|v| vertex(mesh, v));
        let poles = p.iter().filter(|&&q| is_on_pole(q)).count();
        let walls = p.iter().filter(|&&q| is_on_wall(q)).count();
        bridges += usize::from(poles > 0 && walls > 0);
        on_pole += usize::from(poles == 3);
        let ranges = p.map(Vec3::length);
        spread = spread.max(
            ranges.iter().copied().fold(0.0, f32::max)
                - ranges.iter().copied().fold(f32::MAX, f32::min),
        );
    }
    (bridges, on_pole, spread)
}

#[test]
fn pole_in_front_of_wall_is_not_bridged() {
    let params = MeshingParams::default();
    let without_test = MeshingParams {
        grazing_angle_limit_rad: 0.0,
        ..params.clone()
    };
    let mut control_bridges = 0;
    // The pole at five positions across one sector width, so its edges fall everywhere in a
    // sector, on its borders too.
    for k in 0..5 {
        let (shapes, pole) = pole_scene(0.2 * k as f32);
        let (cloud, _) = scan(&front_lidar(1), &shapes, |_, _, _| true);
        let (mesh, info) = build_mesh_with_info(&cloud, &params).unwrap();
        // 1800 returns a turn / 5 per sector, up to the coverage estimate's rounding.
        assert!((356..=364).contains(&info.azimuth_sectors), "{info:?}");
        assert!(!info.is_wrapping);
        assert_triangles_pass_the_test(&mesh, params.grazing_angle_limit_rad);
        let (bridges, on_pole, spread) = pole_wall_stats(&mesh, pole);
        assert_eq!(
            bridges, 0,
            "pole at step {k}: triangles join the pole (5 m) and the wall (15 m)"
        );
        // The ground meets the wall and the pole: ground triangles between neighbouring rings
        // span about 1.7 m of range near the wall; a bridge would span 10 m.
        assert!(
            spread < 3.0,
            "pole at step {k}: a triangle spans {spread} m of range"
        );
        // The pole (3.4° wide, all 64 rings) is meshed, not dropped: 63 row pairs × ≥ 4.
        assert!(
            on_pole >= 250,
            "pole at step {k}: only {on_pole} triangles on the pole"
        );
        assert!(
            mesh.triangles.len() > 8000,
            "{} triangles",
            mesh.triangles.len()
        );
        // Control: without the grazing-angle test the same scenes get bridges, so the
        // assertions above can fail.
        control_bridges += pole_wall_stats(&build_mesh(&cloud, &without_test).unwrap(), pole).0;
    }
    assert!(
        control_bridges > 20,
        "without the test only {control_bridges} bridges: the scene tests nothing"
    );
}

#[test]
fn sparse_region_stays_a_hole() {
    let shapes = [Shape::Plane {
        normal: Vec3::X,
        offset: 10.0,
    }];
    let is_in_window = |az: f32, el: f32| (5.0..=12.0).contains(&az) && (-3.0..=4.0).contains(&el);
    let (full, _) = scan(&front_lidar(2), &shapes, |_, _, _| true);
    let (holed, _) = scan(&front_lidar(2), &shapes, |_, az, el| !is_in_window(az, el));
    let params = MeshingParams::default();
    let full_mesh = build_mesh(&full, &params).unwrap();
    let holed_mesh = build_mesh(&holed, &params).unwrap();
    // Directions inside the window, one sector width (1°) and one ring spacing (0.48°) plus a
    // firing step in from its border.
    let mut directions = Vec::new();
    for az in uniform_deg(5.0 + 1.2, 12.0 - 1.2, 12) {
        for el in uniform_deg(-3.0 + 0.7, 4.0 - 0.7, 12) {
            directions.push(direction(az, el));
        }
    }
    let covered_full = directions
        .iter()
        .filter(|&&d| ray_mesh(&full_mesh, d).is_some())
        .count();
    assert!(
        covered_full >= directions.len() * 95 / 100,
        "control: full wall covers {covered_full}"
    );
    let covered_holed = directions
        .iter()
        .filter(|&&d| ray_mesh(&holed_mesh, d).is_some())
        .count();
    assert_eq!(
        covered_holed,
        0,
        "{covered_holed} of {} directions in the hole are covered",
        directions.len()
    );
    // Around the hole the wall is still there.
    assert!(ray_mesh(&holed_mesh, direction(3.0, 0.5)).is_some());
    assert!(ray_mesh(&holed_mesh, direction(8.5, 6.0)).is_some());
}

#[test]
fn flat_wall_gives_about_one_vertex_per_sector() {
    let shapes = [Shape::Plane {
        normal: Vec3::X,
        offset: 10.0,
    }];
    let (cloud, _) = scan(&front_lidar(3), &shapes, |_, _, _| true);
    let params = MeshingParams {
        azimuth_sectors: Some(450),
        ..MeshingParams::default()
    };
    let (mesh, info) = build_mesh_with_info(&cloud, &params).unwrap();
    // 80° of azimuth in 0.8° sectors: 100 columns (101 when the grid is not aligned) × 64 rows.
    let occupied_sectors = 64.0 * 100.0;
    let ratio = mesh.vertices_m.len() as f32 / occupied_sectors;
    assert!(
        (0.85..=1.15).contains(&ratio),
        "{} vertices for ~{occupied_sectors} sectors ({info:?})",
        mesh.vertices_m.len()
    );
    // And two triangles per block.
    let blocks = 63.0 * 99.0;
    let per_block = mesh.triangles.len() as f32 / blocks;
    assert!(
        (1.85..=2.15).contains(&per_block),
        "{per_block} triangles per block"
    );
    assert_triangles_pass_the_test(&mesh, params.grazing_angle_limit_rad);
}

#[test]
fn box_silhouette_keeps_its_edge() {
    // Full turn, 0.2° steps offset by 0.1°, 450 sectors of 0.8° starting at −180°. The box's
    // right edge (seen from the lidar) is put in the middle of a sector (a vertex at the mean of
    // the box's points there would be 0.2° off) and on a sector border (the box's first sector is
    // then all box: its mean would be 0.4° off). The outermost point is 0.1° off in both cases.
    for (edge_deg, case) in [
        (-180.0 + 216.5 * 0.8, "mid-sector"),
        (-180.0 + 216.0 * 0.8, "on a sector border"),
    ] {
        check_box_edge(edge_deg, case);
    }
}

fn check_box_edge(edge_deg: f32, case: &str) {
    let box_x = 8.0;
    let edge_y = box_x * edge_deg.to_radians().tan();
    let shapes = [
        Shape::Cylinder {
            x: 0.0,
            y: 0.0,
            radius: 20.0,
            z_min: -100.0,
            z_max: 100.0,
        },
        Shape::Cuboid {
            min: Vec3::new(box_x, edge_y, GROUND_Z),
            max: Vec3::new(10.0, 2.0, 1.0),
        },
    ];
    let lidar = Lidar {
        elevations_deg: uniform_deg(-15.0, 15.0, 64),
        azimuths_deg: steps_deg(-180.0 + 0.1, 0.2, 1800),
        range_noise_m: 0.01,
        seed: 4,
    };
    let (cloud, _) = scan(&lidar, &shapes, |_, _, _| true);
    let params = MeshingParams {
        azimuth_sectors: Some(450),
        ..MeshingParams::default()
    };
    let (mesh, info) = build_mesh_with_info(&cloud, &params).unwrap();
    assert!(info.is_wrapping);
    let sector_deg = 360.0 / 450.0;

    // Rows that see the box's front face: elevations between ground and top, seen at 8 m.
    let box_rows: Vec<f32> = lidar
        .elevations_deg
        .iter()
        .copied()
        .filter(|&el| {
            let z = box_x * el.to_radians().tan();
            z > GROUND_Z + 0.1 && z < 1.0 - 0.1
        })
        .collect();
    assert!(box_rows.len() > 30);
    let is_on_front = |p: Vec3| (p.x - box_x).abs() < 0.05;
    for &el in &box_rows {
        let extreme = mesh
            .vertices_m
            .iter()
            .map(|&p| Vec3::from(p))
            .filter(|&p| {
                is_on_front(p) && (p.z.atan2(p.x.hypot(p.y)).to_degrees() - el).abs() < 0.1
            })
            .map(azimuth_deg)
            .fold(f32::MAX, f32::min);
        let error = extreme - edge_deg;
        assert!(
            error.abs() <= sector_deg,
            "{case}, row {el}°: box ends at {extreme}°, edge at {edge_deg}°"
        );
        assert!(
            (-0.01..=0.15).contains(&error),
            "{case}, row {el}°: outermost box vertex {error}° from the edge"
        );
    }
    // The surface reaches the edge from both sides: a quarter degree inside the box hits the box,
    // a quarter degree outside hits the wall behind, between any two box rows.
    for pair in box_rows.windows(2) {
        let el = 0.5 * (pair[0] + pair[1]);
        let inside = ray_mesh(&mesh, direction(edge_deg + 0.25, el));
        let outside = ray_mesh(&mesh, direction(edge_deg - 0.25, el));
        let box_range = box_x / (el.to_radians().cos() * (edge_deg + 0.25).to_radians().cos());
        assert!(
            inside.is_some_and(|t| (t - box_range).abs() < 0.1),
            "{case}, {el}°: inside the edge: {inside:?}"
        );
        let wall_range = 20.0 / el.to_radians().cos();
        assert!(
            outside.is_some_and(|t| (t - wall_range).abs() < 0.3),
            "{case}, {el}°: outside: {outside:?}"
        );
    }
    assert_triangles_pass_the_test(&mesh, params.grazing_angle_limit_rad);
}

/// A VLS-128-like street corner: 128 rings over −25°..+15°, 1800 firings a turn.
fn vls128_street() -> (PointCloud, Vec<u16>) {
    let lidar = Lidar {
        elevations_deg: uniform_deg(-25.0, 15.0, 128),
        azimuths_deg: steps_deg(-180.0 + 0.1, 0.2, 1800),
        range_noise_m: 0.02,
        seed: 5,
    };
    let mut shapes = vec![
        ground(),
        Shape::Cylinder {
            x: 0.0,
            y: 0.0,
            radius: 40.0,
            z_min: -100.0,
            z_max: 100.0,
        },
    ];
    shapes.push(Shape::Plane {
        normal: Vec3::Y,
        offset: 8.0,
    });
    shapes.push(Shape::Plane {
        normal: Vec3::Y,
        offset: -9.0,
    });
    for k in 0..8 {
        let x = -30.0 + 8.0 * k as f32;
        shapes.push(Shape::Cylinder {
            x,
            y: 6.5,
            radius: 0.12,
            z_min: GROUND_Z,
            z_max: 4.0,
        });
        shapes.push(Shape::Cuboid {
            min: Vec3::new(x + 2.0, -6.0, GROUND_Z),
            max: Vec3::new(x + 6.5, -4.2, -0.2),
        });
    }
    let (mut cloud, rings) = scan(&lidar, &shapes, |_, _, _| true);
    cloud.rings = None;
    (cloud, rings)
}

#[test]
fn vls128_cloud_has_far_fewer_triangles_than_points() {
    let (cloud, truth) = vls128_street();
    let points = cloud.positions_m.len();
    // Every ring starts right after the seam at −180°: the seam search must not cut through the
    // first returns.
    assert_eq!(
        mismatches(&rings_of(&cloud).unwrap().row_of_point, &truth),
        0
    );
    assert!(points > 220_000, "{points} points");
    let params = MeshingParams::default();
    let (mesh, info) = build_mesh_with_info(&cloud, &params).unwrap();
    assert_eq!(info.ring_source, Some(RingSource::ScanOrder));
    assert_eq!(info.num_rows, 128);
    assert_eq!(info.azimuth_sectors, 360);
    let triangles = mesh.triangles.len();
    assert!(
        triangles < points / 2,
        "{triangles} triangles for {points} points"
    );
    assert!(
        triangles > points / 4,
        "{triangles} triangles for {points} points: too much dropped"
    );
    assert!(
        mesh.vertices_m.len() < points * 3 / 10,
        "{} vertices",
        mesh.vertices_m.len()
    );
    assert_triangles_pass_the_test(&mesh, params.grazing_angle_limit_rad);
    // The columns wrap around: some triangles straddle the ±180° azimuth behind the sensor.
    let straddles = mesh
        .triangles
        .iter()
        .filter(|tri| {
            let p = tri.map(|v| vertex(&mesh, v));
            p.iter().all(|q| q.x < 0.0)
                && p.iter().any(|q| q.y > 0.0)
                && p.iter().any(|q| q.y < 0.0)
        })
        .count();
    assert!(straddles > 100, "{straddles} triangles across the back");
}

// ---------------------------------------------------------------------------------------------
// Ring assignment.

/// A KITTI-like cloud: 64 rings listed top to bottom, each starting straight ahead (azimuth 0)
/// and turning clockwise (or counter-clockwise), with dropped returns. Returns the cloud without
/// its ring field and the true row (by elevation) of each point.
fn kitti_like(is_clockwise: bool) -> (PointCloud, Vec<u16>) {
    let sign = if is_clockwise { -1.0 } else { 1.0 };
    let lidar = Lidar {
        elevations_deg: uniform_deg(2.0, -24.8, 64),
        azimuths_deg: (0..2000).map(|k| sign * (0.09 + 0.18 * k as f32)).collect(),
        range_noise_m: 0.02,
        seed: 6,
    };
    let shapes = [
        ground(),
        Shape::Cylinder {
            x: 0.0,
            y: 0.0,
            radius: 25.0,
            z_min: -100.0,
            z_max: 100.0,
        },
    ];
    let drop = std::cell::RefCell::new(Noise(7));
    let (mut cloud, rings) = scan(&lidar, &shapes, |ring, az, _| {
        let turned = az.abs(); // degrees since the ring started
        let is_dropped = drop.borrow_mut().uniform() < 0.1
            || (ring == 0 && turned < 20.0)
            || (ring == 10 && !(100.0..200.0).contains(&turned))
            || (ring == 20 && turned > 300.0)
            || (ring == 63 && turned > 345.0);
        !is_dropped
    });
    cloud.rings = None;
    let rows = rings.iter().map(|&r| 63 - r).collect();
    (cloud, rows)
}

fn mismatches(found: &[Option<u16>], truth: &[u16]) -> usize {
    found
        .iter()
        .zip(truth)
        .filter(|(a, b)| **a != Some(**b))
        .count()
}

/// Rows with the default minimum range.
fn rings_of(cloud: &PointCloud) -> Result<RingAssignment, MeshError> {
    assign_rings(cloud, MeshingParams::default().min_range_m)
}

#[test]
fn rings_from_scan_order_wrap_at_azimuth_zero() {
    for is_clockwise in [true, false] {
        let (cloud, truth) = kitti_like(is_clockwise);
        let rows = rings_of(&cloud).unwrap();
        assert_eq!(rows.source, RingSource::ScanOrder);
        assert_eq!(rows.num_rows, 64);
        assert_eq!(
            mismatches(&rows.row_of_point, &truth),
            0,
            "clockwise: {is_clockwise}"
        );
    }
}

#[test]
fn rings_from_elevation_when_the_order_is_shuffled() {
    let (mut cloud, mut truth) = kitti_like(true);
    let mut noise = Noise(8);
    for i in (1..cloud.positions_m.len()).rev() {
        let j = (noise.next_u64() % (i as u64 + 1)) as usize;
        cloud.positions_m.swap(i, j);
        truth.swap(i, j);
    }
    let rows = rings_of(&cloud).unwrap();
    assert_eq!(rows.source, RingSource::ElevationClusters);
    assert_eq!(rows.num_rows, 64);
    let wrong = mismatches(&rows.row_of_point, &truth);
    assert!(
        wrong <= truth.len() / 1000,
        "{wrong} of {} points in the wrong row",
        truth.len()
    );
}

#[test]
fn column_major_order_is_not_taken_for_rings() {
    // All lasers of one firing, then the next firing (the raw Velodyne order).
    let (cloud, truth) = kitti_like(true);
    let mut order: Vec<usize> = (0..cloud.positions_m.len()).collect();
    let azimuth = |i: usize| {
        let p = cloud.positions_m[i];
        (-p[1].atan2(p[0])).rem_euclid(std::f32::consts::TAU)
    };
    order.sort_by(|&a, &b| {
        azimuth(a)
            .total_cmp(&azimuth(b))
            .then(truth[a].cmp(&truth[b]))
    });
    let shuffled = PointCloud {
        positions_m: order.iter().map(|&i| cloud.positions_m[i]).collect(),
        ..PointCloud::default()
    };
    let truth: Vec<u16> = order.iter().map(|&i| truth[i]).collect();
    let rows = rings_of(&shuffled).unwrap();
    assert_eq!(rows.source, RingSource::ElevationClusters);
    assert!(mismatches(&rows.row_of_point, &truth) <= truth.len() / 1000);
}

#[test]
fn ring_field_is_used_and_rows_ordered_by_elevation() {
    let (mut cloud, truth) = kitti_like(true);
    // KITTI-like numbering: ring 0 at the top, and a gap in the ids.
    cloud.rings = Some(
        truth
            .iter()
            .map(|&row| if row < 30 { 63 - row } else { 100 + 63 - row })
            .collect(),
    );
    // "No return" markers near the origin (nuScenes writes thousands) get no row and do not
    // spoil the plausibility test.
    let markers = cloud.positions_m.len() / 10;
    let mut with_markers = cloud.clone();
    with_markers
        .positions_m
        .extend(std::iter::repeat_n([0.0, -0.45, -0.01], markers));
    if let Some(rings) = &mut with_markers.rings {
        rings.extend((0..markers).map(|k| (k % 64) as u16));
    }
    let rows = rings_of(&with_markers).unwrap();
    assert_eq!(rows.source, RingSource::RingField);
    assert_eq!(rows.num_rows, 64);
    assert_eq!(mismatches(&rows.row_of_point, &truth), 0);
    assert!(rows.row_of_point[truth.len()..].iter().all(Option::is_none));

    // A ring field of zeros (some drivers) is not taken for rings: the scan order is used.
    cloud.rings = Some(vec![0; truth.len()]);
    let rows = rings_of(&cloud).unwrap();
    assert_eq!(rows.source, RingSource::ScanOrder);
    assert_eq!(mismatches(&rows.row_of_point, &truth), 0);

    cloud.rings = Some(vec![0; 3]);
    assert!(matches!(
        rings_of(&cloud),
        Err(MeshError::RingFieldLength { rings: 3, .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// Inputs, parameters, GLB.

#[test]
fn empty_and_tiny_clouds_give_empty_meshes() {
    let params = MeshingParams::default();
    assert!(
        build_mesh(&PointCloud::default(), &params)
            .unwrap()
            .is_empty()
    );
    let close = PointCloud {
        positions_m: vec![[0.5, 0.0, 0.0], [0.0, 0.0, 0.0]],
        ..Default::default()
    };
    let (mesh, info) = build_mesh_with_info(&close, &params).unwrap();
    assert!(mesh.is_empty() && mesh.vertices_m.is_empty());
    assert_eq!(info.points_used, 0);
    let few = PointCloud {
        positions_m: vec![[5.0, 0.0, 0.0], [5.0, 0.1, 0.0], [5.0, 0.0, 0.1]],
        ..Default::default()
    };
    build_mesh(&few, &params).unwrap().assert_valid();
}

#[test]
fn invalid_inputs_are_reported() {
    let cloud = PointCloud {
        positions_m: vec![[5.0, 0.0, 0.0]; 4],
        ..Default::default()
    };
    let cases = [
        (
            MeshingParams {
                azimuth_sectors: Some(2),
                ..Default::default()
            },
            "azimuth_sectors",
        ),
        (
            MeshingParams {
                grazing_angle_limit_rad: 6f32.to_radians(),
                ..Default::default()
            },
            "grazing_angle_limit_rad",
        ),
        (
            MeshingParams {
                group_distance_limit_m: 0.0,
                ..Default::default()
            },
            "group_distance_limit_m",
        ),
        (
            MeshingParams {
                group_distance_limit_m: f32::NAN,
                ..Default::default()
            },
            "group_distance_limit_m",
        ),
        (
            MeshingParams {
                max_split_depth: 0,
                ..Default::default()
            },
            "max_split_depth",
        ),
        (
            MeshingParams {
                min_range_m: -1.0,
                ..Default::default()
            },
            "min_range_m",
        ),
        (
            MeshingParams {
                returns_per_sector: 0.0,
                ..Default::default()
            },
            "returns_per_sector",
        ),
    ];
    for (params, field) in cases {
        match build_mesh(&cloud, &params) {
            Err(MeshError::InvalidParameter { name, .. }) => assert_eq!(name, field),
            other => panic!("{field}: expected an error, got {other:?}"),
        }
    }
    let bad = PointCloud {
        intensities: Some(vec![1.0]),
        ..cloud.clone()
    };
    assert!(matches!(
        build_mesh(&bad, &MeshingParams::default()),
        Err(MeshError::IntensityFieldLength { .. })
    ));
    let bad = PointCloud {
        rings: Some(vec![1]),
        ..cloud
    };
    assert!(matches!(
        build_mesh(&bad, &MeshingParams::default()),
        Err(MeshError::RingFieldLength { .. })
    ));
}

#[test]
fn meshed_scene_round_trips_through_glb() {
    let (cloud, _) = scan(&front_lidar(9), &pole_scene(0.0).0, |_, _, _| true);
    let mesh = build_mesh(&cloud, &MeshingParams::default()).unwrap();
    assert!(
        mesh.vertex_intensities.iter().any(|&i| i > 0.0),
        "intensities are carried"
    );
    let glb = write_glb(&mesh);
    assert_eq!(glb.len() % 4, 0);
    let back = read_glb(&glb).unwrap();
    assert_eq!(back.vertices_m.len(), mesh.vertices_m.len());
    assert_eq!(back, mesh);
}
