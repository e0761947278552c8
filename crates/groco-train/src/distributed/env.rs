//! The launcher's environment: the variables `torchrun`, `torch.distributed.launch`, `groco train
//! --nproc-per-node` and a SLURM script export to each process of a data-parallel run.

/// Where this process stands in its run, and where to meet the others.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LaunchEnv {
    /// This process's rank, 0..world_size.
    pub rank: usize,
    pub world_size: usize,
    /// Rank on this machine (the GPU it uses with `--device cuda`).
    pub local_rank: usize,
    /// The address of rank 0's store; the store binds only this address.
    pub master_addr: String,
    pub master_port: u16,
}

/// A launcher variable missing or malformed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvError {
    #[error(
        "environment variable {var} is not set: a distributed run needs RANK, WORLD_SIZE, MASTER_ADDR and \
         MASTER_PORT (set by torchrun, by `groco train --nproc-per-node N`, or by your SLURM script; \
         see docs/distributed.md)"
    )]
    Missing { var: &'static str },
    #[error("environment variable {var}={value:?}: {why}")]
    Bad { var: &'static str, value: String, why: String },
}

/// The variable `primary`, else `fallback` (SLURM's name for it) when given.
fn lookup_either(
    get: &dyn Fn(&str) -> Option<String>,
    primary: &'static str,
    fallback: Option<&'static str>,
) -> Option<(&'static str, String)> {
    get(primary).map(|v| (primary, v)).or_else(|| fallback.and_then(|f| get(f).map(|v| (f, v))))
}

fn parse_usize(var: &'static str, value: &str) -> Result<usize, EnvError> {
    value.trim().parse::<usize>().map_err(|_| EnvError::Bad {
        var,
        value: value.to_owned(),
        why: "not a non-negative integer".into(),
    })
}

impl LaunchEnv {
    /// The launch environment when the process was started as one of several (`WORLD_SIZE` set and
    /// above 1), `None` when `WORLD_SIZE` is absent or 1 (plain training). With `required`, SLURM's
    /// `SLURM_PROCID` / `SLURM_NTASKS` / `SLURM_LOCALID` stand in for `RANK` / `WORLD_SIZE` /
    /// `LOCAL_RANK` and a missing `WORLD_SIZE` is an error (`--distributed`; SLURM sets its
    /// variables in single-task jobs too, so they count only when asked for).
    pub fn detect(get: &dyn Fn(&str) -> Option<String>, required: bool) -> Result<Option<Self>, EnvError> {
        let fb = |name: &'static str| required.then_some(name);
        let Some((wvar, world)) = lookup_either(get, "WORLD_SIZE", fb("SLURM_NTASKS")) else {
            if required {
                return Err(EnvError::Missing { var: "WORLD_SIZE" });
            }
            return Ok(None);
        };
        let world_size = parse_usize(wvar, &world)?;
        if world_size == 0 {
            return Err(EnvError::Bad { var: wvar, value: world, why: "must be at least 1".into() });
        }
        if world_size == 1 {
            return Ok(None);
        }
        let (rvar, rank) = lookup_either(get, "RANK", fb("SLURM_PROCID")).ok_or(EnvError::Missing { var: "RANK" })?;
        let rank = parse_usize(rvar, &rank)?;
        if rank >= world_size {
            return Err(EnvError::Bad {
                var: rvar,
                value: rank.to_string(),
                why: format!("must be below {wvar}={world_size}"),
            });
        }
        let local_rank = match lookup_either(get, "LOCAL_RANK", fb("SLURM_LOCALID")) {
            Some((var, v)) => parse_usize(var, &v)?,
            None => rank,
        };
        let master_addr = get("MASTER_ADDR").ok_or(EnvError::Missing { var: "MASTER_ADDR" })?;
        if master_addr.trim().is_empty() {
            return Err(EnvError::Bad { var: "MASTER_ADDR", value: master_addr, why: "empty".into() });
        }
        let port = get("MASTER_PORT").ok_or(EnvError::Missing { var: "MASTER_PORT" })?;
        let master_port = match port.trim().parse::<u16>() {
            Ok(p) if p > 0 => p,
            _ => {
                return Err(EnvError::Bad {
                    var: "MASTER_PORT",
                    value: port,
                    why: "not a port number (1-65535)".into(),
                })
            }
        };
        Ok(Some(LaunchEnv { rank, world_size, local_rank, master_addr: master_addr.trim().to_owned(), master_port }))
    }

    /// [`LaunchEnv::detect`] on the process's environment.
    pub fn from_process(required: bool) -> Result<Option<Self>, EnvError> {
        Self::detect(&|k| std::env::var(k).ok(), required)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)], slurm: bool) -> Result<Option<LaunchEnv>, EnvError> {
        let m: HashMap<String, String> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        LaunchEnv::detect(&move |k| m.get(k).cloned(), slurm)
    }

    #[test]
    fn torchrun_variables_give_the_rank_and_the_store() {
        let e = env(
            &[
                ("RANK", "1"),
                ("WORLD_SIZE", "4"),
                ("LOCAL_RANK", "1"),
                ("MASTER_ADDR", "10.0.0.1"),
                ("MASTER_PORT", "29500"),
            ],
            false,
        )
        .unwrap()
        .unwrap();
        assert_eq!(
            e,
            LaunchEnv { rank: 1, world_size: 4, local_rank: 1, master_addr: "10.0.0.1".into(), master_port: 29500 }
        );
    }

    #[test]
    fn no_world_size_or_world_size_one_is_plain_training() {
        assert_eq!(env(&[], false).unwrap(), None);
        assert_eq!(env(&[("WORLD_SIZE", "1"), ("RANK", "0")], false).unwrap(), None);
        // SLURM's variables alone count only when asked for (--distributed).
        assert_eq!(env(&[("SLURM_NTASKS", "2"), ("SLURM_PROCID", "0")], false).unwrap(), None);
    }

    #[test]
    fn slurm_variables_stand_in_for_torchrun_ones() {
        let e = env(
            &[
                ("SLURM_NTASKS", "8"),
                ("SLURM_PROCID", "5"),
                ("SLURM_LOCALID", "1"),
                ("MASTER_ADDR", "node01"),
                ("MASTER_PORT", "29400"),
            ],
            true,
        )
        .unwrap()
        .unwrap();
        assert_eq!((e.rank, e.world_size, e.local_rank), (5, 8, 1));
    }

    #[test]
    fn missing_and_bad_variables_are_named() {
        let base = [("RANK", "0"), ("WORLD_SIZE", "2"), ("MASTER_ADDR", "127.0.0.1"), ("MASTER_PORT", "29500")];
        let without = |k: &str| base.iter().copied().filter(|(n, _)| *n != k).collect::<Vec<_>>();
        assert_eq!(env(&without("WORLD_SIZE"), true).unwrap_err(), EnvError::Missing { var: "WORLD_SIZE" });
        assert_eq!(env(&without("RANK"), false).unwrap_err(), EnvError::Missing { var: "RANK" });
        assert_eq!(env(&without("MASTER_ADDR"), false).unwrap_err(), EnvError::Missing { var: "MASTER_ADDR" });
        assert_eq!(env(&without("MASTER_PORT"), false).unwrap_err(), EnvError::Missing { var: "MASTER_PORT" });
        let with = |k: &'static str, v: &'static str| {
            base.iter().copied().map(|(n, x)| if n == k { (n, v) } else { (n, x) }).collect::<Vec<_>>()
        };
        for (k, v) in [
            ("MASTER_PORT", "70000"),
            ("MASTER_PORT", "0"),
            ("MASTER_PORT", "http"),
            ("RANK", "2"),
            ("RANK", "-1"),
            ("WORLD_SIZE", "0"),
        ] {
            let e = env(&with(k, v), false).unwrap_err();
            assert!(matches!(&e, EnvError::Bad { var, .. } if *var == k), "{k}={v}: {e}");
            assert!(e.to_string().contains(k), "{e}");
        }
    }
}
