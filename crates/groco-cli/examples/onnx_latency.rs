//! Latency of an exported ONNX model in tract (the `tract-onnx` crate groco's export test runs it
//! with): batch 1, the model's own input size, one thread (tract's default build is single-threaded).
//! docs/deploy.md's latency table; run through `scripts/bench_deploy.sh`:
//!   cargo run --release -p groco-cli --example onnx_latency -- MODEL.onnx [ITERS] [WARMUP]
use std::time::Instant;

use anyhow::{bail, Context, Result};
use tract_onnx::prelude::*;
use tract_onnx::prelude::tract_ndarray::Dimension;
use tract_onnx::tract_hir::infer::Factoid;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else { bail!("usage: onnx_latency MODEL.onnx [ITERS] [WARMUP]") };
    let iters: usize = args.get(1).map(|s| s.parse()).transpose().context("ITERS")?.unwrap_or(20);
    let warmup: usize = args.get(2).map(|s| s.parse()).transpose().context("WARMUP")?.unwrap_or(3);
    let mut model = tract_onnx::onnx().model_for_path(path).with_context(|| format!("reading {path}"))?;
    // Concrete batch 1 for every input: images and priors are N x C x H x W, camera inputs [N].
    let mut inputs = TVec::new();
    for i in 0..model.inputs.len() {
        let fact = model.input_fact(i)?.clone();
        let dims: Vec<usize> = fact
            .shape
            .dims()
            .map(|d| d.concretize().and_then(|c| c.as_i64()).map(|v| v as usize).unwrap_or(1))
            .collect();
        let value = match dims.len() {
            4 => tract_ndarray::ArrayD::<f32>::from_shape_fn(dims.clone(), |ix| {
                let k = ix.as_array_view().iter().fold(7usize, |a, &b| a.wrapping_mul(31).wrapping_add(b));
                (k % 1000) as f32 / 1000.0 * if dims[1] == 1 { 30.0 } else { 1.0 }
            }),
            _ => tract_ndarray::ArrayD::<f32>::from_elem(dims.clone(), 1.0),
        };
        model.set_input_fact(i, f32::fact(&dims).into())?;
        inputs.push(value.into_tensor().into_tvalue());
    }
    let plan = model.into_optimized()?.into_runnable()?;
    for _ in 0..warmup {
        plan.run(inputs.clone())?;
    }
    let mut ms = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = Instant::now();
        plan.run(inputs.clone())?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let median = ms[ms.len() / 2];
    println!("{{\"runtime\": \"tract\", \"model\": \"{path}\", \"median_ms\": {median:.2}, \"min_ms\": {:.2}, \"iters\": {iters}, \"threads\": 1}}", ms[0]);
    Ok(())
}
