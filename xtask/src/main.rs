//! Developer commands, as a Rust program so they work the same everywhere:
//!
//! - `cargo xtask test`: installs what is missing, then fmt check, clippy (native and wasm32),
//!   every test, and the web build.
//! - `cargo xtask build-web`: builds the wasm client into `web/pkg/`.
//! - `cargo xtask run`: builds everything and runs `xrcal serve --demo`.
//! - `cargo xtask setup`: only the installation step of `test`.
//! - `cargo xtask check-layers`: only the layer check of `test` (see `layers.rs`).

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
            setup_npm(&root)
        }
        Some("build-web") => build_web(&root, true),
        Some("test") => test(&root, &args[1..]),
        Some("run") => run_demo(&root, &args[1..]),
        Some("check-layers") => layers::check(&root),
        _ => {
            eprintln!("usage: cargo xtask <setup|build-web|test|run|check-layers>");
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

fn build_web(root: &Path, release: bool) -> anyhow::Result<()> {
    setup()?;
    step("build-web: wasm client");
    let target_dir = target_dir(root).join("wasm");
    let mut build = cargo();
    build
        .args(["build", "-p", "xrcal-client", "--target", WASM_TARGET])
        .arg("--target-dir")
        .arg(&target_dir);
    if release {
        build.arg("--release");
    }
    run(&mut build)?;
    let profile = if release { "release" } else { "debug" };
    let wasm = target_dir
        .join(WASM_TARGET)
        .join(profile)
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

fn test(root: &Path, extra: &[String]) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    setup()?;
    setup_apt()?;
    setup_npm(root)?;
    step("fmt");
    run(cargo().args(["fmt", "--all", "--check"]))?;
    step("layers");
    layers::check(root)?;
    step("clippy (native)");
    run(cargo().args([
        "clippy",
        "--workspace",
        "--all-targets",
        "--",
        "-D",
        "warnings",
    ]))?;
    step("clippy (wasm32)");
    run(cargo().args([
        "clippy",
        "-p",
        "xrcal-shared",
        "-p",
        "xrcal-client",
        "--target",
        WASM_TARGET,
        "--target-dir",
        &target_dir(root).join("wasm").to_string_lossy(),
        "--",
        "-D",
        "warnings",
    ]))?;
    build_web(root, true)?;
    // Built apart from running, so the step times show compile and test time separately.
    step("tests: build");
    run(cargo()
        .args(["test", "--workspace", "--no-run"])
        .args(extra))?;
    step("tests: run");
    run(cargo().args(["test", "--workspace"]).args(extra))?;
    print_step_times(std::time::Instant::now());
    eprintln!(
        "\nall checks passed in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn run_demo(root: &Path, extra: &[String]) -> anyhow::Result<()> {
    build_web(root, true)?;
    step("build xrcal");
    run(cargo().args(["build", "--release", "-p", "xrcal-server"]))?;
    let xrcal = target_dir(root).join("release").join("xrcal");
    step("xrcal serve --demo (Ctrl-C stops it)");
    run(Command::new(&xrcal)
        .args(["serve", "--demo"])
        .args(extra)
        .env("XRCAL_WEB_DIR", root.join("web")))
}
