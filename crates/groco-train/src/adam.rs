//! Adam with per-parameter-group learning rates whose state can be saved and restored exactly.
//!
//! tch's built-in optimiser keeps its moments inside libtorch with no way to save them, which would
//! make `--resume` only approximately continue a run. This is PyTorch's `torch.optim.Adam`
//! (non-amsgrad, no weight decay) step for step: `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `p ← p − lr/(1−β₁ᵗ) · m / (√v/√(1−β₂ᵗ) + ε)`.

use std::collections::BTreeMap;

use tch::{nn::VarStore, Tensor};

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
        Adam {
            slots,
            lrs: BTreeMap::from([(0, 1e-4)]),
            beta1,
            beta2,
            eps,
            step: 0,
            step_t: Tensor::zeros([1], (tch::Kind::Int64, tch::Device::Cpu)),
        }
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

    pub fn zero_grad(&mut self) {
        for s in &self.slots {
            let mut g = s.param.grad();
            if g.defined() {
                let _ = g.detach_();
                let _ = g.zero_();
            }
        }
    }

    /// One Adam update with the gradients currently in the parameters.
    pub fn step(&mut self) {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        tch::no_grad(|| {
            for i in 0..self.slots.len() {
                let lr = self.lr(self.slots[i].group);
                let s = &mut self.slots[i];
                let g = s.param.grad();
                if !g.defined() {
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
