//! `groco import-weights`: released GroCo / Monodepth2 PyTorch weights (`encoder.pth` + `depth.pth`,
//! and Monodepth2's `pose_encoder.pth` + `pose.pth`) become a groco run directory (issue #17).
//!
//! The files are read by groco's own restricted reader (`import_weights/`: zip and legacy
//! `torch.save` formats, no pickled code ever run), the architecture is detected from the tensors
//! (ResNet depth from the blocks, width from conv1, GroCo vs Monodepth2 from the ground-attention
//! head, input size from `encoder.pth`'s `height` / `width`), every tensor is checked against the
//! groco model of that architecture, and `weights.safetensors` (the metadata of a trained
//! checkpoint), `config.toml` and `import.json` are written into `--out` whole or not at all.
//!
//! Key mapping: groco's VarStore paths are GroCo's keys (`encoder.*` from `encoder.pth`,
//! `decoder.*`, `ground_attn.*`, `scale_param` from `depth.pth`); Monodepth2's pose files go under
//! `pose_encoder.` and `pose.` (its PoseDecoder's `net.0` ... `net.3` are groco's `pose.net.0` ...).
//! Ignored: torchvision's unused `encoder.fc.*`, BatchNorm's `num_batches_tracked` and the ints
//! `height`, `width` and bool `use_stereo` of `encoder.pth`.

mod pickle;
mod torch_file;
mod zip;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use groco_core::dataset::TauSetting;
use groco_core::geometry::camera_file::CameraFile;
use groco_core::geometry::ground::PATHWAY_WIDTH_M;
use groco_train::checkpoint::{weights_metadata, POSE_WEIGHTS_KEY, POSE_WEIGHTS_UNTRAINED};
use groco_train::config::{Config, EncoderName, ModelKind};
use groco_train::model::Model;
use serde_json::json;
use tch::{Device, Kind, Tensor};

use torch_file::{Entry, TorchFile};

/// The files of an import directory.
pub const WEIGHTS_FILE: &str = "weights.safetensors";
pub const CONFIG_FILE: &str = "config.toml";
pub const IMPORT_FILE: &str = "import.json";
pub const CAMERA_FILE: &str = "camera.toml";

/// How many keys each list of a mismatch error shows.
const MAX_LISTED: usize = 12;

#[derive(Args, Debug)]
#[command(after_help = "Examples:\n  groco import-weights --dir GroCo_weights --out runs/groco_released\n  \
groco import-weights --dir mono_640x192 --out runs/md2 (monodepth2: encoder, depth, pose_encoder, pose)\n\
Both torch.save formats are read (zip, PyTorch >= 1.6, and the legacy one of monodepth2's 2019 release) by \
groco's own restricted reader: pickled code is never run, a file that holds any is refused.")]
pub struct ImportWeightsArgs {
    /// A directory with encoder.pth and depth.pth (and Monodepth2's pose_encoder.pth + pose.pth,
    /// taken when both are there).
    #[arg(long, conflicts_with_all = ["encoder", "depth", "pose_encoder", "pose"])]
    pub dir: Option<PathBuf>,
    /// The depth encoder's weights (GroCo / Monodepth2 encoder.pth).
    #[arg(long, requires = "depth")]
    pub encoder: Option<PathBuf>,
    /// The depth decoder's weights (depth.pth; GroCo's holds the ground-attention head and θ).
    #[arg(long, requires = "encoder")]
    pub depth: Option<PathBuf>,
    /// Monodepth2's pose encoder (pose_encoder.pth), with --pose.
    #[arg(long, requires = "pose")]
    pub pose_encoder: Option<PathBuf>,
    /// Monodepth2's pose decoder (pose.pth), with --pose-encoder.
    #[arg(long, requires = "pose_encoder")]
    pub pose: Option<PathBuf>,
    /// The groco run directory to write (weights.safetensors, config.toml, import.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Network input width (default: encoder.pth's `width`).
    #[arg(long)]
    pub width: Option<usize>,
    /// Network input height (default: encoder.pth's `height`).
    #[arg(long)]
    pub height: Option<usize>,
    /// The camera the model is used with: τ from the paper's rule with its height (copied to
    /// the run as camera.toml). Default: the rule per sample (data.dataset.tau).
    #[arg(long, conflicts_with = "tau")]
    pub camera: Option<PathBuf>,
    /// A fixed ground-attention proportion τ in (0, 1] instead of the rule.
    #[arg(long, value_parser = crate::common::unit_interval_f64)]
    pub tau: Option<f64>,
    /// Replace an existing --out that holds only an earlier import's files.
    #[arg(long)]
    pub force: bool,
}

/// The four source files; `what` names each in messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Source {
    Encoder,
    Depth,
    PoseEncoder,
    Pose,
}

impl Source {
    fn flag(self) -> &'static str {
        match self {
            Source::Encoder => "--encoder",
            Source::Depth => "--depth",
            Source::PoseEncoder => "--pose-encoder",
            Source::Pose => "--pose",
        }
    }

    fn file_name(self) -> &'static str {
        match self {
            Source::Encoder => "encoder.pth",
            Source::Depth => "depth.pth",
            Source::PoseEncoder => "pose_encoder.pth",
            Source::Pose => "pose.pth",
        }
    }
}

/// A read source file.
struct Loaded {
    source: Source,
    path: PathBuf,
    file: TorchFile,
}

impl Loaded {
    fn get(&self, key: &str) -> Option<&Entry> {
        self.file.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    fn tensor(&self, key: &str) -> Option<&Tensor> {
        match self.get(key) {
            Some(Entry::Tensor(t)) => Some(t),
            _ => None,
        }
    }

    fn name(&self) -> String {
        self.path.display().to_string()
    }
}

/// The paths of the source files.
fn sources(a: &ImportWeightsArgs) -> Result<Vec<(Source, PathBuf)>> {
    if let Some(dir) = &a.dir {
        if !dir.is_dir() {
            bail!("--dir {}: not a directory", dir.display());
        }
        let mut v = Vec::new();
        for s in [Source::Encoder, Source::Depth] {
            let p = dir.join(s.file_name());
            if !p.exists() {
                bail!(
                    "--dir {}: no {} (a released model has encoder.pth and depth.pth; give other names with \
                     --encoder / --depth)",
                    dir.display(),
                    s.file_name()
                );
            }
            v.push((s, p));
        }
        let (pe, p) = (dir.join("pose_encoder.pth"), dir.join("pose.pth"));
        match (pe.exists(), p.exists()) {
            (true, true) => v.extend([(Source::PoseEncoder, pe), (Source::Pose, p)]),
            (false, false) => {}
            (true, false) => bail!("--dir {}: pose_encoder.pth without pose.pth (both or neither)", dir.display()),
            (false, true) => bail!("--dir {}: pose.pth without pose_encoder.pth (both or neither)", dir.display()),
        }
        return Ok(v);
    }
    let (Some(e), Some(d)) = (&a.encoder, &a.depth) else {
        bail!("give the weights: --dir DIR, or --encoder encoder.pth --depth depth.pth");
    };
    let mut v = vec![(Source::Encoder, e.clone()), (Source::Depth, d.clone())];
    if let (Some(pe), Some(p)) = (&a.pose_encoder, &a.pose) {
        v.extend([(Source::PoseEncoder, pe.clone()), (Source::Pose, p.clone())]);
    }
    Ok(v)
}

/// Reads a source, refusing pickled code and objects with the key they sit at.
fn load(source: Source, path: &Path) -> Result<Loaded> {
    let file = torch_file::read(path).with_context(|| source.flag())?;
    for (k, v) in &file.entries {
        if let Entry::Object(class) = v {
            bail!(
                "{}: key {k:?} holds an object of class {class} (a pickled Python object, not built here): a \
                 weights file holds tensors, numbers and plain containers only (save the model's state_dict()). \
                 Nothing written",
                path.display()
            );
        }
        if let Entry::Code(what) = v {
            bail!(
                "{}: refused: key {k:?} is {what}. A weights file holds tensors, numbers and plain containers \
                 only (groco's reader knows only the globals torch.save writes: {}); this one would run code when \
                 unpickled by Python (torch.load without weights_only): do not load it anywhere. Nothing written",
                path.display(),
                pickle::ALLOWED.join(", ")
            );
        }
    }
    Ok(Loaded { source, path: path.to_owned(), file })
}

/// A ResNet encoder as its tensors describe it (keys under `encoder.`).
#[derive(Debug)]
struct EncoderArch {
    encoder: EncoderName,
    width_mult: f64,
    in_channels: i64,
}

/// ResNet depth, width and input channels from `encoder.conv1.weight` and the blocks of the layers.
fn detect_encoder(f: &Loaded) -> Result<EncoderArch> {
    let Some(conv1) = f.tensor("encoder.conv1.weight") else {
        let keys: Vec<&str> = f.file.entries.iter().map(|(k, _)| k.as_str()).take(6).collect();
        let hint = if keys.iter().any(|k| k.starts_with("decoder.") || k.starts_with("net.")) {
            " (it looks like a decoder's file: are the files swapped?)"
        } else {
            ""
        };
        bail!(
            "{}: no tensor encoder.conv1.weight: not a GroCo / Monodepth2 {}{hint}; its keys: {}",
            f.name(),
            f.source.file_name(),
            keys.join(", ")
        );
    };
    let s = conv1.size();
    if s.len() != 4 {
        bail!("{}: encoder.conv1.weight has shape {s:?}, not a convolution's [out, in, 7, 7]", f.name());
    }
    let blocks: Vec<usize> = (1..=4)
        .map(|l| (0..).take_while(|b| f.tensor(&format!("encoder.layer{l}.{b}.conv1.weight")).is_some()).count())
        .collect();
    let bottleneck = f.tensor("encoder.layer1.0.conv3.weight").is_some();
    let encoder = match (bottleneck, blocks.as_slice()) {
        (false, [2, 2, 2, 2]) => EncoderName::Resnet18,
        (false, [3, 4, 6, 3]) => EncoderName::Resnet34,
        (true, [3, 4, 6, 3]) => EncoderName::Resnet50,
        _ => bail!(
            "{}: a ResNet with {blocks:?} {} blocks per layer: groco builds ResNet-18, -34 and -50 only",
            f.name(),
            if bottleneck { "bottleneck" } else { "basic" }
        ),
    };
    let width_mult = s[0] as f64 / 64.0;
    if groco_nn::resnet::scaled_channels(64, width_mult) != s[0] || !(width_mult > 0.0 && width_mult <= 4.0) {
        bail!("{}: encoder.conv1.weight has {} output channels: not a ResNet width groco builds", f.name(), s[0]);
    }
    Ok(EncoderArch { encoder, width_mult, in_channels: s[1] })
}

/// What the files hold: the model kind and both encoders.
#[derive(Debug)]
struct Detected {
    kind: ModelKind,
    depth: EncoderArch,
    pose: Option<EncoderArch>,
}

fn detect(files: &[Loaded]) -> Result<Detected> {
    let by = |s: Source| files.iter().find(|f| f.source == s);
    let enc = by(Source::Encoder).expect("always read");
    let dep = by(Source::Depth).expect("always read");
    let depth = detect_encoder(enc)?;
    let head = dep.file.entries.iter().any(|(k, _)| k.starts_with("ground_attn.") || k == "scale_param");
    let kind = if head { ModelKind::Groco } else { ModelKind::Monodepth2 };
    let want = if head { 4 } else { 3 };
    if depth.in_channels != want {
        bail!(
            "{}: encoder.conv1.weight takes {} input channels, but {} {} the ground-attention head (ground_attn.*, \
             scale_param): a {} encoder takes {want} (RGB{}). Are these files of two different models?",
            enc.name(),
            depth.in_channels,
            dep.name(),
            if head { "has" } else { "has not" },
            if head { "GroCo" } else { "Monodepth2" },
            if head { " + ground" } else { "" }
        );
    }
    if !dep.file.entries.iter().any(|(k, _)| k.starts_with("decoder.")) {
        bail!("{}: no decoder.* tensors: not a GroCo / Monodepth2 depth.pth", dep.name());
    }
    let pose = match by(Source::PoseEncoder) {
        Some(pe) => {
            let p = detect_encoder(pe)?;
            if p.in_channels != 6 {
                bail!(
                    "{}: encoder.conv1.weight takes {} input channels; Monodepth2's pose encoder takes two frames (6)",
                    pe.name(),
                    p.in_channels
                );
            }
            Some(p)
        }
        None => None,
    };
    Ok(Detected { kind, depth, pose })
}

/// The network input size: the flags, else encoder.pth's `width` / `height`; and where it came from.
fn input_size(a: &ImportWeightsArgs, enc: &Loaded) -> Result<(usize, usize, String)> {
    let int = |k: &str| match enc.get(k) {
        Some(Entry::Int(v)) => Ok(Some(*v)),
        None => Ok(None),
        Some(other) => bail!("{}: key {k:?} is {}, not an int", enc.name(), other.describe()),
    };
    let (fw, fh) = (int("width")?, int("height")?);
    let file = fw.zip(fh).map(|(w, h)| format!("encoder.pth's {w}x{h}"));
    let (w, h, from) = match (a.width, a.height, fw, fh) {
        (Some(w), Some(h), ..) => (
            w as i64,
            h as i64,
            format!("--width / --height{}", file.map(|f| format!(", over {f}")).unwrap_or_default()),
        ),
        (w, h, Some(fw), Some(fh)) => {
            let from = match (w, h) {
                (None, None) => "encoder.pth's width / height".to_string(),
                (Some(_), _) => "--width, encoder.pth's height".to_string(),
                (_, Some(_)) => "encoder.pth's width, --height".to_string(),
            };
            (w.map(|v| v as i64).unwrap_or(fw), h.map(|v| v as i64).unwrap_or(fh), from)
        }
        _ => bail!(
            "{}: no `width` / `height` entries (GroCo and Monodepth2 store the training size there): pass --width W \
             --height H, the size the model was trained at (KITTI: 640 x 192)",
            enc.name()
        ),
    };
    if w <= 0 || h <= 0 || w > i64::from(u32::MAX) || h > i64::from(u32::MAX) {
        bail!("{}: input size {w} x {h} ({from}) is out of range", enc.name());
    }
    crate::common::check_network_size(w as usize, h as usize).with_context(|| format!("input size ({from})"))?;
    Ok((w as usize, h as usize, from))
}

/// `Some(why)` when a file key is one groco does not use (documented in the module doc).
fn ignored(source: Source, key: &str, v: &Entry) -> Option<&'static str> {
    let encoder = matches!(source, Source::Encoder | Source::PoseEncoder);
    match v {
        Entry::Tensor(_) if key.ends_with(".num_batches_tracked") => Some("num_batches_tracked"),
        Entry::Tensor(_) if encoder && (key == "encoder.fc.weight" || key == "encoder.fc.bias") => {
            Some("encoder.fc (unused)")
        }
        Entry::Int(_) if encoder && (key == "height" || key == "width") => Some("height/width"),
        Entry::Bool(_) if encoder && key == "use_stereo" => Some("use_stereo"),
        _ => None,
    }
}

/// The source file and file key of a groco variable.
fn file_key(var: &str) -> (Source, String) {
    if let Some(k) = var.strip_prefix("pose_encoder.") {
        (Source::PoseEncoder, k.to_owned())
    } else if let Some(k) = var.strip_prefix("pose.") {
        (Source::Pose, k.to_owned())
    } else if var.starts_with("encoder.") {
        (Source::Encoder, var.to_owned())
    } else {
        (Source::Depth, var.to_owned())
    }
}

fn list(items: &[String]) -> String {
    let mut s: String = items.iter().take(MAX_LISTED).map(|i| format!("\n    {i}")).collect();
    if items.len() > MAX_LISTED {
        s.push_str(&format!("\n    ... and {} more", items.len() - MAX_LISTED));
    }
    s
}

/// What was taken from each file, for the summary and import.json.
#[derive(Default)]
struct Taken {
    tensors: BTreeMap<Source, usize>,
    ignored: BTreeMap<Source, BTreeMap<&'static str, usize>>,
    converted: Vec<String>,
}

/// Checks every file entry against the model's variables and copies the tensors in; nothing is
/// copied unless everything fits. The error lists missing, unexpected and mis-shaped keys.
fn fill_model(model: &Model, files: &[Loaded], arch: &str) -> Result<Taken> {
    let vars: HashMap<String, Tensor> = model.vs.variables().into_iter().collect();
    let has = |s: Source| files.iter().any(|f| f.source == s);
    let mut wanted: BTreeMap<(Source, String), &Tensor> = BTreeMap::new();
    for (name, t) in &vars {
        let (src, key) = file_key(name);
        if has(src) {
            wanted.insert((src, key), t);
        }
    }
    let (mut missing, mut unexpected, mut misshaped) = (Vec::new(), Vec::new(), Vec::new());
    let mut taken = Taken::default();
    let mut copies: Vec<(&Tensor, Tensor)> = Vec::new();
    for f in files {
        for (k, v) in &f.file.entries {
            let Some(dst) = wanted.get(&(f.source, k.clone())) else {
                if let Some(why) = ignored(f.source, k, v) {
                    *taken.ignored.entry(f.source).or_default().entry(why).or_default() += 1;
                } else {
                    let what = match v {
                        Entry::Tensor(t) => format!("{:?}", t.size()),
                        other => other.describe(),
                    };
                    unexpected.push(format!("{}: {k} {what}", f.source.file_name()));
                }
                continue;
            };
            match v {
                Entry::Tensor(t) if t.size() == dst.size() && is_float(t.kind()) => {
                    if t.kind() != Kind::Float {
                        taken.converted.push(format!("{k} ({:?} -> float32)", t.kind()));
                    }
                    copies.push((dst, t.shallow_clone()));
                    *taken.tensors.entry(f.source).or_default() += 1;
                }
                Entry::Tensor(t) => misshaped.push(format!(
                    "{}: {k} is a {:?} tensor {:?}, the model's is float {:?}",
                    f.source.file_name(),
                    t.kind(),
                    t.size(),
                    dst.size()
                )),
                other => misshaped.push(format!(
                    "{}: {k} is {}, the model's is a float tensor {:?}",
                    f.source.file_name(),
                    other.describe(),
                    dst.size()
                )),
            }
        }
    }
    for ((src, key), t) in &wanted {
        let f = files.iter().find(|f| f.source == *src).expect("wanted only for read files");
        if f.get(key).is_none() {
            missing.push(format!("{}: {key} {:?}", src.file_name(), t.size()));
        }
    }
    if !(missing.is_empty() && unexpected.is_empty() && misshaped.is_empty()) {
        let mut msg = format!("the files do not fit the {arch} model their tensors describe:");
        for (what, v) in [("missing", &missing), ("unexpected", &unexpected), ("mis-shaped", &misshaped)] {
            if !v.is_empty() {
                msg.push_str(&format!("\n  {} {what}:{}", v.len(), list(v)));
            }
        }
        let names: Vec<String> = files.iter().map(|f| format!("{} = {}", f.source.file_name(), f.name())).collect();
        msg.push_str(&format!("\n  ({}); nothing written", names.join(", ")));
        bail!(msg);
    }
    tch::no_grad(|| -> Result<()> {
        for (dst, src) in copies {
            dst.shallow_clone().f_copy_(&src.f_to_kind(Kind::Float)?)?;
        }
        Ok(())
    })?;
    Ok(taken)
}

fn is_float(k: Kind) -> bool {
    matches!(k, Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16)
}

/// Whether a path in --out is one an import writes (what --force may replace).
fn is_ours(p: &Path) -> bool {
    p.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| [WEIGHTS_FILE, CONFIG_FILE, IMPORT_FILE, CAMERA_FILE].contains(&n))
}

fn kind_name(k: ModelKind) -> &'static str {
    match k {
        ModelKind::Groco => "groco",
        ModelKind::Monodepth2 => "monodepth2",
    }
}

pub fn run(a: ImportWeightsArgs) -> Result<()> {
    let srcs = sources(&a)?;
    let files: Vec<Loaded> = srcs.iter().map(|(s, p)| load(*s, p)).collect::<Result<_>>()?;
    let det = detect(&files)?;
    let enc = &files[0];
    let (width, height, size_from) = input_size(&a, enc)?;

    let mut cfg = Config::default();
    cfg.model.kind = det.kind;
    cfg.model.encoder = det.depth.encoder;
    cfg.model.width_mult = det.depth.width_mult;
    if let Some(p) = &det.pose {
        cfg.model.pose_encoder = p.encoder;
        cfg.model.pose_width_mult = p.width_mult;
    }
    cfg.data.dataset.width = width;
    cfg.data.dataset.height = height;
    let mut camera_text = None;
    let tau_note = if let Some(t) = a.tau {
        cfg.data.dataset.tau = TauSetting::Fixed(t);
        format!("{t} (--tau)")
    } else if let Some(p) = &a.camera {
        let text = std::fs::read_to_string(p).with_context(|| format!("--camera {}", p.display()))?;
        let cam = CameraFile::read(p)?.camera();
        let t = cam.tau(PATHWAY_WIDTH_M, width, height);
        if !(t.is_finite() && t > 0.0 && t <= 1.0) {
            bail!(
                "--camera {}: the τ rule gives {t} at {width}x{height} (camera height {} m)",
                p.display(),
                cam.height_m()
            );
        }
        cfg.data.dataset.tau = TauSetting::Fixed(t);
        camera_text = Some(text);
        format!("{t:.4} (the rule with --camera's height {:.3} m, pathway {PATHWAY_WIDTH_M} m)", cam.height_m())
    } else {
        match cfg.data.dataset.tau {
            TauSetting::Rule { pathway_width_m } => {
                format!("the rule per sample (pathway {pathway_width_m} m; KITTI's 1.65 m camera at 640x192: 0.25)")
            }
            TauSetting::Fixed(t) => format!("{t}"),
        }
    };
    cfg.validate(Path::new("(the imported model's config)"))?;

    tch::manual_seed(0);
    let model = tch::no_grad(|| Model::new(&cfg.model, &cfg.loss, cfg.data.dataset.max_ground_depth_m, Device::Cpu))?;
    let arch = format!(
        "{} {} x{}{}",
        kind_name(det.kind),
        det.depth.encoder.as_str(),
        det.depth.width_mult,
        det.pose.as_ref().map(|p| format!(" + pose {} x{}", p.encoder.as_str(), p.width_mult)).unwrap_or_default()
    );
    let taken = fill_model(&model, &files, &arch)?;
    if let Some(k) = groco_train::checkpoint::first_non_finite_weight(&model) {
        let (src, key) = file_key(&k);
        let file = files.iter().find(|f| f.source == src).map(Loaded::name).unwrap_or_default();
        bail!("{file}: tensor {key} holds a NaN or an infinity: broken weights; nothing written");
    }
    let theta = model.depth.theta().map(|t| t.double_value(&[]));
    let pose_imported = det.pose.is_some();

    let mut meta = weights_metadata(&cfg, &model, 0);
    meta.insert("source".into(), "groco import-weights".into());
    meta.insert(
        "imported_from".into(),
        files.iter().map(|f| f.path.display().to_string()).collect::<Vec<_>>().join(", "),
    );
    if !pose_imported {
        meta.insert(POSE_WEIGHTS_KEY.into(), POSE_WEIGHTS_UNTRAINED.into());
    }
    let import_json = json!({
        "format": "groco-import-v1",
        "architecture": kind_name(det.kind),
        "encoder": det.depth.encoder.as_str(),
        "width_mult": det.depth.width_mult,
        "input_size": [width, height],
        "input_size_from": size_from,
        "theta": theta,
        "tau": tau_note,
        "pose": det.pose.as_ref().map(|p| json!({"encoder": p.encoder.as_str(), "width_mult": p.width_mult})),
        "files": files.iter().map(|f| json!({
            "role": f.source.file_name(),
            "path": f.path.display().to_string(),
            "format": f.file.format.describe(),
            "unwrapped": f.file.unwrapped,
            "entries": f.file.entries.len(),
            "tensors_imported": taken.tensors.get(&f.source).copied().unwrap_or(0),
            "ignored": taken.ignored.get(&f.source).cloned().unwrap_or_default(),
        })).collect::<Vec<_>>(),
        "converted_to_float32": taken.converted,
    });

    let staged = crate::common::StagedDir::begin("--out", &a.out, a.force, "imported-weights files", &is_ours)?;
    let dir = staged.path().to_owned();
    groco_nn::weights::save_var_store(&dir.join(WEIGHTS_FILE), &model.vs, &meta)?;
    let header = format!(
        "# A {} model imported by `groco import-weights` from {}.\n# Its weights: weights.safetensors (this config is \
         also in its metadata). Train from them with `groco train --init <this directory>`.\n",
        arch,
        files.iter().map(|f| f.source.file_name()).collect::<Vec<_>>().join(", ")
    );
    let cp = dir.join(CONFIG_FILE);
    groco_core::io::write_atomic(&cp, (header + &cfg.to_toml()).as_bytes())
        .with_context(|| format!("writing {}", cp.display()))?;
    let ip = dir.join(IMPORT_FILE);
    groco_core::io::write_atomic(&ip, (serde_json::to_string_pretty(&import_json)? + "\n").as_bytes())
        .with_context(|| format!("writing {}", ip.display()))?;
    if let Some(text) = &camera_text {
        let p = dir.join(CAMERA_FILE);
        groco_core::io::write_atomic(&p, text.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
    }
    let out = staged.commit()?;

    println!("imported {arch}: {width}x{height} (from {size_from})");
    match theta {
        Some(t) => println!("  θ (scale_param) = {t:.6}: output scale exp(θ) = {:.3} m", t.exp()),
        None => println!(
            "  disparity output: depth in [{}, {}] m (Monodepth2's sigmoid; relative scale)",
            cfg.model.min_depth_m, cfg.model.max_depth_m
        ),
    }
    println!("  τ: {tau_note}");
    for f in &files {
        let ign = taken
            .ignored
            .get(&f.source)
            .map(|m| m.iter().map(|(why, n)| format!("{n} {why}")).collect::<Vec<_>>().join(", "));
        println!(
            "  {} ({}): {} entries, {} tensors imported{}",
            f.name(),
            f.file.format.describe(),
            f.file.entries.len(),
            taken.tensors.get(&f.source).copied().unwrap_or(0),
            ign.map(|s| format!("; ignored: {s}")).unwrap_or_default()
        );
    }
    if !taken.converted.is_empty() {
        println!("  converted to float32: {}", taken.converted.join(", "));
    }
    if !pose_imported {
        println!(
            "  pose network: none in the files (weights.safetensors holds an untrained one; `train --init` starts it \
             from scratch or model.pose_pretrained)"
        );
    }
    println!(
        "-> {}: {WEIGHTS_FILE} ({} tensors), {CONFIG_FILE}, {IMPORT_FILE}{}",
        out.display(),
        model.vs.variables().len(),
        if camera_text.is_some() { format!(", {CAMERA_FILE}") } else { String::new() }
    );
    Ok(())
}
