//! Helpers shared by the tensor test files: conversions, tolerances, fixtures, gradient checks.
#![allow(dead_code)]

use std::collections::HashMap;

use tch::{Kind, Tensor};

pub fn to_vec(t: &Tensor) -> Vec<f64> {
    let t = t.detach().to_kind(Kind::Double).contiguous().view([-1]);
    let n = t.numel();
    let mut v = vec![0.0; n];
    t.copy_data(&mut v, n);
    v
}

pub fn scalar(t: &Tensor) -> f64 {
    t.to_kind(Kind::Double).reshape([-1]).double_value(&[0])
}

pub fn max_abs(t: &Tensor) -> f64 {
    scalar(&t.abs().max())
}

/// Asserts |a − b| ≤ atol + rtol·|b| elementwise; returns max |a − b|.
pub fn assert_close(what: &str, a: &Tensor, b: &Tensor, rtol: f64, atol: f64) -> f64 {
    assert_eq!(a.numel(), b.numel(), "{what}: sizes {:?} vs {:?}", a.size(), b.size());
    let (a, b) = (a.to_kind(Kind::Double).reshape([-1]), b.to_kind(Kind::Double).reshape([-1]));
    let diff = (&a - &b).abs();
    let excess = scalar(&(&diff - b.abs() * rtol).max());
    let max_diff = max_abs(&diff);
    assert!(excess <= atol, "{what}: max |a-b| = {max_diff:e} exceeds atol {atol:e} + rtol {rtol:e}·|b|");
    max_diff
}

pub fn fixture(name: &str) -> HashMap<String, Tensor> {
    let path = format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    Tensor::read_safetensors(&path).unwrap_or_else(|e| panic!("reading {path}: {e}")).into_iter().collect()
}

/// Central-difference gradient check of the scalar `f` at `x` (f64) on the flat `indices`:
/// rel err < 1e-4 where the gradient is non-negligible. Returns the analytic gradient entries.
pub fn grad_check(what: &str, f: &dyn Fn(&Tensor) -> Tensor, x: &Tensor, indices: &[usize], h: f64) -> Vec<f64> {
    assert_eq!(x.kind(), Kind::Double);
    let xv = x.detach().copy().set_requires_grad(true);
    f(&xv).backward();
    let g = to_vec(&xv.grad());
    let base = to_vec(x);
    let size = x.size();
    let _guard = tch::no_grad_guard();
    let eval = |p: &[f64]| scalar(&f(&Tensor::from_slice(p).view(size.as_slice())));
    let mut out = Vec::new();
    for &i in indices {
        let mut p = base.clone();
        p[i] = base[i] + h;
        let fp = eval(&p);
        p[i] = base[i] - h;
        let fm = eval(&p);
        let num = (fp - fm) / (2.0 * h);
        let a = g[i];
        let denom = a.abs().max(num.abs());
        if denom > 1e-9 {
            let rel = (a - num).abs() / denom;
            assert!(rel < 1e-4, "{what}[{i}]: analytic {a:e} vs numeric {num:e}, rel err {rel:e}");
        }
        out.push(a);
    }
    out
}
