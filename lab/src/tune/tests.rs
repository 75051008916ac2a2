use super::*;
use clap::Parser;

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    args: TuneArgs,
}

fn args(extra: &[&str]) -> Result<TuneArgs, String> {
    let mut all = vec!["tune"];
    all.extend_from_slice(extra);
    Cli::try_parse_from(all)
        .map(|c| c.args)
        .map_err(|e| e.to_string())
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dualv-tune-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn a_refused_reference_set_is_not_reported_under_the_candidates_name() {
    // `paper` is unstable at 1 kHz: refused by the stability check before simulating.
    let text = dualv_config::EMBEDDED_TOML.replacen("rate_hz = 10000.0", "rate_hz = 1000.0", 1);
    let cfg = Config::parse(&text, "slow.toml").expect("parses");
    let paper = cfg.gains["paper"].clone();
    let e = simulate_set(&cfg, &paper, LawKind::Rise, Scenario::Nominal, 42, 0.1)
        .expect_err("unstable at 1 kHz");
    assert!(e.contains("the gain set is unstable under law rise"), "{e}");
    assert!(!e.contains(CANDIDATE_NAME), "{e}");
}

#[test]
fn bad_flags_are_refused_naming_the_flag_and_the_range() {
    let cfg = Config::embedded_default();
    for (flags, expected) in [
        (
            vec!["--law", "pd"],
            "--law pd cannot be tuned: allowed rise",
        ),
        (vec!["--law", "nope"], "--law nope cannot be tuned"),
        (
            vec!["--evaluations", "0"],
            "--evaluations = 0 is out of range: allowed 1 to 100000",
        ),
        (vec!["--jobs", "0"], "--jobs = 0 is out of range"),
        (
            vec!["--seeds", "0"],
            "--seeds = 0 is out of range: allowed 1 to 100",
        ),
        (vec!["--duration=-1"], "--duration = -1 s is out of range"),
        (
            vec!["--report-duration", "0"],
            "--report-duration = 0 s is out of range",
        ),
        (
            vec!["--min-damping", "2"],
            "--min-damping = 2 is out of range: allowed -1 to 1",
        ),
        (vec!["--rates", "10000,50"], "--rates = 50 is out of range"),
        (vec!["--rates", "300"], "--rates: 300 Hz is too slow"),
        (
            vec!["--combine", "best"],
            "--combine best is not known: allowed worst, mean",
        ),
        (vec!["--weight-exy=-1"], "--weight-exy = -1 is out of range"),
        (vec!["--name", "a b"], "--name \"a b\" is not usable"),
        (
            vec!["--name", "tuned"],
            "--name \"tuned\" is already a gain set of the configuration ([gains.tuned]): choose another name",
        ),
        (
            vec!["--name", "soft"],
            "--name \"soft\" is already a gain set of the configuration ([gains.soft], the reference set control.gains)",
        ),
        (vec!["--sigma", "0"], "--sigma = 0 is out of range"),
    ] {
        let mut all = vec!["--out", "/tmp/x"];
        if !flags.contains(&"--law") {
            all.extend(["--law", "rise"]);
        }
        all.extend(flags.iter().copied());
        let a = args(&all).unwrap_or_else(|e| panic!("{flags:?}: clap refused: {e}"));
        let e = options(&cfg, &a).expect_err("refused");
        assert!(e.contains(expected), "{flags:?}: {e}");
    }
    let e = args(&["--law", "rise"]).expect_err("--out is required");
    assert!(e.contains("--out"), "{e}");
    let ok = options(
        &cfg,
        &args(&["--law", "rise-adaptive-torque", "--out", "/tmp/x"]).expect("ok"),
    )
    .expect("defaults are valid");
    assert_eq!(ok.rates_hz, [10_000.0, 1000.0, 500.0]);
    assert!((ok.duration_s - 12.8).abs() < 1e-9, "2 cycles of 6.4 s");
    assert_eq!(ok.weights, Weights::default());
    // The shipped file has `tuned`: the default name is the next free one.
    assert_eq!(ok.name, "tuned2");
    let mut without = cfg.clone();
    without.gains.remove("tuned");
    assert_eq!(free_set_name(&without), "tuned");
}

#[test]
fn the_screen_refuses_the_soft_set_and_passes_the_hinted_one() {
    // Issue 11: soft's least damping 0.089 at 10 kHz; ks 5, α1 40, α2 2, β 4 ≈ 0.37.
    let cfg = Config::embedded_default();
    let inertias = cfg.stability_inertias().expect("inertias");
    let soft = cfg.gains["soft"].clone();
    let (z, stable) = screen(&cfg, &soft, 10_000.0, &inertias);
    assert!(stable && (z - 0.089).abs() < 0.005, "{z}");
    let mut hint = soft.clone();
    (hint.ks, hint.alpha1, hint.alpha2, hint.beta) = (5.0, 40.0, 2.0, 4.0);
    for (rate, expected) in [(10_000.0, 0.37), (1000.0, 0.36), (500.0, 0.34)] {
        let (z, stable) = screen(&cfg, &hint, rate, &inertias);
        assert!(stable && (z - expected).abs() < 0.01, "{rate} Hz: {z}");
    }
}

#[test]
fn a_tiny_tune_writes_a_gain_set_the_config_crate_accepts_and_resumes_from_its_log() {
    let cfg = Config::embedded_default();
    let out = temp("e2e");
    let flags = [
        "--law",
        "rise-adaptive-torque",
        "--evaluations",
        "3",
        "--jobs",
        "2",
        "--seeds",
        "1",
        "--duration",
        "0.05",
        "--report-duration",
        "0.05",
        "--min-damping=-1",
        "--rates",
        "10000",
        "--out",
        out.to_str().expect("utf-8"),
    ];
    let opts = options(&cfg, &args(&flags).expect("parses")).expect("valid");
    let first = run_tune(&cfg, &opts).expect("tunes");
    assert_eq!((first.evaluated, first.replayed), (3, 0));
    assert!(first.sim_s_per_wall_s > 0.0);
    for f in [
        "best.toml",
        "report.md",
        "convergence.png",
        "tune.json",
        LOG_FILE,
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let snippet = std::fs::read_to_string(out.join("best.toml")).expect("read");
    // The default name beside the shipped `tuned`; the reference is control.gains (soft).
    assert!(snippet.contains("[gains.tuned2]"), "{snippet}");
    let text = format!("{}\n{snippet}", dualv_config::EMBEDDED_TOML);
    let back = Config::from_str(&text, "with-best.toml").expect("the config crate accepts it");
    let g = back.gain_set("tuned2").expect("usable");
    assert!(g.ks > 0.0 && g.beta > 0.0);
    let report = std::fs::read_to_string(out.join("report.md")).expect("read");
    for s in [
        "SIMULATED",
        "| rise-adaptive-torque | `tuned2` ",
        "| rise-adaptive-torque | `soft` ",
        "| `paper` |",
        "500 Hz",
        "simulated s per wall s",
    ] {
        assert!(report.contains(s), "missing {s} in:\n{report}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("tune.json")).expect("read")).expect("json");
    assert!(
        json["sim_s_per_wall_s"].as_f64().is_some_and(|v| v > 0.0),
        "{json}"
    );
    // Settings, reference, 3 candidates.
    let log = read_log(&out.join(LOG_FILE)).expect("log");
    assert_eq!(log.len(), 5);

    // Without --resume the log is not overwritten.
    let e = run_tune(&cfg, &opts).expect_err("refused");
    assert!(e.contains("pass --resume"), "{e}");
    // Resumed with a larger budget: the 3 logged ones and the reference are replayed.
    let more = TuneOptions {
        evaluations: 5,
        resume: true,
        ..opts.clone()
    };
    let second = run_tune(&cfg, &more).expect("resumes");
    assert_eq!((second.evaluated, second.replayed), (2, 3));
    let log = read_log(&out.join(LOG_FILE)).expect("log");
    assert_eq!(
        log.iter()
            .filter(|l| matches!(l, LogLine::Reference(_)))
            .count(),
        1,
        "the reference is not simulated again"
    );
    // Other settings cannot resume that log.
    let other = TuneOptions {
        duration_s: 0.06,
        ..more
    };
    let e = run_tune(&cfg, &other).expect_err("refused");
    assert!(e.contains("other settings"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_robust_ensemble_is_five_valid_plants_each_changed_as_named() {
    let cfg = Config::embedded_default();
    let members = robust_ensemble(&cfg).expect("valid");
    let names: Vec<&str> = members.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "as configured",
            "masses x0.7",
            "masses x1.3",
            "delay +2 periods",
            "encoder noise 2 counts"
        ]
    );
    let p = |i: usize| &members[i].1.plant;
    assert_eq!(p(0), &cfg.plant);
    assert!((p(1).plate_mass_kg - 0.7 * cfg.plant.plate_mass_kg).abs() < 1e-12);
    assert!((p(2).crank_inertia_kgm2 - 1.3 * cfg.plant.crank_inertia_kgm2).abs() < 1e-12);
    assert_eq!(
        p(3).actuation_delay_periods,
        cfg.plant.actuation_delay_periods + 2
    );
    assert_eq!(p(4).encoder_noise_counts, 2.0);
    for (name, c) in &members {
        assert!(c.range_errors().is_empty(), "{name}");
    }
}

#[test]
fn chatter_beyond_either_bound_is_infeasible_and_no_bound_means_none() {
    let cfg = Config::embedded_default();
    let base = cfg.gains[&cfg.control.gains].clone();
    let space = SearchSpace::for_law(LawKind::Rise, &base).expect("space");
    let a = args(&[
        "--law",
        "rise",
        "--out",
        "/tmp/x",
        "--max-step-p99",
        "0.1",
        "--max-step-rms",
        "0.025",
    ])
    .expect("parses");
    let opts = options(&cfg, &a).expect("valid");
    let s = tune_settings(&cfg, &opts, &space, "soft", &[]);
    let c = |p99, rms| objective::ScenarioCriteria {
        rms_exy_mm: 0.1,
        rms_etheta_deg: 0.01,
        energy_nm: 1.0,
        peak_abs_torque_nm: 1.0,
        torque_step_p99_nm: p99,
        torque_step_rms_nm: rms,
    };
    assert!(chatter(&[c(0.05, 0.01), c(0.09, 0.02)], &s).is_none());
    assert!(chatter(&[c(0.05, 0.01), c(0.11, 0.02)], &s).is_some());
    assert!(chatter(&[c(0.05, 0.03), c(0.05, 0.02)], &s).is_some());
    let none = tune_settings(
        &cfg,
        &options(
            &cfg,
            &args(&["--law", "rise", "--out", "/tmp/x"]).expect("parses"),
        )
        .expect("valid"),
        &space,
        "soft",
        &[],
    );
    assert!(chatter(&[c(5.0, 5.0), c(5.0, 5.0)], &none).is_none());
    for (flags, expected) in [
        (
            vec!["--max-step-p99", "0"],
            "--max-step-p99 = 0 is out of range",
        ),
        (
            vec!["--max-step-rms=-1"],
            "--max-step-rms = -1 is out of range",
        ),
        (
            vec!["--screen-delay", "17"],
            "--screen-delay = 17 is out of range",
        ),
        (
            vec!["--screen-current-loop-hz=-5"],
            "--screen-current-loop-hz = -5 is out of range",
        ),
    ] {
        let mut all = vec!["--law", "rise", "--out", "/tmp/x"];
        all.extend(flags);
        let e = options(&cfg, &args(&all).expect("parses")).expect_err(expected);
        assert!(e.contains(expected), "{e}");
    }
}
