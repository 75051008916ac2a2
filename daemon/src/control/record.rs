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
    /// torques to 1e-6 N·m.
    pub fn write_csv(&self, out: &mut dyn Write, realtime: bool) -> io::Result<()> {
        if realtime {
            write!(out, "{},", self.cycle)?;
        }
        write!(out, "{:.6}", self.t_s)?;
        for v in self
            .pose
            .iter()
            .chain(&self.pose_desired)
            .chain(&self.q_rad)
            .chain(&self.q_desired_rad)
        {
            write!(out, ",{v:.9}")?;
        }
        for v in &self.tau_nm {
            write!(out, ",{v:.6}")?;
        }
        write!(out, ",{:.6},{:.8}", self.theta_hat[0], self.theta_hat[1])?;
        if realtime {
            write!(
                out,
                ",{},{},{:.2},{:.2}",
                self.state, self.fault, self.wake_latency_us, self.compute_us
            )?;
        }
        writeln!(out)
    }
}
