//! vcan integration tests: `dualvd run --drive can` against `dualvd emulate` (four
//! EMULATED CiA 402 drives on the simulated plant) over a virtual CAN interface, with
//! every frame on the bus recorded by the test.
//!
//! They need `DUALV_VCAN_IFACE` (an up vcan interface) and the `dualvd` binary
//! (`DUALVD_BIN` or on PATH). `scripts/vcan-tests.sh` provides both, natively or inside
//! a throw-away VM; `scripts/test-all.sh` always runs them. Marked `#[ignore]` so a plain
//! `cargo test` on a machine without CAN does not pretend to run them; run serially.
//! Under the VM's emulated CPU the timing is not real time: behaviour and counts only.
#![cfg(target_os = "linux")]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dualv_testkit::csv::{self, col};
use dualv_testkit::fs::fresh_dir;
use dualv_testkit::process::{dualvd_on_path as dualvd, stop_child, text};
use socketcan::{CanSocket, EmbeddedFrame, Frame, Socket};

fn iface() -> String {
    std::env::var("DUALV_VCAN_IFACE")
        .expect("DUALV_VCAN_IFACE names the vcan interface (run through scripts/vcan-tests.sh)")
}

fn temp_dir(name: &str) -> PathBuf {
    fresh_dir("vcan", name)
}

/// The control rate of the vcan runs.
fn rate_hz() -> f64 {
    std::env::var("DUALV_VCAN_RATE_HZ")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000.0)
}

/// True inside the VM of `scripts/vcan-tests.sh`, whose CPU is emulated (qemu TCG): a
/// cycle there costs about a millisecond of host time and the guest stalls for up to
/// 160 ms, so the loop cannot keep 1 kHz. The runs then use `--time-base cycles` (the
/// emulated plant moves one period per SYNC, so the reference follows the SYNC count), a
/// 250 ms SYNC→TPDO wait and a 5 s heartbeat-consumer time: the protocol, the tracking
/// and every count are checked, the timing is not. Natively all stay as shipped.
fn emulated_cpu() -> bool {
    std::env::var_os("DUALV_VCAN_EMULATED_CPU").is_some()
}

/// The shipped CAN configuration at the test rate on the test interface. vcan has no bit
/// timing, so the bus-load limit is lifted (the shipped 500 Hz file passes the real check).
fn config(dir: &std::path::Path) -> PathBuf {
    eprintln!(
        "vcan runs at {} Hz (emulated CPU: {})",
        rate_hz(),
        emulated_cpu()
    );
    let text = include_str!("../../config/dual-v-can.toml")
        .replace("rate_hz = 500.0 ", &format!("rate_hz = {:.1} ", rate_hz()))
        .replace("max_bus_load_percent = 60.0", "max_bus_load_percent = 95.0");
    let path = dir.join("dual-v-vcan.toml");
    std::fs::write(&path, for_vcan(&text)).expect("config");
    path
}

/// A shipped CAN file on the test interface, with the VM's allowances when the CPU is
/// emulated.
fn for_vcan(text: &str) -> String {
    text.replace(
        "interface = \"can0\"",
        &format!("interface = \"{}\"", iface()),
    )
    .replace("substeps = 8 ", "substeps = 4 ")
    .replace(
        "pdo_timeout_cycles = 3 ",
        if emulated_cpu() {
            "pdo_timeout_cycles = 3\nsync_timeout_us = 250000 "
        } else {
            "pdo_timeout_cycles = 3 "
        },
    )
    // The drives watch the master's heartbeat (0x1016): a guest stall longer than
    // 300 ms (seen under TCG: 552 ms) would trip it (EMCY 0x8130), so 5 s there.
    .replace(
        "heartbeat_consumer_ms = 300 ",
        if emulated_cpu() {
            "heartbeat_consumer_ms = 5000 "
        } else {
            "heartbeat_consumer_ms = 300 "
        },
    )
}

/// One recorded frame: arrival time, CAN id, payload.
type Recorded = (Instant, u32, Vec<u8>);

/// Every frame seen on the bus, with its arrival time.
struct Recorder {
    frames: Arc<Mutex<Vec<Recorded>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Recorder {
    fn start() -> Self {
        let socket = CanSocket::open(&iface()).expect("open the vcan interface");
        socket
            .set_read_timeout(Duration::from_millis(20))
            .expect("timeout");
        let frames = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s) = (Arc::clone(&frames), Arc::clone(&stop));
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                if let Ok(frame) = socket.read_frame() {
                    let id = frame.raw_id();
                    f.lock()
                        .expect("lock")
                        .push((Instant::now(), id, frame.data().to_vec()));
                }
            }
        });
        Self {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    /// Block until the master has commanded Enable Operation (controlword 0x000F in RPDO1,
    /// COB-ID 0x200 + node) to every node, then one more second of running: a fault
    /// injected before that would test the bring-up (exit 2) instead of the running loop
    /// (exit 3). Under TCG the bring-up alone can take several seconds, so no fixed sleep.
    fn wait_until_running(&self, limit: Duration) {
        let t0 = Instant::now();
        loop {
            let enabled = (1..=4u32).all(|node| {
                self.frames.lock().expect("lock").iter().any(|(_, id, d)| {
                    *id == 0x200 + node
                        && d.len() >= 2
                        && u16::from_le_bytes([d[0], d[1]]) == 0x000F
                })
            });
            if enabled {
                break;
            }
            assert!(
                t0.elapsed() < limit,
                "the master did not enable all four drives within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_secs(1));
    }

    fn finish(mut self) -> Vec<Recorded> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        std::mem::take(&mut *self.frames.lock().expect("lock"))
    }
}

fn spawn(args: &[&str]) -> Child {
    let child = Command::new(dualvd())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("dualvd starts");
    if args.first() == Some(&"emulate") {
        kill_on_panic(child.id());
    }
    child
}

/// Emulators of the running test, killed if it panics: a failed assertion must not leave
/// a second set of drives answering on the bus for the next test (two emulators answer
/// every SDO twice, which a segmented upload rightly refuses as a toggle error).
static EMULATORS: std::sync::Mutex<Vec<u32>> = std::sync::Mutex::new(Vec::new());

fn kill_on_panic(pid: u32) {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if let Ok(mut pids) = EMULATORS.lock() {
                for pid in pids.drain(..) {
                    let _ = Command::new("kill")
                        .args(["-KILL", &pid.to_string()])
                        .status();
                }
            }
            previous(info);
        }));
    });
    if let Ok(mut pids) = EMULATORS.lock() {
        pids.push(pid);
    }
}

fn emulator(cfg: &std::path::Path, control: Option<&std::path::Path>) -> Child {
    let mut args = vec![
        "emulate".to_owned(),
        "--iface".into(),
        iface(),
        "--config".into(),
        cfg.display().to_string(),
    ];
    if let Some(c) = control {
        args.push("--control".into());
        args.push(c.display().to_string());
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let child = spawn(&refs);
    std::thread::sleep(Duration::from_millis(500));
    child
}

fn daemon(cfg: &std::path::Path, out: &std::path::Path, duration: &str) -> Child {
    let time_base = if emulated_cpu() { "cycles" } else { "wall" };
    spawn(&[
        "run",
        "--drive",
        "can",
        "--time-base",
        time_base,
        "--config",
        cfg.to_str().expect("utf8"),
        "--duration",
        duration,
        "--out",
        out.to_str().expect("utf8"),
    ])
}

fn telemetry(dir: &std::path::Path) -> (Vec<String>, Vec<Vec<f64>>) {
    csv::read(&dir.join("telemetry.csv"))
}

fn rms_exy_running_mm(dir: &std::path::Path) -> f64 {
    let (h, rows) = telemetry(dir);
    let (s, x, xd, y, yd) = (
        col(&h, "state"),
        col(&h, "x_m"),
        col(&h, "xd_m"),
        col(&h, "y_m"),
        col(&h, "yd_m"),
    );
    let running: Vec<&Vec<f64>> = rows.iter().filter(|r| r[s] as u8 == 4).collect();
    assert!(!running.is_empty(), "the trajectory ran");
    let sum: f64 = running
        .iter()
        .map(|r| (r[xd] - r[x]).powi(2) + (r[yd] - r[y]).powi(2))
        .sum();
    (sum / running.len() as f64).sqrt() * 1e3
}

/// Index of the first frame matching `pred`.
fn first(frames: &[Recorded], pred: impl Fn(u32, &[u8]) -> bool) -> Option<usize> {
    frames.iter().position(|(_, id, d)| pred(*id, d))
}

#[test]
#[ignore = "needs vcan: scripts/vcan-tests.sh"]
fn closed_loop_over_vcan_brings_up_in_order_tracks_like_the_mock_and_misses_no_pdo() {
    let dir = temp_dir("loop");
    let cfg = config(&dir);
    let rec = Recorder::start();
    let emu = emulator(&cfg, None);
    let out = daemon(&cfg, &dir.join("can"), "10")
        .wait_with_output()
        .expect("daemon output");
    let emu_out = stop_child(emu);
    let frames = rec.finish();
    assert!(
        out.status.success(),
        "daemon: {}\nemulator: {}",
        text(&out),
        text(&emu_out)
    );
    // Bring-up order, node 1: NMT pre-operational, SDO configuration, NMT start, then
    // controlwords shutdown → switch on → enable operation in RPDO1.
    let preop =
        first(&frames, |id, d| id == 0 && d.first() == Some(&0x80)).expect("NMT pre-operational");
    // (Silent nodes may be probed by an SDO upload first; configuration is by download.)
    let sdo = first(&frames, |id, d| {
        id == 0x601 && d.len() == 8 && d[0] & 0xE0 == 0x20
    })
    .expect("SDO download to node 1");
    let start = first(&frames, |id, d| id == 0 && d.first() == Some(&0x01)).expect("NMT start");
    let cw = |w: u16| {
        first(&frames, move |id, d| {
            id == 0x201 && d.len() >= 2 && u16::from_le_bytes([d[0], d[1]]) == w
        })
    };
    let (shutdown, switch_on, enable) = (
        cw(0x06).expect("0x06"),
        cw(0x07).expect("0x07"),
        cw(0x0F).expect("0x0F"),
    );
    assert!(
        preop < sdo
            && sdo < start
            && start < shutdown
            && shutdown < switch_on
            && switch_on < enable,
        "bring-up order {preop} {sdo} {start} {shutdown} {switch_on} {enable}"
    );
    // The PDO mapping SDOs in CiA 301 order for TPDO1 (0x1800 disable, 0x1A00:0 = 0, entries, count, enable).
    let writes: Vec<(u16, u8)> = frames
        .iter()
        .filter(|(_, id, d)| *id == 0x601 && d.len() == 8 && d[0] & 0xE0 == 0x20)
        .map(|(_, _, d)| (u16::from_le_bytes([d[1], d[2]]), d[3]))
        .collect();
    let pos = |o: (u16, u8)| {
        writes
            .iter()
            .position(|w| *w == o)
            .unwrap_or_else(|| panic!("SDO write {o:04X?}"))
    };
    assert!(
        pos((0x1800, 1)) < pos((0x1A00, 0))
            && pos((0x1A00, 0)) < pos((0x1A00, 1))
            && pos((0x1A00, 1)) < pos((0x1800, 2)),
        "TPDO1 mapping order"
    );
    let mode = frames
        .iter()
        .find(|(_, id, d)| {
            *id == 0x601
                && d.len() == 8
                && d[0] & 0xE0 == 0x20
                && u16::from_le_bytes([d[1], d[2]]) == 0x6060
        })
        .expect("0x6060 mode of operation written");
    assert_eq!(mode.2[4], 10, "cyclic synchronous torque (CST) mode");
    let _ = pos((0x6060, 0));
    let output = text(&out);
    assert!(
        output.contains("tpdo_missed [0, 0, 0, 0]"),
        "zero missed PDOs: {output}"
    );
    // Issue 12: the identity read at bring-up (0x1018, and 0x1008 by segmented upload:
    // segment requests 0x60 / 0x70 to node 1) is in rt-stats.json, and the emulator's
    // CST operation enabled statusword has bit 12 (0x1237).
    assert!(
        frames
            .iter()
            .any(|(_, id, d)| *id == 0x601 && d.len() == 8 && d[0] == 0x70),
        "segmented upload with toggled segment requests"
    );
    assert!(
        frames.iter().any(|(_, id, d)| *id == 0x181
            && d.len() >= 2
            && u16::from_le_bytes([d[0], d[1]]) == 0x1237),
        "statusword 0x1237 in TPDO1"
    );
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("can").join("rt-stats.json")).expect("rt-stats.json"),
    )
    .expect("rt-stats.json is JSON");
    let drives = stats["can_drives"]
        .as_array()
        .expect("can_drives in rt-stats.json");
    assert_eq!(drives.len(), 4, "{stats}");
    for (axis, d) in drives.iter().enumerate() {
        assert_eq!(d["node_id"].as_u64(), Some(axis as u64 + 1), "{d}");
        assert_eq!(d["vendor_id"].as_u64(), Some(0x00DE_A1E0), "{d}");
        assert_eq!(d["device_name"], "dualv emulated CiA 402 drive", "{d}");
    }
    // Tracking comparable to the mock drive with the same law, plant and rate.
    let mock_dir = dir.join("mock");
    let mock = spawn(&[
        "run",
        "--drive",
        "mock",
        "--config",
        cfg.to_str().expect("utf8"),
        "--duration",
        "10",
        "--out",
        mock_dir.to_str().expect("utf8"),
    ])
    .wait_with_output()
    .expect("mock");
    assert!(mock.status.success(), "{}", text(&mock));
    let (can, mock) = (
        rms_exy_running_mm(&dir.join("can")),
        rms_exy_running_mm(&mock_dir),
    );
    eprintln!("RMS_exy while running: CAN {can:.4} mm, mock {mock:.4} mm");
    assert!(can < 3.0 * mock + 0.05, "CAN {can} mm vs mock {mock} mm");
}

#[test]
#[ignore = "needs vcan: scripts/vcan-tests.sh"]
fn killing_the_emulator_faults_the_daemon_with_zero_torque_within_the_configured_cycles() {
    let dir = temp_dir("kill");
    let cfg = config(&dir);
    let rec = Recorder::start();
    let mut emu = emulator(&cfg, None);
    let run = daemon(&cfg, &dir, "30");
    rec.wait_until_running(Duration::from_secs(120));
    emu.kill().expect("kill emulator");
    let _ = emu.wait();
    let out = run.wait_with_output().expect("daemon");
    let frames = rec.finish();
    assert_eq!(out.status.code(), Some(3), "fault exit: {}", text(&out));
    let output = text(&out);
    assert!(
        output.contains("did not answer"),
        "NoResponse fault: {output}"
    );
    // Cycles (SYNCs) between the last TPDO of the dead emulator and the master's fault
    // reaction (controlword 0 with zero torque): at most pdo_timeout_cycles (3) + 1.
    let last_tpdo = frames
        .iter()
        .rposition(|(_, id, _)| (0x181..=0x184).contains(id))
        .expect("TPDOs were seen");
    let reaction = frames[last_tpdo..]
        .iter()
        .position(|(_, id, d)| {
            (0x201..=0x204).contains(id) && d.len() >= 4 && d[..4] == [0, 0, 0, 0]
        })
        .map(|i| i + last_tpdo)
        .expect("a zero-torque, controlword-0 RPDO after the emulator died");
    let syncs_before_reaction = frames[last_tpdo..reaction]
        .iter()
        .filter(|(_, id, _)| *id == 0x080)
        .count();
    assert!(
        syncs_before_reaction <= 3 + 1,
        "{syncs_before_reaction} SYNCs between the last TPDO and the fault reaction"
    );
    // The last torque command on the bus is zero for every node.
    for node in 1..=4u32 {
        let last = frames
            .iter()
            .rev()
            .find(|(_, id, _)| *id == 0x200 + node)
            .expect("RPDO");
        assert_eq!(
            &last.2[2..4],
            &[0, 0],
            "node {node}: last target torque zero"
        );
    }
    let (h, rows) = telemetry(&dir);
    let last = rows.last().expect("rows");
    assert_eq!(last[col(&h, "state")] as u8, 7, "Fault");
    assert!((1..=4).all(|i| last[col(&h, &format!("tau{i}_nm"))] == 0.0));
}

#[test]
#[ignore = "needs vcan: scripts/vcan-tests.sh"]
fn an_injected_emcy_faults_the_daemon_naming_the_node() {
    let dir = temp_dir("emcy");
    let cfg = config(&dir);
    let fifo = dir.join("control.fifo");
    let rec = Recorder::start();
    let emu = emulator(&cfg, Some(&fifo));
    let run = daemon(&cfg, &dir, "30");
    rec.wait_until_running(Duration::from_secs(120));
    std::fs::write(&fifo, "emcy 2 0x2310\n").expect("write the control FIFO");
    let out = run.wait_with_output().expect("daemon");
    drop(rec.finish());
    let _ = stop_child(emu);
    assert_eq!(out.status.code(), Some(3), "fault exit: {}", text(&out));
    let output = text(&out);
    assert!(
        output.contains("axis 2") && output.contains("0x2310"),
        "the fault names node 2 and its code: {output}"
    );
}

#[test]
#[ignore = "needs vcan: scripts/vcan-tests.sh"]
fn sigterm_stops_in_a_controlled_way_with_disable_and_nmt_stop_on_the_bus() {
    let dir = temp_dir("term");
    let cfg = config(&dir);
    let rec = Recorder::start();
    let emu = emulator(&cfg, None);
    let run = daemon(&cfg, &dir, "30");
    std::thread::sleep(Duration::from_secs(4));
    let signalled = Instant::now();
    let out = stop_child(run);
    let _ = stop_child(emu);
    let frames = rec.finish();
    assert!(
        out.status.success(),
        "controlled stop exits 0: {}",
        text(&out)
    );
    let after: Vec<&Recorded> = frames.iter().filter(|(t, _, _)| *t >= signalled).collect();
    for node in 1..=4u32 {
        let disabled = after.iter().any(|(_, id, d)| {
            *id == 0x200 + node
                && d.len() >= 4
                && matches!(u16::from_le_bytes([d[0], d[1]]), 0x0000 | 0x0002 | 0x0006)
                && d[2..4] == [0, 0]
        });
        assert!(
            disabled,
            "node {node}: disable controlword with zero torque after SIGTERM"
        );
    }
    assert!(
        after
            .iter()
            .any(|(_, id, d)| *id == 0 && d.first() == Some(&0x02)),
        "NMT stop on the bus"
    );
    let (h, rows) = telemetry(&dir);
    let state = col(&h, "state");
    assert!(
        rows.iter().any(|r| r[state] as u8 == 5),
        "the stop ramp ran"
    );
    assert_eq!(rows.last().expect("rows")[state] as u8, 6, "ends Disabled");
}

/// `dualvd ctl --json …` against the service's socket: exit status and the reply.
fn ctl(socket: &std::path::Path, args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = Command::new(dualvd())
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .arg("--json")
        .args(args)
        .output()
        .expect("ctl runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let value = serde_json::from_str(stdout.trim()).unwrap_or(serde_json::Value::Null);
    (
        out.status.code().unwrap_or(-1),
        value,
        format!("{stdout}{}", String::from_utf8_lossy(&out.stderr)),
    )
}

fn serve_status(socket: &std::path::Path) -> Option<serde_json::Value> {
    let (code, v, _) = ctl(socket, &["status"]);
    (code == 0).then(|| v["status"].clone())
}

fn wait_serve_state(socket: &std::path::Path, state: &str, timeout: Duration) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let s = serve_status(socket).expect("status answers");
        if s["state"] == state {
            return s;
        }
        assert!(t0.elapsed() < timeout, "never reached {state}: {s}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn controlword(d: &[u8]) -> u16 {
    u16::from_le_bytes([d[0], d[1]])
}

fn target_torque(d: &[u8]) -> i16 {
    i16::from_le_bytes([d[2], d[3]])
}

fn is_rpdo1(id: u32, d: &[u8]) -> bool {
    (0x201..=0x204).contains(&id) && d.len() >= 4
}

/// Statusword of a TPDO1 frame (statusword + position), if it is one.
fn statusword(id: u32, d: &[u8]) -> Option<u16> {
    ((0x181..=0x184).contains(&id) && d.len() >= 2).then(|| u16::from_le_bytes([d[0], d[1]]))
}

/// Frames recorded so far (the recorder keeps running).
fn frames_so_far(rec: &Recorder) -> Vec<Recorded> {
    rec.frames.lock().expect("lock").clone()
}

#[test]
#[ignore = "needs vcan: scripts/vcan-tests.sh"]
fn serve_over_vcan_idles_enables_on_command_estops_resets_and_stops_on_sigterm() {
    let dir = temp_dir("serve");
    let cfg = config(&dir);
    let socket = dir.join("control.sock");
    let state = dir.join("state");
    let rec = Recorder::start();
    let emu = emulator(&cfg, None);
    let time_base = if emulated_cpu() { "cycles" } else { "wall" };
    let serve = spawn(&[
        "serve",
        "--drive",
        "can",
        "--time-base",
        time_base,
        "--config",
        cfg.to_str().expect("utf8"),
        "--socket",
        socket.to_str().expect("utf8"),
        "--state-dir",
        state.to_str().expect("utf8"),
    ]);
    let mut serve = Some(serve);
    let fail = |serve: &mut Option<Child>, what: &str| -> ! {
        let out = stop_child(serve.take().expect("running"));
        panic!("{what}\ndaemon: {}", text(&out));
    };

    // 1. Start: bring-up, then Idle with torque off for a good number of periods.
    let t0 = Instant::now();
    let idle = loop {
        if let Some(s) = serve_status(&socket) {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(120) {
            fail(&mut serve, "the socket never answered");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(idle["state"], "idle", "starts idle: {idle}");
    let c0 = idle["cycle"].as_u64().expect("cycle");
    while serve_status(&socket).expect("status")["cycle"]
        .as_u64()
        .expect("cycle")
        < c0 + 300
    {
        std::thread::sleep(Duration::from_millis(100));
    }
    let before_enable = frames_so_far(&rec);
    let syncs_idle = before_enable
        .iter()
        .filter(|(_, id, _)| *id == 0x080)
        .count();
    assert!(
        syncs_idle >= 300,
        "the loop runs while idle: {syncs_idle} SYNCs"
    );
    for (_, id, d) in &before_enable {
        if is_rpdo1(*id, d) {
            assert_eq!(
                target_torque(d),
                0,
                "idle: zero torque in every RPDO ({id:03X})"
            );
            assert_ne!(
                controlword(d) & 0x0F,
                0x0F,
                "idle: never enable operation on the bus ({id:03X})"
            );
        }
        if let Some(sw) = statusword(*id, d) {
            assert_ne!(
                sw & 0x6F,
                0x27,
                "idle: no drive in operation enabled ({id:03X})"
            );
        }
    }
    for node in 1..=4u32 {
        let last = before_enable
            .iter()
            .rev()
            .find_map(|(_, id, d)| (*id == 0x180 + node).then(|| statusword(*id, d)).flatten())
            .expect("TPDOs while idle");
        assert_eq!(
            last & 0x6F,
            0x21,
            "node {node}: idle in ready to switch on (statusword 0x{last:04X})"
        );
    }
    let status = serve_status(&socket).expect("status");
    assert!(
        status["torque_nm"]
            .as_array()
            .expect("torque")
            .iter()
            .all(|t| t.as_f64() == Some(0.0)),
        "idle: zero torque in the status: {status}"
    );

    // 2. enable → operation enabled on the bus, Holding.
    let mark_enable = before_enable.len();
    let (code, reply, out) = ctl(&socket, &["enable"]);
    if code != 0 {
        fail(&mut serve, &format!("enable: {out}"));
    }
    assert_eq!(reply["state"], "holding", "enable answers Holding: {reply}");
    let holding = wait_serve_state(&socket, "holding", Duration::from_secs(30));
    let periods = holding["drive"]["enable_periods"]
        .as_u64()
        .expect("enable_periods");
    // Straight to the process's stderr (not libtest's capture), so that the number shows
    // in the VM's console log of a passing run too.
    {
        use std::io::Write as _;
        let _ = writeln!(
            std::io::stderr(),
            "serve --drive can: enable took {periods} periods from the command to operation enabled (Holding)"
        );
    }
    assert!(
        periods >= 3,
        "switch on and enable operation take a SYNC each: {periods}"
    );
    std::thread::sleep(Duration::from_millis(500));
    let after_enable = frames_so_far(&rec);
    for node in 1..=4u32 {
        assert!(
            after_enable[mark_enable..]
                .iter()
                .any(|(_, id, d)| *id == 0x180 + node
                    && statusword(*id, d).is_some_and(|sw| sw & 0x6F == 0x27)),
            "node {node}: operation enabled in its statusword after enable"
        );
        let cws: Vec<u16> = after_enable[mark_enable..]
            .iter()
            .filter(|(_, id, d)| *id == 0x200 + node && d.len() >= 4)
            .map(|(_, _, d)| controlword(d))
            .collect();
        let (on, op) = (
            cws.iter().position(|&c| c == 0x07),
            cws.iter().position(|&c| c == 0x0F),
        );
        assert!(
            matches!((on, op), (Some(a), Some(b)) if a < b),
            "node {node}: switch on, then enable operation: {cws:04X?}"
        );
    }

    // 3. move-to, then a one-cycle run that leaves its experiment folder.
    let (code, _, out) = ctl(
        &socket,
        &["move-to", "0.0", "0.0", "0", "--duration", "0.5"],
    );
    if code != 0 {
        fail(&mut serve, &format!("move-to: {out}"));
    }
    wait_serve_state(&socket, "holding", Duration::from_secs(60));
    let (code, _, out) = ctl(&socket, &["run", "--cycles", "1"]);
    if code != 0 {
        fail(&mut serve, &format!("run: {out}"));
    }
    let t0 = Instant::now();
    loop {
        let s = serve_status(&socket).expect("status");
        if s["state"] == "holding" && s["experiment"].is_null() {
            break;
        }
        if s["state"] == "fault" || t0.elapsed() > Duration::from_secs(240) {
            fail(&mut serve, &format!("the run did not end in Holding: {s}"));
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let (_, runs, _) = ctl(&socket, &["runs"]);
    let run = runs["runs"]
        .as_array()
        .and_then(|r| r.last())
        .cloned()
        .unwrap_or_default();
    let name = run["name"].as_str().unwrap_or_default().to_owned();
    let folder = state.join("runs").join(&name);
    let t0 = Instant::now();
    while !folder.join("metrics.json").is_file() && t0.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        !name.is_empty()
            && folder.join("metrics.json").is_file()
            && folder.join("telemetry.csv").is_file(),
        "the run's folder with metrics.json and telemetry.csv: {runs}"
    );
    let metrics: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(folder.join("metrics.json")).expect("metrics"),
    )
    .expect("metrics json");
    assert_eq!(metrics["outcome"], "completed", "{metrics}");

    // 4. estop → zero torque and the disable controlword in the next SYNC.
    let mark_estop = frames_so_far(&rec).len();
    let (code, reply, out) = ctl(&socket, &["estop"]);
    assert_eq!(code, 0, "estop: {out}");
    assert_eq!(reply["state"], "fault", "{reply}");
    std::thread::sleep(Duration::from_millis(500));
    let frames = frames_so_far(&rec);
    let after: &[Recorded] = &frames[mark_estop..];
    let disable = after
        .iter()
        .position(|(_, id, d)| is_rpdo1(*id, d) && controlword(d) == 0x0000)
        .expect("a disable-voltage controlword after estop");
    let last_enabled = after[..disable]
        .iter()
        .rposition(|(_, id, d)| is_rpdo1(*id, d) && controlword(d) == 0x000F)
        .map_or(0, |i| i + 1);
    let syncs_between = after[last_enabled..disable]
        .iter()
        .filter(|(_, id, _)| *id == 0x080)
        .count();
    // Enable operation goes out every period while holding: at most one SYNC between the
    // last one and the disable means the torque was cut in the next period.
    assert!(
        syncs_between <= 1,
        "the disable follows the last enable-operation command within one SYNC ({syncs_between})"
    );
    for (_, id, d) in &after[disable..] {
        if is_rpdo1(*id, d) {
            assert_eq!(target_torque(d), 0, "after estop: zero torque ({id:03X})");
            assert_ne!(controlword(d), 0x000F, "after estop: not enable operation");
        }
    }
    let fault = serve_status(&socket).expect("status");
    assert_eq!(fault["state"], "fault");
    assert_eq!(fault["fault"]["code"], 9, "estop is fault code 9: {fault}");

    // 5. fault-reset → Idle, never enabled; enable again works.
    let mark_reset = frames_so_far(&rec).len();
    let (code, reply, out) = ctl(&socket, &["fault-reset"]);
    if code != 0 {
        fail(&mut serve, &format!("fault-reset: {out}"));
    }
    assert_eq!(reply["state"], "idle", "fault-reset ends Idle: {reply}");
    std::thread::sleep(Duration::from_millis(500));
    let frames = frames_so_far(&rec);
    for (_, id, d) in &frames[mark_reset..] {
        if is_rpdo1(*id, d) {
            assert_eq!(target_torque(d), 0, "after fault-reset: zero torque");
            assert_ne!(
                controlword(d) & 0x0F,
                0x0F,
                "after fault-reset: never enable operation"
            );
        }
        if let Some(sw) = statusword(*id, d) {
            assert_ne!(sw & 0x6F, 0x27, "after fault-reset: not operation enabled");
        }
    }
    assert_eq!(serve_status(&socket).expect("status")["state"], "idle");
    let (code, reply, out) = ctl(&socket, &["enable"]);
    if code != 0 {
        fail(&mut serve, &format!("enable after fault-reset: {out}"));
    }
    assert_eq!(reply["state"], "holding", "{reply}");

    // 6. SIGTERM while holding → controlled stop: disable controlword, NMT stop, exit 0.
    let mark_term = frames_so_far(&rec).len();
    let out = stop_child(serve.take().expect("running"));
    let _ = stop_child(emu);
    let frames = rec.finish();
    let output = text(&out);
    assert!(out.status.success(), "controlled stop exits 0: {output}");
    let after = &frames[mark_term..];
    for node in 1..=4u32 {
        assert!(
            after.iter().any(|(_, id, d)| *id == 0x200 + node
                && d.len() >= 4
                && matches!(controlword(d), 0x0000 | 0x0002 | 0x0006)
                && target_torque(d) == 0),
            "node {node}: disable controlword with zero torque after SIGTERM"
        );
    }
    assert!(
        after
            .iter()
            .any(|(_, id, d)| *id == 0 && d.first() == Some(&0x02)),
        "NMT stop on the bus"
    );
    assert!(
        output.contains("tpdo_missed"),
        "the CAN counters are printed: {output}"
    );
}

/// The rate of the broadcast-torque run: the shipped `dual-v-can-broadcast.toml`'s 900 Hz
/// (the highest round rate that fits 60 % of 1 Mbit/s in that layout), or
/// `DUALV_VCAN_BROADCAST_RATE_HZ`.
fn broadcast_rate_hz() -> f64 {
    std::env::var("DUALV_VCAN_BROADCAST_RATE_HZ")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(900.0)
}

/// The shipped broadcast-torque file on the test interface at its rate. The bus-load
/// limit stays at 60 %: this layout fits it at 900 Hz.
fn broadcast_config(dir: &std::path::Path) -> PathBuf {
    let rate = broadcast_rate_hz();
    eprintln!(
        "vcan broadcast-torque run at {rate} Hz (emulated CPU: {})",
        emulated_cpu()
    );
    let text = include_str!("../../config/dual-v-can-broadcast.toml")
        .replace("rate_hz = 900.0 ", &format!("rate_hz = {rate:.1} "));
    let path = dir.join("dual-v-vcan-broadcast.toml");
    std::fs::write(&path, for_vcan(&text)).expect("config");
    path
}

#[test]
#[ignore = "needs vcan: scripts/vcan-tests.sh"]
fn broadcast_torque_layout_over_vcan_six_frames_per_cycle_tracks_like_the_mock() {
    let dir = temp_dir("broadcast");
    let cfg = broadcast_config(&dir);
    let check = spawn(&["check-config", cfg.to_str().expect("utf8")])
        .wait_with_output()
        .expect("check-config");
    let checked = text(&check);
    assert!(check.status.success(), "{checked}");
    assert!(
        checked.contains("cycle layout broadcast-torque: 6 frames per cycle in steady state"),
        "{checked}"
    );
    let rec = Recorder::start();
    let emu = emulator(&cfg, None);
    let out = daemon(&cfg, &dir.join("can"), "10")
        .wait_with_output()
        .expect("daemon output");
    let emu_out = stop_child(emu);
    let frames = rec.finish();
    assert!(
        out.status.success(),
        "daemon: {}\nemulator: {}",
        text(&out),
        text(&emu_out)
    );
    // Every drive's RPDO1 on the shared id 0x200: 0x1400:01 written 0x80000200 then
    // 0x00000200, and its 0x1600 maps 0x6071 on its own slot, INTEGER16 dummies elsewhere.
    for node in 1..=4u32 {
        let writes: Vec<(u16, u8, u32)> = frames
            .iter()
            .filter(|(_, id, d)| *id == 0x600 + node && d.len() == 8 && d[0] & 0xE0 == 0x20)
            .map(|(_, _, d)| {
                (
                    u16::from_le_bytes([d[1], d[2]]),
                    d[3],
                    u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
                )
            })
            .collect();
        assert!(writes.contains(&(0x1400, 1, 0x8000_0200)), "node {node}");
        assert!(writes.contains(&(0x1400, 1, 0x0000_0200)), "node {node}");
        for slot in 1..=4u8 {
            let want = if u32::from(slot) == node {
                0x6071_0010
            } else {
                0x0003_0010
            };
            assert!(
                writes.contains(&(0x1600, slot, want)),
                "node {node} slot {slot}: {writes:08X?}"
            );
        }
        assert!(writes.contains(&(0x1601, 1, 0x6040_0010)), "node {node}");
    }
    assert!(
        frames
            .iter()
            .all(|(_, id, _)| !(0x201..=0x204).contains(id)),
        "no per-node RPDO1"
    );
    // The enable sequence on RPDO2 (0x301..), each change once.
    let cws: Vec<u16> = frames
        .iter()
        .filter(|(_, id, d)| *id == 0x301 && d.len() == 2)
        .map(|(_, _, d)| u16::from_le_bytes([d[0], d[1]]))
        .collect();
    let at = |w: u16| cws.iter().position(|&c| c == w);
    assert!(
        at(0x06).is_some() && at(0x06) < at(0x07) && at(0x07) < at(0x0F),
        "{cws:04X?}"
    );
    assert_eq!(cws.iter().filter(|&&c| c == 0x07).count(), 1, "{cws:04X?}");
    // Steady state: frames between consecutive SYNCs (heartbeats aside), in the middle
    // of the run.
    let syncs: Vec<usize> = frames
        .iter()
        .enumerate()
        .filter(|(_, (_, id, d))| *id == 0x080 && d.is_empty())
        .map(|(i, _)| i)
        .collect();
    let enabled = frames
        .iter()
        .position(|(_, id, d)| *id == 0x301 && d.as_slice() == [0x0F, 0x00])
        .expect("enable operation");
    let windows: Vec<usize> = syncs
        .windows(2)
        .filter(|w| w[0] > enabled)
        .map(|w| {
            frames[w[0]..w[1]]
                .iter()
                .filter(|(_, id, _)| !(0x701..=0x77F).contains(id))
                .count()
        })
        .collect();
    assert!(windows.len() > 1000, "{} cycles", windows.len());
    let mid = &windows[200..windows.len() - 200];
    let six = mid.iter().filter(|&&n| n == 6).count();
    let mean = mid.iter().sum::<usize>() as f64 / mid.len() as f64;
    eprintln!(
        "broadcast-torque over vcan: {} cycles, {six} with exactly 6 frames, mean {mean:.3} frames per cycle",
        mid.len()
    );
    // Under the VM's stalls a few TPDOs land after the next SYNC: the mean still holds.
    let share = if emulated_cpu() { 5 } else { 9 };
    assert!(
        (5.9..=6.2).contains(&mean) && six * 10 >= mid.len() * share,
        "frames per cycle: mean {mean}, {six} of {} cycles with 6",
        mid.len()
    );
    let output = text(&out);
    assert!(
        output.contains("tpdo_missed [0, 0, 0, 0]"),
        "zero missed PDOs: {output}"
    );
    // Tracking comparable to the mock drive at the same rate.
    let mock_dir = dir.join("mock");
    let mock = spawn(&[
        "run",
        "--drive",
        "mock",
        "--config",
        cfg.to_str().expect("utf8"),
        "--duration",
        "10",
        "--out",
        mock_dir.to_str().expect("utf8"),
    ])
    .wait_with_output()
    .expect("mock");
    assert!(mock.status.success(), "{}", text(&mock));
    let (can, mock) = (
        rms_exy_running_mm(&dir.join("can")),
        rms_exy_running_mm(&mock_dir),
    );
    eprintln!("RMS_exy while running (broadcast-torque): CAN {can:.4} mm, mock {mock:.4} mm");
    assert!(can < 3.0 * mock + 0.05, "CAN {can} mm vs mock {mock} mm");
}

/// Joint calibration over vcan (issue 12 item 3): the emulator's encoders shifted by known
/// counts, plate at O. `run --drive can` refuses before enabling (exit 2, no enable
/// controlword, no torque on the bus) naming the residual; `calibrate` at O prints offsets equal
/// to −shift within one increment; with the snippet applied `run` passes the check and
/// completes.
#[test]
#[ignore = "needs vcan: scripts/vcan-tests.sh"]
fn calibrate_with_shifted_encoders_then_run_with_the_snippet() {
    let dir = temp_dir("calib");
    let cfg = config(&dir);
    let shift = [5825i64, 0, -3000, 12_000];
    let shift_arg = shift.map(|s| s.to_string()).join(",");
    let rec = Recorder::start();
    let emu = spawn(&[
        "emulate",
        "--iface",
        &iface(),
        "--config",
        cfg.to_str().expect("utf8"),
        "--start-pose",
        "0,0,0",
        "--encoder-offset-counts",
        &shift_arg,
    ]);
    std::thread::sleep(Duration::from_millis(500));
    // 1. Uncalibrated: refused before any torque.
    let refused = daemon(&cfg, &dir.join("refused"), "3")
        .wait_with_output()
        .expect("daemon output");
    let frames = rec.finish();
    let shown = text(&refused);
    assert_eq!(refused.status.code(), Some(2), "{shown}");
    assert!(
        shown.contains("refusing to enable the drives") && shown.contains("residual"),
        "{shown}"
    );
    for (_, id, d) in &frames {
        if is_rpdo1(*id, d) {
            assert!(
                matches!(controlword(d), 0x0000 | 0x0006) && target_torque(d) == 0,
                "{id:#x}: {d:02x?}"
            );
        }
    }
    // 2. Calibrate at O.
    let snippet_path = dir.join("calibration.toml");
    let cal = Command::new(dualvd())
        .args([
            "calibrate",
            "--drive",
            "can",
            "--config",
            cfg.to_str().expect("utf8"),
            "--pose",
            "0,0,0",
            "--samples",
            "50",
            "--out",
            snippet_path.to_str().expect("utf8"),
        ])
        .output()
        .expect("calibrate runs");
    assert!(cal.status.success(), "calibrate: {}", text(&cal));
    let snippet = std::fs::read_to_string(&snippet_path).expect("snippet");
    let line = snippet
        .lines()
        .find(|l| l.starts_with("joint_offset_rad = ["))
        .expect("joint_offset_rad line");
    let offsets: Vec<f64> = line
        .trim_start_matches("joint_offset_rad = [")
        .trim_end_matches(']')
        .split(", ")
        .map(|x| x.parse().expect("number"))
        .collect();
    let one = std::f64::consts::TAU / 1_048_576.0;
    // Nothing holds the emulated plate (a real fixture would): with the torque off it
    // settles in a cogging detent next to O, measured 2 increments (12 µrad) away on every
    // axis. 16 increments (0.1 mrad) separates that from a wrong offset (the shifts are
    // 3000 to 12000 increments).
    for (a, (o, s)) in offsets.iter().zip(shift).enumerate() {
        assert!(
            (o + s as f64 * one).abs() <= 16.0 * one,
            "axis {}: offset {o} for a shift of {s} increments\n{snippet}",
            a + 1
        );
    }
    // 3. The snippet applied: the check passes and the run completes.
    let text_cfg = std::fs::read_to_string(&cfg).expect("config");
    let patched: String = text_cfg
        .lines()
        .map(|l| {
            if l.starts_with("joint_offset_rad") {
                format!("{line}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    assert!(
        patched.contains(line),
        "the shipped CAN file has a joint_offset_rad line"
    );
    let cfg2 = dir.join("dual-v-vcan-calibrated.toml");
    std::fs::write(&cfg2, patched).expect("patched config");
    let out = daemon(&cfg2, &dir.join("calibrated"), "3")
        .wait_with_output()
        .expect("daemon output");
    let emu_out = stop_child(emu);
    assert!(
        out.status.success(),
        "calibrated run: {}\nemulator: {}",
        text(&out),
        text(&emu_out)
    );
}
