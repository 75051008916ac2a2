//! Bus time of the cyclic traffic on classic CAN 2.0A (ISO 11898-1 frame format, 11-bit
//! id), for checking a configuration against a control rate before the bus is touched.
//!
//! A data frame with `s` payload bytes takes `47 + 8 s` bits without stuffing
//! (start of frame, arbitration, control, data, CRC, ACK, end of frame and the 3-bit
//! interframe space) and at most `47 + 8 s + ⌊(34 + 8 s − 1) / 4⌋` bits with worst-case
//! bit stuffing (one stuff bit per 4 bits of the 34 + 8 s stuffed bits after the first).
//! One control cycle is SYNC (0 bytes), one RPDO per mapped RPDO per node and one TPDO
//! per mapped TPDO per node. vcan has no bit timing: these numbers are for the real bus.
//!
//! Two cycle layouts ([`CycleProfile`]):
//! - *per-node*: SYNC, then per node its RPDOs (controlword + target torque) and TPDOs;
//!   every cycle is the same.
//! - *broadcast-torque*: SYNC, one RPDO carrying every node's target torque (2 bytes per
//!   node, each drive skipping the others' bytes with dummy entries), the TPDOs; a node's
//!   2-byte controlword RPDO only when it changes, and at most one unchanged controlword
//!   refreshed per cycle, each node's at least every `refresh_cycles` cycles. The load
//!   limit applies to the mean over cycles (steady state plus the refreshes); the busiest
//!   cycle (every controlword changing at once) must still fit in one period.

use std::time::Duration;

/// Nominal frame length (no stuff bits) of an 11-bit data frame with `bytes` of data.
pub const fn frame_bits_nominal(bytes: u8) -> u32 {
    let s = if bytes > 8 { 8 } else { bytes } as u32;
    47 + 8 * s
}

/// Worst-case frame length (maximum bit stuffing) of an 11-bit data frame.
pub const fn frame_bits_worst(bytes: u8) -> u32 {
    let s = if bytes > 8 { 8 } else { bytes } as u32;
    47 + 8 * s + (34 + 8 * s - 1) / 4
}

/// Bits on the bus for one control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleBits {
    /// Number of frames.
    pub frames: u32,
    /// Without stuff bits.
    pub nominal: u32,
    /// With worst-case stuffing.
    pub worst: u32,
}

impl CycleBits {
    /// Add one frame of `bytes` payload.
    pub const fn plus_frame(self, bytes: u8) -> Self {
        Self {
            frames: self.frames + 1,
            nominal: self.nominal + frame_bits_nominal(bytes),
            worst: self.worst + frame_bits_worst(bytes),
        }
    }

    /// One cycle of `nodes` drives: a SYNC, then for each node one frame per entry of
    /// `rpdo_bytes` and of `tpdo_bytes` (payload sizes of the enabled PDOs).
    pub fn cycle(nodes: u32, rpdo_bytes: &[u8], tpdo_bytes: &[u8]) -> Self {
        let mut c = Self::default().plus_frame(0);
        for _ in 0..nodes {
            for &b in rpdo_bytes.iter().chain(tpdo_bytes) {
                c = c.plus_frame(b);
            }
        }
        c
    }
}

/// The bus time of a cycle layout: the cycle of steady state, the busiest cycle, and the
/// mean over cycles that the load limit applies to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleProfile {
    /// A cycle in steady state (per-node: every cycle; broadcast-torque: no controlword).
    pub steady: CycleBits,
    /// A cycle that also refreshes one controlword (broadcast-torque; = `steady` else).
    pub refresh: CycleBits,
    /// The busiest cycle (broadcast-torque: every node's controlword changes at once).
    pub busiest: CycleBits,
    /// Mean frames per cycle.
    pub mean_frames: f64,
    /// Mean bits per cycle without stuffing.
    pub mean_nominal: f64,
    /// Mean bits per cycle with worst-case stuffing (what the load limit is checked on).
    pub mean_worst: f64,
}

impl CycleProfile {
    /// Per-node layout: every cycle is [`CycleBits::cycle`].
    pub fn per_node(nodes: u32, rpdo_bytes: &[u8], tpdo_bytes: &[u8]) -> Self {
        let c = CycleBits::cycle(nodes, rpdo_bytes, tpdo_bytes);
        Self {
            steady: c,
            refresh: c,
            busiest: c,
            mean_frames: f64::from(c.frames),
            mean_nominal: f64::from(c.nominal),
            mean_worst: f64::from(c.worst),
        }
    }

    /// Broadcast-torque layout: SYNC + one RPDO of `2 × nodes` bytes + the TPDOs of every
    /// node; a controlword frame (`controlword_bytes`) per changed controlword, and each
    /// node's refreshed once per `refresh_cycles` cycles (at most one per cycle).
    pub fn broadcast_torque(
        nodes: u32,
        tpdo_bytes: &[u8],
        controlword_bytes: u8,
        refresh_cycles: u32,
    ) -> Self {
        let torque_bytes = u8::try_from(2 * nodes).unwrap_or(u8::MAX);
        let mut steady = CycleBits::default().plus_frame(0).plus_frame(torque_bytes);
        for _ in 0..nodes {
            for &b in tpdo_bytes {
                steady = steady.plus_frame(b);
            }
        }
        let refresh = steady.plus_frame(controlword_bytes);
        let mut busiest = steady;
        for _ in 0..nodes {
            busiest = busiest.plus_frame(controlword_bytes);
        }
        // Each node's controlword once per `refresh_cycles` cycles on average.
        let per_cycle = f64::from(nodes) / f64::from(refresh_cycles.max(1));
        Self {
            steady,
            refresh,
            busiest,
            mean_frames: f64::from(steady.frames) + per_cycle,
            mean_nominal: f64::from(steady.nominal)
                + per_cycle * f64::from(frame_bits_nominal(controlword_bytes)),
            mean_worst: f64::from(steady.worst)
                + per_cycle * f64::from(frame_bits_worst(controlword_bytes)),
        }
    }

    /// Highest rate (Hz) at which the mean worst-case load stays within `max_load` and
    /// the busiest cycle fits in one period.
    pub fn max_rate_hz(&self, bitrate_bps: u32, max_load: f64) -> f64 {
        let by_load = if self.mean_worst <= 0.0 {
            f64::INFINITY
        } else {
            max_load.max(0.0) * f64::from(bitrate_bps) / self.mean_worst
        };
        by_load.min(max_rate_hz(self.busiest.worst, bitrate_bps, 1.0))
    }

    /// Time and load at `rate_hz`: the times are those of the steady-state cycle (worst:
    /// with worst-case stuffing), the loads are the means over cycles.
    pub fn bus_load(&self, rate_hz: f64, bitrate_bps: u32) -> BusLoad {
        let bps = f64::from(bitrate_bps.max(1));
        BusLoad {
            rate_hz,
            nominal_time: bus_time(self.steady.nominal, bitrate_bps),
            worst_time: bus_time(self.steady.worst, bitrate_bps),
            nominal_load: self.mean_nominal * rate_hz / bps,
            worst_load: self.mean_worst * rate_hz / bps,
        }
    }

    /// Bus time of the busiest cycle with worst-case stuffing.
    pub fn busiest_time(&self, bitrate_bps: u32) -> Duration {
        bus_time(self.busiest.worst, bitrate_bps)
    }
}

/// Bus time and load of one cycle at one rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusLoad {
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Bus time per cycle without stuffing.
    pub nominal_time: Duration,
    /// Bus time per cycle with worst-case stuffing.
    pub worst_time: Duration,
    /// Fraction of the bus used without stuffing.
    pub nominal_load: f64,
    /// Fraction of the bus used with worst-case stuffing.
    pub worst_load: f64,
}

/// Time to transmit `bits` at `bitrate_bps`.
pub fn bus_time(bits: u32, bitrate_bps: u32) -> Duration {
    if bitrate_bps == 0 {
        return Duration::MAX;
    }
    Duration::from_nanos(u64::from(bits) * 1_000_000_000 / u64::from(bitrate_bps))
}

/// Load of a cycle of `bits` repeated at `rate_hz` on a bus of `bitrate_bps`.
pub fn load(bits: u32, rate_hz: f64, bitrate_bps: u32) -> f64 {
    f64::from(bits) * rate_hz / f64::from(bitrate_bps.max(1))
}

/// Time and load of `cycle` at `rate_hz`.
pub fn bus_load(cycle: CycleBits, rate_hz: f64, bitrate_bps: u32) -> BusLoad {
    BusLoad {
        rate_hz,
        nominal_time: bus_time(cycle.nominal, bitrate_bps),
        worst_time: bus_time(cycle.worst, bitrate_bps),
        nominal_load: load(cycle.nominal, rate_hz, bitrate_bps),
        worst_load: load(cycle.worst, rate_hz, bitrate_bps),
    }
}

/// Highest control rate (Hz) at which a cycle of `bits` keeps the load at or below
/// `max_load` (a fraction, e.g. 0.6). Use the worst-case bits for a guarantee.
pub fn max_rate_hz(bits: u32, bitrate_bps: u32, max_load: f64) -> f64 {
    if bits == 0 {
        return f64::INFINITY;
    }
    max_load.max(0.0) * f64::from(bitrate_bps) / f64::from(bits)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_table_of_the_notes() {
        for (bytes, nominal, worst) in [(0, 47, 55), (4, 79, 95), (6, 95, 115), (8, 111, 135)] {
            assert_eq!(frame_bits_nominal(bytes), nominal, "{bytes} B nominal");
            assert_eq!(frame_bits_worst(bytes), worst, "{bytes} B worst");
        }
        assert_eq!(frame_bits_worst(200), 135, "clamped to 8 bytes");
    }

    #[test]
    fn cycle_of_the_notes() {
        // SYNC + 4 × 4-byte RPDO + 4 × 8-byte TPDO at 1 Mbit/s: 807 µs / 975 µs.
        let c = CycleBits::cycle(4, &[4], &[8]);
        assert_eq!(c.frames, 9);
        assert_eq!((c.nominal, c.worst), (807, 975));
        let l = bus_load(c, 1000.0, 1_000_000);
        assert_eq!(l.nominal_time, Duration::from_micros(807));
        assert_eq!(l.worst_time, Duration::from_micros(975));
        assert!((l.worst_load - 0.975).abs() < 1e-12);
        // "tops out near 1 kHz at 100 % bus load".
        let r = max_rate_hz(c.worst, 1_000_000, 1.0);
        assert!((r - 1025.64).abs() < 0.01, "{r}");
        assert_eq!(max_rate_hz(0, 1, 1.0), f64::INFINITY);
        assert_eq!(bus_time(1, 0), Duration::MAX);
    }

    /// The shipped per-node layout by hand: SYNC 55 + 4 × (4 B RPDO 95 + 6 B TPDO 115)
    /// = 895 bits worst case (743 nominal); 60 % of 1 Mbit/s / 895 = 670.4 Hz.
    #[test]
    fn per_node_profile_by_hand() {
        let p = CycleProfile::per_node(4, &[4], &[6]);
        assert_eq!(p.steady, p.busiest);
        assert_eq!(p.steady.frames, 9);
        assert_eq!(
            (p.steady.nominal, p.steady.worst),
            (47 + 4 * (79 + 95), 895)
        );
        assert_eq!(p.mean_worst, 895.0);
        let r = p.max_rate_hz(1_000_000, 0.6);
        assert!(
            (r - 600_000.0 / 895.0).abs() < 1e-9 && r.floor() == 670.0,
            "{r}"
        );
        let l = p.bus_load(1000.0, 1_000_000);
        assert_eq!(l.worst_time, Duration::from_micros(895));
        assert!((l.worst_load - 0.895).abs() < 1e-12);
    }

    /// Broadcast-torque by hand, 4 nodes, 6-byte TPDOs, controlword refreshed every 100
    /// cycles: steady SYNC 55 + 8 B torque 135 + 4 × 115 = 650 bits worst (47 + 111 +
    /// 4 × 95 = 538 nominal), 6 frames; a 2-byte controlword is 63 / 75 bits; mean
    /// 650 + 4/100 × 75 = 653 bits → 60 % of 1 Mbit/s fits 918.8 Hz; the busiest cycle
    /// (4 controlwords) 650 + 300 = 950 bits, 10 frames, 950 µs.
    #[test]
    fn broadcast_profile_by_hand() {
        assert_eq!((frame_bits_nominal(2), frame_bits_worst(2)), (63, 75));
        let p = CycleProfile::broadcast_torque(4, &[6], 2, 100);
        assert_eq!(p.steady.frames, 6);
        assert_eq!((p.steady.nominal, p.steady.worst), (538, 650));
        assert_eq!((p.refresh.frames, p.refresh.worst), (7, 725));
        assert_eq!((p.busiest.frames, p.busiest.worst), (10, 950));
        assert!((p.mean_worst - 653.0).abs() < 1e-12);
        assert!((p.mean_nominal - (538.0 + 0.04 * 63.0)).abs() < 1e-12);
        assert!((p.mean_frames - 6.04).abs() < 1e-12);
        let r = p.max_rate_hz(1_000_000, 0.6);
        assert!(
            (r - 600_000.0 / 653.0).abs() < 1e-9 && r.floor() == 918.0,
            "{r}"
        );
        let l = p.bus_load(1000.0, 1_000_000);
        assert_eq!(l.worst_time, Duration::from_micros(650));
        assert!((l.worst_load - 0.653).abs() < 1e-12, "1 kHz: 65.3 % > 60 %");
        let l = p.bus_load(900.0, 1_000_000);
        assert!((l.worst_load - 0.5877).abs() < 1e-12, "900 Hz: 58.8 %");
        assert_eq!(p.busiest_time(1_000_000), Duration::from_micros(950));
        // At 100 % load the busiest cycle bounds the rate: 1 / 950 µs = 1052.6 Hz.
        let r = p.max_rate_hz(1_000_000, 1.0);
        assert!((r - 1_000_000.0 / 950.0).abs() < 1e-9, "{r}");
    }
}
