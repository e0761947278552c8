//! ImageNet initialisation of the paper's encoder pair (issue #17): `model.pretrained` for the
//! ResNet-50 depth encoder, `model.pose_pretrained` for the ResNet-18 pose encoder.

use std::path::{Path, PathBuf};

use groco_nn::resnet::{ResnetDepth, ResnetEncoder, ResnetEncoderConfig};
use groco_nn::weights::{save, Metadata, TensorSet};
use groco_train::config::Config;
use groco_train::model::Model;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// A torchvision-layout file (`conv1.weight`, ..., `fc.*`) of random weights.
fn fake_torchvision(dir: &Path, depth: ResnetDepth, seed: i64) -> (PathBuf, VarStore) {
    let path = dir.join(format!("resnet{}.safetensors", depth.num_layers()));
    tch::manual_seed(seed);
    let vs = VarStore::new(Device::Cpu);
    let enc = ResnetEncoder::new(&vs.root(), &ResnetEncoderConfig { depth, in_channels: 3, width_mult: 1.0 }).unwrap();
    let mut set = TensorSet::subtree(&vs, "encoder");
    let c4 = enc.num_ch_enc()[4];
    set.insert("fc.weight".into(), Tensor::ones([1000, c4], (Kind::Float, Device::Cpu))).unwrap();
    set.insert("fc.bias".into(), Tensor::zeros([1000], (Kind::Float, Device::Cpu))).unwrap();
    save(&path, &set, &Metadata::new()).unwrap();
    (path, vs)
}

fn config(model: &str) -> Config {
    let text = format!("[model]\nkind = \"groco\"\nencoder = \"resnet50\"\npose_encoder = \"resnet18\"\n{model}\n");
    Config::parse(&text, Path::new("test.toml")).unwrap()
}

fn model(cfg: &Config) -> Model {
    Model::new(&cfg.model, &cfg.loss, 80.0, Device::Cpu).unwrap()
}

#[test]
fn the_papers_resnet50_depth_and_resnet18_pose_start_from_their_own_imagenet_weights() {
    let dir = tempfile::tempdir().unwrap();
    let (r50, tv50) = fake_torchvision(dir.path(), ResnetDepth::R50, 1);
    let (r18, tv18) = fake_torchvision(dir.path(), ResnetDepth::R18, 2);
    let cfg = config(&format!("pretrained = {:?}\npose_pretrained = {:?}", r50, r18));
    assert_eq!(cfg.model.pose_imagenet(), Some(&r18));
    let m = model(&cfg);
    m.load_imagenet(cfg.model.pretrained.as_deref(), cfg.model.pose_imagenet().map(|p| p.as_path())).unwrap();
    let v = m.vs.variables();
    let key = "encoder.layer4.2.conv3.weight";
    assert!(v[key].equal(&tv50.variables()[key]), "depth encoder = ResNet-50 file");
    let pose = &v["pose_encoder.encoder.layer4.1.conv2.weight"];
    assert!(pose.equal(&tv18.variables()["encoder.layer4.1.conv2.weight"]), "pose encoder = ResNet-18 file");
}

#[test]
fn pretrained_alone_initialises_only_the_encoder_of_its_architecture() {
    let dir = tempfile::tempdir().unwrap();
    let (r50, tv50) = fake_torchvision(dir.path(), ResnetDepth::R50, 1);
    let cfg = config(&format!("pretrained = {:?}", r50));
    // ResNet-50 weights must not be pushed into the ResNet-18 pose encoder (that used to fail).
    assert_eq!(cfg.model.pose_imagenet(), None);
    let m = model(&cfg);
    let pose_before = m.vs.variables()["pose_encoder.encoder.conv1.weight"].copy();
    m.load_imagenet(cfg.model.pretrained.as_deref(), None).unwrap();
    let v = m.vs.variables();
    assert!(v["encoder.layer1.0.conv1.weight"].equal(&tv50.variables()["encoder.layer1.0.conv1.weight"]));
    assert!(v["pose_encoder.encoder.conv1.weight"].equal(&pose_before), "pose encoder untouched");

    // Same architecture for both: `pretrained` serves both (Monodepth2's habit).
    let same = Config::parse(
        &format!("[model]\nencoder = \"resnet18\"\npose_encoder = \"resnet18\"\npretrained = {:?}\n", r50),
        Path::new("t.toml"),
    )
    .unwrap();
    assert_eq!(same.model.pose_imagenet(), Some(&r50));
}

#[test]
fn pretrained_weights_of_the_wrong_architecture_or_width_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let (r50, _) = fake_torchvision(dir.path(), ResnetDepth::R50, 1);
    let cfg = config(&format!("pose_pretrained = {:?}", r50));
    let e = model(&cfg).load_imagenet(None, cfg.model.pose_imagenet().map(|p| p.as_path())).unwrap_err().to_string();
    assert!(e.contains("pose encoder"), "{e}");
    let text = format!("[model]\nencoder = \"resnet50\"\npose_width_mult = 0.5\npose_pretrained = {:?}\n", r50);
    let e = Config::parse(&text, Path::new("t.toml")).unwrap_err().to_string();
    assert!(e.contains("pose_pretrained") && e.contains("pose_width_mult") && e.contains("0.5"), "{e}");
    let text = format!("[model]\nwidth_mult = 0.5\npretrained = {:?}\n", r50);
    let e = Config::parse(&text, Path::new("t.toml")).unwrap_err().to_string();
    assert!(e.contains("model.pretrained") && e.contains("0.5"), "{e}");
}
