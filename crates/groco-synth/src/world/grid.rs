//! A 2-D uniform grid over world x–y holding the static objects (compact per-cell index lists and
//! per-cell top heights), traversed by a 2-D DDA along the ray's ground projection.

use super::texture::ffloor;
use super::texture::{pmax, pmin};

/// What the grid needs of an object: its x–y bounding box, its top, and optionally the convex
/// quadrilateral of its footprint (cells of the box it does not touch are left out).
#[derive(Clone, Copy, Debug)]
pub struct Footprint {
    pub x0: f64,
    pub x1: f64,
    pub y0: f64,
    pub y1: f64,
    pub ztop: f64,
    pub poly: Option<[(f64, f64); 4]>,
}

impl Footprint {
    /// Whether the square cell `[cx0, cx0 + c] × [cy0, cy0 + c]` may touch the footprint
    /// (separating-axis test against the quadrilateral's edge normals; the box axes are implied
    /// by the caller's cell range).
    fn touches(&self, cx0: f64, cy0: f64, c: f64) -> bool {
        let Some(q) = &self.poly else { return true };
        for e in 0..2 {
            let (ax, ay) = (q[e + 1].0 - q[e].0, q[e + 1].1 - q[e].1);
            let (nx, ny) = (-ay, ax);
            let proj = |x: f64, y: f64| x * nx + y * ny;
            let (mut a0, mut a1) = (f64::INFINITY, f64::NEG_INFINITY);
            for p in q {
                let v = proj(p.0, p.1);
                a0 = pmin(a0, v);
                a1 = pmax(a1, v);
            }
            let (mut b0, mut b1) = (f64::INFINITY, f64::NEG_INFINITY);
            for (x, y) in [(cx0, cy0), (cx0 + c, cy0), (cx0, cy0 + c), (cx0 + c, cy0 + c)] {
                let v = proj(x, y);
                b0 = pmin(b0, v);
                b1 = pmax(b1, v);
            }
            let eps = 1e-9 * pmax((a1 - a0).abs(), 1.0);
            if b1 < a0 - eps || b0 > a1 + eps {
                return false;
            }
        }
        true
    }
}

/// Uniform grid of object indices.
#[derive(Clone, Debug)]
pub struct Grid {
    x0: f64,
    y0: f64,
    cell: f64,
    inv: f64,
    nx: usize,
    ny: usize,
    /// `items[start[c]..start[c + 1]]` are the objects overlapping cell `c = iy·nx + ix`.
    start: Vec<u32>,
    items: Vec<u32>,
    /// Highest object top in each cell (m).
    zmax: Vec<f32>,
    /// Chebyshev distance (cells) to the nearest non-empty cell, capped: a ray may jump
    /// `skip − 1` cells in every direction without missing anything.
    skip: Vec<u8>,
    /// Highest object top overall.
    pub zmax_all: f64,
}

impl Grid {
    /// The grid of `objects` (index i = `objects[i]`) with square cells of `cell` metres.
    pub fn build(objects: &[Footprint], cell: f64) -> Self {
        let boxes: Vec<(f64, f64, f64, f64, f64)> = objects.iter().map(|f| (f.x0, f.x1, f.y0, f.y1, f.ztop)).collect();
        if boxes.is_empty() {
            return Self {
                x0: 0.0,
                y0: 0.0,
                cell,
                inv: 1.0 / cell,
                nx: 0,
                ny: 0,
                start: vec![0],
                items: Vec::new(),
                zmax: Vec::new(),
                skip: Vec::new(),
                zmax_all: 0.0,
            };
        }
        let (mut bx0, mut bx1, mut by0, mut by1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        let mut zmax_all: f64 = 0.0;
        for b in &boxes {
            bx0 = pmin(bx0, b.0);
            bx1 = pmax(bx1, b.1);
            by0 = pmin(by0, b.2);
            by1 = pmax(by1, b.3);
            zmax_all = pmax(zmax_all, b.4);
        }
        let x0 = (bx0 / cell).floor() * cell - cell;
        let y0 = (by0 / cell).floor() * cell - cell;
        let nx = ((bx1 - x0) / cell).ceil() as usize + 1;
        let ny = ((by1 - y0) / cell).ceil() as usize + 1;
        let inv = 1.0 / cell;
        let range = |lo: f64, hi: f64, o: f64, n: usize| {
            let a = pmin(pmax(((lo - o) * inv).floor(), 0.0) as usize, n - 1);
            let b = pmin(pmax(((hi - o) * inv).floor(), 0.0) as usize, n - 1);
            a..=b
        };
        let mut counts = vec![0u32; nx * ny];
        for (b, f) in boxes.iter().zip(objects) {
            for iy in range(b.2, b.3, y0, ny) {
                for ix in range(b.0, b.1, x0, nx) {
                    if f.touches(x0 + ix as f64 * cell, y0 + iy as f64 * cell, cell) {
                        counts[iy * nx + ix] += 1;
                    }
                }
            }
        }
        let mut start = Vec::with_capacity(nx * ny + 1);
        let mut acc = 0u32;
        start.push(0);
        for c in &counts {
            acc += c;
            start.push(acc);
        }
        let mut fill = start[..nx * ny].to_vec();
        let mut items = vec![0u32; acc as usize];
        let mut zmax = vec![f32::NEG_INFINITY; nx * ny];
        for (i, (b, f)) in boxes.iter().zip(objects).enumerate() {
            for iy in range(b.2, b.3, y0, ny) {
                for ix in range(b.0, b.1, x0, nx) {
                    if !f.touches(x0 + ix as f64 * cell, y0 + iy as f64 * cell, cell) {
                        continue;
                    }
                    let c = iy * nx + ix;
                    items[fill[c] as usize] = i as u32;
                    fill[c] += 1;
                    zmax[c] = pmax(zmax[c], b.4 as f32 + 1e-3);
                }
            }
        }
        // Chessboard distance transform (two passes), capped at 255.
        let mut dist = vec![255u8; nx * ny];
        for (c, d) in dist.iter_mut().enumerate() {
            if start[c] != start[c + 1] {
                *d = 0;
            }
        }
        for iy in 0..ny {
            for ix in 0..nx {
                let c = iy * nx + ix;
                let mut m = dist[c];
                for (dx, dy) in [(-1i64, 0i64), (-1, -1), (0, -1), (1, -1)] {
                    let (x, y) = (ix as i64 + dx, iy as i64 + dy);
                    if x >= 0 && y >= 0 && (x as usize) < nx {
                        m = pmin(m, dist[y as usize * nx + x as usize].saturating_add(1));
                    }
                }
                dist[c] = m;
            }
        }
        for iy in (0..ny).rev() {
            for ix in (0..nx).rev() {
                let c = iy * nx + ix;
                let mut m = dist[c];
                for (dx, dy) in [(1i64, 0i64), (1, 1), (0, 1), (-1, 1)] {
                    let (x, y) = (ix as i64 + dx, iy as i64 + dy);
                    if x >= 0 && (x as usize) < nx && (y as usize) < ny {
                        m = pmin(m, dist[y as usize * nx + x as usize].saturating_add(1));
                    }
                }
                dist[c] = m;
            }
        }
        Self { x0, y0, cell, inv, nx, ny, start, items, zmax, skip: dist, zmax_all }
    }

    /// Walks the cells the ray `o + t·d` crosses for `t ∈ [t0, t1)` in order, calling
    /// `visit(objects, t_exit)` for each non-empty cell the ray may touch below its top height;
    /// `visit` returns the nearest hit so far, and the walk stops once that lies before the
    /// current cell's exit.
    #[inline]
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN-safe range checks
    pub fn traverse<F: FnMut(&[u32]) -> f64>(&self, o: &[f64; 3], d: &[f64; 3], t0: f64, t1: f64, mut visit: F) {
        if self.nx == 0 || !(t1 > t0) {
            return;
        }
        let (ox, oy, dx, dy) = (o[0], o[1], d[0], d[1]);
        let (xa, xb) = (self.x0, self.x0 + self.nx as f64 * self.cell);
        let (ya, yb) = (self.y0, self.y0 + self.ny as f64 * self.cell);
        let (mut tn, mut tf) = (t0, t1);
        if dx != 0.0 {
            let (ta, tb) = ((xa - ox) / dx, (xb - ox) / dx);
            tn = pmax(tn, pmin(ta, tb));
            tf = pmin(tf, pmax(ta, tb));
        } else if ox < xa || ox >= xb {
            return;
        }
        if dy != 0.0 {
            let (ta, tb) = ((ya - oy) / dy, (yb - oy) / dy);
            tn = pmax(tn, pmin(ta, tb));
            tf = pmin(tf, pmax(ta, tb));
        } else if oy < ya || oy >= yb {
            return;
        }
        if !(tn < tf) {
            return;
        }
        let (nx, ny) = (self.nx as i64, self.ny as i64);
        let (sx, sy) = (if dx > 0.0 { 1i64 } else { -1 }, if dy > 0.0 { 1i64 } else { -1 });
        let tdx = if dx != 0.0 { self.cell / dx.abs() } else { f64::INFINITY };
        let tdy = if dy != 0.0 { self.cell / dy.abs() } else { f64::INFINITY };
        let mut t = tn;
        'restart: loop {
            let (px, py) = (ox + t * dx, oy + t * dy);
            let mut ix = (ffloor((px - self.x0) * self.inv) as i64).clamp(0, nx - 1);
            let mut iy = (ffloor((py - self.y0) * self.inv) as i64).clamp(0, ny - 1);
            let boundary = |i: i64, s: i64, o0: f64, org: f64, dd: f64| {
                if dd == 0.0 {
                    f64::INFINITY
                } else {
                    (o0 + (i + (s > 0) as i64) as f64 * self.cell - org) / dd
                }
            };
            let mut tnx = boundary(ix, sx, self.x0, ox, dx);
            let mut tny = boundary(iy, sy, self.y0, oy, dy);
            loop {
                let c = (iy * nx + ix) as usize;
                let skip = self.skip[c];
                if skip >= 3 {
                    // Empty neighbourhood: jump to where the ray leaves the (skip−1)-cell square.
                    let r = (skip - 1) as i64;
                    let tx = boundary(ix + sx * r, sx, self.x0, ox, dx);
                    let ty = boundary(iy + sy * r, sy, self.y0, oy, dy);
                    let tj = pmin(tx, ty);
                    if tj >= tf {
                        return;
                    }
                    if tj > t {
                        t = tj;
                        continue 'restart;
                    }
                }
                let t_exit = pmin(pmin(tnx, tny), tf);
                let (a, b) = (self.start[c] as usize, self.start[c + 1] as usize);
                if a < b {
                    let zlo = pmin(o[2] + d[2] * t, o[2] + d[2] * t_exit);
                    if zlo <= self.zmax[c] as f64 {
                        let best = visit(&self.items[a..b]);
                        if best <= t_exit {
                            return;
                        }
                    }
                }
                if t_exit >= tf {
                    return;
                }
                if tnx < tny {
                    ix += sx;
                    if ix < 0 || ix >= nx {
                        return;
                    }
                    t = tnx;
                    tnx += tdx;
                } else {
                    iy += sy;
                    if iy < 0 || iy >= ny {
                        return;
                    }
                    t = tny;
                    tny += tdy;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: every object whose box the 2-D segment crosses must be visited.
    #[test]
    fn traversal_visits_every_crossed_object() {
        let mut boxes = Vec::new();
        let mut s = 12345u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..60 {
            let (x, y) = (rnd() * 300.0 - 50.0, rnd() * 300.0 - 150.0);
            let (w, h) = (0.2 + rnd() * 8.0, 0.2 + rnd() * 8.0);
            boxes.push((x, x + w, y, y + h, 1.0 + rnd() * 20.0));
        }
        let fps: Vec<Footprint> =
            boxes.iter().map(|b| Footprint { x0: b.0, x1: b.1, y0: b.2, y1: b.3, ztop: b.4, poly: None }).collect();
        let g = Grid::build(&fps, 4.0);
        for k in 0..3000 {
            let o = [rnd() * 400.0 - 100.0, rnd() * 400.0 - 200.0, 1.5];
            let a = rnd() * std::f64::consts::TAU;
            let el = if k % 3 == 0 { 0.0 } else { rnd() * 0.2 - 0.1 };
            let d = [a.cos() * el.cos(), a.sin() * el.cos(), el.sin()];
            let t1 = 50.0 + rnd() * 300.0;
            let mut seen = vec![false; boxes.len()];
            g.traverse(&o, &d, 0.0, t1, |items| {
                for &i in items {
                    seen[i as usize] = true;
                }
                f64::INFINITY
            });
            for (i, b) in boxes.iter().enumerate() {
                // Slab test of the segment against the box in 2-D, with the height limit.
                let (mut tn, mut tf) = (0.0f64, t1);
                for (lo, hi, oo, dd) in [(b.0, b.1, o[0], d[0]), (b.2, b.3, o[1], d[1])] {
                    if dd.abs() < 1e-15 {
                        if oo < lo || oo > hi {
                            tf = -1.0;
                        }
                        continue;
                    }
                    let (ta, tb) = ((lo - oo) / dd, (hi - oo) / dd);
                    tn = tn.max(ta.min(tb));
                    tf = tf.min(ta.max(tb));
                }
                let crosses = tn < tf - 1e-9;
                let zlo = (o[2] + d[2] * tn).min(o[2] + d[2] * tf);
                if crosses && zlo < b.4 - 1e-6 {
                    assert!(seen[i], "ray {k} missed box {i}");
                }
            }
        }
    }
}
