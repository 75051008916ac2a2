//! The CAN master's cyclic `read` / `write` allocate nothing, in both cycle layouts
//! (master against the emulator over an in-memory bus; only the control thread's
//! allocations are counted).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dualv_drivers::can::{
    BroadcastTorque, CanBusConfig, CanMaster, CycleLayout, EmulatedPlant, Emulator, EmulatorConfig,
    MemoryBus,
};
use dualv_drivers::{AXES, Drive};

use dualv_testkit::alloc;

dualv_testkit::counting_allocator!();

/// The counter slot of the thread running the master (one test per binary).
const SLOT: usize = 1;

struct Still;

impl EmulatedPlant for Still {
    fn apply_torque_and_step(&mut self, _torque_nm: [f64; AXES]) {}
    fn joint_positions_rad(&self) -> [f64; AXES] {
        [0.0; AXES]
    }
}

fn cycles_allocate(layout: CycleLayout) -> u64 {
    let mut cfg = CanBusConfig::dual_v_default();
    cfg.interface = "mem".to_owned();
    cfg.sync_timeout = Duration::from_millis(50);
    cfg.sdo_timeout = Duration::from_millis(500);
    cfg.bringup_period = Duration::from_millis(1);
    cfg.cycle_layout = layout;
    let (a, mut b) = MemoryBus::pair();
    let mut emu = Emulator::new(EmulatorConfig::from(&cfg), Still);
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    let emu_thread = std::thread::spawn(move || emu.run(&mut b, &stop2).map(|_| ()));
    let mut m = CanMaster::new(a, cfg).expect("valid configuration");
    m.enable().expect("bring-up");
    // Warm up (first waits, queues), then count 300 cycles, through a refresh period.
    for _ in 0..50 {
        m.read().expect("read");
        m.write(&[0.5, -0.5, 1.0, -1.0]).expect("write");
    }
    alloc::reset(SLOT);
    alloc::count_on(SLOT);
    for i in 0..300 {
        m.read().expect("read");
        let t = f64::from(i % 7) * 0.1;
        m.write(&[t, -t, 2.0 * t, -2.0 * t]).expect("write");
    }
    alloc::count_off();
    let n = alloc::allocations(SLOT);
    m.disable().expect("disable");
    stop.store(true, Ordering::Relaxed);
    let _ = emu_thread.join();
    n
}

#[test]
fn the_cyclic_exchange_allocates_nothing_in_either_layout() {
    // The counter counts.
    alloc::reset(SLOT);
    alloc::count_on(SLOT);
    let v = std::hint::black_box(vec![1u8; 64]);
    alloc::count_off();
    drop(v);
    assert!(alloc::allocations(SLOT) >= 1);
    assert_eq!(cycles_allocate(CycleLayout::PerNode), 0, "per-node");
    let broadcast = CycleLayout::BroadcastTorque(BroadcastTorque {
        controlword_refresh_cycles: 10,
        ..BroadcastTorque::default()
    });
    assert_eq!(cycles_allocate(broadcast), 0, "broadcast-torque");
}
