//! Helpers shared by the CLI's export / import test binaries (each uses a subset).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use groco_train::checkpoint::weights_metadata;
use groco_train::config::Config;
use groco_train::model::Model;
use tch::{Device, Tensor};

/// Runs the groco binary in `cwd`.
pub fn groco_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groco")).current_dir(cwd).args(args).output().expect("run groco")
}

/// Runs the groco binary.
pub fn groco(args: &[&str]) -> Output {
    groco_in(Path::new(env!("CARGO_MANIFEST_DIR")), args)
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The stdout of a run that must succeed.
pub fn ok(o: Output) -> String {
    assert!(o.status.success(), "groco failed: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The stderr of a run that must fail.
pub fn fails(o: Output) -> String {
    assert!(!o.status.success(), "groco succeeded: {}", String::from_utf8_lossy(&o.stdout));
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The sorted file names in `dir`.
pub fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// A weights file `DIR/KIND.safetensors` of a freshly initialised `kind` network (ResNet-18 ×
/// `width`, pose ×0.25, `w`×`h`, θ 2.5) from `seed`, BatchNorm statistics randomised, its
/// metadata saying `step`.
pub fn random_weights(
    dir: &Path,
    kind: &str,
    width: f64,
    (w, h): (usize, usize),
    seed: i64,
    step: u64,
) -> (PathBuf, Model) {
    let text = format!(
        "[model]\nkind = \"{kind}\"\nencoder = \"resnet18\"\nwidth_mult = {width}\npose_width_mult = 0.25\n\
         theta_init = 2.5\n\n[data.dataset]\nheight = {h}\nwidth = {w}\n"
    );
    let cfg = Config::parse(&text, Path::new("test.toml")).unwrap();
    tch::manual_seed(seed);
    let model = Model::new(&cfg.model, &cfg.loss, cfg.data.dataset.max_ground_depth_m, Device::Cpu).unwrap();
    tch::no_grad(|| {
        for (k, mut v) in model.vs.variables() {
            if k.ends_with("running_mean") {
                v.copy_(&(Tensor::randn_like(&v) * 0.2));
            } else if k.ends_with("running_var") {
                v.copy_(&(Tensor::rand_like(&v) + 0.5));
            }
        }
    });
    let path = dir.join(format!("{kind}.safetensors"));
    groco_nn::weights::save_var_store(&path, &model.vs, &weights_metadata(&cfg, &model, step)).unwrap();
    (path, model)
}
