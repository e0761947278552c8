//! `groco infer`: metric depth for your own images from your own camera (camera.toml) or a KITTI
//! calibration, with the ground-attention coverage check of paper §3.4.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use groco_core::kitti::calib::KittiCalib;
use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::ground::{
    groco_ground_form, ground_prior, ground_to_u8, plane_ground_form, tau_rule, GroundOptions,
    GROCO_GROUND_OFFSET_BELOW_LIDAR_M, PATHWAY_WIDTH_M,
};
use groco_core::io::png::write_rgb8_png;
use groco_core::io::png::{write_depth_png, write_grey8_png};
use groco_core::io::image::{read_image_rgb8, resize_rgb8_antialiased};
use groco_core::io::npy::write_depth_npy;
use groco_core::io::ply::write_ply;
use groco_core::{DepthMap, Intrinsics};
use groco_train::checkpoint::load_model;
use nalgebra::Matrix3;
use tch::{Kind, Tensor};

#[derive(Args)]
pub struct InferArgs {
    /// A run directory or a weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// An image (PNG/JPEG, RGB/RGBA/grey) or a directory of them.
    #[arg(long)]
    pub input: PathBuf,
    /// Your camera: intrinsics and mount (height + pitch/roll, or ground plane).
    #[arg(long, conflicts_with = "calib")]
    pub camera: Option<PathBuf>,
    /// A KITTI calibration directory (GroCo mode: plane 1.65 m below the LiDAR).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Outputs to write: any of npy,png,viz,attn,ground,ply (json is always written).
    #[arg(long, default_value = "npy,png,viz,attn,ground,ply")]
    pub save: String,
    /// Warn when the attention covers less of the image than this (default: τ/2 from the τ rule).
    #[arg(long)]
    pub min_attention: Option<f64>,
    /// Images per network forward.
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

/// The name the outputs of an input image are written under (`<stem>.depth.npy`, ...).
fn output_stem(path: &Path) -> String {
    path.file_stem().and_then(|s| s.to_str()).unwrap_or("image").to_owned()
}

fn images_of(input: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if input.is_file() {
        return Ok(vec![input.to_owned()]);
    }
    if !input.is_dir() {
        bail!("--input {}: no such file or directory", input.display());
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(input)
        .with_context(|| format!("reading {}", input.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    v.sort();
    if v.is_empty() {
        bail!("--input {}: no PNG or JPEG images in it", input.display());
    }
    // Outputs are named after the file stem: two images with one stem would overwrite each other.
    let mut by_stem = std::collections::BTreeMap::new();
    for p in &v {
        let stem = output_stem(p);
        if let Some(first) = by_stem.insert(stem.clone(), p) {
            bail!(
                "--input {}: {} and {} would both write the outputs {stem}.*; rename one of them",
                input.display(),
                first.display(),
                p.display()
            );
        }
    }
    Ok(v)
}

/// The camera for an image of `width`×`height`: intrinsics (scaled from the description's size if
/// it differs) and the ground prior at the network size. The prior uses the intrinsics of the
/// pixel-area resize that makes the network input ([`Intrinsics::resized_pixel_area`]), so that the
/// depth, resized back with the same alignment, puts ground pixels exactly on the plane (GroCo's
/// plain scaling, the training default, is 0.4 network pixels off: `PixelAlignment`). An image
/// of another size than the description's is taken as a pixel-area resize of it.
struct Camera {
    k_native: Intrinsics,
    ground_net: DepthMap,
    height_m: f64,
    scaled_from: Option<(usize, usize)>,
}

fn camera_for(a: &InferArgs, width: usize, height: usize, net: (usize, usize), max_m: f64) -> anyhow::Result<Camera> {
    let opts = GroundOptions { max_depth_m: Some(max_m), flip: false };
    if let Some(p) = &a.camera {
        let cam = CameraFile::read(p)?;
        let k0 = cam.intrinsics;
        let scaled_from = ((k0.width, k0.height) != (width, height)).then_some((k0.width, k0.height));
        let k_native = k0.resized_pixel_area(width, height);
        let k_net = k_native.resized_pixel_area(net.0, net.1);
        let plane = cam.ground_plane();
        let g = ground_prior(&plane_ground_form(&plane, &k_net, &Matrix3::identity()), &k_net, &opts);
        return Ok(Camera { k_native, ground_net: g, height_m: plane.height_m, scaled_from });
    }
    if let Some(dir) = &a.calib {
        let calib = KittiCalib::load(dir)?;
        let size = calib.image_size(2, Some((width, height)))?;
        let k0 = calib.intrinsics(2, size)?;
        let scaled_from = (size != (width, height)).then_some(size);
        let k_native = k0.resized_pixel_area(width, height);
        let k_net = k_native.resized_pixel_area(net.0, net.1);
        let a0 = calib.image_to_velo(2)?;
        let form = groco_ground_form(&a0, &k0, &k_net, &Matrix3::identity(), GROCO_GROUND_OFFSET_BELOW_LIDAR_M);
        let g = ground_prior(&form, &k_net, &opts);
        let h = groco_core::geometry::ground::groco_camera_height(&a0, GROCO_GROUND_OFFSET_BELOW_LIDAR_M);
        return Ok(Camera { k_native, ground_net: g, height_m: h, scaled_from });
    }
    bail!("give the camera: --camera camera.toml (see README) or --calib KITTI_CALIB_DIR")
}

/// One decoded input image.
struct Input {
    path: PathBuf,
    img: groco_core::geometry::Rgb8,
}

pub fn run(a: InferArgs) -> anyhow::Result<()> {
    let device = crate::train::parse_device(&a.device)?;
    if a.batch == 0 {
        bail!("--batch must be at least 1");
    }
    let (mut model, cfg) =
        load_model(&a.weights, device).with_context(|| format!("loading {}", a.weights.display()))?;
    model.prepare_for_inference();
    let net = (cfg.data.dataset.width, cfg.data.dataset.height);
    let max_m = cfg.data.dataset.max_ground_depth_m;
    let save: Vec<&str> = a.save.split(',').map(str::trim).filter(|s| !s.is_empty()).collect();
    for s in &save {
        if !["npy", "png", "viz", "attn", "ground", "ply"].contains(s) {
            bail!("--save: unknown output '{s}' (known: npy,png,viz,attn,ground,ply)");
        }
    }
    let images = images_of(&a.input)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let pb = if images.len() > 1 {
        indicatif::ProgressBar::new(images.len() as u64).with_style(
            indicatif::ProgressStyle::with_template("infer [{bar:30}] {pos}/{len} {elapsed_precise} ETA {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        )
    } else {
        indicatif::ProgressBar::hidden()
    };
    // One camera (intrinsics at that size, ground prior) per image size, not per image.
    let mut cameras: std::collections::HashMap<(usize, usize), Camera> = std::collections::HashMap::new();
    for chunk in images.chunks(a.batch) {
        let mut inputs = Vec::with_capacity(chunk.len());
        let (mut rgbs, mut grounds) = (Vec::new(), Vec::new());
        for path in chunk {
            let img = read_image_rgb8(path)?;
            let key = (img.width, img.height);
            if let std::collections::hash_map::Entry::Vacant(e) = cameras.entry(key) {
                e.insert(camera_for(&a, img.width, img.height, net, max_m)?);
            }
            let small = resize_rgb8_antialiased(&img, net.0, net.1);
            rgbs.push(
                Tensor::from_slice(&small.data)
                    .view([net.1 as i64, net.0 as i64, 3])
                    .permute([2, 0, 1])
                    .to_kind(Kind::Float)
                    / 255.0,
            );
            grounds.push(Tensor::from_slice(&cameras[&key].ground_net.data_m).view([1, net.1 as i64, net.0 as i64]));
            inputs.push(Input { path: path.clone(), img });
        }
        let rgb = Tensor::stack(&rgbs, 0).to_device(device);
        let ground = Tensor::stack(&grounds, 0).to_device(device);
        let (pred, att) = model.predict(&rgb, &ground, 0.1, 100.0)?;
        let pred = pred.to_device(tch::Device::Cpu);
        let att = att.map(|t| t.to_device(tch::Device::Cpu));
        for (b, input) in inputs.iter().enumerate() {
            let cam = &cameras[&(input.img.width, input.img.height)];
            let att_b = att.as_ref().map(|t| t.get(b as i64));
            let line = write_outputs(&a, &save, net, max_m, input, cam, &pred.get(b as i64), att_b.as_ref())?;
            if pb.is_hidden() {
                println!("{line}");
            } else {
                pb.println(line);
            }
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    Ok(())
}

/// Writes the outputs of one image from its network-size prediction `[1, H, W]` and attention;
/// returns the one-line summary.
fn write_outputs(
    a: &InferArgs,
    save: &[&str],
    net: (usize, usize),
    max_m: f64,
    input: &Input,
    cam: &Camera,
    pred: &Tensor,
    att: Option<&Tensor>,
) -> anyhow::Result<String> {
    let (path, img) = (&input.path, &input.img);
    let pred_net = groco_nn::tensor_to_depth_map(pred)?;
    let depth = pred_net.resized_bilinear(img.width, img.height);
    let stem = output_stem(path);
    let out = |ext: &str| a.out.join(format!("{stem}.{ext}"));
    let mut warnings = Vec::new();
    if let Some((w, h)) = cam.scaled_from {
        let (sx, sy) = (img.width as f64 / w as f64, img.height as f64 / h as f64);
        warnings.push(if (sx / sy - 1.0).abs() > 0.01 {
            format!(
                "the camera describes a {w}x{h} image, this one is {}x{}: its aspect ratio differs (x{sx:.3}                  horizontally, x{sy:.3} vertically), so it is not a resized copy of the camera's image (a crop                  needs a camera.toml of its own); intrinsics stretched anyway, the depth scale cannot be trusted",
                img.width, img.height
            )
        } else {
            format!("the camera describes a {w}x{h} image, this one is {}x{}: intrinsics scaled", img.width, img.height)
        });
    }
    let valid_ground = cam.ground_net.count_valid() as f64 / (net.0 * net.1) as f64;
    let tau = tau_rule(PATHWAY_WIDTH_M, cam.height_m, net.1, net.0);
    let min_att = a.min_attention.unwrap_or(tau / 2.0);
    let coverage = att.map(|t| t.mean(Kind::Float).double_value(&[]));
    if valid_ground == 0.0 {
        warnings.push(
            "the ground prior is empty (camera looking up, or a wrong mount): the scale of this frame cannot be trusted"
                .into(),
        );
    } else if let Some(c) = coverage {
        if c < min_att {
            warnings.push(format!(
                "ground attention covers {:.1}% of the image, below {:.1}%: the network does not see the ground it expects; the scale of this frame cannot be trusted",
                100.0 * c,
                100.0 * min_att
            ));
        }
    }
    for w in &warnings {
        eprintln!("warning: {}: {w}", path.display());
    }
    if save.contains(&"npy") {
        write_depth_npy(&out("depth.npy"), &depth)?;
    }
    if save.contains(&"png") {
        write_depth_png(&out("depth.png"), &depth)?;
    }
    if save.contains(&"viz") {
        let rgb = groco_core::io::colormap::depth_to_magma_rgb(&depth, 95.0);
        write_rgb8_png(&out("viz.png"), depth.width, depth.height, &rgb)?;
    }
    if save.contains(&"attn") {
        if let Some(t) = att {
            let g = (t.get(0).clamp(0.0, 1.0) * 255.0).round().to_kind(Kind::Uint8).contiguous();
            let mut data = vec![0u8; net.0 * net.1];
            g.copy_data(&mut data, net.0 * net.1);
            write_grey8_png(&out("attn.png"), net.0, net.1, &data)?;
        }
    }
    if save.contains(&"ground") {
        write_grey8_png(&out("ground.png"), net.0, net.1, &ground_to_u8(&cam.ground_net, max_m))?;
    }
    if save.contains(&"ply") {
        let (pts, cols) = groco_core::geometry::pointcloud::depth_to_points(&depth, &cam.k_native, Some(img))?;
        write_ply(&out("ply"), &pts, &cols)?;
    }
    let json = serde_json::json!({
        "image": path,
        "size": [img.width, img.height],
        "network_size": [net.0, net.1],
        "intrinsics": {"fx": cam.k_native.fx, "fy": cam.k_native.fy, "cx": cam.k_native.cx, "cy": cam.k_native.cy},
        "camera_height_m": cam.height_m,
        "ground_prior_fraction": valid_ground,
        "attention_coverage": coverage,
        "attention_warning_threshold": min_att,
        "depth_m": {"min": depth.data_m.iter().copied().fold(f32::INFINITY, f32::min), "max": depth.data_m.iter().copied().fold(0.0f32, f32::max)},
        "warnings": warnings,
    });
    let jp = out("json");
    groco_core::io::write_atomic(&jp, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("writing {}", jp.display()))?;
    Ok(format!(
        "{}: {}x{} -> {} (attention {:.1}%{})",
        path.display(),
        img.width,
        img.height,
        a.out.join(&stem).display(),
        100.0 * coverage.unwrap_or(f64::NAN),
        if warnings.is_empty() { String::new() } else { format!(", {} warning(s)", warnings.len()) }
    ))
}
