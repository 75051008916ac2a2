//! Joint calibration of the CAN drives (`docs/can.md`, "Joint calibration"):
//! `dualvd calibrate`, and the start-up check of the redundant encoders that `run --drive
//! can` and `serve --drive can` make before any torque. Neither enables a drive: the
//! encoders are read with the master brought up to *ready to switch on* (controlword
//! shutdown, target torque 0 whatever is asked), see `drivers/src/can/calibration.rs`.

use std::path::{Path, PathBuf};

use dualv_config::Config;
use dualv_controller::{Kinematics, Pose};
use dualv_drivers::Drive;
use dualv_drivers::can::calibration::{self, Consistency, JointMap};
use dualv_drivers::can::{CanBus, CanMaster, SocketCanBus};

use crate::can_cmd::{bus_config, bus_load_summary, claim_bus};
use crate::setup;

/// Encoder samples averaged by the start-up check.
pub const STARTUP_SAMPLES: usize = 10;
/// `dualvd calibrate` refuses samples that spread over more increments than this: the
/// plate moved (or was not held) while it sampled.
pub const MAX_SPREAD_COUNTS: i64 = 64;

/// The tolerance of the start-up check: `limits.encoder_consistency_mm` (the same bound
/// the control loop's redundant-encoder check faults on).
pub fn tolerance_m(cfg: &Config) -> f64 {
    cfg.limits.encoder_consistency_mm / 1000.0
}

/// The redundant-encoder check on a master already brought up (Ready, torque off):
/// [`STARTUP_SAMPLES`] cycles averaged, FK, residual against the tolerance. `Err` is the
/// refusal, naming the residual and the offsets that look wrong. The master stays Ready.
pub fn startup_check<B: CanBus + Send>(
    master: &mut CanMaster<B>,
    kin: &Kinematics,
    tolerance_m: f64,
) -> Result<Consistency, String> {
    let period = master.config().bringup_period;
    let samples = calibration::sample_encoders(master, STARTUP_SAMPLES, period)
        .map_err(|e| format!("reading the encoders before enabling failed: {e}"))?;
    let map = JointMap::new(master.config());
    let c = calibration::check_consistency(kin, &samples.joints_rad(&map), tolerance_m);
    if c.ok() {
        tracing::info!("encoder check before enabling passed: {c}");
        Ok(c)
    } else {
        Err(format!(
            "refusing to enable the drives (no torque was applied): {c}"
        ))
    }
}

/// `dualvd run --drive can`, before the loop: bring the drives up (torque off), run
/// [`startup_check`], then stop them again (controlword 0, NMT stop); the loop's `enable`
/// brings them up afresh. `Err` (exit 2): nothing was enabled.
pub fn check_before_enable<B: CanBus + Send>(
    master: &mut CanMaster<B>,
    cfg: &Config,
) -> Result<(), String> {
    let kin = setup::kinematics(cfg)?;
    master
        .bring_up()
        .map_err(|e| format!("CAN bring-up (before the encoder check) failed: {e}"))?;
    let r = startup_check(master, &kin, tolerance_m(cfg));
    let _ = master.disable();
    r.map(|_| ())
}

/// What `dualvd calibrate` was asked.
#[derive(Debug, Clone)]
pub struct CalibrateOptions {
    /// The pose the plate is held at (the fixture), default O.
    pub pose: Pose,
    /// Cycles averaged.
    pub samples: usize,
    /// Where to write the `[can]` snippet (it is printed in any case).
    pub out: Option<PathBuf>,
    /// The CAN interface (default: `can.interface`).
    pub interface: Option<String>,
}

/// `dualvd calibrate --drive can`: bring the drives up WITHOUT enabling them, average
/// the encoders, compute `joint_offset_rad = IK(pose) − direction · counts · 2π /
/// increments`, check it, print the snippet (and write it to `--out`), stop the drives.
pub fn calibrate(cfg: &Config, opts: &CalibrateOptions) -> Result<u8, String> {
    let kin = setup::kinematics(cfg)?;
    let tol = tolerance_m(cfg);
    let bus_cfg = bus_config(cfg, opts.interface.as_deref())?;
    bus_load_summary(cfg)?;
    let _claim = claim_bus(&bus_cfg.interface)?;
    let bus = SocketCanBus::open_for_nodes(&bus_cfg.interface, &bus_cfg.node_ids)
        .map_err(|e| format!("cannot open CAN interface {}: {e}", bus_cfg.interface))?;
    let map = JointMap::new(&bus_cfg);
    let period = bus_cfg.bringup_period;
    let mut master = CanMaster::new(bus, bus_cfg).map_err(|e| e.to_string())?;
    eprintln!(
        "dualvd calibrate: bringing the drives up with the torque off (never enabled); hold the plate at x = {} m, y = {} m, theta = {} deg",
        opts.pose.x,
        opts.pose.y,
        opts.pose.z.to_degrees()
    );
    let sampled = master
        .bring_up()
        .map_err(|e| format!("CAN bring-up failed: {e}"))
        .and_then(|()| {
            calibration::sample_encoders(&mut master, opts.samples.max(1), period)
                .map_err(|e| format!("reading the encoders failed: {e}"))
        });
    let _ = master.disable();
    let samples = sampled?;
    if samples.spread_counts() > MAX_SPREAD_COUNTS {
        return Err(format!(
            "the encoders moved by up to {} increments over the {} samples (at most {MAX_SPREAD_COUNTS}): hold the plate still at the fixture and try again (counts min {:?}, max {:?})",
            samples.spread_counts(),
            samples.samples,
            samples.min_counts,
            samples.max_counts
        ));
    }
    let cal = calibration::compute_offsets(&kin, &opts.pose, &map, &samples, tol)
        .map_err(|e| format!("the calibration pose: {e}"))?;
    let back = cal.after.pose.ok_or_else(|| {
        format!(
            "with the new offsets the forward kinematics does not assemble: {}",
            cal.after
        )
    })?;
    if !cal.after.ok() || (back - opts.pose).norm() > 1e-6 {
        return Err(format!(
            "the new offsets do not give the calibration pose back (FK and IK disagree on the working mode?): {}",
            cal.after
        ));
    }
    eprintln!(
        "dualvd calibrate: {} samples, spread {} increments; with the configured offsets: {}",
        samples.samples,
        samples.spread_counts(),
        cal.before
    );
    let old = map.offsets_rad();
    for (a, old) in old.iter().enumerate() {
        eprintln!(
            "  axis {}: mean counts {:.1}, IK {:.6} rad, offset {:.9} rad (was {:.9}, change {:+.4} deg)",
            a + 1,
            samples.mean_counts[a],
            cal.expected_joints_rad[a],
            cal.offsets_rad[a],
            old,
            (cal.offsets_rad[a] - old).to_degrees()
        );
    }
    let snippet = cal.toml_snippet(&samples);
    print!("{snippet}");
    if let Some(out) = &opts.out {
        write_snippet(out, &snippet)?;
        eprintln!("dualvd calibrate: wrote {}", out.display());
    }
    Ok(0)
}

fn write_snippet(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// `a,b,c,d` (increments) for `dualvd emulate --encoder-offset-counts`.
pub fn parse_counts(text: &str) -> Result<[i32; dualv_drivers::AXES], String> {
    let v: Vec<i32> = text
        .split(',')
        .map(|p| p.trim().parse::<i32>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            format!("--encoder-offset-counts expects four integers a,b,c,d, got `{text}`")
        })?;
    v.try_into()
        .map_err(|_| format!("--encoder-offset-counts expects four integers a,b,c,d, got `{text}`"))
}

#[cfg(test)]
mod tests {
    #[test]
    fn counts_parse() {
        assert_eq!(super::parse_counts("1,-2, 3,4"), Ok([1, -2, 3, 4]));
        assert!(super::parse_counts("1,2,3").is_err());
        assert!(super::parse_counts("1,2,3,x").is_err());
    }
}
