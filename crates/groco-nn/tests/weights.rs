//! Weights files: bit-exact safetensors round trip, metadata, strict key checks naming keys, prefixed
//! loads, ImageNet conv1 surgery.

use std::path::Path;

use groco_nn::depth_net::{DepthNet, DepthNetConfig};
use groco_nn::pose_net::{PoseNet, PoseNetConfig};
use groco_nn::resnet::{ResnetDepth, ResnetEncoder, ResnetEncoderConfig};
use groco_nn::weights::{
    load, load_imagenet_encoder, load_var_store, load_var_store_prefixed, read_metadata, save, save_var_store,
    LoadOptions, Metadata, TensorSet, WeightsError,
};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn groco(depth: ResnetDepth, width_mult: f64) -> (VarStore, DepthNet) {
    let vs = VarStore::new(Device::Cpu);
    let net = DepthNet::new(&vs.root(), &DepthNetConfig::groco(depth, width_mult)).unwrap();
    (vs, net)
}

fn meta(pairs: &[(&str, &str)]) -> Metadata {
    pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

fn assert_same(a: &VarStore, b: &VarStore) {
    let (va, vb) = (a.variables(), b.variables());
    assert_eq!(va.len(), vb.len());
    for (k, t) in &va {
        assert!(t.equal(&vb[k]), "{k} differs");
    }
}

#[test]
fn round_trip_is_bit_exact_with_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt.safetensors");
    tch::manual_seed(1);
    let (vs_a, _) = groco(ResnetDepth::R18, 0.5);
    // Make BN running stats non-trivial too.
    tch::no_grad(|| {
        for (k, mut t) in vs_a.variables() {
            if k.ends_with("running_var") {
                let _ = t.uniform_(0.5, 2.0);
            }
        }
    });
    let m = meta(&[("architecture", "groco_r18_w0.5"), ("input_size", "192x640"), ("tau", "0.3"), ("units", "m")]);
    save_var_store(&path, &vs_a, &m).unwrap();
    assert_eq!(read_metadata(&path).unwrap(), m);
    tch::manual_seed(2);
    let (vs_b, _) = groco(ResnetDepth::R18, 0.5);
    let back = load_var_store(&path, &vs_b).unwrap();
    assert_eq!(back, m);
    assert_same(&vs_a, &vs_b);
    // No temp file left next to the checkpoint.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn several_var_stores_in_one_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("all.safetensors");
    let build = |seed| {
        tch::manual_seed(seed);
        let (dvs, _) = groco(ResnetDepth::R18, 0.5);
        let pvs = VarStore::new(Device::Cpu);
        PoseNet::new(
            &(pvs.root() / "pose_encoder"),
            &(pvs.root() / "pose"),
            &PoseNetConfig::monodepth2(ResnetDepth::R18, 0.5),
        )
        .unwrap();
        (dvs, pvs)
    };
    let (d1, p1) = build(3);
    let mut set = TensorSet::from_var_store(&d1);
    set.insert_var_store(&p1, "").unwrap();
    save(&path, &set, &Metadata::new()).unwrap();
    assert!(read_metadata(&path).unwrap().is_empty());
    let (d2, p2) = build(4);
    let mut set2 = TensorSet::from_var_store(&d2);
    set2.insert_var_store(&p2, "").unwrap();
    load(&path, &set2, &LoadOptions::default()).unwrap();
    assert_same(&d1, &d2);
    assert_same(&p1, &p2);
    // A duplicate key is refused.
    assert!(matches!(set2.insert_var_store(&p2, ""), Err(WeightsError::DuplicateKey(_))));
}

#[test]
fn wrong_architecture_names_keys_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r18.safetensors");
    let (vs18, _) = groco(ResnetDepth::R18, 1.0);
    save_var_store(&path, &vs18, &meta(&[("architecture", "groco_r18")])).unwrap();
    let (vs34, _) = groco(ResnetDepth::R34, 1.0);
    let before = vs34.variables()["encoder.conv1.weight"].copy();
    let err = load_var_store(&path, &vs34).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("encoder.layer1.2.conv1.weight"), "{msg}");
    match &err {
        WeightsError::KeyMismatch { missing, unexpected, .. } => {
            assert!(missing.contains(&"encoder.layer3.5.bn2.running_var".to_string()));
            assert!(unexpected.is_empty());
        }
        e => panic!("unexpected error {e}"),
    }
    assert!(vs34.variables()["encoder.conv1.weight"].equal(&before), "a failed load must not write");
    // Same keys, other shapes (width 0.5): reported as mismatched.
    let (vs_half, _) = groco(ResnetDepth::R18, 0.5);
    let msg = load_var_store(&path, &vs_half).unwrap_err().to_string();
    assert!(msg.contains("mismatched") && msg.contains("encoder.conv1.weight"), "{msg}");
    // Not a safetensors file.
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"not a checkpoint").unwrap();
    assert!(matches!(read_metadata(&junk), Err(WeightsError::Format { .. })));
    assert!(load_var_store(&junk, &vs18).is_err());
    assert!(matches!(load_var_store(Path::new("/nonexistent/x.safetensors"), &vs18), Err(WeightsError::Io { .. })));
}

#[test]
fn encoder_pth_style_file_loads_under_a_prefix() {
    // A monodepth2 pose_encoder.pth converted: keys `encoder.conv1.weight`, with num_batches_tracked (i64).
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pose_encoder.safetensors");
    tch::manual_seed(5);
    let src = VarStore::new(Device::Cpu);
    let enc_cfg = ResnetEncoderConfig { depth: ResnetDepth::R18, in_channels: 6, width_mult: 1.0 };
    ResnetEncoder::new(&src.root(), &enc_cfg).unwrap();
    let mut set = TensorSet::from_var_store(&src);
    set.insert("encoder.bn1.num_batches_tracked".into(), Tensor::from(123i64)).unwrap();
    save(&path, &set, &meta(&[("height", "192"), ("width", "640")])).unwrap();

    tch::manual_seed(6);
    let vs = VarStore::new(Device::Cpu);
    let pose = PoseNet::new(
        &(vs.root() / "pose_encoder"),
        &(vs.root() / "pose"),
        &PoseNetConfig::monodepth2(ResnetDepth::R18, 1.0),
    )
    .unwrap();
    let dec_before = vs.variables()["pose.net.0.weight"].copy();
    load_var_store_prefixed(&path, &vs, "pose_encoder", &LoadOptions::default()).unwrap();
    let (a, b) = (src.variables(), vs.variables());
    for (k, t) in &a {
        assert!(t.equal(&b[&format!("pose_encoder.{k}")]), "{k}");
    }
    assert!(b["pose.net.0.weight"].equal(&dec_before), "decoder untouched");
    assert_eq!(pose.encoder().num_ch_enc()[4], 512);
    // Without the default ignore, the counter is an unexpected key.
    let strict = LoadOptions { ignore_suffixes: vec![], ignore_prefixes: vec![] };
    let msg = load_var_store_prefixed(&path, &vs, "pose_encoder", &strict).unwrap_err().to_string();
    assert!(msg.contains("unexpected [encoder.bn1.num_batches_tracked]"), "{msg}");
}

/// A torchvision-layout ResNet file (keys `conv1.weight`, ..., with `fc.*`) from a random 3-channel encoder.
fn fake_torchvision(dir: &Path, depth: ResnetDepth) -> (std::path::PathBuf, VarStore) {
    let path = dir.join(format!("resnet{}.safetensors", depth.num_layers()));
    tch::manual_seed(11);
    let vs = VarStore::new(Device::Cpu);
    let enc = ResnetEncoder::new(&vs.root(), &ResnetEncoderConfig { depth, in_channels: 3, width_mult: 1.0 }).unwrap();
    let mut set = TensorSet::subtree(&vs, "encoder");
    let c4 = enc.num_ch_enc()[4];
    set.insert("fc.weight".into(), Tensor::ones([1000, c4], (Kind::Float, Device::Cpu))).unwrap();
    set.insert("fc.bias".into(), Tensor::zeros([1000], (Kind::Float, Device::Cpu))).unwrap();
    save(&path, &set, &Metadata::new()).unwrap();
    (path, vs)
}

#[test]
fn imagenet_surgery_ground_channel_zero_and_pose_halves() {
    let dir = tempfile::tempdir().unwrap();
    let (path, tv) = fake_torchvision(dir.path(), ResnetDepth::R18);
    let tvv = tv.variables();
    let w = &tvv["encoder.conv1.weight"];

    let (vs, net) = groco(ResnetDepth::R18, 1.0);
    load_imagenet_encoder(net.encoder(), &path).unwrap();
    let v = vs.variables();
    let c1 = &v["encoder.conv1.weight"];
    assert_eq!(c1.size(), [64, 4, 7, 7]);
    assert!(c1.narrow(1, 0, 3).equal(w), "RGB slice = pretrained");
    assert_eq!(c1.narrow(1, 3, 1).abs().max().double_value(&[]), 0.0, "ground slice exactly 0");
    assert!(v["encoder.layer4.1.conv2.weight"].equal(&tvv["encoder.layer4.1.conv2.weight"]));
    assert!(v["encoder.layer2.0.downsample.1.running_var"].equal(&tvv["encoder.layer2.0.downsample.1.running_var"]));

    let pvs = VarStore::new(Device::Cpu);
    let pose = PoseNet::new(
        &(pvs.root() / "pose_encoder"),
        &(pvs.root() / "pose"),
        &PoseNetConfig::monodepth2(ResnetDepth::R18, 1.0),
    )
    .unwrap();
    load_imagenet_encoder(pose.encoder(), &path).unwrap();
    let p1 = &pvs.variables()["pose_encoder.encoder.conv1.weight"];
    let half = w / 2.0;
    assert!(p1.narrow(1, 0, 3).equal(&half) && p1.narrow(1, 3, 3).equal(&half), "pose conv1 = [W, W]/2");

    // Only width 1.0, and the matching depth.
    let (_, half_net) = groco(ResnetDepth::R18, 0.5);
    assert!(matches!(load_imagenet_encoder(half_net.encoder(), &path), Err(WeightsError::WidthMult(_))));
    let (_, r34) = groco(ResnetDepth::R34, 1.0);
    let msg = load_imagenet_encoder(r34.encoder(), &path).unwrap_err().to_string();
    assert!(msg.contains("layer1.2.conv1.weight"), "{msg}");
}

/// Issue 19 item 10: the same tensors and metadata give byte-identical files (safetensors writes its
/// metadata `HashMap` in random order; `save` sorts it), and the result still reads back.
#[test]
fn identical_saves_are_byte_identical_and_still_safetensors() {
    let dir = tempfile::tempdir().unwrap();
    let mut set = TensorSet::new();
    set.insert("b.weight".into(), Tensor::arange(12, (Kind::Float, Device::Cpu)).reshape([3, 4])).unwrap();
    set.insert("a.bias".into(), Tensor::from_slice(&[1.5f64, -2.0])).unwrap();
    set.insert("c.count".into(), Tensor::from_slice(&[7i64])).unwrap();
    // Many keys: with a random order, two saves agree only by a tiny chance.
    let pairs: Vec<(String, String)> = (0..64).map(|i| (format!("key_{i:02}"), format!("value {i}"))).collect();
    let files: Vec<Vec<u8>> = (0..4)
        .map(|i| {
            // A fresh HashMap each time (its own random hash seed), filled in a varying order.
            let mut m = Metadata::new();
            for j in 0..pairs.len() {
                let (k, v) = &pairs[(j * 7 + i * 13) % pairs.len()];
                m.insert(k.clone(), v.clone());
            }
            let p = dir.path().join(format!("w{i}.safetensors"));
            save(&p, &set, &m).unwrap();
            std::fs::read(&p).unwrap()
        })
        .collect();
    for f in &files[1..] {
        assert!(f == &files[0], "two saves of the same tensors and metadata differ");
    }
    // Still a valid safetensors file: the standard reader sees every tensor, with its bytes.
    let st = safetensors::SafeTensors::deserialize(&files[0]).unwrap();
    assert_eq!(st.len(), 3);
    let w = st.tensor("b.weight").unwrap();
    assert_eq!(w.shape(), &[3, 4]);
    let expected: Vec<u8> = (0..12).flat_map(|x| (x as f32).to_le_bytes()).collect();
    assert_eq!(w.data(), &expected[..]);
    assert_eq!(st.tensor("c.count").unwrap().data(), &7i64.to_le_bytes());
    // The header is padded to 8 bytes and its metadata reads back whole, sorted by key.
    let n = u64::from_le_bytes(files[0][..8].try_into().unwrap()) as usize;
    assert_eq!(n % 8, 0);
    let back = read_metadata(&dir.path().join("w0.safetensors")).unwrap();
    assert_eq!(back.len(), 64);
    assert_eq!(back["key_63"], "value 63");
    let header = std::str::from_utf8(&files[0][8..8 + n]).unwrap();
    assert!(header.find("\"key_00\"").unwrap() < header.find("\"key_63\"").unwrap(), "{header}");
    // And groco's own loader restores the tensors.
    let mut into = TensorSet::new();
    into.insert("b.weight".into(), Tensor::zeros([3, 4], (Kind::Float, Device::Cpu))).unwrap();
    into.insert("a.bias".into(), Tensor::zeros([2], (Kind::Double, Device::Cpu))).unwrap();
    into.insert("c.count".into(), Tensor::zeros([1], (Kind::Int64, Device::Cpu))).unwrap();
    load(&dir.path().join("w0.safetensors"), &into, &LoadOptions::default()).unwrap();
    assert!(into.get("b.weight").unwrap().equal(set.get("b.weight").unwrap()));
    assert!(into.get("a.bias").unwrap().equal(set.get("a.bias").unwrap()));
}
