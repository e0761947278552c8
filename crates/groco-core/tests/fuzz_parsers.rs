//! Property tests: the text parsers (split lists, calibration `KEY: VALUES`, velodyne bytes) never
//! panic, on arbitrary input or on mutations of real lines, and round-trip valid input.

use std::path::Path;

use groco_core::kitti::calib::{KeyValues, KittiCalib};
use groco_core::kitti::{parse_split, parse_velodyne, Side};
use proptest::prelude::*;

const SPLIT_LINES: &str = "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n\
2011_09_26/2011_09_26_drive_0022_sync 473 r\n\
2011_09_29/2011_09_29_drive_0026_sync 1 2\n\
\n\
2011_10_03/2011_10_03_drive_0034_sync 0000004000 3\n";

const CAM_TO_CAM: &str = "calib_time: 09-Jan-2012 13:57:47\n\
corner_dist: 9.950000e-02\n\
S_rect_02: 1.242000e+03 3.750000e+02\n\
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\n\
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n";

const VELO_TO_CAM: &str = "calib_time: 15-Mar-2012 11:37:16\n\
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02\n\
T: -4.069766e-03 -7.631618e-02 -2.717806e-01\n\
delta_f: 0.000000e+00 0.000000e+00\n";

const OBJECT: &str =
    "P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03\n\
R0_rect: 1 0 0 0 1 0 0 0 1\n\
Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n\n";

/// Applies a list of (position, kind, char) edits: delete, insert or replace one character.
fn mutate(text: &str, edits: &[(usize, u8, char)]) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for &(pos, kind, c) in edits {
        let i = if chars.is_empty() { 0 } else { pos % (chars.len() + 1) };
        match kind % 3 {
            0 if i < chars.len() => {
                chars.remove(i);
            }
            1 => chars.insert(i, c),
            _ if i < chars.len() => chars[i] = c,
            _ => chars.push(c),
        }
    }
    chars.into_iter().collect()
}

/// Characters that matter to the parsers, plus arbitrary ones.
fn interesting_char() -> impl Strategy<Value = char> {
    prop_oneof![
        prop::sample::select(vec![
            ' ', '\t', '\n', '\r', ':', '/', '.', 'e', 'E', '+', '-', '0', '9', 'l', 'r', '2', '3', 'x', 'é', '\u{0}',
            '\u{feff}'
        ]),
        any::<char>(),
    ]
}

fn edits() -> impl Strategy<Value = Vec<(usize, u8, char)>> {
    prop::collection::vec((any::<usize>(), any::<u8>(), interesting_char()), 1..8)
}

/// Everything the calibration code does with a parsed file: must return, never panic.
fn exercise_calib(kv: &KeyValues, other: &KeyValues) {
    let _ = kv.numbers("P_rect_02", 12);
    if let Ok(c) = KittiCalib::from_raw(kv, other, Path::new("mem")) {
        let _ = c.image_from_velo(2);
        let _ = c.velo_from_image(2);
        let _ = c.image_size(2, None);
    }
    if let Ok(c) = KittiCalib::from_object(kv, Path::new("mem")) {
        let _ = c.image_from_velo(2);
        let _ = c.rect_cam_from_velo(2);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, .. ProptestConfig::default() })]

    #[test]
    fn split_parser_never_panics_on_arbitrary_text(text in any::<String>()) {
        let _ = parse_split(&text, Path::new("fuzz.txt"));
    }

    #[test]
    fn split_parser_never_panics_on_mutated_lines(e in edits()) {
        let text = mutate(SPLIT_LINES, &e);
        if let Ok(lines) = parse_split(&text, Path::new("fuzz.txt")) {
            for l in &lines {
                prop_assert!(l.line >= 1 && l.line <= text.lines().count());
                prop_assert!(!l.date().is_empty() && !l.date().contains('/'));
            }
        } else {
            let msg = parse_split(&text, Path::new("fuzz.txt")).unwrap_err().to_string();
            prop_assert!(msg.starts_with("fuzz.txt:"), "{}", msg);
        }
    }

    #[test]
    fn split_parser_round_trips_valid_lines(
        lines in prop::collection::vec(("[0-9_]{1,12}", "[A-Za-z0-9_]{1,30}", any::<u32>(), 0usize..12, prop::sample::select(vec!["l", "r", "2", "3"])), 0..20)
    ) {
        let text: String = lines.iter().map(|(d, r, f, pad, s)| format!("{d}/{r} {f:0pad$} {s}\n")).collect();
        let parsed = parse_split(&text, Path::new("t.txt")).unwrap();
        prop_assert_eq!(parsed.len(), lines.len());
        for (i, (p, (d, r, f, _, s))) in parsed.iter().zip(&lines).enumerate() {
            prop_assert_eq!(&p.drive, &format!("{d}/{r}"));
            prop_assert_eq!(p.frame, *f);
            prop_assert_eq!(p.side, Side::from_token(s).unwrap());
            prop_assert_eq!(p.line, i + 1);
        }
    }

    #[test]
    fn calib_parser_never_panics_on_arbitrary_text(text in any::<String>()) {
        if let Ok(kv) = KeyValues::parse(&text, Path::new("fuzz.txt")) {
            exercise_calib(&kv, &kv);
        }
    }

    #[test]
    fn calib_parser_never_panics_on_mutated_files(e in edits(), which in 0usize..3) {
        let base = [CAM_TO_CAM, VELO_TO_CAM, OBJECT][which];
        let text = mutate(base, &e);
        let v2c = KeyValues::parse(VELO_TO_CAM, Path::new("v2c.txt")).unwrap();
        match KeyValues::parse(&text, Path::new("fuzz.txt")) {
            Ok(kv) => exercise_calib(&kv, &v2c),
            Err(err) => {
                let msg = err.to_string();
                prop_assert!(msg.starts_with("fuzz.txt:"), "{}", msg);
            }
        }
    }

    #[test]
    fn velodyne_parser_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..100)) {
        match parse_velodyne(&bytes, Path::new("v.bin")) {
            Ok(p) => prop_assert_eq!(p.len() * 16, bytes.len()),
            Err(_) => prop_assert!(bytes.len() % 16 != 0),
        }
    }
}

#[test]
fn unmutated_fixtures_parse() {
    assert_eq!(parse_split(SPLIT_LINES, Path::new("s")).unwrap().len(), 4);
    let c2c = KeyValues::parse(CAM_TO_CAM, Path::new("c2c")).unwrap();
    let v2c = KeyValues::parse(VELO_TO_CAM, Path::new("v2c")).unwrap();
    assert_eq!(KittiCalib::from_raw(&c2c, &v2c, Path::new("raw")).unwrap().image_size(2, None).unwrap(), (1242, 375));
    assert!(KittiCalib::from_object(&KeyValues::parse(OBJECT, Path::new("o")).unwrap(), Path::new("o")).is_ok());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// The .npy reader never panics: arbitrary bytes after a valid magic, and mutated headers.
    #[test]
    fn npy_parser_never_panics(tail in prop::collection::vec(any::<u8>(), 0..200), header in any::<String>()) {
        let p = Path::new("f.npy");
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&tail);
        let _ = groco_core::io::npy::parse_npy(&b, p);
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(&tail);
        let _ = groco_core::io::npy::parse_npy(&b, p);
    }
}
