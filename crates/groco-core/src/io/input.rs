//! Opening a user's input file safely: only regular files (after following links), so that a FIFO
//! named `x.png` cannot hang a reader and a link to `/dev/zero` cannot feed it without end; and
//! whole-file reads bounded by what the format can legitimately hold.
//!
//! Errors are [`std::io::Error`]s (kind `InvalidInput` / `InvalidData`) whose text says what is
//! wrong; every reader wraps them with the file's path, as it does any other I/O error.

use std::fs::File;
use std::io::{Error, ErrorKind, Read};
use std::path::{Path, PathBuf};

/// What a non-regular file is, for the error message.
fn kind_of(t: std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a named pipe (FIFO)";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

fn not_regular(t: std::fs::FileType) -> Error {
    Error::new(ErrorKind::InvalidInput, format!("not a regular file: it is {}", kind_of(t)))
}

/// Opens `path` for reading if it is a regular file after following links; refuses FIFOs,
/// devices, sockets and directories before opening them (opening a FIFO would block).
pub fn open_regular(path: &Path) -> std::io::Result<File> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(not_regular(meta.file_type()));
    }
    let file = File::open(path)?;
    // The same check on what was opened, in case the path changed in between.
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(not_regular(meta.file_type()));
    }
    Ok(file)
}

/// Reads a whole regular file of at most `max_bytes` (checked on its size before reading, and
/// while reading in case it grows); `what` names the kind of file in the error.
pub fn read_bounded(path: &Path, max_bytes: u64, what: &str) -> std::io::Result<Vec<u8>> {
    let file = open_regular(path)?;
    let len = file.metadata()?.len();
    let too_large =
        |n: u64| Error::new(ErrorKind::InvalidData, format!("{n} bytes is over the {max_bytes}-byte limit for {what}"));
    if len > max_bytes {
        return Err(too_large(len));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// [`read_bounded`] for UTF-8 text.
pub fn read_text_bounded(path: &Path, max_bytes: u64, what: &str) -> std::io::Result<String> {
    String::from_utf8(read_bounded(path, max_bytes, what)?)
        .map_err(|e| Error::new(ErrorKind::InvalidData, format!("{what} is not UTF-8 text: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_what_is_not_a_regular_file() {
        let dir = tempfile::tempdir().unwrap();
        let e = open_regular(dir.path()).unwrap_err().to_string();
        assert!(e.contains("directory"), "{e}");
        let f = dir.path().join("f.txt");
        std::fs::write(&f, "12345").unwrap();
        assert_eq!(read_text_bounded(&f, 5, "a test file").unwrap(), "12345");
        let e = read_bounded(&f, 4, "a test file").unwrap_err().to_string();
        assert!(e.contains("5 bytes is over the 4-byte limit for a test file"), "{e}");
        std::fs::write(&f, [0xff, 0xfe]).unwrap();
        assert!(read_text_bounded(&f, 5, "text").unwrap_err().to_string().contains("UTF-8"));
        #[cfg(unix)]
        {
            let link = dir.path().join("zero.bin");
            std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
            let e = open_regular(&link).unwrap_err().to_string();
            assert!(e.contains("character device"), "{e}");
            let fifo = dir.path().join("x.png");
            assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
            let e = open_regular(&fifo).unwrap_err().to_string();
            assert!(e.contains("FIFO"), "{e}");
        }
    }
}

/// `path` absolute with `.` and `..` resolved, not requiring it to exist: each `..` applies to the
/// real (symlink-resolved) directory so far and the longest existing prefix is canonicalised. What
/// `--force` and "`--out` inside `--input`" checks compare, so `.`, `DIR/..` and links are seen through.
pub fn resolve_path(path: &Path) -> std::io::Result<PathBuf> {
    let abs = if path.is_absolute() { path.to_path_buf() } else { std::env::current_dir()?.join(path) };
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                if let Ok(real) = out.canonicalize() {
                    out = real;
                }
                out.pop();
            }
            _ => out.push(c.as_os_str()),
        }
    }
    let (mut base, mut rest) = (out.clone(), Vec::new());
    loop {
        if let Ok(mut real) = base.canonicalize() {
            real.extend(rest.iter().rev());
            return Ok(real);
        }
        match (base.file_name().map(|n| n.to_os_string()), base.parent().map(Path::to_path_buf)) {
            (Some(name), Some(parent)) => {
                rest.push(name);
                base = parent;
            }
            _ => return Ok(out),
        }
    }
}
