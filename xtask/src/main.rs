//! Developer commands, as a Rust program so they work the same everywhere:
//!
//! - `cargo xtask test`: installs what is missing, then the fmt check, the layer check, the web
//!   build and the test build, each with clippy as the compiler of the workspace's crates
//!   (wasm32 and native: see [`ClippyAsCompiler`]), and every test.
//! - `cargo xtask build-web`: builds the wasm client into `web/pkg/`.
//! - `cargo xtask run`: builds everything and runs `xrcal serve --demo`.
//! - `cargo xtask setup`: only the installation step of `test`.
//! - `cargo xtask check-layers`: only the layer check of `test` (see `layers.rs`).
//! - `cargo xtask fuzz [--minutes N] [--seed S]`: the scan fuzz campaign of
//!   `server/tests/bad_input.rs` for N minutes (default 30) from seed S (default: the clock).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

mod layers;

/// Must equal the `wasm-bindgen` version in Cargo.lock.
const WASM_BINDGEN_VERSION: &str = "0.2.130";
const WASM_TARGET: &str = "wasm32-unknown-unknown";

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = workspace_root();
    std::env::set_current_dir(&root)?;
    match args.first().map(String::as_str) {
        Some("setup") => {
            setup()?;
            setup_apt()?;
            setup_npm(&root)?;
            setup_python(&root)
        }
        Some("build-web") => build_web(&root, None),
        Some("test") => test(&root, &args[1..]),
        Some("run") => run_demo(&root, &args[1..]),
        Some("check-layers") => layers::check(&root),
        Some("fuzz") => fuzz(&args[1..]),
        _ => {
            eprintln!("usage: cargo xtask <setup|build-web|test|run|check-layers|fuzz>");
            std::process::exit(2);
        }
    }
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// Cargo's target directory (`CARGO_TARGET_DIR` when set).
fn target_dir(root: &Path) -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root.join("target"), PathBuf::from)
}

/// The steps run so far and when each began, so `test` can print where the time went.
static STEPS: std::sync::Mutex<Vec<(String, std::time::Instant)>> =
    std::sync::Mutex::new(Vec::new());

fn step(title: &str) {
    eprintln!("\n==> {title}");
    if let Ok(mut steps) = STEPS.lock() {
        steps.push((title.to_owned(), std::time::Instant::now()));
    }
}

/// Prints each step's wall time (a step ends where the next begins).
fn print_step_times(finished: std::time::Instant) {
    let Ok(steps) = STEPS.lock() else { return };
    eprintln!("\nstep times:");
    for (i, (title, began)) in steps.iter().enumerate() {
        let ended = steps.get(i + 1).map_or(finished, |(_, next)| *next);
        eprintln!("  {:>7.1} s  {title}", (ended - *began).as_secs_f64());
    }
}

/// Runs a command, inheriting stdio, failing on a non-zero exit.
fn run(cmd: &mut Command) -> anyhow::Result<()> {
    eprintln!("$ {}", display(cmd));
    let status = cmd
        .status()
        .with_context(|| format!("starting {}", display(cmd)))?;
    if !status.success() {
        bail!("{} failed with {status}", display(cmd));
    }
    Ok(())
}

fn display(cmd: &Command) -> String {
    let mut text = cmd.get_program().to_string_lossy().into_owned();
    for arg in cmd.get_args() {
        text.push(' ');
        text.push_str(&arg.to_string_lossy());
    }
    text
}

fn output_of(cmd: &mut Command) -> Option<String> {
    let out = cmd.output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

fn cargo() -> Command {
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    // A RUSTFLAGS variable, even an empty one, would override .cargo/config.toml's wasm cfg.
    cmd.env_remove("RUSTFLAGS");
    cmd
}

/// Debian packages the tests need: Chromium for the browser tests (never a downloaded browser),
/// lavapipe (Mesa's software Vulkan) so wgpu renders without a GPU.
const APT_PACKAGES: &[(&str, &str)] = &[
    ("chromium", "/usr/bin/chromium"),
    (
        "mesa-vulkan-drivers",
        "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json",
    ),
    ("libegl1", "/usr/lib/x86_64-linux-gnu/libEGL.so.1"),
    ("libgl1-mesa-dri", "/usr/lib/x86_64-linux-gnu/dri"),
];

fn setup_apt() -> anyhow::Result<()> {
    step("setup: system packages");
    let missing: Vec<&str> = APT_PACKAGES
        .iter()
        .filter(|(_, probe)| !Path::new(probe).exists())
        .map(|(name, _)| *name)
        .collect();
    if missing.is_empty() {
        eprintln!(
            "{} already installed",
            APT_PACKAGES
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        );
        return Ok(());
    }
    let is_root = output_of(Command::new("id").arg("-u")).is_some_and(|id| id.trim() == "0");
    let apt = |args: &[&str]| {
        let mut cmd = if is_root {
            Command::new("apt-get")
        } else {
            let mut c = Command::new("sudo");
            c.arg("apt-get");
            c
        };
        cmd.args(args).env("DEBIAN_FRONTEND", "noninteractive");
        cmd
    };
    run(&mut apt(&["update", "-q"]))?;
    run(apt(&["install", "-y", "-q", "--no-install-recommends"]).args(&missing))?;
    Ok(())
}

fn setup_npm(root: &Path) -> anyhow::Result<()> {
    let tests = root.join("tests");
    if !tests.join("package.json").exists() {
        return Ok(());
    }
    step("setup: npm packages for the browser tests");
    let lock = tests.join("package-lock.json");
    let installed = tests.join("node_modules").join(".package-lock.json");
    let is_current = installed.exists()
        && lock.exists()
        && std::fs::metadata(&installed)?.modified()? >= std::fs::metadata(&lock)?.modified()?;
    if is_current {
        eprintln!("node_modules up to date");
        return Ok(());
    }
    // Never let a tool download a browser: the tests use Debian's Chromium.
    let mut npm = Command::new("npm");
    npm.current_dir(&tests)
        .env("PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD", "1")
        .env("PUPPETEER_SKIP_DOWNLOAD", "1")
        .args(if lock.exists() {
            ["ci", "--no-audit", "--no-fund"]
        } else {
            ["install", "--no-audit", "--no-fund"]
        });
    run(&mut npm)
}

/// The Python consumers the export test reads files with, in `tests/.venv`, installed again
/// when `tests/exports/requirements.txt` changes (a copy of it in the venv says what is in).
fn setup_python(root: &Path) -> anyhow::Result<()> {
    step("setup: Python packages for the export test");
    let requirements = root.join("tests").join("exports").join("requirements.txt");
    let venv = root.join("tests").join(".venv");
    let installed = venv.join("xrcal-requirements.txt");
    let wanted = std::fs::read(&requirements)?;
    if std::fs::read(&installed).is_ok_and(|have| have == wanted) {
        eprintln!("tests/.venv up to date");
        return Ok(());
    }
    let python = std::env::var("XRCAL_SETUP_PYTHON").unwrap_or_else(|_| "python3".into());
    run(Command::new(python)
        .arg("-m")
        .arg("venv")
        .arg("--clear")
        .arg(&venv))?;
    run(Command::new(venv.join("bin").join("pip"))
        .args(["install", "--quiet", "--disable-pip-version-check", "-r"])
        .arg(&requirements))?;
    std::fs::write(&installed, wanted)?;
    Ok(())
}

/// Installs what the tests need, skipping whatever is already there.
fn setup() -> anyhow::Result<()> {
    step("setup: rust wasm target");
    let targets = output_of(Command::new("rustup").args(["target", "list", "--installed"]))
        .unwrap_or_default();
    if targets.lines().any(|l| l.trim() == WASM_TARGET) {
        eprintln!("{WASM_TARGET} already installed");
    } else {
        run(Command::new("rustup").args(["target", "add", WASM_TARGET]))?;
    }

    step("setup: wasm-bindgen-cli");
    let installed = output_of(Command::new("wasm-bindgen").arg("--version")).unwrap_or_default();
    if installed.split_whitespace().nth(1) == Some(WASM_BINDGEN_VERSION) {
        eprintln!("wasm-bindgen {WASM_BINDGEN_VERSION} already installed");
    } else {
        // Without --locked: the tool's own lockfile names a crate version the mirror lacks.
        run(cargo().args([
            "install",
            "wasm-bindgen-cli",
            "--version",
            WASM_BINDGEN_VERSION,
        ]))?;
    }
    Ok(())
}

fn wasm_bindgen_binary() -> PathBuf {
    let home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")));
    match home.map(|h| h.join("bin").join("wasm-bindgen")) {
        Some(path) if path.exists() => path,
        _ => PathBuf::from("wasm-bindgen"),
    }
}

/// Clippy as the compiler of the workspace's own crates (`RUSTC_WORKSPACE_WRAPPER`), so one real
/// build both lints them and produces what the tests run: the dependencies compile once, not
/// once for `cargo clippy` (metadata only) and again for `cargo test`. Lints are errors.
#[derive(Debug)]
struct ClippyAsCompiler {
    driver: PathBuf,
}

impl ClippyAsCompiler {
    /// Clippy's driver of the active toolchain, installing the component when missing.
    fn find() -> anyhow::Result<Self> {
        let which = |name: &str| {
            output_of(Command::new("rustup").args(["which", name]))
                .map(|path| PathBuf::from(path.trim()))
                .filter(|path| path.exists())
        };
        if which("clippy-driver").is_none() {
            run(Command::new("rustup").args(["component", "add", "clippy"]))?;
        }
        let driver = which("clippy-driver").context("clippy-driver is not installed")?;
        Ok(Self { driver })
    }

    fn apply<'a>(&self, cmd: &'a mut Command) -> &'a mut Command {
        // `cargo clippy -- -D warnings` passes the same, joined this way, to the driver.
        cmd.env("RUSTC_WORKSPACE_WRAPPER", &self.driver).env(
            "CLIPPY_ARGS",
            "-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__",
        )
    }
}

/// Builds the wasm client (profile `web`) into `web/pkg/`; with `lints`, clippy checks the
/// client and `shared` for wasm32 in the same build.
fn build_web(root: &Path, lints: Option<&ClippyAsCompiler>) -> anyhow::Result<()> {
    setup()?;
    step(if lints.is_some() {
        "build-web: wasm client, with clippy"
    } else {
        "build-web: wasm client"
    });
    let mut build = cargo();
    build.args([
        "build",
        "-p",
        "xrcal-client",
        "--target",
        WASM_TARGET,
        "--profile",
        WEB_PROFILE,
    ]);
    if let Some(lints) = lints {
        lints.apply(&mut build);
    }
    run(&mut build)?;
    let wasm = target_dir(root)
        .join(WASM_TARGET)
        .join(WEB_PROFILE)
        .join("xrcal_client.wasm");
    let out_dir = root.join("web").join("pkg");
    std::fs::create_dir_all(&out_dir)?;
    run(Command::new(wasm_bindgen_binary())
        .args(["--target", "web", "--no-typescript", "--out-dir"])
        .arg(&out_dir)
        .arg(&wasm))?;
    eprintln!("web client written to {}", out_dir.display());
    Ok(())
}

/// The Cargo profile of the browser client (`[profile.web]` in Cargo.toml).
const WEB_PROFILE: &str = "web";

fn test(root: &Path, extra: &[String]) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    setup()?;
    setup_apt()?;
    setup_npm(root)?;
    setup_python(root)?;
    let lints = ClippyAsCompiler::find()?;
    step("fmt");
    run(cargo().args(["fmt", "--all", "--check"]))?;
    step("layers");
    layers::check(root)?;
    build_web(root, Some(&lints))?;
    // Built apart from running, so the step times show compile and test time separately; every
    // target (benches and examples too) is built, and linted, as `cargo clippy --all-targets`
    // would.
    step("tests: build, with clippy");
    run(lints.apply(cargo().args(["test", "--workspace", "--all-targets", "--no-run"])))?;
    step("tests: run");
    run(lints
        .apply(cargo().args(["test", "--workspace"]))
        .args(extra))?;
    print_step_times(std::time::Instant::now());
    eprintln!(
        "\nall checks passed in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The fuzz campaign test alone, for longer and from a new seed each run unless one is given;
/// built like `test` builds it, so the two share their build.
fn fuzz(args: &[String]) -> anyhow::Result<()> {
    let mut minutes: f64 = 30.0;
    let mut seed: Option<u64> = None;
    let mut rest = args.iter();
    while let Some(flag) = rest.next() {
        let value = rest
            .next()
            .with_context(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--minutes" => minutes = value.parse().context("--minutes takes a number")?,
            "--seed" => seed = Some(value.parse().context("--seed takes an integer")?),
            other => bail!("unknown option {other} (fuzz takes --minutes N and --seed S)"),
        }
    }
    let seed = match seed {
        Some(seed) => seed,
        None => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .as_secs()
            .wrapping_mul(1_000_003),
    };
    let lints = ClippyAsCompiler::find()?;
    step(&format!("fuzz: {minutes} minutes from seed {seed}"));
    run(lints
        .apply(cargo().args([
            "test",
            "-p",
            "xrcal-server",
            "--test",
            "bad_input",
            "fuzz_campaign",
            "--",
            "--nocapture",
        ]))
        .env("XRCAL_FUZZ_SECONDS", format!("{:.0}", minutes * 60.0))
        .env("XRCAL_FUZZ_SEED", seed.to_string()))
}

fn run_demo(root: &Path, extra: &[String]) -> anyhow::Result<()> {
    build_web(root, None)?;
    step("build xrcal");
    run(cargo().args(["build", "--release", "-p", "xrcal-server"]))?;
    let xrcal = target_dir(root).join("release").join("xrcal");
    step("xrcal serve --demo (Ctrl-C stops it)");
    run(Command::new(&xrcal)
        .args(["serve", "--demo"])
        .args(extra)
        .env("XRCAL_WEB_DIR", root.join("web")))
}
