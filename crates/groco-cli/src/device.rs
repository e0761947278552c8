//! The `--device` argument shared by the commands that run networks (`train`, `eval`, `infer`, `bench`),
//! and [`parse_device`], which turns its text into a libtorch device.

use anyhow::{bail, Context};
use clap::Args;

/// `--device cpu|cuda|cuda:N`, resolved by [`DeviceArg::resolve`] when the command runs (not at
/// parse time: asking libtorch about CUDA loads its backend).
#[derive(Args, Clone, Debug)]
pub struct DeviceArg {
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

impl DeviceArg {
    /// The device as written (`cpu`, `cuda:1`), for reports.
    pub fn as_str(&self) -> &str {
        &self.device
    }

    /// The libtorch device ([`parse_device`]).
    pub fn resolve(&self) -> anyhow::Result<tch::Device> {
        parse_device(&self.device)
    }
}

/// Parses `cpu`, `cuda`, `cuda:N`, with a clear error when CUDA is not usable.
pub fn parse_device(s: &str) -> anyhow::Result<tch::Device> {
    match s {
        "cpu" => Ok(tch::Device::Cpu),
        _ if s == "cuda" || s.starts_with("cuda:") => {
            let index: usize =
                if s == "cuda" { 0 } else { s[5..].parse().with_context(|| format!("bad device '{s}'"))? };
            // Before anything asks libtorch about CUDA: it caches its first answer.
            groco_nn::cuda::load_cuda_backend().with_context(|| format!("--device {s}"))?;
            if !tch::Cuda::is_available() {
                bail!(
                    "--device {s}: libtorch's CUDA backend is loaded but sees no CUDA device (no NVIDIA GPU \
                     or driver on this machine; docs/training.md, \"GPU set-up\")"
                );
            }
            let n = tch::Cuda::device_count();
            if index as i64 >= n {
                bail!("--device {s}: this machine has {n} CUDA device(s), cuda:0 to cuda:{}", n - 1);
            }
            Ok(tch::Device::Cuda(index))
        }
        _ => bail!("unknown device '{s}' (expected cpu, cuda or cuda:N)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_and_unknown_devices() {
        assert_eq!(parse_device("cpu").unwrap(), tch::Device::Cpu);
        let e = parse_device("gpu").unwrap_err().to_string();
        assert_eq!(e, "unknown device 'gpu' (expected cpu, cuda or cuda:N)");
        let e = format!("{:#}", parse_device("cuda:x").unwrap_err());
        assert!(e.contains("bad device 'cuda:x'"), "{e}");
    }
}
