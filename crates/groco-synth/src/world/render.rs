//! The ray caster: [`Drive::render`] (a camera frame's colour, depth and class maps),
//! [`Drive::cast_pixel`] (one of its pixels) and [`Drive::cast`] (any ray, e.g. a LiDAR's).
//!
//! The ground is intersected analytically (`t = −o_z/d_z`, exact in f64) and projected to road
//! coordinates `(s, d)` through a coarse lookup grid of the centre line's osculating circles; curbs
//! are found between the ray's crossing of the curb height and the ground. Objects are
//! yaw-oriented boxes (buildings; cars as body, cabin and wheels), vertical cylinders (poles) and
//! plates (signs). [`Drive::render`] projects every object's bounding box once per frame into
//! 16×16-pixel tiles, each tile's list sorted nearest-first by a lower bound of the distance, so a
//! pixel tests few objects and stops at the first bound beyond its best hit; what every pixel of
//! the frame shares (the camera centre in each candidate's frame, building boxes relative to it) is
//! prepared with the lists, and boxes are tested on the unnormalised pixel ray. [`Drive::cast`]
//! walks a 2-D uniform grid over x–y with a DDA (empty-space skipping, per-cell heights) up to the
//! ground hit. Only the nearest hit is shaded, with footprint-filtered textures (`texture.rs`);
//! with sun shadows on, a surface facing the sun also casts one any-hit ray towards it
//! (`lighting.rs`: one lookup of the objects whose ground shadow covers the point's sun-ray foot).
//! Rows are rendered in parallel with rayon, by an AVX2 build of the row renderer where the CPU
//! has one (bit-identical to the baseline build); every pixel is a pure function of the drive,
//! frame, pose and intrinsics.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use super::geom::{self, Frame2, Ray};
use super::objects::{self, Object, RawHit};
use super::road::{self, curb_hit};
use super::texture::{detail, exp_neg, mix, pmax, pmin, scale, smoothstep, Rgb};
use super::vehicles::VehicleModel;
use super::{DepthMap, Drive, Hit, Intrinsics, PixelHit, RenderedFrame, SurfaceClass};

/// Per-frame state used while tracing.
#[derive(Clone, Copy)]
struct FrameCtx<'a> {
    movers: &'a [Frame2],
    illum: f32,
}

/// A shaded surface point along a ray.
struct Px {
    t: f64,
    normal: [f64; 3],
    class: SurfaceClass,
    rgb: Rgb,
}

/// One image row of [`Drive::render`]'s outputs: colour, depth, class.
type RowOut<'a> = (&'a mut [u8], &'a mut [f32], &'a mut [u8]);

/// Whether the CPU runs [`Drive::render_row_wide`] (AVX2, BMI1/2, LZCNT, POPCNT; x86-64 only).
fn has_wide_isa() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("bmi1")
            && std::is_x86_feature_detected!("bmi2")
            && std::is_x86_feature_detected!("lzcnt")
            && std::is_x86_feature_detected!("popcnt")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `[0, 1]` → `0..=255`, rounded (NaN → 0).
#[inline(always)]
fn to_u8(c: f32) -> u8 {
    let x = pmin(pmax(c, 0.0), 1.0) * 255.0 + 0.5;
    // SAFETY: x ∈ [0.5, 255.5] (pmax maps NaN to 0), so the truncation fits in an i32.
    unsafe { x.to_int_unchecked::<i32>() as u8 }
}

/// Where a ray's object candidates come from.
enum Source<'a> {
    /// The static grid (DDA) and all moving cars.
    Grid,
    /// A pixel's candidates (sorted by `zmin`), for pixel `(u, v)`, with the frame's prepared
    /// candidate data (`Cand::pid` indexes it); the ray starts at the camera centre.
    Cands { list: &'a [Cand], prep: &'a [Prep<'a>], u: f32, v: f32, raw: RawDir },
}

/// A camera pixel's ray before normalisation: `w = R·(a, b, 1)` (the unit direction is `w / n`)
/// and `1 / w_z`.
#[derive(Clone, Copy)]
struct RawDir {
    w: [f64; 3],
    n: f64,
    inv_wz: f64,
}

/// What the ray test of a candidate needs besides its local frame.
#[derive(Clone, Copy)]
enum Shape<'a> {
    /// A building's box, as bounds relative to the camera centre in the local frame.
    Box { lo: [f64; 3], hi: [f64; 3] },
    /// A vehicle (parked or moving) in its local frame.
    Car(&'a VehicleModel),
    /// Anything else: tested by [`Object::intersect`] on the world ray.
    Other,
}

/// Per-frame data of a candidate for rays from the camera centre: its yaw frame's rotation and
/// the camera centre in that frame (shared by every pixel, so only directions are rotated).
#[derive(Clone, Copy)]
struct Prep<'a> {
    c: f64,
    s: f64,
    o: [f64; 3],
    shape: Shape<'a>,
}

impl Prep<'_> {
    /// The world ray (from the camera centre) in the local frame, as [`Frame2::local_ray`].
    #[inline(always)]
    fn local_ray(&self, r: &Ray) -> Ray {
        let d = [self.c * r.d[0] + self.s * r.d[1], -self.s * r.d[0] + self.c * r.d[1], r.d[2]];
        Ray { o: self.o, d, inv: [1.0 / d[0], 1.0 / d[1], r.inv[2]] }
    }
}

/// A possibly visible object of a frame: conservative pixel rectangle, a lower bound of the
/// distance of any of its points from the camera, and its id (statics first, then movers).
#[derive(Clone, Copy, Debug)]
struct Cand {
    zmin: f64,
    u0: f32,
    u1: f32,
    v0: f32,
    v1: f32,
    id: u32,
    /// Index of the candidate's [`Prep`] in the frame's table.
    pid: u32,
}

fn cand_order(a: &Cand, b: &Cand) -> std::cmp::Ordering {
    a.zmin.total_cmp(&b.zmin).then(a.id.cmp(&b.id))
}

/// Candidate lists of the image's tiles (CSR).
struct Bins<'a> {
    ntx: usize,
    start: Vec<u32>,
    items: Vec<Cand>,
    prep: Vec<Prep<'a>>,
}

impl Bins<'_> {
    #[inline]
    fn tile(&self, u: usize, v: usize) -> &[Cand] {
        let t = (v / TILE) * self.ntx + u / TILE;
        &self.items[self.start[t] as usize..self.start[t + 1] as usize]
    }
}

/// Tile size of the per-frame candidate bins (pixels).
const TILE: usize = 16;

/// The 12 edges of a box whose corner i has bits (x, y, z).
const BOX_EDGES: [(usize, usize); 12] =
    [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];

/// The state of a ray after the object stage.
struct Partial {
    winner: Option<Winner>,
    t_best: f64,
    ground_t: f64,
    t_top: f64,
    need_ground: bool,
}

/// Which surface won along a ray.
#[derive(Clone, Copy)]
enum Winner {
    Ground { s: f64, d: f64, tx: f64, ty: f64 },
    Curb(road::CurbHit),
    Static(u32, RawHit),
    Mover(usize, RawHit),
}

/// Hits nearer than this along a ray are ignored (m).
const T_MIN: f64 = 1e-6;

impl Drive {
    fn frame_ctx(&self, frame: usize) -> FrameCtx<'_> {
        let f = self.check_frame(frame);
        let n = self.movers.len();
        FrameCtx { movers: &self.mover_frames[f * n..(f + 1) * n], illum: self.light.illum[f] }
    }

    /// Nearest surface along the ray `origin_w + t·dir_w` (dir normalised here) at `frame`, for
    /// `t < max_t`; `footprint` = ray spread (rad) for texture filtering. `None` = sky. Its colour
    /// is lit without sun shadows and fog (what a LiDAR's reflectance should not see).
    pub fn cast(
        &self,
        frame: usize,
        origin_w: &Point3<f64>,
        dir_w: &Vector3<f64>,
        footprint: f64,
        max_t: f64,
    ) -> Option<Hit> {
        let fc = self.frame_ctx(frame);
        let n = dir_w.norm();
        if !(n.is_finite() && n > 0.0) {
            return None;
        }
        let d = dir_w / n;
        self.trace(
            &fc,
            &Ray::world([origin_w.x, origin_w.y, origin_w.z], [d.x, d.y, d.z]),
            footprint,
            max_t,
            Source::Grid,
            false,
        )
    }

    /// The hit and f64 depth of pixel `(u, v)` of the camera `world_from_cam` with intrinsics
    /// `k`, exactly as [`Drive::render`] computes it.
    pub fn cast_pixel(
        &self,
        frame: usize,
        world_from_cam: &Isometry3<f64>,
        k: &Intrinsics,
        u: f64,
        v: f64,
    ) -> Option<PixelHit> {
        let fc = self.frame_ctx(frame);
        let cam = CamSetup::new(world_from_cam, k);
        let total = (self.objects.len() + self.movers.len()) as u32;
        let (uf, vf) = (u as f32, v as f32);
        let mut list: Vec<Cand> = (0..total)
            .filter_map(|id| self.screen_cand(&fc, &cam, id))
            .filter(|c| uf >= c.u0 && uf <= c.u1 && vf >= c.v0 && vf <= c.v1)
            .collect();
        list.sort_unstable_by(cand_order);
        let prep: Vec<Prep> = list.iter().map(|c| self.prepare(&fc, &cam, c.id)).collect();
        for (i, c) in list.iter_mut().enumerate() {
            c.pid = i as u32;
        }
        cam.pixel(self, &fc, u, v, &list, &prep).map(|(hit, depth)| PixelHit { hit, depth })
    }

    /// Renders the pinhole camera `world_from_cam` (x right, y down, z forward) with intrinsics
    /// `k` at `frame`: colour, depth (z in the camera, 0 = sky) and classes. Multi-threaded over
    /// rows; bit-identical for any thread count, and on CPUs with or without AVX2 (the rows are
    /// then rendered by an AVX2 build of the same code, which uses no fused or reassociated
    /// arithmetic).
    pub fn render(&self, frame: usize, world_from_cam: &Isometry3<f64>, k: &Intrinsics) -> RenderedFrame {
        self.render_with(frame, world_from_cam, k, true)
    }

    /// [`Drive::render`]; `allow_wide` = false forces the baseline (SSE2) build of the row renderer.
    fn render_with(
        &self,
        frame: usize,
        world_from_cam: &Isometry3<f64>,
        k: &Intrinsics,
        allow_wide: bool,
    ) -> RenderedFrame {
        let fc = self.frame_ctx(frame);
        let (w, h) = (k.width, k.height);
        let cam = CamSetup::new(world_from_cam, k);
        let bins = self.build_bins(&fc, &cam);
        let mut rgb = vec![0u8; w * h * 3];
        let mut depth = vec![0f32; w * h];
        let mut class = vec![0u8; w * h];
        let wide = allow_wide && has_wide_isa();
        let fx = self.light.effects();
        rgb.par_chunks_mut(w * 3).zip(depth.par_chunks_mut(w)).zip(class.par_chunks_mut(w)).enumerate().for_each(
            |(v, ((rgb_row, depth_row), class_row))| {
                let out = (rgb_row, depth_row, class_row);
                #[cfg(target_arch = "x86_64")]
                if wide {
                    // SAFETY: `has_wide_isa` checked that the CPU has every feature the function enables.
                    return unsafe {
                        if fx {
                            self.render_row_wide::<true>(&fc, &cam, &bins, v, out)
                        } else {
                            self.render_row_wide::<false>(&fc, &cam, &bins, v, out)
                        }
                    };
                }
                if fx {
                    self.render_row::<true>(&fc, &cam, &bins, v, out)
                } else {
                    self.render_row::<false>(&fc, &cam, &bins, v, out)
                }
            },
        );
        RenderedFrame { rgb, depth: DepthMap::from_vec(w, h, depth), class }
    }

    /// [`Drive::render_row`] compiled for AVX2 (+ BMI1/2, LZCNT, POPCNT) for its three-operand
    /// instructions and `vroundsd`. The whole shading code is inlined into it (every hot
    /// function is `#[inline(always)]`): an out-of-line call would run the baseline build and
    /// spill the caller-saved vector registers.
    ///
    /// # Safety
    /// The CPU must support the enabled features (see [`has_wide_isa`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
    unsafe fn render_row_wide<const FX: bool>(
        &self,
        fc: &FrameCtx,
        cam: &CamSetup,
        bins: &Bins,
        v: usize,
        out: RowOut,
    ) {
        self.render_row::<FX>(fc, cam, bins, v, out)
    }

    /// Row `v` of [`Drive::render`] into `out`. `FX`: the drive has shadows or fog; those drives
    /// have their own build of the row loop, so that the plain one stays as lean as without them.
    #[inline(always)]
    fn render_row<const FX: bool>(
        &self,
        fc: &FrameCtx,
        cam: &CamSetup,
        bins: &Bins,
        v: usize,
        (rgb, depth, class): RowOut,
    ) {
        let w = cam.k.width;
        let fc = *fc;
        let row = cam.row(v as u32 as f64);
        let vs = v as u32 as f32;
        for u in 0..w {
            let uf = u as u32 as f64;
            let (ray, inv_n, raw) = cam.ray_in_row(uf, &row);
            let d = ray.d;
            let fp = cam.inv_f * inv_n;
            let src = Source::Cands { list: bins.tile(u, v), prep: &bins.prep, u: u as u32 as f32, v: vs, raw };
            let (c, z, cl) = match self.trace_px::<FX>(&fc, &ray, fp, f64::INFINITY, src) {
                Some(p) => (p.rgb, cam.depth(&d, p.t) as f32, p.class as u8),
                None => (self.sky_colour::<FX>(&d, fp, fc.illum), 0.0, 0),
            };
            rgb[3 * u] = to_u8(c[0]);
            rgb[3 * u + 1] = to_u8(c[1]);
            rgb[3 * u + 2] = to_u8(c[2]);
            depth[u] = z;
            class[u] = cl;
        }
    }

    /// The core ray cast: `d` must be unit. Objects come either from the grid (any ray; all
    /// moving cars are tested) or from a pixel's candidate list (render); `effects`: shade with
    /// the drive's shadows and fog.
    #[allow(clippy::too_many_arguments)]
    fn trace(&self, fc: &FrameCtx, ray: &Ray, footprint: f64, max_t: f64, src: Source, effects: bool) -> Option<Hit> {
        let p = if effects && self.light.effects() {
            self.trace_px::<true>(fc, ray, footprint, max_t, src)
        } else {
            self.trace_px::<false>(fc, ray, footprint, max_t, src)
        }?;
        let (o, d) = (&ray.o, &ray.d);
        let q = [o[0] + p.t * d[0], o[1] + p.t * d[1], o[2] + p.t * d[2]];
        Some(Hit {
            t: p.t,
            point_w: Point3::new(q[0], q[1], q[2]),
            normal_w: Vector3::new(p.normal[0], p.normal[1], p.normal[2]),
            class: p.class,
            rgb: p.rgb,
        })
    }

    /// [`Drive::trace`] without assembling a [`Hit`] (what the renderer needs); `FX`: the drive
    /// has shadows or fog.
    #[inline(always)]
    fn trace_px<const FX: bool>(
        &self,
        fc: &FrameCtx,
        ray: &Ray,
        footprint: f64,
        max_t: f64,
        src: Source,
    ) -> Option<Px> {
        let (winner, ground_t) = self.find(fc, ray, max_t, src);
        Some(self.shade::<FX>(fc, ray, footprint, winner?, ground_t))
    }

    /// The nearest surface along `ray` (unit direction) and the ground distance (∞ if none).
    #[inline(always)]
    fn find(&self, fc: &FrameCtx, ray: &Ray, max_t: f64, src: Source) -> (Option<Winner>, f64) {
        let p = self.find_objects(fc, ray, max_t, src);
        if p.need_ground {
            let (gx, gy) = (ray.o[0] + p.ground_t * ray.d[0], ray.o[1] + p.ground_t * ray.d[1]);
            let proj = self.curve.project(gx, gy, None);
            (self.finish_ground(ray, &p, proj), p.ground_t)
        } else {
            (p.winner, p.ground_t)
        }
    }

    /// The ground / curb stage of [`Drive::find`], given the projection of the ground point to
    /// road coordinates.
    #[inline(always)]
    fn finish_ground(&self, ray: &Ray, p: &Partial, (s, dd, cp): (f64, f64, road::CurvePoint)) -> Option<Winner> {
        let curb = if ray.o[2] > self.layout.curb_h {
            curb_hit(&self.curve, &self.layout, &ray.o, &ray.d, p.t_top, p.ground_t, s, dd, &cp)
        } else {
            None
        };
        match curb {
            Some(c) if c.t < p.t_best => Some(Winner::Curb(c)),
            _ => match &p.winner {
                None => Some(Winner::Ground { s, d: dd, tx: cp.tx, ty: cp.ty }),
                Some(w) => Some(*w),
            },
        }
    }

    /// The object stage of [`Drive::find`]: the nearest object and whether the ground (or a
    /// curb) may still be nearer.
    #[inline(always)]
    fn find_objects(&self, fc: &FrameCtx, ray: &Ray, max_t: f64, src: Source) -> Partial {
        let (o, d) = (&ray.o, &ray.d);
        let ground_t = if d[2] < 0.0 && o[2] > 0.0 { -o[2] * ray.inv[2] } else { f64::INFINITY };
        let ground_t = if ground_t < max_t { ground_t } else { f64::INFINITY };
        let mut t_best = pmin(ground_t, max_t);
        let mut winner: Option<Winner> = None;
        match src {
            Source::Grid => {
                // Static objects: DDA up to the ground hit / past the tallest object.
                let mut t_walk = t_best;
                if d[2] > 0.0 {
                    t_walk = pmin(t_walk, (self.grid.zmax_all - o[2]) / d[2]);
                }
                let objects = &self.objects;
                let mut best_static: Option<(u32, RawHit)> = None;
                let mut tb = t_best;
                // Objects spanning several cells are tested once (a small mailbox of recent tests).
                let mut recent = [u32::MAX; 4];
                let mut slot = 0usize;
                self.grid.traverse(o, d, 0.0, t_walk, |items| {
                    for &i in items {
                        if recent.contains(&i) {
                            continue;
                        }
                        recent[slot & 3] = i;
                        slot += 1;
                        if let Some(h) = objects[i as usize].intersect(ray, T_MIN, tb) {
                            tb = h.t;
                            best_static = Some((i, h));
                        }
                    }
                    tb
                });
                if let Some((i, h)) = best_static {
                    t_best = h.t;
                    winner = Some(Winner::Static(i, h));
                }
                for (i, fr) in fc.movers.iter().enumerate() {
                    let lr = fr.local_ray(ray);
                    if let Some(h) = self.movers[i].model.intersect_local(&lr, T_MIN, t_best) {
                        t_best = h.t;
                        winner = Some(Winner::Mover(i, h));
                    }
                }
            }
            Source::Cands { list, prep, u, v, raw } => {
                // Nearest-first by a lower bound of the hit distance: stop once it exceeds the best.
                let n_static = self.objects.len() as u32;
                for c in list {
                    if c.zmin >= t_best {
                        break;
                    }
                    if u < c.u0 || u > c.u1 || v < c.v0 || v > c.v1 {
                        continue;
                    }
                    let p = &prep[c.pid as usize];
                    match p.shape {
                        Shape::Box { lo, hi } => {
                            // On the unnormalised ray (its parameter scaled by n at the end), which
                            // does not wait for the normalisation.
                            let w = &raw.w;
                            let dl = [p.c * w[0] + p.s * w[1], -p.s * w[0] + p.c * w[1], w[2]];
                            let inv = [1.0 / dl[0], 1.0 / dl[1], raw.inv_wz];
                            if let Some((t, face)) = geom::slab_hit_scaled(&lo, &hi, &dl, &inv, raw.n, T_MIN, t_best) {
                                t_best = t;
                                winner = Some(Winner::Static(c.id, RawHit { t, part: 0, face }));
                            }
                        }
                        Shape::Car(model) => {
                            if let Some(h) = model.intersect_local(&p.local_ray(ray), T_MIN, t_best) {
                                t_best = h.t;
                                winner = Some(if c.id < n_static {
                                    Winner::Static(c.id, h)
                                } else {
                                    Winner::Mover((c.id - n_static) as usize, h)
                                });
                            }
                        }
                        Shape::Other => {
                            if let Some(h) = self.objects[c.id as usize].intersect(ray, T_MIN, t_best) {
                                t_best = h.t;
                                winner = Some(Winner::Static(c.id, h));
                            }
                        }
                    }
                }
            }
        }
        // Ground and curbs matter only if nothing nearer than the curbs' top occludes them.
        let mut t_top = ground_t;
        let mut need_ground = false;
        if ground_t.is_finite() {
            let curb_h = self.layout.curb_h;
            if o[2] > curb_h {
                t_top = (curb_h - o[2]) * ray.inv[2];
            }
            need_ground = t_best > t_top || winner.is_none();
        }
        Partial { winner, t_best, ground_t, t_top, need_ground }
    }

    /// Conservative screen rectangle and depth lower bound of object `id` (statics first, then
    /// movers) for camera `cam`; `None` when it is entirely behind the camera.
    fn screen_cand(&self, fc: &FrameCtx, cam: &CamSetup, id: u32) -> Option<Cand> {
        let n_static = self.objects.len();
        let (fr, b) = if (id as usize) < n_static {
            let (fr, b) = &self.bounds[id as usize];
            (fr, b)
        } else {
            let i = id as usize - n_static;
            (&fc.movers[i], &self.movers[i].model.bound)
        };
        let mut pc = [[0.0f64; 3]; 8];
        for (i, p) in pc.iter_mut().enumerate() {
            let lx = if i & 1 == 0 { b.lo[0] } else { b.hi[0] };
            let ly = if i & 2 == 0 { b.lo[1] } else { b.hi[1] };
            let lz = if i & 4 == 0 { b.lo[2] } else { b.hi[2] };
            let (x, y) = fr.world_point(lx, ly);
            *p = cam.to_cam([x, y, lz]);
        }
        const NEAR: f64 = 1e-3;
        let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        let mut zmin = f64::INFINITY;
        let mut any = false;
        let mut add = |p: &[f64; 3]| {
            let (u, v) = (cam.k.fx * p[0] / p[2] + cam.k.cx, cam.k.fy * p[1] / p[2] + cam.k.cy);
            u0 = pmin(u0, u);
            u1 = pmax(u1, u);
            v0 = pmin(v0, v);
            v1 = pmax(v1, v);
            any = true;
        };
        for p in &pc {
            zmin = pmin(zmin, p[2]);
            if p[2] > NEAR {
                add(p);
            }
        }
        // Where the box crosses the near plane, its section there bounds the visible part too.
        if zmin <= NEAR {
            for (a, bb) in BOX_EDGES {
                let (p, q) = (&pc[a], &pc[bb]);
                if (p[2] > NEAR) != (q[2] > NEAR) {
                    let f = (NEAR - p[2]) / (q[2] - p[2]);
                    add(&[p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1]), NEAR]);
                }
            }
        }
        if !any {
            return None;
        }
        let (w, h) = (cam.k.width as f64, cam.k.height as f64);
        let (u0, u1, v0, v1) = (u0 - 0.5, u1 + 0.5, v0 - 0.5, v1 + 0.5);
        if u1 < 0.0 || v1 < 0.0 || u0 > w - 1.0 || v0 > h - 1.0 {
            return None;
        }
        Some(Cand {
            zmin: pmax(zmin, 0.0),
            u0: pmax(u0, -1.0) as f32,
            u1: pmin(u1, w) as f32,
            v0: pmax(v0, -1.0) as f32,
            v1: pmin(v1, h) as f32,
            id,
            pid: 0,
        })
    }

    /// Per-frame candidate lists for `TILE`×`TILE` pixel tiles, each sorted by (zmin, id).
    fn build_bins<'a>(&'a self, fc: &FrameCtx<'a>, cam: &CamSetup) -> Bins<'a> {
        let (w, h) = (cam.k.width, cam.k.height);
        let (ntx, nty) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let total = (self.objects.len() + self.movers.len()) as u32;
        let mut cands: Vec<Cand> = (0..total).filter_map(|id| self.screen_cand(fc, cam, id)).collect();
        let prep: Vec<Prep> = cands.iter().map(|c| self.prepare(fc, cam, c.id)).collect();
        for (i, c) in cands.iter_mut().enumerate() {
            c.pid = i as u32;
        }
        let tiles = |c: &Cand| {
            let tu0 = pmin(pmax(c.u0, 0.0) as usize / TILE, ntx - 1);
            let tu1 = pmin(pmax(c.u1, 0.0) as usize / TILE, ntx - 1);
            let tv0 = pmin(pmax(c.v0, 0.0) as usize / TILE, nty - 1);
            let tv1 = pmin(pmax(c.v1, 0.0) as usize / TILE, nty - 1);
            (tu0, tu1, tv0, tv1)
        };
        let mut count = vec![0u32; ntx * nty + 1];
        for c in &cands {
            let (tu0, tu1, tv0, tv1) = tiles(c);
            for tv in tv0..=tv1 {
                for tu in tu0..=tu1 {
                    count[tv * ntx + tu + 1] += 1;
                }
            }
        }
        for i in 1..count.len() {
            count[i] += count[i - 1];
        }
        let start = count;
        let mut fill = start.clone();
        let mut items =
            vec![Cand { zmin: 0.0, u0: 0.0, u1: 0.0, v0: 0.0, v1: 0.0, id: 0, pid: 0 }; start[ntx * nty] as usize];
        for c in &cands {
            let (tu0, tu1, tv0, tv1) = tiles(c);
            for tv in tv0..=tv1 {
                for tu in tu0..=tu1 {
                    let t = tv * ntx + tu;
                    items[fill[t] as usize] = *c;
                    fill[t] += 1;
                }
            }
        }
        for t in 0..ntx * nty {
            items[start[t] as usize..start[t + 1] as usize].sort_unstable_by(cand_order);
        }
        Bins { ntx, start, items, prep }
    }

    /// The [`Prep`] of object `id` (statics first, then movers) for rays from the camera centre.
    fn prepare<'a>(&'a self, fc: &FrameCtx<'a>, cam: &CamSetup, id: u32) -> Prep<'a> {
        let n_static = self.objects.len();
        let (fr, shape) = if (id as usize) < n_static {
            match &self.objects[id as usize] {
                Object::Building(b) => (b.frame, Shape::Box { lo: [-b.hx, -b.hy, 0.0], hi: [b.hx, b.hy, b.h] }),
                Object::Car(c) => (c.frame, Shape::Car(&c.model)),
                _ => (Frame2::new(0.0, 0.0, 0.0), Shape::Other),
            }
        } else {
            let i = id as usize - n_static;
            (fc.movers[i], Shape::Car(&self.movers[i].model))
        };
        let (ox, oy) = fr.local_xy(cam.o[0], cam.o[1]);
        let o = [ox, oy, cam.o[2]];
        let shape = match shape {
            Shape::Box { lo, hi } => Shape::Box {
                lo: [lo[0] - o[0], lo[1] - o[1], lo[2] - o[2]],
                hi: [hi[0] - o[0], hi[1] - o[1], hi[2] - o[2]],
            },
            other => other,
        };
        Prep { c: fr.c, s: fr.s, o, shape }
    }

    #[inline(always)]
    fn shade<const FX: bool>(&self, fc: &FrameCtx, ray: &Ray, footprint: f64, winner: Winner, ground_t: f64) -> Px {
        let (o, d) = (&ray.o, &ray.d);
        let (t, normal, class, albedo) = match winner {
            Winner::Ground { s, d: dd, tx, ty } => {
                let t = ground_t;
                let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
                let w = footprint * t;
                let inv_dz = pmin(ray.inv[2].abs(), 1e3);
                let qs = (d[0] * tx + d[1] * ty) * inv_dz;
                let qd = (-d[0] * ty + d[1] * tx) * inv_dz;
                let ext_s = w * objects::hyp1(qs.abs());
                let ext_d = w * objects::hyp1(qd.abs());
                // Isotropic noise uses the larger footprint, allowing 2:1 anisotropy (grazing road
                // would otherwise lose all detail across the view direction).
                let ext_iso = pmax(pmin(ext_s, ext_d), 0.5 * pmax(ext_s, ext_d));
                let (class, c) = self.layout.ground(x, y, s, dd, ext_s, ext_d, ext_iso);
                (t, [0.0, 0.0, 1.0], class, c)
            }
            Winner::Curb(c) => {
                let w = footprint * c.t;
                let dn = pmax((d[0] * c.normal[0] + d[1] * c.normal[1] + d[2] * c.normal[2]).abs(), 0.02);
                let qs = (d[0] * c.tangent[0] + d[1] * c.tangent[1]) / dn;
                let ext_s = w * objects::hyp1(qs.abs());
                let ext = pmax(ext_s, w / dn);
                let p = ray.at(c.t);
                let col = self.layout.curb(p[0], p[1], c.s, c.v, ext_s, ext);
                (c.t, c.normal, SurfaceClass::Curb, col)
            }
            Winner::Static(i, h) => {
                let obj = &self.objects[i as usize];
                let (n, c) = obj.shade(ray, &h, footprint * h.t);
                (h.t, n, obj.class(h.part), c)
            }
            Winner::Mover(i, h) => {
                let (n, c) = self.movers[i].model.shade(&fc.movers[i].local_od(ray), &h, footprint * h.t);
                (h.t, fc.movers[i].world_dir(n), SurfaceClass::Car, c)
            }
        };
        let l = &self.light;
        let ndl = pmax(normal[0] * l.sun[0] + normal[1] * l.sun[1] + normal[2] * l.sun[2], 0.0) as f32;
        // Direct light only where the sun is not blocked (shadow rays for surfaces facing it).
        let lit = match &l.shadows {
            Some(sh) if FX && ndl > 0.0 => {
                let own = if let Winner::Static(i, _) = winner { i } else { u32::MAX };
                if self.sunlit(sh, fc.movers, ray.at(t), own) {
                    ndl
                } else {
                    0.0
                }
            }
            _ => ndl,
        };
        let (a, sk) = (&l.ambient, &l.sun_rgb);
        let k = [(a[0] + sk[0] * lit) * fc.illum, (a[1] + sk[1] * lit) * fc.illum, (a[2] + sk[2] * lit) * fc.illum];
        let mut rgb = [
            (albedo[0] * k[0]).clamp(0.0, 1.0),
            (albedo[1] * k[1]).clamp(0.0, 1.0),
            (albedo[2] * k[2]).clamp(0.0, 1.0),
        ];
        if let (true, Some(fog)) = (FX, &l.fog) {
            rgb = mix(scale(fog.colour, fc.illum), rgb, exp_neg(fog.sigma_per_m * t as f32));
        }
        Px { t, normal, class, rgb }
    }

    /// Sky colour of a (unit) direction: horizon-to-zenith gradient with a filtered cloud layer.
    /// Depends on the direction only (the sky is at infinity).
    #[inline(always)]
    fn sky_colour<const FX: bool>(&self, d: &[f64; 3], footprint: f64, illum: f32) -> Rgb {
        let sky = &self.light.sky;
        let e = pmax(d[2], 0.0);
        let g = (e as f32).sqrt();
        let mut c = mix(sky.horizon, sky.zenith, g);
        if sky.cloud_cover > 0.0 && e > 0.02 {
            let h = 1500.0 / e;
            let (x, y) = (d[0] * h, d[1] * h);
            let ext = footprint * h / e;
            let n = detail(x, y, 0.125, ext, sky.seed);
            let cover = smoothstep(0.55 - 0.5 * sky.cloud_cover, 0.9, 0.5 + 1.6 * n) * smoothstep(0.02, 0.12, e as f32);
            c = mix(c, sky.cloud, 0.85 * cover);
        }
        if let (true, Some(fog)) = (FX, &self.light.fog) {
            // Seen through the fog layer: thickness / sin(elevation).
            let path = fog.thickness_m / pmax(e as f32, 0.02);
            c = mix(fog.colour, c, exp_neg(fog.sigma_per_m * path));
        }
        [c[0] * illum, c[1] * illum, c[2] * illum]
    }
}

/// A camera's pose and intrinsics prepared for per-pixel rays.
struct CamSetup {
    r: [[f64; 3]; 3],
    o: [f64; 3],
    z: [f64; 3],
    k: Intrinsics,
    inv_f: f64,
    inv_fx: f64,
    inv_fy: f64,
}

impl CamSetup {
    fn new(world_from_cam: &Isometry3<f64>, k: &Intrinsics) -> Self {
        let m = world_from_cam.rotation.to_rotation_matrix();
        let m = m.matrix();
        let r =
            [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]];
        let t = world_from_cam.translation.vector;
        Self {
            r,
            o: [t.x, t.y, t.z],
            z: [r[0][2], r[1][2], r[2][2]],
            k: *k,
            inv_f: 1.0 / (k.fx * k.fy).sqrt(),
            inv_fx: 1.0 / k.fx,
            inv_fy: 1.0 / k.fy,
        }
    }

    /// The world ray of pixel `(u, v)` (unit direction), the reciprocal norm of its unit-depth
    /// ray, and the ray before normalisation.
    #[inline]
    fn ray(&self, u: f64, v: f64) -> (Ray, f64, RawDir) {
        self.ray_in_row(u, &self.row(v))
    }

    /// The part of the world ray of row `v` shared by its pixels, `R·(0, b, 1)` with
    /// `b = (v − cy)/fy`, and the squared norm `b² + 1` of the camera-frame vector.
    #[inline]
    fn row(&self, v: f64) -> ([f64; 3], f64) {
        let b = (v - self.k.cy) * self.inv_fy;
        let r = &self.r;
        ([r[0][1] * b + r[0][2], r[1][1] * b + r[1][2], r[2][1] * b + r[2][2]], b * b + 1.0)
    }

    /// [`CamSetup::ray`] of pixel `(u, v)` given `row(v)`. The norm `n` of `w = R·(a, b, 1)` is
    /// that of `(a, b, 1)` (R is a rotation) and the vertical reciprocal is `n · (1 / w_z)`, so
    /// the square root and both divisions do not wait for one another.
    #[inline]
    fn ray_in_row(&self, u: f64, (row, nb): &([f64; 3], f64)) -> (Ray, f64, RawDir) {
        let a = (u - self.k.cx) * self.inv_fx;
        let r = &self.r;
        let w = [r[0][0] * a + row[0], r[1][0] * a + row[1], r[2][0] * a + row[2]];
        let n = (a * a + nb).sqrt();
        let inv_wz = 1.0 / w[2];
        let (inv, inv_z) = (1.0 / n, n * inv_wz);
        let ray = Ray { o: self.o, d: [w[0] * inv, w[1] * inv, w[2] * inv], inv: [f64::NAN, f64::NAN, inv_z] };
        (ray, inv, RawDir { w, n, inv_wz })
    }

    /// A world point in camera coordinates.
    #[inline]
    fn to_cam(&self, p: [f64; 3]) -> [f64; 3] {
        let q = [p[0] - self.o[0], p[1] - self.o[1], p[2] - self.o[2]];
        let r = &self.r;
        [
            r[0][0] * q[0] + r[1][0] * q[1] + r[2][0] * q[2],
            r[0][1] * q[0] + r[1][1] * q[1] + r[2][1] * q[2],
            r[0][2] * q[0] + r[1][2] * q[1] + r[2][2] * q[2],
        ]
    }

    #[inline]
    fn pixel(&self, drive: &Drive, fc: &FrameCtx, u: f64, v: f64, cands: &[Cand], prep: &[Prep]) -> Option<(Hit, f64)> {
        let (ray, inv_n, raw) = self.ray(u, v);
        self.pixel_ray(drive, fc, &ray, inv_n, raw, u, v, cands, prep)
    }

    /// The hit and depth of pixel `(u, v)` whose ray (and reciprocal ray norm) is known.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn pixel_ray(
        &self,
        drive: &Drive,
        fc: &FrameCtx,
        ray: &Ray,
        inv_n: f64,
        raw: RawDir,
        u: f64,
        v: f64,
        cands: &[Cand],
        prep: &[Prep],
    ) -> Option<(Hit, f64)> {
        let src = Source::Cands { list: cands, prep, u: u as f32, v: v as f32, raw };
        let hit = drive.trace(fc, ray, self.inv_f * inv_n, f64::INFINITY, src, true)?;
        let depth = self.depth(&ray.d, hit.t);
        Some((hit, depth))
    }

    /// Depth (z in the camera) of the point at distance `t` along the unit direction `d`:
    /// `(o + t·d − o)·z = t·(d·z)`.
    #[inline(always)]
    fn depth(&self, d: &[f64; 3], t: f64) -> f64 {
        t * (d[0] * self.z[0] + d[1] * self.z[1] + d[2] * self.z[2])
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;
    use crate::world::DriveParams;

    #[test]
    fn wide_and_baseline_renders_are_identical() {
        // The AVX2 row renderer (where the CPU has it) must give the baseline's bytes exactly:
        // datasets do not depend on the machine that rendered them. Also with sun shadows, cobbles,
        // patches and puddles, and with fog at dusk.
        let mut sunny = crate::world::WorldStyle::varied();
        (sunny.light.overcast_prob, sunny.light.fog_prob, sunny.light.sun_elevation_deg) = (0.0, 0.0, (15.0, 25.0));
        sunny.road.cobble_prob = 1.0;
        (sunny.road.patches_per_100m, sunny.road.puddles_per_100m) = ((20.0, 20.0), (20.0, 20.0));
        let mut foggy = crate::world::WorldStyle::varied();
        (foggy.light.fog_prob, foggy.light.dusk_prob) = (1.0, 1.0);
        for style in [crate::world::WorldStyle::varied(), sunny, foggy] {
            let d = Drive::generate(&DriveParams {
                seed: 3,
                frames: 20,
                moving_cars: Some(3),
                style,
                ..Default::default()
            });
            let k = Intrinsics { fx: 300.0, fy: 300.0, cx: 160.3, cy: 60.7, width: 320, height: 120 };
            let vehicle_from_cam = Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 1.65),
                UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
                    nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0),
                )),
            );
            for f in [0, 11] {
                let pose = d.world_from_vehicle(f) * vehicle_from_cam;
                let (a, b) = (d.render_with(f, &pose, &k, true), d.render_with(f, &pose, &k, false));
                assert!(a.class.contains(&(SurfaceClass::Building as u8)));
                assert!(a.rgb == b.rgb && a.class == b.class, "frame {f}: colours or classes differ");
                assert!(
                    a.depth.data_m.iter().zip(&b.depth.data_m).all(|(x, y)| x.to_bits() == y.to_bits()),
                    "frame {f}"
                );
            }
        }
    }
}
