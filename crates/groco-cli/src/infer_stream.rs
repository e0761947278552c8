//! The frame streams of `groco infer`: concatenated PPM (P6) and PNG frames on stdin (`--input -`)
//! and videos decoded by the `ffmpeg` program, read on a thread into a bounded queue; the stop
//! flag of Ctrl-C; latency statistics.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use groco_core::geometry::Rgb8;
use groco_core::io::image::decode_image_rgb8;
use groco_core::limits::{check_image_size, MAX_IMAGE_BYTES};

/// File extensions `--input` takes as a video (decoded by ffmpeg).
pub const VIDEO_EXTENSIONS: [&str; 17] = [
    "mp4", "m4v", "mkv", "mov", "avi", "webm", "mpg", "mpeg", "ts", "mts", "m2ts", "flv", "wmv", "ogv", "3gp", "y4m",
    "h264",
];

/// What `--input` names: a file or directory of images, stdin, or a video.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InputKind {
    Images,
    Stdin,
    Video,
}

/// `-` is stdin; a file with a [`VIDEO_EXTENSIONS`] extension or a URL (`scheme://...`) a video.
pub fn input_kind(input: &Path) -> InputKind {
    let s = input.to_string_lossy();
    if s == "-" {
        return InputKind::Stdin;
    }
    let ext = input.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if s.contains("://") || ext.is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.as_str())) {
        return InputKind::Video;
    }
    InputKind::Images
}

/// One decoded frame of a stream and when it had been read whole.
pub struct Frame {
    pub index: usize,
    pub img: Rgb8,
    pub arrived: Instant,
}

const PNG_SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";
/// The longest PPM header accepted (magic, sizes, maxval and comments), bytes.
const MAX_PPM_HEADER: usize = 4096;

/// Reads concatenated PPM (P6, maxval 1..=65535) and PNG frames, detected by their magic bytes;
/// errors name the frame index (`what frame N`).
pub struct FrameReader<R: Read> {
    r: BufReader<R>,
    what: String,
    index: usize,
}

impl<R: Read> FrameReader<R> {
    /// `what` names the stream in errors (`stdin`, the video's path).
    pub fn new(r: R, what: &str) -> Self {
        Self { r: BufReader::with_capacity(1 << 20, r), what: what.to_owned(), index: 0 }
    }

    fn name(&self) -> String {
        format!("{} frame {}", self.what, self.index)
    }

    /// The next frame, or `None` at the end of the stream (between frames).
    pub fn next_frame(&mut self) -> Result<Option<Rgb8>> {
        // Blank bytes between frames are skipped.
        loop {
            let name = self.name();
            let buf = self.r.fill_buf().with_context(|| format!("reading {name}"))?;
            if buf.is_empty() {
                return Ok(None);
            }
            let n = buf.iter().take_while(|b| b.is_ascii_whitespace()).count();
            if n == 0 {
                break;
            }
            self.r.consume(n);
        }
        let mut head = [0u8; 2];
        self.read_exact(&mut head, "its magic bytes")?;
        let img = match &head {
            b"P6" => self.read_ppm()?,
            [0x89, b'P'] => self.read_png()?,
            _ => bail!(
                "{}: not a PPM (P6) or PNG frame (it starts with bytes {:02x} {:02x}); the stream must be \
                 binary PPM and/or PNG images one after another",
                self.name(),
                head[0],
                head[1]
            ),
        };
        self.index += 1;
        Ok(Some(img))
    }

    fn read_exact(&mut self, buf: &mut [u8], part: &str) -> Result<()> {
        let mut got = 0;
        while got < buf.len() {
            match self.r.read(&mut buf[got..]) {
                Ok(0) => bail!(
                    "{}: the stream ends inside the frame ({part}: {got} of {} bytes read; truncated stream?)",
                    self.name(),
                    buf.len()
                ),
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e).with_context(|| format!("reading {}", self.name())),
            }
        }
        Ok(())
    }

    fn byte(&mut self, header: &mut usize) -> Result<u8> {
        *header += 1;
        if *header > MAX_PPM_HEADER {
            bail!("{}: PPM header longer than {MAX_PPM_HEADER} bytes", self.name());
        }
        let mut b = [0u8; 1];
        self.read_exact(&mut b, "the PPM header")?;
        Ok(b[0])
    }

    /// A header number (decimal, after whitespace and `#` comments); returns it and the byte after it.
    fn ppm_number(&mut self, header: &mut usize, field: &str) -> Result<(u64, u8)> {
        let mut b = self.byte(header)?;
        loop {
            if b == b'#' {
                while b != b'\n' && b != b'\r' {
                    b = self.byte(header)?;
                }
            } else if !b.is_ascii_whitespace() {
                break;
            }
            b = self.byte(header)?;
        }
        let mut v: u64 = 0;
        let mut digits = 0;
        while b.is_ascii_digit() {
            v = v.saturating_mul(10).saturating_add(u64::from(b - b'0'));
            digits += 1;
            b = self.byte(header)?;
        }
        if digits == 0 || !b.is_ascii_whitespace() {
            bail!("{}: PPM header: bad {field} (expected a decimal number followed by a blank)", self.name());
        }
        Ok((v, b))
    }

    fn read_ppm(&mut self) -> Result<Rgb8> {
        let mut header = 2;
        let (w, _) = self.ppm_number(&mut header, "width")?;
        let (h, _) = self.ppm_number(&mut header, "height")?;
        let (maxval, _) = self.ppm_number(&mut header, "maxval")?;
        let (w, h) = (usize::try_from(w).unwrap_or(usize::MAX), usize::try_from(h).unwrap_or(usize::MAX));
        check_image_size(w, h, &format!("{} (PPM header)", self.name()))?;
        if !(1..=65535).contains(&maxval) {
            bail!("{}: PPM maxval {maxval} is not in 1..=65535", self.name());
        }
        let bytes_per = if maxval < 256 { 1 } else { 2 };
        let mut raw = vec![0u8; w * h * 3 * bytes_per];
        self.read_exact(&mut raw, &format!("PPM {w}x{h} pixel data"))?;
        let data = if bytes_per == 1 && maxval == 255 {
            raw
        } else if bytes_per == 1 {
            raw.iter().map(|&v| ((u32::from(v) * 255 + maxval as u32 / 2) / maxval as u32).min(255) as u8).collect()
        } else {
            // 16-bit big-endian samples, scaled to 8 bits (the high byte when maxval is 65535).
            raw.chunks_exact(2)
                .map(|c| {
                    let v = u32::from(u16::from_be_bytes([c[0], c[1]]));
                    if maxval == 65535 {
                        (v >> 8) as u8
                    } else {
                        ((v * 255 + maxval as u32 / 2) / maxval as u32).min(255) as u8
                    }
                })
                .collect()
        };
        Ok(Rgb8 { width: w, height: h, data })
    }

    /// A PNG frame: its chunks up to `IEND` (sizes checked on the way), then decoded.
    fn read_png(&mut self) -> Result<Rgb8> {
        let mut bytes = vec![0x89, b'P'];
        bytes.resize(8, 0);
        self.read_exact(&mut bytes[2..], "the PNG signature")?;
        if &bytes[..8] != PNG_SIGNATURE {
            bail!("{}: a bad PNG signature", self.name());
        }
        let mut first = true;
        loop {
            let mut head = [0u8; 8];
            self.read_exact(&mut head, "a PNG chunk header")?;
            let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as u64;
            let kind = String::from_utf8_lossy(&head[4..8]).into_owned();
            if len > i32::MAX as u64 || bytes.len() as u64 + 12 + len > MAX_IMAGE_BYTES {
                bail!(
                    "{}: PNG chunk '{kind}' of {len} bytes makes the frame larger than the limit of {MAX_IMAGE_BYTES} bytes",
                    self.name()
                );
            }
            if first && &head[4..8] != b"IHDR" {
                bail!("{}: a PNG frame must start with its IHDR chunk, found '{kind}'", self.name());
            }
            let start = bytes.len();
            bytes.extend_from_slice(&head);
            bytes.resize(start + 8 + len as usize + 4, 0);
            self.read_exact(&mut bytes[start + 8..], &format!("PNG chunk '{kind}'"))?;
            if first {
                let d = &bytes[start + 8..];
                if len < 8 {
                    bail!("{}: PNG IHDR chunk of {len} bytes (13 expected)", self.name());
                }
                let w = u32::from_be_bytes([d[0], d[1], d[2], d[3]]) as usize;
                let h = u32::from_be_bytes([d[4], d[5], d[6], d[7]]) as usize;
                check_image_size(w, h, &format!("{} (PNG header)", self.name()))?;
                first = false;
            }
            if &head[4..8] == b"IEND" {
                break;
            }
        }
        Ok(decode_image_rgb8(&bytes, Path::new(&self.name()))?)
    }
}

/// A running ffmpeg decoding a video into PPM frames on its stdout; its stderr's tail is kept
/// for the error message.
pub struct Ffmpeg {
    child: Child,
    stderr: Arc<Mutex<Vec<u8>>>,
    stderr_thread: Option<std::thread::JoinHandle<()>>,
    input: PathBuf,
    /// The flag that named the video, for errors.
    flag: String,
}

/// How much of ffmpeg's stderr is kept for an error message (its last bytes).
const FFMPEG_STDERR_TAIL: usize = 8192;

/// How a command decodes its videos: the flag that names them in errors, an optional ffmpeg
/// video filter (`fps=10`) and what to do instead when ffmpeg is missing.
#[derive(Clone, Debug)]
pub struct VideoDecode<'a> {
    pub flag: &'a str,
    pub filter: Option<String>,
    pub without_ffmpeg: &'a str,
}

/// `groco infer --input VIDEO`: no filter; without ffmpeg, pipe frames on stdin.
const INFER_VIDEO: VideoDecode<'static> = VideoDecode {
    flag: "--input",
    filter: None,
    without_ffmpeg: "pipe frames yourself: ffmpeg -i VIDEO -f image2pipe -vcodec ppm - | groco infer --input - ...",
};

/// The error for a video when the ffmpeg program is not on PATH.
fn no_ffmpeg(input: &Path, how: &VideoDecode) -> anyhow::Error {
    anyhow::anyhow!(
        "{} {}: decoding a video needs the ffmpeg program, which is not on PATH. Install it \
         (Debian/Ubuntu: apt-get install ffmpeg; Fedora: dnf install ffmpeg; macOS: brew install ffmpeg), \
         or {}",
        how.flag,
        input.display(),
        how.without_ffmpeg
    )
}

/// The `ffmpeg` executable on PATH, if any.
fn ffmpeg_on_path() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|d| d.join("ffmpeg")).find(|p| {
        use std::os::unix::fs::PermissionsExt;
        p.metadata().is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    })
}

/// Checks a video input before anything is loaded: the file exists (a URL is left to ffmpeg)
/// and the ffmpeg program is on PATH.
pub fn check_video_input(input: &Path) -> Result<()> {
    check_video(input, &INFER_VIDEO)
}

/// [`check_video_input`] for any command (`how` names the flag and the alternative).
pub fn check_video(input: &Path, how: &VideoDecode) -> Result<()> {
    let url = input.to_string_lossy().contains("://");
    if !url && !input.is_file() {
        bail!("{} {}: no such video file", how.flag, input.display());
    }
    if ffmpeg_on_path().is_none() {
        return Err(no_ffmpeg(input, how));
    }
    Ok(())
}

/// Refuses `--input -` when stdin is a terminal: frames are binary images piped in.
pub fn check_stdin_input() -> Result<()> {
    // SAFETY: isatty(3) on a file descriptor number; no memory is involved.
    if unsafe { libc::isatty(libc::STDIN_FILENO) } == 1 {
        bail!(
            "--input -: stdin is a terminal; pipe PPM or PNG frames in, e.g. \
             ffmpeg -i VIDEO -f image2pipe -vcodec ppm - | groco infer --input - ..."
        );
    }
    Ok(())
}

/// Refuses an `--out` already holding a stream's outputs (`stream.json`, `frame_*`): the frames of
/// two streams would mix (a shorter second stream leaves the first one's later frames behind).
pub fn refuse_earlier_stream(out: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(out) else { return Ok(()) };
    let mut found: Vec<String> = entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n == "stream.json" || n.starts_with("frame_"))
        .collect();
    if found.is_empty() {
        return Ok(());
    }
    found.sort();
    let n = found.len();
    found.truncate(3);
    bail!(
        "--out {} already holds the outputs of a stream ({}{}): the frames of two streams would mix; \
         give an empty or new --out, or remove them",
        out.display(),
        found.join(", "),
        if n > 3 { format!(" and {} more", n - 3) } else { String::new() }
    )
}

impl Ffmpeg {
    /// Starts `ffmpeg -i INPUT -f image2pipe -vcodec ppm -` (the program on PATH, in its own
    /// process group so that Ctrl-C reaches groco only); returns it and its stdout.
    pub fn spawn(input: &Path) -> Result<(Self, std::process::ChildStdout)> {
        Self::spawn_with(input, &INFER_VIDEO)
    }

    /// [`Ffmpeg::spawn`] with `how`'s video filter (`-vf`) and names in errors.
    pub fn spawn_with(input: &Path, how: &VideoDecode) -> Result<(Self, std::process::ChildStdout)> {
        check_video(input, how)?;
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-nostdin", "-hide_banner", "-loglevel", "error", "-i"]).arg(input);
        if let Some(filter) = &how.filter {
            cmd.args(["-vf", filter]);
        }
        cmd.args(["-f", "image2pipe", "-pix_fmt", "rgb24", "-vcodec", "ppm", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(no_ffmpeg(input, how)),
            Err(e) => return Err(e).with_context(|| format!("{} {}: starting ffmpeg", how.flag, input.display())),
        };
        let stdout = child.stdout.take().context("ffmpeg's stdout")?;
        let mut err_pipe = child.stderr.take().context("ffmpeg's stderr")?;
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let keep = Arc::clone(&stderr);
        let stderr_thread = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err_pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                let mut k = keep.lock().unwrap_or_else(|p| p.into_inner());
                k.extend_from_slice(&buf[..n]);
                if k.len() > FFMPEG_STDERR_TAIL {
                    let cut = k.len() - FFMPEG_STDERR_TAIL;
                    k.drain(..cut);
                }
            }
        });
        let (input, flag) = (input.to_owned(), how.flag.to_owned());
        Ok((Self { child, stderr, stderr_thread: Some(stderr_thread), input, flag }, stdout))
    }

    /// Waits for ffmpeg after its stdout ended: an error with its stderr when it failed.
    pub fn finish(mut self) -> Result<()> {
        let status = self.child.wait().context("waiting for ffmpeg")?;
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
        if !status.success() {
            let err = self.stderr.lock().unwrap_or_else(|p| p.into_inner());
            bail!(
                "{} {}: ffmpeg failed ({status}): {}",
                self.flag,
                self.input.display(),
                String::from_utf8_lossy(&err).trim()
            );
        }
        Ok(())
    }

    /// Stops ffmpeg (an interrupted or failed run); returns the tail of what it wrote on stderr.
    pub fn stop(mut self) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
        let err = self.stderr.lock().unwrap_or_else(|p| p.into_inner());
        String::from_utf8_lossy(&err).trim().to_owned()
    }
}

/// Reads frames on a thread into a queue of at most `capacity` decoded frames (memory bound:
/// `capacity` frames in the queue, one being read, the batch at the network). The queue ends
/// after an error (sent as its last item) or at the end of the stream.
pub fn spawn_reader<R: Read + Send + 'static>(r: R, what: &str, capacity: usize) -> Receiver<Result<Frame>> {
    let (tx, rx) = sync_channel(capacity.max(1));
    let mut reader = FrameReader::new(r, what);
    std::thread::spawn(move || loop {
        let index = reader.index;
        match reader.next_frame() {
            Ok(Some(img)) => {
                if tx.send(Ok(Frame { index, img, arrived: Instant::now() })).is_err() {
                    return;
                }
            }
            Ok(None) => return,
            Err(e) => {
                let _ = tx.send(Err(e));
                return;
            }
        }
    });
    rx
}

// ---------------------------------------------------------------------------------------------
// Ctrl-C

/// The first stop signal received (0 = none).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

/// The stop flag of a stream: SIGINT (Ctrl-C) or SIGTERM finishes the current batch, writes the
/// summary and exits with 128 + the signal; a second signal exits at once.
pub fn stop_flag() -> Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    Arc::clone(FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [libc::SIGINT, libc::SIGTERM] {
            let seen = Arc::clone(&flag);
            // SAFETY: the handler only uses atomics, write(2) and _exit(2) (async-signal-safe).
            let r = unsafe { signal_hook::low_level::register(sig, move || on_signal(sig, &seen)) };
            if let Err(e) = r {
                log::warn!("cannot handle signal {sig}: {e}; it will stop inference at once");
            }
        }
        flag
    }))
}

/// The stop signal received, if any.
pub fn stop_signal() -> Option<libc::c_int> {
    Some(STOP_SIGNAL.load(Ordering::SeqCst)).filter(|&s| s != 0)
}

fn on_signal(sig: libc::c_int, seen: &AtomicBool) {
    let write = |m: &[u8]| unsafe {
        // SAFETY: write(2) of a valid buffer to stderr.
        let _ = libc::write(libc::STDERR_FILENO, m.as_ptr().cast(), m.len());
    };
    if seen.swap(true, Ordering::SeqCst) {
        write(b"\nsecond stop signal: exiting now\n");
        signal_hook::low_level::exit(128 + sig);
    }
    let _ = STOP_SIGNAL.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
    write(b"\nstop signal: finishing the current batch of frames ...\n");
}

// ---------------------------------------------------------------------------------------------
// Statistics

/// Mean, median and 95th percentile of per-frame latencies (ms), nearest-rank percentiles.
pub fn latency_stats(ms: &[f64]) -> Option<(f64, f64, f64)> {
    if ms.is_empty() {
        return None;
    }
    let mut v = ms.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Some((v.iter().sum::<f64>() / v.len() as f64, rank(0.5), rank(0.95)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ppm(w: usize, h: usize, fill: u8) -> Vec<u8> {
        let mut v = format!("P6\n# c\n{w} {h}\n255\n").into_bytes();
        v.extend(std::iter::repeat_n(fill, w * h * 3));
        v
    }

    #[test]
    fn ppm_frames_in_a_row_and_errors_name_the_frame() {
        let mut s = ppm(3, 2, 7);
        s.extend(ppm(2, 2, 9));
        let mut r = FrameReader::new(&s[..], "stdin");
        let a = r.next_frame().unwrap().unwrap();
        assert_eq!((a.width, a.height, a.data[0]), (3, 2, 7));
        let b = r.next_frame().unwrap().unwrap();
        assert_eq!((b.width, b.height, b.data.len()), (2, 2, 12));
        assert!(r.next_frame().unwrap().is_none());
        let cut = &s[..s.len() - 5];
        let mut r = FrameReader::new(cut, "stdin");
        r.next_frame().unwrap().unwrap();
        let e = format!("{:#}", r.next_frame().unwrap_err());
        assert!(e.contains("stdin frame 1") && e.contains("truncated"), "{e}");
        let e = format!("{:#}", FrameReader::new(&b"GIF89a"[..], "stdin").next_frame().unwrap_err());
        assert!(e.contains("stdin frame 0") && e.contains("not a PPM (P6) or PNG"), "{e}");
        let e = format!("{:#}", FrameReader::new(&b"P6 99999 99999 255\n"[..], "x").next_frame().unwrap_err());
        assert!(e.contains("x frame 0") && e.contains("over the limit"), "{e}");
        let e = format!("{:#}", FrameReader::new(&b"P6 4 x"[..], "x").next_frame().unwrap_err());
        assert!(e.contains("bad height"), "{e}");
        // 16-bit samples keep their high byte.
        let mut s16 = b"P6 1 1 65535\n".to_vec();
        s16.extend([0x12, 0x34, 0xff, 0x00, 0x00, 0xff]);
        assert_eq!(FrameReader::new(&s16[..], "x").next_frame().unwrap().unwrap().data, [0x12, 0xff, 0x00]);
    }

    #[test]
    fn input_kinds_and_latency_percentiles() {
        assert_eq!(input_kind(Path::new("-")), InputKind::Stdin);
        assert_eq!(input_kind(Path::new("drive.MP4")), InputKind::Video);
        assert_eq!(input_kind(Path::new("rtsp://cam/1")), InputKind::Video);
        assert_eq!(input_kind(Path::new("img.png")), InputKind::Images);
        let ms: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(latency_stats(&ms), Some((50.5, 50.0, 95.0)));
        assert_eq!(latency_stats(&[]), None);
    }
}
