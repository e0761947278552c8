//! Resource bombs and non-regular inputs (issue #19, item 4): every reader of a user's file
//! refuses, with the file named, what it cannot legitimately need — before allocating for it —
//! and refuses FIFOs and links to devices instead of hanging or reading without end.
//!
//! A counting global allocator records the largest single allocation, so that "refused before
//! allocating" is measured, not assumed.

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use groco_core::ddad::{ground_prior_for, project_lidar, read_lidar_npz, DdadScene};
use groco_core::geometry::ground::GroundOptions;
use groco_core::geometry::rotation::RotationWarp;
use groco_core::geometry::{CameraFile, Rotation};
use groco_core::io::image::read_image_rgb8;
use groco_core::io::npy::{read_depth_npy, read_npy, read_npz};
use groco_core::io::png::{read_depth_png, write_rgb8_png};
use groco_core::kitti::calib::KeyValues;
use groco_core::kitti::gt::{project_velodyne, DepthSource, GtMode};
use groco_core::kitti::{read_split, read_velodyne, KittiCalib};
use groco_core::limits::{MAX_IMAGE_SIDE_PX, MAX_LIDAR_POINTS};
use groco_core::testing::shared_data;
use groco_core::Intrinsics;

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        LARGEST.fetch_max(l.size(), Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        LARGEST.fetch_max(l.size(), Ordering::Relaxed);
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        LARGEST.fetch_max(new, Ordering::Relaxed);
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Tests that measure the largest allocation run one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

/// Runs `f` alone and returns its result with the largest single allocation it made (bytes).
fn measured<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    LARGEST.store(0, Ordering::SeqCst);
    let out = f();
    (out, LARGEST.load(Ordering::SeqCst))
}

const MIB: usize = 1 << 20;

/// A `.npy` header announcing `shape_txt` of `descr`, followed by `body`.
fn npy_with_header(descr: &str, shape_txt: &str, body: &[u8]) -> Vec<u8> {
    let header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}\n");
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(header.len() as u16).to_le_bytes());
    b.extend_from_slice(header.as_bytes());
    b.extend_from_slice(body);
    b
}

/// Writes a deflated `.npz` with one member `data.npy` holding `bytes` then `zeros` zero bytes.
fn write_npz(path: &Path, bytes: &[u8], zeros: usize) {
    let mut z = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    z.start_file("data.npy", zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Deflated))
        .unwrap();
    z.write_all(bytes).unwrap();
    let block = vec![0u8; MIB];
    for _ in 0..zeros / MIB {
        z.write_all(&block).unwrap();
    }
    z.finish().unwrap();
}

/// Rewrites every declared uncompressed size of a one-member zip (local header and central
/// directory) to `size`: a zip that lies about how much it decompresses to.
fn patch_declared_size(path: &Path, size: u32) {
    let mut b = std::fs::read(path).unwrap();
    let find = |b: &[u8], sig: &[u8; 4]| b.windows(4).position(|w| w == sig).unwrap();
    let local = find(&b, b"PK\x03\x04");
    b[local + 22..local + 26].copy_from_slice(&size.to_le_bytes());
    let central = find(&b, b"PK\x01\x02");
    b[central + 24..central + 28].copy_from_slice(&size.to_le_bytes());
    std::fs::write(path, b).unwrap();
}

#[test]
fn npz_member_announcing_too_many_points_is_refused_before_its_data() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bomb.npz");
    let n = MAX_LIDAR_POINTS + 1;
    write_npz(&p, &npy_with_header("<f8", &format!("({n}, 4)"), &[0u8; 4096]), 0);
    let (r, largest) = measured(|| read_lidar_npz(&p));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("bomb.npz") && e.contains(&format!("{n} points")) && e.contains("limit"), "{e}");
    assert!(largest < 4 * MIB, "largest allocation {largest} bytes");
    // A shape of 10^10 elements: refused on its header by the generic reader too.
    write_npz(&p, &npy_with_header("<f8", "(100000, 100000)", &[0u8; 64]), 0);
    let (r, largest) = measured(|| read_npz(&p, "data"));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("bomb.npz:data.npy") && e.contains("10000000000 elements"), "{e}");
    assert!(largest < 4 * MIB, "largest allocation {largest} bytes");
}

#[test]
fn npz_member_decompressing_to_hundreds_of_megabytes_is_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("zeros.npz");
    // A valid 1000-point header, then 256 MiB of zeros: a file of well under 1 MiB.
    let head = npy_with_header("<f8", "(1000, 4)", &[]);
    write_npz(&p, &head, 256 * MIB);
    let size = std::fs::metadata(&p).unwrap().len();
    assert!(size < MIB as u64, "the bomb is {size} bytes");
    // Honestly declared: refused on the declared size, which is beyond what 2^21 points need.
    let (r, largest) = measured(|| read_lidar_npz(&p));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("zeros.npz") && e.contains("declared") && e.contains("limit"), "{e}");
    assert!(largest < 4 * MIB, "largest allocation {largest} bytes");
    // Declared small (a lying zip): only the data its header announces is decompressed.
    patch_declared_size(&p, 40_000);
    let (r, largest) = measured(|| read_lidar_npz(&p));
    let points = r.unwrap();
    assert!(points.len() == 1000 && points.iter().all(|p| *p == [0.0; 3]));
    assert!(largest < 4 * MIB, "largest allocation {largest} bytes");
}

#[test]
fn npy_headers_beyond_the_limits_are_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("depth.npy");
    std::fs::write(&p, npy_with_header("<f4", "(100000, 100000)", &[0u8; 16])).unwrap();
    let (r, largest) = measured(|| read_depth_npy(&p));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("depth.npy") && e.contains("limit"), "{e}");
    assert!(largest < MIB, "largest allocation {largest} bytes");
    // Within the element limit but not a legal image size: 20000 x 2 is too wide.
    std::fs::write(&p, npy_with_header("<f4", "(2, 20000)", &[0u8; 16])).unwrap();
    let e = read_depth_npy(&p).unwrap_err().to_string();
    assert!(e.contains("depth.npy") && e.contains("20000x2") && e.contains("16384"), "{e}");
    // Legal size, but the file holds 16 of the 160000 bytes announced: refused before reading.
    std::fs::write(&p, npy_with_header("<f4", "(200, 200)", &[0u8; 16])).unwrap();
    let (r, largest) = measured(|| read_depth_npy(&p));
    assert!(r.unwrap_err().to_string().contains("truncated"));
    assert!(largest < MIB, "largest allocation {largest} bytes");
    // A format-2.0 header claiming 1 GiB of header text.
    let mut b = b"\x93NUMPY\x02\x00".to_vec();
    b.extend_from_slice(&(1u32 << 30).to_le_bytes());
    b.extend_from_slice(b"{'descr': '<f4'");
    std::fs::write(&p, &b).unwrap();
    let (r, largest) = measured(|| read_npy(&p));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("depth.npy") && e.contains("header of 1073741824 bytes"), "{e}");
    assert!(largest < MIB, "largest allocation {largest} bytes");
}

#[test]
fn oversized_files_are_refused_by_their_size() {
    let dir = tempfile::tempdir().unwrap();
    // Sparse files: large on paper, no disk or memory used.
    let sparse = |name: &str, len: u64| {
        let p = dir.path().join(name);
        std::fs::File::create(&p).unwrap().set_len(len).unwrap();
        p
    };
    let bin = sparse("big.bin", (MAX_LIDAR_POINTS as u64 + 1) * 16);
    let (r, largest) = measured(|| read_velodyne(&bin));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("big.bin") && e.contains("limit of a sweep"), "{e}");
    assert!(largest < MIB, "largest allocation {largest} bytes");
    let json = sparse("scene.json", 300 << 20);
    let (r, largest) = measured(|| DdadScene::load(&json));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("scene.json") && e.contains("limit for a DGP JSON file"), "{e}");
    assert!(largest < MIB, "largest allocation {largest} bytes");
    let img = sparse("huge.png", 600 << 20);
    let (r, largest) = measured(|| read_image_rgb8(&img));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("huge.png") && e.contains("limit for a PNG/JPEG image"), "{e}");
    assert!(largest < MIB, "largest allocation {largest} bytes");
    type Reader = fn(&Path) -> Result<(), String>;
    let text_readers: [(&str, Reader); 3] = [
        ("calib.txt", |p| KeyValues::read(p).map(drop).map_err(|e| e.to_string())),
        ("camera.toml", |p| CameraFile::read(p).map(drop).map_err(|e| e.to_string())),
        ("split.txt", |p| read_split(p).map(drop).map_err(|e| e.to_string())),
    ];
    for (name, read) in text_readers {
        let p = sparse(name, 100 << 20);
        let (r, largest) = measured(|| read(&p));
        let e = r.unwrap_err();
        assert!(e.contains(name) && e.contains("-byte limit"), "{e}");
        assert!(largest < MIB, "{name}: largest allocation {largest} bytes");
    }
}

/// The CRC-32 of PNG chunks (ISO 3309), to forge a consistent IHDR.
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

/// A valid PNG whose IHDR says `w`×`h` (with a correct CRC) but holds a 2×2 image's data.
fn png_claiming(dir: &Path, name: &str, w: u32, h: u32) -> PathBuf {
    let p = dir.join(name);
    write_rgb8_png(&p, 2, 2, &[9; 12]).unwrap();
    let mut b = std::fs::read(&p).unwrap();
    b[16..20].copy_from_slice(&w.to_be_bytes());
    b[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32(&b[12..29]);
    b[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(&p, b).unwrap();
    p
}

#[test]
fn image_headers_beyond_the_size_limit_are_refused_before_decoding() {
    let dir = tempfile::tempdir().unwrap();
    for (w, h) in [(100_000, 100_000), (MAX_IMAGE_SIDE_PX as u32 + 1, 1), (16_384, 16_384)] {
        let p = png_claiming(dir.path(), "claim.png", w, h);
        let (r, largest) = measured(|| read_image_rgb8(&p));
        let e = r.unwrap_err().to_string();
        assert!(e.contains("claim.png") && e.contains(&format!("{w}x{h}")) && e.contains("limit"), "{e}");
        assert!(largest < MIB, "{w}x{h}: largest allocation {largest} bytes");
        let (r, largest) = measured(|| read_depth_png(&p));
        let e = r.unwrap_err().to_string();
        assert!(e.contains("claim.png") && e.contains(&format!("{w}x{h}")), "{e}");
        assert!(largest < MIB, "{w}x{h}: largest allocation {largest} bytes");
    }
    // A JPEG whose frame header (SOF) claims 65535 x 65535.
    let jpg =
        std::fs::read(shared_data().join("ddad_dgp_sample/scene_01/rgb/CAMERA_01/15569195938415230.jpg")).unwrap();
    let sof = (2..jpg.len() - 1).find(|&i| jpg[i] == 0xFF && (jpg[i + 1] == 0xC0 || jpg[i + 1] == 0xC2)).unwrap();
    let mut b = jpg.clone();
    b[sof + 5..sof + 9].copy_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF]);
    let p = dir.path().join("claim.jpg");
    std::fs::write(&p, b).unwrap();
    let (r, largest) = measured(|| read_image_rgb8(&p));
    let e = r.unwrap_err().to_string();
    assert!(e.contains("claim.jpg") && e.contains("65535x65535"), "{e}");
    assert!(largest < 16 * MIB, "largest allocation {largest} bytes");
}

#[test]
fn image_sizes_beyond_the_limit_are_refused_where_images_are_sized() {
    let huge = (100_000, 50_000);
    let e = Intrinsics::new(700.0, 700.0, 300.0, 100.0, huge.0, huge.1).unwrap_err().to_string();
    assert!(e.contains("100000x50000") && e.contains("limit"), "{e}");
    let e = project_velodyne(&nalgebra::Matrix4::identity(), &[], huge, GtMode::Exact, DepthSource::CameraZ)
        .unwrap_err()
        .to_string();
    assert!(e.contains("100000x50000"), "{e}");
    let k = Intrinsics::new(700.0, 700.0, 300.0, 100.0, 640, 192).unwrap();
    let e = RotationWarp::new(&k, Rotation { pitch_deg: 1.0, yaw_deg: 0.0, roll_deg: 0.0 }, huge.0, huge.1)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("100000x50000"), "{e}");
    let mut o = groco_core::dataset::DatasetOptions::eval(huge.1, huge.0);
    let e = o.validate().unwrap_err();
    assert!(e.contains("100000x50000") && e.contains("limit"), "{e}");
    o.width = 640;
    o.height = 192;
    o.validate().unwrap();
    // DDAD: the ground prior and the projected GT at an absurd size.
    let scene = DdadScene::load(
        &shared_data().join("ddad_dgp_sample/scene_01/scene_a8dc5ed1da0923563f85ea129f0e0a83e7fe1867.json"),
    )
    .unwrap();
    let cam = scene.camera("CAMERA_01").unwrap();
    let e = ground_prior_for(cam, huge.0, huge.1, &GroundOptions::default()).unwrap_err().to_string();
    assert!(e.contains("100000x50000"), "{e}");
    let e = project_lidar(&[], cam, huge.0, huge.1).unwrap_err().to_string();
    assert!(e.contains("100000x50000"), "{e}");
    // A calibration and a camera file stating a huge image.
    let dir = tempfile::tempdir().unwrap();
    let c2c = std::fs::read_to_string(shared_data().join("kitti_raw/2011_09_26/calib_cam_to_cam.txt")).unwrap();
    let c2c = c2c.replace("S_rect_02: 1.242000e+03 3.750000e+02", "S_rect_02: 1.000000e+05 3.750000e+02");
    std::fs::write(dir.path().join("calib_cam_to_cam.txt"), c2c).unwrap();
    std::fs::copy(
        shared_data().join("kitti_raw/2011_09_26/calib_velo_to_cam.txt"),
        dir.path().join("calib_velo_to_cam.txt"),
    )
    .unwrap();
    let e = KittiCalib::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("calib_cam_to_cam.txt:") && e.contains("S_rect_02") && e.contains("100000x375"), "{e}");
    let cam_toml = dir.path().join("camera.toml");
    std::fs::write(
        &cam_toml,
        "[intrinsics]\nfx = 700.0\nfy = 700.0\ncx = 10.0\ncy = 10.0\nwidth = 70000\nheight = 20\n\
         [mount]\nheight_m = 1.5\npitch_deg = 0.0\nroll_deg = 0.0\n",
    )
    .unwrap();
    let e = CameraFile::read(&cam_toml).unwrap_err().to_string();
    assert!(e.contains("camera.toml") && e.contains("70000x20"), "{e}");
}

/// Runs `read` on a thread and fails if it does not return within 5 s (a reader blocked on a
/// FIFO); the FIFO at `unblock` is then opened for writing so that the thread can finish.
fn returns_promptly(what: &str, unblock: &Path, read: impl FnOnce() -> String + Send + 'static) -> String {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(read());
    });
    match rx.recv_timeout(Duration::from_secs(5)) {
        Ok(msg) => msg,
        Err(_) => {
            let _ = std::fs::OpenOptions::new().write(true).open(unblock);
            panic!("{what}: the reader blocked on a FIFO");
        }
    }
}

#[test]
fn readers_refuse_fifos_and_links_to_devices() {
    type Reader = fn(&Path) -> Result<(), String>;
    let readers: [(&str, Reader); 11] = [
        ("x.png", |p| read_image_rgb8(p).map(drop).map_err(|e| e.to_string())),
        ("d.png", |p| read_depth_png(p).map(drop).map_err(|e| e.to_string())),
        ("x.npy", |p| read_npy(p).map(drop).map_err(|e| e.to_string())),
        ("x.npz", |p| read_npz(p, "data").map(drop).map_err(|e| e.to_string())),
        ("sweep.npz", |p| read_lidar_npz(p).map(drop).map_err(|e| e.to_string())),
        ("x.bin", |p| read_velodyne(p).map(drop).map_err(|e| e.to_string())),
        ("calib.txt", |p| KeyValues::read(p).map(drop).map_err(|e| e.to_string())),
        ("000114_calib.txt", |p| KittiCalib::load(p).map(drop).map_err(|e| e.to_string())),
        ("camera.toml", |p| CameraFile::read(p).map(drop).map_err(|e| e.to_string())),
        ("test_files.txt", |p| read_split(p).map(drop).map_err(|e| e.to_string())),
        ("scene.json", |p| DdadScene::load(p).map(drop).map_err(|e| e.to_string())),
    ];
    let dir = tempfile::tempdir().unwrap();
    for (name, read) in readers {
        let fifo = dir.path().join(format!("fifo_{name}"));
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let p = fifo.clone();
        let e = returns_promptly(name, &fifo, move || read(&p).unwrap_err());
        assert!(
            e.contains(&fifo.display().to_string()) && e.contains("not a regular file") && e.contains("FIFO"),
            "{e}"
        );
        let link = dir.path().join(format!("zero_{name}"));
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        let (r, largest) = measured(|| read(&link));
        let e = r.unwrap_err();
        assert!(e.contains(&link.display().to_string()) && e.contains("character device"), "{e}");
        assert!(largest < MIB, "{name}: largest allocation {largest} bytes");
    }
    // A calibration directory whose files are FIFOs: refused naming the file, not "not found".
    let cal = dir.path().join("calib_dir");
    std::fs::create_dir(&cal).unwrap();
    for f in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt"] {
        assert!(std::process::Command::new("mkfifo").arg(cal.join(f)).status().unwrap().success());
    }
    let c2c = cal.join("calib_cam_to_cam.txt");
    let c = cal.clone();
    let e = returns_promptly("calibration directory", &c2c, move || KittiCalib::load(&c).unwrap_err().to_string());
    assert!(e.contains("calib_cam_to_cam.txt") && e.contains("FIFO"), "{e}");
}
