//! `groco bench allreduce`: the time of one data-parallel step's gradient all-reduce (Gloo over
//! loopback, as `groco train --nproc-per-node` runs it) for a GroCo model's gradient size, next
//! to the loopback's own TCP bandwidth.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use groco_train::distributed::c10d::{GlooDevice, ProcessGroup, Store};
use tch::{Device, Kind, Tensor};

use crate::bench::{EncoderArg, ModelArg};

#[derive(Args)]
pub struct BenchAllreduceArgs {
    /// Depth encoder of the model whose gradients are all-reduced (the pose encoder stays resnet18).
    #[arg(long, value_enum, default_value_t = EncoderArg::Resnet18)]
    pub encoder: EncoderArg,
    #[arg(long, value_enum, default_value_t = ModelArg::Groco)]
    pub model: ModelArg,
    /// Depth-encoder channel width multiplier.
    #[arg(long, default_value_t = 1.0)]
    pub width_mult: f64,
    /// Ranks (threads of this process, each with its own Gloo group member on 127.0.0.1).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u16).range(2..=64))]
    pub ranks: u16,
    /// Timed all-reduces (after the warm-up).
    #[arg(long, default_value_t = 20)]
    pub iters: usize,
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
}

/// Bytes of the trainable parameters of the model `a` names (its gradient bytes per step).
fn gradient_bytes(a: &BenchAllreduceArgs) -> Result<usize> {
    use groco_train::config::{LossConfig, ModelConfig};
    let (kind, encoder) = (a.model.kind(), a.encoder.name());
    let cfg = ModelConfig { kind, encoder, width_mult: a.width_mult, ..ModelConfig::default() };
    let m = groco_train::Model::new(&cfg, &LossConfig::default(), 100.0, Device::Cpu)?;
    Ok(m.vs.trainable_variables().iter().map(|t| t.numel() * t.kind().elt_size_in_bytes()).sum())
}

/// Median milliseconds of `iters` all-reduces of `bytes` float32 bytes over `ranks` threads.
fn time_allreduce(bytes: usize, ranks: usize, warmup: usize, iters: usize) -> Result<f64> {
    let listener = std::net::TcpListener::bind(("127.0.0.1", 0)).context("binding 127.0.0.1")?;
    let port = listener.local_addr()?.port();
    let mut listener = Some(listener);
    let timeout = Duration::from_secs(120);
    let handles: Vec<_> = (0..ranks)
        .map(|rank| {
            let l = if rank == 0 { listener.take() } else { None };
            std::thread::spawn(move || -> Result<Vec<f64>> {
                let store = match l {
                    Some(l) => Store::serve(l, "127.0.0.1", ranks, timeout)?,
                    None => Store::connect("127.0.0.1", port, ranks, timeout)?,
                };
                let pg = ProcessGroup::gloo(&store, rank, ranks, &GlooDevice::Hostname("127.0.0.1".into()), timeout)?;
                let t = Tensor::ones([(bytes / 4) as i64], (Kind::Float, Device::Cpu));
                let mut ms = Vec::with_capacity(iters);
                for i in 0..warmup + iters {
                    pg.barrier()?;
                    let t0 = Instant::now();
                    pg.all_reduce_sum(&t)?;
                    if i >= warmup {
                        ms.push(t0.elapsed().as_secs_f64() * 1e3);
                    }
                }
                Ok(ms)
            })
        })
        .collect();
    let mut rank0 = None;
    for (rank, h) in handles.into_iter().enumerate() {
        let ms = h.join().map_err(|_| anyhow::anyhow!("rank {rank} panicked"))??;
        if rank == 0 {
            rank0 = Some(ms);
        }
    }
    let mut ms = rank0.expect("rank 0");
    groco_core::eval::metrics::median_in_place(&mut ms).context("no timed all-reduce")
}

/// Loopback TCP bandwidth (bytes/s): 512 MiB sent by one thread to another.
fn loopback_bandwidth() -> Result<f64> {
    const TOTAL: usize = 512 << 20;
    let l = std::net::TcpListener::bind(("127.0.0.1", 0))?;
    let addr = l.local_addr()?;
    let reader = std::thread::spawn(move || -> std::io::Result<usize> {
        let (mut s, _) = l.accept()?;
        let mut buf = vec![0u8; 4 << 20];
        let mut n = 0;
        loop {
            match s.read(&mut buf)? {
                0 => return Ok(n),
                k => n += k,
            }
        }
    });
    let mut s = std::net::TcpStream::connect(addr)?;
    let chunk = vec![1u8; 4 << 20];
    let t0 = Instant::now();
    for _ in 0..TOTAL / chunk.len() {
        s.write_all(&chunk)?;
    }
    drop(s);
    let n = reader.join().map_err(|_| anyhow::anyhow!("reader panicked"))??;
    Ok(n as f64 / t0.elapsed().as_secs_f64())
}

pub fn run(a: &BenchAllreduceArgs) -> Result<()> {
    let bytes = gradient_bytes(a)?;
    let ranks = a.ranks as usize;
    let ms = time_allreduce(bytes, ranks, a.warmup, a.iters)?;
    let loopback = loopback_bandwidth()?;
    let mb = bytes as f64 / 1e6;
    // A ring all-reduce moves 2 (n - 1) / n of the buffer through each rank's link.
    let bus = 2.0 * (ranks as f64 - 1.0) / ranks as f64 * bytes as f64 / (ms / 1e3);
    println!(
        "all-reduce of {:?} {:?} x{} gradients: {mb:.1} MB, {ranks} ranks (Gloo, 127.0.0.1), {} timed",
        a.model, a.encoder, a.width_mult, a.iters
    );
    println!(
        "median {ms:.2} ms: {:.2} GB/s of gradient, {:.2} GB/s through each rank's link; loopback TCP {:.2} GB/s",
        bytes as f64 / (ms / 1e3) / 1e9,
        bus / 1e9,
        loopback / 1e9
    );
    println!("median_ms={ms:.3}");
    Ok(())
}
