//! TensorBoard event files: CRC-32C, TFRecord framing, Event protobuf bytes against the official
//! Python writer (fixture from tools/ref/tensorboard_ref.py), write→read round trips, corruption.

use std::path::Path;

use groco_core::geometry::Rgb8;
use groco_report::tensorboard::*;

const WALL: f64 = 1700000000.25;
const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/tensorboard_ref.tfevents");

fn scalar(tag: &str, v: f32) -> SummaryValue {
    SummaryValue { tag: tag.into(), data: SummaryData::Scalar(v) }
}

fn fake_png() -> Vec<u8> {
    let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
    b.extend(0u8..20);
    b
}

/// The events tools/ref/tensorboard_ref.py writes, built with our types.
fn reference_events() -> Vec<Event> {
    vec![
        Event { wall_time: WALL, step: 0, file_version: Some("brain.Event:2".into()), summary: vec![] },
        Event::summary(WALL + 1.0, 7, vec![scalar("loss", 0.25)]),
        Event::summary(WALL + 2.5, 123456789012, vec![scalar("train/a", -1.5), scalar("train/b", 0.0)]),
        Event::summary(WALL + 3.0, -2, vec![scalar("neg", 3.0e-8)]),
        Event::summary(
            WALL + 4.0,
            300,
            vec![SummaryValue {
                tag: "img/rgb".into(),
                data: SummaryData::Image(ImageSummary { height: 2, width: 3, colorspace: 3, encoded_png: fake_png() }),
            }],
        ),
        Event::summary(
            WALL + 5.0,
            301,
            vec![SummaryValue { tag: "notes".into(), data: SummaryData::Text("ratio *1.0* ok".into()) }],
        ),
    ]
}

#[test]
fn crc32c_known_vectors() {
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c(b""), 0);
    // RFC 3720 (iSCSI) B.4 test vectors: 32 bytes of zeros, of 0xff, and ascending 0..31.
    assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
    assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
    assert_eq!(crc32c(&(0u8..32).collect::<Vec<_>>()), 0x46DD_794E);
}

#[test]
#[allow(clippy::manual_rotate)] // the formula exactly as TFRecord documents it
fn masked_crc_formula() {
    let crc: u32 = 0xE306_9283;
    let expected = ((crc >> 15) | (crc << 17)).wrapping_add(0xa282_ead8);
    assert_eq!(masked_crc32c(b"123456789"), expected);
    // Masked CRC of the 8-byte length 26 (as in the hand-computed record below).
    assert_eq!(masked_crc32c(&26u64.to_le_bytes()), 0x2DD8_9B12);
}

/// One scalar event, hand-encoded field by field, then framed by hand.
#[test]
fn scalar_record_bytes_hand_computed() {
    let e = Event::summary(1700000000.5, 7, vec![scalar("loss", 0.25)]);
    let mut expected_event = vec![0x09]; // field 1, fixed64
    expected_event.extend_from_slice(&1700000000.5f64.to_le_bytes());
    expected_event.extend_from_slice(&[0x10, 0x07]); // field 2 varint 7
    expected_event.extend_from_slice(&[0x2a, 0x0d, 0x0a, 0x0b, 0x0a, 0x04]); // summary{value{tag(4)
    expected_event.extend_from_slice(b"loss");
    expected_event.push(0x15); // simple_value fixed32
    expected_event.extend_from_slice(&0.25f32.to_le_bytes());
    assert_eq!(expected_event.len(), 26);
    assert_eq!(encode_event(&e), expected_event);
    // Same bytes as printed by the official writer (tensorboard 2.22, protobuf 7) for this event.
    let official_hex = "1a00000000000000129bd82d0900002040fc54d94110072a0d0a0b0a046c6f7373150000803ec576518e";
    let official: Vec<u8> =
        (0..official_hex.len()).step_by(2).map(|i| u8::from_str_radix(&official_hex[i..i + 2], 16).unwrap()).collect();
    assert_eq!(encode_record(&encode_event(&e)), official);
}

#[test]
fn bytes_equal_official_writer_fixture() {
    let official = std::fs::read(FIXTURE).unwrap();
    let ours: Vec<u8> = reference_events().iter().flat_map(|e| encode_record(&encode_event(e))).collect();
    assert_eq!(ours.len(), official.len());
    assert_eq!(ours, official);
    // And our reader decodes the official file to exactly these events.
    assert_eq!(read_events(Path::new(FIXTURE)).unwrap(), reference_events());
}

#[test]
fn writer_round_trip_scalars_image_text() {
    let dir = tempfile::tempdir().unwrap();
    let img = Rgb8 { width: 2, height: 1, data: vec![255, 0, 0, 0, 0, 255] };
    let png = groco_core::io::png::encode_rgb8_png(Path::new("x"), 2, 1, &img.data).unwrap();
    let path = {
        let mut w = TensorBoardWriter::create(&dir.path().join("run1")).unwrap();
        w.add_scalar("loss/total", 10, 0.123_456_78).unwrap();
        w.add_scalars(11, &[("a", f32::MIN_POSITIVE), ("b", -7.5e12)]).unwrap();
        w.add_image_png("depth", 12, &png, 2, 1, 3).unwrap();
        w.add_image_rgb8("rgb", 13, &img).unwrap();
        w.add_text("cfg", 14, "lr = 1e-4\nbatch = 12").unwrap();
        w.add_scalar("loss/total", 15, f32::NAN).unwrap();
        w.flush().unwrap();
        w.path().to_path_buf()
    };
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.starts_with("events.out.tfevents.") && name.ends_with(".groco"), "{name}");

    let ev = read_events(&path).unwrap();
    assert_eq!(ev.len(), 7);
    assert_eq!(ev[0].file_version.as_deref(), Some("brain.Event:2"));
    assert!(ev[0].summary.is_empty());
    let now = wall_time_now();
    assert!(ev.iter().all(|e| e.wall_time > now - 60.0 && e.wall_time <= now), "wall times not current");
    assert_eq!((ev[1].step, ev[1].summary.clone()), (10, vec![scalar("loss/total", 0.123_456_78)]));
    assert_eq!(ev[2].summary, vec![scalar("a", f32::MIN_POSITIVE), scalar("b", -7.5e12)]);
    assert_eq!(
        ev[3].summary[0].data,
        SummaryData::Image(ImageSummary { height: 1, width: 2, colorspace: 3, encoded_png: png.clone() })
    );
    assert_eq!((ev[4].step, &ev[4].summary[0].tag), (13, &"rgb".to_string()));
    assert_eq!(ev[4].summary[0].data, ev[3].summary[0].data, "add_image_rgb8 must encode the same PNG");
    assert_eq!(ev[5].summary[0].data, SummaryData::Text("lr = 1e-4\nbatch = 12".into()));
    assert!(ev[6].scalar("loss/total").unwrap().is_nan());
    let series = scalar_series(&ev, "loss/total");
    assert_eq!(series.len(), 2);
    assert_eq!(series[0], (10, 0.123_456_78));
}

#[test]
fn two_writers_in_one_directory_get_distinct_files() {
    let dir = tempfile::tempdir().unwrap();
    let a = TensorBoardWriter::create(dir.path()).unwrap();
    let b = TensorBoardWriter::create(dir.path()).unwrap();
    assert_ne!(a.path(), b.path());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

#[test]
fn corrupted_bytes_are_detected() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(FIXTURE).unwrap();
    let p = dir.path().join("events.out.tfevents.bad");
    // A flipped bit in the data of record 2 (offset 31 + 12 + 5): data CRC mismatch at that record.
    let rec0_len = 12 + 4 + u64::from_le_bytes(good[0..8].try_into().unwrap()) as usize;
    let mut bad = good.clone();
    bad[rec0_len + 12 + 5] ^= 0x01;
    std::fs::write(&p, &bad).unwrap();
    match read_events(&p).unwrap_err() {
        TensorBoardError::Crc { offset, what, .. } => assert_eq!((offset, what), (rec0_len as u64, "data")),
        e => panic!("wrong error {e}"),
    }
    // A corrupted length byte: length CRC mismatch at offset 0.
    let mut bad = good.clone();
    bad[0] ^= 0x40;
    std::fs::write(&p, &bad).unwrap();
    let err = read_events(&p).unwrap_err();
    assert!(matches!(err, TensorBoardError::Crc { offset: 0, what: "length", .. }), "{err}");
    assert!(err.to_string().contains("events.out.tfevents.bad"), "{err}");
    // Truncated tail.
    std::fs::write(&p, &good[..good.len() - 3]).unwrap();
    assert!(matches!(read_events(&p).unwrap_err(), TensorBoardError::Truncated { .. }));
    // Missing file names the path.
    assert!(read_events(&dir.path().join("nope")).unwrap_err().to_string().contains("nope"));
}

#[test]
fn invalid_images_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = TensorBoardWriter::create(dir.path()).unwrap();
    let png = fake_png();
    assert!(w.add_image_png("x", 0, &png, 2, 2, 5).unwrap_err().to_string().contains("channels"));
    assert!(w.add_image_png("x", 0, &png, 0, 2, 3).is_err());
    assert!(w.add_image_png("x", 0, b"not a png", 2, 2, 3).is_err());
}

/// Writes a small event file for checking with the official reader:
/// `GROCO_TB_PREVIEW=/tmp/tb cargo test -p groco-report --test tensorboard -- --ignored preview`, then
/// `python tools/ref/tensorboard_ref.py read /tmp/tb/events.out.tfevents.*`.
#[test]
#[ignore]
fn preview() {
    let dir = std::path::PathBuf::from(std::env::var("GROCO_TB_PREVIEW").expect("set GROCO_TB_PREVIEW"));
    let mut w = TensorBoardWriter::create(&dir).unwrap();
    for step in 0..3 {
        w.add_scalars(step * 100, &[("loss/total", 1.0 / (step + 1) as f32), ("ratio/ground", 1.25)]).unwrap();
    }
    let img = Rgb8 { width: 3, height: 2, data: (0..18).map(|i| (i * 14) as u8).collect() };
    w.add_image_rgb8("images/rgb", 200, &img).unwrap();
    w.add_text("config", 0, "lr = **1e-4**").unwrap();
    w.flush().unwrap();
    println!("{}", w.path().display());
}
