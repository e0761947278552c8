//! Property tests: every parser a user's file reaches (split lists, calibration `KEY: VALUES`,
//! velodyne bytes, `camera.toml`, `.npy`, `.npz`, PNG/JPEG, DGP JSON) never panics, on arbitrary
//! input or on mutations of real files, never allocates beyond the documented limits, and the
//! text parsers round-trip valid input.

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

// ------------------------------------------------------------------------------------------------
// Every other parser a user's file reaches (issue #19): camera.toml, .npy headers, .npz archives,
// PNG/JPEG headers, DGP JSON — mutated byte-wise, truncated and with inflated header numbers.
// Never a panic, and the largest single allocation of each case stays within the documented
// limits (measured per thread by a counting allocator, so parallel tests do not interfere).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use groco_core::ddad::{read_lidar_npz, DdadScene};
use groco_core::geometry::CameraFile;
use groco_core::io::image::decode_image_rgb8;
use groco_core::io::npy::{encode_npy_f32, parse_npy, read_npz, MAX_NPY_ELEMENTS};
use groco_core::limits::{check_image_size, MAX_IMAGE_BYTES};

struct PerThreadLargest;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
}

unsafe impl GlobalAlloc for PerThreadLargest {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note(l.size());
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note(l.size());
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        note(new);
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static ALLOC: PerThreadLargest = PerThreadLargest;

/// Runs `f` and returns the largest single allocation it made on this thread (bytes).
fn largest_allocation(f: impl FnOnce()) -> usize {
    LARGEST.with(|l| l.set(0));
    f();
    LARGEST.with(|l| l.get())
}

const MIB: usize = 1 << 20;

const CAMERA_TOML: &str = "[intrinsics]\nfx = 721.5377\nfy = 721.5377\ncx = 609.5593\ncy = 172.854\n\
width = 1242\nheight = 375\n\n[mount]\nheight_m = 1.65\npitch_deg = 0.0\nroll_deg = 0.0\n";

/// Numbers that break naive size arithmetic.
fn inflated_number() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(vec![
            "0",
            "-1",
            "4294967295",
            "4294967296",
            "18446744073709551615",
            "18446744073709551616",
            "9223372036854775807",
            "1e308",
            "-1e308",
            "inf",
            "nan",
            "16385",
            "65536",
            "100000",
        ])
        .prop_map(str::to_string),
        any::<u64>().prop_map(|x| x.to_string()),
        any::<u32>().prop_map(|x| x.to_string()),
    ]
}

/// Replaces the `k`-th number (a run of ASCII digits) of `text` with `with`.
fn replace_number(text: &str, k: usize, with: &str) -> String {
    let b = text.as_bytes();
    let mut runs = vec![];
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit() {
            let s = i;
            while i < b.len() && b[i].is_ascii_digit() {
                i += 1;
            }
            runs.push((s, i));
        } else {
            i += 1;
        }
    }
    if runs.is_empty() {
        return text.to_string();
    }
    let (s, e) = runs[k % runs.len()];
    format!("{}{with}{}", &text[..s], &text[e..])
}

/// Byte-wise edits: (position, kind, byte) = delete, insert or replace; then an optional cut.
fn mutate_bytes(bytes: &[u8], edits: &[(usize, u8, u8)], cut: Option<usize>) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for &(pos, kind, x) in edits {
        let i = pos % (b.len() + 1);
        match kind % 3 {
            0 if i < b.len() => {
                b.remove(i);
            }
            1 => b.insert(i, x),
            _ if i < b.len() => b[i] = x,
            _ => b.push(x),
        }
    }
    if let Some(c) = cut {
        b.truncate(c % (b.len() + 1));
    }
    b
}

fn byte_edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    prop::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..6)
}

/// Byte edits confined to the first `span` bytes (a header).
fn header_edits(span: usize) -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    prop::collection::vec((0..span, any::<u8>(), any::<u8>()), 1..6)
}

fn npz_bytes(members: &[(&str, Vec<u8>)], deflate: bool) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let method = if deflate { zip::CompressionMethod::Deflated } else { zip::CompressionMethod::Stored };
    for (name, bytes) in members {
        z.start_file(*name, zip::write::FileOptions::default().compression_method(method)).unwrap();
        std::io::Write::write_all(&mut z, bytes).unwrap();
    }
    z.finish().unwrap().into_inner()
}

fn small_png() -> Vec<u8> {
    let rgb: Vec<u8> = (0..16 * 8 * 3).map(|i| (i * 7 % 251) as u8).collect();
    groco_core::io::png::encode_rgb8_png(Path::new("s.png"), 16, 8, &rgb).unwrap()
}

fn small_jpeg() -> Vec<u8> {
    let rgb: Vec<u8> = (0..16 * 8 * 3).map(|i| (i * 7 % 251) as u8).collect();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode(&rgb, 16, 8, image::ExtendedColorType::Rgb8)
        .unwrap();
    out
}

/// The PNG CRC-32 (ISO 3309), so that a forged IHDR is read rather than rejected by its CRC.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

fn shared(rel: &str) -> std::path::PathBuf {
    groco_core::testing::shared_data().join(rel)
}

const DDAD_SCENE: &str = "ddad_dgp_sample/scene_01/scene_a8dc5ed1da0923563f85ea129f0e0a83e7fe1867.json";
const DDAD_CALIB: &str = "ddad_dgp_sample/scene_01/calibration/c0e1a6f1c439b282be0066d8dfcad9dd54782030.json";

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, .. ProptestConfig::default() })]

    #[test]
    fn camera_file_parser_never_panics_on_mutated_files(e in edits(), k in any::<usize>(), n in inflated_number()) {
        for text in [mutate(CAMERA_TOML, &e), replace_number(CAMERA_TOML, k, &n)] {
            let big = largest_allocation(|| match CameraFile::parse(&text, Path::new("cam.toml")) {
                Ok(c) => {
                    let k = c.intrinsics;
                    assert!(check_image_size(k.width, k.height, "x").is_ok());
                    let _ = c.camera().ground_prior_at(8, 4, groco_core::PixelAlignment::Groco, None);
                }
                Err(err) => assert!(err.to_string().starts_with("cam.toml: "), "{err}"),
            });
            prop_assert!(big < MIB, "{} bytes", big);
        }
    }

    #[test]
    fn calib_parser_never_panics_on_inflated_numbers(k in any::<usize>(), n in inflated_number(), which in 0usize..3) {
        let base = [CAM_TO_CAM, VELO_TO_CAM, OBJECT][which];
        let text = replace_number(base, k, &n);
        let v2c = KeyValues::parse(VELO_TO_CAM, Path::new("v2c.txt")).unwrap();
        let big = largest_allocation(|| {
            if let Ok(kv) = KeyValues::parse(&text, Path::new("fuzz.txt")) {
                exercise_calib(&kv, &v2c);
                if let Ok(c) = KittiCalib::from_raw(&kv, &v2c, Path::new("mem")) {
                    let size = c.image_size(2, None).unwrap();
                    assert!(check_image_size(size.0, size.1, "x").is_ok());
                }
            }
        });
        prop_assert!(big < MIB, "{} bytes", big);
    }

    #[test]
    fn npy_parser_bounds_inflated_shapes(dims in prop::collection::vec(inflated_number(), 0..4), descr in prop::sample::select(vec!["<f4", "<f8", "<u2", "|u1", ">f4", "<i8"]), body in 0usize..512) {
        let header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({}), }}\n", dims.join(", "));
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend(std::iter::repeat_n(0u8, body));
        let mut result = None;
        let big = largest_allocation(|| result = Some(parse_npy(&b, Path::new("f.npy"))));
        if let Some(Ok(a)) = result {
            // Every element read is backed by at least one byte of the body.
            prop_assert!(a.data.len() <= MAX_NPY_ELEMENTS && a.data.len() <= body);
        }
        prop_assert!(big < MIB, "{} bytes", big);
    }

    #[test]
    fn npy_parser_never_panics_on_a_mutated_real_header(e in header_edits(128), cut in prop::option::of(0usize..4096)) {
        let real = npy_fixture();
        let b = mutate_bytes(&real[..4096], &e, cut);
        let big = largest_allocation(|| {
            if let Err(err) = parse_npy(&b, Path::new("gt.npy")) {
                assert!(err.to_string().starts_with("gt.npy"), "{err}");
            }
        });
        prop_assert!(big < 4 * MIB, "{} bytes", big);
    }

    #[test]
    fn image_decoder_never_panics_on_mutated_files(e in byte_edits(), cut in prop::option::of(any::<usize>()), which in 0usize..3) {
        let base = match which {
            0 => small_png(),
            1 => small_jpeg(),
            _ => std::fs::read(shared("groco_example/ground.png")).unwrap(),
        };
        let b = mutate_bytes(&base, &e, cut);
        let big = largest_allocation(|| {
            if let Err(err) = decode_image_rgb8(&b, Path::new("img.png")) {
                assert!(err.to_string().starts_with("img.png: "), "{err}");
            }
        });
        prop_assert!(big as u64 <= MAX_IMAGE_BYTES, "{} bytes", big);
    }

    #[test]
    fn image_decoder_bounds_inflated_header_sizes(w in inflated_number(), h in inflated_number(), jpeg in any::<bool>()) {
        let (w, h) = (w.parse::<u64>().unwrap_or(7) as u32, h.parse::<u64>().unwrap_or(7) as u32);
        let b = if jpeg {
            // SOF0: FF C0 len(2) precision(1) height(2) width(2).
            let mut b = small_jpeg();
            let sof = (2..b.len() - 1).find(|&i| b[i] == 0xFF && b[i + 1] == 0xC0).unwrap();
            b[sof + 5..sof + 7].copy_from_slice(&(h as u16).to_be_bytes());
            b[sof + 7..sof + 9].copy_from_slice(&(w as u16).to_be_bytes());
            b
        } else {
            let mut b = small_png();
            b[16..20].copy_from_slice(&w.to_be_bytes());
            b[20..24].copy_from_slice(&h.to_be_bytes());
            let crc = crc32(&b[12..29]);
            b[29..33].copy_from_slice(&crc.to_be_bytes());
            b
        };
        let mut result = None;
        let big = largest_allocation(|| result = Some(decode_image_rgb8(&b, Path::new("claim.png"))));
        if let Some(Ok(img)) = result {
            prop_assert!(check_image_size(img.width, img.height, "x").is_ok());
        }
        prop_assert!(big as u64 <= MAX_IMAGE_BYTES, "{} bytes", big);
    }
}

fn npy_fixture() -> Vec<u8> {
    std::fs::read(shared("kitti_object_000114/000114_md2gt_cam2_veldepthFalse.npy")).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, failure_persistence: None, .. ProptestConfig::default() })]

    #[test]
    fn npz_reader_never_panics_on_mutated_archives(e in byte_edits(), cut in prop::option::of(any::<usize>()), deflate in any::<bool>(), n in inflated_number()) {
        let sweep = encode_npy_f32(&[3, 4], &[1., 2., 3., 0.5, 4., 5., 6., 0.5, 7., 8., 9., 0.5]);
        // The same sweep under a header announcing `n` points.
        let header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({n}, 4), }}\n");
        let mut inflated = b"\x93NUMPY\x01\x00".to_vec();
        inflated.extend_from_slice(&(header.len() as u16).to_le_bytes());
        inflated.extend_from_slice(header.as_bytes());
        inflated.extend_from_slice(&sweep[10 + u16::from_le_bytes([sweep[8], sweep[9]]) as usize..]);
        let dir = tempfile::tempdir().unwrap();
        for (i, bytes) in [
            mutate_bytes(&npz_bytes(&[("data.npy", sweep.clone())], deflate), &e, cut),
            npz_bytes(&[("data.npy", inflated)], deflate),
        ]
        .into_iter()
        .enumerate()
        {
            let p = dir.path().join(format!("s{i}.npz"));
            std::fs::write(&p, &bytes).unwrap();
            let big = largest_allocation(|| {
                if let Err(err) = read_lidar_npz(&p) {
                    assert!(err.to_string().contains(&format!("s{i}.npz")), "{err}");
                }
                let _ = read_npz(&p, "data");
            });
            prop_assert!(big < 4 * MIB, "{} bytes", big);
        }
    }

    #[test]
    fn dgp_json_reader_never_panics_on_mutated_files(e in byte_edits(), cut in prop::option::of(any::<usize>()), k in any::<usize>(), n in inflated_number(), calib in any::<bool>()) {
        let dir = tempfile::tempdir().unwrap();
        let scene = dir.path().join("scene.json");
        let cal_dir = dir.path().join("calibration");
        std::fs::create_dir(&cal_dir).unwrap();
        let cal = cal_dir.join(Path::new(DDAD_CALIB).file_name().unwrap());
        let (scene_text, cal_text) = (std::fs::read(shared(DDAD_SCENE)).unwrap(), std::fs::read(shared(DDAD_CALIB)).unwrap());
        let (target, text, other, other_text) =
            if calib { (&cal, &cal_text, &scene, &scene_text) } else { (&scene, &scene_text, &cal, &cal_text) };
        std::fs::write(other, other_text).unwrap();
        for bytes in [mutate_bytes(text, &e, cut), replace_number(&String::from_utf8_lossy(text), k, &n).into_bytes()] {
            std::fs::write(target, &bytes).unwrap();
            let big = largest_allocation(|| match DdadScene::load(&scene) {
                Ok(s) => {
                    for c in s.cameras.values() {
                        assert!(check_image_size(c.intrinsics.width, c.intrinsics.height, "x").is_ok());
                        let _ = groco_core::ddad::ground_prior_for(c, 16, 8, &Default::default());
                    }
                }
                Err(err) => {
                    let msg = err.to_string();
                    assert!(msg.contains("scene.json") || msg.contains(".json"), "{msg}");
                }
            });
            prop_assert!(big < 4 * MIB, "{} bytes", big);
        }
    }
}
