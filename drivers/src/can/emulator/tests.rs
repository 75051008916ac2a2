//! The emulator alone: its SDO server, NMT, heartbeat, CST statusword, start offsets,
//! RPDO lengths, dummy mapping and the broadcast RPDO, the fault command parser.

#![allow(clippy::unwrap_used)]

use super::*;
use crate::can::master::tests::DoubleIntegrator;
use crate::can::plan::config::CanBusConfig;
use crate::can::protocol::cia402;
use crate::can::protocol::pdo::{self, PdoKind};
use crate::can::protocol::sdo::{SdoData, SdoRequest};
use proptest::prelude::*;

fn emu() -> Emulator<DoubleIntegrator> {
    emu_with(EmulatorConfig::from(&CanBusConfig::dual_v_default()))
}

/// The emulator of `ecfg` on a 1 kHz double integrator, powered on, boot-ups taken.
fn emu_with(ecfg: EmulatorConfig) -> Emulator<DoubleIntegrator> {
    let mut e = Emulator::new(ecfg, DoubleIntegrator::new(0.001));
    e.power_on(Duration::ZERO);
    e.take_output().for_each(drop);
    e
}

fn request(e: &mut Emulator<DoubleIntegrator>, node: u8, req: SdoRequest) -> SdoResponse {
    e.handle_frame(Duration::ZERO, &sdo::encode_request(node, &req));
    let out: Vec<CanFrame> = e.take_output().collect();
    let f = out
        .iter()
        .find(|f| f.id == 0x580 + u16::from(node))
        .unwrap();
    sdo::decode_response(f.id, f.payload()).unwrap().1
}

fn write(e: &mut Emulator<DoubleIntegrator>, index: u16, sub: u8, data: SdoData) -> SdoResponse {
    request(e, 1, SdoRequest::Download { index, sub, data })
}

/// An expedited upload of `index:sub` from node 1.
fn upload(e: &mut Emulator<DoubleIntegrator>, index: u16, sub: u8) -> SdoResponse {
    request(e, 1, SdoRequest::Upload { index, sub })
}

fn abort_code(r: SdoResponse) -> Option<u32> {
    match r {
        SdoResponse::Abort { code, .. } => Some(code.0),
        _ => None,
    }
}

#[test]
fn power_on_sends_boot_up() {
    let cfg = CanBusConfig::dual_v_default();
    let mut e = Emulator::new(EmulatorConfig::from(&cfg), DoubleIntegrator::new(0.001));
    assert_eq!(e.nmt_state(0), None);
    e.power_on(Duration::ZERO);
    let out: Vec<CanFrame> = e.take_output().collect();
    assert_eq!(out.len(), 4);
    assert!(out.iter().all(|f| f.payload() == [0x00]));
    assert_eq!(out[2].id, 0x703);
    assert_eq!(e.nmt_state(2), Some(NmtState::PreOperational));
    assert_eq!(e.drive_state(2), Some(State::SwitchOnDisabled));
}

#[test]
fn sdo_server_aborts() {
    let mut e = emu();
    // Object does not exist.
    let r = upload(&mut e, 0x2000, 0);
    assert_eq!(abort_code(r), Some(0x0602_0000));
    // Sub-index does not exist.
    let r = upload(&mut e, 0x6041, 1);
    assert_eq!(abort_code(r), Some(0x0609_0011));
    // Read-only.
    assert_eq!(
        abort_code(write(&mut e, 0x6041, 0, SdoData::u16(0))),
        Some(0x0601_0002)
    );
    // Wrong length.
    assert_eq!(
        abort_code(write(&mut e, 0x6040, 0, SdoData::u32(6))),
        Some(0x0607_0010)
    );
    // Mode other than CST.
    assert_eq!(
        abort_code(write(&mut e, 0x6060, 0, SdoData::i8(8))),
        Some(0x0609_0030)
    );
    // Mapping a valid PDO: unsupported access; after disabling, an unmappable object.
    assert_eq!(
        abort_code(write(&mut e, 0x1A00, 0, SdoData::u8(0))),
        Some(0x0601_0000)
    );
    assert_eq!(
        write(&mut e, 0x1800, 1, SdoData::u32(0xC000_0181)),
        SdoResponse::DownloadAck {
            index: 0x1800,
            sub: 1
        }
    );
    assert_eq!(
        abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6041_0010))),
        Some(0x0601_0000),
        "count must be 0 first"
    );
    assert_eq!(abort_code(write(&mut e, 0x1A00, 0, SdoData::u8(0))), None);
    assert_eq!(
        abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6076_0020))),
        Some(0x0604_0041)
    );
    assert_eq!(
        abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6040_0010))),
        Some(0x0604_0041),
        "RPDO object in a TPDO"
    );
    assert_eq!(
        abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6041_0020))),
        Some(0x0604_0041),
        "wrong length"
    );
    // Segmented transfers are not emulated.
    let r = request(
        &mut e,
        1,
        SdoRequest::DownloadSegmented {
            index: 0x1008,
            sub: 0,
        },
    );
    assert_eq!(abort_code(r), Some(0x0504_0001));
    // Read back what the master checks.
    let r = upload(&mut e, 0x6076, 0);
    assert!(matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == 127_000));
    let r = upload(&mut e, 0x6502, 0);
    assert!(
        matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() & cia402::SUPPORTED_MODE_CST != 0)
    );
}

#[test]
fn no_sdo_in_stopped() {
    let mut e = emu();
    e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Stop, 1));
    e.handle_frame(
        Duration::ZERO,
        &sdo::encode_request(
            1,
            &SdoRequest::Upload {
                index: 0x1000,
                sub: 0,
            },
        ),
    );
    assert_eq!(e.take_output().count(), 0);
    assert_eq!(e.nmt_state(0), Some(NmtState::Stopped));
    e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::ResetNode, 0));
    let out: Vec<CanFrame> = e.take_output().collect();
    assert_eq!(out.len(), 4, "four boot-up messages");
    assert_eq!(e.nmt_state(3), Some(NmtState::PreOperational));
}

/// Node 1 to operation enabled in CST by SDO, with the master's heartbeat watched.
fn enable_node1(e: &mut Emulator<DoubleIntegrator>) {
    e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
    assert_eq!(abort_code(write(e, 0x6060, 0, SdoData::i8(10))), None);
    assert_eq!(
        abort_code(write(e, 0x1016, 1, SdoData::u32(0x007F_0064))),
        None
    );
    e.handle_frame(
        Duration::ZERO,
        &heartbeat::encode(0x7F, NmtState::Operational),
    );
    for cw in [0x06, 0x07, 0x0F] {
        assert_eq!(abort_code(write(e, 0x6040, 0, SdoData::u16(cw))), None);
    }
    assert_eq!(e.drive_state(0), Some(State::OperationEnabled));
}

#[test]
fn cst_operation_enabled_sets_bit_12() {
    let mut e = emu();
    enable_node1(&mut e);
    let r = upload(&mut e, 0x6041, 0);
    assert!(
        matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == 0x1237),
        "{r:?}"
    );
    // Not in operation enabled: no bit 12.
    write(&mut e, 0x6040, 0, SdoData::u16(0x06));
    let r = upload(&mut e, 0x6041, 0);
    assert!(
        matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() & 0x1000 == 0 && data.as_u32() & 0x6F == 0x21),
        "{r:?}"
    );
}

#[test]
fn nmt_resets_boot_up_again_without_emcy() {
    for cmd in [NmtCommand::ResetNode, NmtCommand::ResetCommunication] {
        let mut e = emu();
        enable_node1(&mut e);
        e.take_output().for_each(drop);
        e.handle_frame(Duration::from_millis(1), &nmt::encode(cmd, 1));
        let out: Vec<CanFrame> = e.take_output().collect();
        assert_eq!(
            out,
            vec![heartbeat::encode(1, NmtState::BootUp)],
            "{cmd:?}: only the boot-up"
        );
        assert_eq!(e.nmt_state(0), Some(NmtState::PreOperational));
        assert_eq!(e.drive_state(0), Some(State::SwitchOnDisabled), "{cmd:?}");
        // The consumer was reset too: long silence of the master, no EMCY 0x8130.
        e.tick(Duration::from_secs(5));
        assert!(
            e.take_output().all(|f| f.id != 0x081),
            "{cmd:?}: no heartbeat-loss EMCY"
        );
    }
}

#[test]
fn heartbeat_producer_default_is_configurable() {
    let cfg = CanBusConfig::dual_v_default();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.heartbeat_producer_default_ms = 50;
    let mut e = emu_with(ecfg);
    let r = request(
        &mut e,
        2,
        SdoRequest::Upload {
            index: 0x1017,
            sub: 0,
        },
    );
    assert!(matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == 50));
    e.tick(Duration::from_millis(60));
    let out: Vec<CanFrame> = e.take_output().collect();
    assert!(out.contains(&heartbeat::encode(3, NmtState::PreOperational)));
}

#[test]
fn start_offsets_shift_position_actual() {
    let cfg = CanBusConfig::dual_v_default();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.start_offset_increments = [1000, 0, 0, -7];
    let mut e = Emulator::new(ecfg, DoubleIntegrator::new(0.001));
    e.power_on(Duration::ZERO);
    e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
    e.handle_frame(Duration::ZERO, &crate::can::frame::sync_frame());
    e.take_output().for_each(drop);
    let pos = |e: &mut Emulator<DoubleIntegrator>, node| match request(
        e,
        node,
        SdoRequest::Upload {
            index: 0x6064,
            sub: 0,
        },
    ) {
        SdoResponse::Upload { data, .. } => data.as_i32(),
        other => panic!("{other:?}"),
    };
    assert_eq!(pos(&mut e, 1), 1000);
    assert_eq!(pos(&mut e, 2), 0);
    assert_eq!(pos(&mut e, 4), -7);
}

#[test]
fn short_rpdo_is_not_processed_and_reported() {
    let mut e = emu();
    e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
    // Default RPDO1 maps the controlword (2 bytes); send 1.
    e.handle_frame(Duration::ZERO, &CanFrame::new(0x201, &[0x06]).unwrap());
    let out: Vec<CanFrame> = e.take_output().collect();
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].id, 0x081);
    assert_eq!(&out[0].payload()[..2], &[0x10, 0x82]);
    // With transmission type 1 a correct one is latched and actuated at SYNC.
    assert_eq!(abort_code(write(&mut e, 0x1400, 2, SdoData::u8(1))), None);
    e.handle_frame(
        Duration::ZERO,
        &CanFrame::new(0x201, &[0x06, 0x00]).unwrap(),
    );
    assert_eq!(e.drive_state(0), Some(State::SwitchOnDisabled));
    e.handle_frame(Duration::ZERO, &crate::can::frame::sync_frame());
    assert_eq!(e.drive_state(0), Some(State::ReadyToSwitchOn));
    assert_eq!(e.stats().syncs, 1);
    assert_eq!(e.plant().steps, 1);
}

#[test]
fn dummy_mapping_and_broadcast_rpdo() {
    let mut e = emu();
    // 0x0002..0x0007 answer their length in bits.
    for (index, bits) in [(0x0002u16, 8u32), (0x0003, 16), (0x0004, 32), (0x0007, 32)] {
        let r = upload(&mut e, index, 0);
        assert!(
            matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == bits),
            "{index:04X}: {r:?}"
        );
    }
    assert_eq!(
        abort_code(write(&mut e, 0x0003, 0, SdoData::u32(16))),
        Some(0x0601_0002)
    );
    // Map RPDO1 of every node on the shared id 0x200: own torque, dummies elsewhere.
    for node in 1..=4u8 {
        let axis = usize::from(node) - 1;
        let mut w = Vec::new();
        pdo::configuration_writes_with_cob_id(
            PdoKind::Rpdo,
            1,
            0x200,
            pdo::broadcast_torque_mapping(axis, AXES).as_ref(),
            &mut w,
        );
        for s in w {
            let r = request(
                &mut e,
                node,
                SdoRequest::Download {
                    index: s.index,
                    sub: s.sub,
                    data: s.data,
                },
            );
            assert_eq!(abort_code(r), None, "node {node}: {s:?}");
        }
    }
    // Dummies are refused in TPDOs.
    assert_eq!(
        abort_code(write(&mut e, 0x1800, 1, SdoData::u32(0xC000_0181))),
        None
    );
    assert_eq!(abort_code(write(&mut e, 0x1A00, 0, SdoData::u8(0))), None);
    assert_eq!(
        abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x0003_0010))),
        Some(0x0604_0041)
    );
    e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
    e.take_output().for_each(drop);
    let (d, n) = pdo::pack_torques(&[11i16, -22, 33, -44]);
    e.handle_frame(Duration::ZERO, &CanFrame::from_parts(0x200, n, d));
    e.handle_frame(Duration::ZERO, &crate::can::frame::sync_frame());
    assert_eq!(
        e.nodes.map(|n| n.values.target_torque),
        [11, -22, 33, -44],
        "each drive its own torque"
    );
    assert_eq!(
        e.take_output().filter(|f| f.id >> 7 == 1).count(),
        0,
        "no EMCY"
    );
}

#[test]
fn fault_commands_parse() {
    assert_eq!(
        FaultCommand::parse("emcy 2 0x2310"),
        Ok(FaultCommand::Emcy {
            node: 2,
            code: 0x2310
        })
    );
    assert_eq!(
        FaultCommand::parse("  silent 3 "),
        Ok(FaultCommand::Silent { node: 3 })
    );
    assert_eq!(
        FaultCommand::parse("resume 0x03"),
        Ok(FaultCommand::Resume { node: 3 })
    );
    assert_eq!(FaultCommand::parse("bus-off"), Ok(FaultCommand::BusOff));
    assert_eq!(FaultCommand::parse("bus-on"), Ok(FaultCommand::BusOn));
    assert_eq!(
        FaultCommand::parse("raw 181 3702"),
        Ok(FaultCommand::Raw(
            CanFrame::new(0x181, &[0x37, 0x02]).unwrap()
        ))
    );
    assert_eq!(
        FaultCommand::parse("raw 80"),
        Ok(FaultCommand::Raw(CanFrame::new(0x80, &[]).unwrap()))
    );
    assert!(FaultCommand::parse("emcy 0 1").is_err());
    assert!(FaultCommand::parse("emcy 2 0x12345").is_err());
    assert!(FaultCommand::parse("silent").is_err());
    assert!(FaultCommand::parse("silent 2 3").is_err());
    assert!(FaultCommand::parse("raw 800 00").is_err());
    assert!(FaultCommand::parse("raw 181 123").is_err());
    assert!(FaultCommand::parse("explode").is_err());
    assert!(FaultCommand::parse("").is_err());
}

proptest! {
    #[test]
    fn handle_any_frames(frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8)), 0..64)) {
        let mut e = emu();
        e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
        for (i, (id, data)) in frames.iter().enumerate() {
            let f = CanFrame::new(*id, data).unwrap();
            e.handle_frame(Duration::from_millis(i as u64), &f);
            e.tick(Duration::from_millis(i as u64));
            e.take_output().for_each(drop);
        }
    }

    #[test]
    fn parse_any_line(s in "\\PC{0,40}") {
        let _ = FaultCommand::parse(&s);
    }
}
