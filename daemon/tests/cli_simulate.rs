//! `dualvd simulate` from the command line: outputs, and bad input giving clear errors
//! without half-written files.

use std::path::{Path, PathBuf};
use std::process::Output;

use dualv_testkit::fs::absent_dir;
use dualv_testkit::process;

fn dualvd(args: &[&str]) -> Output {
    process::output(dualv_testkit::dualvd!(), args)
}

fn temp_dir(name: &str) -> PathBuf {
    absent_dir("cli", name)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_short_simulation_writes_telemetry_and_metrics_with_the_documented_columns() {
    let dir = temp_dir("ok");
    let out = dualvd(&[
        "simulate",
        "--law",
        "rise",
        "--scenario",
        "payload",
        "--gains",
        "paper",
        "--duration",
        "0.5",
        "--out",
        dir.to_str().expect("utf8"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("SIMULATION"),
        "the output says it is simulated"
    );
    let csv = std::fs::read_to_string(dir.join("telemetry.csv")).expect("telemetry");
    let header = csv.lines().next().expect("header");
    let columns: Vec<&str> = header.split(',').collect();
    for want in [
        "t_s",
        "x_m",
        "y_m",
        "theta_rad",
        "xd_m",
        "yd_m",
        "thetad_rad",
        "q1_rad",
        "q4_rad",
        "qd1_rad",
        "qd4_rad",
        "tau1_nm",
        "tau4_nm",
        "m_tp_hat",
        "i_tp_hat",
    ] {
        assert!(columns.contains(&want), "column {want} in {header}");
    }
    // 0.5 s at 10 kHz, one row every 10 samples by default.
    assert_eq!(csv.lines().count(), 1 + 500);
    assert!(
        csv.lines()
            .skip(1)
            .all(|l| l.split(',').count() == columns.len())
    );
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).expect("metrics"))
            .expect("json");
    for key in [
        "law",
        "scenario",
        "gains",
        "duration_s",
        "rate_hz",
        "samples",
        "telemetry_every",
        "rms_exy_mm",
        "rms_etheta_deg",
        "energy_nm",
        "mean_abs_torque_nm",
        "m_tp_hat_final",
        "i_tp_hat_final",
        "m_tp_true_lumped",
        "i_tp_true_lumped",
        "wall_s",
        "realtime_factor",
    ] {
        assert!(metrics.get(key).is_some(), "metrics.json has {key}");
    }
    assert_eq!(metrics["law"], "rise");
    assert_eq!(metrics["scenario"], "payload");
    assert_eq!(metrics["samples"], 5000);
    assert!((metrics["m_tp_true_lumped"].as_f64().expect("number") - 2.8).abs() < 1e-9);
    assert!(
        !dir.join("metrics.json.partial").exists() && !dir.join("telemetry.csv.partial").exists()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn assert_refused(args: &[&str], dir: &Path, expect: &str) {
    let out = dualvd(args);
    assert!(!out.status.success(), "{args:?} must fail");
    let err = stderr(&out);
    assert!(
        err.contains(expect),
        "{args:?}: stderr should mention `{expect}`:\n{err}"
    );
    assert!(
        !dir.join("metrics.json").exists(),
        "no metrics.json after a refused run"
    );
    assert!(!dir.join("metrics.json.partial").exists());
}

#[test]
fn bad_input_is_refused_with_a_clear_message_and_no_metrics() {
    let dir = temp_dir("bad");
    let d = dir.to_str().expect("utf8");
    let cases: [(&[&str], &str); 6] = [
        (
            &["simulate", "--duration", "0", "--out", d],
            "--duration = 0 s is out of range",
        ),
        (
            &["simulate", "--duration=-3", "--out", d],
            "--duration = -3 s is out of range",
        ),
        // Too short for any metric, and absurdly long: refused with the allowed range.
        (
            &["simulate", "--duration", "1e-9", "--out", d],
            "allowed 0.001 s (10 control periods at 10000 Hz) to 86400 s",
        ),
        (
            &["simulate", "--duration", "1e12", "--out", d],
            "allowed 0.001 s (10 control periods at 10000 Hz) to 86400 s",
        ),
        (
            &["simulate", "--law", "lqr", "--out", d],
            "invalid value 'lqr'",
        ),
        (
            &["simulate", "--scenario", "heavy", "--out", d],
            "invalid value 'heavy'",
        ),
    ];
    for (args, expect) in cases {
        assert_refused(args, &dir, expect);
    }
    assert_refused(
        &[
            "simulate",
            "--gains",
            "stiff",
            "--duration",
            "0.1",
            "--out",
            d,
        ],
        &dir,
        "stiff",
    );
    // An output folder that cannot be created: below a regular file.
    let file = std::env::temp_dir().join(format!("dualv-cli-file-{}", std::process::id()));
    std::fs::write(&file, b"x").expect("write");
    let below = file.join("out");
    assert_refused(
        &[
            "simulate",
            "--duration",
            "0.1",
            "--out",
            below.to_str().expect("utf8"),
        ],
        &below,
        "cannot create output folder",
    );
    let _ = std::fs::remove_file(&file);
    // A broken configuration file: the error names the file and the key.
    let cfg = std::env::temp_dir().join(format!("dualv-cli-cfg-{}.toml", std::process::id()));
    let text = include_str!("../../config/dual-v.toml")
        .replace("crank_length_m = 0.20", "crank_length_m = -0.20");
    std::fs::write(&cfg, text).expect("write");
    let out = dualvd(&[
        "simulate",
        "--duration",
        "0.1",
        "--config",
        cfg.to_str().expect("utf8"),
        "--out",
        d,
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("crank_length_m")
            && err.contains(cfg.file_name().and_then(|f| f.to_str()).expect("name")),
        "{err}"
    );
    let _ = std::fs::remove_file(&cfg);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `dualvd identify` from the command line: a run it cannot use, and runs of two plants,
/// are refused naming the run, and no `--out` folder is left behind by a refusal.
#[test]
fn identify_refuses_unusable_and_mixed_runs_without_leaving_an_output_folder() {
    let simulate = |scenario: &str, dir: &Path| {
        let out = dualvd(&[
            "simulate",
            "--law",
            "rise",
            "--scenario",
            scenario,
            "--duration",
            "0.3",
            "--out",
            dir.to_str().expect("utf8"),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
    };
    let nominal = temp_dir("ident-nominal");
    let payload = temp_dir("ident-payload");
    simulate("nominal", &nominal);
    simulate("payload", &payload);
    let out_dir = temp_dir("ident-out");
    let identify = |runs: &[&Path]| {
        let mut args = vec!["identify".to_string()];
        args.extend(runs.iter().map(|r| r.display().to_string()));
        args.extend(["--out".to_string(), out_dir.display().to_string()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        dualvd(&args)
    };
    // Refused, naming what is wrong (every `expect` in the message), and no --out left.
    let assert_refused = |runs: &[&Path], expect: &[&str]| {
        let out = identify(runs);
        assert!(!out.status.success(), "{runs:?} must be refused");
        let err = stderr(&out);
        for e in expect {
            assert!(
                err.contains(e),
                "{runs:?}: stderr should mention `{e}`:\n{err}"
            );
        }
        assert!(
            !out_dir.exists(),
            "a refused identify left {}",
            out_dir.display()
        );
    };
    // 0.3 s of motion cannot be identified.
    assert_refused(
        &[&nominal],
        &["too few samples", &nominal.display().to_string()],
    );
    assert_refused(&[&nominal, &payload], &["different plants"]);
    let _ = std::fs::remove_dir_all(&nominal);
    let _ = std::fs::remove_dir_all(&payload);
}

#[test]
fn fit_plant_refuses_missing_or_bad_targets_naming_the_flag_or_the_file_and_writes_nothing() {
    let dir = temp_dir("fit-bad");
    let out_dir = dir.join("out");
    let out = out_dir.to_str().expect("utf8");
    let o = dualvd(&["fit-plant", "--out", out]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("give --targets FILE or one or more --experiment DIR"),
        "{}",
        stderr(&o)
    );
    std::fs::create_dir_all(&dir).expect("dir");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "[source]\nname = \"x\"\ngains = \"paper\"\n[[target]]\nname = \"a\"\nlaw = \"rise\"\nscenario = \"nominal\"\nmetric = \"rms_exy_mm\"\nvalue = 0.25\nrole = \"fitted\"\n",
    )
    .expect("write");
    let o = dualvd(&[
        "fit-plant",
        "--targets",
        bad.to_str().expect("utf8"),
        "--out",
        out,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("bad.toml: target[0] (\"a\"): role = \"fitted\": allowed fit, held-out, check"),
        "{e}"
    );
    let o = dualvd(&[
        "fit-plant",
        "--targets",
        "../config/targets/iros2014.toml",
        "--evaluations",
        "0",
        "--out",
        out,
    ]);
    assert!(
        stderr(&o).contains("--evaluations = 0 is out of range: allowed 1 to 100000"),
        "{}",
        stderr(&o)
    );
    assert!(!out_dir.exists(), "a refused fit created its output folder");
    let _ = std::fs::remove_dir_all(&dir);
}
