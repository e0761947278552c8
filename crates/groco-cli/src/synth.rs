//! `groco synth`: the built-in synthetic driving world, written in KITTI raw layout.

use std::fmt;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use groco_core::geometry::PixelAlignment;
use groco_core::Intrinsics;
use groco_synth::rig::Preset;
use groco_synth::style_file::{read_style, style_toml};
use groco_synth::world::{DriveParams, StylePreset, WorldStyle};
use groco_synth::writer::{check_target, write_world, ExplicitCamera, SynthConfig};
use indicatif::{ProgressBar, ProgressStyle};

use crate::common::{finite_f64, positive_f64};

#[derive(Copy, Clone, Debug, ValueEnum)]
pub enum PresetArg {
    /// KITTI camera 2: 1242x375, f=721.5377, 1.65 m, level.
    Kitti,
    /// DDAD front camera: 1936x1216, f=2180, 1.55 m.
    Ddad,
    /// KITTI intrinsics at 2.2 m, pitched down 3 degrees.
    Highcam,
}

/// A named world style (`groco_synth::world::StylePreset`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum StyleArg {
    /// groco's original world: no close traffic, cars only, no people or trees, sunny, no shadows,
    /// a clean sensor, the camera exactly as given.
    Classic,
    /// Broad domain randomisation of traffic, people, scenery, road, light, sensor and camera.
    Varied,
    /// Another broad distribution (denser heavy traffic, more bad weather and sensor degradation),
    /// for evaluating transfer.
    Harsh,
}

impl StyleArg {
    pub fn preset(self) -> StylePreset {
        match self {
            StyleArg::Classic => StylePreset::Classic,
            StyleArg::Varied => StylePreset::Varied,
            StyleArg::Harsh => StylePreset::Harsh,
        }
    }
}

/// `--style`: a preset name or a TOML file of `WorldStyle`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StyleChoice {
    Preset(StyleArg),
    File(PathBuf),
}

impl fmt::Display for StyleChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StyleChoice::Preset(p) => write!(f, "{}", p.to_possible_value().expect("no skipped variants").get_name()),
            StyleChoice::File(p) => write!(f, "{}", p.display()),
        }
    }
}

/// Parses `--style`: `classic`, `varied`, `harsh`, or a path ending in `.toml` (or an existing file).
pub fn parse_style_choice(s: &str) -> Result<StyleChoice, String> {
    if let Ok(p) = StyleArg::from_str(s, true) {
        return Ok(StyleChoice::Preset(p));
    }
    let path = PathBuf::from(s);
    if s.ends_with(".toml") || path.is_file() {
        return Ok(StyleChoice::File(path));
    }
    Err(format!("expected a preset (classic, varied, harsh) or a .toml style file, got '{s}'"))
}

impl StyleChoice {
    /// The style it names (a file is read and validated; errors name the file and the field).
    pub fn style(&self) -> Result<WorldStyle> {
        match self {
            StyleChoice::Preset(p) => Ok(p.preset().style()),
            StyleChoice::File(path) => Ok(read_style(path).context("--style")?),
        }
    }
}

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Output directory (KITTI raw layout). Must be absent or empty unless --force.
    #[arg(long, required_unless_present = "print_style")]
    pub out: Option<PathBuf>,
    /// World style: classic (groco's original world), varied (domain randomisation, the default),
    /// harsh (another distribution, for transfer tests), or a TOML file of a WorldStyle (sections
    /// [traffic] [people] [scenery] [road] [light] [sensor] [camera]; missing fields: varied).
    #[arg(long, value_name = "classic|varied|harsh|FILE.toml", value_parser = parse_style_choice, default_value = "varied")]
    pub style: StyleChoice,
    /// Print a preset's style as TOML (to edit and pass back with --style FILE.toml) and exit.
    #[arg(long, value_enum, value_name = "PRESET")]
    pub print_style: Option<StyleArg>,
    #[arg(long, value_enum, default_value_t = PresetArg::Kitti)]
    pub preset: PresetArg,
    /// Number of drives (the last 20% are held out as the test split).
    #[arg(long, default_value_t = 4)]
    pub drives: usize,
    /// Frames per drive (split lists use frames 1..N-2, so each has both neighbours).
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image width; without --fx.. the preset's intrinsics are scaled to the new size.
    #[arg(long, requires = "height")]
    pub width: Option<usize>,
    #[arg(long, requires = "width")]
    pub height: Option<usize>,
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub fx: Option<f64>,
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub fy: Option<f64>,
    #[arg(long, value_parser = finite_f64, allow_negative_numbers = true)]
    pub cx: Option<f64>,
    #[arg(long, value_parser = finite_f64, allow_negative_numbers = true)]
    pub cy: Option<f64>,
    /// Camera height above the ground, metres.
    #[arg(long = "camera-height", value_parser = positive_f64, allow_negative_numbers = true)]
    pub camera_height_m: Option<f64>,
    /// Camera pitch in degrees (> 0 looks up).
    #[arg(long = "pitch", value_parser = finite_f64, allow_negative_numbers = true)]
    pub pitch_deg: Option<f64>,
    /// Camera roll in degrees (> 0 clockwise seen from behind).
    #[arg(long = "roll", value_parser = finite_f64, allow_negative_numbers = true)]
    pub roll_deg: Option<f64>,
    /// Camera yaw relative to the vehicle in degrees (> 0 right).
    #[arg(long = "yaw", value_parser = finite_f64, allow_negative_numbers = true)]
    pub yaw_deg: Option<f64>,
    /// Draw each drive's camera height uniformly from [A, B] (instead of one --camera-height).
    #[arg(long = "camera-height-range", num_args = 2, value_names = ["A", "B"], value_parser = finite_f64, allow_negative_numbers = true, conflicts_with = "camera_height_m")]
    pub camera_height_range_m: Option<Vec<f64>>,
    /// Draw each drive's pitch uniformly from [A, B] degrees (instead of one --pitch).
    #[arg(long = "pitch-range", num_args = 2, value_names = ["A", "B"], value_parser = finite_f64, allow_negative_numbers = true, conflicts_with = "pitch_deg")]
    pub pitch_range_deg: Option<Vec<f64>>,
    /// Draw each drive's roll uniformly from [A, B] degrees (instead of one --roll).
    #[arg(long = "roll-range", num_args = 2, value_names = ["A", "B"], value_parser = finite_f64, allow_negative_numbers = true, conflicts_with = "roll_deg")]
    pub roll_range_deg: Option<Vec<f64>>,
    /// Also simulate a 64-beam spinning LiDAR (velodyne_points/data/*.bin).
    #[arg(long)]
    pub lidar: bool,
    /// Also render the right camera (image_03, 0.54 m baseline).
    #[arg(long)]
    pub stereo: bool,
    /// Replace a non-empty --out that holds an earlier groco synth world (and nothing else).
    #[arg(long)]
    pub force: bool,
}

/// The configuration the arguments describe.
pub fn config(a: &SynthArgs) -> Result<SynthConfig> {
    let mut rig = match a.preset {
        PresetArg::Kitti => Preset::Kitti,
        PresetArg::Ddad => Preset::Ddad,
        PresetArg::Highcam => Preset::Highcam,
    }
    .rig();
    if let (Some(w), Some(h)) = (a.width, a.height) {
        if w == 0 || h == 0 {
            bail!("--width and --height must be positive, got {w}x{h}");
        }
        rig.intrinsics = rig.intrinsics.resized(w, h, PixelAlignment::Groco);
    }
    let k = rig.intrinsics;
    rig.intrinsics = Intrinsics::new(
        a.fx.unwrap_or(k.fx),
        a.fy.unwrap_or(k.fy),
        a.cx.unwrap_or(k.cx),
        a.cy.unwrap_or(k.cy),
        k.width,
        k.height,
    )?;
    let explicit = ExplicitCamera {
        height: a.camera_height_m.is_some(),
        pitch: a.pitch_deg.is_some(),
        roll: a.roll_deg.is_some(),
        intrinsics: a.fx.is_some() || a.fy.is_some() || a.cx.is_some() || a.cy.is_some(),
    };
    rig.height_m = a.camera_height_m.unwrap_or(rig.height_m);
    rig.pitch_deg = a.pitch_deg.unwrap_or(rig.pitch_deg);
    rig.roll_deg = a.roll_deg.unwrap_or(rig.roll_deg);
    rig.yaw_deg = a.yaw_deg.unwrap_or(rig.yaw_deg);
    let range = |v: &Option<Vec<f64>>| v.as_ref().map(|v| (v[0], v[1]));
    Ok(SynthConfig {
        rig,
        drives: a.drives,
        frames: a.frames,
        seed: a.seed,
        height_range_m: range(&a.camera_height_range_m),
        pitch_range_deg: range(&a.pitch_range_deg),
        roll_range_deg: range(&a.roll_range_deg),
        explicit,
        lidar: a.lidar,
        stereo: a.stereo,
        drive_params: DriveParams { style: a.style.style()?, ..DriveParams::default() },
    })
}

pub fn run(a: SynthArgs) -> Result<()> {
    if let Some(p) = a.print_style {
        print!("{}", style_toml(&p.preset().style()));
        return Ok(());
    }
    let Some(out) = a.out.clone() else { bail!("--out is required") };
    let cfg = config(&a)?;
    cfg.validate()?;
    // What --force replaces is said before anything happens (write_world checks again).
    let target = check_target(&out, a.force)?;
    if let Some(n) = target.replaces {
        eprintln!("--force: replacing the earlier groco synth world {} ({n} entries)", target.path.display());
    }
    let total = (cfg.drives * cfg.frames) as u64;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("synth [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})")
            .unwrap()
            .progress_chars("=> "),
    );
    let started = std::time::Instant::now();
    let ext = write_world(&cfg, &out, a.force, &|done| bar.set_position(done))?;
    bar.finish_and_clear();
    let k = cfg.rig.intrinsics;
    println!(
        "wrote {} drives x {} frames ({}x{}{}{}), style {}, to {} in {:.1} s",
        cfg.drives,
        cfg.frames,
        k.width,
        k.height,
        if cfg.lidar { ", LiDAR" } else { "" },
        if cfg.stereo { ", stereo" } else { "" },
        a.style,
        out.display(),
        started.elapsed().as_secs_f64()
    );
    for (name, d) in &ext.drives {
        let i = d.intrinsics;
        println!(
            "  {name}: {} split, camera {:.3} m, pitch {:.2}°, roll {:.2}°, yaw {:.2}°, f {:.1} px, c ({:.1}, {:.1}), {} moving car{}, sensor: {}",
            d.split,
            d.camera_height_m,
            d.pitch_deg,
            d.roll_deg,
            d.yaw_deg,
            i.fx,
            i.cx,
            i.cy,
            d.moving_cars,
            if d.moving_cars == 1 { "" } else { "s" },
            d.sensor.summary()
        );
    }
    let style_file = if cfg.drive_params.style == WorldStyle::classic() { "" } else { ", style.toml" };
    println!(
        "splits in {}/splits, per-drive camera.toml, extrinsics.json, contact_sheet.png{style_file}",
        out.display()
    );
    Ok(())
}
