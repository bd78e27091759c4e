//! A procedural street, varied by a seed.
//!
//! The road runs along x through the origin of the street frame (the ego vehicle's `base_link`):
//! a parking strip on the right (`y ∈ [−4, −1.75]`), the ego lane (`y ∈ [−1.75, 1.75]`), the
//! oncoming lane and a parking strip on the left (up to `y = 7.5`), with lane lines and sometimes a
//! crosswalk ahead. Raised sidewalks of 4–6 m lead to rows of buildings on both sides (brick or
//! plaster facades with recessed windows, side streets between some of them), and a building
//! closes each end of the street, so even the near-horizontal lidar rings see something there.
//! Lamp posts and sign posts stand on the sidewalks 2–6 m in front of the walls, and 3–6 cars are
//! parked or on the road.

use glam::{DVec2, DVec3, Vec3};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scene::{
    Aabb, Block, BlockMaterial, Dashes, Facade, FacadeStyle, Ground, HorizontalAxis, LaneLine,
    Lighting, PaintedRect, Pole, Primitive, Scene, VerticalFace, WindowGrid,
};

/// The right curb (the road's edge at negative y), metres.
pub const ROAD_Y_MIN_M: f64 = -4.0;
/// The left curb, metres.
pub const ROAD_Y_MAX_M: f64 = 7.5;
/// Height of the sidewalks above the road, metres.
pub const CURB_HEIGHT_M: f64 = 0.12;
/// How far the street's poles stand in front of the wall behind them, metres.
pub const POLE_WALL_DISTANCE_M: (f64, f64) = (2.0, 6.0);

const BRICKS: [[f32; 3]; 4] = [
    [0.30, 0.10, 0.06],
    [0.38, 0.16, 0.09],
    [0.25, 0.13, 0.09],
    [0.45, 0.30, 0.18],
];
const MORTARS: [[f32; 3]; 2] = [[0.45, 0.42, 0.38], [0.30, 0.29, 0.27]];
const PLASTERS: [[f32; 3]; 6] = [
    [0.62, 0.58, 0.48],
    [0.55, 0.55, 0.55],
    [0.70, 0.62, 0.40],
    [0.50, 0.35, 0.28],
    [0.62, 0.64, 0.66],
    [0.35, 0.45, 0.50],
];
const FRAMES: [[f32; 3]; 3] = [[0.7, 0.7, 0.68], [0.06, 0.04, 0.03], [0.1, 0.1, 0.1]];
const CAR_PAINTS: [[f32; 3]; 7] = [
    [0.75, 0.75, 0.75],
    [0.03, 0.03, 0.03],
    [0.40, 0.42, 0.45],
    [0.50, 0.03, 0.03],
    [0.03, 0.08, 0.35],
    [0.10, 0.10, 0.10],
    [0.05, 0.20, 0.08],
];
const SIGN_COLOURS: [[f32; 3]; 3] = [[0.02, 0.08, 0.40], [0.50, 0.02, 0.02], [0.70, 0.50, 0.02]];

fn pick(rng: &mut ChaCha8Rng, palette: &[[f32; 3]]) -> Vec3 {
    let colour = Vec3::from_array(palette[rng.random_range(0..palette.len())]);
    (colour * rng.random_range(0.9_f32..1.1)).min(Vec3::ONE)
}

fn painted(x_min: f64, x_max: f64, y_min: f64, y_max: f64) -> PaintedRect {
    PaintedRect {
        min_m: DVec2::new(x_min, y_min),
        max_m: DVec2::new(x_max, y_max),
    }
}

/// A grid of windows for a face spanning `s_min..s_max` horizontally and `0..height` vertically.
fn window_grid(rng: &mut ChaCha8Rng, s_min: f64, s_max: f64, height_m: f64) -> WindowGrid {
    let storey_m = rng.random_range(2.9..3.6);
    let width_m = rng.random_range(0.9..1.5);
    let pitch_s_m = width_m + rng.random_range(0.9..2.0);
    let window_height_m = storey_m * rng.random_range(0.42..0.55);
    let margin_m = 0.8;
    let usable_m = s_max - s_min - 2.0 * margin_m;
    let num_columns = if usable_m >= width_m {
        ((usable_m - width_m) / pitch_s_m).floor() as u32 + 1
    } else {
        0
    };
    let span_m = f64::from(num_columns.max(1) - 1) * pitch_s_m + width_m;
    let first_z_m = rng.random_range(0.9..1.3);
    let top_m = height_m - 0.7 - first_z_m - window_height_m;
    let num_rows = if top_m >= 0.0 {
        (top_m / storey_m).floor() as u32 + 1
    } else {
        0
    };
    WindowGrid {
        first_s_m: s_min + 0.5 * (s_max - s_min - span_m),
        pitch_s_m,
        width_m,
        num_columns,
        first_z_m,
        pitch_z_m: storey_m,
        height_m: window_height_m,
        num_rows,
        recess_m: rng.random_range(0.12..0.25),
    }
}

fn facade_style(rng: &mut ChaCha8Rng) -> FacadeStyle {
    if rng.random_bool(0.5) {
        FacadeStyle::Brick {
            brick: pick(rng, &BRICKS),
            mortar: pick(rng, &MORTARS),
        }
    } else {
        FacadeStyle::Plaster {
            colour: pick(rng, &PLASTERS),
        }
    }
}

fn building(rng: &mut ChaCha8Rng, bounds: Aabb, front: VerticalFace) -> Facade {
    let s_axis = match front.axis {
        HorizontalAxis::X => 1,
        HorizontalAxis::Y => 0,
    };
    let height_m = bounds.max.z - bounds.min.z;
    let windows = window_grid(rng, bounds.min[s_axis], bounds.max[s_axis], height_m);
    Facade {
        bounds,
        front,
        windows,
        style: facade_style(rng),
        frame_colour: pick(rng, &FRAMES),
        texture_seed: rng.next_u64(),
    }
}

/// One row of buildings: where its walls stand, for placing poles in front of them.
struct Wall {
    x_min_m: f64,
    x_max_m: f64,
    y_m: f64,
}

/// A car as boxes: body, cabin (glass), four tyres. `centre` is the footprint's centre.
fn car(rng: &mut ChaCha8Rng, centre: DVec2, length_m: f64) -> Vec<Primitive> {
    let width_m = rng.random_range(1.75..1.9);
    let colour = pick(rng, &CAR_PAINTS);
    let (hl, hw) = (0.5 * length_m, 0.5 * width_m);
    let at = |dx: f64, dy: f64, z: f64| DVec3::new(centre.x + dx, centre.y + dy, z);
    let body = Block {
        bounds: Aabb::new(at(-hl, -hw, 0.3), at(hl, hw, 1.0)),
        material: BlockMaterial::CarPaint { colour },
    };
    let cabin_length_m = rng.random_range(2.2..2.6);
    let cabin_offset_m = rng.random_range(-0.5..-0.1);
    let cabin = Block {
        bounds: Aabb::new(
            at(cabin_offset_m - 0.5 * cabin_length_m, -hw + 0.08, 1.0),
            at(
                cabin_offset_m + 0.5 * cabin_length_m,
                hw - 0.08,
                rng.random_range(1.4..1.5),
            ),
        ),
        material: BlockMaterial::CarGlass,
    };
    let mut parts = vec![Primitive::Block(body), Primitive::Block(cabin)];
    for (dx, dy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
        let wheel = at(dx * (hl - 0.8), dy * (hw - 0.12), 0.0);
        parts.push(Primitive::Block(Block {
            bounds: Aabb::new(
                wheel - DVec3::new(0.32, 0.12, 0.0),
                wheel + DVec3::new(0.32, 0.12, 0.64),
            ),
            material: BlockMaterial::Tyre,
        }));
    }
    parts
}

/// The street for a seed: the same seed always gives the same scene.
pub fn street(seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5354_5245_4554);
    let mut primitives = Vec::new();
    let ground = road(&mut rng);
    // Sidewalks and the rows of buildings, right side (negative y) first.
    let x_start_m = -rng.random_range(62.0..75.0);
    let x_end_m = rng.random_range(92.0..108.0);
    let walls = [
        sidewalk_and_buildings(&mut rng, true, x_start_m, x_end_m, &mut primitives),
        sidewalk_and_buildings(&mut rng, false, x_start_m, x_end_m, &mut primitives),
    ];
    primitives.extend(end_buildings(&mut rng, x_start_m, x_end_m));
    for (side, walls) in walls.iter().enumerate() {
        poles(&mut rng, side == 0, walls, &mut primitives);
    }
    cars(&mut rng, &mut primitives);
    Scene::new(ground, primitives, sunlight(&mut rng))
}

/// The road and its markings: lane lines (the centre one dashed) and sometimes a crosswalk
/// ahead, with a stop line before it and a break in the lane lines across it.
fn road(rng: &mut ChaCha8Rng) -> Ground {
    let mut painted_rects = Vec::new();
    let mut lane_line_breaks_m = Vec::new();
    if rng.random_bool(0.6) {
        let x0 = rng.random_range(14.0..30.0);
        let length_m = 4.0;
        let mut y = ROAD_Y_MIN_M + 0.5;
        while y + 0.5 <= ROAD_Y_MAX_M - 0.4 {
            painted_rects.push(painted(x0, x0 + length_m, y, y + 0.5));
            y += 1.0;
        }
        painted_rects.push(painted(x0 - 2.4, x0 - 2.0, -1.75, 1.75));
        lane_line_breaks_m.push((x0 - 2.0, x0 + length_m));
    }
    let dashes = Dashes {
        dash_m: 3.0,
        gap_m: 6.0,
        phase_m: rng.random_range(0.0..9.0),
    };
    Ground {
        road_y_min_m: ROAD_Y_MIN_M,
        road_y_max_m: ROAD_Y_MAX_M,
        lane_lines: vec![
            LaneLine {
                y_centre_m: -1.75,
                width_m: 0.12,
                dashes: None,
            },
            LaneLine {
                y_centre_m: 1.75,
                width_m: 0.12,
                dashes: Some(dashes),
            },
            LaneLine {
                y_centre_m: 5.25,
                width_m: 0.12,
                dashes: None,
            },
        ],
        lane_line_breaks_m,
        painted: painted_rects,
        texture_seed: rng.next_u64(),
    }
}

/// One side's raised sidewalk and its row of buildings from `x_start_m` to `x_end_m`, with
/// side streets between some of them (the right side when `is_right`, at negative y); returns
/// where the buildings' walls stand.
fn sidewalk_and_buildings(
    rng: &mut ChaCha8Rng,
    is_right: bool,
    x_start_m: f64,
    x_end_m: f64,
    primitives: &mut Vec<Primitive>,
) -> Vec<Wall> {
    let mut walls = Vec::new();
    // Unit step from the wall towards the street.
    let toward_street = if is_right { 1.0 } else { -1.0 };
    let curb_m = if is_right { ROAD_Y_MIN_M } else { ROAD_Y_MAX_M };
    let sidewalk_m = rng.random_range(4.0..6.0);
    let wall_base_m = curb_m - toward_street * sidewalk_m;
    primitives.push(Primitive::Block(Block {
        bounds: Aabb::new(
            DVec3::new(x_start_m - 10.0, wall_base_m - toward_street * 1.0, 0.0),
            DVec3::new(x_end_m + 10.0, curb_m, CURB_HEIGHT_M),
        ),
        material: BlockMaterial::Paving {
            seed: rng.next_u64(),
        },
    }));
    let mut x = x_start_m;
    while x < x_end_m - 4.0 {
        if rng.random_bool(0.12) {
            x += rng.random_range(6.0..12.0);
            continue;
        }
        let width_m = rng.random_range(8.0..22.0_f64).min(x_end_m - x);
        let wall_y_m = wall_base_m - toward_street * rng.random_range(0.0..0.6);
        let depth_m = rng.random_range(10.0..16.0);
        let height_m = rng.random_range(7.0..26.0);
        let bounds = Aabb::new(
            DVec3::new(x, wall_y_m, 0.0),
            DVec3::new(x + width_m, wall_y_m - toward_street * depth_m, height_m),
        );
        let front = VerticalFace {
            axis: HorizontalAxis::Y,
            is_positive: is_right,
        };
        primitives.push(Primitive::Facade(building(rng, bounds, front)));
        walls.push(Wall {
            x_min_m: x,
            x_max_m: x + width_m,
            y_m: wall_y_m,
        });
        x += width_m + rng.random_range(0.0..0.3);
    }
    walls
}

/// The buildings that close the street at both ends (far, then near), so that even the
/// near-horizontal lidar rings see something there.
fn end_buildings(rng: &mut ChaCha8Rng, x_start_m: f64, x_end_m: f64) -> [Primitive; 2] {
    let far_end = Aabb::new(
        DVec3::new(x_end_m, -40.0, 0.0),
        DVec3::new(x_end_m + 15.0, 45.0, rng.random_range(20.0..30.0)),
    );
    let far_front = VerticalFace {
        axis: HorizontalAxis::X,
        is_positive: false,
    };
    let far = Primitive::Facade(building(rng, far_end, far_front));
    let near_end = Aabb::new(
        DVec3::new(x_start_m - 15.0, -40.0, 0.0),
        DVec3::new(x_start_m, 45.0, rng.random_range(12.0..25.0)),
    );
    let near_front = VerticalFace {
        axis: HorizontalAxis::X,
        is_positive: true,
    };
    let near = Primitive::Facade(building(rng, near_end, near_front));
    [far, near]
}

/// Lamp posts and sign posts on one side's sidewalk, in front of its `walls`. The first one on
/// the right stands a little ahead of the ego vehicle (8–25 m, or 5–45 m where a side street
/// leaves no wall there), so the camera sees a pole in front of a wall.
fn poles(rng: &mut ChaCha8Rng, is_right: bool, walls: &[Wall], primitives: &mut Vec<Primitive>) {
    let toward_street = if is_right { 1.0 } else { -1.0 };
    let curb_m = if is_right { ROAD_Y_MIN_M } else { ROAD_Y_MAX_M };
    let num_poles = rng.random_range(3..=5);
    let mut pole_xs: Vec<f64> = Vec::new();
    for attempt in 0..200 {
        if pole_xs.len() >= num_poles {
            break;
        }
        let x_range = match (is_right && pole_xs.is_empty(), attempt) {
            (true, 0..100) => 8.0..25.0,
            (true, _) => 5.0..45.0,
            (false, _) => -40.0..80.0,
        };
        let x = rng.random_range(x_range);
        let Some(wall) = walls
            .iter()
            .find(|w| x > w.x_min_m + 1.5 && x < w.x_max_m - 1.5)
        else {
            continue;
        };
        if pole_xs.iter().any(|other| (other - x).abs() < 6.0) {
            continue;
        }
        let room_m = (curb_m - wall.y_m).abs() - 0.5;
        let (near_m, far_m) = POLE_WALL_DISTANCE_M;
        if room_m <= near_m {
            continue;
        }
        let distance_m = rng.random_range(near_m..far_m.min(room_m));
        let centre_m = DVec2::new(x, wall.y_m + toward_street * distance_m);
        let radius_m = rng.random_range(0.06..0.14);
        let is_lamp = rng.random_bool(0.6) || attempt == 0;
        let height_m = if is_lamp {
            rng.random_range(5.5..8.0)
        } else {
            rng.random_range(2.8..3.4)
        };
        let grey = rng.random_range(0.15_f32..0.4);
        let colour = Vec3::new(grey, grey, 1.05 * grey);
        primitives.push(Primitive::Pole(Pole {
            centre_m,
            radius_m,
            height_m,
            colour,
        }));
        if !is_lamp {
            // A sign plate at the top, facing the traffic that comes along +x.
            let x_face = x - radius_m - 0.03;
            primitives.push(Primitive::Block(Block {
                bounds: Aabb::new(
                    DVec3::new(x_face, centre_m.y - 0.3, height_m - 0.6),
                    DVec3::new(x_face + 0.02, centre_m.y + 0.3, height_m),
                ),
                material: BlockMaterial::Sign {
                    colour: pick(rng, &SIGN_COLOURS),
                },
            }));
        }
        pole_xs.push(x);
    }
}

/// 3–6 cars: parked on either side, oncoming, or ahead in the ego lane (never beside the ego
/// vehicle, never overlapping, at most one ahead in its lane).
fn cars(rng: &mut ChaCha8Rng, primitives: &mut Vec<Primitive>) {
    let num_cars = rng.random_range(3..=6);
    let mut cars: Vec<(f64, f64, f64)> = Vec::new(); // (x, y, length)
    for _ in 0..200 {
        if cars.len() >= num_cars {
            break;
        }
        let slot = rng.random_range(0.0..1.0);
        let (y, x_range) = if slot < 0.35 {
            (-2.9, -35.0..70.0)
        } else if slot < 0.7 {
            (6.4, -35.0..70.0)
        } else if slot < 0.85 {
            (3.5, 8.0..70.0)
        } else {
            (0.0, 12.0..45.0)
        };
        let x: f64 = rng.random_range(x_range);
        let length_m = rng.random_range(4.0..4.8);
        let is_beside_ego = (-5.0..6.0).contains(&x);
        let is_taken = cars
            .iter()
            .any(|&(ox, oy, ol)| oy == y && (ox - x).abs() < 0.5 * (ol + length_m) + 1.0);
        let is_second_in_ego_lane = y == 0.0 && cars.iter().any(|&(_, oy, _)| oy == 0.0);
        if is_beside_ego || is_taken || is_second_in_ego_lane {
            continue;
        }
        cars.push((x, y, length_m));
        primitives.extend(car(rng, DVec2::new(x, y), length_m));
    }
}

/// The sun, 30–55° high from any azimuth.
fn sunlight(rng: &mut ChaCha8Rng) -> Lighting {
    let sun_azimuth = rng.random_range(0.0..core::f64::consts::TAU);
    let sun_elevation = rng.random_range(30.0_f64..55.0).to_radians();
    Lighting {
        sun_direction: DVec3::new(
            sun_elevation.cos() * sun_azimuth.cos(),
            sun_elevation.cos() * sun_azimuth.sin(),
            sun_elevation.sin(),
        ),
        ..Lighting::default()
    }
}
