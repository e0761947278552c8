//! groco-synth: groco's own synthetic driving world, the instrument for training and checking
//! with known mounts and dense ground truth.
//!
//! [`world`] generates a procedural street (road with markings, curbs, sidewalks, building
//! facades, parked and moving cars, poles and signs) from a seed and ray-casts it fast enough to
//! render a KITTI-size frame with dense depth in tens of milliseconds. Frames, units and pixel
//! conventions: `docs/conventions.md` (world/vehicle: x forward, y left, z up; camera: x right,
//! y down, z forward).

pub mod lidar;
pub mod rig;
pub mod sensor;
pub mod style_file;
pub mod world;
pub mod writer;

pub use world::{Drive, DriveParams, Hit, PixelHit, RenderedFrame, SurfaceClass};
