//! Scene primitives, their surfaces (camera colour and lidar reflectance) and a ray caster.
//!
//! The scene lives in the street frame, which is the ego vehicle's `base_link` at the moment of the
//! scan: x forward along the road, y left, z up, the ground at `z = 0`.
//!
//! Every surface has two appearances that are correlated but not identical, as in reality: a
//! linear RGB albedo for the camera and a reflectance in `[0, 1]` for the lidar (lane paint and
//! signs are bright for both, window glass is dark in the image and almost absent for the lidar,
//! a red car is bright red but only moderately reflective in the near infrared, …). Textures are
//! pure functions of the position on the surface, so the camera and the lidar see the same
//! surface wherever they look at it from.

use glam::{DVec2, DVec3, Vec3, Vec3A};

use super::noise::{fbm2, hash2, hash3, signed_unit};

/// Index of a primitive in its [`Scene`]; the ground is always id 0.
pub type PrimitiveId = u32;

/// Distance below which a hit is ignored (the ray's own surface).
const SELF_HIT_EPSILON_M: f64 = 1e-6;

/// What a surface is made of; decides its colour and its reflectance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SurfaceKind {
    /// Road surface.
    Asphalt,
    /// Lane lines, crosswalk stripes and stop lines painted on the road.
    LanePaint,
    /// Concrete paving slabs: sidewalks and the ground away from the road.
    Paving,
    /// Facade brick (bricks and mortar).
    Brick,
    /// Facade plaster.
    Plaster,
    /// Window glass, recessed behind the facade plane.
    WindowGlass,
    /// Window frames and mullions, in the glass plane.
    WindowFrame,
    /// The inner sides of a window opening.
    WindowReveal,
    /// Pole metal.
    PoleMetal,
    /// A traffic sign's face (retroreflective).
    SignFace,
    /// Car body paint.
    CarPaint,
    /// Car windows.
    CarGlass,
    /// Tyres.
    Tyre,
}

impl SurfaceKind {
    /// True for the glass surfaces, which reflect the sky in the image and often give the lidar no
    /// return.
    pub fn is_glass(self) -> bool {
        matches!(self, SurfaceKind::WindowGlass | SurfaceKind::CarGlass)
    }

    /// True for the parts of a building facade (wall, windows, frames, reveals).
    pub fn is_facade(self) -> bool {
        matches!(
            self,
            SurfaceKind::Brick
                | SurfaceKind::Plaster
                | SurfaceKind::WindowGlass
                | SurfaceKind::WindowFrame
                | SurfaceKind::WindowReveal
        )
    }
}

/// Where a ray meets the scene first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin along the (unit) ray direction, in metres.
    pub distance_m: f64,
    /// The hit point in the street frame.
    pub point: DVec3,
    /// Unit surface normal at the hit point, facing the ray.
    pub normal: DVec3,
    /// The primitive that was hit.
    pub primitive: PrimitiveId,
    /// What the surface is made of at the hit point.
    pub surface: SurfaceKind,
    /// Linear RGB albedo at the hit point, each channel in `[0, 1]`.
    pub colour: Vec3,
    /// Lidar reflectance at the hit point, in `[0, 1]`.
    pub reflectance: f32,
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: DVec3,
    /// Largest corner.
    pub max: DVec3,
}

impl Aabb {
    /// The box spanned by two corners, in any order.
    pub fn new(a: DVec3, b: DVec3) -> Self {
        Self {
            min: a.min(b),
            max: a.max(b),
        }
    }

    /// The smallest box holding both.
    pub fn union(&self, other: &Aabb) -> Aabb {
        Aabb {
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }

    /// The area of the box's surface.
    pub fn surface_area(&self) -> f64 {
        let e = self.max - self.min;
        2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
    }

    /// The centre point.
    pub fn centre(&self) -> DVec3 {
        0.5 * (self.min + self.max)
    }

    /// True when the point is inside or on the boundary.
    pub fn contains(&self, point: DVec3) -> bool {
        point.cmpge(self.min).all() && point.cmple(self.max).all()
    }

    /// Where a ray from outside enters the box: distance and the axis of the entry face.
    fn ray_entry_face(&self, ray: &Ray, max_distance_m: f64) -> Option<(f64, usize)> {
        let t1 = (self.min - ray.origin) * ray.inv_dir;
        let t2 = (self.max - ray.origin) * ray.inv_dir;
        let near = t1.min(t2);
        let far = t1.max(t2).min_element();
        let (mut t_near, mut axis) = (near.x, 0);
        if near.y > t_near {
            (t_near, axis) = (near.y, 1);
        }
        if near.z > t_near {
            (t_near, axis) = (near.z, 2);
        }
        (t_near <= far && t_near > SELF_HIT_EPSILON_M && t_near < max_distance_m)
            .then_some((t_near, axis))
    }
}

/// A ray with its reciprocal direction precomputed (zero components replaced by tiny ones, so no
/// NaN appears in the slab tests).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ray {
    pub(crate) origin: DVec3,
    pub(crate) dir: DVec3,
    inv_dir: DVec3,
    /// `origin` and `inv_dir` in single precision, for the tree's boxes.
    origin_f32: Vec3A,
    inv_dir_f32: Vec3A,
}

impl Ray {
    pub(crate) fn new(origin: DVec3, dir: DVec3) -> Self {
        let safe = |d: f64| {
            if d.abs() < 1e-12 {
                1e-12_f64.copysign(d)
            } else {
                d
            }
        };
        let inv_dir = DVec3::new(1.0 / safe(dir.x), 1.0 / safe(dir.y), 1.0 / safe(dir.z));
        Self {
            origin,
            dir,
            inv_dir,
            origin_f32: origin.as_vec3a(),
            inv_dir_f32: inv_dir.as_vec3a(),
        }
    }

    fn at(&self, distance_m: f64) -> DVec3 {
        self.origin + self.dir * distance_m
    }
}

fn axis_unit(axis: usize, positive: bool) -> DVec3 {
    let mut v = DVec3::ZERO;
    v[axis] = if positive { 1.0 } else { -1.0 };
    v
}

/// A horizontal axis of the street frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HorizontalAxis {
    /// Along the road.
    X,
    /// Across the road.
    Y,
}

impl HorizontalAxis {
    fn index(self) -> usize {
        match self {
            HorizontalAxis::X => 0,
            HorizontalAxis::Y => 1,
        }
    }
}

/// A vertical face of a box: the one whose outward normal points along `axis`, towards positive
/// or negative values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VerticalFace {
    /// The axis of the outward normal.
    pub axis: HorizontalAxis,
    /// True when the normal points towards positive values of `axis`.
    pub is_positive: bool,
}

impl VerticalFace {
    /// The outward unit normal.
    pub fn normal(&self) -> DVec3 {
        axis_unit(self.axis.index(), self.is_positive)
    }
}

/// A painted rectangle on the road (crosswalk stripe, stop line).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaintedRect {
    /// Smallest corner `(x, y)` in metres.
    pub min_m: DVec2,
    /// Largest corner `(x, y)` in metres.
    pub max_m: DVec2,
}

/// Dashes of a dashed lane line along x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dashes {
    /// Length of a painted dash, metres.
    pub dash_m: f64,
    /// Length of the gap between dashes, metres.
    pub gap_m: f64,
    /// Where a dash starts, metres along x.
    pub phase_m: f64,
}

/// A lane line along the road (parallel to x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneLine {
    /// Lateral position of the line's centre, metres.
    pub y_centre_m: f64,
    /// Width of the line, metres.
    pub width_m: f64,
    /// `None` for a solid line.
    pub dashes: Option<Dashes>,
}

/// The ground plane `z = 0`: the road between two curbs, with its markings, and paving elsewhere.
#[derive(Debug, Clone, PartialEq)]
pub struct Ground {
    /// The road surface spans `y_min_m ≤ y ≤ y_max_m` (the curbs).
    pub road_y_min_m: f64,
    /// See `road_y_min_m`.
    pub road_y_max_m: f64,
    /// Lane lines along the road.
    pub lane_lines: Vec<LaneLine>,
    /// Along x, lane lines are not painted inside these intervals (crosswalks).
    pub lane_line_breaks_m: Vec<(f64, f64)>,
    /// Crosswalk stripes and stop lines.
    pub painted: Vec<PaintedRect>,
    /// Seed of the asphalt and paving textures.
    pub texture_seed: u64,
}

impl Ground {
    fn is_painted(&self, x: f64, y: f64) -> bool {
        if self
            .painted
            .iter()
            .any(|r| x >= r.min_m.x && x <= r.max_m.x && y >= r.min_m.y && y <= r.max_m.y)
        {
            return true;
        }
        if self
            .lane_line_breaks_m
            .iter()
            .any(|&(a, b)| x >= a && x <= b)
        {
            return false;
        }
        self.lane_lines.iter().any(|line| {
            if (y - line.y_centre_m).abs() > 0.5 * line.width_m {
                return false;
            }
            match line.dashes {
                None => true,
                Some(d) => (x - d.phase_m).rem_euclid(d.dash_m + d.gap_m) < d.dash_m,
            }
        })
    }

    fn surface(&self, point: DVec3) -> (SurfaceKind, Vec3, f32) {
        let (x, y) = (point.x, point.y);
        let seed = self.texture_seed;
        if y < self.road_y_min_m || y > self.road_y_max_m {
            let (colour, reflectance) = paving(seed, x, y);
            return (SurfaceKind::Paving, colour, reflectance);
        }
        let grain = signed_unit(hash2(
            seed,
            (x / 0.03).floor() as i64,
            (y / 0.03).floor() as i64,
        ));
        let patches = fbm2(seed ^ 0x51, x, y, 2.5) - 0.5;
        if self.is_painted(x, y) {
            let wear = fbm2(seed ^ 0x77, x, y, 0.35);
            let white = (0.72 - 0.3 * (wear - 0.55).max(0.0) + 0.03 * grain) as f32;
            let colour = Vec3::new(white, white, 0.97 * white);
            return (
                SurfaceKind::LanePaint,
                colour,
                (0.55 + 0.35 * (white - 0.6)).clamp(0.0, 1.0),
            );
        }
        let grey = (0.085 + 0.02 * grain + 0.035 * patches) as f32;
        let colour = Vec3::new(grey, grey, 1.04 * grey);
        let reflectance = (0.09 + 0.6 * (grey - 0.085) + 0.01 * grain as f32).clamp(0.01, 1.0);
        (SurfaceKind::Asphalt, colour, reflectance)
    }
}

/// Concrete paving slabs of 0.5 m with dark joints.
fn paving(seed: u64, x: f64, y: f64) -> (Vec3, f32) {
    let slab_m = 0.5;
    let (sx, sy) = ((x / slab_m).floor(), (y / slab_m).floor());
    let (fx, fy) = (x / slab_m - sx, y / slab_m - sy);
    let joint = 0.02;
    if fx < joint || fy < joint {
        return (Vec3::splat(0.08), 0.12);
    }
    let tint = 0.03 * signed_unit(hash2(seed ^ 0x9A, sx as i64, sy as i64));
    let stain = 0.04 * (fbm2(seed ^ 0x3C, x, y, 1.7) - 0.5);
    let grey = (0.23 + tint + stain) as f32;
    (
        Vec3::new(grey, 0.98 * grey, 0.94 * grey),
        (0.25 + 0.8 * (grey - 0.23)).clamp(0.0, 1.0),
    )
}

/// How a facade's wall looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FacadeStyle {
    /// Bricks of 0.24 × 0.065 m in running bond with mortar joints.
    Brick {
        /// Linear RGB of an average brick.
        brick: Vec3,
        /// Linear RGB of the mortar.
        mortar: Vec3,
    },
    /// Plaster with stains.
    Plaster {
        /// Linear RGB of the plaster.
        colour: Vec3,
    },
}

/// A regular grid of recessed windows on a facade's front face.
///
/// Positions along the face are measured along the face's horizontal axis (x for a face whose
/// normal is along y, and y for one whose normal is along x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowGrid {
    /// Horizontal position of the first column's left edge (smallest coordinate), metres.
    pub first_s_m: f64,
    /// Horizontal distance between columns, metres.
    pub pitch_s_m: f64,
    /// Window width, metres.
    pub width_m: f64,
    /// Number of columns.
    pub num_columns: u32,
    /// Height of the lowest row's sill, metres.
    pub first_z_m: f64,
    /// Vertical distance between rows (the storey height), metres.
    pub pitch_z_m: f64,
    /// Window height, metres.
    pub height_m: f64,
    /// Number of rows.
    pub num_rows: u32,
    /// How far the glass is set back behind the facade plane, metres.
    pub recess_m: f64,
}

impl WindowGrid {
    /// The window opening that holds the face point `(s, z)`: `(s_min, s_max, z_min, z_max)`.
    pub fn opening_at(&self, s: f64, z: f64) -> Option<(f64, f64, f64, f64)> {
        let column = ((s - self.first_s_m) / self.pitch_s_m).floor();
        let row = ((z - self.first_z_m) / self.pitch_z_m).floor();
        if column < 0.0
            || row < 0.0
            || column >= f64::from(self.num_columns)
            || row >= f64::from(self.num_rows)
        {
            return None;
        }
        let s_min = self.first_s_m + column * self.pitch_s_m;
        let z_min = self.first_z_m + row * self.pitch_z_m;
        (s <= s_min + self.width_m && z <= z_min + self.height_m).then_some((
            s_min,
            s_min + self.width_m,
            z_min,
            z_min + self.height_m,
        ))
    }
}

/// A building: an axis-aligned box whose front face carries a grid of recessed windows.
#[derive(Debug, Clone, PartialEq)]
pub struct Facade {
    /// The building's volume.
    pub bounds: Aabb,
    /// The face towards the street, which has the windows.
    pub front: VerticalFace,
    /// The windows of the front face.
    pub windows: WindowGrid,
    /// The wall's look.
    pub style: FacadeStyle,
    /// Linear RGB of the window frames.
    pub frame_colour: Vec3,
    /// Seed of the wall texture.
    pub texture_seed: u64,
}

impl Facade {
    /// The coordinate of the front face plane along its normal axis.
    pub fn front_plane_m(&self) -> f64 {
        let axis = self.front.axis.index();
        if self.front.is_positive {
            self.bounds.max[axis]
        } else {
            self.bounds.min[axis]
        }
    }

    fn intersect(&self, ray: &Ray, max_distance_m: f64) -> Option<(f64, DVec3, SurfaceKind)> {
        let (t, axis) = self.bounds.ray_entry_face(ray, max_distance_m)?;
        let normal = axis_unit(axis, ray.dir[axis] < 0.0);
        let wall = match self.style {
            FacadeStyle::Brick { .. } => SurfaceKind::Brick,
            FacadeStyle::Plaster { .. } => SurfaceKind::Plaster,
        };
        if normal != self.front.normal() {
            return Some((t, normal, wall));
        }
        let point = ray.at(t);
        let s_axis = 1 - self.front.axis.index();
        let Some((s_min, s_max, z_min, z_max)) = self.windows.opening_at(point[s_axis], point.z)
        else {
            return Some((t, normal, wall));
        };
        // The ray enters the window opening (a box behind the facade plane) and leaves it through
        // the glass at its back or through one of its sides, the reveals.
        let depth_axis = self.front.axis.index();
        let plane = self.front_plane_m();
        let back = plane - self.windows.recess_m * normal[depth_axis];
        let mut min = DVec3::ZERO;
        let mut max = DVec3::ZERO;
        (min[s_axis], max[s_axis]) = (s_min, s_max);
        (min.z, max.z) = (z_min, z_max);
        (min[depth_axis], max[depth_axis]) = (plane.min(back), plane.max(back));
        let t1 = (min - ray.origin) * ray.inv_dir;
        let t2 = (max - ray.origin) * ray.inv_dir;
        let far = t1.max(t2);
        let (mut t_exit, mut exit_axis) = (far.x, 0);
        if far.y < t_exit {
            (t_exit, exit_axis) = (far.y, 1);
        }
        if far.z < t_exit {
            (t_exit, exit_axis) = (far.z, 2);
        }
        if t_exit >= max_distance_m {
            return None;
        }
        if exit_axis == depth_axis {
            let glass_point = ray.at(t_exit);
            let (s, z) = (glass_point[s_axis], glass_point.z);
            let frame_m = 0.06;
            let mullion_m = 0.035;
            let s_mid = 0.5 * (s_min + s_max);
            let transom_z = z_min + 0.7 * (z_max - z_min);
            let is_frame = s - s_min < frame_m
                || s_max - s < frame_m
                || z - z_min < frame_m
                || z_max - z < frame_m
                || (s - s_mid).abs() < mullion_m
                || (z - transom_z).abs() < mullion_m;
            let kind = if is_frame {
                SurfaceKind::WindowFrame
            } else {
                SurfaceKind::WindowGlass
            };
            Some((t_exit, normal, kind))
        } else {
            // The reveal faces into the opening, against the ray.
            Some((
                t_exit,
                axis_unit(exit_axis, ray.dir[exit_axis] < 0.0),
                SurfaceKind::WindowReveal,
            ))
        }
    }

    fn surface(&self, point: DVec3, normal: DVec3, kind: SurfaceKind) -> (Vec3, f32) {
        let seed = self.texture_seed;
        // Coordinates on the face: horizontal along the face, vertical (or the other horizontal
        // axis on the roof).
        let (s, t) = if normal.z.abs() > 0.5 {
            (point.x, point.y)
        } else if normal.x.abs() > 0.5 {
            (point.y, point.z)
        } else {
            (point.x, point.z)
        };
        match kind {
            SurfaceKind::WindowGlass => {
                let tint = 0.006
                    * signed_unit(hash2(
                        seed ^ 0x61A5,
                        (s / 0.8).floor() as i64,
                        (t / 1.0).floor() as i64,
                    ));
                (
                    Vec3::new(0.025, 0.03, 0.04) + Vec3::splat(tint as f32),
                    0.04,
                )
            }
            SurfaceKind::WindowFrame => {
                let reflectance = (0.1 + 0.6 * self.frame_colour.element_sum() / 3.0).min(0.8);
                (self.frame_colour, reflectance)
            }
            SurfaceKind::WindowReveal => {
                let grey = (0.42 + 0.03 * (fbm2(seed ^ 0xE1, s, t, 0.3) - 0.5)) as f32;
                (Vec3::new(grey, 0.97 * grey, 0.92 * grey), 0.45)
            }
            _ => match self.style {
                FacadeStyle::Brick { brick, mortar } => {
                    let course_m = 0.075;
                    let brick_m = 0.25;
                    let row = (t / course_m).floor();
                    let offset = if (row as i64) % 2 == 0 {
                        0.0
                    } else {
                        0.5 * brick_m
                    };
                    let column = ((s + offset) / brick_m).floor();
                    let fs = (s + offset) / brick_m - column;
                    let ft = t / course_m - row;
                    let joint_s = 0.01 / brick_m;
                    let joint_t = 0.01 / course_m;
                    if fs < joint_s || ft < joint_t {
                        return (mortar, 0.42);
                    }
                    let h = hash3(
                        seed,
                        column as i64,
                        row as i64,
                        i64::from(normal.x.abs() > 0.5),
                    );
                    let tint = (1.0 + 0.22 * signed_unit(h)) as f32;
                    let soot = (1.0 - 0.25 * fbm2(seed ^ 0x50, s, t, 2.0)) as f32;
                    let colour = (brick * tint * soot).min(Vec3::ONE);
                    (
                        colour,
                        (0.2 + 0.35 * colour.x + 0.02 * signed_unit(h >> 7) as f32).clamp(0.0, 1.0),
                    )
                }
                FacadeStyle::Plaster { colour } => {
                    let stain = (1.0 + 0.2 * (fbm2(seed ^ 0x11, s, t, 1.2) - 0.5)) as f32;
                    let grain = (1.0
                        + 0.04
                            * signed_unit(hash2(
                                seed,
                                (s / 0.02).floor() as i64,
                                (t / 0.02).floor() as i64,
                            ))) as f32;
                    let c = (colour * stain * grain).min(Vec3::ONE);
                    (c, (0.3 + 0.4 * c.element_sum() / 3.0).clamp(0.0, 1.0))
                }
            },
        }
    }
}

/// A vertical cylinder standing on the ground: a lamp post or a sign post.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pole {
    /// Centre of the base, `(x, y)` in metres.
    pub centre_m: DVec2,
    /// Radius, metres.
    pub radius_m: f64,
    /// Height of the top, metres (the base is at `z = 0`).
    pub height_m: f64,
    /// Linear RGB of the paint or metal.
    pub colour: Vec3,
}

impl Pole {
    /// The bounding box.
    pub fn bounds(&self) -> Aabb {
        let r = DVec3::new(self.radius_m, self.radius_m, 0.0);
        let c = DVec3::new(self.centre_m.x, self.centre_m.y, 0.0);
        Aabb::new(c - r, c + r + DVec3::new(0.0, 0.0, self.height_m))
    }

    fn intersect(&self, ray: &Ray, max_distance_m: f64) -> Option<(f64, DVec3)> {
        let o = DVec2::new(ray.origin.x, ray.origin.y) - self.centre_m;
        let d = DVec2::new(ray.dir.x, ray.dir.y);
        let a = d.length_squared();
        let mut best: Option<(f64, DVec3)> = None;
        if a > 1e-18 {
            let b = o.dot(d);
            let c = o.length_squared() - self.radius_m * self.radius_m;
            let discriminant = b * b - a * c;
            if discriminant >= 0.0 {
                let t = (-b - discriminant.sqrt()) / a;
                let z = ray.origin.z + t * ray.dir.z;
                if t > SELF_HIT_EPSILON_M
                    && t < max_distance_m
                    && (0.0..=self.height_m).contains(&z)
                {
                    let radial = (o + d * t) / self.radius_m;
                    best = Some((t, DVec3::new(radial.x, radial.y, 0.0)));
                }
            }
        }
        if ray.dir.z < 0.0 {
            let t = (self.height_m - ray.origin.z) / ray.dir.z;
            let best_t = best.map_or(max_distance_m, |(t, _)| t);
            if t > SELF_HIT_EPSILON_M
                && t < best_t
                && (o + d * t).length_squared() <= self.radius_m * self.radius_m
            {
                best = Some((t, DVec3::Z));
            }
        }
        best
    }

    fn surface(&self, point: DVec3) -> (Vec3, f32) {
        let angle = (point.y - self.centre_m.y).atan2(point.x - self.centre_m.x);
        let seed = self.centre_m.x.to_bits() ^ self.centre_m.y.to_bits().rotate_left(17);
        let streak = (1.0 + 0.12 * (fbm2(seed, angle * 3.0, point.z * 4.0, 1.0) - 0.5)) as f32;
        let colour = (self.colour * streak).min(Vec3::ONE);
        (colour, (0.3 + 0.4 * colour.element_sum() / 3.0).min(1.0))
    }
}

/// What a [`Block`] is made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BlockMaterial {
    /// Concrete paving (a sidewalk).
    Paving {
        /// Texture seed.
        seed: u64,
    },
    /// A car body.
    CarPaint {
        /// Linear RGB of the paint.
        colour: Vec3,
    },
    /// Car windows.
    CarGlass,
    /// A tyre.
    Tyre,
    /// A traffic sign plate: a coloured face with a white border, retroreflective.
    Sign {
        /// Linear RGB of the sign's face.
        colour: Vec3,
    },
}

/// A plain axis-aligned box: sidewalk, car part, sign plate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Block {
    /// The box.
    pub bounds: Aabb,
    /// Its material.
    pub material: BlockMaterial,
}

impl Block {
    fn kind(&self) -> SurfaceKind {
        match self.material {
            BlockMaterial::Paving { .. } => SurfaceKind::Paving,
            BlockMaterial::CarPaint { .. } => SurfaceKind::CarPaint,
            BlockMaterial::CarGlass => SurfaceKind::CarGlass,
            BlockMaterial::Tyre => SurfaceKind::Tyre,
            BlockMaterial::Sign { .. } => SurfaceKind::SignFace,
        }
    }

    fn surface(&self, point: DVec3, normal: DVec3) -> (Vec3, f32) {
        match self.material {
            BlockMaterial::Paving { seed } => {
                if normal.z > 0.5 {
                    paving(seed, point.x, point.y)
                } else {
                    // The curb's side.
                    (Vec3::splat(0.3), 0.3)
                }
            }
            BlockMaterial::CarPaint { colour } => {
                let luminance = colour.dot(Vec3::new(0.2126, 0.7152, 0.0722));
                (colour, (0.15 + 0.5 * luminance).min(1.0))
            }
            BlockMaterial::CarGlass => (Vec3::new(0.02, 0.025, 0.03), 0.05),
            BlockMaterial::Tyre => (Vec3::splat(0.025), 0.04),
            BlockMaterial::Sign { colour } => {
                let b = &self.bounds;
                let (s, s_min, s_max) = if normal.x.abs() > 0.5 {
                    (point.y, b.min.y, b.max.y)
                } else {
                    (point.x, b.min.x, b.max.x)
                };
                let border_m = 0.05;
                let extent = b.max - b.min;
                let thin_axis = if extent.x < extent.y { 0 } else { 1 };
                let is_face = normal[thin_axis].abs() > 0.5;
                let is_border = s - s_min < border_m
                    || s_max - s < border_m
                    || point.z - b.min.z < border_m
                    || b.max.z - point.z < border_m;
                if is_face && !is_border {
                    (colour, 0.9)
                } else {
                    (Vec3::splat(0.75), 0.95)
                }
            }
        }
    }
}

/// One object of the scene.
#[derive(Debug, Clone, PartialEq)]
pub enum Primitive {
    /// The ground plane (always id 0).
    Ground(Ground),
    /// A building.
    Facade(Facade),
    /// A pole.
    Pole(Pole),
    /// A box.
    Block(Block),
}

impl Primitive {
    /// The bounding box; `None` for the unbounded ground.
    pub fn bounds(&self) -> Option<Aabb> {
        match self {
            Primitive::Ground(_) => None,
            Primitive::Facade(f) => Some(f.bounds),
            Primitive::Pole(p) => Some(p.bounds()),
            Primitive::Block(b) => Some(b.bounds),
        }
    }

    fn intersect(&self, ray: &Ray, max_distance_m: f64) -> Option<(f64, DVec3, SurfaceKind)> {
        match self {
            Primitive::Ground(_) => {
                if ray.dir.z >= 0.0 || ray.origin.z <= 0.0 {
                    return None;
                }
                let t = -ray.origin.z / ray.dir.z;
                (t < max_distance_m).then_some((t, DVec3::Z, SurfaceKind::Asphalt))
            }
            Primitive::Facade(f) => f.intersect(ray, max_distance_m),
            Primitive::Pole(p) => p
                .intersect(ray, max_distance_m)
                .map(|(t, n)| (t, n, SurfaceKind::PoleMetal)),
            Primitive::Block(b) => {
                let (t, axis) = b.bounds.ray_entry_face(ray, max_distance_m)?;
                Some((t, axis_unit(axis, ray.dir[axis] < 0.0), b.kind()))
            }
        }
    }

    /// Surface kind, albedo and reflectance at a point of this primitive.
    fn surface(&self, point: DVec3, normal: DVec3, kind: SurfaceKind) -> (SurfaceKind, Vec3, f32) {
        match self {
            Primitive::Ground(g) => g.surface(point),
            Primitive::Facade(f) => {
                let (colour, reflectance) = f.surface(point, normal, kind);
                (kind, colour, reflectance)
            }
            Primitive::Pole(p) => {
                let (colour, reflectance) = p.surface(point);
                (kind, colour, reflectance)
            }
            Primitive::Block(b) => {
                let (colour, reflectance) = b.surface(point, normal);
                (kind, colour, reflectance)
            }
        }
    }
}

/// Sun and sky.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Unit vector towards the sun.
    pub sun_direction: DVec3,
    /// Irradiance of the sun on a surface facing it (linear RGB).
    pub sun: Vec3,
    /// Irradiance from the sky on an upward-facing surface (linear RGB).
    pub sky_ambient: Vec3,
    /// Sky colour at the horizon (linear RGB).
    pub sky_horizon: Vec3,
    /// Sky colour at the zenith (linear RGB).
    pub sky_zenith: Vec3,
    /// Distance at which haze hides two thirds of a surface's colour, metres.
    pub haze_distance_m: f64,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            sun_direction: DVec3::new(-0.35, 0.5, 0.79).normalize_or(DVec3::Z),
            sun: Vec3::new(1.0, 0.95, 0.85) * 1.6,
            sky_ambient: Vec3::new(0.45, 0.5, 0.6),
            sky_horizon: Vec3::new(0.62, 0.7, 0.8),
            sky_zenith: Vec3::new(0.16, 0.3, 0.62),
            haze_distance_m: 900.0,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct BvhNode {
    bounds: NodeBox,
    /// Leaf: index of the first entry in `order`; inner node: index of the second child (the
    /// first child follows the node).
    first_or_second_child: u32,
    /// Number of primitives in a leaf; 0 for an inner node.
    count: u32,
}

/// A tree node's box in single precision (fast to test), widened by a centimetre so that rounding
/// never culls a hit.
#[derive(Debug, Clone, Copy, PartialEq)]
struct NodeBox {
    min: Vec3A,
    max: Vec3A,
}

impl NodeBox {
    const PADDING_M: f32 = 0.01;

    fn new(bounds: &Aabb) -> Self {
        Self {
            min: bounds.min.as_vec3a() - Vec3A::splat(Self::PADDING_M),
            max: bounds.max.as_vec3a() + Vec3A::splat(Self::PADDING_M),
        }
    }

    /// Distance at which the ray enters the box (0 when it starts inside), if it does so before
    /// `max_distance_m`.
    fn entry_distance(&self, ray: &Ray, max_distance_m: f64) -> Option<f32> {
        let t1 = (self.min - ray.origin_f32) * ray.inv_dir_f32;
        let t2 = (self.max - ray.origin_f32) * ray.inv_dir_f32;
        let near = t1.min(t2).max_element().max(0.0);
        let far = t1.max(t2).min_element().min(max_distance_m as f32);
        (near <= far).then_some(near)
    }
}

/// A bounding volume hierarchy over the bounded primitives of moderate size; the ground and the
/// primitives that span much of the street (sidewalks, the buildings that close it) are tested
/// for every ray instead, as they would only bloat the boxes of the tree.
#[derive(Debug, Clone, Default, PartialEq)]
struct Bvh {
    nodes: Vec<BvhNode>,
    order: Vec<PrimitiveId>,
    always_tested: Vec<PrimitiveId>,
}

impl PartialEq for BvhNode {
    fn eq(&self, other: &Self) -> bool {
        self.bounds == other.bounds
            && self.first_or_second_child == other.first_or_second_child
            && self.count == other.count
    }
}

const BVH_LEAF_SIZE: usize = 2;
/// Primitives with a horizontal extent beyond this stay out of the tree, metres.
const BVH_LARGEST_EXTENT_M: f64 = 40.0;

impl Bvh {
    fn build(primitives: &[Primitive]) -> Self {
        let mut bvh = Bvh::default();
        let mut items = Vec::new();
        for (i, primitive) in primitives.iter().enumerate() {
            let id = i as PrimitiveId;
            match primitive.bounds() {
                Some(b) if (b.max - b.min).truncate().max_element() <= BVH_LARGEST_EXTENT_M => {
                    items.push((id, b));
                }
                _ => bvh.always_tested.push(id),
            }
        }
        if !items.is_empty() {
            bvh.build_node(&mut items);
        }
        bvh
    }

    fn build_node(&mut self, items: &mut [(PrimitiveId, Aabb)]) {
        let bounds = items
            .iter()
            .skip(1)
            .fold(items[0].1, |acc, (_, b)| acc.union(b));
        let bounds = NodeBox::new(&bounds);
        let index = self.nodes.len();
        if items.len() <= BVH_LEAF_SIZE {
            self.nodes.push(BvhNode {
                bounds,
                first_or_second_child: self.order.len() as u32,
                count: items.len() as u32,
            });
            self.order.extend(items.iter().map(|(id, _)| *id));
            return;
        }
        self.nodes.push(BvhNode {
            bounds,
            first_or_second_child: 0,
            count: 0,
        });
        // Surface area heuristic: the split (along any axis, between primitives sorted by their
        // centres) that minimises the summed area × count of the two halves.
        let mut best: Option<(f64, usize, usize)> = None; // (cost, axis, split index)
        let mut right_areas = vec![0.0; items.len()];
        for axis in 0..3 {
            sort_by_centre(items, axis);
            let mut right = items[items.len() - 1].1;
            for i in (1..items.len()).rev() {
                right = right.union(&items[i].1);
                right_areas[i] = right.surface_area();
            }
            let mut left = items[0].1;
            for i in 1..items.len() {
                let cost =
                    left.surface_area() * i as f64 + right_areas[i] * (items.len() - i) as f64;
                if best.is_none_or(|(c, _, _)| cost < c) {
                    best = Some((cost, axis, i));
                }
                left = left.union(&items[i].1);
            }
        }
        let (_, axis, middle) = best.unwrap_or((0.0, 0, items.len() / 2));
        sort_by_centre(items, axis);
        let (left, right) = items.split_at_mut(middle);
        self.build_node(left);
        self.nodes[index].first_or_second_child = self.nodes.len() as u32;
        self.build_node(right);
    }
}

fn sort_by_centre(items: &mut [(PrimitiveId, Aabb)], axis: usize) {
    items.sort_by(|a, b| {
        a.1.centre()[axis]
            .total_cmp(&b.1.centre()[axis])
            .then(a.0.cmp(&b.0))
    });
}

/// A static scene: the ground and a few dozen primitives, with a BVH for ray casting.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    primitives: Vec<Primitive>,
    bvh: Bvh,
    /// The height of the highest primitive's top: above it a ray meets nothing.
    top_m: f64,
    /// Sun and sky.
    pub lighting: Lighting,
}

/// What a traversal looks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Search {
    /// The nearest hit.
    Closest,
    /// Any hit (shadow rays).
    Any,
}

/// Whether [`Scene::shade`] casts shadow rays towards the sun.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shadows {
    /// Surfaces that cannot see the sun get only sky light.
    Cast,
    /// Every surface facing the sun is lit by it.
    Ignored,
}

impl Scene {
    /// A scene of the ground and the given primitives (ids 1, 2, … in this order; a
    /// [`Primitive::Ground`] among them is dropped, as the scene has exactly one ground).
    pub fn new(ground: Ground, others: Vec<Primitive>, lighting: Lighting) -> Self {
        let mut primitives = Vec::with_capacity(others.len() + 1);
        primitives.push(Primitive::Ground(ground));
        primitives.extend(
            others
                .into_iter()
                .filter(|p| !matches!(p, Primitive::Ground(_))),
        );
        let bvh = Bvh::build(&primitives);
        let top_m = primitives
            .iter()
            .filter_map(|p| p.bounds().map(|b| b.max.z))
            .fold(0.0, f64::max);
        Self {
            primitives,
            bvh,
            top_m,
            lighting,
        }
    }

    /// All primitives; the index is the [`PrimitiveId`].
    pub fn primitives(&self) -> &[Primitive] {
        &self.primitives
    }

    /// The primitive with this id.
    pub fn primitive(&self, id: PrimitiveId) -> Option<&Primitive> {
        self.primitives.get(id as usize)
    }

    /// The first surface along the ray, if any. `ray_dir` must have unit length; distances are
    /// metres along it.
    pub fn intersect(&self, ray_origin: DVec3, ray_dir: DVec3) -> Option<Hit> {
        self.intersect_within(ray_origin, ray_dir, f64::INFINITY)
    }

    /// The first surface along the ray closer than `max_distance_m`.
    pub fn intersect_within(
        &self,
        ray_origin: DVec3,
        ray_dir: DVec3,
        max_distance_m: f64,
    ) -> Option<Hit> {
        let ray = Ray::new(ray_origin, ray_dir);
        let (distance_m, normal, primitive, kind) = self.closest(&ray, max_distance_m)?;
        let point = ray.at(distance_m);
        let (surface, colour, reflectance) =
            self.primitives[primitive as usize].surface(point, normal, kind);
        Some(Hit {
            distance_m,
            point,
            normal,
            primitive,
            surface,
            colour,
            reflectance,
        })
    }

    /// True when something lies on the ray closer than `max_distance_m`.
    pub fn is_occluded(&self, ray_origin: DVec3, ray_dir: DVec3, max_distance_m: f64) -> bool {
        self.first_hit(&Ray::new(ray_origin, ray_dir), max_distance_m, Search::Any)
            .is_some()
    }

    fn closest(
        &self,
        ray: &Ray,
        max_distance_m: f64,
    ) -> Option<(f64, DVec3, PrimitiveId, SurfaceKind)> {
        self.first_hit(ray, max_distance_m, Search::Closest)
    }

    fn first_hit(
        &self,
        ray: &Ray,
        max_distance_m: f64,
        search: Search,
    ) -> Option<(f64, DVec3, PrimitiveId, SurfaceKind)> {
        let mut best: Option<(f64, DVec3, PrimitiveId, SurfaceKind)> = None;
        let mut best_t = max_distance_m;
        for &id in &self.bvh.always_tested {
            if let Some((t, n, kind)) = self.primitives[id as usize].intersect(ray, best_t) {
                best = Some((t, n, id, kind));
                best_t = t;
                if search == Search::Any {
                    return best;
                }
            }
        }
        if self.bvh.nodes.is_empty() {
            return best;
        }
        // Nodes to visit, with the distance at which the ray enters them.
        let mut stack = [(0_u32, 0.0_f32); 32];
        let mut stack_len = 0;
        if let Some(entry) = self.bvh.nodes[0].bounds.entry_distance(ray, best_t) {
            stack[0] = (0, entry);
            stack_len = 1;
        }
        while stack_len > 0 {
            stack_len -= 1;
            let (index, entry) = stack[stack_len];
            if f64::from(entry) >= best_t {
                continue;
            }
            let node = &self.bvh.nodes[index as usize];
            if node.count > 0 {
                let first = node.first_or_second_child as usize;
                for &id in &self.bvh.order[first..first + node.count as usize] {
                    if let Some((t, n, kind)) = self.primitives[id as usize].intersect(ray, best_t)
                    {
                        best = Some((t, n, id, kind));
                        best_t = t;
                        if search == Search::Any {
                            return best;
                        }
                    }
                }
                continue;
            }
            let first_child = index + 1;
            let second_child = node.first_or_second_child;
            let first_entry = self.bvh.nodes[first_child as usize]
                .bounds
                .entry_distance(ray, best_t);
            let second_entry = self.bvh.nodes[second_child as usize]
                .bounds
                .entry_distance(ray, best_t);
            // Push the farther child first so that the nearer one is visited first. The depth of
            // a median-split tree over a few hundred primitives stays far below the stack size.
            let mut push = |child: u32, entry: f32| {
                if stack_len < stack.len() {
                    stack[stack_len] = (child, entry);
                    stack_len += 1;
                }
            };
            match (first_entry, second_entry) {
                (Some(a), Some(b)) if a <= b => {
                    push(second_child, b);
                    push(first_child, a);
                }
                (Some(a), Some(b)) => {
                    push(first_child, a);
                    push(second_child, b);
                }
                (Some(a), None) => push(first_child, a),
                (None, Some(b)) => push(second_child, b),
                (None, None) => {}
            }
        }
        best
    }

    /// Sky colour (linear RGB) seen along a direction that hits nothing.
    pub fn sky_colour(&self, ray_dir: DVec3) -> Vec3 {
        let l = &self.lighting;
        let elevation = ray_dir.z.clamp(0.0, 1.0) as f32;
        let w = elevation.powf(0.6);
        let sky = l.sky_horizon * (1.0 - w) + l.sky_zenith * w;
        let sun_glow = ray_dir.dot(l.sun_direction).max(0.0).powi(64) as f32;
        sky + l.sun * (0.25 * sun_glow)
    }

    /// Radiance (linear RGB) that the camera sees at a hit along `ray_dir`: albedo under sun and
    /// sky light, sky reflections on glass, and a little haze with distance.
    pub fn shade(&self, hit: &Hit, ray_dir: DVec3, shadows: Shadows) -> Vec3 {
        let l = &self.lighting;
        let cos_sun = hit.normal.dot(l.sun_direction);
        let is_sunlit = cos_sun > 0.0
            && match shadows {
                Shadows::Ignored => true,
                Shadows::Cast => {
                    // Beyond the height of the highest primitive nothing can cast a shadow.
                    let reach_m = (self.top_m - hit.point.z).max(0.0) / l.sun_direction.z.max(1e-3);
                    !self.is_occluded(
                        hit.point + hit.normal * 1e-4,
                        l.sun_direction,
                        reach_m + 0.1,
                    )
                }
            };
        let sun = if is_sunlit {
            l.sun * cos_sun as f32
        } else {
            Vec3::ZERO
        };
        let sky_fraction = (0.6 + 0.4 * hit.normal.z) as f32;
        let mut radiance = hit.colour * (sun + l.sky_ambient * sky_fraction);
        if hit.surface.is_glass() {
            let reflected = ray_dir - 2.0 * ray_dir.dot(hit.normal) * hit.normal;
            radiance += 0.2 * self.sky_colour(reflected);
        }
        let haze = 1.0 - (-hit.distance_m / l.haze_distance_m).exp() as f32;
        radiance * (1.0 - haze) + l.sky_horizon * haze
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_ground() -> Ground {
        Ground {
            road_y_min_m: -4.0,
            road_y_max_m: 4.0,
            lane_lines: vec![LaneLine {
                y_centre_m: 0.0,
                width_m: 0.15,
                dashes: None,
            }],
            lane_line_breaks_m: vec![],
            painted: vec![],
            texture_seed: 1,
        }
    }

    fn wall() -> Facade {
        Facade {
            bounds: Aabb::new(DVec3::new(-10.0, -20.0, 0.0), DVec3::new(10.0, -10.0, 12.0)),
            front: VerticalFace {
                axis: HorizontalAxis::Y,
                is_positive: true,
            },
            windows: WindowGrid {
                first_s_m: -8.0,
                pitch_s_m: 3.0,
                width_m: 1.2,
                num_columns: 5,
                first_z_m: 1.0,
                pitch_z_m: 3.0,
                height_m: 1.5,
                num_rows: 3,
                recess_m: 0.2,
            },
            style: FacadeStyle::Plaster {
                colour: Vec3::new(0.5, 0.45, 0.4),
            },
            frame_colour: Vec3::splat(0.7),
            texture_seed: 3,
        }
    }

    #[test]
    fn rays_hit_ground_wall_window_and_pole() {
        let pole = Pole {
            centre_m: DVec2::new(3.0, -6.0),
            radius_m: 0.1,
            height_m: 5.0,
            colour: Vec3::splat(0.3),
        };
        let scene = Scene::new(
            test_ground(),
            vec![Primitive::Facade(wall()), Primitive::Pole(pole)],
            Lighting::default(),
        );
        let origin = DVec3::new(0.0, 0.0, 2.0);

        let down = scene.intersect(origin, -DVec3::Z).unwrap();
        assert_eq!((down.primitive, down.surface), (0, SurfaceKind::LanePaint));
        assert!((down.distance_m - 2.0).abs() < 1e-12);

        // Straight to the wall between windows (s = 0 lies in the gap between columns at −2..−0.8
        // and 1..2.2).
        let wall_hit = scene.intersect(origin, -DVec3::Y).unwrap();
        assert_eq!(
            (wall_hit.primitive, wall_hit.surface),
            (1, SurfaceKind::Plaster)
        );
        assert!((wall_hit.distance_m - 10.0).abs() < 1e-9);
        assert_eq!(wall_hit.normal, DVec3::Y);

        // Into the middle of a pane (s = −1.7, z = 1.6): the glass 0.2 m behind the facade plane.
        let target = DVec3::new(-1.7, -10.0, 1.6);
        let dir = (target - origin).normalize_or_zero();
        let glass = scene.intersect(origin, dir).unwrap();
        assert_eq!(glass.surface, SurfaceKind::WindowGlass);
        assert!((glass.point.y - -10.2).abs() < 1e-9, "{:?}", glass.point);

        // Steeply into a window's left edge: the ray meets the reveal.
        let target = DVec3::new(-1.99, -10.0, 1.8);
        let dir = (target - DVec3::new(8.0, -9.0, 1.8)).normalize_or_zero();
        let reveal = scene.intersect(DVec3::new(8.0, -9.0, 1.8), dir).unwrap();
        assert_eq!(reveal.surface, SurfaceKind::WindowReveal);
        assert_eq!(reveal.normal, DVec3::X);

        // The pole, in front of the wall.
        let dir = (DVec3::new(3.0, -6.0, 2.0) - origin).normalize_or_zero();
        let pole_hit = scene.intersect(origin, dir).unwrap();
        assert_eq!(
            (pole_hit.primitive, pole_hit.surface),
            (2, SurfaceKind::PoleMetal)
        );
        let expected = DVec3::new(3.0, -6.0, 0.0).length() - 0.1;
        assert!(
            (pole_hit.distance_m - expected).abs() < 2e-3,
            "{}",
            pole_hit.distance_m
        );

        // Up into the sky.
        assert!(scene.intersect(origin, DVec3::new(0.0, 0.6, 0.8)).is_none());
    }

    #[test]
    fn bvh_agrees_with_brute_force() {
        let mut others = Vec::new();
        for i in 0..40 {
            let x = f64::from(i) * 3.0 - 60.0;
            let side = if i % 2 == 0 { 1.0 } else { -1.0 };
            others.push(Primitive::Block(Block {
                bounds: Aabb::new(
                    DVec3::new(x, side * 5.0, 0.0),
                    DVec3::new(x + 1.5, side * 6.5, 1.0 + f64::from(i % 5)),
                ),
                material: BlockMaterial::Tyre,
            }));
            others.push(Primitive::Pole(Pole {
                centre_m: DVec2::new(x + 0.7, side * 3.0),
                radius_m: 0.1,
                height_m: 4.0,
                colour: Vec3::splat(0.3),
            }));
        }
        let scene = Scene::new(test_ground(), others, Lighting::default());
        let origin = DVec3::new(0.3, 0.1, 1.7);
        for i in 0..2000 {
            let azimuth = f64::from(i) * 0.0131;
            let elevation = (f64::from(i % 37) - 20.0).to_radians();
            let dir = DVec3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            );
            let ray = Ray::new(origin, dir);
            let mut brute: Option<(f64, PrimitiveId)> = None;
            for (id, p) in scene.primitives().iter().enumerate() {
                if let Some((t, _, _)) = p.intersect(&ray, brute.map_or(f64::INFINITY, |b| b.0)) {
                    brute = Some((t, id as PrimitiveId));
                }
            }
            let fast = scene
                .intersect(origin, dir)
                .map(|h| (h.distance_m, h.primitive));
            assert_eq!(fast, brute, "ray {i}");
        }
    }
}
