//! What a user sees: an error's message and causes without a backtrace (unless asked), and
//! the shell completions and man pages.

use std::path::PathBuf;
use std::process::{Command, Output};

mod common;

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("groundenc-user-{name}-{}", std::process::id()))
}

/// A DZT cut short inside its first trace.
fn truncated_dzt() -> PathBuf {
    let original = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/gpr-files/GPRPy/GSSI/FILE____032.DZT");
    let bytes = std::fs::read(original).unwrap();
    let dir = temp("truncated");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("cut.DZT");
    std::fs::write(&path, &bytes[..bytes.len().min(1024 * 2 + 100)]).unwrap();
    path
}

/// `groundenc inspect FILE` with extra arguments and environment variables.
fn inspect(file: &PathBuf, flags: &[&str], env: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_groundenc"));
    command
        .env_remove("GROUNDENC_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE");
    command
        .args(flags)
        .arg("inspect")
        .arg(file)
        .envs(env.iter().copied());
    command.output().unwrap()
}

/// Whether stderr holds a stack backtrace's numbered frames.
fn has_backtrace(out: &Output) -> bool {
    let stderr = String::from_utf8_lossy(&out.stderr);
    stderr.lines().any(|l| l.trim_start().starts_with("0: "))
}

#[test]
fn a_user_error_prints_its_message_not_a_backtrace_unless_asked() {
    let file = truncated_dzt();
    let out = inspect(&file, &[], &[("RUST_BACKTRACE", "1")]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(stderr.contains("the file ends inside trace"), "{stderr}");
    assert!(!has_backtrace(&out), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");

    for (flags, env) in [
        (&["-v"][..], &[][..]),
        (&[][..], &[("GROUNDENC_BACKTRACE", "1")][..]),
    ] {
        let out = inspect(&file, flags, env);
        assert!(!out.status.success());
        assert!(
            has_backtrace(&out),
            "{flags:?} {env:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
}

#[test]
fn completions_and_man_pages_cover_every_command() {
    let bash = String::from_utf8(common::stdout(common::run(["completions", "bash"]))).unwrap();
    assert!(bash.contains("_groundenc()"), "{bash}");
    for command in ["localize", "evaluate", "simulate", "solve", "completions"] {
        assert!(bash.contains(command), "{command}");
    }
    let dir = temp("man");
    common::stdout(common::run(["man", "-o", dir.to_str().unwrap()]));
    for page in [
        "groundenc.1",
        "groundenc-localize.1",
        "groundenc-simulate.1",
    ] {
        let text = std::fs::read_to_string(dir.join(page)).unwrap();
        assert!(text.contains("\n.TH groundenc"), "{page}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
