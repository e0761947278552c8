//! Adam with per-parameter-group learning rates whose state can be saved and restored exactly.
//!
//! tch's built-in optimiser keeps its moments inside libtorch with no way to save them, which would
//! make `--resume` only approximately continue a run. This is PyTorch's `torch.optim.Adam`
//! (non-amsgrad, no weight decay) step for step: `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `p ← p − lr/(1−β₁ᵗ) · m / (√v/√(1−β₂ᵗ) + ε)`.
//!
//! On the CPU the update is one pass over each parameter's memory (read p, g, m, v; write p, m, v)
//! instead of libtorch's nine in-place ops, and gradients are reset to "none" between steps (as
//! `torch.optim`'s `zero_grad` does by default) rather than filled with zeros, so that backward
//! hands each gradient over instead of adding it to a zeroed buffer.

use std::collections::BTreeMap;

use tch::{nn::VarStore, COptimizer, Device, Kind, Tensor};

/// One optimised tensor: its checkpoint name, parameter group and moments.
struct Slot {
    name: String,
    param: Tensor,
    group: usize,
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
}

/// Adam over the trainable variables of one or more var stores.
pub struct Adam {
    slots: Vec<Slot>,
    /// Learning rate per group (groups not listed use `lrs[0]`).
    lrs: BTreeMap<usize, f64>,
    beta1: f64,
    beta2: f64,
    eps: f64,
    step: u64,
    /// `step` as a tensor for checkpoints.
    step_t: Tensor,
    /// Holds the same parameters only for libtorch's `Optimizer::zero_grad(set_to_none = true)`;
    /// never stepped.
    grad_reset: Option<COptimizer>,
    /// Use the one-pass CPU update where the tensors allow it (default); false = libtorch's ops.
    fused: bool,
}

impl Adam {
    /// Collects the trainable variables of `stores` (each with a name prefix, e.g. "" and "pose.")
    /// with the group tch recorded when they were created. `group_offset` is added to the
    /// store's groups so that two stores can have distinct groups.
    pub fn new(stores: &[(&VarStore, &str, usize)], beta1: f64, beta2: f64, eps: f64) -> Self {
        let mut slots = Vec::new();
        for (vs, prefix, group_offset) in stores {
            let vars = vs.variables_.lock().unwrap();
            let mut group_of = std::collections::HashMap::new();
            for v in vars.trainable_variables.iter() {
                group_of.insert(v.tensor.data_ptr() as usize, v.group);
            }
            let mut named: Vec<(&String, &Tensor)> = vars.named_variables.iter().collect();
            named.sort_by(|a, b| a.0.cmp(b.0));
            for (name, t) in named {
                if let Some(&g) = group_of.get(&(t.data_ptr() as usize)) {
                    slots.push(Slot {
                        name: format!("{prefix}{name}"),
                        param: t.shallow_clone(),
                        group: g + group_offset,
                        exp_avg: t.zeros_like(),
                        exp_avg_sq: t.zeros_like(),
                    });
                }
            }
        }
        // An SGD optimiser over the same tensors, used only for its set-to-none `zero_grad`.
        let grad_reset = COptimizer::sgd(0.0, 0.0, 0.0, 0.0, false)
            .ok()
            .and_then(|mut o| slots.iter().all(|s| o.add_parameters(&s.param, 0).is_ok()).then_some(o));
        Adam {
            slots,
            grad_reset,
            fused: true,
            lrs: BTreeMap::from([(0, 1e-4)]),
            beta1,
            beta2,
            eps,
            step: 0,
            step_t: Tensor::zeros([1], (tch::Kind::Int64, tch::Device::Cpu)),
        }
    }

    /// Whether [`Adam::step`] may use its one-pass CPU update (default true); false runs libtorch's
    /// in-place ops for every tensor (the two agree to float rounding; a test checks).
    pub fn set_fused(&mut self, fused: bool) {
        self.fused = fused;
    }

    pub fn set_lr(&mut self, group: usize, lr: f64) {
        self.lrs.insert(group, lr);
    }

    pub fn lr(&self, group: usize) -> f64 {
        self.lrs.get(&group).copied().unwrap_or_else(|| self.lrs[&0])
    }

    pub fn steps_taken(&self) -> u64 {
        self.step
    }

    pub fn num_params(&self) -> usize {
        self.slots.len()
    }

    /// The parameters (shallow clones), in the optimiser's (name) order.
    pub fn parameters(&self) -> Vec<Tensor> {
        self.slots.iter().map(|s| s.param.shallow_clone()).collect()
    }

    /// The gradients of the parameters that have one, in the optimiser's (name) order.
    pub fn gradients(&self) -> Vec<Tensor> {
        self.slots.iter().map(|s| s.param.grad()).filter(|g| g.defined()).collect()
    }

    /// Drops the gradients (torch.optim's default `set_to_none`); zero-fills them only if libtorch's
    /// optimiser could not be made.
    pub fn zero_grad(&mut self) {
        if let Some(o) = &self.grad_reset {
            if o.zero_grad().is_ok() {
                return;
            }
        }
        for s in &self.slots {
            let mut g = s.param.grad();
            if g.defined() {
                let _ = g.detach_();
                let _ = g.zero_();
            }
        }
    }

    /// One Adam update with the gradients currently in the parameters (parameters without a
    /// gradient are left alone, as torch.optim does).
    pub fn step(&mut self) {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        let mut fused = Vec::with_capacity(self.slots.len());
        tch::no_grad(|| {
            for i in 0..self.slots.len() {
                let lr = self.lr(self.slots[i].group);
                let s = &mut self.slots[i];
                let g = s.param.grad();
                if !g.defined() {
                    continue;
                }
                if let Some(f) = self.fused.then(|| FusedSlot::new(s, g.shallow_clone(), -lr / bc1)).flatten() {
                    fused.push(f);
                    continue;
                }
                // torch.optim.Adam's single-tensor update, in place: lerp_, mul_ + addcmul_,
                // sqrt / √bc2 + ε, addcdiv_ (tch's addcdiv_ has no `value`, so −lr/bc1 divides
                // the denominator instead: the same update to rounding).
                let _ = s.exp_avg.lerp_(&g, 1.0 - b1);
                let _ = s.exp_avg_sq.g_mul_scalar_(b2).addcmul_(&g, &(&g * (1.0 - b2)));
                let mut denom = s.exp_avg_sq.sqrt();
                let _ = denom.g_div_scalar_(bc2.sqrt()).g_add_scalar_(eps).g_mul_scalar_(-bc1 / lr);
                let _ = s.param.addcdiv_(&s.exp_avg, &denom);
            }
        });
        let k = FusedConsts {
            w1: (1.0 - b1) as f32,
            b2: b2 as f32,
            w2: (1.0 - b2) as f32,
            inv_bc2_sqrt: (1.0 / bc2.sqrt()) as f32,
            eps: eps as f32,
        };
        fused_update(&fused, &k, tch::get_num_threads().max(1) as usize);
    }

    /// Moments and the step counter as named tensors (`<name>.exp_avg`, `<name>.exp_avg_sq`,
    /// `step`): shallow clones, so loading a file into them restores the state in place
    /// (then call [`Adam::sync_step_from_state`]).
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.slots.len() + 1);
        for s in &self.slots {
            out.push((format!("{}.exp_avg", s.name), s.exp_avg.shallow_clone()));
            out.push((format!("{}.exp_avg_sq", s.name), s.exp_avg_sq.shallow_clone()));
        }
        let _ = self.step_t.shallow_clone().fill_(self.step as i64);
        out.push(("step".into(), self.step_t.shallow_clone()));
        out
    }

    /// Reads the step counter back from the `step` state tensor after a load.
    pub fn sync_step_from_state(&mut self) {
        self.step = self.step_t.int64_value(&[0]) as u64;
    }
}

/// The scalars of one step shared by every parameter.
struct FusedConsts {
    w1: f32,
    b2: f32,
    w2: f32,
    inv_bc2_sqrt: f32,
    eps: f32,
}

/// Raw views of one parameter's four buffers, all CPU float32 with the same dense layout, so the
/// update can walk them as flat arrays. `_grad` keeps the gradient alive while its memory is read.
struct FusedSlot {
    p: *mut f32,
    g: *const f32,
    m: *mut f32,
    v: *mut f32,
    len: usize,
    /// −lr/(1−β₁ᵗ) for this parameter's group.
    neg_step: f32,
    _grad: Tensor,
}

// SAFETY: the pointers address four distinct tensors that outlive the update, and the threads of
// `fused_update` write disjoint index ranges of them.
unsafe impl Sync for FusedSlot {}

impl FusedSlot {
    /// `None` (the caller falls back to libtorch's ops) unless every buffer is a CPU float32
    /// tensor laid out densely with the parameter's own sizes and strides, in four separate buffers.
    fn new(s: &Slot, grad: Tensor, neg_step: f64) -> Option<Self> {
        let all = [&s.param, &grad, &s.exp_avg, &s.exp_avg_sq];
        let (size, stride) = (s.param.size(), s.param.stride());
        let same = all
            .iter()
            .all(|t| t.device() == Device::Cpu && t.kind() == Kind::Float && t.size() == size && t.stride() == stride);
        if !same || !is_dense(&size, &stride) {
            return None;
        }
        let ptrs: Vec<usize> = all.iter().map(|t| t.data_ptr() as usize).collect();
        if (1..4).any(|i| ptrs[..i].contains(&ptrs[i])) {
            return None;
        }
        Some(FusedSlot {
            p: ptrs[0] as *mut f32,
            g: ptrs[1] as *const f32,
            m: ptrs[2] as *mut f32,
            v: ptrs[3] as *mut f32,
            len: size.iter().product::<i64>() as usize,
            neg_step: neg_step as f32,
            _grad: grad,
        })
    }

    /// Elements `[lo, hi)`: torch.optim.Adam's single-tensor update, element by element, in float32.
    ///
    /// # Safety
    /// No other thread may touch these elements meanwhile.
    unsafe fn update(&self, lo: usize, hi: usize, k: &FusedConsts) {
        let n = hi - lo;
        let p = std::slice::from_raw_parts_mut(self.p.add(lo), n);
        let g = std::slice::from_raw_parts(self.g.add(lo), n);
        let m = std::slice::from_raw_parts_mut(self.m.add(lo), n);
        let v = std::slice::from_raw_parts_mut(self.v.add(lo), n);
        for i in 0..n {
            let gi = g[i];
            let mi = m[i] + k.w1 * (gi - m[i]); // lerp_(g, 1 − β₁)
            let vi = v[i] * k.b2 + k.w2 * gi * gi; // mul_(β₂).addcmul_(g, g, 1 − β₂)
            let denom = vi.sqrt() * k.inv_bc2_sqrt + k.eps;
            p[i] += self.neg_step * mi / denom; // addcdiv_(m, denom, −lr/bc1)
            m[i] = mi;
            v[i] = vi;
        }
    }
}

/// Whether sizes/strides describe a tensor whose elements fill `numel` consecutive floats (any
/// dimension order, e.g. channels-last), so a flat walk visits each element once.
fn is_dense(size: &[i64], stride: &[i64]) -> bool {
    let mut dims: Vec<(i64, i64)> = size.iter().copied().zip(stride.iter().copied()).filter(|d| d.0 != 1).collect();
    dims.sort_by_key(|d| d.1);
    let mut expect = 1;
    for (n, st) in dims {
        if st != expect {
            return false;
        }
        expect *= n;
    }
    true
}

/// Runs the fused update of `slots` on `threads` threads, each taking one contiguous share of the
/// concatenated elements (the result does not depend on the split: every element is independent).
fn fused_update(slots: &[FusedSlot], k: &FusedConsts, threads: usize) {
    let total: usize = slots.iter().map(|s| s.len).sum();
    if total == 0 {
        return;
    }
    // Below ~64k elements per thread, spawning costs more than it saves.
    let threads = threads.min(total.div_ceil(1 << 16)).max(1);
    let per = total.div_ceil(threads);
    let run = |t: usize| {
        let (lo, hi) = (t * per, ((t + 1) * per).min(total));
        let mut start = 0;
        for s in slots {
            let (a, b) = (lo.max(start), hi.min(start + s.len));
            if a < b {
                // SAFETY: thread t alone owns the global range [lo, hi).
                unsafe { s.update(a - start, b - start, k) };
            }
            start += s.len;
        }
    };
    if threads == 1 {
        run(0);
    } else {
        std::thread::scope(|sc| {
            for t in 1..threads {
                sc.spawn(move || run(t));
            }
            run(0);
        });
    }
}
