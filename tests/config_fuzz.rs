//! Fuzz-style checks of every input `flexlinkd`, `flexlink-plant` and
//! `flexlink design` read at start-up (issue 18): the config with its two
//! gains files, and the iceoryx2 config.
//!
//! What must hold for every case: no panic; a refused input exits 2 (bad
//! input) with a message that names a key or the file; an accepted config
//! goes through the daemon's whole start-up analysis
//! ([`daemon::startup_analysis`]: the sampled loop on the configured plant
//! and on the robustness set, the K_pf table) and is accepted or refused
//! with a message naming a key. `1e300` and `"NaN"` are never accepted.
//!
//! - In process (cheap, so wide): every numeric key of `config/default.toml`
//!   and a few entries of each gains matrix at 0, −0, 10⁻³⁰⁰, 10³⁰⁰ and
//!   "NaN" (integer keys also at −1 and i64::MAX), the reproducer,
//!   random bytes, random valid TOML and randomly mutated defaults as the
//!   config, and random bytes, random TOML and cut or mutated copies of
//!   the deployed iceoryx2 config as `--iceoryx-config`, whose refusals
//!   must quote nothing of the file.
//! - As real processes (a smaller set): the reproducers and a few of each
//!   kind, on the binaries cargo built for this test run.
//!
//! The random cases come from a fixed seed (`FLEXLINK_FUZZ_SEED` overrides
//! it, `FLEXLINK_FUZZ_CASES` sets how many); a failure prints its case. `FLEXLINK_TEST_BIN_DIR` points the
//! process part at another build's binaries, e.g. to show that it fails
//! on an older one: `FLEXLINK_TEST_BIN_DIR=/work/main/target/release`.

mod common;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use common::{Kid, prefix};
use flexlink::daemon::{self, DaemonError, DaemonOptions};
use flexlink_model::config::{DEFAULT_FLEXLINK_GAINS_TOML, DEFAULT_GAINS_TOML, DEFAULT_TOML};

// ------------------------------------------------------------- random

/// How many random cases of each kind: `FLEXLINK_FUZZ_CASES`, else
/// `default` (kept small for CI; raise it to fuzz for longer locally).
fn case_count(default: usize) -> usize {
    std::env::var("FLEXLINK_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// SplitMix64: small, fast, and the same sequence everywhere.
struct Rng(u64);

impl Rng {
    fn new(salt: u64) -> Self {
        let seed = std::env::var("FLEXLINK_FUZZ_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(0x18_f1e8_11c4_2026);
        Self(seed ^ salt.wrapping_mul(0x9e37_79b9_7f4a_7c15))
    }
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
    /// A float spread over the whole range: sign, exponent 10^-320..10^308.
    fn wide_float(&mut self) -> f64 {
        let e = -320.0 + 628.0 * (self.next() as f64 / u64::MAX as f64);
        let x = 10f64.powf(e);
        if self.next() & 1 == 0 { x } else { -x }
    }
    /// A short lower-case token no config text contains.
    fn token(&mut self) -> String {
        format!("zq{:08x}", self.next() as u32)
    }
    /// A random TOML value, nested up to `depth`.
    fn value(&mut self, depth: usize) -> toml::Value {
        match self.below(if depth == 0 { 6 } else { 8 }) {
            0 => toml::Value::Float(self.wide_float()),
            1 => toml::Value::Integer(self.next() as i64),
            2 => toml::Value::Boolean(self.next() & 1 == 0),
            3 => toml::Value::String(self.token()),
            4 => toml::Value::String("NaN".into()),
            5 => toml::Value::Float([0.0, -0.0, 1e-300, 1e300][self.below(4)]),
            6 => toml::Value::Array((0..self.below(4)).map(|_| self.value(depth - 1)).collect()),
            _ => toml::Value::Table(self.table(depth - 1)),
        }
    }
    fn table(&mut self, depth: usize) -> toml::Table {
        (0..1 + self.below(4))
            .map(|_| (self.token(), self.value(depth)))
            .collect()
    }
}

// ------------------------------------------------------ the key space

/// One step of a key path.
#[derive(Debug, Clone, PartialEq)]
enum Seg {
    Key(String),
    Index(usize),
}

/// Which file a key lives in.
#[derive(Debug, Clone, Copy, PartialEq)]
enum File {
    Config,
    Gains,
    Flexlink,
}

impl File {
    /// How errors name the file's keys.
    fn prefix(self) -> &'static str {
        match self {
            Self::Config => "",
            Self::Gains => "gains.",
            Self::Flexlink => "flexlink_gains.",
        }
    }
}

/// A numeric leaf of one of the default files.
#[derive(Debug, Clone)]
struct Leaf {
    file: File,
    path: Vec<Seg>,
    integer: bool,
}

impl Leaf {
    /// As written: `piezo.stations[1]`, `gains.g1[0][1]`.
    fn name(&self) -> String {
        let mut s = self.file.prefix().to_string();
        for (i, seg) in self.path.iter().enumerate() {
            match seg {
                Seg::Key(k) if i == 0 => s.push_str(k),
                Seg::Key(k) => {
                    s.push('.');
                    s.push_str(k);
                }
                Seg::Index(n) => s.push_str(&format!("[{n}]")),
            }
        }
        s
    }
    /// The key an error must name: the name without its indices (list
    /// rules name the whole list).
    fn key(&self) -> String {
        let n = self.name();
        n.split('[').next().unwrap_or(&n).to_string()
    }
}

fn walk(v: &toml::Value, file: File, path: &mut Vec<Seg>, out: &mut Vec<Leaf>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                path.push(Seg::Key(k.clone()));
                walk(x, file, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) => {
            // A matrix (array of arrays): a corner, its neighbour and the
            // last diagonal entry stand for all (each accepted case costs
            // a whole start-up analysis). A list: every entry.
            let matrix = a.first().is_some_and(toml::Value::is_array);
            let picks: Vec<(usize, Option<usize>)> = if matrix {
                let n = a.len();
                vec![(0, Some(0)), (0, Some(1)), (n - 1, Some(n - 1))]
            } else {
                (0..a.len()).map(|i| (i, None)).collect()
            };
            for (i, j) in picks {
                path.push(Seg::Index(i));
                match j {
                    Some(j) => {
                        path.push(Seg::Index(j));
                        walk(&a[i][j], file, path, out);
                        path.pop();
                    }
                    None => walk(&a[i], file, path, out),
                }
                path.pop();
            }
        }
        toml::Value::Integer(_) | toml::Value::Float(_) => out.push(Leaf {
            file,
            path: path.clone(),
            integer: v.is_integer(),
        }),
        _ => {}
    }
}

fn parse(text: &str) -> toml::Value {
    toml::Value::Table(text.parse::<toml::Table>().expect("a default file parses"))
}

/// Every numeric key of the three default files.
fn numeric_leaves() -> Vec<Leaf> {
    let mut out = Vec::new();
    for (file, text) in [
        (File::Config, DEFAULT_TOML),
        (File::Gains, DEFAULT_GAINS_TOML),
        (File::Flexlink, DEFAULT_FLEXLINK_GAINS_TOML),
    ] {
        walk(&parse(text), file, &mut Vec::new(), &mut out);
    }
    out
}

/// Every key path of the default config (`beam.length`, …), every table
/// path with a dot (`model.`, under which an unknown key `model.x` is
/// named) or a colon (`beam: missing field`), for "names a key".
fn config_keys() -> Vec<String> {
    fn keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
        for (k, v) in t {
            let p = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(sub) => {
                    out.push(format!("{p}."));
                    out.push(format!("{p}: "));
                    keys(sub, &p, out)
                }
                _ => out.push(p),
            }
        }
    }
    let mut out = Vec::new();
    keys(&DEFAULT_TOML.parse::<toml::Table>().unwrap(), "", &mut out);
    out.extend(["gains.".to_string(), "flexlink_gains.".to_string()]);
    out
}

fn set(root: &mut toml::Value, path: &[Seg], new: toml::Value) {
    let mut cur = root;
    for seg in path {
        cur = match seg {
            Seg::Key(k) => cur.get_mut(k.as_str()).expect("key in the default"),
            Seg::Index(i) => cur.get_mut(*i).expect("index in the default"),
        };
    }
    *cur = new;
}

// --------------------------------------------------------- the cases

/// The three files of one case, as text.
#[derive(Debug, Clone)]
struct Inputs {
    config: Vec<u8>,
    gains: String,
    flexlink: String,
}

impl Inputs {
    fn defaults() -> Self {
        Self {
            config: DEFAULT_TOML.as_bytes().to_vec(),
            gains: DEFAULT_GAINS_TOML.into(),
            flexlink: DEFAULT_FLEXLINK_GAINS_TOML.into(),
        }
    }
    /// The defaults with `edits` applied to their parsed tables.
    fn edited(edits: &[(&Leaf, toml::Value)]) -> Self {
        let mut files = [
            parse(DEFAULT_TOML),
            parse(DEFAULT_GAINS_TOML),
            parse(DEFAULT_FLEXLINK_GAINS_TOML),
        ];
        for (leaf, v) in edits {
            let i = match leaf.file {
                File::Config => 0,
                File::Gains => 1,
                File::Flexlink => 2,
            };
            set(&mut files[i], &leaf.path, v.clone());
        }
        let text = |v: &toml::Value| toml::to_string(v).expect("serialises");
        Self {
            config: text(&files[0]).into_bytes(),
            gains: text(&files[1]),
            flexlink: text(&files[2]),
        }
    }
    /// Writes them into `dir`; returns the config's path.
    fn write(&self, dir: &Path) -> PathBuf {
        let cfg = dir.join("config.toml");
        std::fs::write(&cfg, &self.config).unwrap();
        std::fs::write(dir.join("gains.toml"), &self.gains).unwrap();
        std::fs::write(dir.join("gains-flexlink.toml"), &self.flexlink).unwrap();
        cfg
    }
}

/// What a case must do.
#[derive(Debug, Clone)]
enum Expect {
    /// Be refused naming this key (or the file).
    Refused(String),
    /// Be refused naming this key if refused; it may be accepted.
    MaybeAccepted(String),
}

#[derive(Debug, Clone)]
struct Case {
    label: String,
    inputs: Inputs,
    expect: Expect,
}

fn extreme_values(integer: bool) -> Vec<(toml::Value, bool)> {
    // (value, must be refused)
    let mut v = vec![
        (toml::Value::Float(0.0), false),
        (toml::Value::Float(-0.0), false),
        (toml::Value::Float(1e-300), false),
        (toml::Value::Float(1e300), true),
        (toml::Value::String("NaN".into()), true),
    ];
    if integer {
        v.push((toml::Value::Integer(0), false));
        v.push((toml::Value::Integer(-1), false));
        v.push((toml::Value::Integer(i64::MAX), false));
    }
    v
}

/// Every numeric key at every extreme value, and the reproducer.
fn extreme_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    for leaf in numeric_leaves() {
        for (value, refuse) in extreme_values(leaf.integer) {
            let key = leaf.key();
            cases.push(Case {
                label: format!("{} = {value}", leaf.name()),
                inputs: Inputs::edited(&[(&leaf, value)]),
                expect: if refuse {
                    Expect::Refused(key)
                } else {
                    Expect::MaybeAccepted(key)
                },
            });
        }
    }
    cases.push(reproducer());
    cases
}

fn config_leaf(name: &str) -> Leaf {
    numeric_leaves()
        .into_iter()
        .find(|l| l.file == File::Config && l.name() == name)
        .unwrap_or_else(|| panic!("{name} is not a numeric key of the default config"))
}

/// Issue 18's first reproducer: a desired force of 1e100 N, with a force
/// limit that does not refuse it first.
fn reproducer() -> Case {
    let d = config_leaf("control.force.desired");
    let l = config_leaf("supervisor.force_limit");
    Case {
        label: "control.force.desired = 1e100, supervisor.force_limit = 1e301".into(),
        inputs: Inputs::edited(&[
            (&d, toml::Value::Float(1e100)),
            (&l, toml::Value::Float(1e301)),
        ]),
        expect: Expect::Refused("control.force.desired".into()),
    }
}

/// Random bytes, random TOML and randomly mutated defaults as the config.
fn random_cases(rng: &mut Rng, n: usize) -> Vec<Case> {
    let leaves = numeric_leaves();
    let mut cases = Vec::new();
    for i in 0..n {
        let case = match i % 5 {
            4 => {
                // Keys scaled by up to 10^±8 from their defaults: mostly
                // within their ranges, so the analysis runs on strange
                // but accepted plants.
                let defaults = [
                    parse(DEFAULT_TOML),
                    parse(DEFAULT_GAINS_TOML),
                    parse(DEFAULT_FLEXLINK_GAINS_TOML),
                ];
                let picks: Vec<(&Leaf, toml::Value)> = (0..1 + rng.below(6))
                    .map(|_| {
                        let leaf = &leaves[rng.below(leaves.len())];
                        let file = match leaf.file {
                            File::Config => 0,
                            File::Gains => 1,
                            File::Flexlink => 2,
                        };
                        let mut v = &defaults[file];
                        for seg in &leaf.path {
                            v = match seg {
                                Seg::Key(k) => &v[k.as_str()],
                                Seg::Index(i) => &v[*i],
                            };
                        }
                        let x = v
                            .as_float()
                            .or(v.as_integer().map(|i| i as f64))
                            .unwrap_or(1.0);
                        let scale = 10f64.powf(-8.0 + 16.0 * (rng.next() as f64 / u64::MAX as f64));
                        let x = if x == 0.0 { scale * 1e-3 } else { x * scale };
                        let v = if leaf.integer {
                            toml::Value::Integer(x.clamp(-1e18, 1e18) as i64)
                        } else {
                            toml::Value::Float(x)
                        };
                        (leaf, v)
                    })
                    .collect();
                let label = picks
                    .iter()
                    .map(|(l, v)| format!("{} = {v}", l.name()))
                    .collect::<Vec<_>>()
                    .join(", ");
                Case {
                    label: format!("scaled default: {label}"),
                    inputs: Inputs::edited(&picks),
                    expect: Expect::MaybeAccepted(String::new()),
                }
            }
            0 => {
                let len = rng.below(4000);
                Case {
                    label: format!("{len} random bytes as the config"),
                    inputs: Inputs {
                        config: rng.bytes(len),
                        ..Inputs::defaults()
                    },
                    expect: Expect::MaybeAccepted(String::new()),
                }
            }
            1 => {
                let t = toml::Value::Table(rng.table(3));
                Case {
                    label: format!("random TOML as the config: {t}"),
                    inputs: Inputs {
                        config: toml::to_string(&t).unwrap().into_bytes(),
                        ..Inputs::defaults()
                    },
                    // A random table lacks every key of the schema.
                    expect: Expect::Refused("beam".into()),
                }
            }
            2 => {
                // The default with a byte overwritten (may still be valid).
                let mut bytes = DEFAULT_TOML.as_bytes().to_vec();
                let at = rng.below(bytes.len());
                bytes[at] = rng.next() as u8;
                Case {
                    label: format!("the default config with byte {at} = {:#04x}", bytes[at]),
                    inputs: Inputs {
                        config: bytes,
                        ..Inputs::defaults()
                    },
                    expect: Expect::MaybeAccepted(String::new()),
                }
            }
            _ => {
                let picks: Vec<(&Leaf, toml::Value)> = (0..1 + rng.below(4))
                    .map(|_| (&leaves[rng.below(leaves.len())], rng.value(1)))
                    .collect();
                let label = picks
                    .iter()
                    .map(|(l, v)| format!("{} = {v}", l.name()))
                    .collect::<Vec<_>>()
                    .join(", ");
                Case {
                    label: format!("mutated default: {label}"),
                    inputs: Inputs::edited(&picks),
                    expect: Expect::MaybeAccepted(String::new()),
                }
            }
        };
        cases.push(case);
    }
    cases
}

// --------------------------------------------------- in-process checks

/// A valid iceoryx2 config in `dir` (loading it touches no shared memory).
fn iceoryx_config(dir: &Path) -> PathBuf {
    let p = dir.join("iceoryx2.toml");
    std::fs::write(
        &p,
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"flexlink_fuzz_{}_\"\n",
            dir.join("iceoryx2").display(),
            std::process::id()
        ),
    )
    .unwrap();
    p
}

/// Whether `msg` names one of `keys`, or `extra` (if not empty).
/// (`Expect`'s key: empty means "a key or the file".)
fn names_a_key(msg: &str, keys: &[String], extra: &str) -> bool {
    (!extra.is_empty() && msg.contains(extra))
        || keys.iter().any(|k| msg.contains(k.as_str()))
        // serde names an unknown key itself: "x: unknown field `x`, …".
        || msg.contains("unknown field `")
}

/// Runs one case through `daemon::load_config` and, if accepted,
/// `daemon::startup_analysis`; returns a failure description, if any.
fn check(case: &Case, dir: &Path, keys: &[String]) -> Option<String> {
    let cfg = case.inputs.write(dir);
    let opts = DaemonOptions {
        config: Some(cfg.clone()),
        iceoryx_config: Some(iceoryx_config(dir)),
        lockstep: true,
        ..Default::default()
    };
    let run = || -> Result<Option<DaemonError>, DaemonError> {
        let loaded = daemon::load_config(&opts)?;
        // Accepted: the whole start-up analysis must run.
        Ok(daemon::startup_analysis(&opts, &loaded).err())
    };
    let (must_name, must_refuse) = match &case.expect {
        Expect::Refused(k) => (k.as_str(), true),
        Expect::MaybeAccepted(k) => (k.as_str(), false),
    };
    // The config or a gains file it names, all in `dir`.
    let file = dir.display().to_string();
    match catch_unwind(AssertUnwindSafe(run)) {
        Err(_) => Some(format!("{}: PANICKED", case.label)),
        Ok(Err(e)) => {
            // Refused by the config checks: exit 2, naming the key (or
            // the file).
            let msg = &e.message();
            if e.exit_code() != 2 {
                Some(format!(
                    "{}: exit code {}: {msg}",
                    case.label,
                    e.exit_code()
                ))
            } else if !must_name.is_empty() {
                (!msg.contains(must_name) && !msg.contains(&file)).then(|| {
                    format!(
                        "{}: the refusal does not name {must_name}: {msg}",
                        case.label
                    )
                })
            } else {
                (!msg.contains(&file) && !names_a_key(msg, keys, "")).then(|| {
                    format!(
                        "{}: the refusal names no key and not the file: {msg}",
                        case.label
                    )
                })
            }
        }
        Ok(Ok(None)) if must_refuse => Some(format!("{}: accepted", case.label)),
        Ok(Ok(None)) => None,
        Ok(Ok(Some(e))) if must_refuse => Some(format!(
            "{}: passed the config checks, refused only by the analysis: {e}",
            case.label
        )),
        Ok(Ok(Some(e))) => {
            let msg = &e.message();
            if e.exit_code() != 2 {
                Some(format!(
                    "{}: analysis exit code {}: {msg}",
                    case.label,
                    e.exit_code()
                ))
            } else {
                (!names_a_key(msg, keys, must_name))
                    .then(|| format!("{}: the analysis refusal names no key: {msg}", case.label))
            }
        }
    }
}

/// Runs `cases` on two threads (the machine has two cores); returns the
/// failures.
fn check_all(cases: &[Case]) -> Vec<String> {
    let keys = config_keys();
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                let dir = tempfile::tempdir().unwrap();
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(case) = cases.get(i) else { break };
                    if let Some(f) = check(case, dir.path(), &keys) {
                        failures.lock().unwrap().push(f);
                    }
                }
            });
        }
    });
    failures.into_inner().unwrap()
}

#[test]
fn every_numeric_key_at_its_extremes_is_refused_by_name_or_analysed() {
    let cases = extreme_cases();
    let failures = check_all(&cases);
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

#[test]
fn random_configs_are_refused_by_name_or_analysed() {
    let cases = random_cases(&mut Rng::new(1), case_count(96));
    let failures = check_all(&cases);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

// -------------------------------------------------- the iceoryx2 config

/// The deployed iceoryx2 config.
fn deployed_iceoryx() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/iceoryx2.toml"))
        .expect("deploy/iceoryx2.toml")
}

/// Bad iceoryx2 config files: (label, bytes, tokens the refusal must not
/// quote, whether it may be accepted).
fn iceoryx_cases(rng: &mut Rng, n: usize) -> Vec<(String, Vec<u8>, Vec<String>, bool)> {
    let deployed = deployed_iceoryx();
    let mut cases = vec![
        (
            "3000 random bytes".to_string(),
            rng.bytes(3000),
            vec![],
            false,
        ),
        (
            // Valid TOML, no iceoryx2 key: iceoryx2 would take it as its
            // built-in domain.
            "a = 1".to_string(),
            b"a = 1\n".to_vec(),
            vec![],
            false,
        ),
        (
            // A multi-byte character cut in half at the end.
            "the deployed config cut inside a character".to_string(),
            {
                let mut b = format!("{deployed}# ä€").into_bytes();
                b.pop();
                b
            },
            vec![],
            false,
        ),
    ];
    for i in 0..n {
        let case = match i % 4 {
            0 => {
                let len = 1 + rng.below(4000);
                (format!("{len} random bytes"), rng.bytes(len), vec![], false)
            }
            1 => {
                // Valid TOML, in iceoryx2's tables or not, with values no
                // refusal may repeat.
                let mut t = rng.table(2);
                if rng.next() & 1 == 0 {
                    let mut g = rng.table(1);
                    g.insert("prefix".into(), toml::Value::String(rng.token()));
                    t.insert("global".into(), toml::Value::Table(g));
                }
                let text = toml::to_string(&t).unwrap();
                let secrets = tokens_in(&t, false);
                (
                    format!("random TOML: {text}"),
                    text.into_bytes(),
                    secrets,
                    false,
                )
            }
            2 => {
                // The deployed config with a value replaced by a token.
                let token = rng.token();
                let text = deployed.replacen("= true", &format!("= \"{token}\""), 1);
                (
                    format!("a string for a bool: {token}"),
                    text.into_bytes(),
                    vec![token],
                    false,
                )
            }
            _ => {
                // The deployed config cut at a random byte, or a random
                // byte overwritten: may still be valid.
                let mut b = deployed.clone().into_bytes();
                if rng.next() & 1 == 0 {
                    b.truncate(rng.below(b.len()));
                } else {
                    let at = rng.below(b.len());
                    b[at] = rng.next() as u8;
                }
                ("the deployed config, mutated".to_string(), b, vec![], true)
            }
        };
        cases.push(case);
    }
    cases
}

/// Every string value of `t` (and with `keys` every key): what a refusal
/// must not quote.
fn tokens_in(t: &toml::Table, keys: bool) -> Vec<String> {
    let mut out = Vec::new();
    for (k, v) in t {
        if keys {
            out.push(k.clone());
        }
        match v {
            toml::Value::String(s) if s != "NaN" => out.push(s.clone()),
            toml::Value::Table(sub) => out.extend(tokens_in(sub, keys)),
            toml::Value::Array(a) => {
                for x in a {
                    if let toml::Value::String(s) = x {
                        out.push(s.clone());
                    }
                    if let toml::Value::Table(sub) = x {
                        out.extend(tokens_in(sub, keys));
                    }
                }
            }
            _ => {}
        }
    }
    out
}

/// What a refusal of an iceoryx2 config must be: exit 2, naming the file,
/// no control characters, none of `secrets`.
fn iceoryx_refusal_failure(
    label: &str,
    code: u8,
    msg: &str,
    file: &Path,
    secrets: &[String],
) -> Option<String> {
    let file = file.display().to_string();
    if code != 2 {
        Some(format!("{label}: exit code {code}: {msg}"))
    } else if !msg.contains(&file) {
        Some(format!("{label}: does not name {file}: {msg}"))
    } else if msg.chars().any(|c| c.is_control() && c != '\n') {
        Some(format!("{label}: control characters in: {msg:?}"))
    } else {
        secrets
            .iter()
            .find(|s| msg.contains(s.as_str()))
            .map(|s| format!("{label}: quotes {s:?} of the file: {msg}"))
    }
}

#[test]
fn bad_iceoryx_configs_are_refused_naming_the_file_and_quoting_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Inputs::defaults().write(dir.path());
    let mut failures = Vec::new();
    for (label, bytes, secrets, may_pass) in iceoryx_cases(&mut Rng::new(2), case_count(64)) {
        let file = dir.path().join("iox.toml");
        std::fs::write(&file, &bytes).unwrap();
        let opts = DaemonOptions {
            config: Some(cfg.clone()),
            iceoryx_config: Some(file.clone()),
            ..Default::default()
        };
        match catch_unwind(AssertUnwindSafe(|| daemon::load_config(&opts))) {
            Err(_) => failures.push(format!("{label}: PANICKED")),
            Ok(Ok(_)) if may_pass => {}
            Ok(Ok(_)) => failures.push(format!("{label}: accepted")),
            Ok(Err(e)) => failures.extend(iceoryx_refusal_failure(
                &label,
                e.exit_code(),
                &e.message(),
                &file,
                &secrets,
            )),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

// ----------------------------------------------------- real processes

/// A binary of this build: `FLEXLINK_TEST_BIN_DIR`, else beside
/// `flexlinkd` (cargo builds every binary of the workspace for
/// `cargo test --workspace`). Never builds anything.
fn bin(name: &str) -> PathBuf {
    let dir = std::env::var_os("FLEXLINK_TEST_BIN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_BIN_EXE_flexlinkd"))
                .parent()
                .expect("the binaries' directory")
                .to_path_buf()
        });
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} is missing: build the workspace's binaries first (`cargo test --workspace` does)",
        p.display()
    );
    p
}

/// Runs `bin args…` with stdin closed; returns (exit code, stderr). The
/// 60 s is a hang guard (a bad input must exit long before), not a timing
/// check.
fn spawn(bin: &Path, args: &[&std::ffi::OsStr]) -> (Option<i32>, String) {
    let out = Kid::spawn(
        Command::new(bin)
            .args(args)
            .env("RUST_BACKTRACE", "0")
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(60));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// How each binary is started on a config file.
fn config_args<'a>(
    name: &str,
    cfg: &'a Path,
    iox: &'a Path,
    p: &'a str,
) -> Vec<&'a std::ffi::OsStr> {
    let os = |s: &'a str| std::ffi::OsStr::new(s);
    match name {
        "flexlink" => vec![os("design"), os("--config"), cfg.as_os_str()],
        _ => vec![
            os("--config"),
            cfg.as_os_str(),
            os("--iceoryx-config"),
            iox.as_os_str(),
            os("--prefix"),
            os(p),
            os("--lockstep"),
            os("--duration"),
            os("0.01"),
        ],
    }
}

#[test]
fn the_binaries_refuse_bad_configs_with_exit_2_and_never_panic() {
    let mut rng = Rng::new(3);
    let mut cases = vec![reproducer()];
    for (name, value) in [
        ("hub.damping", toml::Value::Float(1e300)),
        ("beam.flexural_rigidity", toml::Value::Float(1e-300)),
        ("contact.stiffness", toml::Value::String("NaN".into())),
        ("plant.amplifier_bandwidth_hz", toml::Value::Float(1e300)),
        ("tip.mass", toml::Value::Float(1e300)),
        ("control.limits.voltage", toml::Value::Float(1e300)),
    ] {
        let leaf = config_leaf(name);
        cases.push(Case {
            label: format!("{name} = {value}"),
            inputs: Inputs::edited(&[(&leaf, value)]),
            expect: Expect::Refused(name.into()),
        });
    }
    cases.push(Case {
        label: "3000 random bytes as the config".into(),
        inputs: Inputs {
            config: rng.bytes(3000),
            ..Inputs::defaults()
        },
        // Names the file.
        expect: Expect::Refused(String::new()),
    });
    let t = toml::Value::Table(rng.table(2));
    cases.push(Case {
        label: format!("random TOML as the config: {t}"),
        inputs: Inputs {
            config: toml::to_string(&t).unwrap().into_bytes(),
            ..Inputs::defaults()
        },
        expect: Expect::Refused("beam".into()),
    });
    let dir = tempfile::tempdir().unwrap();
    let iox = iceoryx_config(dir.path());
    let mut failures = Vec::new();
    for case in &cases {
        let cfg = case.inputs.write(dir.path());
        let Expect::Refused(key) = &case.expect else {
            unreachable!("every process case is refused")
        };
        let key = if key.is_empty() {
            cfg.display().to_string()
        } else {
            key.clone()
        };
        for name in ["flexlinkd", "flexlink-plant", "flexlink"] {
            let p = prefix("fuzz");
            let (code, stderr) = spawn(&bin(name), &config_args(name, &cfg, &iox, &p));
            if code != Some(2) || !stderr.contains(&key) || stderr.contains("panicked") {
                failures.push(format!(
                    "{name}, {}: exit {code:?} (expected 2, naming {key:?}): {stderr}",
                    case.label
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn the_binaries_refuse_bad_iceoryx_configs_with_exit_2_and_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Inputs::defaults().write(dir.path());
    let mut failures = Vec::new();
    let cases: Vec<_> = iceoryx_cases(&mut Rng::new(4), 4)
        .into_iter()
        .filter(|c| !c.3)
        .collect();
    for (label, bytes, secrets, _) in cases {
        let file = dir.path().join("iox.toml");
        std::fs::write(&file, &bytes).unwrap();
        for name in ["flexlinkd", "flexlink-plant"] {
            let p = prefix("fuzz");
            let (code, stderr) = spawn(&bin(name), &config_args(name, &cfg, &file, &p));
            if stderr.contains("panicked") {
                failures.push(format!("{name}, {label}: panicked: {stderr}"));
                continue;
            }
            // The message is the binary's last line.
            let msg = stderr.lines().last().unwrap_or("");
            let code = code.map_or(255, |c| c as u8);
            if let Some(f) = iceoryx_refusal_failure(&label, code, msg, &file, &secrets) {
                failures.push(format!("{name}, {f}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}
