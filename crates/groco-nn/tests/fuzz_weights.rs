//! Fuzzing the weights-file reader (issue #19: a fuzz harness for every parser a user's file
//! reaches): a small valid safetensors file, mutated byte-wise, truncated, with its header length
//! and header numbers (shapes, data offsets) inflated, is read by `read_metadata` and `load` into
//! a VarStore of the same layout. Either may fail — with the file named — but never panic.
//! A seeded generator (no proptest in this crate) keeps every case reproducible.

use std::path::Path;

use groco_nn::weights::{load_var_store, read_metadata, save_var_store, Metadata};
use tch::nn::VarStore;
use tch::Device;

/// xorshift64*: a small reproducible generator for the mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// A VarStore with a few tensors of different shapes.
fn var_store() -> VarStore {
    let vs = VarStore::new(Device::Cpu);
    let root = vs.root();
    let _ = (&root / "conv").var("weight", &[4, 3, 3, 3], tch::nn::Init::Const(0.5));
    let _ = (&root / "conv").var("bias", &[4], tch::nn::Init::Const(-1.0));
    let _ = (&root / "bn").var("running_mean", &[4], tch::nn::Init::Const(0.0));
    let _ = (&root / "fc").var("weight", &[2, 8], tch::nn::Init::Const(0.25));
    vs
}

/// The decimal numbers of the header (shapes, data offsets) and where they are.
fn header_numbers(b: &[u8], header_end: usize) -> Vec<(usize, usize)> {
    let mut out = vec![];
    let mut i = 8;
    while i < header_end {
        if b[i].is_ascii_digit() {
            let s = i;
            while i < header_end && b[i].is_ascii_digit() {
                i += 1;
            }
            out.push((s, i));
        } else {
            i += 1;
        }
    }
    out
}

const INFLATED: [&str; 8] = [
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "4294967296",
    "1000000000000",
    "0",
    "99999999",
    "340282366920938463463374607431768211456",
];

/// Reads `bytes` as a weights file both ways; an error must name the file.
fn read_both(path: &Path, bytes: &[u8], case: usize) {
    std::fs::write(path, bytes).unwrap();
    let name = path.display().to_string();
    if let Err(e) = read_metadata(path) {
        assert!(e.to_string().contains(&name), "case {case}: read_metadata: {e}");
    }
    let vs = var_store();
    if let Err(e) = load_var_store(path, &vs) {
        // Format and key/shape errors name the file; a libtorch error names the tensor's fault.
        let msg = e.to_string();
        assert!(msg.contains(&name) || msg.starts_with("libtorch error"), "case {case}: load: {msg}");
    }
}

#[test]
fn weights_reader_never_panics_on_mutated_files() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.safetensors");
    let meta: Metadata = [("config".to_string(), "[model]\nkind = \"groco\"\n".to_string())].into_iter().collect();
    save_var_store(&good, &var_store(), &meta).unwrap();
    let base = std::fs::read(&good).unwrap();
    let header_len = u64::from_le_bytes(base[..8].try_into().unwrap()) as usize;
    let header_end = 8 + header_len;
    // The unmutated file loads.
    load_var_store(&good, &var_store()).unwrap();
    assert_eq!(read_metadata(&good).unwrap(), meta);

    let path = dir.path().join("fuzz.safetensors");
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let numbers = header_numbers(&base, header_end);
    assert!(!numbers.is_empty());
    for case in 0..600 {
        let mut b = base.clone();
        match case % 6 {
            // Byte edits anywhere in the header (length field included).
            0 | 1 => {
                for _ in 0..1 + rng.below(4) {
                    let i = rng.below(header_end);
                    b[i] = rng.next() as u8;
                }
            }
            // A header number (a shape entry, a data offset) inflated.
            2 | 3 => {
                let (s, e) = numbers[rng.below(numbers.len())];
                let with = INFLATED[rng.below(INFLATED.len())];
                b.splice(s..e, with.bytes());
                // Keep the length field consistent half the time, so that the JSON is parsed.
                if case % 6 == 2 {
                    let new_len = header_len + with.len() - (e - s);
                    b[..8].copy_from_slice(&(new_len as u64).to_le_bytes());
                }
            }
            // Truncated anywhere.
            4 => b.truncate(rng.below(b.len())),
            // The header length field set to a huge or off-by-some value.
            _ => {
                let n = [u64::MAX, 1 << 62, header_len as u64 + 1, header_len as u64 - 1, 0, 100_000_001][rng.below(6)];
                b[..8].copy_from_slice(&n.to_le_bytes());
            }
        }
        read_both(&path, &b, case);
    }
}
