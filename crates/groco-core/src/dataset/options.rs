//! Options of the KITTI training / evaluation dataset, readable from a TOML config table.
//!
//! ```toml
//! [data]
//! height = 192
//! width = 640
//! frame_offsets = [0, -1, 1]
//! train = true                 # draw flip / jitter / rotation augmentations
//! flip_prob = 0.5
//! jitter = { prob = 0.5, brightness = 0.2, contrast = 0.2, saturation = 0.2, hue = 0.1 }  # prob = 0 disables
//! rotation = { pitch_deg = 5.0, yaw_deg = 15.0, roll_deg = 5.0 }                          # omit: no rotation
//! ground = "auto"              # or { groco = { offset_below_lidar_m = 1.65 } } or { camera = { path = "cam.toml" } }
//! max_ground_depth_m = 100.0
//! tau = { rule = { pathway_width_m = 5.5 } }    # or { fixed = 0.25 }
//! gt = "none"                  # "dense" (proj_depth/groundtruth) or "velodyne"
//! cache_images = true
//! side_uses_own_calib = false
//! pixel_alignment = "groco"    # or "exact": K follows the image resize / flip exactly (PixelAlignment)
//! ```

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::geometry::ground::{GROCO_GROUND_OFFSET_BELOW_LIDAR_M, GROCO_MAX_DEPTH_M, PATHWAY_WIDTH_M};
use crate::geometry::rotation::RotationSampler;
use crate::geometry::{PixelAlignment, Rotation};

/// Everything that decides what a [`KittiDataset`](super::KittiDataset) sample contains.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatasetOptions {
    /// Network input height in pixels (KITTI: 192).
    pub height: usize,
    /// Network input width in pixels (KITTI: 640).
    pub width: usize,
    /// Temporal offsets of the frames of a sample, target first by convention (Monodepth2: `[0, -1, 1]`).
    pub frame_offsets: Vec<i32>,
    /// Training mode: draw flips, colour jitter and rotations. `false` (evaluation) returns the
    /// plain resized frames.
    pub train: bool,
    /// Probability of mirroring all frames of a sample left-right (Monodepth2: 0.5).
    pub flip_prob: f64,
    /// Photometric augmentation of the network-input copies (Monodepth2's `color_aug`); `prob = 0` disables it.
    pub jitter: Option<ColorJitter>,
    /// GroCo's rotation augmentation (paper §3.3); absent = none.
    pub rotation: Option<RotationAugmentation>,
    /// One fixed camera rotation applied to every sample when no augmentation is drawn (rotated
    /// evaluation, GroCo's `--rotations`: images warped, G recomputed, GT re-projected and cropped alike).
    pub eval_rotation: Option<Rotation>,
    /// Where the ground plane of each drive comes from.
    pub ground: GroundSource,
    /// Ground-prior values above this depth are set to 0 (GroCo zeroes beyond 100 m).
    pub max_ground_depth_m: f64,
    /// The ground-attention target proportion τ of each sample.
    pub tau: TauSetting,
    /// Which ground-truth depth to attach to each sample.
    pub gt: GtSource,
    /// Where [`GtSource::Dense`] maps live when not merged into the raw tree: a KITTI depth
    /// benchmark tree, searched as `<dir>/<drive>/…`, `<dir>/{train,val}/<drive>/…` and
    /// `<dir>/<date>/<drive>/…` (`…` = `proj_depth/groundtruth/image_0X/%010d.png`).
    pub gt_dir: Option<PathBuf>,
    /// Keep the resized, un-augmented frames in memory (only used without rotation augmentation).
    pub cache_images: bool,
    /// Byte budget of that cache in MiB; frames beyond it are decoded every time.
    pub cache_max_mib: usize,
    /// Right-camera (`r`) lines use camera 3's calibration; `false` = camera 2 for both, as GroCo
    /// does (the two rectified cameras share K and orientation; GroCo's `get_ground` uses camera 2).
    pub side_uses_own_calib: bool,
    /// How the network-size intrinsics (ground prior, view synthesis) follow the image resize and
    /// flip: GroCo's convention (default, parity) or the exact one (no ~1 % ground bias).
    pub pixel_alignment: PixelAlignment,
    /// Attach the true ground mask at network size where the drive has class maps
    /// (`<drive>/class/image_0X/`, written by `groco synth`), to measure the attention against it;
    /// frames without one, and rotated samples, get none.
    pub ground_mask: bool,
}

impl Default for DatasetOptions {
    /// GroCo / Monodepth2 training defaults at 192×640 without rotation augmentation.
    fn default() -> Self {
        Self {
            height: 192,
            width: 640,
            frame_offsets: vec![0, -1, 1],
            train: true,
            flip_prob: 0.5,
            jitter: Some(ColorJitter::default()),
            rotation: None,
            eval_rotation: None,
            ground: GroundSource::Auto,
            max_ground_depth_m: GROCO_MAX_DEPTH_M,
            tau: TauSetting::default(),
            gt: GtSource::None,
            gt_dir: None,
            cache_images: true,
            cache_max_mib: 4096,
            side_uses_own_calib: false,
            pixel_alignment: PixelAlignment::Groco,
            ground_mask: false,
        }
    }
}

impl DatasetOptions {
    /// Evaluation options: no augmentation, only the target frame.
    pub fn eval(height: usize, width: usize) -> Self {
        Self { height, width, frame_offsets: vec![0], train: false, ..Self::default() }
    }

    /// Checks every value; the message names the offending field and value.
    pub fn validate(&self) -> Result<(), String> {
        if self.height == 0 || self.width == 0 {
            return Err(format!("height and width must be positive, got {}x{}", self.height, self.width));
        }
        crate::limits::check_image_size(self.width, self.height, "width x height").map_err(|e| e.to_string())?;
        if self.frame_offsets.is_empty() {
            return Err("frame_offsets must not be empty".into());
        }
        for (i, a) in self.frame_offsets.iter().enumerate() {
            if self.frame_offsets[..i].contains(a) {
                return Err(format!("frame_offsets {:?} repeats offset {a}", self.frame_offsets));
            }
        }
        if !(0.0..=1.0).contains(&self.flip_prob) {
            return Err(format!("flip_prob must be in [0, 1], got {}", self.flip_prob));
        }
        if let Some(j) = &self.jitter {
            j.validate()?;
        }
        if let Some(r) = &self.rotation {
            for (name, v) in [("pitch_deg", r.pitch_deg), ("yaw_deg", r.yaw_deg), ("roll_deg", r.roll_deg)] {
                if !(0.0..90.0).contains(&v) {
                    return Err(format!("rotation.{name} must be an amplitude in [0, 90) degrees, got {v}"));
                }
            }
        }
        if let Some(r) = &self.eval_rotation {
            for (name, v) in [("pitch_deg", r.pitch_deg), ("yaw_deg", r.yaw_deg), ("roll_deg", r.roll_deg)] {
                if !(v.is_finite() && v.abs() < 90.0) {
                    return Err(format!("eval_rotation.{name} must be finite and within ±90 degrees, got {v}"));
                }
            }
        }
        if self.max_ground_depth_m.is_nan() || self.max_ground_depth_m <= 0.0 {
            return Err(format!("max_ground_depth_m must be positive, got {}", self.max_ground_depth_m));
        }
        match self.tau {
            TauSetting::Rule { pathway_width_m } if !(pathway_width_m.is_finite() && pathway_width_m > 0.0) => {
                return Err(format!("tau.rule.pathway_width_m must be positive, got {pathway_width_m}"))
            }
            TauSetting::Fixed(t) if !(t.is_finite() && t > 0.0 && t <= 1.0) => {
                return Err(format!("tau.fixed must be in (0, 1], got {t}"))
            }
            _ => {}
        }
        if let GroundSource::Groco { offset_below_lidar_m } = self.ground {
            if !offset_below_lidar_m.is_finite() {
                return Err(format!("ground.groco.offset_below_lidar_m must be finite, got {offset_below_lidar_m}"));
            }
        }
        Ok(())
    }

    /// The rotation of a sample: drawn from the augmentation in training mode, else the fixed
    /// [`Self::eval_rotation`]; `None` = the plain resize path.
    pub fn sample_rotation(&self, u_axis: f64, u_amp: f64) -> Option<Rotation> {
        match self.active_rotation() {
            Some(aug) => Some(aug.sampler().sample(u_axis, u_amp)),
            None => self.eval_rotation,
        }
    }

    /// The rotation augmentation that is actually drawn (training mode only).
    pub fn active_rotation(&self) -> Option<&RotationAugmentation> {
        self.rotation.as_ref().filter(|_| self.train)
    }
}

/// torchvision `ColorJitter` (Monodepth2's `color_aug`): with probability `prob`, brightness, contrast and
/// saturation factors drawn from `[max(0, 1−x), 1+x]`, a hue shift from `[−hue, hue]`, applied in
/// a random order. One draw per sample, applied to all its frames.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColorJitter {
    /// Probability that a sample is jittered at all (Monodepth2: 0.5).
    pub prob: f64,
    pub brightness: f64,
    pub contrast: f64,
    pub saturation: f64,
    /// Hue shift amplitude, a fraction of the hue circle, at most 0.5.
    pub hue: f64,
}

impl Default for ColorJitter {
    /// Monodepth2's values: p = 0.5, brightness/contrast/saturation 0.2, hue 0.1.
    fn default() -> Self {
        Self { prob: 0.5, brightness: 0.2, contrast: 0.2, saturation: 0.2, hue: 0.1 }
    }
}

impl ColorJitter {
    fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.prob) {
            return Err(format!("jitter.prob must be in [0, 1], got {}", self.prob));
        }
        for (name, v) in [("brightness", self.brightness), ("contrast", self.contrast), ("saturation", self.saturation)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("jitter.{name} must be a finite non-negative number, got {v}"));
            }
        }
        if !(0.0..=0.5).contains(&self.hue) {
            return Err(format!("jitter.hue must be in [0, 0.5], got {}", self.hue));
        }
        Ok(())
    }
}

/// GroCo's training rotations (paper §3.3): one axis with probability 1/3 each, its amplitude
/// (degrees) scaled by U(−1, 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RotationAugmentation {
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    pub roll_deg: f64,
    /// Reproduce the released code's bug: the yaw branch draws no rotation.
    pub released_yaw_bug: bool,
}

impl Default for RotationAugmentation {
    /// The paper's amplitudes: ±5° pitch, ±15° yaw, ±5° roll.
    fn default() -> Self {
        Self { pitch_deg: 5.0, yaw_deg: 15.0, roll_deg: 5.0, released_yaw_bug: false }
    }
}

impl RotationAugmentation {
    /// The equivalent [`RotationSampler`].
    pub fn sampler(&self) -> RotationSampler {
        RotationSampler {
            pitch_deg: self.pitch_deg,
            yaw_deg: self.yaw_deg,
            roll_deg: self.roll_deg,
            yaw_as_released: self.released_yaw_bug,
        }
    }
}

/// Where a sample's ground plane (and so its prior and camera height) comes from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum GroundSource {
    /// `<root>/<drive>/camera.toml` when the drive has one (data written by `groco synth`), else
    /// the GroCo/KITTI mode with the 1.65 m offset.
    #[default]
    Auto,
    /// GroCo/KITTI mode (GroCo's `get_ground`): the plane `z_velo = −offset_below_lidar_m` of the date's calibration.
    Groco { offset_below_lidar_m: f64 },
    /// One `camera.toml` whose mount holds for every drive (its intrinsics are not used: they
    /// come from each date's calibration).
    Camera { path: PathBuf },
}

impl GroundSource {
    /// GroCo/KITTI mode with GroCo's 1.65 m offset.
    pub fn groco() -> Self {
        GroundSource::Groco { offset_below_lidar_m: GROCO_GROUND_OFFSET_BELOW_LIDAR_M }
    }
}

/// The target ground proportion τ of the ground losses.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum TauSetting {
    /// Paper §3.2: `τ = P_w·H / (4·h·W)` with the sample's camera height `h` and network size.
    Rule { pathway_width_m: f64 },
    /// The same τ for every sample.
    Fixed(f64),
}

impl Default for TauSetting {
    /// The rule with a 5.5 m pathway (two lanes).
    fn default() -> Self {
        TauSetting::Rule { pathway_width_m: PATHWAY_WIDTH_M }
    }
}

/// Which ground truth a sample carries (native resolution).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GtSource {
    /// No ground truth.
    #[default]
    None,
    /// The depth benchmark's dense maps `<drive>/proj_depth/groundtruth/image_0c/<frame>.png`.
    Dense,
    /// The velodyne scan projected as Monodepth2's `generate_depth_map(vel_depth=True)` does.
    Velodyne,
}
