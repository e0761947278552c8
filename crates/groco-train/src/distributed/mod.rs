//! Data-parallel training across processes on libtorch's distributed engine (c10d): the launcher's
//! environment ([`env`]), the shim's store and Gloo group ([`c10d`]), each rank's shard of an
//! epoch ([`shard`]) and what the trainer does with them ([`DataParallel`]): parameters broadcast
//! from rank 0, gradients averaged in buckets whose all-reduces overlap the backward pass, a small
//! per-step all-reduce of the loss and of the stop flags, and liveness keys in the store that name
//! a rank that stopped or hangs.

pub mod c10d;
pub mod env;
pub mod shard;

use std::net::{TcpListener, ToSocketAddrs, UdpSocket};
use std::time::Duration;

use tch::{Device, Tensor};

use c10d::{C10dError, GlooDevice, ProcessGroup, Store};
pub use env::{EnvError, LaunchEnv};

/// Gradient bytes per all-reduce (PyTorch DDP's default bucket_cap_mb is 25).
pub const BUCKET_BYTES: usize = 25 << 20;

/// Why a distributed run could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum DistError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(
        "rank 0 cannot listen on MASTER_ADDR:MASTER_PORT = {addr}:{port}: {source} (is another run using \
         the port, or is {addr} not an address of this machine?)"
    )]
    Bind { addr: String, port: u16, source: std::io::Error },
    #[error(
        "rank {rank} of {world}: could not meet the other ranks at {addr}:{port} within {timeout_s} s: {message} \
         (are all {world} ranks started, with the same MASTER_ADDR / MASTER_PORT?)"
    )]
    Rendezvous { rank: usize, world: usize, addr: String, port: u16, timeout_s: u64, message: String },
    #[error(
        "rank {rank} of {world}: the {what} failed at step {step} (train.distributed_timeout_s = {timeout_s}): \
         {message}. {peers}"
    )]
    Collective { rank: usize, world: usize, what: String, step: u64, timeout_s: u64, message: String, peers: String },
}

/// One rank of a data-parallel run: its group, its store and its launch environment.
pub struct DataParallel {
    /// Hooks on the parameters, made on the first step (declared first: dropped first, its hooks
    /// removed before the group and the store go).
    reducer: Option<c10d::Reducer>,
    pub env: LaunchEnv,
    group: ProcessGroup,
    store: Store,
    timeout: Duration,
}

/// The local address this machine uses to reach `addr:port` (where its Gloo transport listens).
fn local_address_towards(addr: &str, port: u16) -> Option<String> {
    let target = (addr, port).to_socket_addrs().ok()?.next()?;
    if target.ip().is_loopback() {
        return Some(target.ip().to_string());
    }
    let bind = if target.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" };
    let s = UdpSocket::bind(bind).ok()?;
    s.connect(target).ok()?;
    Some(s.local_addr().ok()?.ip().to_string())
}

impl DataParallel {
    /// Meets the other ranks: rank 0 serves the store on MASTER_ADDR:MASTER_PORT (that address only;
    /// under torchrun, whose agent serves it, every rank connects), every rank joins the Gloo group. Its transport listens on `GLOO_SOCKET_IFNAME` when set, else on
    /// the address this machine reaches MASTER_ADDR from. `timeout` bounds the rendezvous and every
    /// collective.
    pub fn join(env: LaunchEnv, timeout: Duration) -> Result<Self, DistError> {
        let (addr, port) = (env.master_addr.clone(), env.master_port);
        let rendezvous = |message: String| DistError::Rendezvous {
            rank: env.rank,
            world: env.world_size,
            addr: addr.clone(),
            port,
            timeout_s: timeout.as_secs(),
            message,
        };
        // Under torchrun, its agent already serves the store on MASTER_PORT and tells the workers
        // so (as torch.distributed's env:// rendezvous reads it): every rank is then a client.
        let agent_store = std::env::var("TORCHELASTIC_USE_AGENT_STORE").is_ok_and(|v| v == "True");
        let store = if env.rank == 0 && !agent_store {
            let listener = TcpListener::bind((addr.as_str(), port)).map_err(|source| DistError::Bind {
                addr: addr.clone(),
                port,
                source,
            })?;
            Store::serve(listener, &addr, env.world_size, timeout)
        } else {
            Store::connect(&addr, port, env.world_size, timeout)
        }
        .map_err(|e| rendezvous(e.message))?;
        let device = match std::env::var("GLOO_SOCKET_IFNAME") {
            Ok(i) if !i.is_empty() => GlooDevice::Interface(i),
            _ => local_address_towards(&addr, port).map(GlooDevice::Hostname).unwrap_or(GlooDevice::Default),
        };
        let group = ProcessGroup::gloo(&store, env.rank, env.world_size, &device, timeout)
            .map_err(|e| rendezvous(e.message))?;
        Ok(DataParallel { reducer: None, env, group, store, timeout })
    }

    pub fn rank(&self) -> usize {
        self.env.rank
    }

    pub fn world_size(&self) -> usize {
        self.env.world_size
    }

    /// Records that this rank finished `step` (read by [`DataParallel::collective_error`]).
    pub fn report_step(&self, step: u64) {
        let _ = self.store.set(&format!("groco/step/{}", self.rank()), step.to_string().as_bytes());
    }

    /// Tells the other ranks why this one stops (they print it when their next collective fails).
    pub fn announce_failure(&self, message: &str) {
        let _ = self.store.set(&format!("groco/failed/{}", self.rank()), message.as_bytes());
    }

    /// The value of `key` in the store if it is set (asked without waiting).
    fn stored(&self, key: &str) -> Result<Option<String>, C10dError> {
        if !self.store.check(key)? {
            return Ok(None);
        }
        let v = self.store.get(key, Duration::from_millis(500))?;
        Ok(Some(String::from_utf8_lossy(&v).into_owned()))
    }

    /// The failure message rank `r` left in the store, if any.
    pub fn failure_of(&self, r: usize) -> Option<String> {
        self.stored(&format!("groco/failed/{r}")).ok().flatten()
    }

    /// What the store knows of the other ranks: how many steps each had finished, and the failure
    /// message of any that stopped with an error.
    fn peers(&self) -> String {
        let mut parts = Vec::new();
        for r in (0..self.world_size()).filter(|&r| r != self.rank()) {
            let steps = match self.stored(&format!("groco/step/{r}")) {
                Ok(v) => v.unwrap_or_else(|| "0".into()),
                Err(_) => {
                    return "Rank 0, which serves the store, is unreachable: it stopped, or its machine is down.".into()
                }
            };
            match self.failure_of(r) {
                Some(m) => parts.push(format!("rank {r} failed: {m}")),
                None => parts.push(format!("rank {r} had finished {steps} step(s)")),
            }
        }
        format!("{}; a rank that stopped, was killed or hangs makes the others stop here.", parts.join("; "))
    }

    /// The error of a failed collective, with what the store knows of the other ranks.
    pub fn collective_error(&self, what: &str, step: u64, e: C10dError) -> DistError {
        DistError::Collective {
            rank: self.rank(),
            world: self.world_size(),
            what: what.to_owned(),
            step,
            timeout_s: self.timeout.as_secs(),
            message: e.message,
            peers: self.peers(),
        }
    }

    /// Replaces each tensor (any device, any layout) by rank 0's, in order.
    pub fn broadcast_from_rank0(&self, tensors: &[Tensor], step: u64) -> Result<(), DistError> {
        tch::no_grad(|| {
            for t in tensors {
                let direct = t.device() == Device::Cpu && t.is_contiguous();
                let buf = if direct { t.shallow_clone() } else { t.to_device(Device::Cpu).contiguous() };
                self.group
                    .broadcast(&[&buf], 0)
                    .map_err(|e| self.collective_error("broadcast from rank 0", step, e))?;
                if !direct {
                    let mut t = t.shallow_clone();
                    t.copy_(&buf);
                }
            }
            Ok(())
        })
    }

    /// Shares rank 0's `bytes` with every rank (through the store): rank 0 passes `Some`, the others
    /// get its value.
    pub fn share_from_rank0(&self, key: &str, bytes: Option<&[u8]>, step: u64) -> Result<Vec<u8>, DistError> {
        let key = format!("groco/share/{key}");
        match bytes {
            Some(b) if self.rank() == 0 => {
                self.store.set(&key, b).map_err(|e| self.collective_error("store set", step, e))?;
                Ok(b.to_vec())
            }
            _ => self
                .store
                .get(&key, self.timeout)
                .map_err(|e| self.collective_error(&format!("store get of {key}"), step, e)),
        }
    }

    /// The sum over the ranks of `values` (in place): the per-step loss terms and flags.
    pub fn sum_f64(&self, values: &mut [f64], step: u64) -> Result<(), DistError> {
        let t = Tensor::from_slice(values);
        self.group
            .all_reduce_sum(&t)
            .map_err(|e| self.collective_error("all-reduce of the loss and flags", step, e))?;
        values.copy_from_slice(&Vec::<f64>::try_from(&t).expect("f64 tensor"));
        Ok(())
    }

    /// Before the backward pass: arms the gradient reducer (made on the first call, with hooks on
    /// `params`), so each bucket's all-reduce starts as soon as its gradients are computed.
    pub fn arm_reducer(&mut self, params: impl FnOnce() -> Vec<Tensor>, step: u64) -> Result<(), DistError> {
        if self.reducer.is_none() {
            let r = c10d::Reducer::new(&self.group, &params(), BUCKET_BYTES)
                .map_err(|e| self.collective_error("gradient reducer set-up", step, e))?;
            self.reducer = Some(r);
        }
        self.reducer.as_ref().expect("made above").arm();
        Ok(())
    }

    /// After the backward pass: every gradient the mean over the ranks.
    pub fn finish_reducer(&self, step: u64) -> Result<(), DistError> {
        let Some(r) = &self.reducer else { return Ok(()) };
        r.finish().map_err(|e| self.collective_error("gradient all-reduce", step, e))
    }
}
