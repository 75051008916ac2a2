//! Bring-up, master against the emulator in memory: the frame order, refusals that
//! name node, object and abort code, identities by expedited and segmented upload, slow
//! and silent drives.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use super::*;

/// One event of the bring-up seen from the master's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ev {
    Nmt(u8, u8),
    Write(u16, u8, u32),
    Read(u16, u8),
    Cw(u16),
}

/// What the master sent to node 1 (NMT to node 1 or all, SDO requests, RPDO1
/// controlwords with consecutive duplicates removed).
fn node1_events(frames: &[CanFrame]) -> Vec<Ev> {
    let mut ev = Vec::new();
    for f in frames {
        let e = match f.kind() {
            CobKind::Nmt => {
                let r = nmt::decode(f.id, f.payload()).unwrap();
                if !r.addresses(1) {
                    continue;
                }
                Ev::Nmt(r.command.code(), r.node)
            }
            CobKind::SdoRequest { node: 1 } => match sdo::decode_request(f.id, f.payload())
                .unwrap()
                .1
            {
                SdoRequest::Download { index, sub, data } => Ev::Write(index, sub, data.as_u32()),
                SdoRequest::Upload { index, sub } => Ev::Read(index, sub),
                _ => continue,
            },
            CobKind::Rpdo { pdo: 1, node: 1 } => Ev::Cw(u16::from_le_bytes([f.data[0], f.data[1]])),
            _ => continue,
        };
        if matches!(e, Ev::Cw(_)) && ev.last() == Some(&e) {
            continue;
        }
        ev.push(e);
    }
    ev
}

#[test]
fn bring_up_frames_in_order() {
    let mut r = rig();
    let t0 = Instant::now();
    r.master.enable().unwrap();
    let sdo_requests = r
        .sent()
        .iter()
        .filter(|f| matches!(f.kind(), CobKind::SdoRequest { .. }))
        .count();
    eprintln!(
        "bring-up (in memory): {:?}, {sdo_requests} SDO requests for 4 nodes",
        t0.elapsed()
    );
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    let frames = r.sent();
    let ev = node1_events(&frames);
    // Skip the liveness probes (SDO reads of 0x1000) before pre-operational.
    let start = ev.iter().position(|e| *e == Ev::Nmt(0x80, 1)).unwrap();
    let expected = vec![
        Ev::Nmt(0x80, 1),
        // Identity: 0x1018 vendor, product, revision, serial; the strings (segmented).
        Ev::Read(0x1018, 1),
        Ev::Read(0x1018, 2),
        Ev::Read(0x1018, 3),
        Ev::Read(0x1018, 4),
        Ev::Read(0x1008, 0),
        Ev::Read(0x1009, 0),
        Ev::Read(0x100A, 0),
        // RPDO1: disable, count 0, entries, count, transmission type, enable.
        Ev::Write(0x1400, 1, 0x8000_0201),
        Ev::Write(0x1600, 0, 0),
        Ev::Write(0x1600, 1, 0x6040_0010),
        Ev::Write(0x1600, 2, 0x6071_0010),
        Ev::Write(0x1600, 0, 2),
        Ev::Write(0x1400, 2, 1),
        Ev::Write(0x1400, 1, 0x0000_0201),
        // Unused RPDOs off.
        Ev::Write(0x1401, 1, 0x8000_0301),
        Ev::Write(0x1402, 1, 0x8000_0401),
        Ev::Write(0x1403, 1, 0x8000_0501),
        // TPDO1 (bit 30: no RTR).
        Ev::Write(0x1800, 1, 0xC000_0181),
        Ev::Write(0x1A00, 0, 0),
        Ev::Write(0x1A00, 1, 0x6041_0010),
        Ev::Write(0x1A00, 2, 0x6064_0020),
        Ev::Write(0x1A00, 0, 2),
        Ev::Write(0x1800, 2, 1),
        Ev::Write(0x1800, 1, 0x4000_0181),
        // TPDO2 (velocity, off by default) and the unused ones off.
        Ev::Write(0x1801, 1, 0xC000_0281),
        Ev::Write(0x1802, 1, 0xC000_0381),
        Ev::Write(0x1803, 1, 0xC000_0481),
        // CST supported (0x6502 bit 9) before mode 10.
        Ev::Read(0x6502, 0),
        Ev::Write(0x6060, 0, 10),
        Ev::Write(0x1017, 0, 100),
        Ev::Write(0x1016, 1, 0x007F_012C),
        Ev::Write(0x6007, 0, 1),
        Ev::Read(0x6076, 0),
        Ev::Read(0x6061, 0),
        Ev::Nmt(0x01, 1),
        Ev::Cw(0x06),
        Ev::Cw(0x07),
        Ev::Cw(0x0F),
    ];
    assert_eq!(ev[start..], expected[..], "full: {ev:#?}");

    // Across nodes: all pre-op before any configuration, all configured before any
    // start, all started before the first SYNC.
    let pos = |pred: &dyn Fn(&CanFrame) -> bool| frames.iter().position(pred).unwrap();
    let rpos = |pred: &dyn Fn(&CanFrame) -> bool| frames.iter().rposition(pred).unwrap();
    let last_preop = rpos(&|f| f.id == 0 && f.data[0] == 0x80);
    let first_cfg = pos(&|f| f.id == 0x601 && f.data[0] != 0x40);
    let last_cfg = rpos(&|f| (0x601..=0x604).contains(&f.id) && f.data[1..3] == [0x61, 0x60]);
    let first_start = pos(&|f| f.id == 0 && f.data[0] == 0x01);
    let last_start = rpos(&|f| f.id == 0 && f.data[0] == 0x01);
    let first_sync = pos(&|f| f.id == 0x080);
    assert!(last_preop < first_cfg && last_cfg < first_start && last_start < first_sync);
    let (_, states, nmt) = r.stop();
    assert_eq!(states, [Some(State::OperationEnabled); AXES]);
    assert_eq!(nmt, [Some(NmtState::Operational); AXES]);
}

#[test]
fn wrong_rated_torque_fails_bring_up() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.rated_torque_mnm = 100_000;
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::RatedTorque,
            code: 100_000
        })
    );
    assert_eq!(r.master.status(), DriveStatus::Disabled);
}

#[test]
fn missing_node_fails_boot_up() {
    let mut cfg = test_config();
    cfg.boot_timeout = Duration::from_millis(300);
    cfg.sdo_timeout = Duration::from_millis(50);
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.node_ids = [1, 2, 3, 9];
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 3,
            step: BringUpStep::BootUp,
            code: 0x0504_0000
        })
    );
}

fn sdo_objects_sent(frames: &[CanFrame]) -> Vec<(u16, u8)> {
    frames
        .iter()
        .filter_map(|f| match f.kind() {
            CobKind::SdoRequest { .. } => match sdo::decode_request(f.id, f.payload()) {
                Ok((_, SdoRequest::Download { index, sub, .. })) => Some((index, sub)),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

fn failure(r: &Rig) -> String {
    r.master
        .bring_up_failure()
        .map(|f| f.message.clone())
        .unwrap_or_default()
}

#[test]
fn optional_objects_are_written_only_when_asked() {
    let mut cfg = test_config();
    cfg.heartbeat_consumer_ms = 0;
    cfg.write_abort_connection_option = false;
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x1016, 0x6007];
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    let written = sdo_objects_sent(&r.sent());
    assert!(
        !written.iter().any(|&(i, _)| i == 0x1016 || i == 0x6007),
        "{written:04X?}"
    );
    assert!(written.contains(&(0x6060, 0)));
    assert!(r.master.bring_up_failure().is_none());
}

#[test]
fn optional_object_asked_for_but_missing_is_refused_naming_it() {
    // heartbeat_consumer_ms = 300 (test_config) asks for 0x1016.
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x1016];
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::SdoConfiguration,
            code: 0x0602_0000
        })
    );
    let m = failure(&r);
    for part in [
        "node 1 (axis 1)",
        "0x1016:01",
        "0x06020000",
        "object does not exist in the object dictionary",
        "heartbeat_consumer_ms",
    ] {
        assert!(m.contains(part), "{part:?} not in {m}");
    }
    // Same for 0x6007 when asked.
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x6007];
    let mut r = rig_with(cfg, ecfg);
    assert!(r.master.enable().is_err());
    let m = failure(&r);
    assert!(m.contains("0x6007:00") && m.contains("0x06020000"), "{m}");
}

#[test]
fn missing_required_object_names_node_object_code_and_meaning() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x6071];
    let mut r = rig_with(cfg, ecfg);
    let e = r.master.enable().unwrap_err();
    assert_eq!(
        e,
        DriveError::BringUp {
            axis: 0,
            step: BringUpStep::PdoMapping,
            code: 0x0602_0000
        }
    );
    let f = r.master.bring_up_failure().unwrap().clone();
    assert_eq!(f.object, Some((0x6071, 0)));
    assert_eq!(f.node_id, 1);
    for part in [
        "node 1",
        "0x6071:00",
        "0x06020000",
        "object does not exist in the object dictionary",
    ] {
        assert!(f.message.contains(part), "{part:?} not in {}", f.message);
    }
    assert_eq!(r.master.shared_info().snapshot().failure, Some(f));
}

#[test]
fn two_silent_drives_are_both_named() {
    let mut cfg = test_config();
    cfg.boot_timeout = Duration::from_millis(300);
    cfg.sdo_timeout = Duration::from_millis(50);
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.node_ids = [1, 2, 8, 9];
    let mut r = rig_with(cfg, ecfg);
    assert!(matches!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 2,
            step: BringUpStep::BootUp,
            ..
        })
    ));
    let f = r.master.bring_up_failure().unwrap();
    assert_eq!(f.axes, vec![2, 3]);
    assert!(
        f.message.contains("node 3 (axis 3)") && f.message.contains("node 4 (axis 4)"),
        "{}",
        f.message
    );
    assert!(f.message.contains("can.boot_timeout_ms"), "{}", f.message);
}

#[test]
fn identity_is_read_by_expedited_and_segmented_upload() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    let name = "ETEL-like emulated drive, 30 B";
    assert_eq!(name.len(), 30);
    ecfg.device_name = Some(name.to_owned());
    ecfg.hardware_version = Some(String::new());
    ecfg.software_version = None;
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    let ids = r.master.identities().to_vec();
    assert_eq!(ids.len(), AXES);
    assert_eq!(ids[1].node_id, 2);
    assert_eq!(ids[1].vendor_id, EMULATOR_VENDOR_ID);
    assert_eq!(ids[1].product_code, Some(0x402));
    assert_eq!(ids[1].serial_number, Some(1002));
    assert_eq!(ids[1].device_name, name);
    assert_eq!(ids[1].hardware_version, "", "empty string, segmented");
    assert_eq!(ids[1].software_version, "unknown", "0x100A absent");
    assert_eq!(r.master.shared_info().snapshot().identities, ids);
    // 30 bytes: 5 segments (7, 7, 7, 7, 2) with toggles 0, 1, 0, 1, 0.
    let segs: Vec<u8> = r
        .sent()
        .iter()
        .filter(|f| f.id == 0x602 && f.data[0] & 0xE0 == 0x60)
        .map(|f| f.data[0])
        .collect();
    // 0x1008 (5 segments) then 0x1009 (1 empty segment).
    assert_eq!(segs, [0x60, 0x70, 0x60, 0x70, 0x60, 0x60]);
}

#[test]
fn segmented_upload_without_size_indicated() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.segmented_size_indicated = false;
    ecfg.device_name = Some("fourteen bytes".to_owned());
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    assert_eq!(r.master.identities()[0].device_name, "fourteen bytes");
}

#[test]
fn segment_toggle_error_aborts_the_transfer() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.segment_toggle_error = true;
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::Identity,
            code: 0x0503_0000
        })
    );
    let m = failure(&r);
    assert!(
        m.contains("0x1008:00") && m.contains("toggle bit not alternated"),
        "{m}"
    );
    // The master aborted the transfer on the bus: 601#80 08 10 00 00 00 03 05.
    assert!(
        r.sent()
            .iter()
            .any(|f| f.id == 0x601 && f.payload() == [0x80, 0x08, 0x10, 0, 0, 0, 0x03, 0x05]),
        "no abort frame"
    );
}

#[test]
fn expected_identity_mismatch_is_refused() {
    let mut cfg = test_config();
    cfg.expected_identity[2].vendor_id = Some(EMULATOR_VENDOR_ID);
    cfg.expected_identity[2].serial_number = Some(5);
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 2,
            step: BringUpStep::Identity,
            code: 0
        })
    );
    let m = failure(&r);
    assert!(
        m.contains("node 3 (axis 3)") && m.contains("0x1018:04 serial number is 0x000003EB"),
        "{m}"
    );
    // Nothing was configured on any drive.
    assert!(sdo_objects_sent(&r.sent()).is_empty());
    // A matching expectation passes.
    let mut cfg = test_config();
    cfg.expected_identity[2].serial_number = Some(1003);
    cfg.expected_identity[0].device_name = Some("dualv emulated CiA 402 drive".into());
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
}

#[test]
fn drive_without_cst_in_0x6502_is_refused_before_mode_10() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.supported_modes = 0b0000_0101; // profile position and velocity only
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::ModeOfOperation,
            code: 0b101
        })
    );
    assert!(failure(&r).contains("0x6502:00"), "{}", failure(&r));
    assert!(!sdo_objects_sent(&r.sent()).contains(&(0x6060, 0)));
}

#[test]
fn sdo_timeout_is_honoured_with_a_slow_drive() {
    // Node 1 answers 0x1018:01 after 80 ms.
    fn slow(f: &CanFrame) -> bool {
        f.id == 0x581 && f.data[1..4] == [0x18, 0x10, 0x01]
    }
    let wrap = |b| -> Box<dyn CanBus + Send> {
        Box::new(SlowBus {
            inner: b,
            held: Vec::new(),
            delay: Duration::from_millis(80),
            slow,
        })
    };
    let mut cfg = test_config();
    cfg.sdo_timeout = Duration::from_millis(20);
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with_bus(cfg, ecfg, wrap);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::Identity,
            code: 0x0504_0000
        })
    );
    assert!(
        failure(&r).contains("SDO protocol timed out"),
        "{}",
        failure(&r)
    );
    let mut cfg = test_config();
    cfg.sdo_timeout = Duration::from_millis(400);
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with_bus(cfg, ecfg, wrap);
    r.master.enable().unwrap();
}
