//! [`DepthMap`] ⇄ `tch::Tensor`.
//!
//! A depth map becomes a `1×1×H×W` float32 tensor (N, C, H, W), element `[0, 0, v, u]` =
//! `map.get(u, v)`; the reverse accepts `H×W`, `1×H×W` or `1×1×H×W` floating-point tensors on
//! any device.

use groco_core::DepthMap;
use tch::{Device, Kind, Tensor};

/// Why a tensor could not become a [`DepthMap`].
#[derive(Debug, thiserror::Error)]
pub enum TensorMapError {
    #[error("tensor is undefined")]
    Undefined,
    #[error("expected a depth tensor of shape HxW, 1xHxW or 1x1xHxW, got {0:?}")]
    BadShape(Vec<i64>),
    #[error("expected a floating-point depth tensor (float32/float64/float16/bfloat16), got {0:?}")]
    BadKind(Kind),
    #[error("libtorch error: {0}")]
    Torch(#[from] tch::TchError),
}

/// `map` as a `1×1×H×W` float32 tensor on `device` (a copy).
pub fn depth_map_to_tensor(map: &DepthMap, device: Device) -> Tensor {
    assert_eq!(map.data_m.len(), map.width * map.height, "DepthMap data length != width*height");
    let t = Tensor::from_slice(&map.data_m).reshape([1, 1, map.height as i64, map.width as i64]);
    if device == Device::Cpu {
        t
    } else {
        t.to_device(device)
    }
}

/// A depth map from an `H×W`, `1×H×W` or `1×1×H×W` floating-point tensor on any device
/// (copied to the CPU and converted to float32).
pub fn tensor_to_depth_map(t: &Tensor) -> Result<DepthMap, TensorMapError> {
    if !t.defined() {
        return Err(TensorMapError::Undefined);
    }
    let size = t.size();
    let (h, w) = match size.as_slice() {
        [h, w] | [1, h, w] | [1, 1, h, w] => (*h, *w),
        _ => return Err(TensorMapError::BadShape(size)),
    };
    let kind = t.kind();
    if !matches!(kind, Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16) {
        return Err(TensorMapError::BadKind(kind));
    }
    let (h, w) = (h as usize, w as usize);
    let flat = t.f_to_device(Device::Cpu)?.f_to_kind(Kind::Float)?.f_contiguous()?.f_reshape([-1])?;
    let mut data_m = vec![0f32; h * w];
    flat.f_copy_data(&mut data_m, h * w)?;
    Ok(DepthMap::from_vec(w, h, data_m))
}
