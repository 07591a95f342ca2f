//! `cargo xtask`: the project's automation, in Rust so that it runs wherever cargo does.
//!
//! `setup` installs what a fresh Debian machine lacks, `test` runs every check CI runs,
//! `demo` runs the main job, `firmware` cross-builds for the board, `bench` prints the
//! figures, `fuzz` runs the deframer fuzzer.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The board's target triple (Cortex-M4F).
const FIRMWARE_TARGET: &str = "thumbv7em-none-eabihf";
/// Board image packages, each with its own `.cargo/config.toml`.
const BOARDS: &[&str] = &[
    "firmware/boards/qemu-mps2-an386",
    "firmware/boards/nucleo-f446re",
];
/// Each board's image, once built.
const BOARD_IMAGES: &[&str] = &[
    QEMU_IMAGE,
    "firmware/boards/nucleo-f446re/target/thumbv7em-none-eabihf/release/groundenc-board-nucleo-f446re",
];
/// The QEMU board's image, once built.
const QEMU_IMAGE: &str =
    "firmware/boards/qemu-mps2-an386/target/thumbv7em-none-eabihf/release/groundenc-board-qemu";
/// Debian packages for the firmware cross-build, from bookworm-security (see `setup`).
const CROSS_PACKAGES: &[&str] = &["rustc-web", "cargo-web", "rust-web-src", "lld"];
/// Debian packages from the main archive.
/// (QEMU for the board image; DejaVu for the text in pictures; patchelf for libtorch.)
const PACKAGES: &[&str] = &["qemu-system-arm", "fonts-dejavu-core", "patchelf"];

/// groundenc's project automation.
#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    command: Task,
}

/// The fuzz targets, each in its crate's `fuzz/` folder.
#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum FuzzTarget {
    /// The protocol's deframer and decoders (`protocol/fuzz`).
    DeframeDecode,
    /// The GPR file readers (`host/gpr/fuzz`).
    GprReaders,
}

impl FuzzTarget {
    /// (fuzz folder, target name).
    fn location(self) -> (&'static str, &'static str) {
        match self {
            FuzzTarget::DeframeDecode => ("protocol/fuzz", "deframe_decode"),
            FuzzTarget::GprReaders => ("host/gpr/fuzz", "gpr_readers"),
        }
    }
}

/// The benchmark groups.
#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum Bench {
    /// Protocol framing throughput and the link budget.
    Wire,
    /// Firmware image sizes and instruction costs in QEMU.
    Firmware,
    /// Pose-graph solving, ours beside GTSAM 4.3.0.
    Smoother,
    /// GPR processing-chain throughput and memory.
    Gpr,
    /// The learned GPR model's inference time on the CPU.
    Model,
    /// The localizer replaying the simulated suite: speed against real time, per-keyframe
    /// latency and the model's share.
    Localizer,
    /// Live localization in the in-process HIL run: per-keyframe latency beside the
    /// keyframe period.
    Live,
}

#[derive(Subcommand)]
enum Task {
    /// Install what the project needs on a fresh machine (idempotent).
    Setup,
    /// Run every check: format, clippy, docs, the firmware cross-build, all tests, the crates
    /// without libtorch, the QEMU run.
    Test,
    /// Run the main job end to end on simulated hardware.
    Demo,
    /// Cross-build the no_std crates and board images for the board.
    Firmware,
    /// Run the benchmarks and print their figures (all, or the ones named).
    Bench {
        /// Which: wire, firmware, smoother, gpr, model (default: all).
        #[arg(value_enum)]
        only: Vec<Bench>,
    },
    /// Run the long QEMU scenarios: the simulated drive localized live through the board
    /// image, clean and with each link fault; ends with one JSON line.
    Hil {
        /// Cores to keep busy meanwhile, to show the runs do not depend on the host's speed.
        #[arg(long, default_value_t = 0)]
        busy: usize,
        /// Only the scenarios of these names.
        #[arg(long)]
        only: Vec<String>,
        /// How the host localizes (`odometry` or `engineered`, the default).
        #[arg(long)]
        method: Option<String>,
    },
    /// Fuzz a parser (needs the nightly toolchain).
    Fuzz {
        /// Which target.
        #[arg(long, value_enum, default_value_t = FuzzTarget::DeframeDecode)]
        target: FuzzTarget,
        /// How long to fuzz, seconds.
        #[arg(long, default_value_t = 300)]
        seconds: u64,
    },
}

fn main() -> std::process::ExitCode {
    // A failed step is said with its causes; the command that failed printed the rest.
    std::env::set_var("RUST_LIB_BACKTRACE", "0");
    match run_task(Cli::parse().command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

fn run_task(task: Task) -> Result<()> {
    let root = workspace_root()?;
    std::env::set_current_dir(&root)?;
    match task {
        Task::Setup => setup(),
        Task::Test => test(),
        Task::Demo => demo(),
        Task::Firmware => firmware(),
        Task::Bench { only } => bench(&only),
        Task::Hil { busy, only, method } => hil(busy, &only, method.as_deref()),
        Task::Fuzz { target, seconds } => fuzz(target, seconds),
    }
}

fn workspace_root() -> Result<PathBuf> {
    let manifest = env!("CARGO_MANIFEST_DIR");
    Path::new(manifest)
        .ancestors()
        .nth(2)
        .map(Path::to_path_buf)
        .context("xtask lives in tools/xtask")
}

/// Runs `program args…`, echoing it, and fails with the command named when it fails.
fn run(program: &str, args: &[&str]) -> Result<()> {
    run_command(Command::new(program).args(args))
}

fn run_command(command: &mut Command) -> Result<()> {
    let shown = format!("{command:?}").replace('"', "");
    eprintln!("xtask: $ {shown}");
    let status = command
        .status()
        .with_context(|| format!("cannot start `{shown}`"))?;
    if !status.success() {
        bail!("`{shown}` failed ({status})");
    }
    Ok(())
}

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

/// `groundenc ARGS`, built in release.
fn groundenc(args: &[&str]) -> Command {
    let mut command = cargo();
    command
        .args([
            "run",
            "--quiet",
            "--release",
            "--package",
            "groundenc-cli",
            "--",
        ])
        .args(args);
    command
}

fn setup() -> Result<()> {
    let mut did = Vec::new();
    let missing = |pkgs: &[&'static str]| -> Vec<&'static str> {
        pkgs.iter().copied().filter(|p| !deb_installed(p)).collect()
    };
    let (cross, other) = (missing(CROSS_PACKAGES), missing(PACKAGES));
    if !cross.is_empty() || !other.is_empty() {
        if !is_root() {
            bail!(
                "missing Debian packages {:?}; run `cargo xtask setup` as root (it uses apt-get)",
                [&cross[..], &other[..]].concat()
            );
        }
        run("apt-get", &["update", "-q"])?;
        let install = |extra: &[&str], pkgs: &[&str]| {
            let mut cmd = Command::new("apt-get");
            cmd.env("DEBIAN_FRONTEND", "noninteractive")
                .args(["install", "-y", "-q", "--no-install-recommends"])
                .args(extra)
                .args(pkgs);
            run_command(&mut cmd)
        };
        if !cross.is_empty() {
            // Debian's security archive carries a rustc new enough for the workspace, with the
            // library sources that -Zbuild-std needs (rustup cannot fetch targets here).
            install(&["-t", "bookworm-security"], &cross)?;
            did.push(format!("installed {}", cross.join(" ")));
        }
        if !other.is_empty() {
            install(&[], &other)?;
            did.push(format!("installed {}", other.join(" ")));
        }
    }
    if install_libtorch()? {
        did.push(format!(
            "unpacked libtorch {TORCH_VERSION} (CPU) into {LIBTORCH_DIR}"
        ));
    }
    if install_mcap_reader()? {
        did.push(format!(
            "unpacked the MCAP reader {MCAP_READER} into {MCAP_READER_DIR}"
        ));
    }
    if did.is_empty() {
        eprintln!("xtask setup: nothing to do, everything is installed");
    } else {
        eprintln!("xtask setup: {}", did.join("; "));
    }
    Ok(())
}

/// libtorch for `tch`: the version its bindings expect, from the PyPI wheel.
const TORCH_VERSION: &str = "2.13.0";
/// The wheels: torch, and the two CUDA libraries its CPU library links against even when
/// no GPU is used.
const TORCH_WHEELS: &[&str] = &[
    "torch==2.13.0",
    "nvidia-cuda-runtime==13.0.96",
    "nvidia-cuda-cupti==13.0.85",
];
/// Where libtorch is unpacked, relative to the workspace (`.cargo/config.toml` points
/// `LIBTORCH` here, and the crates that link it add `LIBTORCH/lib` as their rpath).
const LIBTORCH_DIR: &str = "target/libtorch";

/// Unpacks the CPU part of libtorch from the PyPI wheels, once; true if it did.
/// (The CUDA libraries `libtorch_cuda*` are left out: `tch` then links its CPU stub. Where
/// a GPU and the CUDA wheel exist, point `LIBTORCH` at a full libtorch instead.)
fn install_libtorch() -> Result<bool> {
    // Only the headers and the CPU libraries, flattened into include/ and lib/.
    let unpack = r#"
import os, sys, zipfile
wheels, out = sys.argv[1], sys.argv[2]
skip = ("libtorch_cuda", "libtorch_python", "libtorch_nvshmem", "libc10_cuda", "libcaffe2_nvrtc")
for name in sorted(os.listdir(wheels)):
    with zipfile.ZipFile(os.path.join(wheels, name)) as z:
        for entry in z.infolist():
            path = entry.filename
            if entry.is_dir():
                continue
            if path.startswith("torch/include/"):
                target = os.path.join(out, path[len("torch/"):])
            elif path.startswith("torch/lib/lib") and ".so" in path and not os.path.basename(path).startswith(skip):
                target = os.path.join(out, "lib", os.path.basename(path))
            elif path.startswith("nvidia/cu13/lib/") and os.path.basename(path) in ("libcudart.so.13", "libcupti.so.13"):
                target = os.path.join(out, "lib", os.path.basename(path))
            else:
                continue
            os.makedirs(os.path.dirname(target), exist_ok=True)
            with z.open(entry) as src, open(target, "wb") as dst:
                dst.write(src.read())
"#;
    let dir = workspace_root()?.join(LIBTORCH_DIR);
    from_pypi(&dir, TORCH_VERSION, TORCH_WHEELS, unpack, |dir| {
        // libtorch.so only gathers the CPU and CUDA libraries; without the latter it must
        // not ask for it.
        run_command(
            Command::new("patchelf")
                .args(["--remove-needed", "libtorch_cuda.so"])
                .arg(dir.join("lib/libtorch.so")),
        )
    })
}

/// Foxglove's own MCAP reader (pure Python), which the tests read groundenc's MCAP files
/// with: another implementation than the writer's.
const MCAP_READER: &str = "mcap==1.6.0";
/// Where it is unpacked, relative to the workspace: a `PYTHONPATH` entry.
const MCAP_READER_DIR: &str = "target/python";

/// Unpacks the MCAP reader from its PyPI wheel, once; true if it did.
fn install_mcap_reader() -> Result<bool> {
    let unpack = r#"
import os, sys, zipfile
wheels, out = sys.argv[1], sys.argv[2]
for name in os.listdir(wheels):
    if name.startswith("mcap-") and name.endswith(".whl"):
        zipfile.ZipFile(os.path.join(wheels, name)).extractall(out)
"#;
    let dir = workspace_root()?.join(MCAP_READER_DIR);
    from_pypi(&dir, MCAP_READER, &[MCAP_READER], unpack, |_| Ok(()))
}

/// Downloads `wheels` from PyPI and has `unpack` (Python, given the wheels' folder and
/// `dir`) fill a cleared `dir`, then `finish` it; once per `version`, which a stamp in `dir`
/// keeps. True if it did.
fn from_pypi(
    dir: &Path,
    version: &str,
    wheels: &[&str],
    unpack: &str,
    finish: impl FnOnce(&Path) -> Result<()>,
) -> Result<bool> {
    let stamp = dir.join("groundenc-version");
    if std::fs::read_to_string(&stamp).is_ok_and(|v| v.trim() == version) {
        return Ok(false);
    }
    let downloaded = dir.with_extension("wheels");
    run_command(
        Command::new("python3")
            .args(["-m", "pip", "download", "--no-deps", "--quiet", "--dest"])
            .arg(&downloaded)
            .args(wheels),
    )?;
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    run_command(
        Command::new("python3")
            .args(["-c", unpack])
            .arg(&downloaded)
            .arg(dir),
    )?;
    finish(dir)?;
    std::fs::write(&stamp, version).with_context(|| format!("cannot write {}", stamp.display()))?;
    std::fs::remove_dir_all(&downloaded).ok();
    Ok(true)
}

fn deb_installed(package: &str) -> bool {
    Command::new("dpkg-query")
        .args(["-W", "-f=${Status}", package])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).contains("install ok installed"))
        .unwrap_or(false)
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| o.stdout.starts_with(b"0"))
        .unwrap_or(false)
}

fn test() -> Result<()> {
    setup()?;
    let mut steps: Vec<(&str, f64)> = Vec::new();
    let mut step = |name: &'static str, f: &dyn Fn() -> Result<()>| -> Result<()> {
        let t = Instant::now();
        f().with_context(|| format!("step `{name}` failed"))?;
        steps.push((name, t.elapsed().as_secs_f64()));
        Ok(())
    };
    step("format", &|| {
        run_command(cargo().args(["fmt", "--all", "--check"]))
    })?;
    step("clippy", &|| {
        run_command(cargo().args([
            "clippy",
            "--workspace",
            "--all-targets",
            "--all-features",
            "--",
            "-D",
            "warnings",
        ]))
    })?;
    step("docs", &|| {
        run_command(
            cargo()
                .args(["doc", "--workspace", "--no-deps", "--all-features"])
                .env("RUSTDOCFLAGS", "-D warnings"),
        )
    })?;
    step("firmware", &firmware)?;
    step("tests", &|| {
        run_command(cargo().args(["test", "--workspace", "--all-features"]))
    })?;
    step("no-libtorch", &no_libtorch)?;
    step("hil-qemu", &|| {
        let image = workspace_root()?.join(QEMU_IMAGE);
        run_command(
            cargo()
                .args(["test", "--package", "groundenc-hil-tests", "--test", "qemu"])
                // One QEMU at a time: each needs a core to run the board at a useful pace.
                .args(["--", "--ignored", "--test-threads=1"])
                .env("GROUNDENC_QEMU_ELF", image),
        )?;
        let (measured, worst_us) = time_sync_stamps()?;
        if measured != 20.0 || worst_us > 5.0 {
            bail!("TimeSync stamps: the worst of {measured} is {worst_us:.2} µs from its frame's first byte (bound 5 µs)");
        }
        Ok(())
    })?;
    eprintln!("xtask test: all steps passed");
    for (name, secs) in steps {
        eprintln!("  {name:<10} {secs:>7.1} s");
    }
    Ok(())
}

/// The QEMU scenarios (`hil-tests/src/scenarios.rs`), built in release: the host's
/// per-keyframe latency is one of their figures.
fn hil(busy: usize, only: &[String], method: Option<&str>) -> Result<()> {
    setup()?;
    firmware()?;
    let image = workspace_root()?.join(QEMU_IMAGE);
    let mut command = cargo();
    command
        .args(["run", "--release", "--package", "groundenc-hil-tests"])
        .args(["--bin", "groundenc-hil", "--", "--elf"])
        .arg(image)
        .args(["--busy", &busy.to_string()]);
    for name in only {
        command.args(["--only", name]);
    }
    if let Some(method) = method {
        command.args(["--method", method]);
    }
    run_command(&mut command)
}

/// The crates with the learned model behind a feature, built, linted and tested without it
/// (no libtorch), so that `cargo build -p groundenc-cli --no-default-features` keeps working.
fn no_libtorch() -> Result<()> {
    const GATED: [&str; 6] = [
        "--package",
        "groundenc-model",
        "--package",
        "groundenc-localizer",
        "--package",
        "groundenc-cli",
    ];
    run_command(
        cargo()
            .args(["clippy", "--all-targets", "--no-default-features"])
            .args(GATED)
            .args(["--", "-D", "warnings"]),
    )?;
    run_command(cargo().args(["test", "--no-default-features"]).args(GATED))
}

/// The demo's sequences: one per site, seeds outside the suite (new ground).
const DEMO_SEQUENCES: [(&str, &str, &str); 3] = [
    ("garage", "loop", "8101"),
    ("basement", "l-shape", "8201"),
    ("factory", "forward-back", "8301"),
];

fn demo() -> Result<()> {
    setup()?;
    let run = |args: &[&str]| run_command(&mut groundenc(args));
    let out = Path::new("target/demo");
    let path = |p: &Path| p.to_string_lossy().into_owned();
    // The product: one sequence per site over ground no model was trained on,
    // localized end to end with the shipped model and the localizer's own loop closures.
    let sequences = out.join("sequences");
    for (env, kind, seed) in DEMO_SEQUENCES {
        let dir = sequences.join(format!("{env}-{kind}-{seed}"));
        run(&[
            "simulate",
            "sequence",
            "--env",
            env,
            "--path",
            kind,
            "--seed",
            seed,
            &path(&dir),
        ])?;
    }
    run(&["evaluate", &path(&sequences)])?;
    for (env, kind, seed) in DEMO_SEQUENCES {
        let name = format!("{env}-{kind}-{seed}");
        run(&[
            "localize",
            &path(&sequences.join(&name)),
            "-o",
            &path(&out.join(&name)),
        ])?;
    }
    // The parts after: the board's link, the simulated suite and a look at one of its
    // sequences, the GPR sensor model on the validation revisits, iSAM2 on a pose graph.
    run(&["loopback"])?;
    let suite = out.join("suite");
    let sequence = suite.join("factory-02-l-shape");
    run(&["simulate", "suite", &path(&suite)])?;
    run(&["inspect", &path(&sequence)])?;
    run(&[
        "bscan",
        &path(&sequence),
        "-o",
        &path(&out.join("factory-02-bscan.png")),
    ])?;
    run(&[
        "simulate",
        "scene",
        "--env",
        "factory",
        "--path",
        "l-shape",
        "--seed",
        "302",
        "-o",
        &path(&out.join("factory-02-scene.png")),
    ])?;
    run(&["eval-model", "--suite", &path(&suite)])?;
    run(&[
        "solve",
        "--incremental",
        "../shared/data/posegraphs/M3500.g2o",
    ])
}

/// Cross-builds with Debian's rustc: rustup has no thumbv7em target here, so `core` is built
/// from Debian's library sources (`-Zbuild-std`, allowed on a stable rustc by
/// `RUSTC_BOOTSTRAP`). First the portable crates, then each board image in its own folder,
/// where its `.cargo/config.toml` applies.
fn firmware() -> Result<()> {
    for tool in ["/usr/bin/rustc", "/usr/bin/cargo", "/usr/bin/ld.lld"] {
        if !Path::new(tool).exists() {
            bail!("{tool} is missing: run `cargo xtask setup`");
        }
    }
    run_command(
        debian_cargo()
            .args(["build", "--release"])
            .args([
                "--package",
                "groundenc-protocol",
                "--package",
                "groundenc-firmware",
            ])
            .args(["--target", FIRMWARE_TARGET, "-Zbuild-std=core"])
            .args(["--target-dir", "target/firmware"]),
    )?;
    for board in BOARDS {
        run_command(
            debian_cargo()
                .current_dir(board)
                .args(["build", "--release"]),
        )?;
    }
    Ok(())
}

/// Debian's cargo with Debian's rustc, rustup's variables removed.
fn debian_cargo() -> Command {
    let mut cmd = Command::new("/usr/bin/cargo");
    for var in ["RUSTUP_TOOLCHAIN", "RUSTC_WRAPPER", "CARGO", "RUSTFLAGS"] {
        cmd.env_remove(var);
    }
    cmd.env("RUSTC", "/usr/bin/rustc")
        .env("RUSTC_BOOTSTRAP", "1");
    cmd
}

fn bench(only: &[Bench]) -> Result<()> {
    let wanted = |b: Bench| only.is_empty() || only.contains(&b);
    if wanted(Bench::Wire) {
        run_command(cargo().args([
            "bench",
            "--package",
            "groundenc-protocol",
            "--features",
            "std",
            "--bench",
            "wire",
        ]))?;
    }
    if wanted(Bench::Firmware) {
        firmware()?;
        firmware_figures()?;
    }
    if wanted(Bench::Smoother) {
        smoother_figures()?;
    }
    if wanted(Bench::Gpr) {
        run_command(cargo().args(["bench", "--package", "groundenc-gpr", "--bench", "chain"]))?;
    }
    if wanted(Bench::Model) {
        run_command(cargo().args([
            "bench",
            "--package",
            "groundenc-model",
            "--bench",
            "inference",
        ]))?;
    }
    if wanted(Bench::Localizer) {
        localizer_figures()?;
    }
    if wanted(Bench::Live) {
        run_command(cargo().args([
            "bench",
            "--package",
            "groundenc-hil-tests",
            "--bench",
            "live",
        ]))?;
    }
    Ok(())
}

/// Replays the suite through the localizer twice: all cores (the replay speed), then one
/// sequence at a time (each keyframe's latency, undisturbed), and prints both per method.
fn localizer_figures() -> Result<()> {
    let suite = Path::new("target/bench/suite");
    let suite_arg = suite.to_string_lossy().into_owned();
    run_command(&mut groundenc(&["simulate", "suite", &suite_arg]))?;
    for jobs in ["2", "1"] {
        let started = std::time::Instant::now();
        let e = json_lines(&mut groundenc(&[
            "evaluate", &suite_arg, "--json", "--jobs", jobs,
        ]))?;
        let wall_s = started.elapsed().as_secs_f64();
        let e = e.first().context("evaluate printed nothing")?;
        let sequences = e["sequences"].as_array().context("no sequences")?;
        let data_s: f64 = sequences
            .iter()
            .filter_map(|s| s["odometry"]["duration_s"].as_f64())
            .sum();
        println!(
            "localizer over the suite ({} sequences, {data_s:.0} s of data), --jobs {jobs}: all four methods in {wall_s:.1} s wall, {:.0}x real time for each method's replay",
            sequences.len(),
            4.0 * data_s / wall_s
        );
        for method in ["odometry", "engineered", "learned", "oracle"] {
            let runs: Vec<&serde_json::Value> = sequences.iter().map(|s| &s[method]).collect();
            let sum = |key: &str| runs.iter().filter_map(|r| r[key].as_f64()).sum::<f64>();
            let (data, replay, model) = (sum("duration_s"), sum("replay_s"), sum("model_s"));
            let worst = |key: &str| {
                runs.iter()
                    .filter_map(|r| r["keyframe_latency_ms"][key].as_f64())
                    .fold(0.0, f64::max)
            };
            let median = {
                let mut m: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r["keyframe_latency_ms"]["median_ms"].as_f64())
                    .collect();
                m.sort_by(f64::total_cmp);
                m.get(m.len() / 2).copied().unwrap_or(0.0)
            };
            println!(
                "  {method:<10} {data:6.0} s of data in {replay:6.2} s of one core: {:5.0}x real time; keyframe latency median {median:.2} ms (median over sequences), p99 up to {:.2} ms, max {:.2} ms; model {:.0} % of the time",
                data / replay.max(1e-9),
                worst("p99_ms"),
                worst("max_ms"),
                100.0 * model / replay.max(1e-9)
            );
        }
    }
    Ok(())
}

/// The shared pose graphs the smoother is measured on.
const POSE_GRAPHS: &[&str] = &[
    "M3500",
    "intel",
    "MIT",
    "city10000",
    "w10000",
    "sphere2500",
    "parking-garage",
];

/// Runs per solver and file; the fastest is reported (the machine is shared).
const REPS: usize = 3;

/// One JSON object per line from a command's stdout.
fn json_lines(command: &mut Command) -> Result<Vec<serde_json::Value>> {
    let shown = format!("{command:?}").replace('"', "");
    let out = command
        .output()
        .with_context(|| format!("cannot start `{shown}`"))?;
    if !out.status.success() {
        bail!(
            "`{shown}` failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).with_context(|| format!("`{shown}` printed {l:?}")))
        .collect()
}

/// Our batch solvers beside GTSAM's on the same files, in the same run.
fn smoother_figures() -> Result<()> {
    let root = workspace_root()?;
    let shared = root.join("../shared");
    let peers = root.join("target/peers/bin/python");
    if !peers.exists() {
        run_command(
            Command::new("bash")
                .arg(shared.join("bench/setup-peers.sh"))
                .arg(root.join("target/peers")),
        )?;
    }
    run_command(cargo().args(["build", "--release", "--package", "groundenc-cli"]))?;
    let ours_bin = root.join("target/release/groundenc");
    println!("pose graphs, batch: ours (groundenc solve) beside GTSAM 4.3.0 (gtsam_posegraph.py), CPU seconds of the solve, fastest of {REPS}");
    println!(
        "  {:<15} {:<3} {:>15} {:>15} {:>9} {:>9} {:>7}",
        "dataset", "", "final error", "GTSAM final", "ours s", "GTSAM s", "ratio"
    );
    let mut optimum = std::collections::HashMap::new();
    for name in POSE_GRAPHS {
        let file = shared.join(format!("data/posegraphs/{name}.g2o"));
        // GTSAM may refuse a file (an indeterminate system): say so and go on.
        let gtsam = json_lines(
            Command::new(&peers)
                .arg(shared.join("bench/gtsam_posegraph.py"))
                .arg(&file)
                .args(["--modes", "gn,lm", "--reps", &REPS.to_string()]),
        )
        .unwrap_or_else(|e| {
            let reason = e.to_string();
            let last = reason.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("");
            println!("  {name:<15} GTSAM failed: {}", last.trim());
            Vec::new()
        });
        for mode in ["gn", "lm"] {
            let mut ours = Vec::new();
            for _ in 0..REPS {
                ours.extend(json_lines(
                    Command::new(&ours_bin).arg("solve").arg(&file).args([
                        "--json",
                        "--optimizer",
                        mode,
                    ]),
                )?);
            }
            let num = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
            let fastest = |rows: &[&serde_json::Value], k: &str| {
                rows.iter().map(|r| num(r, k)).fold(f64::NAN, f64::min)
            };
            let peers: Vec<&serde_json::Value> =
                gtsam.iter().filter(|r| r["mode"] == mode).collect();
            let (peer_final, peer_s) = match peers.first() {
                Some(p) => (num(p, "final_error"), fastest(&peers, "cpu_s")),
                None => (f64::NAN, f64::NAN),
            };
            let ours_rows: Vec<&serde_json::Value> = ours.iter().collect();
            let ours_s = fastest(&ours_rows, "solve_cpu_s");
            if mode == "gn" {
                optimum.insert(*name, num(&ours[0], "final_error"));
            }
            println!(
                "  {name:<15} {mode:<3} {:>15.6} {peer_final:>15.6} {ours_s:>9.3} {peer_s:>9.3} {:>7.2}",
                num(&ours[0], "final_error"),
                ours_s / peer_s
            );
        }
    }
    incremental_figures(&peers, &ours_bin, &shared, &optimum)?;
    long_run_figures()
}

/// A simulated hour of keyframes through full iSAM2 and the fixed-lag smoother, one process
/// each (so that resident memory is its own): per-update time and memory over the hour.
fn long_run_figures() -> Result<()> {
    println!("a simulated hour (keyframes every 0.5 s with IMU, wheel and body-velocity factors; 8 loop closures a lap after the first), thread CPU time per update, resident memory; fixed-lag window 30 s");
    println!(
        "  {:<10} {:>8} {:>20} {:>22} {:>13} {:>18} {:>10} {:>8}",
        "smoother",
        "updates",
        "ms median/p99/max",
        "median ms 1st/last 10",
        "summed CPU s",
        "RSS MiB 10/60 min",
        "variables",
        "ATE m, final / at the lag"
    );
    let num = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let mut flat = Vec::new();
    for smoother in ["full", "fixed-lag"] {
        let lines = json_lines(cargo().args([
            "bench",
            "--quiet",
            "--package",
            "groundenc-smoother",
            "--bench",
            "long_run",
            "--",
            "--smoother",
            smoother,
            "--minutes",
            "60",
        ]))?;
        let summary = lines
            .iter()
            .find(|l| l["summary"] == true)
            .context("the long run printed no summary")?;
        println!(
            "  {smoother:<10} {:>8} {:>20} {:>22} {:>13.1} {:>18} {:>10} {:>8.3} / {:.3}",
            num(summary, "keyframes"),
            format!(
                "{:.2}/{:.2}/{:.1}",
                num(summary, "update_ms_median"),
                num(summary, "update_ms_p99"),
                num(summary, "update_ms_max")
            ),
            format!(
                "{:.2}/{:.2}",
                num(summary, "first_10_min_median_ms"),
                num(summary, "last_10_min_median_ms")
            ),
            num(summary, "update_cpu_s"),
            format!(
                "{:.1}/{:.1}",
                num(summary, "rss_mib_at_10_min"),
                num(summary, "rss_mib_at_end")
            ),
            num(summary, "variables_at_end"),
            num(summary, "ate_m"),
            num(summary, "ate_at_lag_m"),
        );
        flat.push((
            smoother,
            num(summary, "last_10_min_median_ms") / num(summary, "first_10_min_median_ms"),
            num(summary, "rss_mib_at_end") / num(summary, "rss_mib_at_10_min"),
        ));
    }
    for (smoother, time, memory) in flat {
        let met = time <= 1.2 && memory <= 1.1;
        println!(
            "  {smoother}: last 10 minutes' median update {time:.2}x the first's, memory at 60 min {memory:.2}x at 10 min: flat (<= 1.2x time, <= 1.1x memory) {}",
            if met { "yes" } else { "no" }
        );
    }
    Ok(())
}

/// iSAM2, one pose per update, ours beside GTSAM's (once each: GTSAM's take minutes).
fn incremental_figures(
    peers: &Path,
    ours_bin: &Path,
    shared: &Path,
    optimum: &std::collections::HashMap<&str, f64>,
) -> Result<()> {
    println!("pose graphs, iSAM2 one pose per update (relinearize skip 10, threshold 0.1): CPU seconds summed over update(), per-update milliseconds median/p99/max; +estimates: ours with the previous pose's estimate each update (untimed in both protocols; the lazy back-substitution runs there, for both)");
    println!(
        "  {:<15} {:>13} {:>13} {:>13} {:>9} {:>8} {:>8} {:>6} {:>11} {:>20} {:>20}",
        "dataset",
        "last update",
        "GTSAM",
        "finished",
        "vs batch",
        "ours s",
        "GTSAM s",
        "ratio",
        "+estimates",
        "ours ms",
        "GTSAM ms"
    );
    let num = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let ms = |v: &serde_json::Value| {
        format!(
            "{:.2}/{:.1}/{:.1}",
            num(v, "update_ms_median"),
            num(v, "update_ms_p99"),
            num(v, "update_ms_max")
        )
    };
    for name in POSE_GRAPHS {
        let file = shared.join(format!("data/posegraphs/{name}.g2o"));
        let gtsam = json_lines(
            Command::new(peers)
                .arg(shared.join("bench/gtsam_posegraph.py"))
                .arg(&file)
                .args(["--modes", "isam2"]),
        );
        let ours = json_lines(
            Command::new(ours_bin)
                .arg("solve")
                .arg(&file)
                .args(["--json", "--incremental"]),
        )?;
        let ours = &ours[0];
        let (peer_final, peer_s, peer_ms) = match gtsam.as_ref().ok().and_then(|g| g.first()) {
            Some(p) => (num(p, "final_error"), num(p, "sum_update_cpu_s"), ms(p)),
            None => (f64::NAN, f64::NAN, "GTSAM failed".to_string()),
        };
        let finished = num(ours, "final_error");
        let batch = optimum.get(name).copied().unwrap_or(f64::NAN);
        let ours_s = num(ours, "solve_cpu_s");
        println!(
            "  {name:<15} {:>13.4} {peer_final:>13.4} {finished:>13.4} {:>8.4}% {ours_s:>8.2} {peer_s:>8.2} {:>6.2} {:>11.2} {:>20} {peer_ms:>20}",
            num(ours, "last_update_error"),
            100.0 * (finished - batch) / batch,
            ours_s / peer_s,
            ours_s + num(ours, "estimate_cpu_s"),
            ms(ours),
        );
    }
    Ok(())
}

/// Clock of the Cortex-M4 the CPU share is given for, Hz.
const TARGET_CPU_HZ: f64 = 168e6;
/// Cycles per instruction assumed on it: flash wait states at 168 MHz, mostly hidden by the
/// ART accelerator, and memory-heavy copying.
const ASSUMED_CPI: f64 = 1.5;

/// Flash and RAM of each image, and the firmware's instruction costs measured in QEMU.
fn firmware_figures() -> Result<()> {
    let root = workspace_root()?;
    for image in BOARD_IMAGES {
        let (flash, ram) = image_size(&root.join(image))?;
        println!("firmware image {image}: flash {flash} B, static RAM {ram} B");
    }
    let text = run_qemu_image(&root.join(QEMU_IMAGE).with_file_name("cost"))?;
    let figure = |name: &str| figure_in(&text, &format!("cost.{name}"));
    // The nominal mix of the link budget, and one frame per 10 ms: with IMU samples, and
    // with the IMU integrated on board into increments at 100 Hz.
    let common = [
        ("encoder sample", "encoder_sample_instructions", 200.0),
        ("GPR trace", "gpr_trace_instructions", 20.0),
    ];
    let modes = [
        (
            "IMU samples",
            [
                ("IMU message", "imu_message_instructions", 400.0),
                ("frame (10 ms of traffic)", "frame_10ms_instructions", 100.0),
            ],
        ),
        (
            "IMU increments at 100 Hz",
            [
                (
                    "IMU message, integrated",
                    "imu_message_integrated_instructions",
                    400.0,
                ),
                (
                    "frame (10 ms of traffic)",
                    "frame_10ms_increments_instructions",
                    100.0,
                ),
            ],
        ),
    ];
    println!("instructions per item, QEMU -icount shift=0 (1 instruction = 1 ns):");
    for (mode, items) in modes {
        println!("  {mode}:");
        let mut per_second = 0.0;
        for (label, name, hz) in items.into_iter().chain(common) {
            let n = figure(name)?;
            per_second += n * hz;
            println!("    {label:<26} {n:>7.0} instructions x {hz:>5.0} /s");
        }
        let share = per_second * ASSUMED_CPI / TARGET_CPU_HZ;
        println!(
            "    total {per_second:.0} instructions/s = {:.2} % of a {:.0} MHz Cortex-M4 at {ASSUMED_CPI} cycles per instruction",
            100.0 * share,
            TARGET_CPU_HZ / 1e6
        );
    }
    println!(
        "  worst-case stack of this workload: {} B",
        figure("stack_bytes")?
    );
    let (measured, worst_us) = time_sync_stamps()?;
    println!(
        "TimeSync send stamps (QEMU -icount): the worst of {measured} is {worst_us:.2} µs from its frame's first byte (goal ≤ 5 µs)"
    );
    Ok(())
}

/// How many `TimeSync` stamps the `stamps` image measured against their frames' first
/// byte, and the worst, µs.
fn time_sync_stamps() -> Result<(f64, f64)> {
    let image = workspace_root()?.join(QEMU_IMAGE).with_file_name("stamps");
    let text = run_qemu_image(&image)?;
    Ok((
        figure_in(&text, "stamps.time_syncs")?,
        figure_in(&text, "stamps.worst_ns")? / 1e3,
    ))
}

/// What a measuring image printed on the semihosting console, run in QEMU with
/// `-icount shift=0` (one instruction a nanosecond of virtual time).
fn run_qemu_image(image: &Path) -> Result<String> {
    let out = Command::new("qemu-system-arm")
        .args([
            "-machine",
            "mps2-an386",
            "-display",
            "none",
            "-monitor",
            "none",
        ])
        .args([
            "-serial",
            "null",
            "-semihosting-config",
            "enable=on,target=native",
        ])
        .args(["-icount", "shift=0", "-kernel"])
        .arg(image)
        .output()
        .context("cannot run qemu-system-arm (cargo xtask setup)")?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        bail!("{} failed ({}): {text}", image.display(), out.status);
    }
    Ok(text)
}

/// The number a measuring image printed after `name`.
fn figure_in(text: &str, name: &str) -> Result<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .with_context(|| format!("the image printed no {name}"))?
        .trim()
        .parse()
        .with_context(|| format!("{name} is not a number"))
}

/// (flash, static RAM) in bytes of an ELF image, from `size -A`.
fn image_size(elf: &Path) -> Result<(u64, u64)> {
    let out = Command::new("size")
        .arg("-A")
        .arg(elf)
        .output()
        .context("cannot run `size` (binutils)")?;
    let (mut flash, mut ram) = (0, 0);
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let mut cols = line.split_whitespace();
        let (Some(name), Some(size)) =
            (cols.next(), cols.next().and_then(|s| s.parse::<u64>().ok()))
        else {
            continue;
        };
        match name {
            ".vector_table" | ".text" | ".rodata" => flash += size,
            // Initialised data lives in flash and is copied to RAM.
            ".data" => {
                flash += size;
                ram += size;
            }
            ".bss" | ".uninit" => ram += size,
            _ => {}
        }
    }
    Ok((flash, ram))
}

fn fuzz(target: FuzzTarget, seconds: u64) -> Result<()> {
    let (folder, name) = target.location();
    let have_cargo_fuzz = Command::new("cargo")
        .args(["fuzz", "--version"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !have_cargo_fuzz {
        run("cargo", &["install", "cargo-fuzz", "--locked"])?;
    }
    let max_time = format!("-max_total_time={seconds}");
    run_command(
        Command::new("cargo")
            .current_dir(folder)
            .env_remove("RUSTUP_TOOLCHAIN")
            .args(["+nightly", "fuzz", "run", name, "--", &max_time]),
    )
}
