//! Inference fast path of the ground-attention head's sum ([`crate::ground_attention`]):
//! `base + Σ_k up(x_k)`, the coarse maps upsampled bilinearly (align_corners = true) to the full
//! resolution, in one pass over the full-resolution map instead of an upsample and an add per level,
//! each of which reads and writes a full-resolution map (timings: docs/speed.md, "groco-nn kernels").
//!
//! Only for channels-last CPU float32 tensors that need no gradient (what `Model::predict` runs);
//! anything else is left to libtorch's ops, which define the values: a test checks the two agree.

use tch::{Device, Kind, Tensor};

/// Source taps of a bilinear resize with align_corners = true along one axis, libtorch's rule
/// (`area_pixel_compute_scale` / `guard_index_and_lambda`): per output index `(i0, i1, λ0, λ1)`.
fn taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32, f32)> {
    let scale = if n_out > 1 { (n_in as f32 - 1.0) / (n_out as f32 - 1.0) } else { 0.0 };
    (0..n_out)
        .map(|o| {
            let real = scale * o as f32;
            let i0 = (real.floor() as usize).min(n_in - 1);
            let l1 = (real - i0 as f32).clamp(0.0, 1.0);
            let i1 = if i0 + 1 < n_in { i0 + 1 } else { i0 };
            (i0, i1, 1.0 - l1, l1)
        })
        .collect()
}

/// N, C, H, W of a 4-D tensor stored channels-last without gaps (strides H·W·C, 1, W·C, C, where
/// the dimension's size is not 1).
fn channels_last_dims(t: &Tensor) -> Option<[usize; 4]> {
    let s = t.size();
    if s.len() != 4 || s.iter().any(|&d| d <= 0) || t.device() != Device::Cpu || t.kind() != Kind::Float {
        return None;
    }
    let (c, h, w) = (s[1], s[2], s[3]);
    // Strides of size-1 dimensions address nothing (libtorch leaves them arbitrary).
    let want = [h * w * c, 1, w * c, c];
    let ok = t.stride().iter().zip(&want).zip(&s).all(|((&got, &want), &size)| size == 1 || got == want);
    ok.then(|| [s[0] as usize, c as usize, h as usize, w as usize])
}

/// One coarse map: its data and the taps of its rows and columns onto the full resolution.
struct Level<'a> {
    data: &'a [f32],
    h: usize,
    w: usize,
    rows: Vec<(usize, usize, f32, f32)>,
    cols: Vec<(usize, usize, f32, f32)>,
}

/// Adds to output row `y` of image `b` (`row`: W·C floats, channels innermost) the upsampled `level`.
fn add_row(row: &mut [f32], level: &Level, b: usize, y: usize, c: usize) {
    let (y0, y1, ly0, ly1) = level.rows[y];
    let stride = level.w * c;
    let r0 = &level.data[(b * level.h + y0) * stride..][..stride];
    let r1 = &level.data[(b * level.h + y1) * stride..][..stride];
    for (out, &(x0, x1, lx0, lx1)) in row.chunks_exact_mut(c).zip(&level.cols) {
        let (a0, a1) = (&r0[x0 * c..][..c], &r0[x1 * c..][..c]);
        let (b0, b1) = (&r1[x0 * c..][..c], &r1[x1 * c..][..c]);
        for k in 0..c {
            out[k] += ly0 * (lx0 * a0[k] + lx1 * a1[k]) + ly1 * (lx0 * b0[k] + lx1 * b1[k]);
        }
    }
}

/// `base += Σ_k upsample_bilinear2d(xs[k], base's H×W, align_corners = true)`, the levels added in
/// the order of `xs`, on up to `tch::get_num_threads()` threads. Returns false, leaving `base`
/// untouched, unless every tensor is a gap-free channels-last CPU float32 tensor that needs no
/// gradient, with the same batch size and channel count as `base` (callers then use libtorch's ops).
pub fn add_upsampled_bilinear_(base: &mut Tensor, xs: &[Tensor]) -> bool {
    if base.requires_grad() || xs.iter().any(|x| x.requires_grad()) {
        return false;
    }
    let Some([n, c, h, w]) = channels_last_dims(base) else { return false };
    let mut dims = Vec::with_capacity(xs.len());
    let base_range = {
        let p = base.data_ptr() as usize;
        p..p + n * c * h * w * 4
    };
    for x in xs {
        match channels_last_dims(x) {
            Some([xn, xc, xh, xw]) if xn == n && xc == c => {
                let p = x.data_ptr() as usize;
                if p < base_range.end && base_range.start < p + xn * xc * xh * xw * 4 {
                    return false; // shares memory with `base` (e.g. a shallow clone of it)
                }
                dims.push((xh, xw))
            }
            _ => return false,
        }
    }
    // SAFETY: every tensor was checked to be CPU float32, gap-free channels-last, so the memory at
    // its `data_ptr` holds exactly N·C·H·W floats; no input overlaps `base`, which is written only
    // through `out` while the inputs are read through shared slices; the tensors (borrowed for the
    // whole call) keep their storages alive.
    let levels: Vec<Level> = xs
        .iter()
        .zip(&dims)
        .map(|(x, &(xh, xw))| Level {
            data: unsafe { std::slice::from_raw_parts(x.data_ptr() as *const f32, n * c * xh * xw) },
            h: xh,
            w: xw,
            rows: taps(xh, h),
            cols: taps(xw, w),
        })
        .collect();
    let out: &mut [f32] = unsafe { std::slice::from_raw_parts_mut(base.data_ptr() as *mut f32, n * c * h * w) };
    let row_len = w * c;
    let n_rows = n * h;
    let threads = (tch::get_num_threads().max(1) as usize).min(n_rows);
    let per = n_rows.div_ceil(threads);
    std::thread::scope(|s| {
        for (t, chunk) in out.chunks_mut(per * row_len).enumerate() {
            let levels = &levels;
            s.spawn(move || {
                for (i, row) in chunk.chunks_exact_mut(row_len).enumerate() {
                    let r = t * per + i;
                    for level in levels {
                        add_row(row, level, r / h, r % h, c);
                    }
                }
            });
        }
    });
    true
}
