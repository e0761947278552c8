//! Image reading (PNG/JPEG, every channel layout), the two RGB resizes, PLY writing/reading and
//! depth → point-cloud back-projection (the pieces of `groco infer`'s outputs).

use std::path::{Path, PathBuf};

use groco_core::geometry::ground::{ground_prior, plane_ground_form, GroundOptions};
use groco_core::geometry::pointcloud::{depth_to_points, PointCloudError, DEFAULT_GREY};
use groco_core::geometry::Rgb8;
use groco_core::geometry::{CameraMount, Intrinsics};
use groco_core::io::image::{read_image_rgb8, resize_rgb8_antialiased, resize_rgb8_bilinear, ImageError};
use groco_core::io::ply::{ply_header, write_ply, PlyError};
use groco_core::DepthMap;
use nalgebra::{Matrix3, Vector3};

// ---------------------------------------------------------------------------------------------
// helpers

fn png_bytes(w: u32, h: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(color);
        enc.set_depth(depth);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(data).unwrap();
    }
    out
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn jpeg_bytes(w: u32, h: u32, data: &[u8], color: image::ExtendedColorType) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95).encode(data, w, h, color).unwrap();
    out
}

/// A smooth RGB test pattern (gradients), `w`×`h`.
fn gradient(w: usize, h: usize) -> Rgb8 {
    let mut data = Vec::with_capacity(w * h * 3);
    for v in 0..h {
        for u in 0..w {
            data.push((u * 255 / (w - 1)) as u8);
            data.push((v * 255 / (h - 1)) as u8);
            data.push(((u + v) * 127 / (w + h - 2)) as u8 + 64);
        }
    }
    Rgb8 { width: w, height: h, data }
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// A PNG signature and an IHDR chunk (valid CRC) claiming `w`×`h` RGBA 8-bit, and no data.
fn png_header_only(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 6, 0, 0, 0]);
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    out.extend_from_slice(&13u32.to_be_bytes());
    out.extend_from_slice(&ihdr);
    out.extend_from_slice(&crc32(&ihdr).to_be_bytes());
    out
}

fn err_string<T: std::fmt::Debug, E: std::fmt::Display>(r: Result<T, E>) -> String {
    r.unwrap_err().to_string()
}

// ---------------------------------------------------------------------------------------------
// reading images

#[test]
fn png_layouts_decode_to_rgb8() {
    let dir = tempfile::tempdir().unwrap();
    use png::{BitDepth as B, ColorType as C};
    type Case = (&'static str, C, B, Vec<u8>, Vec<u8>);
    let cases: Vec<Case> = vec![
        ("grey8", C::Grayscale, B::Eight, vec![0, 77], vec![0, 0, 0, 77, 77, 77]),
        ("greya8", C::GrayscaleAlpha, B::Eight, vec![10, 0, 200, 255], vec![10, 10, 10, 200, 200, 200]),
        ("rgb8", C::Rgb, B::Eight, vec![1, 2, 3, 250, 251, 252], vec![1, 2, 3, 250, 251, 252]),
        // Alpha 0 and 128 must not darken the colour (not premultiplied).
        ("rgba8", C::Rgba, B::Eight, vec![200, 100, 50, 0, 9, 8, 7, 128], vec![200, 100, 50, 9, 8, 7]),
        // 16-bit: the high byte (0x12ff -> 0x12, 0xab00 -> 0xab).
        ("grey16", C::Grayscale, B::Sixteen, vec![0x12, 0xff, 0xab, 0x00], vec![0x12, 0x12, 0x12, 0xab, 0xab, 0xab]),
        (
            "greya16",
            C::GrayscaleAlpha,
            B::Sixteen,
            vec![0x40, 0x80, 0, 0, 0xff, 0xff, 0x12, 0x34],
            vec![0x40, 0x40, 0x40, 0xff, 0xff, 0xff],
        ),
        (
            "rgb16",
            C::Rgb,
            B::Sixteen,
            vec![0x01, 0xff, 0x02, 0x00, 0x03, 0x80, 0xfe, 0x01, 0xfd, 0x02, 0xfc, 0x03],
            vec![1, 2, 3, 0xfe, 0xfd, 0xfc],
        ),
        (
            "rgba16",
            C::Rgba,
            B::Sixteen,
            vec![0x10, 0, 0x20, 0, 0x30, 0, 0, 0, 0x40, 1, 0x50, 1, 0x60, 1, 0xff, 0xff],
            vec![0x10, 0x20, 0x30, 0x40, 0x50, 0x60],
        ),
    ];
    for (name, color, depth, data, expected) in cases {
        let p = write(dir.path(), &format!("{name}.png"), &png_bytes(2, 1, color, depth, &data));
        let img = read_image_rgb8(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((img.width, img.height), (2, 1), "{name}");
        assert_eq!(img.data, expected, "{name}");
    }
}

#[test]
fn palette_and_low_bit_depth_png_are_expanded() {
    let dir = tempfile::tempdir().unwrap();
    // 1-bit grey: 0b1010_0000 -> white, black, white, black.
    let p =
        write(dir.path(), "g1.png", &png_bytes(4, 1, png::ColorType::Grayscale, png::BitDepth::One, &[0b1010_0000]));
    assert_eq!(read_image_rgb8(&p).unwrap().data, [255, 255, 255, 0, 0, 0, 255, 255, 255, 0, 0, 0]);
    // Palette.
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 2, 1);
        enc.set_color(png::ColorType::Indexed);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_palette(vec![10, 20, 30, 40, 50, 60]);
        enc.write_header().unwrap().write_image_data(&[1, 0]).unwrap();
    }
    let p = write(dir.path(), "pal.png", &out);
    assert_eq!(read_image_rgb8(&p).unwrap().data, [40, 50, 60, 10, 20, 30]);
}

#[test]
fn jpeg_round_trips_approximately() {
    let dir = tempfile::tempdir().unwrap();
    let src = gradient(64, 48);
    let p = write(dir.path(), "a.jpg", &jpeg_bytes(64, 48, &src.data, image::ExtendedColorType::Rgb8));
    let img = read_image_rgb8(&p).unwrap();
    assert_eq!((img.width, img.height), (64, 48));
    let mae =
        img.data.iter().zip(&src.data).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>() / src.data.len() as f64;
    assert!(mae < 3.0, "JPEG mean abs error {mae}");

    // A grey JPEG comes back with three equal channels.
    let grey: Vec<u8> = (0..32 * 16).map(|i| (i % 32 * 8) as u8).collect();
    let p = write(dir.path(), "g.jpeg", &jpeg_bytes(32, 16, &grey, image::ExtendedColorType::L8));
    let img = read_image_rgb8(&p).unwrap();
    assert_eq!((img.width, img.height), (32, 16));
    for (px, g) in img.data.chunks_exact(3).zip(&grey) {
        assert!(px[0] == px[1] && px[1] == px[2]);
        assert!((px[0] as i32 - *g as i32).abs() <= 12, "{} vs {g}", px[0]);
    }
}

#[test]
fn format_comes_from_the_content_not_the_extension() {
    let dir = tempfile::tempdir().unwrap();
    let png =
        write(dir.path(), "really_png.jpg", &png_bytes(1, 1, png::ColorType::Rgb, png::BitDepth::Eight, &[5, 6, 7]));
    assert_eq!(read_image_rgb8(&png).unwrap().data, [5, 6, 7]);
    let src = gradient(16, 8);
    let jpg = write(dir.path(), "really_jpeg.png", &jpeg_bytes(16, 8, &src.data, image::ExtendedColorType::Rgb8));
    assert_eq!(read_image_rgb8(&jpg).unwrap().width, 16);
    let noext = write(dir.path(), "noext", &png_bytes(1, 1, png::ColorType::Grayscale, png::BitDepth::Eight, &[3]));
    assert_eq!(read_image_rgb8(&noext).unwrap().data, [3, 3, 3]);
}

#[test]
fn bad_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = png_bytes(64, 64, png::ColorType::Rgb, png::BitDepth::Eight, &gradient(64, 64).data);

    let missing = dir.path().join("missing.png");
    let e = read_image_rgb8(&missing).unwrap_err();
    assert!(matches!(e, ImageError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("missing.png"), "{e}");

    let text = write(dir.path(), "notes.png", b"hello, this is not an image\n");
    let e = read_image_rgb8(&text).unwrap_err();
    assert!(matches!(e, ImageError::UnknownFormat { .. }), "{e:?}");
    assert!(e.to_string().contains("notes.png") && e.to_string().contains("not a PNG or JPEG"), "{e}");

    let empty = write(dir.path(), "empty.jpg", b"");
    assert!(err_string(read_image_rgb8(&empty)).contains("empty file"));

    let truncated = write(dir.path(), "cut.png", &good[..good.len() / 2]);
    let e = read_image_rgb8(&truncated).unwrap_err();
    assert!(matches!(e, ImageError::Decode { format: "PNG", .. }), "{e:?}");
    assert!(e.to_string().contains("cut.png"), "{e}");

    // Signature, then garbage.
    let mut garbage = b"\x89PNG\r\n\x1a\n".to_vec();
    garbage.extend_from_slice(&[0x5a; 100]);
    let g = write(dir.path(), "garbage.png", &garbage);
    assert!(matches!(read_image_rgb8(&g).unwrap_err(), ImageError::Decode { .. }));

    // A JPEG cut in its entropy-coded data (which the decoder alone would fill with grey).
    let src = gradient(64, 48);
    let jpg = jpeg_bytes(64, 48, &src.data, image::ExtendedColorType::Rgb8);
    let j = write(dir.path(), "cut.jpg", &jpg[..jpg.len() * 3 / 4]);
    let e = read_image_rgb8(&j).unwrap_err();
    assert!(matches!(e, ImageError::Decode { format: "JPEG", .. }), "{e:?}");
    assert!(e.to_string().contains("cut.jpg") && e.to_string().contains("truncated"), "{e}");
    // Trailing bytes after a complete JPEG are fine.
    let j = write(dir.path(), "trailer.jpg", &[&jpg[..], b"\0\0trailer"].concat());
    assert_eq!(read_image_rgb8(&j).unwrap().width, 64);

    // A JPEG start-of-image marker and nothing else.
    let j = write(dir.path(), "soi.jpg", &[0xFF, 0xD8, 0xFF, 0xE0, 0, 0x10]);
    let e = read_image_rgb8(&j).unwrap_err();
    assert!(matches!(e, ImageError::Decode { format: "JPEG", .. }), "{e:?}");
    assert!(e.to_string().contains("soi.jpg"));

    // A directory.
    assert!(matches!(read_image_rgb8(dir.path()).unwrap_err(), ImageError::Io { .. }));
}

#[test]
fn absurd_and_zero_dimensions_are_rejected_without_allocating() {
    let dir = tempfile::tempdir().unwrap();
    // 100000 x 100000 RGBA = 40 GB claimed by a valid header.
    let huge = write(dir.path(), "huge.png", &png_header_only(100_000, 100_000));
    let e = read_image_rgb8(&huge).unwrap_err();
    assert!(e.to_string().contains("huge.png"), "{e}");
    for (w, h) in [(0, 10), (10, 0), (0, 0)] {
        let p = write(dir.path(), "zero.png", &png_header_only(w, h));
        let e = read_image_rgb8(&p).unwrap_err();
        assert!(e.to_string().contains("zero.png"), "{e}");
    }
}

#[test]
fn every_truncation_and_corruption_is_handled_without_panicking() {
    let dir = tempfile::tempdir().unwrap();
    let src = gradient(24, 16);
    let files = [
        ("p.png", png_bytes(24, 16, png::ColorType::Rgb, png::BitDepth::Eight, &src.data)),
        ("j.jpg", jpeg_bytes(24, 16, &src.data, image::ExtendedColorType::Rgb8)),
    ];
    for (name, bytes) in &files {
        let p = dir.path().join(name);
        for cut in 0..bytes.len() {
            std::fs::write(&p, &bytes[..cut]).unwrap();
            match read_image_rgb8(&p) {
                // A PNG is only accepted when nothing but (part of) its final 12-byte IEND chunk
                // is missing, and then its pixels are complete; a cut JPEG is always an error.
                Ok(img) => {
                    assert!(name.ends_with(".png"), "truncated JPEG at {cut}/{} accepted", bytes.len());
                    assert!(cut >= bytes.len() - 12, "truncated PNG at {cut}/{} accepted", bytes.len());
                    assert_eq!(img, src);
                }
                Err(e) => assert!(e.to_string().contains(name), "{e}"),
            }
        }
        // Single-byte corruptions throughout the file.
        for i in (0..bytes.len()).step_by(7) {
            let mut b = bytes.clone();
            b[i] ^= 0xA5;
            std::fs::write(&p, &b).unwrap();
            if let Ok(img) = read_image_rgb8(&p) {
                assert_eq!(img.data.len(), img.width * img.height * 3);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// resizing

#[test]
fn bilinear_known_values_and_identity() {
    // 2x1 -> 4x1 with pixel-area alignment: [a, .75a+.25b, .25a+.75b, b] per channel.
    let img = Rgb8 { width: 2, height: 1, data: vec![0, 100, 200, 200, 20, 0] };
    let r = resize_rgb8_bilinear(&img, 4, 1);
    assert_eq!((r.width, r.height), (4, 1));
    assert_eq!(r.data, vec![0, 100, 200, 50, 80, 150, 150, 40, 50, 200, 20, 0]);
    assert_eq!(resize_rgb8_bilinear(&img, 2, 1), img);
    // Same values as DepthMap::resized_bilinear on one channel.
    let src = gradient(13, 7);
    let r = resize_rgb8_bilinear(&src, 29, 4);
    let ch0 =
        DepthMap::from_vec(13, 7, src.data.iter().step_by(3).map(|&x| x as f32).collect()).resized_bilinear(29, 4);
    for (a, b) in r.data.iter().step_by(3).zip(&ch0.data_m) {
        assert_eq!(*a, (b + 0.5).floor() as u8);
    }
}

#[test]
fn constant_images_stay_constant() {
    let img = Rgb8 { width: 37, height: 11, data: [7u8, 130, 255].repeat(37 * 11) };
    for (w, h) in [(1, 1), (5, 3), (37, 11), (80, 40), (6, 2), (100, 7)] {
        for r in [resize_rgb8_bilinear(&img, w, h), resize_rgb8_antialiased(&img, w, h)] {
            assert_eq!((r.width, r.height), (w, h));
            assert_eq!(r.data, [7u8, 130, 255].repeat(w * h), "{w}x{h}");
        }
    }
}

#[test]
fn antialiased_known_values() {
    // 8 -> 4 (s = 2): PIL's triangle spans 4 taps with weights [1, 3, 3, 1]/8, renormalised at
    // the borders ([3, 3, 1]/7 at the left edge).
    let ramp: Vec<u8> = (0..8).flat_map(|i| [i * 8, 0, 255 - i * 8]).collect();
    let img = Rgb8 { width: 8, height: 1, data: ramp };
    let r = resize_rgb8_antialiased(&img, 4, 1);
    let ch0: Vec<u8> = r.data.iter().step_by(3).copied().collect();
    // left: (0·3 + 8·3 + 16·1)/7 = 5.71; 1: (8 + 48 + 72 + 32)/8 = 20; 2: 36; right: (40 + 144 + 168)/7 = 50.3
    assert_eq!(ch0, vec![6, 20, 36, 50]);
    // Upscaling: the same filter as plain bilinear (up to rounding).
    let src = gradient(17, 9);
    let (a, b) = (resize_rgb8_antialiased(&src, 40, 31), resize_rgb8_bilinear(&src, 40, 31));
    assert!(a.data.iter().zip(&b.data).all(|(x, y)| (*x as i32 - *y as i32).abs() <= 1));
}

/// The test pattern of the PIL references below: `(37u + 91v + 53c + (uv mod 17)·11) mod 256`.
fn pattern(w: usize, h: usize) -> Rgb8 {
    let data = (0..h)
        .flat_map(|v| {
            (0..w).flat_map(move |u| (0..3).map(move |c| ((u * 37 + v * 91 + c * 53 + (u * v) % 17 * 11) % 256) as u8))
        })
        .collect();
    Rgb8 { width: w, height: h, data }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

#[test]
fn antialiased_is_bit_exact_with_pil() {
    // References from Pillow 13.0.0, `Image.fromarray(pattern).resize((w, h), Image.BILINEAR)`
    // (computed once by hand; Python is not part of the test suite).
    let down = resize_rgb8_antialiased(&pattern(11, 7), 4, 3);
    assert_eq!(
        down.data,
        [
            113, 134, 146, 130, 137, 139, 123, 120, 123, 78, 105, 148, 121, 139, 118, 129, 124, 117, 133, 113, 137,
            110, 84, 135, 125, 145, 138, 130, 119, 125, 123, 95, 128, 160, 98, 151
        ]
    );
    let up = resize_rgb8_antialiased(&pattern(5, 3), 8, 5);
    assert_eq!(
        up.data,
        [
            0, 53, 106, 16, 69, 122, 39, 92, 145, 62, 115, 168, 86, 139, 192, 109, 162, 215, 132, 185, 238, 148, 201,
            254, 36, 89, 142, 54, 107, 160, 80, 133, 180, 106, 159, 142, 132, 153, 136, 158, 115, 162, 126, 135, 188,
            100, 153, 206, 91, 144, 197, 112, 165, 218, 142, 195, 232, 172, 225, 102, 202, 175, 52, 232, 45, 82, 118,
            59, 112, 27, 80, 133, 146, 199, 98, 170, 155, 122, 194, 103, 150, 132, 137, 120, 118, 139, 122, 152, 109,
            156, 129, 137, 104, 108, 161, 60, 182, 235, 32, 208, 149, 58, 229, 42, 95, 106, 79, 132, 62, 115, 168, 99,
            152, 205, 136, 189, 98, 162, 215, 12
        ]
    );
    // The network sizes of KITTI and DDAD (FNV-1a of the output bytes).
    for (w, h, w1, h1, hash) in [
        (1242, 375, 640, 192, 0xbb39_0aa5_955a_e8c7u64),
        (1936, 1216, 320, 192, 0x776f_2c45_5b4c_df11),
        (1936, 1216, 640, 384, 0xb6bf_f26e_1e5c_9952),
    ] {
        let r = resize_rgb8_antialiased(&pattern(w, h), w1, h1);
        assert_eq!(fnv1a(&r.data), hash, "{w}x{h} -> {w1}x{h1}");
    }
}

#[test]
fn antialiased_downscale_does_not_alias() {
    // Alternating black/white columns shrunk 3x: plain bilinear hits single columns and returns
    // 255, 0, 255, ...; the antialiased filter averages the footprint to mid-grey.
    let w = 60;
    let data: Vec<u8> = (0..w * 4).flat_map(|i| if i % w % 2 == 0 { [0u8; 3] } else { [255u8; 3] }).collect();
    let img = Rgb8 { width: w, height: 4, data };
    let plain = resize_rgb8_bilinear(&img, w / 3, 4);
    assert!(plain.data.iter().all(|&x| x == 0 || x == 255));
    let aa = resize_rgb8_antialiased(&img, w / 3, 4);
    // Interior pixels (away from the renormalised borders) are within a few levels of 127.5.
    for v in 0..4 {
        for u in 1..w / 3 - 1 {
            let x = aa.data[(v * (w / 3) + u) * 3];
            assert!((100..=155).contains(&x), "pixel {u},{v} = {x}");
        }
    }
    // Realistic sizes: KITTI 1242x375 -> 640x192 and 1936x1216 -> 320x192 keep the mean colour.
    for (w0, h0, w1, h1) in [(1242, 375, 640, 192), (1936, 1216, 320, 192)] {
        let src = gradient(w0, h0);
        let r = resize_rgb8_antialiased(&src, w1, h1);
        let mean = |d: &[u8]| d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64;
        assert!((mean(&src.data) - mean(&r.data)).abs() < 0.5);
    }
}

#[test]
fn empty_images_resize_to_zeros_without_panicking() {
    let empty = Rgb8 { width: 0, height: 0, data: vec![] };
    for r in [resize_rgb8_bilinear(&empty, 3, 2), resize_rgb8_antialiased(&empty, 3, 2)] {
        assert_eq!((r.width, r.height, r.data), (3, 2, vec![0; 18]));
    }
    let img = gradient(4, 4);
    for r in [resize_rgb8_bilinear(&img, 0, 5), resize_rgb8_antialiased(&img, 0, 5)] {
        assert_eq!((r.width, r.height, r.data.len()), (0, 5, 0));
    }
}

// ---------------------------------------------------------------------------------------------
// PLY

#[test]
fn ply_header_is_the_standard_binary_layout() {
    let expected = "ply\n\
                    format binary_little_endian 1.0\n\
                    element vertex 2\n\
                    property float x\n\
                    property float y\n\
                    property float z\n\
                    property uchar red\n\
                    property uchar green\n\
                    property uchar blue\n\
                    end_header\n";
    assert_eq!(ply_header(2), expected);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("two.ply");
    write_ply(&p, &[[1.0, -2.5, 3.25], [0.0, 0.0, 1e6]], &[[255, 0, 7], [1, 2, 3]]).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    assert_eq!(&bytes[..expected.len()], expected.as_bytes());
    assert_eq!(bytes.len(), expected.len() + 2 * 15);
    let v0 = &bytes[expected.len()..expected.len() + 15];
    assert_eq!(&v0[0..4], &1.0f32.to_le_bytes());
    assert_eq!(&v0[4..8], &(-2.5f32).to_le_bytes());
    assert_eq!(&v0[8..12], &3.25f32.to_le_bytes());
    assert_eq!(&v0[12..15], &[255, 0, 7]);
    // Nothing left beside it (atomic write).
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn ply_round_trips_bit_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("sub/cloud.ply");
    let points: Vec<[f32; 3]> =
        (0..1000).map(|i| [i as f32 * 0.37 - 100.0, -(i as f32).sqrt(), 1.0 / (i as f32 + 1.0)]).collect();
    let colors: Vec<[u8; 3]> =
        (0..1000).map(|i| [(i % 256) as u8, (i * 7 % 256) as u8, 255 - (i % 256) as u8]).collect();
    write_ply(&p, &points, &colors).unwrap();
    let (pp, cc) = read_ply(&p).unwrap();
    assert_eq!(pp, points);
    assert_eq!(cc, colors);
    // Non-finite values are written as given.
    write_ply(&p, &[[f32::NAN, f32::INFINITY, -0.0]], &[[0, 0, 0]]).unwrap();
    let (pp, _) = read_ply(&p).unwrap();
    assert!(pp[0][0].is_nan() && pp[0][1] == f32::INFINITY && pp[0][2].to_bits() == (-0.0f32).to_bits());
    // An empty cloud.
    write_ply(&p, &[], &[]).unwrap();
    assert_eq!(read_ply(&p).unwrap(), (vec![], vec![]));
}

#[test]
fn ply_mismatched_lengths_are_an_error_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.ply");
    let e = write_ply(&p, &[[0.0; 3], [1.0; 3]], &[[0; 3]]).unwrap_err();
    assert!(matches!(e, PlyError::LengthMismatch { points: 2, colors: 1, .. }), "{e:?}");
    assert!(e.to_string().contains("bad.ply"));
    assert!(!p.exists());
}

// ---------------------------------------------------------------------------------------------
// point clouds

fn kitti_net() -> Intrinsics {
    Intrinsics::new(721.5377, 721.5377, 609.5593, 172.854, 1242, 375).unwrap().scaled_to(640, 192)
}

#[test]
fn ground_prior_points_lie_on_the_ground_plane() {
    let k = kitti_net();
    let mounts = [
        CameraMount::Angles { height_m: 1.65, pitch_deg: 0.0, roll_deg: 0.0 },
        CameraMount::Angles { height_m: 1.2, pitch_deg: -4.0, roll_deg: 3.0 },
        CameraMount::Plane { ground_normal: [0.05, 0.99, 0.1], height_m: 2.3 },
    ];
    for mount in mounts {
        let plane = mount.ground_plane().unwrap();
        let form = plane_ground_form(&plane, &k, &Matrix3::identity());
        for max_depth_m in [Some(100.0), None] {
            let g = ground_prior(&form, &k, &GroundOptions { max_depth_m, flip: false });
            let (pts, cols) = depth_to_points(&g, &k, None).unwrap();
            assert!(pts.len() > 10_000, "{mount:?}: only {} ground points", pts.len());
            assert_eq!(pts.len(), g.count_valid());
            assert!(cols.iter().all(|c| *c == DEFAULT_GREY));
            let h = plane.height_m;
            // Within GroCo's 100 m every point is on the plane to 1e-4·h. Without a limit the
            // prior reaches ~10^5 m near the horizon, where float32 coordinates themselves are
            // only good to ~10^-7 of the distance (1 ulp of 2·10^5 m is 1.6 cm): there the
            // tolerance is 10^-6 of the distance.
            for p in &pts {
                let x = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                let tol = if x.z <= 100.0 { 1e-4 * h } else { 1e-6 * x.norm() };
                let err = (plane.normal_cam.dot(&x) - h).abs();
                assert!(err <= tol, "{mount:?}, max {max_depth_m:?}: n·X − h = {err:e} at {p:?}");
            }
        }
    }
}

#[test]
fn constant_depth_and_principal_point() {
    let k = Intrinsics::new(50.0, 40.0, 3.0, 2.0, 7, 5).unwrap();
    let d = 12.375f32;
    let depth = DepthMap::from_vec(7, 5, vec![d; 35]);
    let (pts, _) = depth_to_points(&depth, &k, None).unwrap();
    assert_eq!(pts.len(), 35);
    assert!(pts.iter().all(|p| p[2] == d));
    // Row-major order: pixel (3, 2) is point 2·7 + 3, exactly on the optical axis.
    assert_eq!(pts[2 * 7 + 3], [0.0, 0.0, d]);
    // Axes: right of the centre is +x, below it is +y.
    assert_eq!(pts[2 * 7 + 5], [(d as f64 * 2.0 / 50.0) as f32, 0.0, d]);
    assert_eq!(pts[4 * 7 + 3], [0.0, (d as f64 * 2.0 / 40.0) as f32, d]);
    // Reprojection gives the pixel back.
    for (i, p) in pts.iter().enumerate() {
        let (u, v) = k.project(&Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64));
        assert!((u - (i % 7) as f64).abs() < 1e-5 && (v - (i / 7) as f64).abs() < 1e-5);
    }
}

#[test]
fn invalid_depths_are_skipped_and_colours_follow_pixels() {
    let k = Intrinsics::new(10.0, 10.0, 1.0, 0.5, 3, 2).unwrap();
    let depth = DepthMap::from_vec(3, 2, vec![1.0, 0.0, f32::NAN, -2.0, f32::INFINITY, 4.0]);
    let rgb = Rgb8 { width: 3, height: 2, data: (0..18).collect() };
    let (pts, cols) = depth_to_points(&depth, &k, Some(&rgb)).unwrap();
    assert_eq!(pts.len(), 2);
    assert_eq!(cols, vec![[0, 1, 2], [15, 16, 17]]);
    assert_eq!(pts[1][2], 4.0);
    // An all-invalid or empty map gives an empty cloud.
    assert_eq!(depth_to_points(&DepthMap::zeros(3, 2), &k, None).unwrap(), (vec![], vec![]));
}

#[test]
fn size_mismatches_are_errors() {
    let k = kitti_net();
    let depth = DepthMap::zeros(320, 96);
    let e = depth_to_points(&depth, &k, None).unwrap_err();
    assert!(matches!(e, PointCloudError::IntrinsicsSize { .. }), "{e:?}");
    assert!(e.to_string().contains("scaled_to"));
    assert!(depth_to_points(&depth, &k.scaled_to(320, 96), None).is_ok());
    let rgb = Rgb8 { width: 640, height: 192, data: vec![0; 640 * 192 * 3] };
    let e = depth_to_points(&depth, &k.scaled_to(320, 96), Some(&rgb)).unwrap_err();
    assert!(matches!(e, PointCloudError::ImageSize { .. }), "{e:?}");
    let bad_rgb = Rgb8 { width: 320, height: 96, data: vec![0; 10] };
    assert!(matches!(
        depth_to_points(&depth, &k.scaled_to(320, 96), Some(&bad_rgb)).unwrap_err(),
        PointCloudError::BufferLength { .. }
    ));
    let bad_depth = DepthMap { width: 320, height: 96, data_m: vec![1.0; 5] };
    assert!(matches!(
        depth_to_points(&bad_depth, &k.scaled_to(320, 96), None).unwrap_err(),
        PointCloudError::BufferLength { .. }
    ));
    let bad_k = Intrinsics { fx: 0.0, ..k.scaled_to(320, 96) };
    assert!(matches!(depth_to_points(&depth, &bad_k, None).unwrap_err(), PointCloudError::Camera(_)));
}

#[test]
fn image_to_point_cloud_to_ply() {
    // The `groco infer` chain on a tiny scale: read an image, resize it and the intrinsics,
    // back-project a depth map at the network size, write and re-read the PLY.
    let dir = tempfile::tempdir().unwrap();
    let src = gradient(124, 38);
    let p = write(dir.path(), "frame.png", &png_bytes(124, 38, png::ColorType::Rgb, png::BitDepth::Eight, &src.data));
    let img = read_image_rgb8(&p).unwrap();
    let k_native = Intrinsics::new(72.15, 72.15, 60.96, 17.29, 124, 38).unwrap();
    let (w, h) = (64, 19);
    let net = resize_rgb8_antialiased(&img, w, h);
    let k = k_native.scaled_to(w, h);
    let plane = CameraMount::Angles { height_m: 1.65, pitch_deg: 0.0, roll_deg: 0.0 }.ground_plane().unwrap();
    let g = ground_prior(&plane_ground_form(&plane, &k, &Matrix3::identity()), &k, &GroundOptions::default());
    let (pts, cols) = depth_to_points(&g, &k, Some(&net)).unwrap();
    assert!(!pts.is_empty());
    let ply = dir.path().join("frame.ply");
    write_ply(&ply, &pts, &cols).unwrap();
    assert_eq!(read_ply(&ply).unwrap(), (pts, cols));
}

#[test]
fn real_kitti_png_and_ddad_jpeg() {
    use groco_core::io::image::read_image_rgb8;
    let data = groco_core::testing::shared_data();
    // PNG: identical to the PNG-only reader, RGB and RGBA files alike.
    for rel in ["kitti_object_000114/000114_image.png", "groco_example/img.png"] {
        let p = data.join(rel);
        assert_eq!(read_image_rgb8(&p).unwrap(), read_rgb8_png(&p).unwrap(), "{rel}");
    }
    // KITTI 1242x375 -> the network's 640x192, bit-exact with Pillow 13.0's
    // `Image.open(png).convert('RGB').resize((640, 192), Image.BILINEAR)` (FNV-1a of the bytes).
    let kitti = read_image_rgb8(&data.join("kitti_object_000114/000114_image.png")).unwrap();
    assert_eq!(fnv1a(&resize_rgb8_antialiased(&kitti, 640, 192).data), 0xa051_e232_f238_11ef);
    // DDAD JPEG: libjpeg (PIL) and this decoder differ by a few levels per pixel (IDCT and chroma
    // upsampling), not in the mean colour: PIL's is (91.30, 100.26, 113.09).
    let ddad = read_image_rgb8(&data.join("ddad_dgp_sample/scene_01/rgb/CAMERA_01/15569195939415230.jpg")).unwrap();
    assert_eq!((ddad.width, ddad.height), (1936, 1216));
    let n = (ddad.width * ddad.height) as f64;
    for (c, pil) in [91.30, 100.26, 113.09].into_iter().enumerate() {
        let mean = ddad.data.iter().skip(c).step_by(3).map(|&x| x as f64).sum::<f64>() / n;
        assert!((mean - pil).abs() < 0.5, "channel {c}: mean {mean} vs PIL {pil}");
    }
}

/// The `png` crate's own RGB8 decoding (grey replicated, alpha dropped, 16-bit to the high byte):
/// the independent reference for `read_image_rgb8` on PNG files.
fn read_rgb8_png(path: &Path) -> Result<Rgb8, String> {
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().map_err(|e| e.to_string())?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    let (w, h) = (info.width as usize, info.height as usize);
    let ch = info.color_type.samples();
    let mut data = Vec::with_capacity(w * h * 3);
    for px in buf[..w * h * ch].chunks_exact(ch) {
        match ch {
            1 | 2 => data.extend_from_slice(&[px[0], px[0], px[0]]),
            _ => data.extend_from_slice(&px[..3]),
        }
    }
    Ok(Rgb8 { width: w, height: h, data })
}

/// Points and their colours, as read back from a PLY.
type PlyPoints = (Vec<[f32; 3]>, Vec<[u8; 3]>);

/// Reads a PLY that `write_ply` wrote with the independent `ply-rs` parser.
fn read_ply(path: &Path) -> Result<PlyPoints, String> {
    use ply_rs::ply::{DefaultElement, Property};
    let mut f = std::io::BufReader::new(std::fs::File::open(path).map_err(|e| e.to_string())?);
    let ply = ply_rs::parser::Parser::<DefaultElement>::new().read_ply(&mut f).map_err(|e| e.to_string())?;
    let float = |e: &DefaultElement, k: &str| match e[k] {
        Property::Float(x) => x,
        ref p => panic!("{k}: {p:?}"),
    };
    let uchar = |e: &DefaultElement, k: &str| match e[k] {
        Property::UChar(x) => x,
        ref p => panic!("{k}: {p:?}"),
    };
    let v = ply.payload.get("vertex").map(|v| &v[..]).unwrap_or(&[]);
    Ok(v.iter()
        .map(|e| {
            ([float(e, "x"), float(e, "y"), float(e, "z")], [uchar(e, "red"), uchar(e, "green"), uchar(e, "blue")])
        })
        .unzip())
}
