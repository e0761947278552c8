//! The binary's `log` backend: groco's messages as plain lines on stderr (warnings prefixed
//! `warning: `, no timestamps), printed above the progress bar while one is shown.

use std::io::Write;
use std::sync::Mutex;

use indicatif::ProgressBar;

/// The progress bar that messages are printed above, while there is one.
static BAR: Mutex<Option<ProgressBar>> = Mutex::new(None);

struct Logger;

impl log::Log for Logger {
    fn enabled(&self, m: &log::Metadata) -> bool {
        // Only groco's crates: a dependency's log lines would be new output.
        m.level() <= log::Level::Info && m.target().starts_with("groco")
    }

    fn log(&self, r: &log::Record) {
        if !self.enabled(r.metadata()) {
            return;
        }
        let text = match r.level() {
            log::Level::Error => format!("error: {}", r.args()),
            log::Level::Warn => format!("warning: {}", r.args()),
            _ => r.args().to_string(),
        };
        match BAR.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            Some(pb) if !pb.is_hidden() => pb.println(text),
            _ => eprintln!("{text}"),
        }
    }

    fn flush(&self) {
        let _ = std::io::stderr().flush();
    }
}

/// Installs the logger (once; later calls do nothing).
pub fn init() {
    if log::set_logger(&Logger).is_ok() {
        log::set_max_level(log::LevelFilter::Info);
    }
}

/// Prints messages above `bar` from now on, or plainly again with `None`.
pub fn show_above(bar: Option<ProgressBar>) {
    *BAR.lock().unwrap_or_else(|e| e.into_inner()) = bar;
}
