//! The procedural driving world: a [`Drive`] generated from [`DriveParams`], and its ray caster.
//!
//! A drive is deterministic in its parameters (same parameters, identical drive, bit-identical
//! renders on any number of threads): an infinite flat ground `z = 0` carrying a road that follows
//! an arc-length-parametrised centre line (lanes, dashed and solid markings, parking strips, raised
//! curbs, sidewalks, terrain beyond), building facades on both sides (windows, doors, shops,
//! bricks/panels/plaster, gaps, a second row behind), parked cars, street lamps, signs, and moving
//! cars whose positions depend on the frame. The vehicle drives along its lane with a smoothly
//! varying speed. Styled drives add heavy vehicles, close traffic (a following lead, queues,
//! vehicles beside), pedestrians and cyclists (`vehicles.rs`, `people.rs`), and trees, hedges,
//! fences / low walls and overpasses (`scenery.rs`).
//!
//! Frames (`docs/conventions.md`): world W and vehicle V are x forward, y left, z up (metres; the
//! ground is z = 0; V's origin is on the ground and its rotation a pure yaw); cameras are x right,
//! y down, z forward, pixel `(u, v)` seeing `((u − cx)/fx, (v − cy)/fy, 1)`; depth is z in the
//! camera, 0 for sky.
//!
//! `generate.rs` builds a drive ([`Drive::generate`]); `render.rs` ray-casts it
//! ([`Drive::render`], [`Drive::cast_pixel`], [`Drive::cast`]). `lighting.rs` draws the sun, sky
//! and weather (sun shadows, overcast, fog, dusk); `road.rs` the road surface (cobbles, repair
//! patches, puddles, asphalt tone, roads without markings) — colours only, never geometry.

mod generate;
mod geom;
mod grid;
mod lighting;
mod objects;
mod people;
mod render;
mod rng;
mod road;
mod scenery;
pub mod style;
mod texture;
mod vehicles;

use groco_core::geometry::Intrinsics;
use groco_core::DepthMap;
use nalgebra::{Isometry3, Point3, Vector3};

use geom::Frame2;
use grid::Grid;
use objects::Object;
use rng::Smooth;
use road::{Layout, RoadCurve};
use vehicles::VehicleModel;

pub use style::{StylePreset, WorldStyle};

/// Scene parameters of one drive. `Default` is a KITTI-like residential drive.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriveParams {
    pub seed: u64,
    pub frames: usize,
    /// Per-frame displacement of the vehicle (m), varied smoothly along the drive within this range.
    pub speed_range_m: (f64, f64),
    /// Largest road curvature (1/m); 0 = straight. Each drive uses a random share of it (some none).
    pub max_curvature: f64,
    /// Amplitude of the vehicle's slow heading wander relative to the road tangent (degrees).
    pub yaw_drift_deg: f64,
    /// Multiplier for parked cars, poles, signs and building gaps.
    pub object_density: f64,
    /// Number of moving cars of the classic traffic; `None` = drawn from the seed (0..=4). The
    /// style's traffic (close lead, queue, vehicles beside, extra movers) comes on top; at most 64
    /// movers in all.
    pub moving_cars: Option<usize>,
    /// The ranges traffic, people, scenery, road, light and sensor are drawn from
    /// ([`WorldStyle::varied`] by default; [`WorldStyle::classic`] is the original world).
    #[serde(default)]
    pub style: WorldStyle,
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            seed: 0,
            frames: 200,
            speed_range_m: (0.5, 1.5),
            max_curvature: 1.0 / 300.0,
            yaw_drift_deg: 1.0,
            object_density: 1.0,
            moving_cars: None,
            style: WorldStyle::default(),
        }
    }
}

/// Semantic class of a surface (per-pixel `u8` in [`RenderedFrame::class`]).
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum SurfaceClass {
    Sky = 0,
    Road = 1,
    LaneMarking = 2,
    Sidewalk = 3,
    Curb = 4,
    Building = 5,
    Car = 6,
    Pole = 7,
    Sign = 8,
    /// Trees and hedges.
    Vegetation = 9,
    /// Fences and low walls.
    Wall = 10,
    /// Overpass and bridge decks and their piers.
    Bridge = 11,
    /// Pedestrians and cyclists (with their bicycles).
    Person = 12,
}

impl SurfaceClass {
    pub const ALL: [SurfaceClass; 13] = [
        SurfaceClass::Sky,
        SurfaceClass::Road,
        SurfaceClass::LaneMarking,
        SurfaceClass::Sidewalk,
        SurfaceClass::Curb,
        SurfaceClass::Building,
        SurfaceClass::Car,
        SurfaceClass::Pole,
        SurfaceClass::Sign,
        SurfaceClass::Vegetation,
        SurfaceClass::Wall,
        SurfaceClass::Bridge,
        SurfaceClass::Person,
    ];

    /// True exactly for surfaces lying on the plane z = 0 (road, markings, sidewalk and the
    /// terrain beyond it). Curbs are raised and are not ground.
    pub fn is_ground(self) -> bool {
        matches!(self, SurfaceClass::Road | SurfaceClass::LaneMarking | SurfaceClass::Sidewalk)
    }

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            SurfaceClass::Sky => "sky",
            SurfaceClass::Road => "road",
            SurfaceClass::LaneMarking => "lane_marking",
            SurfaceClass::Sidewalk => "sidewalk",
            SurfaceClass::Curb => "curb",
            SurfaceClass::Building => "building",
            SurfaceClass::Car => "car",
            SurfaceClass::Pole => "pole",
            SurfaceClass::Sign => "sign",
            SurfaceClass::Vegetation => "vegetation",
            SurfaceClass::Wall => "wall",
            SurfaceClass::Bridge => "bridge",
            SurfaceClass::Person => "person",
        }
    }
}

/// The nearest surface along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the unit direction.
    pub t: f64,
    pub point_w: Point3<f64>,
    /// Unit surface normal facing the ray's origin side.
    pub normal_w: Vector3<f64>,
    pub class: SurfaceClass,
    /// Shaded colour in [0, 1].
    pub rgb: [f32; 3],
}

/// A pixel's hit and its depth (z in the camera frame), in f64.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelHit {
    pub hit: Hit,
    pub depth: f64,
}

/// One rendered camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderedFrame {
    /// Interleaved RGB8, row-major.
    pub rgb: Vec<u8>,
    /// z in the camera frame (m), 0 = sky.
    pub depth: DepthMap,
    /// [`SurfaceClass`] as `u8` per pixel, row-major.
    pub class: Vec<u8>,
}

/// How a moving car advances.
#[derive(Clone, Debug)]
enum Motion {
    /// `s(f) = s0 + v·f` (v < 0 for oncoming traffic).
    Constant { s0: f64, v: f64 },
    /// Ahead of the ego vehicle in its lane: `s(f) = s_ego(f) + gap(f)`.
    Lead { base: f64, amp: f64, g: Smooth },
}

/// Why a mover is there (the classic traffic or one of the style's features).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MoverRole {
    Classic,
    CloseLead,
    Queue,
    Beside,
    Extra,
}

/// A moving vehicle: its model, lateral offset from the centre line, direction and motion.
#[derive(Clone, Debug)]
struct Mover {
    model: VehicleModel,
    d: f64,
    /// +1 drives towards +s, −1 oncoming.
    dir: f64,
    motion: Motion,
    role: MoverRole,
}

/// A generated drive: the static world, the vehicle's trajectory, moving cars and illumination.
#[derive(Clone, Debug)]
pub struct Drive {
    params: DriveParams,
    curve: RoadCurve,
    layout: Layout,
    ego_s: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
    objects: Vec<Object>,
    /// World bounding box of each static object (a yaw frame and a local box) for screen culling.
    bounds: Vec<(Frame2, geom::Aabb)>,
    grid: Grid,
    movers: Vec<Mover>,
    /// `mover_frames[f·movers + i]`: pose of mover i at frame f.
    mover_frames: Vec<Frame2>,
    /// Sun, ambient light, per-frame brightness, sky, fog and shadow casters.
    light: lighting::Lighting,
}

impl Drive {
    pub fn params(&self) -> &DriveParams {
        &self.params
    }

    pub fn num_frames(&self) -> usize {
        self.poses.len()
    }

    /// Pose of the vehicle at `frame` (origin on the ground, pure yaw). Panics if `frame ≥ num_frames()`.
    pub fn world_from_vehicle(&self, frame: usize) -> Isometry3<f64> {
        self.poses[self.check_frame(frame)]
    }

    pub fn moving_car_count(&self) -> usize {
        self.movers.len()
    }

    /// Arc length of the road centre line abreast of the vehicle at `frame`.
    pub fn vehicle_arc_length(&self, frame: usize) -> f64 {
        self.ego_s[self.check_frame(frame)]
    }

    /// Ground-level centre of moving car `i` at `frame` and its heading (rad).
    pub fn moving_car_position(&self, frame: usize, i: usize) -> (Point3<f64>, f64) {
        let fr = self.mover_frames[self.check_frame(frame) * self.movers.len() + i];
        (Point3::new(fr.cx, fr.cy, 0.0), fr.s.atan2(fr.c))
    }

    /// Length, width and height (m) of moving vehicle `i`.
    pub fn moving_car_size_m(&self, i: usize) -> [f64; 3] {
        let m = &self.movers[i].model;
        [m.len, m.wid, m.height()]
    }

    /// Whether moving vehicle `i` is a heavy vehicle (van, box truck, bus, tractor-trailer).
    pub fn moving_car_is_heavy(&self, i: usize) -> bool {
        self.movers[i].model.heavy_kind().is_some()
    }

    /// The mover following close ahead in the ego lane (the style's stop-and-go lead), if any.
    pub fn close_lead(&self) -> Option<usize> {
        self.movers.iter().position(|m| m.role == MoverRole::CloseLead)
    }

    /// Unit vector towards the sun (world frame).
    pub fn sun_direction(&self) -> Vector3<f64> {
        let s = &self.light.sun;
        Vector3::new(s[0], s[1], s[2])
    }

    /// Lane width and the ego lane's lateral offset from the centre line (m, left positive).
    pub fn lane_geometry(&self) -> (f64, f64) {
        (self.layout.lane_w, self.layout.ego_d)
    }

    fn check_frame(&self, frame: usize) -> usize {
        assert!(frame < self.poses.len(), "frame {frame} out of range (drive has {} frames)", self.poses.len());
        frame
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_round_trip_and_ground_set() {
        for c in SurfaceClass::ALL {
            assert_eq!(SurfaceClass::from_u8(c as u8), Some(c));
        }
        let ground: Vec<_> = SurfaceClass::ALL.iter().filter(|c| c.is_ground()).collect();
        assert_eq!(ground, [&SurfaceClass::Road, &SurfaceClass::LaneMarking, &SurfaceClass::Sidewalk]);
        assert_eq!(SurfaceClass::Sky as u8, 0);
    }
    #[test]
    fn the_ground_classes_are_the_ones_groco_core_measures_the_attention_against() {
        let ground: Vec<u8> = SurfaceClass::ALL.iter().filter(|c| c.is_ground()).map(|&c| c as u8).collect();
        assert_eq!(ground, groco_core::kitti::GROUND_CLASS_IDS);
    }
}
