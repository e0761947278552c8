//! `groco export --format pytorch`: GroCo's `encoder.pth` / `depth.pth` read back through
//! libtorch's unpickler (`groco_nn::pth`) hold every depth-network tensor of the VarStore
//! bit-exactly under its own key, plus the monodepth2 / torchvision extras; the directory is
//! written whole, refused or replaced as documented. Python's `torch.load(weights_only=True)` and
//! the reference networks are checked by hand: tools/ref/pth_check.py (docs/export.md).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

use groco_nn::pth::{self, PthValue};
use groco_train::checkpoint::load_model;
use tch::{Device, Kind, Tensor};

mod common;
use common::*;

const STEP: u64 = 3;

/// A weights file of a freshly initialised `kind` network (ResNet-18 ×0.25, 64×96).
fn weights(dir: &Path, kind: &str) -> PathBuf {
    random_weights(dir, kind, 0.25, (96, 64), 5, STEP).0
}

fn export(weights: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["export", "--weights", s(weights), "--format", "pytorch", "--out", s(out)];
    args.extend_from_slice(extra);
    groco(&args)
}

fn read(p: &Path) -> BTreeMap<String, PthValue> {
    let entries = pth::load(p).unwrap();
    let n = entries.len();
    let map: BTreeMap<_, _> = entries.into_iter().collect();
    assert_eq!(map.len(), n, "{}: duplicate keys", p.display());
    map
}

fn bytes(t: &Tensor) -> Vec<u8> {
    let t = t.contiguous();
    let n = t.numel() * t.kind().elt_size_in_bytes();
    let mut v = vec![0u8; n];
    t.copy_data_u8(&mut v, t.numel());
    v
}

fn tensor<'a>(m: &'a BTreeMap<String, PthValue>, k: &str) -> &'a Tensor {
    match m.get(k) {
        Some(PthValue::Tensor(t)) => t,
        v => panic!("{k}: {v:?}, not a tensor"),
    }
}

/// Every VarStore tensor of the depth network in the file of its key, bit-exactly; the extras
/// exactly as documented; nothing else.
fn check_export(kind: &str) {
    let dir = tempfile::tempdir().unwrap();
    let w = weights(dir.path(), kind);
    let out = dir.path().join("weights");
    let said = ok(export(&w, &out, &[]));
    assert!(said.contains("encoder.pth") && said.contains("depth.pth"), "{said}");
    assert_eq!(names(&out), ["depth.pth", "encoder.pth", "metadata.json"]);
    let enc = read(&out.join("encoder.pth"));
    let dep = read(&out.join("depth.pth"));
    let (model, cfg) = load_model(&w, Device::Cpu).unwrap();

    let mut expected_enc = 0;
    let mut expected_dep = 0;
    for (k, v) in model.vs.variables() {
        if k.starts_with("pose") {
            assert!(!enc.contains_key(&k) && !dep.contains_key(&k), "pose tensor {k} exported");
            continue;
        }
        let (file, map) = if k.starts_with("encoder.") { ("encoder.pth", &enc) } else { ("depth.pth", &dep) };
        let t = tensor(map, &k);
        assert_eq!(t.size(), v.size(), "{file} {k}");
        assert_eq!(t.kind(), Kind::Float, "{file} {k}");
        assert!(!t.requires_grad(), "{file} {k} requires grad");
        assert_eq!(bytes(t), bytes(&v), "{file} {k}: values differ");
        if file == "encoder.pth" {
            expected_enc += 1;
        } else {
            expected_dep += 1;
        }
    }
    // encoder.pth: + num_batches_tracked per BatchNorm, the unused fc (zeros), height, width, use_stereo.
    let bns: Vec<&String> = enc.keys().filter(|k| k.ends_with(".running_var")).collect();
    assert!(bns.len() >= 20, "{} BatchNorms", bns.len());
    for bn in &bns {
        let n = tensor(&enc, &bn.replace(".running_var", ".num_batches_tracked"));
        assert_eq!(n.kind(), Kind::Int64);
        assert_eq!(n.size(), Vec::<i64>::new());
        assert_eq!(n.int64_value(&[]), STEP as i64);
    }
    let fc_in = model.depth.encoder().num_ch_enc()[4];
    let fc = tensor(&enc, "encoder.fc.weight");
    assert_eq!(fc.size(), [1000, fc_in]);
    assert_eq!(fc.abs().sum(Kind::Double).double_value(&[]), 0.0);
    assert_eq!(tensor(&enc, "encoder.fc.bias").size(), [1000]);
    assert!(matches!(enc.get("height"), Some(PthValue::Int(64))));
    assert!(matches!(enc.get("width"), Some(PthValue::Int(96))));
    assert!(matches!(enc.get("use_stereo"), Some(PthValue::Bool(false))));
    assert_eq!(enc.len(), expected_enc + bns.len() + 2 + 3, "unexpected encoder.pth keys");
    assert_eq!(dep.len(), expected_dep, "unexpected depth.pth keys");

    let in_ch = if kind == "groco" { 4 } else { 3 };
    assert_eq!(tensor(&enc, "encoder.conv1.weight").size()[1], in_ch);
    assert!(dep.keys().all(|k| k.starts_with("decoder.") || k.starts_with("ground_attn.") || k == "scale_param"));
    if kind == "groco" {
        assert_eq!(tensor(&dep, "scale_param").size(), [1, 1, 1, 1]);
        assert!((tensor(&dep, "scale_param").double_value(&[0, 0, 0, 0]) - 2.5).abs() < 1e-6);
        assert!(dep.contains_key("ground_attn.convfinal.weight") && dep.contains_key("ground_attn.conv4.bias"));
    } else {
        assert!(!dep.keys().any(|k| k.starts_with("ground_attn.") || k == "scale_param"));
    }

    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("metadata.json")).unwrap()).unwrap();
    assert_eq!(meta["format"], "groco-pytorch-v1");
    assert_eq!(meta["architecture"], kind);
    assert_eq!(meta["input_height"], cfg.data.dataset.height);
    assert_eq!(meta["files"]["encoder.pth"]["keys"].as_array().unwrap().len(), enc.len());
    assert_eq!(meta["files"]["depth.pth"]["keys"].as_array().unwrap().len(), dep.len());
    assert_eq!(meta["files"]["encoder.pth"]["in_channels"], in_ch);
    assert_eq!(names(dir.path()), [format!("{kind}.safetensors"), "weights".into()], "temporary files left behind");

    // A truncated copy is an error naming the file, not a crash.
    let full = std::fs::read(out.join("depth.pth")).unwrap();
    let cut = dir.path().join("cut.pth");
    std::fs::write(&cut, &full[..full.len() * 2 / 3]).unwrap();
    let e = pth::load(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.pth"), "{e}");
}

#[test]
fn groco_export_holds_the_var_store_bit_exactly() {
    check_export("groco");
}

#[test]
fn monodepth2_export_holds_the_var_store_bit_exactly() {
    check_export("monodepth2");
}

#[test]
fn existing_directories_are_refused_or_replaced_whole() {
    let dir = tempfile::tempdir().unwrap();
    let w = weights(dir.path(), "monodepth2");
    let out = dir.path().join("weights");
    ok(export(&w, &out, &[]));
    let before = std::fs::read(out.join("encoder.pth")).unwrap();

    let e = fails(export(&w, &out, &[]));
    assert!(e.contains("already exists") && e.contains("--force"), "{e}");
    ok(export(&w, &out, &["--force"]));
    assert_eq!(names(&out), ["depth.pth", "encoder.pth", "metadata.json"]);
    assert_eq!(std::fs::read(out.join("encoder.pth")).unwrap(), before, "the export is not deterministic");

    // A directory with anything else in it is never replaced.
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    let e = fails(export(&w, &out, &["--force"]));
    assert!(e.contains("notes.txt") && e.contains("nothing written"), "{e}");
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    let e = fails(export(&w, &w, &["--force"]));
    assert!(e.contains("is not a directory"), "{e}");
    let e = fails(export(&w, &dir.path().join("other"), &["--camera-inputs"]));
    assert!(e.contains("--camera-inputs"), "{e}");
    assert_eq!(names(dir.path()), ["monodepth2.safetensors", "weights"], "temporary files left behind");
}
