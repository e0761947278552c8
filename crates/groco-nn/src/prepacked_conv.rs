//! Convolutions with their weight packed once into oneDNN's layout, for CPU float32 inference.
//!
//! libtorch's `conv2d` on the CPU reorders the weight into oneDNN's blocked layout on every call, so a
//! batch-1 forward reads and writes all its weights again per image (docs/speed.md, "groco-nn kernels").
//! [`PrepackedConv`] keeps the reordered weight (one copy per input shape, since oneDNN's preferred
//! layout can depend on it) and runs `mkldnn::_convolution_pointwise`, the op PyTorch's inductor emits
//! for frozen CPU graphs, which also fuses a ReLU, or the residual add followed by a ReLU, into the
//! convolution. tch binds only ATen's native functions, so the op is called through the C++ shim
//! `csrc/prepacked_conv.cpp`.
//!
//! The packed path runs only with autograd off, on CPU float32 inputs; anywhere else (training,
//! CUDA, float64), or after a failure of the op (reported once on stderr), the caller's own layer
//! runs with its live weights.

use std::ffi::{c_char, c_int, CStr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};

use tch::{Device, Kind, Tensor};
use torch_sys::C_tensor;

extern "C" {
    fn groco_prepacked_conv_available() -> c_int;
    fn groco_grad_mode_enabled() -> c_int;
    fn groco_prepacked_conv_free_message(msg: *mut c_char);
    fn groco_prepack_conv_weight(
        weight: *const C_tensor,
        padding: *const i64,
        stride: *const i64,
        dilation: *const i64,
        groups: i64,
        input_size: *const i64,
        err: *mut *mut c_char,
    ) -> *mut C_tensor;
    #[allow(clippy::too_many_arguments)]
    fn groco_prepacked_conv(
        x: *const C_tensor,
        packed: *const C_tensor,
        bias: *const C_tensor,
        other: *const C_tensor,
        padding: *const i64,
        stride: *const i64,
        dilation: *const i64,
        groups: i64,
        unary: *const c_char,
        err: *mut *mut c_char,
    ) -> *mut C_tensor;
}

/// Why the packed path failed (the forward then falls back to libtorch's convolution).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PrepackedConvError {
    #[error("oneDNN prepacked convolution: {0}")]
    Op(String),
}

/// Whether this libtorch has oneDNN and registers `mkldnn::_convolution_pointwise` (checked once).
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    // SAFETY: the shim takes no arguments and catches every C++ exception.
    *AVAILABLE.get_or_init(|| unsafe { groco_prepacked_conv_available() } == 1)
}

/// Whether libtorch's autograd is recording (false inside `tch::no_grad`).
fn grad_mode_enabled() -> bool {
    // SAFETY: reads a thread-local flag; no arguments.
    unsafe { groco_grad_mode_enabled() != 0 }
}

/// Turns the shim's (result, error) pair into a tensor or an error.
fn take_result(ptr: *mut C_tensor, err: *mut c_char) -> Result<Tensor, PrepackedConvError> {
    if ptr.is_null() {
        let msg = if err.is_null() {
            "no message".to_owned()
        } else {
            // SAFETY: the shim wrote a NUL-terminated malloc'd string; freed by its own free.
            let s = unsafe { CStr::from_ptr(err) }.to_string_lossy().into_owned();
            unsafe { groco_prepacked_conv_free_message(err) };
            s
        };
        // Keep only the first line: libtorch appends a C++ backtrace.
        return Err(PrepackedConvError::Op(msg.lines().next().unwrap_or_default().to_owned()));
    }
    // SAFETY: a non-null result is a heap `at::Tensor*` the shim allocated for us to own.
    Ok(unsafe { Tensor::from_ptr(ptr) })
}

/// `x.apply(conv)`, through `packed` (the same conv packed) where that applies.
pub fn apply(x: &Tensor, conv: &tch::nn::Conv2D, packed: Option<&PrepackedConv>) -> Tensor {
    packed.and_then(|p| p.try_forward(x, None, PostOp::None)).unwrap_or_else(|| x.apply(conv))
}

/// What runs after the convolution (and after the added tensor, if any).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PostOp {
    None,
    Relu,
}

impl PostOp {
    fn attr(self) -> &'static CStr {
        match self {
            PostOp::None => c"none",
            PostOp::Relu => c"relu",
        }
    }
}

/// Most input shapes whose packed weights are kept (eval's last, smaller batch adds one).
const MAX_PACKED_SHAPES: usize = 4;

/// A 2-D convolution (dilation 1, groups 1) with its weight packed per input shape.
#[derive(Debug)]
pub struct PrepackedConv {
    weight: Tensor,
    bias: Option<Tensor>,
    stride: [i64; 2],
    padding: [i64; 2],
    /// (input size, packed weight), most recently added last.
    packed: Mutex<Vec<(Vec<i64>, Tensor)>>,
    /// Set after the packed path failed once: libtorch's convolution from then on.
    disabled: AtomicBool,
}

impl PrepackedConv {
    /// Wraps a conv weight (O×I×kH×kW) and bias for packed CPU forwards (weights are packed on first
    /// use per input shape). `None` when oneDNN's op is missing or the weight is not a CPU float32
    /// 4-D tensor. Keeps detached views of the tensors: a later in-place change of the weights is
    /// not seen by the copies packed before it (prepare for inference once the weights are final).
    pub fn new(weight: &Tensor, bias: Option<&Tensor>, stride: i64, padding: i64) -> Option<Self> {
        if !available() || weight.device() != Device::Cpu || weight.kind() != Kind::Float || weight.dim() != 4 {
            return None;
        }
        Some(PrepackedConv {
            weight: weight.detach(),
            bias: bias.map(Tensor::detach),
            stride: [stride; 2],
            padding: [padding; 2],
            packed: Mutex::new(Vec::new()),
            disabled: AtomicBool::new(false),
        })
    }

    /// [`PrepackedConv::new`] of a tch conv (its weight and bias) with the given stride and padding
    /// (tch keeps them private; the caller built the conv).
    pub fn from_conv(conv: &tch::nn::Conv2D, stride: i64, padding: i64) -> Option<Self> {
        Self::new(&conv.ws, conv.bs.as_ref(), stride, padding)
    }

    /// `post(conv(x) + bias)`, or `post(conv(x) + bias + other)` with `other` (the output's shape),
    /// through oneDNN with the packed weight. `None` when the packed path does not apply (autograd
    /// recording, not a CPU float32 4-D input) or failed (reported once on stderr, then not tried
    /// again): the caller then runs its own layer, with its live (differentiable) weights.
    pub fn try_forward(&self, x: &Tensor, other: Option<&Tensor>, post: PostOp) -> Option<Tensor> {
        if !self.eligible(x, other) {
            return None;
        }
        match self.forward_packed(x, other, post) {
            Ok(y) => Some(y),
            Err(e) => {
                if !self.disabled.swap(true, Ordering::Relaxed) {
                    eprintln!("warning: {e}; using libtorch's convolution for this layer");
                }
                None
            }
        }
    }

    /// The same computation with libtorch's ops on the stored (detached) weight: the reference of the
    /// packed path in tests.
    pub fn forward_libtorch(&self, x: &Tensor, other: Option<&Tensor>, post: PostOp) -> Tensor {
        let mut y = x.conv2d(&self.weight, self.bias.as_ref(), self.stride, self.padding, [1, 1], 1);
        if let Some(o) = other {
            y += o;
        }
        match post {
            PostOp::None => y,
            PostOp::Relu => y.relu_(),
        }
    }

    /// The packed path runs with autograd off (the packed weight is a constant) on CPU float32 4-D
    /// inputs (and the same for `other`).
    /// `x` must have the weight's input channels and `other` exactly the output's shape (oneDNN
    /// reads a smaller `other` out of bounds instead of refusing it); otherwise the caller's layer
    /// runs and reports the mismatch or broadcasts as libtorch does.
    fn eligible(&self, x: &Tensor, other: Option<&Tensor>) -> bool {
        let ok =
            |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float && t.dim() == 4 && !t.requires_grad();
        if self.disabled.load(Ordering::Relaxed) || grad_mode_enabled() || !ok(x) || !other.is_none_or(ok) {
            return false;
        }
        let Some(out) = self.output_size(&x.size()) else { return false };
        other.is_none_or(|o| o.size() == out)
    }

    /// B×O×H'×W' of the convolution of an input of size `x` (None if the channels do not match or
    /// the padded input is smaller than the kernel).
    fn output_size(&self, x: &[i64]) -> Option<Vec<i64>> {
        let w = self.weight.size();
        if x.len() != 4 || x[1] != w[1] {
            return None;
        }
        let dim = |i: usize| {
            let padded = x[2 + i] + 2 * self.padding[i];
            (padded >= w[2 + i]).then(|| (padded - w[2 + i]) / self.stride[i] + 1)
        };
        Some(vec![x[0], w[0], dim(0)?, dim(1)?])
    }

    /// The packed weight for input size `size`, packing it on first use.
    fn packed_for(&self, size: &[i64]) -> Result<Tensor, PrepackedConvError> {
        let mut cache = self.packed.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, w)) = cache.iter().find(|(s, _)| s.as_slice() == size) {
            return Ok(w.shallow_clone());
        }
        let mut err: *mut c_char = std::ptr::null_mut();
        // SAFETY: pointers to live tensors and 2-/4-element arrays; the shim catches C++ exceptions.
        let ptr = unsafe {
            groco_prepack_conv_weight(
                self.weight.as_ptr(),
                self.padding.as_ptr(),
                self.stride.as_ptr(),
                [1i64, 1].as_ptr(),
                1,
                size.as_ptr(),
                &mut err,
            )
        };
        let w = take_result(ptr, err)?;
        if cache.len() == MAX_PACKED_SHAPES {
            drop(cache.remove(0));
        }
        cache.push((size.to_vec(), w.shallow_clone()));
        Ok(w)
    }

    fn forward_packed(&self, x: &Tensor, other: Option<&Tensor>, post: PostOp) -> Result<Tensor, PrepackedConvError> {
        let w = self.packed_for(&x.size())?;
        let mut err: *mut c_char = std::ptr::null_mut();
        let null = std::ptr::null();
        // SAFETY: as in `packed_for`; optional tensors are passed as null.
        let ptr = unsafe {
            groco_prepacked_conv(
                x.as_ptr(),
                w.as_ptr(),
                self.bias.as_ref().map_or(null, Tensor::as_ptr),
                other.map_or(null, Tensor::as_ptr),
                self.padding.as_ptr(),
                self.stride.as_ptr(),
                [1i64, 1].as_ptr(),
                1,
                post.attr().as_ptr(),
                &mut err,
            )
        };
        take_result(ptr, err)
    }

    /// Number of input shapes with a packed weight (for tests).
    pub fn packed_shapes(&self) -> usize {
        self.packed.lock().map_or(0, |c| c.len())
    }
}
