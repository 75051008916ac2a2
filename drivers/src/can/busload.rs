//! Bus time of the cyclic traffic on classic CAN 2.0A (ISO 11898-1 frame format, 11-bit
//! id), for checking a configuration against a control rate before the bus is touched.
//!
//! A data frame with `s` payload bytes takes `47 + 8 s` bits without stuffing
//! (start of frame, arbitration, control, data, CRC, ACK, end of frame and the 3-bit
//! interframe space) and at most `47 + 8 s + ⌊(34 + 8 s − 1) / 4⌋` bits with worst-case
//! bit stuffing (one stuff bit per 4 bits of the 34 + 8 s stuffed bits after the first).
//! One control cycle is SYNC (0 bytes), one RPDO per mapped RPDO per node and one TPDO
//! per mapped TPDO per node. vcan has no bit timing: these numbers are for the real bus.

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
}
