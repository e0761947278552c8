//! TensorBoard event files written without TensorFlow: TFRecord framing with masked CRC-32C and a
//! hand-encoded `tensorflow.Event` protobuf (scalars, PNG images, text-plugin strings), plus a small
//! reader of the same records so tests and the training report can read the logs back.
//!
//! Wire format (tensorboard/compat/proto/event.proto, summary.proto, tensor.proto):
//! `Event { wall_time: double = 1; step: int64 = 2; file_version: string = 3; summary: Summary = 5 }`,
//! `Summary { repeated Value value = 1 }`,
//! `Value { tag = 1; simple_value: float = 2; image: Image = 4; tensor: TensorProto = 8; metadata = 9 }`,
//! `Image { height = 1; width = 2; colorspace = 3; encoded_image_string = 4 }`.
//! Fields are written in field-number order and proto3 defaults (0, empty) are omitted, like the
//! official Python writer does, so our bytes equal its bytes for the same event.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use groco_core::geometry::Rgb8;

/// Errors of event-file writing and reading; each names the file involved.
#[derive(Debug, thiserror::Error)]
pub enum TensorBoardError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: record at byte {offset}: {what} CRC mismatch (stored {stored:#010x}, computed {computed:#010x})")]
    Crc { path: PathBuf, offset: u64, what: &'static str, stored: u32, computed: u32 },
    #[error("{path}: record at byte {offset} is truncated (needs {needed} bytes, {available} left)")]
    Truncated { path: PathBuf, offset: u64, needed: u64, available: u64 },
    #[error("{path}: record at byte {offset}: malformed Event protobuf: {reason}")]
    Decode { path: PathBuf, offset: u64, reason: String },
    #[error("image summary '{tag}': {reason}")]
    InvalidImage { tag: String, reason: String },
    #[error("image summary '{tag}': {source}")]
    Png { tag: String, source: groco_core::io::png::PngError },
}

// ---------------------------------------------------------------------------------------------
// CRC-32C (Castagnoli), reflected polynomial 0x82F63B78, table-driven.

const fn crc32c_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0x82F6_3B78 } else { c >> 1 };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

static CRC32C_TABLE: [u32; 256] = crc32c_table();

/// CRC-32C (Castagnoli) of `data`, the checksum TFRecord uses; `crc32c(b"123456789") == 0xE3069283`.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc = CRC32C_TABLE[((crc ^ b as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// TFRecord's masked CRC: `((crc >> 15) | (crc << 17)) + 0xa282ead8` (wrapping), so that CRCs of data
/// that itself contains CRCs stay well distributed.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord: u64 LE length, masked CRC of the length bytes, the data, masked CRC of the data.
pub fn encode_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// Splits TFRecord bytes into their payloads, checking both CRCs of every record; `path` names the
/// file in errors. A truncated last record is an error (the reader is strict).
pub fn decode_records<'a>(path: &Path, bytes: &'a [u8]) -> Result<Vec<(u64, &'a [u8])>, TensorBoardError> {
    let mut out = Vec::new();
    let mut pos = 0usize;
    while pos < bytes.len() {
        let offset = pos as u64;
        let left = (bytes.len() - pos) as u64;
        if left < 12 {
            return Err(TensorBoardError::Truncated { path: path.into(), offset, needed: 12, available: left });
        }
        let len_bytes = &bytes[pos..pos + 8];
        let stored = u32::from_le_bytes(bytes[pos + 8..pos + 12].try_into().expect("4 bytes"));
        let computed = masked_crc32c(len_bytes);
        if stored != computed {
            return Err(TensorBoardError::Crc { path: path.into(), offset, what: "length", stored, computed });
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes"));
        let needed = len.saturating_add(16);
        if needed > left {
            return Err(TensorBoardError::Truncated { path: path.into(), offset, needed, available: left });
        }
        let len = len as usize;
        let data = &bytes[pos + 12..pos + 12 + len];
        let stored = u32::from_le_bytes(bytes[pos + 12 + len..pos + 16 + len].try_into().expect("4 bytes"));
        let computed = masked_crc32c(data);
        if stored != computed {
            return Err(TensorBoardError::Crc { path: path.into(), offset, what: "data", stored, computed });
        }
        out.push((offset, data));
        pos += 16 + len;
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Event model.

/// An encoded image summary (`Summary.Image`): PNG bytes with their size and channel count.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageSummary {
    pub height: i32,
    pub width: i32,
    /// 1 grey, 2 grey+alpha, 3 RGB, 4 RGBA.
    pub colorspace: i32,
    pub encoded_png: Vec<u8>,
}

/// The payload of one `Summary.Value`.
#[derive(Clone, Debug, PartialEq)]
pub enum SummaryData {
    /// `simple_value`: a scalar curve point.
    Scalar(f32),
    /// `image`: a PNG shown in the Images tab.
    Image(ImageSummary),
    /// A text-plugin value: a DT_STRING tensor of shape [1] with plugin_name "text".
    Text(String),
}

/// One tagged value of an event's summary.
#[derive(Clone, Debug, PartialEq)]
pub struct SummaryValue {
    pub tag: String,
    pub data: SummaryData,
}

/// A `tensorflow.Event` restricted to what groco writes: the file-version header or a summary.
#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    /// Seconds since the Unix epoch.
    pub wall_time: f64,
    pub step: i64,
    /// `Some("brain.Event:2")` for the first event of a file.
    pub file_version: Option<String>,
    /// Summary values; values of kinds we do not decode are dropped by the reader.
    pub summary: Vec<SummaryValue>,
}

impl Event {
    /// A summary event with the given values.
    pub fn summary(wall_time: f64, step: i64, summary: Vec<SummaryValue>) -> Self {
        Event { wall_time, step, file_version: None, summary }
    }

    /// The scalar stored under `tag` in this event, if any.
    pub fn scalar(&self, tag: &str) -> Option<f32> {
        self.summary.iter().find_map(|v| match &v.data {
            SummaryData::Scalar(x) if v.tag == tag => Some(*x),
            _ => None,
        })
    }
}

/// All `(step, value)` points of scalar `tag`, in file order: the curve TensorBoard would plot.
pub fn scalar_series(events: &[Event], tag: &str) -> Vec<(i64, f32)> {
    events.iter().filter_map(|e| e.scalar(tag).map(|v| (e.step, v))).collect()
}

/// The file-version string of TensorBoard's event format 2.
pub const FILE_VERSION: &str = "brain.Event:2";

// ---------------------------------------------------------------------------------------------
// Protobuf encoding.

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, ((field as u64) << 3) | wire as u64);
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// proto3 int32/int64 field: omitted when zero, negative values as 10-byte two's complement.
fn put_int(out: &mut Vec<u8>, field: u32, v: i64) {
    if v != 0 {
        put_key(out, field, 0);
        put_varint(out, v as u64);
    }
}

fn encode_value(v: &SummaryValue) -> Vec<u8> {
    let mut out = Vec::new();
    if !v.tag.is_empty() {
        put_bytes(&mut out, 1, v.tag.as_bytes());
    }
    match &v.data {
        SummaryData::Scalar(x) => {
            // Member of the `value` oneof: written even when 0.0.
            put_key(&mut out, 2, 5);
            out.extend_from_slice(&x.to_le_bytes());
        }
        SummaryData::Image(img) => {
            let mut m = Vec::new();
            put_int(&mut m, 1, img.height as i64);
            put_int(&mut m, 2, img.width as i64);
            put_int(&mut m, 3, img.colorspace as i64);
            if !img.encoded_png.is_empty() {
                put_bytes(&mut m, 4, &img.encoded_png);
            }
            put_bytes(&mut out, 4, &m);
        }
        SummaryData::Text(s) => {
            // TensorProto { dtype: DT_STRING (7) = 1; tensor_shape = 2 { dim = 2 { size = 1 } }; string_val = 8 }
            let mut dim = Vec::new();
            put_int(&mut dim, 1, 1);
            let mut shape = Vec::new();
            put_bytes(&mut shape, 2, &dim);
            let mut tensor = Vec::new();
            put_int(&mut tensor, 1, 7);
            put_bytes(&mut tensor, 2, &shape);
            put_bytes(&mut tensor, 8, s.as_bytes());
            put_bytes(&mut out, 8, &tensor);
            // SummaryMetadata { plugin_data = 1 { plugin_name = 1: "text" } } (empty TextPluginData content).
            let mut plugin = Vec::new();
            put_bytes(&mut plugin, 1, b"text");
            let mut meta = Vec::new();
            put_bytes(&mut meta, 1, &plugin);
            put_bytes(&mut out, 9, &meta);
        }
    }
    out
}

/// Serialises an event as the official protobuf writer does (field order, proto3 defaults omitted).
pub fn encode_event(e: &Event) -> Vec<u8> {
    let mut out = Vec::new();
    if e.wall_time.to_bits() != 0 {
        put_key(&mut out, 1, 1);
        out.extend_from_slice(&e.wall_time.to_le_bytes());
    }
    put_int(&mut out, 2, e.step);
    if let Some(v) = &e.file_version {
        put_bytes(&mut out, 3, v.as_bytes());
    } else {
        let mut summary = Vec::new();
        for v in &e.summary {
            put_bytes(&mut summary, 1, &encode_value(v));
        }
        put_bytes(&mut out, 5, &summary);
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Protobuf decoding (only what `encode_event` writes; unknown fields are skipped).

enum Field<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Bytes(&'a [u8]),
    Fixed32([u8; 4]),
}

struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Fields { buf, pos: 0 }
    }

    fn varint(&mut self) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..70).step_by(7) {
            let b = *self.buf.get(self.pos).ok_or_else(|| format!("varint runs past the end at {}", self.pos))?;
            self.pos += 1;
            if shift == 63 && b > 1 {
                return Err(format!("varint overflows 64 bits at {}", self.pos - 1));
            }
            v |= ((b & 0x7f) as u64) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(format!("varint longer than 10 bytes at {}", self.pos))
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        let end =
            end.ok_or_else(|| format!("field of {n} bytes at {} runs past the end ({})", self.pos, self.buf.len()))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn next_field(&mut self) -> Result<Option<(u32, Field<'a>)>, String> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let field = (key >> 3) as u32;
        let value = match key & 7 {
            0 => Field::Varint(self.varint()?),
            1 => Field::Fixed64(self.take(8)?.try_into().expect("8 bytes")),
            2 => {
                let n = self.varint()?;
                let n = usize::try_from(n).map_err(|_| format!("length {n} too large"))?;
                Field::Bytes(self.take(n)?)
            }
            5 => Field::Fixed32(self.take(4)?.try_into().expect("4 bytes")),
            w => return Err(format!("unsupported wire type {w} for field {field}")),
        };
        Ok(Some((field, value)))
    }
}

fn utf8(b: &[u8], what: &str) -> Result<String, String> {
    String::from_utf8(b.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
}

fn decode_image(buf: &[u8]) -> Result<ImageSummary, String> {
    let mut img = ImageSummary { height: 0, width: 0, colorspace: 0, encoded_png: Vec::new() };
    let mut f = Fields::new(buf);
    while let Some((n, v)) = f.next_field()? {
        match (n, v) {
            (1, Field::Varint(x)) => img.height = x as i32,
            (2, Field::Varint(x)) => img.width = x as i32,
            (3, Field::Varint(x)) => img.colorspace = x as i32,
            (4, Field::Bytes(b)) => img.encoded_png = b.to_vec(),
            _ => {}
        }
    }
    Ok(img)
}

/// The first `string_val` of a DT_STRING TensorProto.
fn decode_string_tensor(buf: &[u8]) -> Result<Option<String>, String> {
    let mut f = Fields::new(buf);
    let (mut dtype, mut first) = (0u64, None);
    while let Some((n, v)) = f.next_field()? {
        match (n, v) {
            (1, Field::Varint(x)) => dtype = x,
            (8, Field::Bytes(b)) if first.is_none() => first = Some(utf8(b, "text tensor")?),
            _ => {}
        }
    }
    Ok(if dtype == 7 { first } else { None })
}

fn decode_plugin_name(meta: &[u8]) -> Result<Option<String>, String> {
    let mut f = Fields::new(meta);
    while let Some((n, v)) = f.next_field()? {
        if let (1, Field::Bytes(plugin)) = (n, v) {
            let mut g = Fields::new(plugin);
            while let Some((m, w)) = g.next_field()? {
                if let (1, Field::Bytes(name)) = (m, w) {
                    return Ok(Some(utf8(name, "plugin name")?));
                }
            }
        }
    }
    Ok(None)
}

fn decode_value(buf: &[u8]) -> Result<Option<SummaryValue>, String> {
    let mut f = Fields::new(buf);
    let (mut tag, mut data, mut text, mut plugin) = (String::new(), None, None, None);
    while let Some((n, v)) = f.next_field()? {
        match (n, v) {
            (1, Field::Bytes(b)) => tag = utf8(b, "tag")?,
            (2, Field::Fixed32(b)) => data = Some(SummaryData::Scalar(f32::from_le_bytes(b))),
            (4, Field::Bytes(b)) => data = Some(SummaryData::Image(decode_image(b)?)),
            (8, Field::Bytes(b)) => text = decode_string_tensor(b)?,
            (9, Field::Bytes(b)) => plugin = decode_plugin_name(b)?,
            _ => {}
        }
    }
    if data.is_none() && plugin.as_deref() == Some("text") {
        data = text.map(SummaryData::Text);
    }
    Ok(data.map(|data| SummaryValue { tag, data }))
}

/// Parses one serialised `tensorflow.Event` (the inverse of [`encode_event`] for groco's events).
pub fn decode_event(buf: &[u8]) -> Result<Event, String> {
    let mut e = Event { wall_time: 0.0, step: 0, file_version: None, summary: Vec::new() };
    let mut f = Fields::new(buf);
    while let Some((n, v)) = f.next_field()? {
        match (n, v) {
            (1, Field::Fixed64(b)) => e.wall_time = f64::from_le_bytes(b),
            (2, Field::Varint(x)) => e.step = x as i64,
            (3, Field::Bytes(b)) => e.file_version = Some(utf8(b, "file_version")?),
            (5, Field::Bytes(b)) => {
                let mut s = Fields::new(b);
                while let Some((m, w)) = s.next_field()? {
                    if let (1, Field::Bytes(vb)) = (m, w) {
                        e.summary.extend(decode_value(vb)?);
                    }
                }
            }
            _ => {}
        }
    }
    Ok(e)
}

/// Reads every event of an event file, checking the CRCs of every record.
pub fn read_events(path: &Path) -> Result<Vec<Event>, TensorBoardError> {
    let bytes = std::fs::read(path).map_err(|source| TensorBoardError::Io { path: path.into(), source })?;
    decode_records(path, &bytes)?
        .into_iter()
        .map(|(offset, data)| {
            decode_event(data).map_err(|reason| TensorBoardError::Decode { path: path.into(), offset, reason })
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Writer.

/// Seconds since the Unix epoch as TensorBoard's `wall_time`.
pub fn wall_time_now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

fn hostname() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let clean: String =
        raw.trim().chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    if clean.is_empty() {
        "localhost".into()
    } else {
        clean
    }
}

/// Appends events to `<log_dir>/events.out.tfevents.<unix secs>.<hostname>.groco`, which TensorBoard
/// picks up live (`tensorboard --logdir <log_dir>`). Buffered: call [`flush`](Self::flush) to make
/// records visible; dropping the writer flushes too.
pub struct TensorBoardWriter {
    path: PathBuf,
    file: BufWriter<File>,
}

impl TensorBoardWriter {
    /// Creates the log directory and a new event file, and writes the `brain.Event:2` header event.
    /// If a file of that name exists (two writers in one second), `.1`, `.2`, … is inserted before `.groco`.
    pub fn create(log_dir: &Path) -> Result<Self, TensorBoardError> {
        std::fs::create_dir_all(log_dir).map_err(|source| TensorBoardError::Io { path: log_dir.into(), source })?;
        let now = wall_time_now();
        let base = format!("events.out.tfevents.{:010}.{}", now as u64, hostname());
        let mut n = 0u32;
        let (path, file) = loop {
            let name = if n == 0 { format!("{base}.groco") } else { format!("{base}.{n}.groco") };
            let path = log_dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(f) => break (path, f),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 1000 => n += 1,
                Err(source) => return Err(TensorBoardError::Io { path, source }),
            }
        };
        let mut w = TensorBoardWriter { path, file: BufWriter::new(file) };
        w.add_event(&Event { wall_time: now, step: 0, file_version: Some(FILE_VERSION.into()), summary: vec![] })?;
        w.flush()?;
        Ok(w)
    }

    /// The event file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one event as a TFRecord (buffered).
    pub fn add_event(&mut self, e: &Event) -> Result<(), TensorBoardError> {
        let rec = encode_record(&encode_event(e));
        self.file.write_all(&rec).map_err(|source| TensorBoardError::Io { path: self.path.clone(), source })
    }

    /// One scalar curve point, stamped with the current wall time.
    pub fn add_scalar(&mut self, tag: &str, step: i64, value: f32) -> Result<(), TensorBoardError> {
        self.add_scalars(step, &[(tag, value)])
    }

    /// Several scalars of one step in a single event.
    pub fn add_scalars(&mut self, step: i64, values: &[(&str, f32)]) -> Result<(), TensorBoardError> {
        let summary =
            values.iter().map(|&(tag, v)| SummaryValue { tag: tag.into(), data: SummaryData::Scalar(v) }).collect();
        self.add_event(&Event::summary(wall_time_now(), step, summary))
    }

    /// An already-encoded PNG of `width`×`height` with `channels` ∈ {1, 2, 3, 4} for the Images tab.
    pub fn add_image_png(
        &mut self,
        tag: &str,
        step: i64,
        png_bytes: &[u8],
        width: usize,
        height: usize,
        channels: usize,
    ) -> Result<(), TensorBoardError> {
        let bad = |reason: String| TensorBoardError::InvalidImage { tag: tag.into(), reason };
        if !(1..=4).contains(&channels) {
            return Err(bad(format!("channels must be 1..=4, got {channels}")));
        }
        if width == 0 || height == 0 || width > i32::MAX as usize || height > i32::MAX as usize {
            return Err(bad(format!("invalid size {width}x{height}")));
        }
        if !png_bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
            return Err(bad("bytes do not start with the PNG signature".into()));
        }
        let img = ImageSummary {
            height: height as i32,
            width: width as i32,
            colorspace: channels as i32,
            encoded_png: png_bytes.to_vec(),
        };
        let summary = vec![SummaryValue { tag: tag.into(), data: SummaryData::Image(img) }];
        self.add_event(&Event::summary(wall_time_now(), step, summary))
    }

    /// Encodes an RGB8 image as PNG and logs it (see [`add_image_png`](Self::add_image_png)).
    pub fn add_image_rgb8(&mut self, tag: &str, step: i64, img: &Rgb8) -> Result<(), TensorBoardError> {
        let png = groco_core::io::png::encode_rgb8_png(Path::new(tag), img.width, img.height, &img.data)
            .map_err(|source| TensorBoardError::Png { tag: tag.into(), source })?;
        self.add_image_png(tag, step, &png, img.width, img.height, 3)
    }

    /// A string for the Text tab (text plugin; rendered as Markdown by TensorBoard).
    pub fn add_text(&mut self, tag: &str, step: i64, text: &str) -> Result<(), TensorBoardError> {
        let summary = vec![SummaryValue { tag: tag.into(), data: SummaryData::Text(text.into()) }];
        self.add_event(&Event::summary(wall_time_now(), step, summary))
    }

    /// Pushes buffered records to the file so a running TensorBoard sees them.
    pub fn flush(&mut self) -> Result<(), TensorBoardError> {
        self.file.flush().map_err(|source| TensorBoardError::Io { path: self.path.clone(), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_step_and_zero_scalar_round_trip() {
        let e = Event::summary(0.0, -3, vec![SummaryValue { tag: "z".into(), data: SummaryData::Scalar(0.0) }]);
        let bytes = encode_event(&e);
        assert_eq!(decode_event(&bytes).unwrap(), e);
    }

    #[test]
    fn decoder_rejects_truncated_protobuf() {
        let e = Event::summary(1.0, 5, vec![SummaryValue { tag: "abc".into(), data: SummaryData::Scalar(1.0) }]);
        let bytes = encode_event(&e);
        assert!(decode_event(&bytes[..bytes.len() - 2]).is_err());
    }
}
