//! `groco_nn::pth`: `torch.save` dicts written and read back through libtorch's serializer, bad
//! files refused with errors naming them, and traced TorchScript modules with several outputs.
//! (Python's `torch.load(weights_only=True)` of these files is checked by hand:
//! tools/ref/pth_check.py, docs/export.md.)

use groco_nn::pth::{self, PthError, PthValue};
use tch::{Device, Kind, Tensor};

fn sample() -> Vec<(String, PthValue)> {
    tch::manual_seed(7);
    let w = Tensor::randn([3, 4, 2, 2], (Kind::Float, Device::Cpu));
    // A non-contiguous view: written with its strides, read back with the same values.
    let t = Tensor::randn([5, 3], (Kind::Float, Device::Cpu)).transpose(0, 1);
    vec![
        ("encoder.conv1.weight".into(), PthValue::Tensor(w)),
        ("encoder.bn1.num_batches_tracked".into(), PthValue::Tensor(Tensor::from(7i64))),
        ("decoder.transposed".into(), PthValue::Tensor(t)),
        ("scale_param".into(), PthValue::Tensor(Tensor::from_slice(&[2.917_423_2f32]).view([1, 1, 1, 1]))),
        ("mask".into(), PthValue::Tensor(Tensor::from_slice(&[true, false, true]))),
        ("height".into(), PthValue::Int(192)),
        ("width".into(), PthValue::Int(640)),
        ("negative".into(), PthValue::Int(-3)),
        ("big".into(), PthValue::Int(i64::MAX)),
        ("use_stereo".into(), PthValue::Bool(false)),
        ("flag".into(), PthValue::Bool(true)),
    ]
}

/// Bit-exact equality of two tensors: shape, dtype and every byte of the values.
fn bits_equal(a: &Tensor, b: &Tensor) -> bool {
    if a.size() != b.size() || a.kind() != b.kind() {
        return false;
    }
    let bytes = |t: &Tensor| {
        let t = t.contiguous();
        let n = t.numel() * t.kind().elt_size_in_bytes();
        let mut v = vec![0u8; n];
        t.copy_data_u8(&mut v, t.numel());
        v
    };
    bytes(a) == bytes(b)
}

fn assert_same(entries: &[(String, PthValue)], back: &[(String, PthValue)]) {
    assert_eq!(back.len(), entries.len());
    for ((k0, v0), (k1, v1)) in entries.iter().zip(back) {
        assert_eq!(k0, k1, "keys out of order");
        match (v0, v1) {
            (PthValue::Tensor(a), PthValue::Tensor(b)) => assert!(bits_equal(a, b), "{k0}: {a:?} came back as {b:?}"),
            (PthValue::Int(a), PthValue::Int(b)) => assert_eq!(a, b, "{k0}"),
            (PthValue::Bool(a), PthValue::Bool(b)) => assert_eq!(a, b, "{k0}"),
            (a, b) => panic!("{k0}: {a:?} came back as {b:?}"),
        }
    }
}

#[test]
fn pth_round_trip_is_bit_exact_ordered_and_keeps_ints_and_bools() {
    let entries = sample();
    let bytes = pth::to_bytes(&entries).unwrap();
    // A zip archive (local file header) with torch.save's records.
    assert_eq!(&bytes[..4], b"PK\x03\x04");
    let text = String::from_utf8_lossy(&bytes);
    for rec in ["data.pkl", "data/0", "data/4", "byteorder", "version"] {
        assert!(text.contains(rec), "no {rec} record");
    }
    // weights_only loads refuse TorchScript's type tags; Python's torch.save writes none.
    assert!(!text.contains("restore_type_tag"), "the dict is type-tagged");
    assert!(text.contains("_rebuild_tensor_v2"), "tensors are not written as torch.save writes them");
    assert_same(&entries, &pth::from_bytes(&bytes).unwrap());

    // The same through a file, written atomically.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("encoder.pth");
    pth::save(&p, &entries).unwrap();
    assert_same(&entries, &pth::load(&p).unwrap());
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, ["encoder.pth"], "a temporary file was left behind");
    // An empty dict is a valid file too.
    assert!(pth::from_bytes(&pth::to_bytes(&[]).unwrap()).unwrap().is_empty());
}

#[test]
fn pth_bad_keys_and_bad_files_are_errors_that_name_them() {
    let dup = vec![("a".to_owned(), PthValue::Int(1)), ("a".to_owned(), PthValue::Int(2))];
    assert!(matches!(pth::to_bytes(&dup), Err(PthError::DuplicateKey(k)) if k == "a"));
    let nul = vec![("a\0b".to_owned(), PthValue::Int(1))];
    assert!(matches!(pth::to_bytes(&nul), Err(PthError::NulInKey(_))));

    let dir = tempfile::tempdir().unwrap();
    let e = pth::load(&dir.path().join("absent.pth")).unwrap_err().to_string();
    assert!(e.contains("absent.pth"), "{e}");
    let good = pth::to_bytes(&sample()).unwrap();
    let mut cases: Vec<(String, Vec<u8>)> =
        vec![("empty".into(), Vec::new()), ("garbage".into(), b"not a zip archive".to_vec())];
    // Truncated anywhere: in the first record, in a tensor's data, in the central directory.
    for cut in [4, 64, good.len() / 3, good.len() / 2, good.len() - 200, good.len() - 22, good.len() - 1] {
        cases.push((format!("truncated to {cut} of {} bytes", good.len()), good[..cut].to_vec()));
    }
    for (what, bytes) in cases {
        let p = dir.path().join("bad.pth");
        std::fs::write(&p, &bytes).unwrap();
        let e = pth::load(&p).expect_err(&what).to_string();
        assert!(e.contains("bad.pth") && e.contains("libtorch serializer"), "{what}: {e}");
        assert!(
            !e.contains("Exception raised from") && e.len() < 1000,
            "{what}: the message keeps libtorch's backtrace: {e}"
        );
    }
}

/// `f(x, y) = (2x + y, x·y)` traced at batch 1 and run back at batch 3 on other values.
#[test]
fn traced_module_returns_a_tuple_and_keeps_the_batch_free() {
    let opts = (Kind::Float, Device::Cpu);
    let (x, y) = (Tensor::ones([1, 2, 3], opts), Tensor::full([1, 2, 3], 0.5, opts));
    let w = Tensor::from_slice(&[3.0f32]); // a captured constant
    let bytes =
        pth::trace_module("Pair", &[x, y], &["x", "y"], |xs| Ok(vec![&xs[0] * 2.0 + &xs[1] * &w, &xs[0] * &xs[1]]))
            .unwrap();
    let m = tch::CModule::load_data(&mut std::io::Cursor::new(&bytes)).unwrap();
    tch::manual_seed(1);
    let (a, b) = (Tensor::randn([3, 2, 3], opts), Tensor::randn([3, 2, 3], opts));
    let out = m.forward_is(&[tch::IValue::Tensor(a.shallow_clone()), tch::IValue::Tensor(b.shallow_clone())]).unwrap();
    let tch::IValue::Tuple(out) = out else { panic!("not a tuple: {out:?}") };
    assert_eq!(out.len(), 2);
    let t = |v: &tch::IValue| match v {
        tch::IValue::Tensor(t) => t.shallow_clone(),
        v => panic!("not a tensor: {v:?}"),
    };
    assert!(bits_equal(&t(&out[0]), &(&a * 2.0 + &b * &w)));
    assert!(bits_equal(&t(&out[1]), &(&a * &b)));

    // One output: a plain tensor.
    let bytes = pth::trace_module("One", &[Tensor::ones([1, 2], opts)], &["z"], |xs| Ok(vec![xs[0].exp()])).unwrap();
    let m = tch::CModule::load_data(&mut std::io::Cursor::new(&bytes)).unwrap();
    let z = Tensor::randn([4, 2], opts);
    assert!(bits_equal(&m.forward_ts(&[&z]).unwrap(), &z.exp()));
}

#[test]
fn a_failed_trace_is_an_error_and_leaves_no_trace_running() {
    let opts = (Kind::Float, Device::Cpu);
    let e = pth::trace_module("Bad", &[Tensor::ones([2], opts)], &["x"], |_| Err("no luck".to_owned())).unwrap_err();
    assert!(matches!(&e, PthError::Trace(m) if m == "no luck"), "{e}");
    let e = pth::trace_module("Names", &[Tensor::ones([2], opts)], &[], |xs| Ok(vec![xs[0].exp()])).unwrap_err();
    assert!(e.to_string().contains("1 inputs but 0 input names"), "{e}");
    let e = pth::trace_module("Empty", &[Tensor::ones([2], opts)], &["x"], |_| Ok(vec![])).unwrap_err().to_string();
    assert!(e.contains("at least one output"), "{e}");
    // A constant that requires grad: libtorch refuses it (tch panics); the trace is abandoned.
    let v = Tensor::ones([2], opts).set_requires_grad(true);
    let panicked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let _ = pth::trace_module("Grad", &[Tensor::ones([2], opts)], &["x"], |xs| Ok(vec![&xs[0] * &v]));
    }));
    assert!(panicked.is_err(), "libtorch took a constant that requires grad");
    // Tracing works again afterwards.
    let bytes = pth::trace_module("Again", &[Tensor::ones([2], opts)], &["x"], |xs| Ok(vec![&xs[0] + 1.0])).unwrap();
    let m = tch::CModule::load_data(&mut std::io::Cursor::new(&bytes)).unwrap();
    let z = Tensor::from_slice(&[1.0f32, -2.0, 5.0]);
    assert!(bits_equal(&m.forward_ts(&[&z]).unwrap(), &(&z + 1.0)));
}
