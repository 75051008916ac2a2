//! CPU cost of one CAN master cycle (`read` + `write` for four drives): PDO encoding and
//! decoding, statusword judgement, counters, frame handling. No socket: the bus is in
//! memory and answers SYNC at once, so the numbers are the master's own work, not bus
//! time (see `busload` for that).
//!
//! - `pure_encode_decode`: 4 RPDO encodes + 4 TPDO decodes + 4 statusword decodes and the
//!   unit conversions, the protocol functions alone.
//! - `master_read_write_scripted`: `CanMaster::read` + `write` over a bus that answers
//!   each SYNC with four pre-built TPDOs (bring-up done against the emulator first).
//! - `master_plus_emulator_inline`: the same cycle with the emulator answering inline
//!   (its SYNC work and plant step included).

use std::collections::VecDeque;
use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use dualv_drivers::can::bus::{BusError, CanBus};
use dualv_drivers::can::cia402::State;
use dualv_drivers::can::frame::{COB_SYNC, CanFrame};
use dualv_drivers::can::pdo::{MappedObject, PdoKind, PdoMapping, PdoValues};
use dualv_drivers::can::{CanBusConfig, CanMaster, EmulatedPlant, Emulator, EmulatorConfig};
use dualv_drivers::{AXES, Drive};

struct Still;

impl EmulatedPlant for Still {
    fn apply_torque_and_step(&mut self, _torque_nm: [f64; AXES]) {}
    fn joint_positions_rad(&self) -> [f64; AXES] {
        [0.1, -0.2, 0.3, -0.4]
    }
}

/// The emulator called inline from `send`; optionally a scripted SYNC answer instead.
struct InlineBus {
    emu: Emulator<Still>,
    queue: VecDeque<CanFrame>,
    t0: Instant,
    scripted: Option<[CanFrame; AXES]>,
}

impl CanBus for InlineBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        match &self.scripted {
            Some(answer) => {
                if f.id == COB_SYNC {
                    self.queue.extend(answer.iter().copied());
                }
            }
            None => {
                self.emu.handle_frame(self.t0.elapsed(), f);
                self.queue.extend(self.emu.take_output());
            }
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        if self.queue.is_empty() && self.scripted.is_none() {
            self.emu.tick(self.t0.elapsed());
            self.queue.extend(self.emu.take_output());
            if self.queue.is_empty() && !timeout.is_zero() {
                std::thread::sleep(timeout.min(Duration::from_micros(50)));
            }
        }
        Ok(self.queue.pop_front())
    }
}

fn enabled_master(scripted: bool) -> CanMaster<InlineBus> {
    let cfg = CanBusConfig::dual_v_default();
    let bus = InlineBus {
        emu: Emulator::new(EmulatorConfig::from(&cfg), Still),
        queue: VecDeque::with_capacity(256),
        t0: Instant::now(),
        scripted: None,
    };
    let mut m = CanMaster::new(bus, cfg).expect("default config is valid");
    m.bus_mut().emu.power_on(Duration::ZERO);
    m.enable().expect("bring-up against the inline emulator");
    if scripted {
        let tpdo = |node: u16, pos: i32| {
            let p = pos.to_le_bytes();
            CanFrame::new(0x180 + node, &[0x37, 0x02, p[0], p[1], p[2], p[3]]).expect("valid TPDO")
        };
        m.bus_mut().scripted = Some([tpdo(1, 1000), tpdo(2, -2000), tpdo(3, 3000), tpdo(4, -4000)]);
        m.bus_mut().queue.clear();
    }
    m
}

fn benches(c: &mut Criterion) {
    let rpdo = PdoMapping::new(
        PdoKind::Rpdo,
        &[MappedObject::CONTROLWORD, MappedObject::TARGET_TORQUE],
    )
    .expect("valid mapping");
    let tpdo = PdoMapping::new(
        PdoKind::Tpdo,
        &[MappedObject::STATUSWORD, MappedObject::POSITION_ACTUAL],
    )
    .expect("valid mapping");
    let frames: [[u8; 6]; AXES] = [
        [0x37, 0x02, 0x10, 0x00, 0x00, 0x00],
        [0x37, 0x02, 0x20, 0x00, 0x01, 0x00],
        [0x37, 0x02, 0x30, 0xFF, 0xFF, 0xFF],
        [0x37, 0x02, 0x40, 0x00, 0x10, 0x00],
    ];
    c.bench_function("can_cycle/pure_encode_decode", |b| {
        let mut values = [PdoValues::default(); AXES];
        b.iter(|| {
            let torque: [f64; AXES] = black_box([1.5, -2.5, 0.25, 7.0]);
            let mut out = [([0u8; 8], 0usize); AXES];
            for i in 0..AXES {
                values[i].controlword = 0x000F;
                values[i].target_torque = (torque[i] * 1.0e6 / 127_000.0).round() as i16;
                out[i] = rpdo.encode(&values[i]);
            }
            let mut q = [0.0; AXES];
            for i in 0..AXES {
                let _ = tpdo.decode(black_box(&frames[i]), &mut values[i]);
                let ok =
                    State::from_statusword(values[i].statusword) == Some(State::OperationEnabled);
                q[i] = f64::from(values[i].position_actual) * std::f64::consts::TAU
                    / f64::from(1u32 << 20);
                black_box(ok);
            }
            black_box((out, q))
        });
    });

    let mut m = enabled_master(true);
    c.bench_function("can_cycle/master_read_write_scripted", |b| {
        b.iter(|| {
            let fb = m.read().expect("scripted TPDOs arrive");
            m.write(black_box(&[1.5, -2.5, 0.25, 7.0])).expect("write");
            black_box(fb)
        });
    });
    let k = m.counters();
    eprintln!(
        "scripted: {} cycles, {} TPDOs, {} late, {} incomplete node-cycles",
        k.cycles,
        k.tpdo_received,
        k.tpdo_late,
        k.tpdo_missed.iter().sum::<u64>()
    );

    let mut m = enabled_master(false);
    c.bench_function("can_cycle/master_plus_emulator_inline", |b| {
        b.iter(|| {
            let fb = m.read().expect("emulated TPDOs arrive");
            m.write(black_box(&[0.0; AXES])).expect("write");
            black_box(fb)
        });
    });
}

criterion_group!(can_cycle, benches);
criterion_main!(can_cycle);
