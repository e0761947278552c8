//! `groco export`: a trained model out of groco, for deployment — ONNX (TensorRT, ONNX Runtime),
//! TorchScript (`torch.jit.load`, `torch::jit::load`) or GroCo's own PyTorch `.pth` layout.

mod onnx;
mod pytorch;
mod torchscript;

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};

/// What `groco export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    /// A standard ONNX model of the depth network with the GroCo fusion (opset ≥ 17).
    Onnx,
    /// A traced TorchScript module with the same inputs and outputs.
    Torchscript,
    /// GroCo's `encoder.pth` / `depth.pth` (the keys of its released code).
    Pytorch,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// A run directory or a weights file (`weights.safetensors`).
    #[arg(long)]
    pub weights: PathBuf,
    /// The format to write.
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// The output: a file for onnx / torchscript (metadata beside it), a directory for pytorch.
    #[arg(long)]
    pub out: PathBuf,
    /// ONNX and TorchScript: take the camera (fx, fy, cx, cy, height, pitch, roll) as inputs and compute the
    /// ground prior inside the graph, instead of a prior image.
    #[arg(long)]
    pub camera_inputs: bool,
    /// Replace an existing output.
    #[arg(long)]
    pub force: bool,
}

pub fn run(a: ExportArgs) -> Result<()> {
    refuse_non_finite_weights(&a)?;
    match a.format {
        ExportFormat::Onnx => onnx::export(&a),
        ExportFormat::Torchscript => torchscript::export(&a),
        ExportFormat::Pytorch => pytorch::export(&a),
    }
}

/// Weights holding a NaN or an infinity would export a model whose every output is non-finite:
/// refused, naming the tensor.
fn refuse_non_finite_weights(a: &ExportArgs) -> Result<()> {
    let (model, _) = groco_train::checkpoint::load_model(&a.weights, tch::Device::Cpu)
        .with_context(|| format!("loading {}", a.weights.display()))?;
    if let Some(name) = groco_train::checkpoint::first_non_finite_weight(&model) {
        bail!("{}: weight {name} is not finite (NaN or infinite); nothing exported", a.weights.display());
    }
    Ok(())
}
