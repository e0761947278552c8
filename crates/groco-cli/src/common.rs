//! Helpers shared by the subcommands: checks of image sizes, one-line summaries of depth maps,
//! value parsers of numeric flags, the non-finite prediction rule and safe output directories.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// Checks an output size: both positive.
pub fn check_size(width: usize, height: usize) -> Result<()> {
    groco_core::check_image_size(width, height, "--width x --height")?;
    if width == 0 || height == 0 {
        bail!("--width and --height must be positive, got {width}x{height}");
    }
    Ok(())
}

/// Checks a network input size: both positive multiples of 32 (the encoder's five halvings).
pub fn check_network_size(width: usize, height: usize) -> Result<()> {
    groco_core::check_image_size(width, height, "--width x --height")?;
    if height == 0 || width == 0 || !height.is_multiple_of(32) || !width.is_multiple_of(32) {
        bail!("--width {width} / --height {height}: both must be positive multiples of 32");
    }
    Ok(())
}

/// Prints a one-line summary of a depth map.
pub fn describe(name: &str, map: &groco_core::DepthMap) -> String {
    let valid: Vec<f32> = map.data_m.iter().copied().filter(|&d| d > 0.0).collect();
    if valid.is_empty() {
        return format!("{name}: {}x{}, no valid pixel", map.width, map.height);
    }
    let min = valid.iter().copied().fold(f32::INFINITY, f32::min);
    let max = valid.iter().copied().fold(0f32, f32::max);
    format!(
        "{name}: {}x{}, {} valid pixels ({:.1}%), {:.3}..{:.3} m",
        map.width,
        map.height,
        valid.len(),
        100.0 * valid.len() as f64 / map.data_m.len() as f64,
        min,
        max
    )
}

// ---------------------------------------------------------------------------------------------
// Value parsers of numeric flags: clap prints "invalid value 'X' for '--flag <F>': <reason>", so
// each error says what was expected and repeats the value.

/// Parses a float, naming the value when it is not one.
fn parse_f64(s: &str) -> Result<f64, String> {
    s.trim().parse::<f64>().map_err(|_| format!("expected a number, got '{s}'"))
}

/// A finite number (no `nan`, `inf`).
pub fn finite_f64(s: &str) -> Result<f64, String> {
    let v = parse_f64(s)?;
    if !v.is_finite() {
        return Err(format!("expected a finite number, got '{s}'"));
    }
    Ok(v)
}

/// A finite number above 0.
pub fn positive_f64(s: &str) -> Result<f64, String> {
    let v = parse_f64(s)?;
    if !v.is_finite() || v <= 0.0 {
        return Err(format!("expected a finite number above 0, got '{s}'"));
    }
    Ok(v)
}

/// A finite number at least 0.
#[allow(dead_code)] // for flags where 0 is legal (train's); kept with the others for one API
pub fn non_negative_f64(s: &str) -> Result<f64, String> {
    let v = parse_f64(s)?;
    if !v.is_finite() || v < 0.0 {
        return Err(format!("expected a finite number at least 0, got '{s}'"));
    }
    Ok(v)
}

/// A number in [0, 1] (a fraction).
pub fn unit_interval_f64(s: &str) -> Result<f64, String> {
    let v = parse_f64(s)?;
    if !(0.0..=1.0).contains(&v) {
        return Err(format!("expected a number in [0, 1], got '{s}'"));
    }
    Ok(v)
}

/// An integer at least 1 (counts that must not be zero: batch sizes, drives).
pub fn positive_usize(s: &str) -> Result<usize, String> {
    let v: usize = s.trim().parse().map_err(|_| format!("expected a whole number at least 1, got '{s}'"))?;
    if v == 0 {
        return Err(format!("expected a whole number at least 1, got '{s}'"));
    }
    Ok(v)
}

// ---------------------------------------------------------------------------------------------
// Non-finite predictions.

/// The largest fraction of non-finite pixels a prediction may have and still be written (as 0 =
/// no depth, with a counted warning); above it the prediction is an error. 0.1 %.
pub const MAX_NON_FINITE_FRACTION: f64 = 1e-3;

/// Replaces the non-finite values of `data` by 0 (no value) and returns how many there were, or
/// an error naming `what` when more than [`MAX_NON_FINITE_FRACTION`] of them are not finite.
pub fn zero_non_finite(what: &str, data: &mut [f32]) -> Result<usize> {
    let bad = data.iter().filter(|v| !v.is_finite()).count();
    if bad == 0 {
        return Ok(0);
    }
    let fraction = bad as f64 / data.len().max(1) as f64;
    if fraction > MAX_NON_FINITE_FRACTION {
        bail!(
            "{what}: the prediction is not finite (NaN or infinite) at {bad} of {} pixels ({:.2}%, more than {}%): \
             the weights are broken (a diverged training?)",
            data.len(),
            100.0 * fraction,
            100.0 * MAX_NON_FINITE_FRACTION
        );
    }
    data.iter_mut().filter(|v| !v.is_finite()).for_each(|v| *v = 0.0);
    Ok(bad)
}

// ---------------------------------------------------------------------------------------------
// Output directories: resolved paths, what `--force` may replace, and staged (temp + rename) trees.

/// `path` made absolute and free of `.` and `..` without requiring it to exist
/// ([`groco_core::io::resolve_path`]).
pub fn resolve_path(path: &Path) -> Result<PathBuf> {
    groco_core::io::resolve_path(path).with_context(|| format!("resolving {}", path.display()))
}

/// Refuses an output directory that `--force` must never replace: `/`, the home directory, or one
/// that holds the current working directory. `target` must be resolved ([`resolve_path`]).
pub fn refuse_protected(flag: &str, target: &Path) -> Result<()> {
    if target.parent().is_none() {
        bail!("{flag} {}: refusing to replace the root directory", target.display());
    }
    if let Some(home) = std::env::var_os("HOME").map(PathBuf::from).and_then(|h| h.canonicalize().ok()) {
        if home == target {
            bail!("{flag} {}: refusing to replace the home directory", target.display());
        }
    }
    if let Ok(cwd) = std::env::current_dir().and_then(|c| c.canonicalize()) {
        if cwd.starts_with(target) {
            bail!(
                "{flag} {}: refusing to replace a directory that holds the current directory ({})",
                target.display(),
                cwd.display()
            );
        }
    }
    Ok(())
}

/// A directory of outputs written into a hidden temporary sibling (`.NAME.partial-PID`) and
/// renamed into place by [`StagedDir::commit`], so that an existing target is replaced whole and a
/// failed run leaves neither a torn target nor (dropped uncommitted) the temporary tree.
pub struct StagedDir {
    target: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Stages `target` (the value of `flag`). An existing non-empty target is refused unless
    /// `force`, and even then unless every entry is one groco writes there (`is_ours(entry)`,
    /// `what` names them in the error); `/`, the home directory and a directory holding
    /// the current one are never replaced. Prints what `--force` will replace. Temporary trees of
    /// earlier runs of the same target whose process is gone are removed.
    pub fn begin(flag: &str, target: &Path, force: bool, what: &str, is_ours: &dyn Fn(&Path) -> bool) -> Result<Self> {
        let target = resolve_path(target)?;
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .with_context(|| format!("{flag} {}: not a directory path", target.display()))?;
        let parent = target.parent().expect("a path with a file name has a parent").to_path_buf();
        if target.exists() {
            if !target.is_dir() {
                bail!("{flag} {}: exists and is not a directory", target.display());
            }
            let entries = dir_entries(&target)?;
            if !entries.is_empty() {
                if !force {
                    bail!("{flag} {}: exists and is not empty (use --force to replace its {what})", target.display());
                }
                refuse_protected(flag, &target)?;
                let foreign: Vec<&str> =
                    entries.iter().filter(|(n, _)| !is_ours(&target.join(n))).map(|(n, _)| n.as_str()).collect();
                if !foreign.is_empty() {
                    bail!(
                        "{flag} {}: --force replaces only a directory of {what}, but it also holds {}; \
                         move them or choose another {flag}",
                        target.display(),
                        list_names(&foreign)
                    );
                }
                eprintln!("--force: replacing {} ({} entries, all {what})", target.display(), entries.len());
            }
        }
        std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
        remove_stale_partials(&parent, &name);
        let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
        }
        std::fs::create_dir(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        Ok(Self { target, tmp, committed: false })
    }

    /// Where to write the outputs (the temporary tree).
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// The resolved target.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Moves the finished tree into place: into an empty (or absent) target entry by entry or
    /// whole, else replacing the (checked) earlier target whole.
    pub fn commit(mut self) -> Result<PathBuf> {
        let target = self.target.clone();
        if target.is_dir() && dir_entries(&target)?.is_empty() {
            // Kept (it may be the current directory): the finished entries are moved into it.
            for (name, _) in dir_entries(&self.tmp)? {
                let (from, to) = (self.tmp.join(&name), target.join(&name));
                std::fs::rename(&from, &to)
                    .with_context(|| format!("renaming {} to {}", from.display(), to.display()))?;
            }
            self.committed = true;
            let _ = std::fs::remove_dir(&self.tmp);
            return Ok(target);
        }
        let old = self.tmp.with_file_name(format!(
            ".{}.old-{}",
            target.file_name().expect("checked in begin").to_string_lossy(),
            std::process::id()
        ));
        let had_old = target.exists();
        if had_old {
            std::fs::rename(&target, &old).with_context(|| format!("moving the earlier {} aside", target.display()))?;
        }
        if let Err(e) = std::fs::rename(&self.tmp, &target) {
            if had_old {
                let _ = std::fs::rename(&old, &target);
            }
            return Err(e).with_context(|| format!("renaming {} to {}", self.tmp.display(), target.display()));
        }
        self.committed = true;
        if had_old {
            std::fs::remove_dir_all(&old).with_context(|| format!("removing the earlier {}", old.display()))?;
        }
        Ok(target)
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// The entries of a directory: (name, is a directory), sorted.
pub fn dir_entries(dir: &Path) -> Result<Vec<(String, bool)>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let e = e.with_context(|| format!("reading {}", dir.display()))?;
        let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
        v.push((e.file_name().to_string_lossy().into_owned(), is_dir));
    }
    v.sort();
    Ok(v)
}

/// Up to five names, then how many more.
fn list_names(names: &[&str]) -> String {
    let mut s = names.iter().take(5).map(|n| format!("'{n}'")).collect::<Vec<_>>().join(", ");
    if names.len() > 5 {
        s.push_str(&format!(" and {} more", names.len() - 5));
    }
    s
}

/// Whether process `pid` is alive (Linux: `/proc/PID`; elsewhere assumed alive, so kept).
pub fn process_alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    let proc = Path::new("/proc");
    !proc.is_dir() || proc.join(pid.to_string()).exists()
}

/// Removes `.NAME.partial-PID` and `.NAME.old-PID` trees in `parent` left by runs whose process is
/// gone (killed before they could clean up). Failures are warned about, not fatal.
pub fn remove_stale_partials(parent: &Path, name: &str) {
    let Ok(rd) = std::fs::read_dir(parent) else { return };
    for e in rd.flatten() {
        let file = e.file_name().to_string_lossy().into_owned();
        let pid = [".partial-", ".old-"]
            .iter()
            .find_map(|tag| file.strip_prefix(&format!(".{name}{tag}")))
            .and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid {
            if pid != std::process::id() && !process_alive(pid) {
                let p = e.path();
                match std::fs::remove_dir_all(&p) {
                    Ok(()) => eprintln!("removed {} (left by an interrupted run, process {pid})", p.display()),
                    Err(err) => eprintln!("warning: could not remove {}: {err}", p.display()),
                }
            }
        }
    }
}

/// Refuses an output directory equal to or inside an input directory (after resolving both):
/// the next run would read its own outputs as inputs.
pub fn refuse_out_inside_input(out_flag: &str, out: &Path, in_flag: &str, input: &Path) -> Result<()> {
    if !input.is_dir() {
        return Ok(());
    }
    let (o, i) = (resolve_path(out)?, resolve_path(input)?);
    if o.starts_with(&i) {
        bail!(
            "{out_flag} {} is {} {in_flag} {}: the outputs would be read as inputs next time; choose another {out_flag}",
            out.display(),
            if o == i { "the same directory as" } else { "inside" },
            input.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_parsers_name_the_value() {
        assert_eq!(finite_f64("-1.5"), Ok(-1.5));
        assert_eq!(finite_f64("nan").unwrap_err(), "expected a finite number, got 'nan'");
        assert_eq!(finite_f64("x").unwrap_err(), "expected a number, got 'x'");
        assert!(positive_f64("0").unwrap_err().contains("above 0, got '0'"));
        assert!(positive_f64("inf").unwrap_err().contains("'inf'"));
        assert_eq!(non_negative_f64("0"), Ok(0.0));
        assert!(non_negative_f64("-1e-9").unwrap_err().contains("'-1e-9'"));
        assert_eq!(unit_interval_f64("1"), Ok(1.0));
        assert!(unit_interval_f64("1.01").unwrap_err().contains("[0, 1], got '1.01'"));
        assert!(unit_interval_f64("nan").unwrap_err().contains("[0, 1], got 'nan'"));
        assert_eq!(positive_usize("3"), Ok(3));
        assert!(positive_usize("0").unwrap_err().contains("'0'"));
    }

    #[test]
    fn a_few_non_finite_pixels_are_zeroed_and_counted_more_are_an_error() {
        let mut v = vec![1.0f32; 2000];
        v[3] = f32::NAN;
        v[7] = f32::INFINITY;
        assert_eq!(zero_non_finite("img.png", &mut v).unwrap(), 2);
        assert_eq!((v[3], v[7]), (0.0, 0.0));
        assert_eq!(zero_non_finite("img.png", &mut v).unwrap(), 0);
        v[..3].fill(f32::NAN);
        let e = zero_non_finite("img.png", &mut v).unwrap_err().to_string();
        assert!(e.starts_with("img.png: the prediction is not finite") && e.contains("3 of 2000"), "{e}");
    }

    #[test]
    fn staged_dirs_replace_only_their_own_entries_and_clean_up() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().canonicalize().unwrap();
        let target = root.join("a/../out");
        let ours = |p: &Path| p.extension().is_some_and(|e| e == "npy");
        let st = StagedDir::begin("--out", &target, false, "maps", &ours).unwrap();
        std::fs::write(st.path().join("1.npy"), "x").unwrap();
        assert_eq!(st.commit().unwrap(), root.join("out"));
        // Non-empty: refused without force; with force replaced whole; a dropped stage leaves nothing.
        assert!(StagedDir::begin("--out", &target, false, "maps", &ours).is_err());
        let st = StagedDir::begin("--out", &target, true, "maps", &ours).unwrap();
        std::fs::write(st.path().join("2.npy"), "y").unwrap();
        st.commit().unwrap();
        assert_eq!(dir_entries(&root.join("out")).unwrap(), [("2.npy".to_string(), false)]);
        drop(StagedDir::begin("--out", &target, true, "maps", &ours).unwrap());
        assert_eq!(dir_entries(&root).unwrap(), [("out".to_string(), true)]);
        std::fs::write(root.join("out/mine.txt"), "z").unwrap();
        let e = StagedDir::begin("--out", &target, true, "maps", &ours).err().unwrap().to_string();
        assert!(e.contains("'mine.txt'"), "{e}");
    }
}
