//! Runs real libtorch code: if these pass, libtorch links and loads (via build.rs's rpath).

use groco_core::DepthMap;
use groco_nn::{depth_map_to_tensor, libtorch_info, tensor_to_depth_map, TensorMapError};
use tch::{Device, Kind, Tensor};

fn ramp(w: usize, h: usize) -> DepthMap {
    DepthMap::from_vec(w, h, (0..w * h).map(|i| 0.5 + i as f32 * 0.25).collect())
}

#[test]
fn round_trip_is_exact() {
    let map = ramp(7, 3);
    let t = depth_map_to_tensor(&map, Device::Cpu);
    assert_eq!(tensor_to_depth_map(&t).unwrap(), map);
}

#[test]
fn tensor_is_1x1xhxw_float_with_v_u_indexing() {
    let map = ramp(5, 4);
    let t = depth_map_to_tensor(&map, Device::Cpu);
    assert_eq!(t.size(), vec![1, 1, 4, 5]);
    assert_eq!(t.kind(), Kind::Float);
    assert_eq!(t.device(), Device::Cpu);
    for v in 0..4 {
        for u in 0..5 {
            let x = t.double_value(&[0, 0, v as i64, u as i64]) as f32;
            assert_eq!(x, map.get(u, v), "at (u={u}, v={v})");
        }
    }
}

#[test]
fn accepts_hw_and_1hw_and_other_float_kinds() {
    let map = ramp(3, 2);
    let t = depth_map_to_tensor(&map, Device::Cpu);
    assert_eq!(tensor_to_depth_map(&t.view([2, 3])).unwrap(), map);
    assert_eq!(tensor_to_depth_map(&t.view([1, 2, 3])).unwrap(), map);
    assert_eq!(tensor_to_depth_map(&t.to_kind(Kind::Double)).unwrap(), map);
    // Non-contiguous input: a transposed 3x2 view of a 2x3 tensor.
    let tt = t.view([2, 3]).transpose(0, 1);
    let m = tensor_to_depth_map(&tt).unwrap();
    assert_eq!((m.width, m.height), (2, 3));
    assert_eq!(m.get(1, 2), map.get(2, 1));
}

#[test]
fn bad_shapes_and_kinds_are_errors() {
    for shape in [vec![6i64], vec![2, 1, 2, 3], vec![1, 2, 1, 3], vec![1, 1, 1, 2, 3], vec![2, 2, 3]] {
        let t = Tensor::zeros(shape.as_slice(), (Kind::Float, Device::Cpu));
        match tensor_to_depth_map(&t) {
            Err(TensorMapError::BadShape(s)) => assert_eq!(s, shape),
            other => panic!("shape {shape:?}: expected BadShape, got {other:?}"),
        }
    }
    let t = Tensor::zeros([2, 3], (Kind::Int64, Device::Cpu));
    let err = tensor_to_depth_map(&t).unwrap_err();
    assert!(matches!(err, TensorMapError::BadKind(Kind::Int64)), "{err:?}");
    assert!(err.to_string().contains("floating-point"), "{err}");
}

#[test]
fn bilinear_upsample_runs_in_libtorch() {
    // 2x1 map [0, 4] -> 4x1, align_corners=false: source x = (u + 0.5) / 2 - 0.5, clamped.
    let map = DepthMap::from_vec(2, 1, vec![0.0, 4.0]);
    let t = depth_map_to_tensor(&map, Device::Cpu);
    let up = t.upsample_bilinear2d([1, 4], false, None, None);
    let out = tensor_to_depth_map(&up).unwrap();
    assert_eq!((out.width, out.height), (4, 1));
    assert_eq!(out.data_m, vec![0.0, 1.0, 3.0, 4.0]);
    // Same semantics as groco-core's pure-Rust resize.
    assert_eq!(map.resized_bilinear(4, 1).data_m, out.data_m);
}

#[test]
fn libtorch_info_reports_2_13() {
    let info = libtorch_info();
    eprintln!("{info}");
    assert!(info.version.starts_with("2.13.0"), "{info}");
    assert!(info.num_threads >= 1, "{info}");
    assert!(info.cuda_device_count >= 0);
    assert_eq!(info.cuda_available, info.cuda_device_count > 0);
}

#[test]
fn cuda_backend_loads_or_says_what_is_missing() {
    use groco_nn::cuda::{cuda_backend_path, load_cuda_backend, CudaBackendError};
    let first = load_cuda_backend();
    // Once per process: the same answer again.
    assert_eq!(load_cuda_backend(), first);
    match &first {
        // Loaded (this libtorch's CUDA libraries are installed): libtorch now answers about devices.
        Ok(()) => assert_eq!(tch::Cuda::is_available(), tch::Cuda::device_count() > 0),
        // The pinned PyPI build ships libtorch_cuda.so; a missing library of its is named by the loader.
        Err(CudaBackendError::Load { path, message }) => {
            assert_eq!(path, &cuda_backend_path());
            assert!(message.contains(".so"), "{message}");
            assert!(!tch::Cuda::is_available());
        }
        Err(CudaBackendError::CpuOnlyBuild(path)) => panic!("the pinned libtorch has {}", path.display()),
    }
    let info = libtorch_info();
    assert_eq!(info.cuda_backend_error, first.err().map(|e| e.to_string()));
}
