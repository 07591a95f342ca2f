//! `groundenc live` and `record`: a missing port and a silent board are clear errors, never
//! a hang.
//! (Live localization itself is tested in-process in `groundenc-localizer`'s `tests/live.rs`.)

use tokio_serial::SerialPort;

mod common;

#[test]
fn a_missing_port_and_a_silent_board_are_clear_errors() {
    let help = String::from_utf8(common::stdout(common::run(["live", "--help"]))).unwrap();
    assert!(
        help.contains("--port") && help.contains("--seconds"),
        "{help}"
    );
    let out = common::run(["live", "--port", "/dev/groundenc-no-such-port"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("cannot open serial port /dev/groundenc-no-such-port at 921600 baud"),
        "{stderr}"
    );

    // A pseudo-terminal with nobody at the other end: the board never answers.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let _context = runtime.enter();
    let (_board, host) = tokio_serial::SerialStream::pair().unwrap();
    let port = host.name().expect("a pseudo-terminal's path");
    let started = std::time::Instant::now();
    let output = std::env::temp_dir().join(format!("groundenc-silent-{}", std::process::id()));
    let out = common::run([
        "live",
        "--port",
        &port,
        "--method",
        "odometry",
        "-o",
        output.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    // A run that never started leaves no MCAP log.
    assert!(!output.join("live.mcap").exists());
    std::fs::remove_dir_all(&output).ok();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the board did not answer Stop within 3 s"),
        "{stderr}"
    );
    assert!(started.elapsed().as_secs_f64() < 10.0);

    let log = std::env::temp_dir().join(format!("groundenc-silent-{}.frames", std::process::id()));
    let out = common::run(["record", "--port", &port, "-o", log.to_str().unwrap()]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("recording") && stderr.contains("did not answer Stop"),
        "{stderr}"
    );
    std::fs::remove_file(log).ok();
}
