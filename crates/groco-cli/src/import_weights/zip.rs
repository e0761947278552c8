//! The records of a `torch.save` zip archive (PyTorch >= 1.6), read with the `zip` crate: PyTorch's
//! writer stores every record uncompressed, so only stored entries are accepted and each record
//! is a byte range of the file (nothing is decompressed or copied).

use std::collections::HashMap;
use std::io::Cursor;
use std::ops::Range;

/// The largest number of entries read from a central directory (a state_dict has one per tensor).
const MAX_ENTRIES: usize = 1 << 20;

/// Name → byte range of the record's data in the archive.
#[derive(Debug)]
pub struct ZipRecords {
    pub records: HashMap<String, Range<usize>>,
}

/// Reads the archive's directory; every record must be stored (method 0) and lie inside `b`.
pub fn read(b: &[u8]) -> Result<ZipRecords, String> {
    let mut archive = ::zip::ZipArchive::new(Cursor::new(b)).map_err(|e| format!("not a readable zip archive: {e}"))?;
    if archive.len() > MAX_ENTRIES {
        return Err(format!("{} zip entries (at most {MAX_ENTRIES} read)", archive.len()));
    }
    let mut records = HashMap::with_capacity(archive.len());
    for i in 0..archive.len() {
        let entry = archive.by_index_raw(i).map_err(|e| format!("zip entry {i}: {e} (corrupt or truncated file)"))?;
        let name = entry.name().to_string();
        if entry.compression() != ::zip::CompressionMethod::Stored || entry.compressed_size() != entry.size() {
            return Err(format!(
                "record {name:?} is compressed ({}): not written by torch.save, which stores records",
                entry.compression()
            ));
        }
        let start = usize::try_from(entry.data_start()).map_err(|_| format!("record {name:?}: offset too large"))?;
        let end = usize::try_from(entry.size())
            .ok()
            .and_then(|n| start.checked_add(n))
            .filter(|&e| e <= b.len())
            .ok_or_else(|| {
                format!(
                    "record {name:?} ({} bytes at byte {start}) ends past the end of the file (truncated?)",
                    entry.size()
                )
            })?;
        records.insert(name, start..end);
    }
    Ok(ZipRecords { records })
}
