//! `dualvd check-config` on the shipped files, and the CAN bus-load refusal.

use std::process::Output;

use dualv_testkit::process;

fn dualvd(args: &[&str]) -> Output {
    process::output(dualv_testkit::dualvd!(), args)
}

#[test]
fn the_shipped_files_pass_and_the_can_file_reports_its_bus_load() {
    let out = dualvd(&["check-config"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let can = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/dual-v-can.toml");
    let out = dualvd(&["check-config", can]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("9 frames per cycle") && text.contains("worst case 895 µs per cycle"),
        "{text}"
    );
    assert!(
        text.contains("load 44.8 % at 500 Hz") && text.contains("highest rate that fits 670 Hz"),
        "{text}"
    );
}

#[test]
fn a_rate_the_can_bus_cannot_carry_is_refused_with_the_highest_rate_that_fits() {
    let text = include_str!("../../config/dual-v-can.toml")
        .replace("rate_hz = 500.0 ", "rate_hz = 1000.0 ");
    let path = std::env::temp_dir().join(format!("dualv-can-1khz-{}.toml", std::process::id()));
    std::fs::write(&path, text).expect("write");
    let out = dualvd(&["check-config", path.to_str().expect("utf8")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("89.5 %") && err.contains("the highest rate that fits is 670 Hz"),
        "{err}"
    );
    let _ = std::fs::remove_file(&path);
}

#[test]
fn the_broadcast_torque_file_reports_six_frames_and_both_layouts() {
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/dual-v-can-broadcast.toml"
    );
    let out = dualvd(&["check-config", file]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for expected in [
        "cycle layout broadcast-torque: 6 frames per cycle in steady state (7 with a controlword refresh, 10 when every controlword changes",
        "worst case 650 µs per cycle (950 µs busiest), load 58.8 % at 900 Hz",
        "highest rate that fits 918 Hz",
        "(cycle layout per-node would give: 9 frames per cycle at 1000000 bit/s, worst case 895 µs per cycle, load 80.5 % at 900 Hz (limit 60 %, highest rate that fits 670 Hz)",
    ] {
        assert!(text.contains(expected), "missing «{expected}» in:\n{text}");
    }
    // 1 kHz does not fit 60 % even in this layout.
    let edited = include_str!("../../config/dual-v-can-broadcast.toml")
        .replace("rate_hz = 900.0 ", "rate_hz = 1000.0 ");
    let path = std::env::temp_dir().join(format!("dualv-can-bc-1khz-{}.toml", std::process::id()));
    std::fs::write(&path, edited).expect("write");
    let out = dualvd(&["check-config", path.to_str().expect("utf8")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("65.3 %") && err.contains("the highest rate that fits is 918 Hz"),
        "{err}"
    );
    let _ = std::fs::remove_file(&path);
}
