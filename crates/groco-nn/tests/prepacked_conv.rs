//! The oneDNN prepacked convolution (groco_nn::prepacked_conv) against libtorch's conv2d, add and
//! relu on the dense weight, and its fallbacks.
use groco_nn::prepacked_conv::{available, PostOp, PrepackedConv};
use tch::{Device, Kind, Tensor};

fn channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

fn randn(shape: &[i64]) -> Tensor {
    Tensor::randn(shape, (Kind::Float, Device::Cpu))
}

/// max |a − b| / max |b|.
fn rel_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[]) / b.abs().max().double_value(&[]).max(1e-12)
}

#[test]
fn this_libtorch_has_the_onednn_op() {
    // The pinned libtorch (PyPI torch 2.13.0) is built with oneDNN: without the op, inference would
    // silently lose its packed convolutions.
    assert!(available());
}

#[test]
fn packed_convolutions_equal_libtorch_for_every_layer_shape_and_post_op() {
    tch::manual_seed(7);
    // (cin, cout, k, stride, padding, bias): the ResNet stem, 3×3 / 1×1 / strided 1×1 (downsample),
    // the decoder's padded-outside 3×3 (padding 0) and its 1-channel output conv.
    let layers = [
        (4, 64, 7, 2, 3, true),
        (64, 64, 3, 1, 1, true),
        (64, 128, 3, 2, 1, false),
        (256, 128, 1, 2, 0, true),
        (40, 16, 3, 1, 0, true),
        (16, 1, 3, 1, 1, true),
    ];
    for (cin, cout, k, stride, padding, bias) in layers {
        let w = randn(&[cout, cin, k, k]);
        let b = bias.then(|| randn(&[cout]));
        for weight in [w.shallow_clone(), channels_last(&w)] {
            let conv = PrepackedConv::new(&weight, b.as_ref(), stride, padding).expect("CPU float32 weight");
            for batch in [1, 3] {
                let x = randn(&[batch, cin, 20, 26]);
                for x in [x.shallow_clone(), channels_last(&x)] {
                    let reference = conv.forward_libtorch(&x, None, PostOp::None);
                    let other = randn(&reference.size());
                    for (other, post) in [
                        (None, PostOp::None),
                        (None, PostOp::Relu),
                        (Some(&other), PostOp::None),
                        (Some(&other), PostOp::Relu),
                    ] {
                        let y = tch::no_grad(|| conv.try_forward(&x, other, post)).expect("packed path");
                        let r = conv.forward_libtorch(&x, other, post);
                        let case = format!(
                            "{cin}->{cout} k{k} s{stride} p{padding} b{batch} {post:?} add {}",
                            other.is_some()
                        );
                        assert_eq!(y.size(), r.size(), "{case}");
                        let d = rel_diff(&y, &r);
                        assert!(d <= 2e-6, "{case}: packed vs libtorch {d}");
                        if post == PostOp::Relu {
                            assert!(y.min().double_value(&[]) >= 0.0, "{case}: ReLU not applied");
                        }
                    }
                }
                // A channels-last input gives a channels-last output (what the next layer wants).
                let y = tch::no_grad(|| conv.try_forward(&channels_last(&x), None, PostOp::None)).unwrap();
                assert_eq!(y.stride()[1], 1, "channels-last output expected, strides {:?}", y.stride());
            }
            // One packed weight per input shape (batch 1 and 3): reused, not re-packed per call.
            assert_eq!(conv.packed_shapes(), 2, "{cin}->{cout} k{k}");
        }
    }
}

#[test]
fn the_libtorch_reference_is_conv_plus_bias_plus_other_then_relu() {
    // Hand-computed: a 1×1 conv of weight 2 and bias −3 on x = [0, 1, 2], plus other = [1, 1, −5].
    let w = Tensor::from_slice(&[2.0f32]).view([1, 1, 1, 1]);
    let b = Tensor::from_slice(&[-3.0f32]);
    let conv = PrepackedConv::new(&w, Some(&b), 1, 0).unwrap();
    let x = Tensor::from_slice(&[0.0f32, 1.0, 2.0]).view([1, 1, 1, 3]);
    let other = Tensor::from_slice(&[1.0f32, 1.0, -5.0]).view([1, 1, 1, 3]);
    for y in [
        tch::no_grad(|| conv.try_forward(&x, Some(&other), PostOp::Relu)).unwrap(),
        conv.forward_libtorch(&x, Some(&other), PostOp::Relu),
    ] {
        assert_eq!(Vec::<f32>::try_from(y.flatten(0, -1)).unwrap(), vec![0.0, 0.0, 0.0]);
    }
    let y = tch::no_grad(|| conv.try_forward(&x, Some(&other), PostOp::None)).unwrap();
    assert_eq!(Vec::<f32>::try_from(y.flatten(0, -1)).unwrap(), vec![-2.0, 0.0, -4.0]);
    let y = tch::no_grad(|| conv.try_forward(&x, None, PostOp::Relu)).unwrap();
    assert_eq!(Vec::<f32>::try_from(y.flatten(0, -1)).unwrap(), vec![0.0, 0.0, 1.0]);
}

#[test]
fn packed_weights_are_kept_for_at_most_four_input_shapes() {
    tch::manual_seed(3);
    let w = randn(&[8, 4, 3, 3]);
    let conv = PrepackedConv::new(&w, None, 1, 1).unwrap();
    for (i, hw) in [8, 10, 12, 14, 16, 8].into_iter().enumerate() {
        let x = channels_last(&randn(&[1, 4, hw, hw]));
        let y = tch::no_grad(|| conv.try_forward(&x, None, PostOp::None)).unwrap();
        assert!(rel_diff(&y, &conv.forward_libtorch(&x, None, PostOp::None)) <= 2e-6, "{hw}");
        assert_eq!(conv.packed_shapes(), (i + 1).min(4));
    }
}

#[test]
fn the_packed_path_declines_autograd_and_other_types() {
    tch::manual_seed(5);
    let w = randn(&[8, 4, 3, 3]);
    let conv = PrepackedConv::new(&w, None, 1, 1).unwrap();
    let x = randn(&[1, 4, 6, 6]);
    // Autograd recording: the packed weight is a constant, so the caller's differentiable layer runs.
    assert!(conv.try_forward(&x, None, PostOp::Relu).is_none());
    assert!(
        tch::no_grad(|| conv.try_forward(&randn(&[1, 4, 6, 6]).set_requires_grad(true), None, PostOp::Relu)).is_none()
    );
    assert!(tch::no_grad(|| conv.try_forward(&x.to_kind(Kind::Double), None, PostOp::None)).is_none());
    assert_eq!(conv.packed_shapes(), 0, "packed although declined");
    // Only CPU float32 4-D weights are wrapped.
    assert!(PrepackedConv::new(&w.to_kind(Kind::Double), None, 1, 1).is_none());
    assert!(PrepackedConv::new(&randn(&[8, 4]), None, 1, 1).is_none());
    // The decoder / attention helper falls back to the live tch conv under autograd: gradients flow.
    let vs = tch::nn::VarStore::new(Device::Cpu);
    let tconv = tch::nn::conv2d(vs.root() / "c", 4, 8, 3, tch::nn::ConvConfig { padding: 1, ..Default::default() });
    let packed = PrepackedConv::from_conv(&tconv, 1, 1).unwrap();
    let y = groco_nn::prepacked_conv::apply(&x, &tconv, Some(&packed));
    y.sum(Kind::Float).backward();
    assert!(tconv.ws.grad().abs().max().double_value(&[]) > 0.0, "no gradient through the fallback");
    let y0 = tch::no_grad(|| groco_nn::prepacked_conv::apply(&x, &tconv, Some(&packed)));
    assert!(rel_diff(&y0, &y.detach()) <= 2e-6);
    assert_eq!(packed.packed_shapes(), 1);
}

#[test]
fn mismatched_inputs_are_left_to_libtorch() {
    tch::manual_seed(6);
    let w = randn(&[8, 4, 3, 3]);
    let conv = PrepackedConv::new(&w, None, 2, 1).unwrap();
    let x = channels_last(&randn(&[2, 4, 7, 9]));
    // Output 2×8×4×5: an `other` of any other shape is declined (oneDNN would read a smaller one
    // out of bounds and return garbage), so is an input with other channels or below the kernel size.
    for shape in [[2, 8, 2, 2], [1, 8, 4, 5], [2, 8, 1, 1], [2, 4, 4, 5], [2, 8, 4, 6]] {
        assert!(tch::no_grad(|| conv.try_forward(&x, Some(&randn(&shape)), PostOp::None)).is_none(), "{shape:?}");
    }
    assert!(tch::no_grad(|| conv.try_forward(&randn(&[2, 3, 7, 9]), None, PostOp::None)).is_none());
    let big = PrepackedConv::new(&randn(&[8, 4, 7, 7]), None, 1, 0).unwrap();
    assert!(tch::no_grad(|| big.try_forward(&randn(&[1, 4, 6, 9]), None, PostOp::None)).is_none());
    // The exact output shape, in either layout, is taken.
    for other in [randn(&[2, 8, 4, 5]), channels_last(&randn(&[2, 8, 4, 5]))] {
        let y = tch::no_grad(|| conv.try_forward(&x, Some(&other), PostOp::Relu)).expect("packed");
        assert!(rel_diff(&y, &conv.forward_libtorch(&x, Some(&other), PostOp::Relu)) <= 2e-6);
    }
}
