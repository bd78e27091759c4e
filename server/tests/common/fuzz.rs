//! The fuzz campaign over scan files (run by `bad_input.rs`, for N minutes by
//! `cargo xtask fuzz --minutes N`): mutations of real and synthetic scans (`mutate.rs`) decoded
//! with tight limits, each checked for a panic and for its peak allocation against
//! `2 × input + the caps`. A finding is kept as a recipe (the seed's name and the mutation's
//! random seed, never the file: the real scans' licences forbid copying them) in
//! `server/tests/fuzz_findings/`, and replayed by a regression test.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use xrcal_server::ingest::IngestError;
use xrcal_server::mcap_write::{ChunkCompression, write_messages};
use xrcal_shared::scan::ScanLimits;
use xrcal_shared::scan::encode::encode_scan;
use xrcal_shared::synth::{Lens, LidarPreset, SynthOptions, synthesize};

use super::mutate::mutate;

/// Decodes a file with limits: the result and the peak extra heap of the call, in bytes.
pub type Measure = fn(&[u8], &ScanLimits) -> (Result<(), IngestError>, usize);

/// Limits tighter than the defaults, so that the memory bound says something: every seed
/// decodes within them.
pub fn fuzz_limits() -> ScanLimits {
    ScanLimits {
        max_total_decompressed_bytes: 96 << 20,
        max_chunk_decompressed_bytes: 64 << 20,
        max_record_bytes: 64 << 20,
        max_points: 1_000_000,
        max_image_pixels: 8_000_000,
        max_total_image_pixels: 16_000_000,
        ..ScanLimits::default()
    }
}

/// The most a decode of `input_bytes` may allocate: twice the file, what its chunks may
/// decompress to, and its images decoded (RGB, plus a decoder's RGBA scratch for the largest).
pub fn memory_bound_bytes(input_bytes: usize, limits: &ScanLimits) -> u64 {
    2 * input_bytes as u64
        + limits.max_total_decompressed_bytes
        + 3 * limits.max_total_image_pixels
        + 4 * limits.max_image_pixels
}

const STAMP_NS: u64 = 1_700_000_000_000_000_000;
const SYNTHETIC: [&str; 4] = [
    "synth-vlp16-zstd",
    "synth-vlp16-lz4",
    "synth-vlp16-none",
    "synth-fisheye-zstd",
];
const DATA_PREFIX: &str = "data:";

/// A seed file rebuilt from its name: a synthetic scan, or `data:<path below ../shared/data>`.
pub fn seed_bytes(name: &str) -> Option<Vec<u8>> {
    if let Some(relative) = name.strip_prefix(DATA_PREFIX) {
        return std::fs::read(super::shared_data_dir()?.join(relative)).ok();
    }
    let (lens, compression) = match name {
        "synth-vlp16-zstd" => (Lens::PlumbBob, ChunkCompression::Zstd),
        "synth-vlp16-lz4" => (Lens::PlumbBob, ChunkCompression::Lz4),
        "synth-vlp16-none" => (Lens::PlumbBob, ChunkCompression::None),
        "synth-fisheye-zstd" => (Lens::Fisheye, ChunkCompression::Zstd),
        _ => return None,
    };
    let scan = synthesize(&SynthOptions {
        image_width: 320,
        image_height: 200,
        lens,
        ..SynthOptions::new(LidarPreset::Vlp16, 11)
    })
    .scan;
    let messages = encode_scan(&scan, STAMP_NS).ok()?;
    let file = write_messages(&messages, STAMP_NS, compression, Cursor::new(Vec::new())).ok()?;
    Some(file.into_inner())
}

/// Every seed's name: the synthetic ones, and each real scan when `../shared/data` is there.
pub fn seed_names() -> Vec<String> {
    let mut names: Vec<String> = SYNTHETIC.iter().map(|s| (*s).to_owned()).collect();
    if let Some(dir) = super::shared_data_dir() {
        for scan in super::scans_below(&dir) {
            if let Ok(relative) = scan.strip_prefix(&dir) {
                names.push(format!("{DATA_PREFIX}{}", relative.display()));
            }
        }
    }
    names
}

/// What one mutated file did wrong.
#[derive(Debug, Clone)]
pub struct Finding {
    pub seed: String,
    pub mutation_seed: u64,
    pub mutations: Vec<&'static str>,
    pub what: String,
}

/// Mutates `seed` with the generator `mutation_seed` starts and decodes the result: the
/// mutations, the outcome (`ok` or the error code) and a finding, if any.
pub fn run_one(
    seed_name: &str,
    seed: &[u8],
    mutation_seed: u64,
    measure: Measure,
) -> (Vec<&'static str>, String, Option<Finding>) {
    let limits = fuzz_limits();
    let mut rng = ChaCha8Rng::seed_from_u64(mutation_seed);
    let (file, mutations) = mutate(seed, &mut rng);
    let finding = |what: String| Finding {
        seed: seed_name.to_owned(),
        mutation_seed,
        mutations: mutations.clone(),
        what,
    };
    match catch_unwind(AssertUnwindSafe(|| measure(&file, &limits))) {
        Err(payload) => {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            let found = finding(format!("panic: {message}"));
            (mutations, "panic".into(), Some(found))
        }
        Ok((result, peak_bytes)) => {
            let outcome = match &result {
                Ok(()) => "ok".to_owned(),
                Err(e) => e.code().as_str().to_owned(),
            };
            let bound = memory_bound_bytes(file.len(), &limits);
            let found = (peak_bytes as u64 > bound).then(|| {
                finding(format!(
                    "peak allocation {peak_bytes} bytes over the bound {bound} for a {}-byte file ({outcome})",
                    file.len()
                ))
            });
            (mutations, outcome, found)
        }
    }
}

/// Where findings are kept as recipes.
pub fn findings_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_findings")
}

fn save(finding: &Finding) -> std::io::Result<PathBuf> {
    let dir = findings_dir();
    std::fs::create_dir_all(&dir)?;
    let safe: String = finding
        .seed
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let path = dir.join(format!("{safe}-{:016x}.json", finding.mutation_seed));
    let recipe = json!({
        "seed": finding.seed,
        "mutation_seed": finding.mutation_seed,
        "mutations": finding.mutations,
        "found": finding.what,
    });
    std::fs::write(&path, format!("{recipe:#}\n"))?;
    Ok(path)
}

/// A recipe from `findings_dir()`: the seed's name and the mutation seed.
pub fn read_recipe(path: &Path) -> Option<(String, u64)> {
    let recipe: serde_json::Value = serde_json::from_slice(&std::fs::read(path).ok()?).ok()?;
    Some((
        recipe["seed"].as_str()?.to_owned(),
        recipe["mutation_seed"].as_u64()?,
    ))
}

/// What a campaign did.
#[derive(Debug, Default)]
pub struct CampaignReport {
    pub executions: u64,
    pub outcomes: BTreeMap<String, u64>,
    pub mutations: BTreeMap<&'static str, u64>,
    pub findings: Vec<Finding>,
    pub slowest: Duration,
}

/// Runs mutated decodes for `duration`, the `i`-th with mutation seed `base_seed + i` on seed
/// `i mod n`; saves each finding's recipe.
pub fn run_campaign(duration: Duration, base_seed: u64, measure: Measure) -> CampaignReport {
    let seeds: Vec<(String, Vec<u8>)> = seed_names()
        .into_iter()
        .filter_map(|name| seed_bytes(&name).map(|bytes| (name, bytes)))
        .collect();
    let limits = fuzz_limits();
    for (name, bytes) in &seeds {
        let (result, peak) = measure(bytes, &limits);
        assert!(
            result.is_ok(),
            "seed {name} must decode unmutated: {result:?}"
        );
        let bound = memory_bound_bytes(bytes.len(), &limits);
        assert!(
            peak as u64 <= bound,
            "seed {name}: peak {peak} > bound {bound}"
        );
    }
    let mut report = CampaignReport::default();
    let started = Instant::now();
    let mut order = ChaCha8Rng::seed_from_u64(base_seed);
    while started.elapsed() < duration {
        let mutation_seed = base_seed.wrapping_add(report.executions);
        let (name, bytes) = &seeds[order.random_range(0..seeds.len())];
        let one = Instant::now();
        let (mutations, outcome, finding) = run_one(name, bytes, mutation_seed, measure);
        report.slowest = report.slowest.max(one.elapsed());
        report.executions += 1;
        *report.outcomes.entry(outcome).or_default() += 1;
        for m in mutations {
            *report.mutations.entry(m).or_default() += 1;
        }
        if let Some(finding) = finding {
            match save(&finding) {
                Ok(path) => eprintln!("fuzz: FOUND {} (recipe {})", finding.what, path.display()),
                Err(e) => eprintln!("fuzz: FOUND {} (recipe not saved: {e})", finding.what),
            }
            report.findings.push(finding);
        }
    }
    eprintln!(
        "fuzz: {} executions in {:.0} s ({:.1}/s) over {} seeds from seed {base_seed}, slowest {:.2} s",
        report.executions,
        started.elapsed().as_secs_f64(),
        report.executions as f64 / started.elapsed().as_secs_f64(),
        seeds.len(),
        report.slowest.as_secs_f64()
    );
    eprintln!("fuzz: outcomes {:?}", report.outcomes);
    eprintln!("fuzz: mutations {:?}", report.mutations);
    report
}
