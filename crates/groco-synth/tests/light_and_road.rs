//! Road surface, light and weather styles change colours only: sun shadows darken the ground next
//! to buildings at low sun without touching depth, drives without markings have no marking pixels,
//! fog takes the contrast out of distant surfaces, and styled renders are deterministic.

use groco_core::geometry::Intrinsics;
use groco_synth::world::WorldStyle;
use groco_synth::{Drive, DriveParams, RenderedFrame, SurfaceClass};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

fn small() -> Intrinsics {
    Intrinsics { fx: 721.5377, fy: 721.5377, cx: 609.5593, cy: 172.854, width: 1242, height: 375 }.scaled_to(414, 125)
}

fn vehicle_from_cam() -> Isometry3<f64> {
    let axes = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 1.65),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes)),
    )
}

fn drive(seed: u64, style: WorldStyle) -> Drive {
    Drive::generate(&DriveParams { seed, frames: 30, moving_cars: Some(3), style, ..Default::default() })
}

fn render(d: &Drive, f: usize, k: &Intrinsics) -> RenderedFrame {
    d.render(f, &(d.world_from_vehicle(f) * vehicle_from_cam()), k)
}

fn grey(rgb: &[u8], i: usize) -> f64 {
    (rgb[3 * i] as f64 + rgb[3 * i + 1] as f64 + rgb[3 * i + 2] as f64) / 3.0
}

fn same_geometry(a: &RenderedFrame, b: &RenderedFrame, what: &str) {
    assert!(a.class == b.class, "{what}: classes differ");
    assert!(
        a.depth.data_m.iter().zip(&b.depth.data_m).all(|(x, y)| x.to_bits() == y.to_bits()),
        "{what}: depth differs"
    );
}

/// The classic world with a low sun and shadows.
fn low_sun_shadows() -> WorldStyle {
    let mut s = WorldStyle::classic();
    s.light.sun_elevation_deg = (25.0, 30.0);
    s.light.shadows = true;
    s
}

#[test]
fn shadows_darken_the_ground_next_to_buildings_and_leave_depth_alone() {
    let k = small();
    let (mut shadowed, mut lit) = (Vec::new(), Vec::new());
    let mut by_building = 0;
    for seed in [0u64, 3, 8] {
        let (d, plain) = (drive(seed, low_sun_shadows()), drive(seed, WorldStyle::classic()));
        let f = 12;
        let pose = d.world_from_vehicle(f) * vehicle_from_cam();
        let r = render(&d, f, &k);
        same_geometry(&r, &render(&plain, f, &k), "shadows on/off");
        let sun = d.sun_direction();
        for v in (0..k.height).step_by(2) {
            for u in (0..k.width).step_by(2) {
                let i = v * k.width + u;
                if r.class[i] != SurfaceClass::Road as u8 {
                    continue;
                }
                let p = d.cast_pixel(f, &pose, &k, u as f64, v as f64).expect("road pixel hits");
                // Whether the sun is blocked, by an independent cast from the ground point.
                let o = p.hit.point_w + sun * 1e-3;
                match d.cast(f, &o, &sun, 1e-3, 1e4) {
                    Some(h) => {
                        shadowed.push(grey(&r.rgb, i));
                        by_building += (h.class == SurfaceClass::Building) as usize;
                    }
                    None => lit.push(grey(&r.rgb, i)),
                }
            }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    eprintln!(
        "road samples: {} shadowed ({by_building} by buildings), mean grey {:.1}; {} lit, {:.1}",
        shadowed.len(),
        mean(&shadowed),
        lit.len(),
        mean(&lit)
    );
    assert!(shadowed.len() > 200 && lit.len() > 200, "{} shadowed, {} lit", shadowed.len(), lit.len());
    assert!(by_building > shadowed.len() / 3, "few shadows from buildings: {by_building}");
    assert!(mean(&shadowed) < 0.8 * mean(&lit), "shadowed {} vs lit {}", mean(&shadowed), mean(&lit));
}

#[test]
fn light_and_road_styles_change_colours_only() {
    let k = small();
    let mut styles = Vec::new();
    let mut s = WorldStyle::classic();
    s.road.cobble_prob = 1.0;
    s.road.patches_per_100m = (20.0, 20.0);
    s.road.puddles_per_100m = (20.0, 20.0);
    s.road.asphalt_tone = (0.7, 0.7);
    styles.push(("cobbles, patches, puddles", s));
    let mut s = low_sun_shadows();
    s.road.patches_per_100m = (20.0, 20.0);
    s.road.puddles_per_100m = (20.0, 20.0);
    styles.push(("shadows, patches, puddles", s));
    for (name, p) in [("overcast", 0), ("fog", 1), ("dusk", 2)] {
        let mut s = WorldStyle::classic();
        s.light.shadows = true;
        match p {
            0 => s.light.overcast_prob = 1.0,
            1 => s.light.fog_prob = 1.0,
            _ => s.light.dusk_prob = 1.0,
        }
        styles.push((name, s));
    }
    for seed in [1u64, 4] {
        let plain = render(&drive(seed, WorldStyle::classic()), 7, &k);
        for (name, s) in &styles {
            let r = render(&drive(seed, s.clone()), 7, &k);
            same_geometry(&r, &plain, name);
            let differ = r.rgb.iter().zip(&plain.rgb).filter(|(a, b)| a != b).count();
            assert!(differ > r.rgb.len() / 50, "{name}, seed {seed}: only {differ} bytes differ");
        }
    }
}

#[test]
fn drives_without_markings_have_no_marking_pixels() {
    let k = small();
    let mut s = WorldStyle::classic();
    s.road.no_markings_prob = 1.0;
    let mut had = 0;
    for seed in 0..4u64 {
        let (bare, plain) = (drive(seed, s.clone()), drive(seed, WorldStyle::classic()));
        for f in [0, 20] {
            let (a, b) = (render(&bare, f, &k), render(&plain, f, &k));
            assert!(!a.class.contains(&(SurfaceClass::LaneMarking as u8)), "seed {seed} frame {f}");
            had += b.class.iter().filter(|&&c| c == SurfaceClass::LaneMarking as u8).count();
            // Markings became road; nothing else changed.
            for (i, (&ca, &cb)) in a.class.iter().zip(&b.class).enumerate() {
                let expect = if cb == SurfaceClass::LaneMarking as u8 { SurfaceClass::Road as u8 } else { cb };
                assert_eq!(ca, expect, "seed {seed} frame {f} pixel {i}");
            }
            assert!(a.depth == b.depth);
        }
    }
    assert!(had > 100, "the classic drives have only {had} marking pixels");
}

#[test]
fn fog_lowers_the_contrast_at_distance() {
    let k = small();
    let mut clear = WorldStyle::classic();
    clear.light.overcast_prob = 1.0;
    let mut foggy = clear.clone();
    foggy.light.fog_prob = 1.0;
    foggy.light.fog_visibility_m = (120.0, 120.0);
    let std_in = |r: &RenderedFrame, lo: f32, hi: f32| {
        let g: Vec<f64> = (0..r.class.len())
            .filter(|&i| r.depth.data_m[i] >= lo && r.depth.data_m[i] < hi)
            .map(|i| grey(&r.rgb, i))
            .collect();
        let m = g.iter().sum::<f64>() / g.len().max(1) as f64;
        ((g.iter().map(|x| (x - m).powi(2)).sum::<f64>() / g.len().max(1) as f64).sqrt(), g.len())
    };
    for seed in [2u64, 5] {
        let (a, b) = (render(&drive(seed, clear.clone()), 4, &k), render(&drive(seed, foggy.clone()), 4, &k));
        same_geometry(&a, &b, "fog");
        let ((near_a, n1), (near_b, _)) = (std_in(&a, 3.0, 12.0), std_in(&b, 3.0, 12.0));
        let ((far_a, n2), (far_b, _)) = (std_in(&a, 60.0, 1e4), std_in(&b, 60.0, 1e4));
        eprintln!(
            "seed {seed}: grey std near {near_a:.1} → {near_b:.1} ({n1} px), far {far_a:.1} → {far_b:.1} ({n2} px)"
        );
        assert!(n1 > 500 && n2 > 100);
        assert!(near_b > 0.6 * near_a, "near contrast lost: {near_a} → {near_b}");
        assert!(far_b < 0.35 * far_a, "far contrast kept: {far_a} → {far_b}");
        // The sky at the horizon is the fog's colour: the sky's spread shrinks too.
        let sky = |r: &RenderedFrame| std_in(r, -1.0, 1e-9).0;
        assert!(sky(&b) < sky(&a), "sky contrast: {} → {}", sky(&a), sky(&b));
    }
}

#[test]
fn varied_renders_are_deterministic() {
    let k = small();
    // Styles with every road and light feature on (fog separately: it turns the sun off).
    let mut all = WorldStyle::varied();
    all.light.overcast_prob = 0.0;
    all.light.fog_prob = 0.0;
    all.light.dusk_prob = 0.0;
    all.road.cobble_prob = 1.0;
    all.road.patches_per_100m = (10.0, 10.0);
    all.road.puddles_per_100m = (10.0, 10.0);
    let mut fog = WorldStyle::varied();
    fog.light.fog_prob = 1.0;
    fog.light.dusk_prob = 1.0;
    for (seed, style) in [(3u64, WorldStyle::varied()), (6, all), (9, fog)] {
        let p = DriveParams { seed, frames: 20, moving_cars: Some(3), style, ..Default::default() };
        let (a, b) = (Drive::generate(&p), Drive::generate(&p));
        for f in [0, 13] {
            assert!(render(&a, f, &k) == render(&b, f, &k), "seed {seed} frame {f}");
        }
        let pose = a.world_from_vehicle(5) * vehicle_from_cam();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| a.render(5, &pose, &k));
        let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(|| a.render(5, &pose, &k));
        assert!(one == three, "seed {seed}: render depends on the thread count");
        // The single-pixel path shades as the renderer does (shadows and fog included).
        for (u, v) in [(10usize, 100usize), (200, 70), (300, 110), (400, 60), (207, 64)] {
            let i = v * k.width + u;
            match a.cast_pixel(5, &pose, &k, u as f64, v as f64) {
                None => assert_eq!(one.class[i], 0),
                Some(p) => {
                    let rgb = p.hit.rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
                    assert_eq!(&one.rgb[3 * i..3 * i + 3], &rgb, "seed {seed} pixel ({u}, {v})");
                }
            }
        }
    }
}
