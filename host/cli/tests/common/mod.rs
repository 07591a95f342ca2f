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
