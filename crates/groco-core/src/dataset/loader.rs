//! Batching: epoch orders, per-sample seeds, collation into contiguous arrays and a threaded
//! [`Loader`] that delivers batches in order whatever the thread timing.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use crossbeam_channel::{bounded, unbounded, Receiver, Sender};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::sample::{KittiDataset, Sample};
use super::DatasetError;
use crate::geometry::Intrinsics;
use crate::kitti::SplitLine;
use crate::DepthMap;

/// SplitMix64's finaliser: a bijective 64-bit mix.
fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The augmentation seed of sample `index` in `epoch` of a run seeded with `seed`.
pub fn sample_seed(seed: u64, epoch: u64, index: usize) -> u64 {
    mix64(mix64(mix64(seed) ^ epoch) ^ index as u64)
}

/// The visiting order of `len` samples in `epoch`: `0..len`, or a Fisher–Yates shuffle drawn
/// from ChaCha8 seeded by `(seed, epoch)`.
pub fn epoch_order(len: usize, seed: u64, epoch: u64, shuffle: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    if shuffle {
        let mut rng = ChaCha8Rng::seed_from_u64(mix64(mix64(seed ^ 0x5348_5546_464c_4521) ^ epoch));
        for i in (1..len).rev() {
            let j = rng.gen_range(0..=i);
            order.swap(i, j);
        }
    }
    order
}

/// Samples collated into contiguous row-major arrays, ready for `Tensor::from_slice(..).view(..)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// B.
    pub batch_size: usize,
    /// F, the number of frame offsets.
    pub frames: usize,
    pub height: usize,
    pub width: usize,
    /// `[F][B][3][H][W]`, frame order of `frame_offsets`.
    pub images: Vec<f32>,
    /// The jittered copies, same layout.
    pub images_aug: Vec<f32>,
    /// `[B][1][H][W]` metres, 0 = no ground.
    pub ground_m: Vec<f32>,
    pub intrinsics: Vec<Intrinsics>,
    pub tau: Vec<f32>,
    pub lines: Vec<SplitLine>,
    /// Dataset index of each sample.
    pub indices: Vec<usize>,
    /// Native-resolution ground truth per sample, if the dataset carries it.
    pub gt: Vec<Option<DepthMap>>,
    /// The true ground at network size per sample (`Sample::ground_mask`).
    pub ground_mask: Vec<Option<Vec<u8>>>,
}

impl Batch {
    /// Collates samples of equal shape (one dataset); an empty list or mixed shapes are an error.
    pub fn collate(samples: Vec<Sample>) -> Result<Self, DatasetError> {
        let first = samples.first().ok_or_else(|| DatasetError::Collate("no samples".into()))?;
        let frames = first.images.len();
        let (width, height) = first.images.first().map(|i| (i.width, i.height)).unwrap_or((0, 0));
        let b = samples.len();
        let plane = 3 * height * width;
        for s in &samples {
            let ok = s.images.len() == frames
                && s.images_aug.len() == frames
                && s.images.iter().chain(&s.images_aug).all(|i| (i.width, i.height) == (width, height))
                && s.ground_m.len() == height * width;
            if !ok {
                return Err(DatasetError::Collate(format!(
                    "sample {} ({}) does not have the shape of sample {} ({frames} frames of {width}x{height})",
                    s.index, s.line, first.index
                )));
            }
        }
        let mut images = vec![0f32; frames * b * plane];
        let mut images_aug = vec![0f32; frames * b * plane];
        for (j, s) in samples.iter().enumerate() {
            for f in 0..frames {
                let o = (f * b + j) * plane;
                images[o..o + plane].copy_from_slice(&s.images[f].data);
                images_aug[o..o + plane].copy_from_slice(&s.images_aug[f].data);
            }
        }
        let mut out = Self {
            batch_size: b,
            frames,
            height,
            width,
            images,
            images_aug,
            ground_m: Vec::with_capacity(b * height * width),
            intrinsics: vec![],
            tau: vec![],
            lines: vec![],
            indices: vec![],
            gt: vec![],
            ground_mask: vec![],
        };
        for s in samples {
            out.ground_m.extend_from_slice(&s.ground_m);
            out.intrinsics.push(s.intrinsics);
            out.tau.push(s.tau as f32);
            out.lines.push(s.line);
            out.indices.push(s.index);
            out.gt.push(s.gt_depth_m);
            out.ground_mask.push(s.ground_mask);
        }
        Ok(out)
    }

    /// Shape of `images` / `images_aug`: `[F, B, 3, H, W]`.
    pub fn images_shape(&self) -> [i64; 5] {
        [self.frames as i64, self.batch_size as i64, 3, self.height as i64, self.width as i64]
    }

    /// Shape of `ground_m`: `[B, 1, H, W]`.
    pub fn ground_shape(&self) -> [i64; 4] {
        [self.batch_size as i64, 1, self.height as i64, self.width as i64]
    }

    /// The `[B][3][H][W]` slice of frame `f` in `images` (or `images_aug` with `augmented`).
    pub fn frame(&self, f: usize, augmented: bool) -> &[f32] {
        let n = self.batch_size * 3 * self.height * self.width;
        let src = if augmented { &self.images_aug } else { &self.images };
        &src[f * n..(f + 1) * n]
    }
}

type SeedFn = Arc<dyn Fn(usize) -> u64 + Send + Sync>;
type Job = (usize, Result<Batch, DatasetError>);

fn load_batch(
    dataset: &KittiDataset,
    indices: &[usize],
    seed_of: &SeedFn,
    stop: Option<&AtomicBool>,
) -> Result<Batch, DatasetError> {
    let mut samples = Vec::with_capacity(indices.len());
    for &i in indices {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            return Err(DatasetError::Stopped);
        }
        samples.push(dataset.get(i, seed_of(i))?);
    }
    Batch::collate(samples)
}

/// Iterates over the batches of `order`, built by `workers` threads (0 = in the calling thread)
/// and delivered in order through a reorder buffer, so training is deterministic whatever the
/// thread timing. At most `prefetch_batches + workers` batches are in flight. A failing sample
/// makes its batch an `Err` (the loader goes on with the next batch); a panicking worker is
/// reported as an `Err` too. Dropping the loader stops and joins its threads.
pub struct Loader {
    dataset: Arc<KittiDataset>,
    batches: Arc<Vec<Vec<usize>>>,
    seed_of: SeedFn,
    next: usize,
    issued: usize,
    window: usize,
    jobs: Option<Sender<usize>>,
    results: Option<Receiver<Job>>,
    pending: BTreeMap<usize, Result<Batch, DatasetError>>,
    stop: Arc<AtomicBool>,
    handles: Vec<JoinHandle<()>>,
}

impl Loader {
    /// A loader over `order` (dataset indices) in batches of `batch_size` (`drop_last` drops a
    /// final partial batch); sample `i` is drawn with seed `seed_of(i)`.
    pub fn new(
        dataset: Arc<KittiDataset>,
        order: Vec<usize>,
        batch_size: usize,
        drop_last: bool,
        workers: usize,
        prefetch_batches: usize,
        seed_of: impl Fn(usize) -> u64 + Send + Sync + 'static,
    ) -> Result<Self, DatasetError> {
        if batch_size == 0 {
            return Err(DatasetError::Options("batch_size must be positive".into()));
        }
        if let Some(&bad) = order.iter().find(|&&i| i >= dataset.len()) {
            return Err(DatasetError::IndexOutOfRange { index: bad, len: dataset.len() });
        }
        let mut batches: Vec<Vec<usize>> = order.chunks(batch_size).map(|c| c.to_vec()).collect();
        if drop_last && batches.last().is_some_and(|b| b.len() < batch_size) {
            batches.pop();
        }
        let batches = Arc::new(batches);
        let seed_of: SeedFn = Arc::new(seed_of);
        let stop = Arc::new(AtomicBool::new(false));
        let mut loader = Self {
            dataset,
            batches,
            seed_of,
            next: 0,
            issued: 0,
            window: prefetch_batches.max(1) + workers,
            jobs: None,
            results: None,
            pending: BTreeMap::new(),
            stop,
            handles: vec![],
        };
        if workers > 0 {
            let (job_tx, job_rx) = unbounded::<usize>();
            let (res_tx, res_rx) = bounded::<Job>(prefetch_batches.max(1));
            for w in 0..workers {
                let (job_rx, res_tx) = (job_rx.clone(), res_tx.clone());
                let (dataset, batches, seed_of, stop) = (
                    Arc::clone(&loader.dataset),
                    Arc::clone(&loader.batches),
                    Arc::clone(&loader.seed_of),
                    Arc::clone(&loader.stop),
                );
                let handle = std::thread::Builder::new()
                    .name(format!("groco-loader-{w}"))
                    .spawn(move || {
                        while let Ok(b) = job_rx.recv() {
                            if stop.load(Ordering::Relaxed) {
                                break;
                            }
                            let r = catch_unwind(AssertUnwindSafe(|| {
                                load_batch(&dataset, &batches[b], &seed_of, Some(&stop))
                            }))
                            .unwrap_or_else(|p| {
                                let msg = p
                                    .downcast_ref::<&str>()
                                    .map(|s| s.to_string())
                                    .or_else(|| p.downcast_ref::<String>().cloned())
                                    .unwrap_or_else(|| "unknown panic".into());
                                Err(DatasetError::WorkerPanic(format!("batch {b}: {msg}")))
                            });
                            if res_tx.send((b, r)).is_err() {
                                break;
                            }
                        }
                    })
                    .map_err(|e| DatasetError::WorkerPanic(format!("cannot start loader thread: {e}")))?;
                loader.handles.push(handle);
            }
            loader.jobs = Some(job_tx);
            loader.results = Some(res_rx);
            loader.issue();
        }
        Ok(loader)
    }

    /// Number of batches of the epoch.
    pub fn num_batches(&self) -> usize {
        self.batches.len()
    }

    /// Sends jobs up to the in-flight window.
    fn issue(&mut self) {
        if let Some(tx) = &self.jobs {
            while self.issued < self.batches.len() && self.issued < self.next + self.window {
                if tx.send(self.issued).is_err() {
                    return;
                }
                self.issued += 1;
            }
        }
    }
}

impl Iterator for Loader {
    type Item = Result<Batch, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.batches.len() {
            return None;
        }
        let Some(results) = &self.results else {
            let b = self.next;
            self.next += 1;
            return Some(load_batch(&self.dataset, &self.batches[b], &self.seed_of, None));
        };
        loop {
            if let Some(r) = self.pending.remove(&self.next) {
                self.next += 1;
                self.issue();
                return Some(r);
            }
            match results.recv() {
                Ok((b, r)) => {
                    self.pending.insert(b, r);
                }
                Err(_) => {
                    let b = self.next;
                    self.next = self.batches.len();
                    return Some(Err(DatasetError::WorkerPanic(format!(
                        "all loader threads ended before batch {b} was delivered"
                    ))));
                }
            }
        }
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.batches.len() - self.next;
        (n, Some(n))
    }
}

impl Drop for Loader {
    /// Stops the workers (pending jobs are abandoned, blocked sends fail) and joins them.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.jobs = None;
        self.results = None;
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
