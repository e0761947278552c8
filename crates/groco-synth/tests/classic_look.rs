//! The classic style reproduces groco's original world bit for bit: renders of a few drives hashed
//! before domain randomisation existed (commit 212332b) must not change.

use groco_core::geometry::{rot_x, Intrinsics};
use groco_synth::world::WorldStyle;
use groco_synth::{Drive, DriveParams};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

fn fnv(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
}

fn classic_hash(seed: u64) -> u64 {
    let k = Intrinsics { fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1242, height: 375 }
        .scaled_to(414, 125);
    let d = Drive::generate(&DriveParams { seed, frames: 30, moving_cars: Some(4), ..classic() });
    let axes = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0) * rot_x(0.0);
    let cam = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 1.65),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes)),
    );
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for f in [0, 13, 29] {
        let r = d.render(f, &(d.world_from_vehicle(f) * cam), &k);
        fnv(&mut h, &r.rgb);
        for z in &r.depth.data_m {
            fnv(&mut h, &z.to_le_bytes());
        }
        fnv(&mut h, &r.class);
    }
    h
}

fn classic() -> DriveParams {
    DriveParams { style: WorldStyle::classic(), ..Default::default() }
}

#[test]
fn the_classic_style_renders_the_original_world() {
    let got: Vec<u64> = [0, 5, 11].iter().map(|&s| classic_hash(s)).collect();
    println!("{got:#x?}");
    assert_eq!(got, GOLDEN);
}

const GOLDEN: [u64; 3] = [0x8014db6fc72231e3, 0x4931036423c49c1e, 0x9d9bf372dab629d5];
