//! `recover` on the command side: the documented way back into the box for a plate just
//! outside it (a face overshoot that faulted, a plate pushed out with the torque off).
//! It plans and checks everything first — the state, every check but the box, how far
//! out the plate is, the target (the nearest pose of the box targets must lie in), the
//! path with the configuration's checks and the stable region — and without `confirm`
//! it is refused with what it would do. Confirmed, the control thread resets, enables,
//! holds and moves ([`super::work`]); the reply comes once the move has begun.

use std::time::{Duration, Instant};

use dualv_controller::{Joints, LawKind, Pose, QuinticMove};
use serde_json::{Value, json};

use super::commands::{CommandSide, JobCtx};
use super::plan::{Command, CommandKind, Mode, RecoverPlan};
use super::protocol::ErrorKind;
use super::status::Snapshot;
use super::targets::{RECOVER_MIN_DURATION_S, RECOVER_SPEED_DEG_S, RECOVER_SPEED_M_S, pose_text};
use super::validate::Validator;
use dualv_runtime::control::safety::Corridor;
use dualv_runtime::control::{FaultReason, SafetyChecks};

/// How long the reply waits for the move to begin (the drives reset and enable first).
const START_TIMEOUT: Duration = Duration::from_secs(5);

/// A checked recovery.
#[derive(Debug, Clone)]
pub struct Planned {
    pub plan: RecoverPlan,
    pub duration_s: f64,
    /// What it does, in words (the refusal without `confirm` quotes it).
    pub description: String,
}

/// Plans `recover` from the state in `snap`, with `v`'s law and gain set; `Err` with the
/// refusal's words.
pub fn plan(v: &Validator, snap: &Snapshot) -> Result<Planned, String> {
    let t = &v.targets;
    let cfg = &v.cfg;
    if snap.mode == Mode::Holding && !snap.recovering {
        return Err(
            "`recover` refused in state holding: the plate is held inside the box; `move-to` moves it"
                .into(),
        );
    }
    // Every check but the box, on the measured joints, as Idle runs them.
    let limits = dualv_runtime::setup::safety_limits(cfg);
    let kin = dualv_runtime::setup::kinematics(cfg)?;
    let other = |r: FaultReason| {
        format!(
            "`recover` refused: {}; it only brings the plate back into the workspace box, every other check must pass",
            t.explain_check(cfg, &r)
        )
    };
    if !snap.pose_valid {
        return Err(other(FaultReason::Kinematics));
    }
    let q = Joints::from(snap.q_rad);
    limits.check_feedback(&q).map_err(other)?;
    let fk = kin
        .forward(&q)
        .map_err(|_| other(FaultReason::Kinematics))?;
    if fk.consistency_residual_m.abs() > limits.encoder_consistency_m {
        return Err(other(FaultReason::EncoderConsistency {
            residual_m: fk.consistency_residual_m,
        }));
    }
    // Holding (a recovery a `stop` interrupted): on from the held pose.
    let from = if snap.mode == Mode::Holding {
        Pose::new(snap.hold_pose[0], snap.hold_pose[1], snap.hold_pose[2])
    } else {
        fk.pose
    };
    if t.margin.contains(&from) {
        return Err(format!(
            "`recover` refused: nothing to recover, the plate at {} is inside the box targets must lie in; {}",
            pose_text(&from),
            if snap.mode == Mode::Fault {
                "`fault-reset` goes to Idle"
            } else {
                "`enable` holds it there"
            }
        ));
    }
    if !t.within_recover_reach(&from) {
        return Err(format!(
            "`recover` refused: {}; {}",
            t.explain_outside(&from).unwrap_or_default(),
            t.recover_hint(&from)
        ));
    }
    let to = t.margin.nearest_inside(&from);
    let duration_s = QuinticMove::duration_for_speed(
        &from,
        &to,
        RECOVER_SPEED_M_S,
        RECOVER_SPEED_DEG_S.to_radians(),
        RECOVER_MIN_DURATION_S,
    );
    let path = QuinticMove {
        from,
        to,
        duration_s,
    };
    let (law, gains) = v.controller();
    t.check_path(cfg, "recover", &path, gains, law)?;
    // The path with every check of the configuration, its box widened to hold the start.
    let m = &t.margin;
    let lo: [f64; 3] = std::array::from_fn(|i| m.box_min[i].min(from[i]));
    let hi: [f64; 3] = std::array::from_fn(|i| m.box_max[i].max(from[i]));
    v.with_box(&lo, &hi)?
        .check_move(&from, &to, duration_s, "recover")?;
    let w = m.margin;
    let where_ = t.explain_outside(&from).unwrap_or_else(|| {
        format!(
            "the plate at {} is in the box but within its margin",
            pose_text(&from)
        )
    });
    let first = match snap.mode {
        Mode::Fault => format!(
            "reset the fault ({}), enable the drives, hold the plate where it is",
            snap.fault.map_or_else(|| "?".to_owned(), |f| f.to_string())
        ),
        Mode::Holding => "go on from the held pose".to_owned(),
        _ => "enable the drives, hold the plate where it is".to_owned(),
    };
    let d = to - from;
    let description = format!(
        "{first} ({where_}), and move it by ({:.3} mm, {:.3} mm, {:.3}°) to {}, the nearest pose of the box targets must lie in, at {} mm/s and {}°/s peak ({duration_s:.2} s), with the workspace check widened to the straight corridor between the two (±{:.2} mm, ±{:.2} mm, ±{:.2}° around it) during that move only; then hold there with the normal limits",
        d.x * 1e3,
        d.y * 1e3,
        d.z.to_degrees(),
        pose_text(&to),
        RECOVER_SPEED_M_S * 1e3,
        RECOVER_SPEED_DEG_S,
        w[0] * 1e3,
        w[1] * 1e3,
        w[2].to_degrees()
    );
    Ok(Planned {
        plan: RecoverPlan {
            corridor: Corridor {
                from,
                to,
                half_width: w,
            },
            speed_m_s: RECOVER_SPEED_M_S,
            speed_rad_s: RECOVER_SPEED_DEG_S.to_radians(),
            min_duration_s: RECOVER_MIN_DURATION_S,
        },
        duration_s,
        description,
    })
}

fn refused(message: impl Into<String>) -> (ErrorKind, String) {
    (ErrorKind::Refused, message.into())
}

impl CommandSide {
    /// `recover`: refused with the plan unless `confirm`; confirmed, queued, and answered
    /// once the move has begun (or the recovery failed, with why).
    pub(super) fn recover(
        &self,
        confirm: bool,
        ctx: &JobCtx,
    ) -> Result<Value, (ErrorKind, String)> {
        let (planned, mut reply) = {
            let mut queue = self.lock_queue()?;
            let snap = self.check_state(CommandKind::Recover)?;
            let v = self
                .validator
                .for_controller(
                    LawKind::from_code(snap.law),
                    &self.gains_name(snap.gains_index),
                )
                .map_err(refused)?;
            let planned = plan(&v, &snap).map_err(refused)?;
            if !confirm {
                return Err(refused(format!(
                    "`recover` was not confirmed and did nothing; it would {}. `dualvd ctl recover --confirm` (protocol: \"confirm\": true) does it",
                    planned.description
                )));
            }
            let reply = self.submit(&mut queue, Command::Recover(planned.plan), ctx)?;
            (planned, reply)
        };
        // The queue is free again (estop goes through meanwhile); the drives reset and
        // enable over some periods before the move begins.
        let started = Instant::now();
        let mut s = self.snapshot();
        while s.recovering && s.mode != Mode::Moving && started.elapsed() < START_TIMEOUT {
            std::thread::sleep(Duration::from_millis(1));
            s = self.snapshot();
        }
        if s.mode == Mode::Fault {
            return Err(refused(self.validator.targets.transition_refusal(
                &self.validator.cfg,
                "recover",
                s.fault,
                s.resetting,
            )));
        }
        let to = planned.plan.corridor.to;
        reply["state"] = json!(s.mode.as_str());
        reply["target"] = json!({"x_m": to.x, "y_m": to.y, "theta_deg": to.z.to_degrees()});
        reply["duration_s"] = json!(planned.duration_s);
        reply["message"] = json!(if s.mode == Mode::Moving {
            format!(
                "moving to {} at {} mm/s ({:.2} s), then Holding there with the normal limits",
                pose_text(&to),
                RECOVER_SPEED_M_S * 1e3,
                planned.duration_s
            )
        } else {
            format!("under way, state {}", s.mode.as_str())
        });
        Ok(reply)
    }
}
