//! `scripts/install.sh` (issue #18): groco installed into a prefix with the libtorch libraries it
//! loads and an `$ORIGIN`-relative RUNPATH keeps working when the prefix is moved, without
//! LD_LIBRARY_PATH and without loading anything from the checkout's libtorch; the script's errors.
//!
//! The checkout's `.libtorch` cannot be moved away during a test (other tests use it), so the
//! independence is shown the other way round: the installed prefix is moved (renamed), and the
//! dynamic loader's own trace (`LD_DEBUG=libs`) and `ldd` must name only libraries under the
//! moved prefix (or the system's), never the checkout's torch.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The paths the checkout's libtorch is reached by: `<repo>/.libtorch` (a symlink) and the
/// directory holding the torch wheel it points into (its site-packages, with nvidia/*).
fn checkout_torch_paths() -> Vec<String> {
    let link = repo().join(".libtorch");
    let real = link.canonicalize().expect("the checkout's .libtorch (run scripts/setup.sh)");
    vec![s(&link).to_owned(), s(real.parent().unwrap()).to_owned()]
}

fn install(args: &[&str]) -> Output {
    Command::new("bash")
        .arg(repo().join("scripts/install.sh"))
        .args(args)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("running bash scripts/install.sh")
}

fn text(o: &Output) -> String {
    format!("stdout:\n{}\nstderr:\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// `--binary` this test's groco into `prefix` (CPU only: the CUDA backend is several GB).
fn install_cpu(prefix: &Path) {
    let o = install(&["--cpu-only", "--binary", env!("CARGO_BIN_EXE_groco"), s(prefix)]);
    assert!(o.status.success(), "install.sh failed:\n{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("[install] installed"), "{}", text(&o));
}

fn runpath(bin: &Path) -> String {
    let o = Command::new("python3")
        .arg(repo().join("scripts/set_origin_runpath.py"))
        .arg("--print")
        .arg(bin)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    String::from_utf8_lossy(&o.stdout).trim().to_owned()
}

/// Runs `exe args` with the dynamic loader's trace on (`LD_DEBUG=libs`), LD_LIBRARY_PATH unset,
/// in `cwd`; returns the output and the paths of the libraries it initialised.
fn traced(exe: &Path, args: &[&str], cwd: &Path) -> (Output, Vec<String>, String) {
    let o = Command::new(exe)
        .args(args)
        .current_dir(cwd)
        .env_remove("LD_LIBRARY_PATH")
        .env_remove("LIBTORCH")
        .env("LD_DEBUG", "libs")
        .output()
        .expect("running the installed groco");
    let trace = String::from_utf8_lossy(&o.stderr).into_owned();
    let inits: Vec<String> =
        trace.lines().filter_map(|l| l.split_once("calling init: ")).map(|(_, p)| p.trim().to_owned()).collect();
    (o, inits, trace)
}

/// A world and a model trained one step on it (configs/overfit.toml, 192x64), under `dir`.
fn tiny_model(dir: &Path) -> PathBuf {
    let groco = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_groco")).args(args).output().unwrap();
        assert!(o.status.success(), "groco {args:?}:\n{}", text(&o));
    };
    let world = dir.join("world");
    groco(&["synth", "--out", s(&world), "--drives", "2", "--frames", "6", "--width", "192", "--height", "64"]);
    let run = dir.join("run");
    let config = repo().join("configs/overfit.toml");
    groco(&[
        "train",
        "--config",
        s(&config),
        "--data",
        s(&world),
        "--out",
        s(&run),
        "--max-steps",
        "1",
        "--no-progress",
    ]);
    run
}

#[test]
fn an_installed_groco_runs_from_a_moved_prefix_on_its_own_libraries() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_model(tmp.path());
    let first = tmp.path().join("prefix");
    install_cpu(&first);

    // The layout, and only the libraries groco loads (ldd's closure), not the whole torch.
    let lib = first.join("lib/groco/torch/lib");
    for f in ["bin/groco", "lib/groco/torch/lib/libtorch_cpu.so", "lib/groco/torch/lib/libc10.so"] {
        assert!(first.join(f).is_file(), "{f} not installed");
    }
    assert!(first.join("share/groco/data/kitti_raw/2011_09_26").is_dir(), "the data samples are not installed");
    for absent in ["libtorch_python.so", "libtorch_cuda.so", "libshm.so", "libtorch_global_deps.so"] {
        assert!(!lib.join(absent).exists(), "{absent} is installed, but groco does not load it (--cpu-only)");
    }
    let size: u64 = walk(&first.join("lib")).iter().map(|p| p.metadata().unwrap().len()).sum();
    let torch_lib = repo().join(".libtorch/lib");
    let torch_size: u64 = walk(&torch_lib).iter().filter_map(|p| p.metadata().ok()).map(|m| m.len()).sum();
    assert!(size < torch_size, "installed libraries {size} B, the checkout's torch/lib {torch_size} B");

    // The installed copy's RUNPATH is $ORIGIN-relative only; the built binary is left as it was.
    assert_eq!(runpath(&first.join("bin/groco")), "$ORIGIN/../lib/groco/torch/lib");
    let built = runpath(Path::new(env!("CARGO_BIN_EXE_groco")));
    assert!(built.contains(".libtorch/lib:$ORIGIN"), "the built binary's RUNPATH changed: {built}");
    let readelf = Command::new("readelf").arg("-d").arg(first.join("bin/groco")).output().unwrap();
    let dynamic = String::from_utf8_lossy(&readelf.stdout);
    let rp = dynamic.lines().find(|l| l.contains("(RUNPATH)")).unwrap_or_else(|| panic!("no RUNPATH:\n{dynamic}"));
    assert!(rp.contains("[$ORIGIN/../lib/groco/torch/lib]"), "{rp}");
    assert!(!dynamic.contains("(RPATH)"), "{dynamic}");

    // Move the prefix: the first location is gone.
    let moved = tmp.path().join("elsewhere/moved-prefix");
    std::fs::create_dir_all(moved.parent().unwrap()).unwrap();
    std::fs::rename(&first, &moved).unwrap();
    assert!(!first.exists());
    let exe = moved.join("bin/groco");
    let cwd = tmp.path().join("cwd");
    std::fs::create_dir(&cwd).unwrap();
    let checkout = checkout_torch_paths();

    // ldd resolves libtorch under the moved prefix.
    let ldd = Command::new("ldd").arg(&exe).env_remove("LD_LIBRARY_PATH").output().unwrap();
    let ldd = String::from_utf8_lossy(&ldd.stdout).into_owned();
    assert!(!ldd.contains("not found"), "{ldd}");
    for name in ["libtorch_cpu.so", "libc10.so"] {
        let line = ldd.lines().find(|l| l.trim_start().starts_with(name)).unwrap_or_else(|| panic!("{name}:\n{ldd}"));
        assert!(line.contains(s(&moved)), "{name} not resolved under {}: {line}", moved.display());
    }
    for c in &checkout {
        assert!(!ldd.contains(c.as_str()), "ldd resolves a library in the checkout's {c}:\n{ldd}");
    }

    // `groco info` runs.
    let (o, inits, _) = traced(&exe, &["info"], &cwd);
    assert!(o.status.success(), "installed groco info failed:\n{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("libtorch 2.13"), "{out}");
    let cpu = inits.iter().find(|p| p.ends_with("/libtorch_cpu.so")).expect("libtorch_cpu.so in the loader's trace");
    assert!(cpu.starts_with(s(&moved)), "libtorch_cpu.so loaded from {cpu}");

    // A small `groco infer` on the installed data sample: the loader opens nothing of the
    // checkout's torch, and the depth equals the checkout binary's.
    let data = moved.join("share/groco/data");
    let image = data.join("kitti_object_000114/000114_image.png");
    let calib = data.join("kitti_raw/2011_09_26");
    let out_moved = tmp.path().join("depth_installed");
    let args = |out: &Path| {
        vec![
            "infer".to_owned(),
            "--weights".into(),
            s(&run).into(),
            "--input".into(),
            s(&image).into(),
            "--calib".into(),
            s(&calib).into(),
            "--out".into(),
            s(out).into(),
            "--save".into(),
            "npy".into(),
        ]
    };
    let a_moved = args(&out_moved);
    let (o, inits, trace) = traced(&exe, &a_moved.iter().map(String::as_str).collect::<Vec<_>>(), &cwd);
    assert!(o.status.success(), "installed groco infer failed:\n{}", String::from_utf8_lossy(&o.stderr));
    for lib in ["/libtorch_cpu.so", "/libc10.so", "/libgomp.so.1"] {
        let p = inits.iter().find(|p| p.ends_with(lib)).unwrap_or_else(|| panic!("{lib} not in the loader's trace"));
        assert!(p.starts_with(s(&moved)), "{lib} loaded from {p}");
    }
    for c in &checkout {
        let hits: Vec<String> = trace.lines().filter(|l| l.contains(c.as_str())).take(5).map(short).collect();
        assert!(hits.is_empty(), "the installed groco infer touched the checkout's torch ({c}):\n{}", hits.join("\n"));
    }
    let out_built = tmp.path().join("depth_built");
    let o = Command::new(env!("CARGO_BIN_EXE_groco")).args(args(&out_built)).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let npy = "000114_image.depth.npy";
    let (a, b) = (std::fs::read(out_moved.join(npy)).unwrap(), std::fs::read(out_built.join(npy)).unwrap());
    assert!(a == b && a.len() > 1242 * 375 * 4, "the installed groco's depth differs from the built one's");
}

/// The installed groco must not reach back into the checkout for anything, including the CUDA
/// backend `groco info` (and `--device cuda`) dlopens: a prefix installed `--cpu-only` has none,
/// so the loader must not even try the checkout's libtorch_cuda.so.
#[test]
fn the_installed_groco_info_opens_nothing_in_the_checkout() {
    let tmp = tempfile::tempdir().unwrap();
    let prefix = tmp.path().join("p");
    install_cpu(&prefix);
    let (o, _, trace) = traced(&prefix.join("bin/groco"), &["info"], tmp.path());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for c in checkout_torch_paths() {
        let hits: Vec<String> = trace.lines().filter(|l| l.contains(c.as_str())).take(5).map(short).collect();
        assert!(
            hits.is_empty(),
            "the installed `groco info` opened files of the checkout's torch ({c}); the CUDA backend must be \
             looked for beside the libtorch_cpu.so the process loaded, not at the build-time path:\n{}",
            hits.join("\n")
        );
    }
}

#[test]
fn install_errors_are_named_and_write_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let prefix = tmp.path().join("never");
    let p = s(&prefix);
    let fails = |args: &[&str], expect: &str| {
        let o = install(args);
        assert!(!o.status.success(), "install.sh {args:?} should have failed:\n{}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(expect), "install.sh {args:?}: expected '{expect}' in:\n{err}");
        assert!(!prefix.exists(), "install.sh {args:?} created {p} before failing");
    };
    fails(&["--frobnicate", p], "unknown option '--frobnicate'");
    let missing = tmp.path().join("no-such-groco");
    fails(&["--binary", s(&missing), p], &format!("--binary {}: no such file", missing.display()));
    fails(&["--binary"], "--binary needs a file");
    fails(&["--cpu-only", "--cuda", p], "contradict");
    fails(&[p, s(&tmp.path().join("other"))], "two prefixes given");
    let not_exec = tmp.path().join("data.txt");
    std::fs::write(&not_exec, "x").unwrap();
    fails(&["--binary", s(&not_exec), p], "not an executable file");
    // An executable that is not groco's ELF binary.
    let script = tmp.path().join("fake-groco");
    std::fs::write(&script, "#!/bin/sh\necho hi\n").unwrap();
    std::fs::set_permissions(&script, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    fails(&["--binary", s(&script), p], "not an ELF file");
    // An ELF executable without groco's RUNPATH.
    fails(&["--binary", "/bin/sh", p], "DT_RUNPATH");

    // A lib/groco that install.sh did not make is never replaced.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir_all(foreign.join("lib/groco")).unwrap();
    std::fs::write(foreign.join("lib/groco/mine.txt"), "keep").unwrap();
    let o = install(&["--cpu-only", "--binary", env!("CARGO_BIN_EXE_groco"), s(&foreign)]);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("was not made by scripts/install.sh"), "{}", text(&o));
    assert_eq!(std::fs::read_to_string(foreign.join("lib/groco/mine.txt")).unwrap(), "keep");
    assert!(!foreign.join("bin").exists());

    let help = install(&["--help"]);
    assert!(help.status.success() && String::from_utf8_lossy(&help.stdout).contains("--cpu-only"), "{}", text(&help));
}

/// A trace line cut to 300 characters (the loader's search paths run to kilobytes).
fn short(line: &str) -> String {
    line.chars().take(300).collect()
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            v.extend(walk(&p));
        } else if p.is_file() {
            v.push(p);
        }
    }
    v
}

/// The container recipes cannot be built here (no registry for their base images), so what they
/// rely on is checked instead: the scripts they run exist and take the options they pass, the
/// prefix they install into is the one the runtime stage copies and puts on PATH, both stages use
/// one Debian release (the binary needs the glibc it was linked against), the Rust toolchain is at
/// least the workspace's `rust-version`, and the build context leaves out the checkout's outputs.
#[test]
fn the_dockerfiles_run_existing_scripts_with_options_they_take() {
    let root = repo();
    let help = install(&["--help"]);
    assert!(help.status.success(), "{}", text(&help));
    let help = String::from_utf8_lossy(&help.stdout).into_owned();
    // The options install.sh documents: the `--word` tokens of its help.
    let documented: Vec<&str> = help
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
        .filter(|w| w.starts_with("--") && w.len() > 2)
        .collect();
    let workspace = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let msrv = workspace
        .lines()
        .find_map(|l| l.strip_prefix("rust-version = \""))
        .and_then(|v| v.strip_suffix('"'))
        .expect("rust-version in the workspace Cargo.toml");
    let version = |v: &str| -> Vec<u32> { v.split('.').map(|x| x.parse().unwrap()).collect() };
    for (name, cuda) in [("Dockerfile.cpu", false), ("Dockerfile.cuda", true)] {
        let path = root.join("docker").join(name);
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        // Instructions, with `\` continuations joined and comments left out.
        let joined = text.replace("\\\n", " ");
        let lines: Vec<&str> = joined.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).collect();
        let arg = |k: &str| {
            lines
                .iter()
                .find_map(|l| l.strip_prefix(&format!("ARG {k}=")))
                .unwrap_or_else(|| panic!("{name}: no ARG {k}="))
                .to_owned()
        };
        assert!(
            version(&arg("RUST_VERSION")) >= version(msrv),
            "{name}: Rust {} < rust-version {msrv}",
            arg("RUST_VERSION")
        );
        let froms: Vec<&str> = lines.iter().filter(|l| l.starts_with("FROM ")).copied().collect();
        assert_eq!(
            froms,
            ["FROM rust:${RUST_VERSION}-${DEBIAN_RELEASE} AS build", "FROM debian:${DEBIAN_RELEASE}-slim AS runtime"],
            "{name}: a build and a runtime stage on one Debian release"
        );
        let runtime: Vec<&str> = lines.iter().skip_while(|l| !l.starts_with("FROM debian")).copied().collect();
        assert!(
            !runtime.iter().any(|l| l.contains("cargo") || l.contains("setup.sh")),
            "{name}: the runtime stage builds"
        );
        // Every script named exists.
        let instructions = lines.join("\n");
        for word in instructions.split_whitespace().filter(|w| w.starts_with("scripts/")) {
            assert!(root.join(word).is_file(), "{name} names {word}, which does not exist");
        }
        // setup.sh: GROCO_CUDA=1 for CUDA only (and setup.sh reads it).
        let setup =
            lines.iter().find(|l| l.contains("scripts/setup.sh")).unwrap_or_else(|| panic!("{name}: no setup.sh"));
        assert_eq!(setup.contains("GROCO_CUDA=1"), cuda, "{name}: {setup}");
        assert!(std::fs::read_to_string(root.join("scripts/setup.sh")).unwrap().contains("GROCO_CUDA"));
        // The release build, and install.sh with options it documents, into the prefix that is
        // copied and put on PATH.
        assert!(lines.contains(&"RUN cargo build --release --locked -p groco-cli"), "{name}");
        let inst =
            lines.iter().find(|l| l.contains("scripts/install.sh")).unwrap_or_else(|| panic!("{name}: no install.sh"));
        let words: Vec<&str> =
            inst.split_whitespace().skip_while(|w| !w.ends_with("scripts/install.sh")).skip(1).collect();
        for opt in words.iter().filter(|w| w.starts_with("--")) {
            assert!(documented.contains(opt), "{name}: install.sh {opt} is not in install.sh --help:\n{help}");
        }
        assert!(words.contains(&if cuda { "--cuda" } else { "--cpu-only" }), "{name}: {inst}");
        let bin = words.iter().position(|w| *w == "--binary").map(|i| words[i + 1]);
        assert_eq!(bin, Some("target/release/groco"), "{name}: --binary is not what the build makes");
        let prefix = *words.last().unwrap();
        assert!(prefix.starts_with('/'), "{name}: prefix {prefix}");
        assert!(
            lines.contains(&format!("COPY --from=build {prefix} {prefix}").as_str()),
            "{name}: {prefix} not copied"
        );
        assert!(lines.contains(&format!("ENV PATH={prefix}/bin:$PATH").as_str()), "{name}: {prefix}/bin not on PATH");
        assert!(lines.contains(&"ENTRYPOINT [\"groco\"]"), "{name}");
        // The installed binary finds its CUDA backend beside the libtorch it loaded: no stage
        // may point the build-time libtorch path at the installed libraries.
        assert!(!runtime.iter().any(|l| l.contains(".libtorch")), "{name}: the runtime stage refers to .libtorch");
        let ignore = std::fs::read_to_string(root.join("docker").join(format!("{name}.dockerignore"))).unwrap();
        for p in ["target/", ".venv/", ".libtorch", "out/"] {
            assert!(ignore.lines().any(|l| l.trim() == p), "{name}.dockerignore does not leave out {p}");
        }
    }
}
