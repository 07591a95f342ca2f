//! Running the `groundenc` binary, for the command-line tests.

use std::ffi::OsStr;
use std::process::{Command, Output};

/// Runs `groundenc` with `args`.
pub fn run<I: AsRef<OsStr>>(args: impl IntoIterator<Item = I>) -> Output {
    Command::new(env!("CARGO_BIN_EXE_groundenc"))
        .args(args)
        .output()
        .unwrap()
}

/// What a run printed, asserting it succeeded (its stderr is the failure's message).
pub fn stdout(out: Output) -> Vec<u8> {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// The cells after `label` of the README's table row that starts with it, as numbers
/// (bold or not).
#[allow(dead_code)] // Not every test binary reads the README.
pub fn row_of(readme: &str, label: &str) -> Vec<f64> {
    let line = readme
        .lines()
        .find(|l| l.starts_with(label))
        .unwrap_or_else(|| panic!("README: no row {label:?}"));
    line[label.len()..]
        .split('|')
        .filter(|c| !c.trim().is_empty())
        .map(|c| c.trim().trim_matches('*').parse().unwrap())
        .collect()
}
