//! The fixed-size telemetry record (one per logged cycle) and its CSV form, formatted
//! off the control thread (as copper-rs does: binary records in the loop, text offline).
//! The CSV keeps its historical columns; the fields it lacks (the law's parts, the law and
//! gain set, overruns) reach the MCAP recordings and the live stream (`crate::telemetry`).

use std::io::{self, Write};

/// One cycle as logged. `Copy` and heap-free so the control thread can push it into a ring.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TelemetryRecord {
    pub cycle: u64,
    pub t_s: f64,
    /// Measured pose (FK of the measured joints): x (m), y (m), θ (rad).
    pub pose: [f64; 3],
    pub pose_desired: [f64; 3],
    pub q_rad: [f64; 4],
    pub q_desired_rad: [f64; 4],
    /// Commanded torque (after the clamp and the start/stop ramp), N·m.
    pub tau_nm: [f64; 4],
    /// The law's RISE feedback part, N·m (before the clamp and the ramp; live/MCAP only).
    pub tau_rise_nm: [f64; 4],
    /// The law's model-based feedforward part, N·m (as `tau_rise_nm`).
    pub tau_ff_nm: [f64; 4],
    /// [m̂_tp (kg), Î_tp (kg·m²)].
    pub theta_hat: [f64; 2],
    /// `RunState` as u8 (see the daemon's state machine; 0 in offline runs).
    pub state: u8,
    /// `FaultReason::code()`, 0 = none.
    pub fault: u8,
    /// The law, as its index in `LawKind::ALL`.
    pub law: u8,
    /// The gain set, as its index in the configuration's sorted `[gains.*]` names.
    pub gain_set: u8,
    /// Cycles that overran their deadline since the start (0 offline).
    pub overruns: u32,
    pub wake_latency_us: f32,
    pub compute_us: f32,
}

/// Columns every telemetry file has, in order.
pub const BASE_COLUMNS: &str = "t_s,x_m,y_m,theta_rad,xd_m,yd_m,thetad_rad,q1_rad,q2_rad,q3_rad,q4_rad,qd1_rad,qd2_rad,qd3_rad,qd4_rad,tau1_nm,tau2_nm,tau3_nm,tau4_nm,m_tp_hat,i_tp_hat";
/// Extra columns of the real-time loop.
pub const RT_COLUMNS: &str = "state,fault,wake_latency_us,compute_us";

impl TelemetryRecord {
    pub fn write_header(out: &mut dyn Write, realtime: bool) -> io::Result<()> {
        if realtime {
            writeln!(out, "cycle,{BASE_COLUMNS},{RT_COLUMNS}")
        } else {
            writeln!(out, "{BASE_COLUMNS}")
        }
    }

    /// One CSV row. Positions with 9 significant digits after the point (nm, nrad),
    /// torques to 1e-6 N·m. The row is formatted into a stack buffer and written at once;
    /// the text is exactly `format!("{v:.N}")`'s (see [`FixedRow`]).
    pub fn write_csv(&self, out: &mut dyn Write, realtime: bool) -> io::Result<()> {
        let mut row = FixedRow::new(out);
        if realtime {
            row.unsigned(self.cycle)?;
            row.byte(b',')?;
        }
        row.fixed(self.t_s, 6)?;
        for v in self
            .pose
            .iter()
            .chain(&self.pose_desired)
            .chain(&self.q_rad)
            .chain(&self.q_desired_rad)
        {
            row.byte(b',')?;
            row.fixed(*v, 9)?;
        }
        for v in &self.tau_nm {
            row.byte(b',')?;
            row.fixed(*v, 6)?;
        }
        row.byte(b',')?;
        row.fixed(self.theta_hat[0], 6)?;
        row.byte(b',')?;
        row.fixed(self.theta_hat[1], 8)?;
        if realtime {
            row.byte(b',')?;
            row.unsigned(self.state.into())?;
            row.byte(b',')?;
            row.unsigned(self.fault.into())?;
            // `{:.2}` of an f32 prints its exact value, which its f64 widening keeps.
            row.byte(b',')?;
            row.fixed(f64::from(self.wake_latency_us), 2)?;
            row.byte(b',')?;
            row.fixed(f64::from(self.compute_us), 2)?;
        }
        row.byte(b'\n')?;
        row.flush()
    }
}

/// A CSV row built in a stack buffer (no allocation, one `write_all` per row).
///
/// `fixed(v, d)` prints what `format!("{v:.d$}")` prints: `|v|·10^d` is rounded to an
/// integer whose digits are written out. The product carries at most half an ulp of
/// error, so the rounding is the correct one unless the product lies within that error
/// of a half-integer; then, and for non-finite or large values, the standard formatter
/// writes the number (the test compares both on millions of values).
struct FixedRow<'a> {
    out: &'a mut dyn Write,
    buf: [u8; 512],
    len: usize,
}

/// `10^d` for the decimals the rows use.
const POW10: [u64; 10] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
];

/// Above this, `|v|·10^d` leaves the range where an f64 holds every integer exactly.
const FIXED_FAST_LIMIT: f64 = (1u64 << 52) as f64;

impl<'a> FixedRow<'a> {
    fn new(out: &'a mut dyn Write) -> Self {
        Self {
            out,
            buf: [0; 512],
            len: 0,
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        self.out.write_all(&self.buf[..self.len])?;
        self.len = 0;
        Ok(())
    }

    /// Room for `n` more bytes, flushing first if needed.
    fn reserve(&mut self, n: usize) -> io::Result<()> {
        if self.len + n > self.buf.len() {
            self.flush()?;
        }
        Ok(())
    }

    fn byte(&mut self, b: u8) -> io::Result<()> {
        self.reserve(1)?;
        self.buf[self.len] = b;
        self.len += 1;
        Ok(())
    }

    /// Decimal digits of `n`, zero-padded to at least `width`.
    fn digits(&mut self, mut n: u64, width: usize) -> io::Result<()> {
        let mut tmp = [0u8; 20];
        let mut i = tmp.len();
        while n > 0 || tmp.len() - i < width.max(1) {
            i -= 1;
            tmp[i] = b'0' + (n % 10) as u8;
            n /= 10;
        }
        let part = &tmp[i..];
        self.reserve(part.len())?;
        self.buf[self.len..self.len + part.len()].copy_from_slice(part);
        self.len += part.len();
        Ok(())
    }

    fn unsigned(&mut self, n: u64) -> io::Result<()> {
        self.digits(n, 1)
    }

    fn fixed(&mut self, v: f64, decimals: usize) -> io::Result<()> {
        let Some(&scale) = POW10.get(decimals) else {
            return self.standard(v, decimals);
        };
        let x = v.abs() * scale as f64;
        if !x.is_finite() || x >= FIXED_FAST_LIMIT {
            return self.standard(v, decimals);
        }
        let whole = x.floor();
        // Exact: x and its floor share the exponent range where subtraction is exact.
        let frac = x - whole;
        // |x − |v|·10^d| ≤ ½ ulp(x) ≤ x·2⁻⁵³: keep well clear of the half-integer.
        if (frac - 0.5).abs() <= x * 1e-15 {
            return self.standard(v, decimals);
        }
        let n = whole as u64 + u64::from(frac > 0.5);
        if v.is_sign_negative() {
            self.byte(b'-')?;
        }
        self.digits(n / scale, 1)?;
        if decimals > 0 {
            self.byte(b'.')?;
            self.digits(n % scale, decimals)?;
        }
        Ok(())
    }

    /// The standard formatter, for the values the fast path leaves alone.
    fn standard(&mut self, v: f64, decimals: usize) -> io::Result<()> {
        self.flush()?;
        write!(self.out, "{v:.decimals$}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row formatter against `format!` on many values of every magnitude the rows
    /// see (and beyond), ties, signed zeros and non-finite values.
    #[test]
    fn fixed_formatting_is_byte_identical_to_the_standard_formatter() {
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            2.5,
            0.125,
            -0.125,
            0.0000005,
            -0.0000005,
            0.0000000005,
            1e-300,
            -1e-300,
            4503599627.5,
            1e15,
            -1e20,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for _ in 0..1_000_000 {
            let bits = next();
            // Mantissa noise at magnitudes 1e-12 .. 1e6, both signs.
            let unit = (bits >> 11) as f64 / (1u64 << 53) as f64;
            let exponent = (next() % 19) as i32 - 12;
            let sign = if bits & 1 == 0 { 1.0 } else { -1.0 };
            values.push(sign * unit * 10f64.powi(exponent));
            // Values on and next to decimal half-points.
            let half = ((next() % 2_000_000) as f64 - 1_000_000.0 + 0.5) / 1e6;
            values.push(half);
            values.push(f64::from_bits(half.to_bits() + 1));
            values.push(f64::from_bits(half.to_bits().wrapping_sub(1)));
            values.push(f64::from(f32::from_bits(next() as u32 & 0x4FFF_FFFF)));
        }
        for v in values {
            for decimals in [0usize, 2, 6, 8, 9, 12] {
                let mut out = Vec::new();
                let mut row = FixedRow::new(&mut out);
                row.fixed(v, decimals).expect("vec");
                row.flush().expect("vec");
                assert_eq!(
                    String::from_utf8(out).expect("ascii"),
                    format!("{v:.decimals$}"),
                    "{v:e} with {decimals} decimals"
                );
            }
        }
    }

    #[test]
    fn a_row_equals_the_per_field_standard_formatting() {
        let r = TelemetryRecord {
            cycle: 12_345_678_901,
            t_s: 1.23456789,
            pose: [0.012345678912, -0.000000000049, 0.1],
            pose_desired: [-0.0, 1e-3, -2.5e-10],
            q_rad: [3.0, -3.1, 0.5, -1.0],
            q_desired_rad: [1.0 / 3.0, -2.0 / 3.0, 1e-9, -1e-9],
            tau_nm: [127.0, -127.0, 0.0000005, f64::NAN],
            theta_hat: [1.8, 0.0195],
            state: 3,
            fault: 0,
            wake_latency_us: 12.345,
            compute_us: f32::INFINITY,
            ..TelemetryRecord::default()
        };
        for realtime in [false, true] {
            let mut out = Vec::new();
            r.write_csv(&mut out, realtime).expect("vec");
            let mut expected = String::new();
            if realtime {
                expected += &format!("{},", r.cycle);
            }
            expected += &format!("{:.6}", r.t_s);
            for v in r
                .pose
                .iter()
                .chain(&r.pose_desired)
                .chain(&r.q_rad)
                .chain(&r.q_desired_rad)
            {
                expected += &format!(",{v:.9}");
            }
            for v in &r.tau_nm {
                expected += &format!(",{v:.6}");
            }
            expected += &format!(",{:.6},{:.8}", r.theta_hat[0], r.theta_hat[1]);
            if realtime {
                expected += &format!(
                    ",{},{},{:.2},{:.2}",
                    r.state, r.fault, r.wake_latency_us, r.compute_us
                );
            }
            expected.push('\n');
            assert_eq!(String::from_utf8(out).expect("ascii"), expected);
        }
    }
}
