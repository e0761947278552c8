//! The photometric loss of one scale — Monodepth2's SSIM + L1 error of every warped source, the
//! per-pixel minimum with auto-masking, and its (weighted) mean — as one CPU pass with its gradient
//! written out by hand, instead of ~40 libtorch ops per source and their autograd backward.
//!
//! Same equations as [`crate::losses::photometric_error_to`] and [`crate::losses::min_reprojection`]
//! (monodepth2's `compute_reprojection_loss` and the per-pixel minimum of its `compute_losses`), the
//! same values and gradients to float rounding (tests compare both against libtorch's autograd). tch
//! has no custom autograd functions, so the hand-written gradient `∂L/∂x_j` enters the graph as
//! `L + Σ_j (⟨x_j, ∂L/∂x_j⟩ − ⟨x_j, ∂L/∂x_j⟩.detach())`: the value is `L`, and backward hands each
//! warped image exactly `∂L/∂x_j` (the per-pixel minimum's selection and the mean's weights are known
//! in the forward pass, so the upstream gradient of every pixel is too).
//!
//! Everything here works on contiguous CPU float32 tensors; each entry point returns `None` for any
//! other input and the caller keeps the libtorch path (CUDA, f64, odd layouts).

use crate::losses::{IDENTITY_NOISE_STD, SSIM_C1, SSIM_C2};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use tch::{Device, Kind, Tensor};

/// Whether the AVX2 copies of the plane kernels can run here (8-wide instead of SSE2's 4-wide
/// loops). Same IEEE operations in the same order either way (no FMA contraction, no reassociated
/// sums): the results do not depend on the path.
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// [`pe_task`] compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2 ([`has_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pe_task_avx2(x: &[f32], t: &FusedTarget, bi: usize, ws: f32, wl: f32, dst: &mut [f32], sc: &mut Scratch) {
    pe_task(x, t, bi, ws, wl, dst, sc)
}

/// [`grad_task`] compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2 ([`has_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn grad_task_avx2(x: &[f32], t: &FusedTarget, p: usize, g: &GradPlane, dst: &mut [f32], sc: &mut Scratch) {
    grad_task(x, t, p, g, dst, sc)
}

/// Source index of padded row/column `r` (0..n+2) under reflection padding by 1 (n ≥ 2).
#[inline(always)]
fn reflect(r: usize, n: usize) -> usize {
    if r == 0 {
        1
    } else if r == n + 1 {
        n - 2
    } else {
        r - 1
    }
}

/// `plane` (h×w) reflection-padded by 1 into `out` ((h+2)×(w+2)).
#[inline(always)]
fn pad_reflect(plane: &[f32], h: usize, w: usize, out: &mut [f32]) {
    let pw = w + 2;
    for r in 0..h + 2 {
        let src = &plane[reflect(r, h) * w..][..w];
        let dst = &mut out[r * pw..][..pw];
        dst[1..=w].copy_from_slice(src);
        dst[0] = src[1];
        dst[w + 1] = src[w - 2];
    }
}

/// 3×3 sums (not means) of a padded ((h+2)×(w+2)) plane: `out[i, j] = Σ p[i+di, j+dj]`, h×w.
/// `rows` is scratch of (h+2)×w.
#[inline(always)]
fn box3_sum(p: &[f32], h: usize, w: usize, rows: &mut [f32], out: &mut [f32]) {
    let pw = w + 2;
    for r in 0..h + 2 {
        let s = &p[r * pw..][..pw];
        let d = &mut rows[r * w..][..w];
        for j in 0..w {
            d[j] = s[j] + s[j + 1] + s[j + 2];
        }
    }
    for i in 0..h {
        let (a, b, c) = (&rows[i * w..][..w], &rows[(i + 1) * w..][..w], &rows[(i + 2) * w..][..w]);
        let d = &mut out[i * w..][..w];
        for j in 0..w {
            d[j] = a[j] + b[j] + c[j];
        }
    }
}

/// The transpose of [`box3_sum`]: `out[r, s] = Σ g[i, j]` over the h×w pixels whose 3×3 window
/// covers padded position (r, s), `out` (h+2)×(w+2). `cols` is scratch of (h+2)×w.
#[inline(always)]
fn box3_sum_t(g: &[f32], h: usize, w: usize, cols: &mut [f32], out: &mut [f32]) {
    let pw = w + 2;
    for r in 0..h + 2 {
        let d = &mut cols[r * w..][..w];
        d.fill(0.0);
        for i in r.saturating_sub(2)..=r.min(h - 1) {
            let s = &g[i * w..][..w];
            for j in 0..w {
                d[j] += s[j];
            }
        }
    }
    // Horizontal: out[r, q] = z[q] + z[q+1] + z[q+2] over the row zero-extended by 2 each side.
    let mut z = vec![0f32; w + 4];
    for r in 0..h + 2 {
        z[2..w + 2].copy_from_slice(&cols[r * w..][..w]);
        let d = &mut out[r * pw..][..pw];
        for (q, v) in d.iter_mut().enumerate() {
            *v = z[q] + z[q + 1] + z[q + 2];
        }
    }
}

/// What one photometric comparison needs of the target frame, per image plane: the padded target,
/// its 3×3 mean `μ_y` and variance `σ_y²` (computed once per step, shared by every comparison).
pub struct FusedTarget {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    y: Vec<f32>,
    yp: Vec<f32>,
    mu: Vec<f32>,
    sigma: Vec<f32>,
}

impl FusedTarget {
    /// `None` unless `target` is a B×C×H×W CPU float32 tensor without gradient, H, W ≥ 2.
    pub fn new(target: &Tensor) -> Option<Self> {
        let s = target.size();
        if s.len() != 4
            || target.device() != Device::Cpu
            || target.kind() != Kind::Float
            || target.requires_grad()
            || s[2] < 2
            || s[3] < 2
            || s.iter().any(|&d| d < 1)
        {
            return None;
        }
        let (b, c, h, w) = (s[0] as usize, s[1] as usize, s[2] as usize, s[3] as usize);
        let y = flat(target);
        let (hw, phw) = (h * w, (h + 2) * (w + 2));
        let mut yp = vec![0f32; b * c * phw];
        let mut mu = vec![0f32; b * c * hw];
        let mut sigma = vec![0f32; b * c * hw];
        let mut sq = vec![0f32; phw];
        let mut rows = vec![0f32; (h + 2) * w];
        let mut m2 = vec![0f32; hw];
        for p in 0..b * c {
            let ypp = &mut yp[p * phw..][..phw];
            pad_reflect(&y[p * hw..][..hw], h, w, ypp);
            for (q, v) in sq.iter_mut().zip(ypp.iter()) {
                *q = v * v;
            }
            let m = &mut mu[p * hw..][..hw];
            box3_sum(ypp, h, w, &mut rows, m);
            box3_sum(&sq, h, w, &mut rows, &mut m2);
            let sg = &mut sigma[p * hw..][..hw];
            for i in 0..hw {
                m[i] /= 9.0;
                sg[i] = m2[i] / 9.0 - m[i] * m[i];
            }
        }
        Some(FusedTarget { b, c, h, w, y, yp, mu, sigma })
    }

    fn shape(&self) -> Vec<i64> {
        vec![self.b as i64, self.c as i64, self.h as i64, self.w as i64]
    }
}

/// The values of a CPU float32 tensor (a copy, in contiguous order).
fn flat(t: &Tensor) -> Vec<f32> {
    View::new(t).as_slice().to_vec()
}

/// A contiguous CPU float32 tensor (the input itself when it already is one) and its memory.
struct View {
    t: Tensor,
    ptr: *const f32,
    len: usize,
}
// SAFETY: read-only views of tensors that outlive the fused call.
unsafe impl Sync for View {}

impl View {
    fn new(t: &Tensor) -> Self {
        let t = t.detach().contiguous();
        let (ptr, len) = (t.data_ptr() as *const f32, t.numel());
        View { t, ptr, len }
    }
    fn as_slice(&self) -> &[f32] {
        // SAFETY: `t` is contiguous float32 with `len` elements and lives as long as `self`.
        let _ = &self.t;
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }
}

/// Per-pixel SSIM pieces of one channel from the 3×3 moments of x (`m1 = μ_x`, `m2 = mean x²`,
/// `m3 = mean x·y`) and the target's `μ_y`, `σ_y²`: returns (clamped SSIM loss, whether the clamp
/// passes gradient, ∂S/∂m1, ∂S/∂m2, ∂S/∂m3).
#[inline(always)]
fn ssim_pixel(m1: f32, m2: f32, m3: f32, my: f32, syy: f32) -> (f32, bool, f32, f32, f32) {
    let (c1, c2) = (SSIM_C1 as f32, SSIM_C2 as f32);
    let sxx = m2 - m1 * m1;
    let sxy = m3 - m1 * my;
    let a = 2.0 * m1 * my + c1;
    let bn = 2.0 * sxy + c2;
    let dd = m1 * m1 + my * my + c1;
    let e = sxx + syy + c2;
    let inv_d = 1.0 / (dd * e);
    let s = a * bn * inv_d;
    let l = (1.0 - s) / 2.0;
    let pass = (0.0..=1.0).contains(&l);
    let ds_dm1 = (2.0 * my * (bn - a) - s * 2.0 * m1 * (e - dd)) * inv_d;
    let ds_dm2 = -s * dd * inv_d; // −S/E
    let ds_dm3 = 2.0 * a * inv_d;
    (l.clamp(0.0, 1.0), pass, ds_dm1, ds_dm2, ds_dm3)
}

/// Scratch buffers of one plane, kept between calls (the step makes ~10 calls of the same size).
struct Scratch {
    h: usize,
    w: usize,
    xp: Vec<f32>,
    prod: Vec<f32>,
    rows: Vec<f32>,
    m: [Vec<f32>; 3],
    big: [Vec<f32>; 3],
}

static SCRATCH: Mutex<Vec<Scratch>> = Mutex::new(Vec::new());

impl Scratch {
    fn take(h: usize, w: usize) -> Self {
        let mut pool = SCRATCH.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(i) = pool.iter().position(|s| s.h == h && s.w == w) {
            return pool.swap_remove(i);
        }
        drop(pool);
        let (hw, phw) = (h * w, (h + 2) * (w + 2));
        Scratch {
            h,
            w,
            xp: vec![0.0; phw],
            prod: vec![0.0; phw],
            rows: vec![0.0; (h + 2) * w],
            m: [vec![0.0; hw], vec![0.0; hw], vec![0.0; hw]],
            big: [vec![0.0; phw], vec![0.0; phw], vec![0.0; phw]],
        }
    }

    fn give_back(self) {
        let mut pool = SCRATCH.lock().unwrap_or_else(|e| e.into_inner());
        // A few per size are enough (one per worker thread); sizes change rarely.
        pool.retain(|s| s.h == self.h && s.w == self.w);
        if pool.len() < 16 {
            pool.push(self);
        }
    }
}

/// 3×3 means of x, x², x·y of plane `p` of `x` against the target, into `sc.m` (and `sc.xp`).
#[inline(always)]
fn plane_moments(x: &[f32], t: &FusedTarget, p: usize, sc: &mut Scratch) {
    let (h, w) = (t.h, t.w);
    let (hw, phw) = (h * w, (h + 2) * (w + 2));
    pad_reflect(&x[p * hw..][..hw], h, w, &mut sc.xp);
    let yp = &t.yp[p * phw..][..phw];
    let [m1, m2, m3] = &mut sc.m;
    box3_sum(&sc.xp, h, w, &mut sc.rows, m1);
    for (q, v) in sc.prod.iter_mut().zip(&sc.xp) {
        *q = v * v;
    }
    box3_sum(&sc.prod, h, w, &mut sc.rows, m2);
    for ((q, v), y) in sc.prod.iter_mut().zip(&sc.xp).zip(yp) {
        *q = v * y;
    }
    box3_sum(&sc.prod, h, w, &mut sc.rows, m3);
    for m in [m1, m2, m3] {
        for v in m.iter_mut() {
            *v /= 9.0;
        }
    }
}

/// Runs `f(task, scratch)` for tasks 0..n on up to `tch::get_num_threads()` threads, each with
/// its own scratch.
fn for_tasks<F: Fn(usize, &mut Scratch) + Sync>(n: usize, h: usize, w: usize, f: F) {
    let next = AtomicUsize::new(0);
    let work = || {
        let mut sc = Scratch::take(h, w);
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                break;
            }
            f(i, &mut sc);
        }
        sc.give_back();
    };
    let threads = (tch::get_num_threads().max(1) as usize).min(n).max(1);
    if threads == 1 {
        work();
    } else {
        std::thread::scope(|s| {
            for _ in 1..threads {
                s.spawn(work);
            }
            work();
        });
    }
}

/// Disjoint mutable planes of one float32 buffer (a tensor's or a Vec's), handed to worker threads.
struct Planes {
    ptr: *mut f32,
    len: usize,
}
// SAFETY: each task writes only its own plane (`plane` hands out disjoint ranges by index).
unsafe impl Sync for Planes {}
impl Planes {
    /// # Safety
    /// `ptr` must address `len` writable floats that outlive every use of the planes.
    unsafe fn new(ptr: *mut f32, len: usize) -> Self {
        Planes { ptr, len }
    }
    /// # Safety
    /// Every index may be taken by one task only.
    #[allow(clippy::mut_from_ref)]
    unsafe fn plane(&self, i: usize, size: usize) -> &mut [f32] {
        assert!((i + 1) * size <= self.len);
        std::slice::from_raw_parts_mut(self.ptr.add(i * size), size)
    }
}

/// Per-pixel photometric error maps `pe(x_j, y)` of each x_j (flat B×C×H×W), one flat B×H×W
/// buffer per source: `pe = Σ_c (w/C)·ssim_loss_c + ((1−w)/C)·|x_c − y_c|`.
fn error_maps(xs: &[&[f32]], t: &FusedTarget, ssim_weight: f32) -> Vec<f32> {
    let (b, c, h, w) = (t.b, t.c, t.h, t.w);
    let hw = h * w;
    let mut pe = vec![0f32; xs.len() * b * hw];
    // SAFETY: `pe` outlives the tasks; task (j, bi) writes plane j·b + bi only.
    let out = unsafe { Planes::new(pe.as_mut_ptr(), pe.len()) };
    let (ws, wl) = (ssim_weight / c as f32, (1.0 - ssim_weight) / c as f32);
    let avx2 = has_avx2();
    for_tasks(xs.len() * b, h, w, |task, sc| {
        let (j, bi) = (task / b, task % b);
        let dst = unsafe { out.plane(task, hw) };
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: AVX2 checked by has_avx2.
            unsafe { pe_task_avx2(xs[j], t, bi, ws, wl, dst, sc) };
            return;
        }
        pe_task(xs[j], t, bi, ws, wl, dst, sc);
    });
    pe
}

/// Adds `pe` of image `bi` of `x` (all its channels) to `dst` (h×w).
#[inline(always)]
fn pe_task(x: &[f32], t: &FusedTarget, bi: usize, ws: f32, wl: f32, dst: &mut [f32], sc: &mut Scratch) {
    let hw = t.h * t.w;
    for ci in 0..t.c {
        let p = bi * t.c + ci;
        plane_moments(x, t, p, sc);
        let (xc, y) = (&x[p * hw..][..hw], &t.y[p * hw..][..hw]);
        let (mu, sg) = (&t.mu[p * hw..][..hw], &t.sigma[p * hw..][..hw]);
        let [m1, m2, m3] = &sc.m;
        for i in 0..hw {
            let (l, ..) = ssim_pixel(m1[i], m2[i], m3[i], mu[i], sg[i]);
            dst[i] += ws * l + wl * (xc[i] - y[i]).abs();
        }
    }
}

fn check_image(x: &Tensor, t: &FusedTarget) -> bool {
    x.device() == Device::Cpu && x.kind() == Kind::Float && x.size() == t.shape()
}

/// No-gradient photometric error `pe(x, y)` (B×1×H×W) of [`crate::losses::photometric_error_to`],
/// e.g. for the identity (unwarped) errors of auto-masking. `None`: unsupported input, or `x`
/// needs a gradient.
pub fn photometric_error_fused(x: &Tensor, target: &FusedTarget, ssim_weight: f64) -> Option<Tensor> {
    if !check_image(x, target) || x.requires_grad() {
        return None;
    }
    let v = View::new(x);
    let pe = error_maps(&[v.as_slice()], target, ssim_weight as f32);
    Some(Tensor::from_slice(&pe).view([target.b as i64, 1, target.h as i64, target.w as i64]))
}

/// What the gradient of one plane needs besides the images: which pixels this source won
/// (`sel == code`), their weights, and the SSIM / L1 weights per channel.
struct GradPlane<'a> {
    sel: &'a [u8],
    code: u8,
    weight: Option<&'a [f32]>,
    uniform: f32,
    ws: f32,
    wl: f32,
}

/// `∂L/∂x` of plane `p` of `x` into `dst` (h×w).
#[inline(always)]
fn grad_task(x: &[f32], t: &FusedTarget, p: usize, g: &GradPlane, dst: &mut [f32], sc: &mut Scratch) {
    let (h, w) = (t.h, t.w);
    let (hw, phw) = (h * w, (h + 2) * (w + 2));
    plane_moments(x, t, p, sc);
    let (xc, y) = (&x[p * hw..][..hw], &t.y[p * hw..][..hw]);
    let (mu, sg) = (&t.mu[p * hw..][..hw], &t.sigma[p * hw..][..hw]);
    // Upstream weight of every pixel, then the SSIM chain rule to the three moment maps
    // (reusing sc.m in place: g_k replaces m_k once read).
    // Branch-free (masks as 0/1 factors) so that the loops vectorise. The upstream weights go to
    // sc.prod first (free until the transposed box below).
    let one = |b: bool| b as u32 as f32;
    let u = &mut sc.prod[..hw];
    let sel = &g.sel[..hw];
    match g.weight {
        Some(wt) => {
            for ((u, &s), &w) in u.iter_mut().zip(sel).zip(&wt[..hw]) {
                *u = one(s == g.code) * w;
            }
        }
        None => {
            for (u, &s) in u.iter_mut().zip(sel) {
                *u = one(s == g.code) * g.uniform;
            }
        }
    }
    let [m1, m2, m3] = &mut sc.m;
    let (m1, m2, m3, dst) = (&mut m1[..hw], &mut m2[..hw], &mut m3[..hw], &mut dst[..hw]);
    for i in 0..hw {
        let (_, pass, d1, d2, d3) = ssim_pixel(m1[i], m2[i], m3[i], mu[i], sg[i]);
        let us = -0.5 * g.ws * u[i] * one(pass);
        m1[i] = us * d1;
        m2[i] = us * d2;
        m3[i] = us * d3;
        // L1: ∂|x − y|/∂x = sign(x − y), 0 at 0.
        let dlt = xc[i] - y[i];
        dst[i] = g.wl * u[i] * (one(dlt > 0.0) - one(dlt < 0.0));
    }
    // Transposed 3×3 mean of each moment's gradient onto the padded plane:
    // ∂/∂xp = (G1 + 2·xp·G2 + yp·G3)/9.
    for k in 0..3 {
        box3_sum_t(&sc.m[k], h, w, &mut sc.rows, &mut sc.big[k]);
    }
    let yp = &t.yp[p * phw..][..phw];
    let [g1, g2, g3] = &sc.big;
    for q in 0..phw {
        sc.prod[q] = (g1[q] + 2.0 * sc.xp[q] * g2[q] + yp[q] * g3[q]) / 9.0;
    }
    // Fold the padding back: padded row/column r came from row/column reflect(r).
    let pw = w + 2;
    for r in 0..h + 2 {
        let i = reflect(r, h);
        let src = &sc.prod[r * pw..][..pw];
        let d = &mut dst[i * w..][..w];
        for jj in 0..w {
            d[jj] += src[jj + 1];
        }
        d[1] += src[0];
        d[w - 2] += src[w + 1];
    }
}

/// The photometric loss of one scale and how it was reached.
pub struct FusedMinReprojection {
    /// `Σ_p w_p · min(identity_k + ε, …, pe(x_j, y), …)`: with gradients to every `x_j`.
    pub loss: Tensor,
    /// Fraction of pixels (unweighted) where an identity term was the minimum: auto-masked.
    pub identity_fraction: f64,
}

/// `L = Σ_p w_p · min_k(identity_k(p) + 1e-5·noise_k(p), pe(x_j, y)(p))` (identity terms first,
/// ties to the first, as `min_dim`), `w_p = 1/(B·H·W)` (the mean) or `pixel_weight` (B×1×H×W, no
/// gradient). `warped`: the x_j, B×C×H×W; `identity`: B×1×H×W maps without gradient (empty = no
/// auto-masking); `noise`: B×n_identity×H×W standard normals or `None`.
/// `None`: some input unsupported (the caller uses the libtorch ops).
pub fn min_reprojection_loss_fused(
    warped: &[Tensor],
    target: &FusedTarget,
    ssim_weight: f64,
    identity: &[Tensor],
    noise: Option<&Tensor>,
    pixel_weight: Option<&Tensor>,
) -> Option<FusedMinReprojection> {
    let (b, c, h, w) = (target.b, target.c, target.h, target.w);
    let hw = h * w;
    let n_px = b * hw;
    if warped.is_empty() || warped.len() + identity.len() > 255 || !warped.iter().all(|x| check_image(x, target)) {
        return None;
    }
    let map_ok = |t: &Tensor, ch: i64| {
        t.device() == Device::Cpu
            && t.kind() == Kind::Float
            && !t.requires_grad()
            && t.size() == [b as i64, ch, h as i64, w as i64]
    };
    if !identity.iter().all(|t| map_ok(t, 1)) {
        return None;
    }
    if let Some(nz) = noise {
        if identity.is_empty() || !map_ok(nz, identity.len() as i64) {
            return None;
        }
    }
    if let Some(pw) = pixel_weight {
        if !map_ok(pw, 1) {
            return None;
        }
    }
    let xv: Vec<View> = warped.iter().map(View::new).collect();
    let xs: Vec<&[f32]> = xv.iter().map(|v| v.as_slice()).collect();
    let idv: Vec<View> = identity.iter().map(View::new).collect();
    let ids: Vec<&[f32]> = idv.iter().map(|v| v.as_slice()).collect();
    let noise = noise.map(View::new);
    let weight = pixel_weight.map(View::new);
    let (noise, weight) = (noise.as_ref().map(|v| v.as_slice()), weight.as_ref().map(|v| v.as_slice()));
    let pe = error_maps(&xs, target, ssim_weight as f32);

    // Per-pixel minimum: identity + noise first, then the reprojections; the first minimum wins,
    // NaN wins (as libtorch's min).
    let n_id = ids.len();
    let std = IDENTITY_NOISE_STD as f32;
    let mut selected = vec![0u8; n_px];
    let mut sum = 0f64;
    let mut n_identity = 0usize;
    let uniform = 1.0 / n_px as f64;
    for bi in 0..b {
        for i in 0..hw {
            let px = bi * hw + i;
            let mut best = f32::INFINITY;
            let mut arg = 0usize;
            let mut first = true;
            let mut consider = |v: f32, k: usize| {
                if first || v < best || v.is_nan() && !best.is_nan() {
                    best = v;
                    arg = k;
                    first = false;
                }
            };
            for (k, id) in ids.iter().enumerate() {
                let nz = noise.map_or(0.0, |n| n[(bi * n_id + k) * hw + i] * std);
                consider(id[px] + nz, k);
            }
            for j in 0..xs.len() {
                consider(pe[j * n_px + px], n_id + j);
            }
            selected[px] = arg as u8;
            n_identity += (arg < n_id) as usize;
            sum += weight.map_or(uniform, |wt| wt[px] as f64) * best as f64;
        }
    }
    let mut loss = Tensor::from_slice(&[sum as f32]).view([0i64; 0]);

    // ∂L/∂x_j by hand, for the sources that need it, written straight into gradient tensors.
    let needs: Vec<usize> = (0..warped.len()).filter(|&j| warped[j].requires_grad()).collect();
    if !needs.is_empty() {
        let n_planes = b * c;
        let shape = [b as i64, c as i64, h as i64, w as i64];
        let grads: Vec<Tensor> = needs.iter().map(|_| Tensor::empty(shape, (Kind::Float, Device::Cpu))).collect();
        // SAFETY: fresh contiguous float32 tensors, alive until the end of this function.
        let outs: Vec<Planes> =
            grads.iter().map(|g| unsafe { Planes::new(g.data_ptr() as *mut f32, n_planes * hw) }).collect();
        let (ws, wl) = (ssim_weight as f32 / c as f32, (1.0 - ssim_weight as f32) / c as f32);
        let avx2 = has_avx2();
        for_tasks(needs.len() * n_planes, h, w, |task, sc| {
            let (jn, p) = (task / n_planes, task % n_planes);
            let j = needs[jn];
            let bi = p / c;
            let g = GradPlane {
                sel: &selected[bi * hw..][..hw],
                code: (n_id + j) as u8,
                weight: weight.map(|wt| &wt[bi * hw..][..hw]),
                uniform: uniform as f32,
                ws,
                wl,
            };
            let dst = unsafe { outs[jn].plane(p, hw) };
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: AVX2 checked by has_avx2.
                unsafe { grad_task_avx2(xs[j], target, p, &g, dst, sc) };
                return;
            }
            grad_task(xs[j], target, p, &g, dst, sc);
        });
        drop(outs);
        for (g, &j) in grads.iter().zip(&needs) {
            let inner = (&warped[j] * g).sum(Kind::Float);
            // Not `+=`: that would be libtorch's in-place add_ on the value tensor.
            #[allow(clippy::assign_op_pattern)]
            {
                loss = loss + (&inner - inner.detach());
            }
        }
    }
    Some(FusedMinReprojection { loss, identity_fraction: n_identity as f64 / n_px as f64 })
}
