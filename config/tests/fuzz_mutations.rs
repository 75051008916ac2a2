//! The configuration campaign of issue 10, kept: a deterministic mutation fuzzer over the
//! shipped files (`config/dual-v.toml`, `config/dual-v-can.toml`). Every mutated file must
//! load without a panic; every error must name a key or a location and stay short; every
//! accepted file must convert to what the daemon uses (law, trajectory, stable gains).
//!
//! Seeded (`DUALV_FUZZ_SEED`, default below) and sized (`DUALV_FUZZ_TRIALS`, default
//! [`DEFAULT_TRIALS`]). With `DUALV_CAMPAIGN_OUT=path` a JSON summary is written there:
//! `{"category": "config-mutations", "trials": N, "by_kind": {...}, "panics": 0}`.

use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};

use dualv_config::{Config, ConfigErrors, EMBEDDED_TOML};

const CAN_TOML: &str = include_str!("../dual-v-can.toml");
const DEFAULT_SEED: u64 = 0x0d0a_1f00_2026_0010;
const DEFAULT_TRIALS: usize = 2_200;
/// An error listing longer than this echoes something it should not.
const MAX_SHOWN_CHARS: usize = 40_000;

/// SplitMix64: small, seedable, the same on every platform.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    DeleteKey,
    DeleteTable,
    WrongType,
    HugeNumber,
    TinyNumber,
    NanLike,
    Negative,
    Scaled,
    OverLongArray,
    ShortArray,
    DuplicateKey,
    DuplicateTable,
    Truncated,
    ByteFlips,
    LongString,
    LongKey,
    SwappedLines,
    MissingValue,
}

const KINDS: [Kind; 18] = [
    Kind::DeleteKey,
    Kind::DeleteTable,
    Kind::WrongType,
    Kind::HugeNumber,
    Kind::TinyNumber,
    Kind::NanLike,
    Kind::Negative,
    Kind::Scaled,
    Kind::OverLongArray,
    Kind::ShortArray,
    Kind::DuplicateKey,
    Kind::DuplicateTable,
    Kind::Truncated,
    Kind::ByteFlips,
    Kind::LongString,
    Kind::LongKey,
    Kind::SwappedLines,
    Kind::MissingValue,
];

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::DeleteKey => "delete-key",
            Kind::DeleteTable => "delete-table",
            Kind::WrongType => "wrong-type",
            Kind::HugeNumber => "huge-number",
            Kind::TinyNumber => "tiny-number",
            Kind::NanLike => "nan-like",
            Kind::Negative => "negative",
            Kind::Scaled => "scaled",
            Kind::OverLongArray => "over-long-array",
            Kind::ShortArray => "short-array",
            Kind::DuplicateKey => "duplicate-key",
            Kind::DuplicateTable => "duplicate-table",
            Kind::Truncated => "truncated",
            Kind::ByteFlips => "byte-flips",
            Kind::LongString => "long-string",
            Kind::LongKey => "long-key",
            Kind::SwappedLines => "swapped-lines",
            Kind::MissingValue => "missing-value",
        }
    }
}

fn is_key_line(line: &str) -> bool {
    let t = line.trim_start();
    !t.starts_with('#') && !t.starts_with('[') && t.contains('=')
}

fn is_header(line: &str) -> bool {
    line.trim_start().starts_with('[')
}

/// `(before the value, the value, the comment after it)` of a `key = value  # …` line.
fn split_value(line: &str) -> Option<(&str, &str, &str)> {
    let eq = line.find('=')?;
    let rest = &line[eq + 1..];
    let end = rest.find(" #").map_or(rest.len(), |i| i);
    Some((&line[..=eq], &rest[..end], &rest[end..]))
}

/// Indices of the lines for which `keep` holds.
fn lines_where(lines: &[String], keep: impl Fn(&str) -> bool) -> Vec<usize> {
    (0..lines.len()).filter(|&i| keep(&lines[i])).collect()
}

fn replace_value(rng: &mut Rng, lines: &mut [String], make: impl Fn(&mut Rng, &str) -> String) {
    let keys = lines_where(lines, is_key_line);
    let i = *rng.pick(&keys);
    if let Some((head, value, tail)) = split_value(&lines[i]) {
        let new = make(rng, value.trim());
        lines[i] = format!("{head} {new}{tail}");
    }
}

/// Apply `f` to every number in `value` (or to one chosen number).
fn map_numbers(rng: &mut Rng, value: &str, f: impl Fn(&mut Rng, &str) -> String) -> String {
    let mut out = String::new();
    let mut token = String::new();
    let all = rng.below(2) == 0;
    let flush = |token: &mut String, out: &mut String, rng: &mut Rng| {
        if !token.is_empty() {
            let numeric = token.parse::<f64>().is_ok();
            if numeric && (all || rng.below(3) == 0) {
                out.push_str(&f(rng, token));
            } else {
                out.push_str(token);
            }
            token.clear();
        }
    };
    let mut in_string = false;
    for c in value.chars() {
        if c == '"' {
            in_string = !in_string;
        }
        if !in_string && (c.is_ascii_digit() || matches!(c, '.' | '-' | '+' | 'e' | 'E' | '_')) {
            token.push(c);
        } else {
            flush(&mut token, &mut out, rng);
            out.push(c);
        }
    }
    flush(&mut token, &mut out, rng);
    out
}

fn mutate(rng: &mut Rng, base: &str, kind: Kind) -> Vec<u8> {
    let mut lines: Vec<String> = base.lines().map(str::to_owned).collect();
    match kind {
        Kind::DeleteKey => {
            for _ in 0..=rng.below(3) {
                let keys = lines_where(&lines, is_key_line);
                let i = *rng.pick(&keys);
                lines.remove(i);
            }
        }
        Kind::DeleteTable => {
            let headers = lines_where(&lines, is_header);
            let i = *rng.pick(&headers);
            lines.remove(i);
        }
        Kind::WrongType => replace_value(rng, &mut lines, |rng, _| {
            rng.pick(&[
                "\"text\"",
                "true",
                "false",
                "[]",
                "[1, 2]",
                "[\"a\", \"b\"]",
                "{ x = 1 }",
                "1979-05-27T07:32:00Z",
                "07:32:00",
                "42",
                "4.2",
                "[[1.0], [2.0]]",
                "''",
            ])
            .to_string()
        }),
        Kind::HugeNumber => replace_value(rng, &mut lines, |rng, v| {
            map_numbers(rng, v, |rng, _| {
                rng.pick(&[
                    "1e308",
                    "1.7976931348623157e308",
                    "9223372036854775807",
                    "-9223372036854775808",
                    "4294967296",
                    "65536",
                    "1e19",
                    "123456789012345678",
                    "1e30",
                ])
                .to_string()
            })
        }),
        Kind::TinyNumber => replace_value(rng, &mut lines, |rng, v| {
            map_numbers(rng, v, |rng, _| {
                rng.pick(&["5e-324", "1e-308", "0.0", "-0.0", "0", "1e-12", "1e-9"])
                    .to_string()
            })
        }),
        Kind::NanLike => replace_value(rng, &mut lines, |rng, v| {
            map_numbers(rng, v, |rng, _| {
                rng.pick(&["nan", "+nan", "-nan", "inf", "+inf", "-inf", "\"NaN\""])
                    .to_string()
            })
        }),
        Kind::Negative => replace_value(rng, &mut lines, |rng, v| {
            map_numbers(rng, v, |_, n| {
                if let Some(p) = n.strip_prefix('-') {
                    p.to_owned()
                } else {
                    format!("-{n}")
                }
            })
        }),
        Kind::Scaled => replace_value(rng, &mut lines, |rng, v| {
            map_numbers(rng, v, |rng, n| {
                let x: f64 = n.parse().unwrap_or(1.0);
                let k = rng.below(13) as i32 - 6;
                let y = x * 10f64.powi(k);
                if n.contains(['.', 'e', 'E']) || rng.below(2) == 0 {
                    format!("{y:?}")
                } else {
                    format!("{}", y.round() as i64)
                }
            })
        }),
        Kind::OverLongArray => {
            let arrays = lines_where(&lines, |l| {
                is_key_line(l) && split_value(l).is_some_and(|(_, v, _)| v.contains(']'))
            });
            let i = *rng.pick(&arrays);
            let extra = rng.pick(&[
                ", 1",
                ", 0.5",
                ", \"junk\", true",
                ", 999.0, -1",
                ", [1, 2]",
            ]);
            if let Some((head, value, tail)) = split_value(&lines[i]) {
                let mut value = value.to_owned();
                // The outer array's end, or the first inner one's.
                let at = if rng.below(2) == 0 {
                    value.rfind(']')
                } else {
                    value.find(']')
                };
                if let Some(pos) = at {
                    value.insert_str(pos, extra);
                }
                lines[i] = format!("{head}{value}{tail}");
            }
        }
        Kind::ShortArray => {
            let arrays = lines_where(&lines, |l| is_key_line(l) && l.contains(", "));
            let i = *rng.pick(&arrays);
            if let (Some(a), Some(b)) = (lines[i].rfind(", "), lines[i].rfind(']'))
                && a < b
            {
                lines[i].replace_range(a..b, "");
            }
        }
        Kind::DuplicateKey => {
            let keys = lines_where(&lines, is_key_line);
            let i = *rng.pick(&keys);
            let copy = lines[i].clone();
            lines.insert(i + rng.below(2), copy);
        }
        Kind::DuplicateTable => {
            let headers = lines_where(&lines, is_header);
            let i = *rng.pick(&headers);
            let end = (i + 1..lines.len())
                .find(|&j| is_header(&lines[j]))
                .unwrap_or(lines.len());
            let mut block: Vec<String> = lines[i..end].to_vec();
            if rng.below(2) == 0 {
                block.truncate(1 + rng.below(block.len()));
            }
            lines.extend(block);
        }
        Kind::Truncated => {
            let mut cut = rng.below(base.len());
            while !base.is_char_boundary(cut) {
                cut -= 1;
            }
            return base.as_bytes()[..cut].to_vec();
        }
        Kind::ByteFlips => {
            let mut bytes = base.as_bytes().to_vec();
            for _ in 0..=rng.below(4) {
                let i = rng.below(bytes.len());
                bytes[i] ^= 1 << rng.below(8);
            }
            return bytes;
        }
        Kind::LongString => replace_value(rng, &mut lines, |rng, _| {
            let n = [1_000, 70_000, 400_000][rng.below(3)];
            format!("\"{}\"", "é".repeat(n / 2) + &"x".repeat(n / 2))
        }),
        Kind::LongKey => {
            let keys = lines_where(&lines, is_key_line);
            let i = *rng.pick(&keys);
            let n = [100, 10_000, 200_000][rng.below(3)];
            lines.insert(i, format!("{} = 1", "k".repeat(n)));
        }
        Kind::SwappedLines => {
            let (a, b) = (rng.below(lines.len()), rng.below(lines.len()));
            lines.swap(a, b);
        }
        Kind::MissingValue => replace_value(rng, &mut lines, |rng, _| {
            rng.pick(&["", "   # nothing here", "[", "\"", "[1, , 2]", "="])
                .to_string()
        }),
    }
    let mut text = lines.join("\n");
    text.push('\n');
    text.into_bytes()
}

#[derive(Debug, Default)]
struct Tally {
    trials: usize,
    accepted: usize,
    refused: usize,
    panics: usize,
}

/// What is wrong with the outcome of one file, if anything.
fn judge(outcome: &Result<Config, ConfigErrors>) -> Option<String> {
    match outcome {
        Err(errors) => {
            if errors.is_empty() {
                return Some("refused with no error".into());
            }
            for e in errors {
                if e.key.is_none() && e.location.is_none() {
                    return Some(format!("an error names no key and no location: {e}"));
                }
            }
            let shown = errors.to_string().chars().count();
            if shown > MAX_SHOWN_CHARS {
                return Some(format!("{shown} characters of errors: a value is echoed"));
            }
            None
        }
        Ok(cfg) => {
            // What the daemon does with an accepted file must work.
            let law = match cfg.law() {
                Ok(l) => l,
                Err(e) => return Some(format!("accepted, but no law: {e}")),
            };
            if let Err(e) = cfg.trajectory() {
                return Some(format!("accepted, but no trajectory: {e}"));
            }
            if let Err(e) = cfg.check_gain_stability(&cfg.control.gains, law) {
                return Some(format!("accepted with an unstable selected gain set: {e}"));
            }
            if let Err(e) = cfg.validate_semantics() {
                return Some(format!("accepted, but semantics now refuse it: {e}"));
            }
            let l = cfg.limits_si();
            if !(l.torque_nm.is_finite() && l.following_error_rad.is_finite()) {
                return Some("accepted with non-finite limits".into());
            }
            None
        }
    }
}

/// Load the bytes as a file would be: through `Config::load` when they are not UTF-8.
fn load(bytes: &[u8], dir: &std::path::Path, trial: usize) -> Result<Config, ConfigErrors> {
    match std::str::from_utf8(bytes) {
        Ok(text) => Config::from_str(text, "mutated.toml"),
        Err(_) => {
            let path = dir.join(format!("mutated-{trial}.toml"));
            std::fs::write(&path, bytes).expect("scratch file");
            let result = Config::load(&path);
            let _ = std::fs::remove_file(&path);
            result
        }
    }
}

#[test]
fn mutated_configurations_never_panic_and_every_error_is_located() {
    let seed = std::env::var("DUALV_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(DEFAULT_SEED);
    let trials = std::env::var("DUALV_FUZZ_TRIALS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(DEFAULT_TRIALS);
    let dir = std::env::temp_dir().join(format!("dualv-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let bases = [EMBEDDED_TOML, CAN_TOML];
    // Panics are caught and counted; keep the default hook from printing each one.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    // Each trial has its own generator (seed, trial): the same files on any thread count.
    let run_trial = |trial: usize| -> (Kind, Option<bool>, Option<String>) {
        let kind = KINDS[trial % KINDS.len()];
        let mut rng = Rng(seed ^ (trial as u64).wrapping_mul(0xA24B_AED4_963E_E407));
        let base = bases[rng.below(bases.len())];
        let bytes = mutate(&mut rng, base, kind);
        match catch_unwind(AssertUnwindSafe(|| {
            let outcome = load(&bytes, &dir, trial);
            let verdict = judge(&outcome);
            (outcome.is_ok(), verdict)
        })) {
            Ok((accepted, verdict)) => (
                kind,
                Some(accepted),
                verdict.map(|problem| format!("trial {trial} ({}): {problem}", kind.name())),
            ),
            Err(_) => {
                let preview = String::from_utf8_lossy(&bytes[..bytes.len().min(200)]);
                (
                    kind,
                    None,
                    Some(format!(
                        "trial {trial} ({}): PANIC (seed {seed}); file starts {preview:?}",
                        kind.name()
                    )),
                )
            }
        }
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(4));
    let outcomes: Vec<(Kind, Option<bool>, Option<String>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let run_trial = &run_trial;
                scope.spawn(move || {
                    (t..trials)
                        .step_by(threads)
                        .map(run_trial)
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_default())
            .collect()
    });
    let mut tallies: BTreeMap<Kind, Tally> = BTreeMap::new();
    let mut failures: Vec<String> = Vec::new();
    for (kind, accepted, finding) in outcomes {
        let tally = tallies.entry(kind).or_default();
        tally.trials += 1;
        match accepted {
            Some(true) => tally.accepted += 1,
            Some(false) => tally.refused += 1,
            None => tally.panics += 1,
        }
        failures.extend(finding);
    }
    failures.sort();
    std::panic::set_hook(hook);
    let _ = std::fs::remove_dir_all(&dir);

    let panics: usize = tallies.values().map(|t| t.panics).sum();
    if let Ok(path) = std::env::var("DUALV_CAMPAIGN_OUT") {
        let by_kind: Vec<String> = tallies
            .iter()
            .map(|(k, t)| {
                format!(
                    "    \"{}\": {{\"trials\": {}, \"accepted\": {}, \"refused\": {}, \"panics\": {}}}",
                    k.name(),
                    t.trials,
                    t.accepted,
                    t.refused,
                    t.panics
                )
            })
            .collect();
        let json = format!(
            "{{\n  \"category\": \"config-mutations\",\n  \"seed\": {seed},\n  \"trials\": {trials},\n  \"by_kind\": {{\n{}\n  }},\n  \"findings\": {},\n  \"panics\": {panics}\n}}\n",
            by_kind.join(",\n"),
            failures.len()
        );
        std::fs::write(&path, json).expect("DUALV_CAMPAIGN_OUT is writable");
    }
    // Every kind of mutation ran, and none only ever produced one outcome by accident of
    // the generator: some mutations must be refused.
    assert_eq!(tallies.len(), KINDS.len());
    assert!(tallies.values().map(|t| t.refused).sum::<usize>() > trials / 2);
    assert!(
        failures.is_empty(),
        "{} finding(s) in {trials} trials (seed {seed}):\n{}",
        failures.len(),
        failures[..failures.len().min(30)].join("\n")
    );
}
