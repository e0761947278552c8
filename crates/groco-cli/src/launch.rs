//! `groco train --nproc-per-node N`: a local launcher, so one machine needs no Python `torchrun`.
//! It starts N ranks of this same binary with torchrun's variables (`RANK`, `LOCAL_RANK`,
//! `WORLD_SIZE`, `LOCAL_WORLD_SIZE`, `MASTER_ADDR`, `MASTER_PORT`), each in its own process group,
//! forwards SIGINT / SIGTERM / SIGUSR1 to all of them once, and exits with the first failure's
//! status (0 when all succeed).

use std::ffi::OsString;
use std::process::{Child, Command};
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;

/// How long the other ranks may take to stop on their own once one has failed (their collectives
/// fail at once when a peer's connection closes) before they are terminated.
const GRACE_AFTER_FAILURE: Duration = Duration::from_secs(60);

/// This process's arguments without the launcher's own options (`--nproc-per-node N`,
/// `--master-port P`, in either `--opt V` or `--opt=V` form).
pub fn rank_args(args: &[OsString]) -> Vec<OsString> {
    let mut out = Vec::with_capacity(args.len());
    let mut skip_value = false;
    for a in args {
        if skip_value {
            skip_value = false;
            continue;
        }
        let s = a.to_string_lossy();
        if s == "--nproc-per-node" || s == "--master-port" {
            skip_value = true;
            continue;
        }
        if s.starts_with("--nproc-per-node=") || s.starts_with("--master-port=") {
            continue;
        }
        out.push(a.clone());
    }
    out
}

/// A port of 127.0.0.1 free right now (the OS's pick).
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind(("127.0.0.1", 0)).context("finding a free port on 127.0.0.1")?;
    Ok(l.local_addr()?.port())
}

/// Starts `nproc` ranks of this binary with `args` (the launcher's options removed) and waits.
pub fn run(nproc: usize, master_port: Option<u16>, args: &[OsString]) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("finding this executable to start its ranks")?;
    let port = match master_port {
        Some(p) => p,
        None => free_port()?,
    };
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let per_rank = (threads / nproc).max(1).to_string();
    let signal = Arc::new(AtomicI32::new(0));
    for sig in crate::train::STOP_SIGNALS {
        let seen = Arc::clone(&signal);
        // SAFETY: the handler only stores into an atomic.
        let r = unsafe { signal_hook::low_level::register(sig, move || seen.store(sig, Ordering::SeqCst)) };
        if let Err(e) = r {
            log::warn!("cannot handle signal {sig}: {e}; it will stop the launcher without reaching the ranks");
        }
    }
    eprintln!("starting {nproc} ranks on 127.0.0.1:{port} ({per_rank} libtorch threads each)");
    let mut children: Vec<(usize, Child)> = Vec::with_capacity(nproc);
    for rank in 0..nproc {
        let mut cmd = Command::new(&exe);
        cmd.args(rank_args(args))
            .env("RANK", rank.to_string())
            .env("LOCAL_RANK", rank.to_string())
            .env("WORLD_SIZE", nproc.to_string())
            .env("LOCAL_WORLD_SIZE", nproc.to_string())
            .env("MASTER_ADDR", "127.0.0.1")
            .env("MASTER_PORT", port.to_string());
        if std::env::var_os("OMP_NUM_THREADS").is_none() {
            cmd.env("OMP_NUM_THREADS", &per_rank);
        }
        // Its own process group: a terminal's Ctrl-C reaches the launcher only, which forwards it
        // once (a second SIGINT would make a rank exit without its checkpoint).
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        match cmd.spawn() {
            Ok(c) => children.push((rank, c)),
            Err(e) => {
                for (_, c) in &mut children {
                    let _ = c.kill();
                }
                return Err(e).with_context(|| format!("starting rank {rank} ({})", exe.display()));
            }
        }
    }
    let mut forwarded = 0;
    let mut first_failure: Option<(usize, i32)> = None;
    let mut failed_at: Option<Instant> = None;
    let mut terminated = false;
    let mut codes: Vec<Option<i32>> = vec![None; nproc];
    while codes.iter().any(Option::is_none) {
        let sig = signal.load(Ordering::SeqCst);
        if sig != 0 && sig != forwarded {
            forwarded = sig;
            for (rank, c) in &children {
                if codes[*rank].is_none() {
                    // SAFETY: kill(2) on a child's pid.
                    unsafe { libc::kill(c.id() as libc::pid_t, sig) };
                }
            }
        }
        for (rank, c) in &mut children {
            if codes[*rank].is_some() {
                continue;
            }
            if let Some(status) = c.try_wait().with_context(|| format!("waiting for rank {rank}"))? {
                let code = status
                    .code()
                    .unwrap_or_else(|| 128 + std::os::unix::process::ExitStatusExt::signal(&status).unwrap_or(0));
                codes[*rank] = Some(code);
                if code != 0 && first_failure.is_none() {
                    first_failure = Some((*rank, code));
                    failed_at = Some(Instant::now());
                    if forwarded == 0 {
                        eprintln!("rank {rank} exited with status {code}; waiting for the other ranks to stop");
                    }
                }
            }
        }
        if let (Some(t), false) = (failed_at, terminated) {
            if t.elapsed() > GRACE_AFTER_FAILURE {
                terminated = true;
                for (rank, c) in &mut children {
                    if codes[*rank].is_none() {
                        eprintln!(
                            "rank {rank} still runs {} s after a failure: killing it",
                            GRACE_AFTER_FAILURE.as_secs()
                        );
                        let _ = c.kill();
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    match first_failure {
        None => Ok(()),
        Some((_, code)) => {
            let _ = std::io::Write::flush(&mut std::io::stdout());
            std::process::exit(code)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_launchers_options_are_removed_from_the_ranks_arguments() {
        let args: Vec<OsString> =
            ["train", "--config", "c.toml", "--nproc-per-node", "2", "--master-port=29501", "--out", "r"]
                .iter()
                .map(OsString::from)
                .collect();
        let want: Vec<OsString> = ["train", "--config", "c.toml", "--out", "r"].iter().map(OsString::from).collect();
        assert_eq!(rank_args(&args), want);
        let args: Vec<OsString> =
            ["train", "--nproc-per-node=4", "--master-port", "1", "--resume"].iter().map(OsString::from).collect();
        assert_eq!(rank_args(&args), vec![OsString::from("train"), OsString::from("--resume")]);
    }
}
