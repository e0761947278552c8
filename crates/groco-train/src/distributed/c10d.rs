//! Safe wrappers over the C++ shim `csrc/c10d.cpp`: libtorch's `TCPStore` and a Gloo process group
//! on it, with the collectives data-parallel training needs. tch binds no c10d, hence the shim.

use std::ffi::{c_char, c_int, CStr, CString};
use std::os::fd::{IntoRawFd, RawFd};
use std::time::Duration;

use tch::Tensor;
use torch_sys::C_tensor;

#[repr(C)]
struct RawStore {
    _private: [u8; 0],
}
#[repr(C)]
struct RawGroup {
    _private: [u8; 0],
}
#[repr(C)]
struct RawWork {
    _private: [u8; 0],
}
#[repr(C)]
struct RawReducer {
    _private: [u8; 0],
}

extern "C" {
    fn groco_c10d_free_message(msg: *mut c_char);
    fn groco_c10d_free_bytes(v: *mut u8);
    fn groco_c10d_store_new(
        host: *const c_char,
        port: c_int,
        world_size: c_int,
        is_server: c_int,
        listen_fd: c_int,
        timeout_ms: i64,
        err: *mut *mut c_char,
    ) -> *mut RawStore;
    fn groco_c10d_store_free(s: *mut RawStore);
    fn groco_c10d_store_set(
        s: *mut RawStore,
        key: *const c_char,
        value: *const u8,
        len: i64,
        err: *mut *mut c_char,
    ) -> c_int;
    fn groco_c10d_store_get(
        s: *mut RawStore,
        key: *const c_char,
        timeout_ms: i64,
        value: *mut *mut u8,
        len: *mut i64,
        err: *mut *mut c_char,
    ) -> c_int;
    fn groco_c10d_store_check(
        s: *mut RawStore,
        key: *const c_char,
        present: *mut c_int,
        err: *mut *mut c_char,
    ) -> c_int;
    fn groco_c10d_gloo_new(
        s: *mut RawStore,
        rank: c_int,
        world_size: c_int,
        hostname: *const c_char,
        iface: *const c_char,
        timeout_ms: i64,
        err: *mut *mut c_char,
    ) -> *mut RawGroup;
    fn groco_c10d_group_free(g: *mut RawGroup);
    fn groco_c10d_allreduce_start(g: *mut RawGroup, t: *const C_tensor, err: *mut *mut c_char) -> *mut RawWork;
    fn groco_c10d_work_wait(w: *mut RawWork, timeout_ms: i64, err: *mut *mut c_char) -> c_int;
    fn groco_c10d_broadcast(
        g: *mut RawGroup,
        ts: *const *const C_tensor,
        n: c_int,
        root: c_int,
        timeout_ms: i64,
        err: *mut *mut c_char,
    ) -> c_int;
    fn groco_c10d_barrier(g: *mut RawGroup, timeout_ms: i64, err: *mut *mut c_char) -> c_int;
    fn groco_c10d_reducer_new(
        g: *mut RawGroup,
        ps: *const *const C_tensor,
        n: c_int,
        world: c_int,
        bucket_bytes: i64,
        err: *mut *mut c_char,
    ) -> *mut RawReducer;
    fn groco_c10d_reducer_arm(r: *mut RawReducer);
    fn groco_c10d_reducer_finish(r: *mut RawReducer, timeout_ms: i64, err: *mut *mut c_char) -> c_int;
    fn groco_c10d_reducer_free(r: *mut RawReducer);
}

/// A c10d call that failed, with libtorch's message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what}: {message}")]
pub struct C10dError {
    /// The call ("TCPStore at 127.0.0.1:29500", "all-reduce", ...).
    pub what: String,
    pub message: String,
}

/// The message the shim wrote into `err` (freed), or a default.
fn take_message(err: *mut c_char) -> String {
    if err.is_null() {
        return "no message".to_owned();
    }
    // SAFETY: the shim wrote a NUL-terminated malloc'd string, freed by its own free.
    let s = unsafe { CStr::from_ptr(err) }.to_string_lossy().into_owned();
    unsafe { groco_c10d_free_message(err) };
    s
}

fn ms(d: Duration) -> i64 {
    d.as_millis().min(i64::MAX as u128) as i64
}

fn cstring(what: &str, s: &str) -> Result<CString, C10dError> {
    CString::new(s).map_err(|_| C10dError { what: what.to_owned(), message: format!("'{s}' contains a NUL byte") })
}

/// libtorch's `TCPStore`: the rendezvous of a group's processes (a key-value server on rank 0).
pub struct Store {
    raw: *mut RawStore,
}

// SAFETY: c10d's TCPStore is thread-safe (a mutex around its client socket).
unsafe impl Send for Store {}
unsafe impl Sync for Store {}

impl Store {
    /// Rank 0's store: serves on `listener` (bound by the caller to the address it was given, which
    /// the store then uses as it is) and waits up to `timeout` for the other `world_size - 1`.
    pub fn serve(
        listener: std::net::TcpListener,
        host: &str,
        world_size: usize,
        timeout: Duration,
    ) -> Result<Self, C10dError> {
        let port = listener.local_addr().map(|a| a.port()).unwrap_or(0);
        let fd: RawFd = listener.into_raw_fd();
        Self::new(host, port, world_size, Some(fd), timeout)
    }

    /// Another rank's store: connects to `host:port`, retrying until `timeout`.
    pub fn connect(host: &str, port: u16, world_size: usize, timeout: Duration) -> Result<Self, C10dError> {
        Self::new(host, port, world_size, None, timeout)
    }

    fn new(host: &str, port: u16, world_size: usize, fd: Option<RawFd>, timeout: Duration) -> Result<Self, C10dError> {
        let what = format!("TCPStore at {host}:{port}");
        let chost = cstring(&what, host)?;
        let mut err = std::ptr::null_mut();
        // SAFETY: valid C string; the shim takes ownership of `fd` (closed by the store).
        let raw = unsafe {
            groco_c10d_store_new(
                chost.as_ptr(),
                port as c_int,
                world_size as c_int,
                fd.is_some() as c_int,
                fd.unwrap_or(-1),
                ms(timeout),
                &mut err,
            )
        };
        if raw.is_null() {
            return Err(C10dError { what, message: take_message(err) });
        }
        Ok(Store { raw })
    }

    pub fn set(&self, key: &str, value: &[u8]) -> Result<(), C10dError> {
        let what = format!("TCPStore set '{key}'");
        let ckey = cstring(&what, key)?;
        let mut err = std::ptr::null_mut();
        // SAFETY: valid pointers for the duration of the call.
        let ok = unsafe { groco_c10d_store_set(self.raw, ckey.as_ptr(), value.as_ptr(), value.len() as i64, &mut err) };
        if ok == 0 {
            return Err(C10dError { what, message: take_message(err) });
        }
        Ok(())
    }

    /// Whether `key` is set (without waiting).
    pub fn check(&self, key: &str) -> Result<bool, C10dError> {
        let what = format!("TCPStore check '{key}'");
        let ckey = cstring(&what, key)?;
        let mut err = std::ptr::null_mut();
        let mut present: c_int = 0;
        // SAFETY: valid pointers for the duration of the call.
        if unsafe { groco_c10d_store_check(self.raw, ckey.as_ptr(), &mut present, &mut err) } == 0 {
            return Err(C10dError { what, message: take_message(err) });
        }
        Ok(present != 0)
    }

    /// The value of `key`, waiting up to `timeout` for another rank to set it.
    pub fn get(&self, key: &str, timeout: Duration) -> Result<Vec<u8>, C10dError> {
        let what = format!("TCPStore get '{key}'");
        let ckey = cstring(&what, key)?;
        let mut err = std::ptr::null_mut();
        let mut value: *mut u8 = std::ptr::null_mut();
        let mut len: i64 = 0;
        // SAFETY: valid pointers; the shim mallocs `value` (freed below).
        let ok = unsafe { groco_c10d_store_get(self.raw, ckey.as_ptr(), ms(timeout), &mut value, &mut len, &mut err) };
        if ok == 0 {
            return Err(C10dError { what, message: take_message(err) });
        }
        // SAFETY: `len` bytes at `value`, malloc'd by the shim.
        let out = unsafe { std::slice::from_raw_parts(value, len as usize) }.to_vec();
        unsafe { groco_c10d_free_bytes(value) };
        Ok(out)
    }
}

impl Drop for Store {
    fn drop(&mut self) {
        // SAFETY: made by groco_c10d_store_new, freed once.
        unsafe { groco_c10d_store_free(self.raw) };
    }
}

/// Where a rank's Gloo transport listens for its peers.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GlooDevice {
    /// A network interface by name (`GLOO_SOCKET_IFNAME`, as PyTorch reads it).
    Interface(String),
    /// The address a host name or IP resolves to (127.0.0.1 for one machine).
    Hostname(String),
    /// libtorch's default: this machine's host name, loopback when it does not resolve.
    Default,
}

/// A Gloo process group: every rank calls the same collectives in the same order.
pub struct ProcessGroup {
    raw: *mut RawGroup,
    pub rank: usize,
    pub world_size: usize,
    /// The limit of every collective.
    pub timeout: Duration,
}

// SAFETY: used by one thread at a time (the trainer); c10d's backends are thread-safe anyway.
unsafe impl Send for ProcessGroup {}

/// An all-reduce in flight (see [`ProcessGroup::all_reduce_sum_start`]).
pub struct Pending {
    raw: *mut RawWork,
    timeout: Duration,
}

impl Pending {
    /// Waits for the sum to be in the tensor.
    pub fn wait(self) -> Result<(), C10dError> {
        let mut err = std::ptr::null_mut();
        let raw = self.raw;
        let timeout = self.timeout;
        std::mem::forget(self);
        // SAFETY: made by groco_c10d_allreduce_start; the shim frees it.
        let ok = unsafe { groco_c10d_work_wait(raw, ms(timeout), &mut err) };
        if ok == 0 {
            return Err(C10dError { what: "all-reduce".into(), message: take_message(err) });
        }
        Ok(())
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        let mut err = std::ptr::null_mut();
        // SAFETY: as in `wait` (dropped unwaited: wait and ignore the outcome).
        if unsafe { groco_c10d_work_wait(self.raw, ms(self.timeout), &mut err) } == 0 {
            let _ = take_message(err);
        }
    }
}

impl ProcessGroup {
    /// Joins the Gloo group of `world_size` ranks through `store`, as `rank`.
    pub fn gloo(
        store: &Store,
        rank: usize,
        world_size: usize,
        device: &GlooDevice,
        timeout: Duration,
    ) -> Result<Self, C10dError> {
        let what = format!("Gloo process group (rank {rank} of {world_size})");
        let (host, iface) = match device {
            GlooDevice::Interface(i) => (None, Some(cstring(&what, i)?)),
            GlooDevice::Hostname(h) => (Some(cstring(&what, h)?), None),
            GlooDevice::Default => (None, None),
        };
        let mut err = std::ptr::null_mut();
        // SAFETY: valid store and C strings (or null).
        let raw = unsafe {
            groco_c10d_gloo_new(
                store.raw,
                rank as c_int,
                world_size as c_int,
                host.as_ref().map_or(std::ptr::null(), |c| c.as_ptr()),
                iface.as_ref().map_or(std::ptr::null(), |c| c.as_ptr()),
                ms(timeout),
                &mut err,
            )
        };
        if raw.is_null() {
            return Err(C10dError { what, message: take_message(err) });
        }
        Ok(ProcessGroup { raw, rank, world_size, timeout })
    }

    /// Starts the in-place sum of `t` (contiguous, CPU) over the ranks.
    pub fn all_reduce_sum_start(&self, t: &Tensor) -> Result<Pending, C10dError> {
        let mut err = std::ptr::null_mut();
        // SAFETY: a live tensor; the shim keeps its own reference until the work is waited for.
        let raw = unsafe { groco_c10d_allreduce_start(self.raw, t.as_ptr(), &mut err) };
        if raw.is_null() {
            return Err(C10dError { what: "all-reduce".into(), message: take_message(err) });
        }
        Ok(Pending { raw, timeout: self.timeout })
    }

    /// The in-place sum of `t` over the ranks.
    pub fn all_reduce_sum(&self, t: &Tensor) -> Result<(), C10dError> {
        self.all_reduce_sum_start(t)?.wait()
    }

    /// Replaces every tensor by rank `root`'s, in place.
    pub fn broadcast(&self, tensors: &[&Tensor], root: usize) -> Result<(), C10dError> {
        let ptrs: Vec<*const C_tensor> = tensors.iter().map(|t| t.as_ptr()).collect();
        let mut err = std::ptr::null_mut();
        // SAFETY: live tensors for the duration of the call.
        let ok = unsafe {
            groco_c10d_broadcast(
                self.raw,
                ptrs.as_ptr(),
                ptrs.len() as c_int,
                root as c_int,
                ms(self.timeout),
                &mut err,
            )
        };
        if ok == 0 {
            return Err(C10dError { what: "broadcast".into(), message: take_message(err) });
        }
        Ok(())
    }

    /// Returns once every rank got here.
    pub fn barrier(&self) -> Result<(), C10dError> {
        let mut err = std::ptr::null_mut();
        // SAFETY: a live group.
        if unsafe { groco_c10d_barrier(self.raw, ms(self.timeout), &mut err) } == 0 {
            return Err(C10dError { what: "barrier".into(), message: take_message(err) });
        }
        Ok(())
    }
}

/// Gradient averaging overlapped with the backward pass (the shim's reducer, DDP's design): autograd
/// hooks on the parameters copy each gradient into its bucket as it is computed, and a bucket's
/// all-reduce starts once it is full (buckets in the same order on every rank). The first step
/// records the order gradients arrive in, and rank 0's order lays out the buckets for the next ones.
pub struct Reducer {
    raw: *mut RawReducer,
    timeout: Duration,
}

// SAFETY: used by the trainer's thread; the shim locks its state (hooks run on autograd's thread).
unsafe impl Send for Reducer {}

impl Reducer {
    /// Hooks on `params` (float32 or convertible), buckets of about `bucket_bytes`.
    pub fn new(group: &ProcessGroup, params: &[Tensor], bucket_bytes: usize) -> Result<Self, C10dError> {
        let ptrs: Vec<*const C_tensor> = params.iter().map(|t| t.as_ptr()).collect();
        let mut err = std::ptr::null_mut();
        // SAFETY: live tensors (the shim keeps its own references) and group.
        let raw = unsafe {
            groco_c10d_reducer_new(
                group.raw,
                ptrs.as_ptr(),
                ptrs.len() as c_int,
                group.world_size as c_int,
                bucket_bytes as i64,
                &mut err,
            )
        };
        if raw.is_null() {
            return Err(C10dError { what: "gradient reducer".into(), message: take_message(err) });
        }
        Ok(Reducer { raw, timeout: group.timeout })
    }

    /// Before a backward pass: the hooks start filling the buckets.
    pub fn arm(&self) {
        // SAFETY: a live reducer.
        unsafe { groco_c10d_reducer_arm(self.raw) }
    }

    /// After the backward pass: every bucket reduced, each parameter's `.grad` the mean over the ranks.
    pub fn finish(&self) -> Result<(), C10dError> {
        let mut err = std::ptr::null_mut();
        // SAFETY: a live reducer.
        if unsafe { groco_c10d_reducer_finish(self.raw, ms(self.timeout), &mut err) } == 0 {
            return Err(C10dError { what: "gradient all-reduce".into(), message: take_message(err) });
        }
        Ok(())
    }
}

impl Drop for Reducer {
    fn drop(&mut self) {
        // SAFETY: made by groco_c10d_reducer_new, freed once (removes its hooks).
        unsafe { groco_c10d_reducer_free(self.raw) };
    }
}

impl Drop for ProcessGroup {
    fn drop(&mut self) {
        // SAFETY: made by groco_c10d_gloo_new, freed once.
        unsafe { groco_c10d_group_free(self.raw) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// Runs `f(rank)` on `world` threads, each a rank of one Gloo group on loopback.
    fn with_group<T: Send + 'static>(
        world: usize,
        timeout: Duration,
        f: impl Fn(ProcessGroup, Store) -> T + Send + Sync + Clone + 'static,
    ) -> Vec<T> {
        let listener = std::net::TcpListener::bind(("127.0.0.1", 0)).unwrap();
        let port = listener.local_addr().unwrap().port();
        let mut listener = Some(listener);
        let handles: Vec<_> = (0..world)
            .map(|rank| {
                let f = f.clone();
                let l = if rank == 0 { listener.take() } else { None };
                std::thread::spawn(move || {
                    let store = match l {
                        Some(l) => Store::serve(l, "127.0.0.1", world, timeout).unwrap(),
                        None => Store::connect("127.0.0.1", port, world, timeout).unwrap(),
                    };
                    let dev = GlooDevice::Hostname("127.0.0.1".into());
                    let pg = ProcessGroup::gloo(&store, rank, world, &dev, timeout).unwrap();
                    f(pg, store)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    }

    #[test]
    fn all_reduce_sums_broadcast_copies_and_the_store_passes_values() {
        let out = with_group(2, Duration::from_secs(30), |pg, store| {
            let r = pg.rank as f32;
            let t = Tensor::from_slice(&[1.0f32 + r, 10.0 * r, -r]);
            pg.all_reduce_sum(&t).unwrap();
            let sum = Vec::<f32>::try_from(&t).unwrap();
            // Asynchronous: two in flight at once, waited in order.
            let a = Tensor::full([1000], (r + 1.0) as f64, (Kind::Float, Device::Cpu));
            let b = Tensor::full([7], (2.0 * r) as f64, (Kind::Float, Device::Cpu));
            let (pa, pb) = (pg.all_reduce_sum_start(&a).unwrap(), pg.all_reduce_sum_start(&b).unwrap());
            pa.wait().unwrap();
            pb.wait().unwrap();
            let w = Tensor::from_slice(&[r * 3.0 + 1.0, 5.0]);
            let i = Tensor::from_slice(&[pg.rank as i64 + 7]);
            pg.broadcast(&[&w, &i], 1).unwrap();
            pg.barrier().unwrap();
            store.set(&format!("k{}", pg.rank), &[pg.rank as u8, 42]).unwrap();
            assert!(!store.check("never set").unwrap());
            let other = store.get(&format!("k{}", 1 - pg.rank), Duration::from_secs(10)).unwrap();
            (
                sum,
                a.sum(Kind::Float).double_value(&[]),
                Vec::<f32>::try_from(&b).unwrap(),
                Vec::<f32>::try_from(&w).unwrap(),
                i.int64_value(&[0]),
                other,
            )
        });
        for (rank, (sum, a, b, w, i, other)) in out.into_iter().enumerate() {
            assert_eq!(sum, vec![3.0, 10.0, -1.0]);
            assert_eq!(a, 3000.0);
            assert_eq!(b, vec![2.0; 7]);
            assert_eq!(w, vec![4.0, 5.0], "rank 1's values everywhere");
            assert_eq!(i, 8);
            assert_eq!(other, vec![1 - rank as u8, 42]);
        }
    }

    #[test]
    fn the_reducer_averages_gradients_over_the_ranks_from_the_backward_hooks() {
        let out = with_group(2, Duration::from_secs(30), |pg, _store| {
            let r = pg.rank as f64;
            let w1 = Tensor::from_slice(&[1.0f32, 2.0, 3.0]).set_requires_grad(true);
            let w2 = Tensor::from_slice(&[0.5f32]).set_requires_grad(true);
            let unused = Tensor::from_slice(&[7.0f32]).set_requires_grad(true);
            // Tiny buckets: one parameter each.
            let red = Reducer::new(&pg, &[w1.shallow_clone(), w2.shallow_clone(), unused.shallow_clone()], 4).unwrap();
            let mut grads = Vec::new();
            for step in 0..3 {
                for t in [&w1, &w2] {
                    let mut g = t.grad();
                    if g.defined() {
                        let _ = g.zero_();
                    }
                }
                red.arm();
                // d/dw1 = (r + 1 + step) * 2 * w1 ; d/dw2 = 3 (r + 1)
                let loss = (&w1 * &w1).sum(Kind::Float) * (r + 1.0 + step as f64) + &w2 * (3.0 * (r + 1.0));
                loss.sum(Kind::Float).backward();
                red.finish().unwrap();
                grads.push((Vec::<f32>::try_from(&w1.grad()).unwrap(), Vec::<f32>::try_from(&w2.grad()).unwrap()));
            }
            (grads, unused.grad().defined())
        });
        for (grads, unused_has_grad) in out {
            for (step, (g1, g2)) in grads.into_iter().enumerate() {
                // Mean over ranks 0 and 1 of (r + 1 + step) * 2 w = (1.5 + step) * 2 w; of 3 (r + 1) = 4.5.
                let k = (1.5 + step as f32) * 2.0;
                assert_eq!(g1, vec![k, 2.0 * k, 3.0 * k], "step {step}");
                assert_eq!(g2, vec![4.5], "step {step}");
            }
            assert!(!unused_has_grad, "a parameter without a gradient keeps none");
        }
    }

    #[test]
    fn a_collective_without_its_peer_fails_within_the_timeout() {
        let t0 = std::time::Instant::now();
        let out = with_group(2, Duration::from_secs(3), |pg, _store| {
            if pg.rank == 1 {
                // Rank 1 leaves the group without joining the all-reduce.
                drop(pg);
                return None;
            }
            std::thread::sleep(Duration::from_millis(200));
            let t = Tensor::from_slice(&[1.0f32]);
            Some(pg.all_reduce_sum(&t))
        });
        let err = out[0].clone().unwrap().unwrap_err();
        assert_eq!(err.what, "all-reduce");
        assert!(t0.elapsed() < Duration::from_secs(20), "took {:?}", t0.elapsed());
    }

    #[test]
    fn connecting_to_a_port_nobody_serves_fails_within_the_timeout() {
        let free = std::net::TcpListener::bind(("127.0.0.1", 0)).unwrap();
        let port = free.local_addr().unwrap().port();
        drop(free);
        let t0 = std::time::Instant::now();
        let err = Store::connect("127.0.0.1", port, 2, Duration::from_secs(2)).err().unwrap();
        assert!(err.what.contains(&format!("127.0.0.1:{port}")), "{err}");
        assert!(t0.elapsed() < Duration::from_secs(15), "took {:?}", t0.elapsed());
    }
}
