//! The layer check: reads the `crate::…` paths and `use` lines of the sources and fails when a
//! module reaches upward. In the server, modules sit in layers (`SERVER_LAYERS`, lowest first)
//! and may use only modules of lower layers; `shared` uses no IO (no IO crate, no `std::fs`,
//! `std::net`, `std::process`, `std::env`, `std::thread`, no clock).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

/// The server's modules by layer, lowest first. A module may use the modules of lower layers,
/// never its own layer's other modules or higher ones. `lib.rs` and `main.rs` sit on top.
pub const SERVER_LAYERS: &[&[&str]] = &[
    // Pure helpers and adapters with no service state.
    &[
        "clock",
        "ids",
        "config",
        "ingest",
        "mcap_write",
        "export",
        "metrics",
        "render",
        "threads",
        "budget",
    ],
    // Durable state.
    &["storage", "blobs"],
    // What builds on the store alone.
    &["notify", "auth"],
    // The service's operations.
    &["service"],
    // Their callers that are not HTTP.
    &["worker", "janitor", "demo"],
    // HTTP translates requests into service calls.
    &["http"],
    // The command line starts everything.
    &["cli"],
];

/// Paths `shared` must not use outside its tests: it is pure and builds for wasm32.
const SHARED_FORBIDDEN: &[&str] = &[
    "std::fs",
    "std::net",
    "std::process",
    "std::env",
    "std::thread",
    "std::time::Instant",
    "std::time::SystemTime",
    "tokio",
    "sqlx",
    "reqwest",
    "axum",
    "hyper",
    "tower",
    "mcap",
    "wgpu",
    "web_sys",
    "js_sys",
    "wasm_bindgen",
];

/// One finding.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Violation {
    /// The file.
    pub file: PathBuf,
    /// Line number, from 1.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}: {}", self.file.display(), self.line, self.message)
    }
}

/// Runs both checks on the workspace at `root`; fails with every violation listed.
pub fn check(root: &Path) -> anyhow::Result<()> {
    let mut violations = check_server(&root.join("server/src"), SERVER_LAYERS)?;
    violations.extend(check_shared(&root.join("shared/src"))?);
    if violations.is_empty() {
        eprintln!("layers: server modules use only lower layers; shared uses no IO");
        return Ok(());
    }
    for v in &violations {
        eprintln!("{v}");
    }
    bail!("{} layer violations", violations.len())
}

/// The layer of each server module, and a violation for every `crate::X` that is not lower.
pub fn check_server(src: &Path, layers: &[&[&str]]) -> anyhow::Result<Vec<Violation>> {
    let layer_of = |module: &str| layers.iter().position(|l| l.contains(&module));
    let mut violations = Vec::new();
    for file in rust_files(src)? {
        let relative = file.strip_prefix(src).unwrap_or(&file);
        let module = top_module(relative);
        if matches!(module.as_str(), "lib" | "main") {
            continue;
        }
        let Some(own) = layer_of(&module) else {
            violations.push(Violation {
                file: file.clone(),
                line: 1,
                message: format!("module `{module}` is in no layer; add it to SERVER_LAYERS"),
            });
            continue;
        };
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("reading {}", file.display()))?;
        for (line, used) in crate_uses(&text) {
            if used == module {
                continue;
            }
            let allowed = layer_of(&used).is_some_and(|layer| layer < own);
            if !allowed {
                violations.push(Violation {
                    file: file.clone(),
                    line,
                    message: format!(
                        "`{module}` (layer {own}) uses `crate::{used}` ({}); a module uses only lower layers",
                        layer_of(&used).map_or("in no layer".to_owned(), |l| format!("layer {l}"))
                    ),
                });
            }
        }
    }
    Ok(violations)
}

/// A violation for every IO path `shared` uses outside its tests.
pub fn check_shared(src: &Path) -> anyhow::Result<Vec<Violation>> {
    let mut violations = Vec::new();
    for file in rust_files(src)? {
        if file.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("reading {}", file.display()))?;
        for (index, line) in code_lines(&text) {
            for forbidden in SHARED_FORBIDDEN {
                if mentions_path(line, forbidden) {
                    violations.push(Violation {
                        file: file.clone(),
                        line: index,
                        message: format!("shared is pure (no IO) but uses `{forbidden}`"),
                    });
                }
            }
        }
    }
    Ok(violations)
}

fn top_module(relative: &Path) -> String {
    let first = relative
        .components()
        .next()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .unwrap_or_default();
    first.trim_end_matches(".rs").to_owned()
}

fn rust_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(dir) = pending.pop() {
        for entry in
            std::fs::read_dir(&dir).with_context(|| format!("listing {}", dir.display()))?
        {
            let path = entry?.path();
            if path.is_dir() {
                pending.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

/// Lines with their numbers, comments removed, up to a `#[cfg(test)]` (the tests below it may
/// use what they test with).
fn code_lines(text: &str) -> Vec<(usize, &str)> {
    let mut lines = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("#[cfg(test)]") {
            break;
        }
        let code = line.split("//").next().unwrap_or("");
        lines.push((i + 1, code));
    }
    lines
}

/// Whether `line` mentions the path `path` (`std::fs` matches `std::fs::read` and
/// `use std::fs;`, not `std::fsx`; a crate name matches `tokio::…` and `use tokio`).
fn mentions_path(line: &str, path: &str) -> bool {
    let bytes = line.as_bytes();
    let mut from = 0;
    while let Some(found) = line[from..].find(path) {
        let start = from + found;
        let end = start + path.len();
        let before_ok = start == 0 || !is_ident_byte(bytes[start - 1]) && bytes[start - 1] != b':';
        let after_ok = end == bytes.len() || !is_ident_byte(bytes[end]);
        if before_ok && after_ok {
            return true;
        }
        from = end;
    }
    false
}

fn is_ident_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

/// Every top-level module named after `crate::`, with its line, including each name of a
/// grouped `use crate::{a, b::c}` (over several lines).
fn crate_uses(text: &str) -> Vec<(usize, String)> {
    let code: String = code_lines(text)
        .iter()
        .map(|(_, line)| format!("{line}\n"))
        .collect();
    let line_at = |offset: usize| code[..offset].matches('\n').count() + 1;
    let mut found = BTreeSet::new();
    let mut from = 0;
    while let Some(position) = code[from..].find("crate::") {
        let start = from + position;
        let after = start + "crate::".len();
        from = after;
        if start > 0
            && (is_ident_byte(code.as_bytes()[start - 1]) || code.as_bytes()[start - 1] == b'$')
        {
            continue; // `xrcal_crate::`, `$crate::`
        }
        let rest = &code[after..];
        if rest.starts_with('{') {
            let mut depth = 0;
            let mut entry_start = 1;
            for (i, c) in rest.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' | ',' if depth == 1 => {
                        let entry = &rest[entry_start..i];
                        let trimmed = entry.trim_start();
                        let name = leading_ident(trimmed);
                        if !name.is_empty() && name != "self" {
                            let offset = after + entry_start + (entry.len() - trimmed.len());
                            found.insert((line_at(offset), name));
                        }
                        entry_start = i + 1;
                        if c == '}' {
                            break;
                        }
                    }
                    '}' => depth -= 1,
                    _ => {}
                }
            }
        } else {
            let name = leading_ident(rest);
            if !name.is_empty() {
                found.insert((line_at(after), name));
            }
        }
    }
    found.into_iter().collect()
}

fn leading_ident(text: &str) -> String {
    text.bytes()
        .take_while(|b| is_ident_byte(*b))
        .map(char::from)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A throwaway source tree.
    fn tree(name: &str, files: &[(&str, &str)]) -> PathBuf {
        let root = std::env::temp_dir().join(format!("xtask-layers-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for (path, text) in files {
            let path = root.join(path);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, text).unwrap();
        }
        root
    }

    const LAYERS: &[&[&str]] = &[&["storage"], &["service"], &["worker"], &["http"]];

    #[test]
    fn a_worker_that_uses_http_is_refused() {
        let root = tree(
            "worker",
            &[
                (
                    "worker/mod.rs",
                    "use crate::service::AppState;\nuse crate::http::AppState;\n",
                ),
                (
                    "http/mod.rs",
                    "use crate::service::AppState;\nuse crate::worker;\n",
                ),
                (
                    "service/mod.rs",
                    "// crate::http in a comment is fine\nuse crate::storage::Store;\n",
                ),
                ("storage/mod.rs", "use super::x;\n"),
            ],
        );
        let violations = check_server(&root, LAYERS).unwrap();
        assert_eq!(violations.len(), 1, "{violations:?}");
        assert_eq!(violations[0].line, 2);
        assert!(
            violations[0].message.contains("crate::http"),
            "{}",
            violations[0]
        );
        std::fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn grouped_imports_and_unknown_modules_are_checked() {
        let root = tree(
            "grouped",
            &[
                (
                    "storage/mod.rs",
                    "use crate::{\n    storage::x,\n    service::{a, b},\n};\n",
                ),
                ("stray.rs", "fn f() {}\n"),
            ],
        );
        let mut violations = check_server(&root, LAYERS).unwrap();
        violations.sort();
        assert_eq!(violations.len(), 2, "{violations:?}");
        assert!(violations[0].message.contains("crate::service"));
        assert_eq!(violations[0].line, 3);
        assert!(violations[1].message.contains("in no layer"));
        std::fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn shared_may_not_do_io_outside_tests() {
        let root = tree(
            "shared",
            &[
                (
                    "scan/mod.rs",
                    "use std::io::Cursor;\nfn f() { std::fs::read(\"x\"); }\n",
                ),
                ("mesh/mod.rs", "#[cfg(test)]\nmod tests { use std::fs; }\n"),
                ("render/tests.rs", "use std::fs;\n"),
                ("pose.rs", "use tokio_like::x; // std::fs in a comment\n"),
            ],
        );
        let violations = check_shared(&root).unwrap();
        assert_eq!(violations.len(), 1, "{violations:?}");
        assert!(violations[0].message.contains("std::fs"));
        assert_eq!(violations[0].line, 2);
        std::fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn this_workspace_keeps_its_layers() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
        let mut violations = check_server(&root.join("server/src"), SERVER_LAYERS).unwrap();
        violations.extend(check_shared(&root.join("shared/src")).unwrap());
        assert!(violations.is_empty(), "{violations:#?}");
    }
}
