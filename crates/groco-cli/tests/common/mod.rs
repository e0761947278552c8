//! Helpers shared by the CLI's test binaries (each uses a subset).
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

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

/// A trainer running in the background whose stderr lines arrive on a channel.
pub struct Running {
    pub child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl Running {
    pub fn start(args: &[&str]) -> Running {
        Self::start_with_env(args, &[])
    }

    /// [`Running::start`] with extra environment variables.
    pub fn start_with_env(args: &[&str], env: &[(&str, &str)]) -> Running {
        let mut child = Command::new(env!("CARGO_BIN_EXE_groco"))
            .args(args)
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starting groco");
        let (tx, lines) = mpsc::channel();
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Running { child, lines, seen: Vec::new() }
    }

    /// Waits (at most 120 s) for a stderr line containing `needle`.
    pub fn wait_for(&mut self, needle: &str) {
        let deadline = Instant::now() + Duration::from_secs(120);
        while Instant::now() < deadline {
            match self.lines.recv_timeout(Duration::from_millis(200)) {
                Ok(l) => {
                    let hit = l.contains(needle);
                    self.seen.push(l);
                    if hit {
                        return;
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        panic!("no stderr line with {needle:?}; got:\n{}", self.seen.join("\n"));
    }

    pub fn signal(&self, sig: libc::c_int) {
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(self.child.id() as libc::pid_t, sig) }, 0);
    }

    /// Waits for the exit; returns the status, stdout and all of stderr.
    pub fn finish(mut self) -> (std::process::ExitStatus, String, String) {
        let status = self.child.wait().unwrap();
        let mut out = String::new();
        std::io::Read::read_to_string(self.child.stdout.as_mut().unwrap(), &mut out).unwrap();
        self.seen.extend(self.lines.iter());
        (status, out, self.seen.join("\n"))
    }
}

/// The float32 tensors of a safetensors file (standard layout: u64 header length, JSON header).
pub fn f32_tensors(path: &Path) -> Vec<(String, Vec<f32>)> {
    let b = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    let data = &b[8 + n..];
    let mut out = Vec::new();
    for (k, v) in header.as_object().unwrap() {
        if k == "__metadata__" || v["dtype"] != "F32" {
            continue;
        }
        let (lo, hi) =
            (v["data_offsets"][0].as_u64().unwrap() as usize, v["data_offsets"][1].as_u64().unwrap() as usize);
        let vals = data[lo..hi].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        out.push((k.clone(), vals));
    }
    assert!(!out.is_empty(), "{} has no f32 tensor", path.display());
    out
}
