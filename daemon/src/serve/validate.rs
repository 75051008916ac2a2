//! Planning and checking a command before anything moves, with the configuration crate's
//! own checks and messages (those of `check-config`): every path a command would follow
//! — a `move-to`, the approach of a `run`, its trajectory — is written as a
//! `[trajectory]` section, put in place of the configuration's, and the whole
//! configuration is validated again (ranges, then reach, workspace, joint ranges,
//! conditioning and serial margins every millisecond along the path, torque limit,
//! stability of the selected gain set), so a command is refused with the first error
//! `check-config` would print for that path. The gain set of a `run` is checked with
//! [`Config::check_gain_stability`] at the configured rate.
//!
//! Before that, the service's own rules ([`Targets`]): targets and waypoints inside the
//! box shrunk by the margin, paths inside the stable region of the gain set and law that
//! will run them. The configuration validated again has that gain set and law selected
//! ([`Validator::for_controller`]), so both speak of the same loop.

use std::sync::Arc;

use dualv_config::Config;
use dualv_controller::{LawKind, Pose, QuinticMove, Trajectory};

use super::targets::Targets;

/// The range of `move-to --duration` (s): that of `trajectory.move_duration_s`, because
/// a move is checked as a one-move trajectory (every millisecond of it), so the check,
/// its message, `ctl`'s help and the protocol's document say the same.
pub const MOVE_DURATION_MIN_S: f64 = 0.05;
pub const MOVE_DURATION_MAX_S: f64 = 60.0;

/// The words of that range, for messages and help.
pub fn move_duration_range() -> String {
    format!("--duration must be in [{MOVE_DURATION_MIN_S}, {MOVE_DURATION_MAX_S}] s")
}

/// The configuration the service runs, kept for re-validation.
#[derive(Debug, Clone)]
pub struct Validator {
    pub cfg: Config,
    /// The configuration's TOML without its `[trajectory]` section.
    rest: String,
    /// The margin and the stable regions (computed once, shared by every clone).
    pub targets: Arc<Targets>,
    /// The law and gain set the checks are for (`control.law`, `control.gains` in `rest`).
    law: LawKind,
    gains: String,
}

/// `text` (TOML) with `edit` applied.
fn edited(text: &str, edit: impl FnOnce(&mut toml::Table)) -> Result<String, String> {
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| format!("cannot re-read the configuration: {e}"))?;
    edit(&mut table);
    toml::to_string(&table).map_err(|e| format!("cannot re-write the configuration: {e}"))
}

/// Sets `section.key = value` (the section exists in a validated configuration).
fn set(table: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    if let Some(t) = table.get_mut(section).and_then(toml::Value::as_table_mut) {
        t.insert(key.to_owned(), value);
    }
}

fn deg(p: &Pose) -> [f64; 3] {
    [p.x, p.y, p.z.to_degrees()]
}

/// The first error; with `located`, as `check-config` prints it (`file:line:col: …`),
/// otherwise without the position (for a path the daemon wrote itself).
fn first_error(e: &dualv_config::ConfigErrors, located: bool) -> String {
    match e.iter().next() {
        Some(first) if located => first.to_string(),
        Some(first) => format!("{}: {}", first.origin, first.message),
        None => e.to_string(),
    }
}

/// A TOML syntax error as `origin:line:col: TOML syntax error: message`. The toml crate's
/// own `Display` quotes the offending line with a caret: a refusal never repeats the
/// text it was sent.
fn syntax_error(origin: &str, text: &str, e: &toml::de::Error) -> String {
    match e.span() {
        Some(span) => {
            let before = &text.as_bytes()[..span.start.min(text.len())];
            let line = before.iter().filter(|b| **b == b'\n').count() + 1;
            let line_start = before
                .iter()
                .rposition(|b| *b == b'\n')
                .map_or(0, |i| i + 1);
            let col = String::from_utf8_lossy(&before[line_start..])
                .chars()
                .count()
                + 1;
            format!("{origin}:{line}:{col}: TOML syntax error: {}", e.message())
        }
        None => format!("{origin}: TOML syntax error: {}", e.message()),
    }
}

impl Validator {
    /// `text` is the configuration's TOML (the file, or the embedded default).
    pub fn new(cfg: Config, text: &str) -> Result<Self, String> {
        let mut table: toml::Table = text
            .parse()
            .map_err(|e| format!("cannot re-read the configuration: {e}"))?;
        table.remove("trajectory");
        let rest = toml::to_string(&table)
            .map_err(|e| format!("cannot re-write the configuration: {e}"))?;
        let targets = Arc::new(Targets::new(&cfg)?);
        let law = cfg.law().map_err(|e| e.to_string())?;
        let gains = cfg.control.gains.clone();
        Ok(Self {
            cfg,
            rest,
            targets,
            law,
            gains,
        })
    }

    /// The same checks for another law and gain set: the one the command will run with
    /// (the running controller's for `move-to`, the requested one for `run`).
    pub fn for_controller(&self, law: LawKind, gains: &str) -> Result<Validator, String> {
        if law == self.law && gains == self.gains {
            return Ok(self.clone());
        }
        let rest = edited(&self.rest, |t| {
            set(t, "control", "law", toml::Value::from(law.name()));
            set(t, "control", "gains", toml::Value::from(gains));
        })?;
        Ok(Self {
            rest,
            law,
            gains: gains.to_owned(),
            ..self.clone()
        })
    }

    /// The same checks with the workspace box widened to `[lo, hi]` (m, m, rad): for the
    /// path of a `recover`, which starts outside the box.
    pub fn with_box(&self, lo: &[f64; 3], hi: &[f64; 3]) -> Result<Validator, String> {
        let rest = edited(&self.rest, |t| {
            for (i, key) in ["workspace_x_m", "workspace_y_m", "workspace_theta_deg"]
                .iter()
                .enumerate()
            {
                let (a, b) = if i == 2 {
                    (lo[i].to_degrees(), hi[i].to_degrees())
                } else {
                    (lo[i], hi[i])
                };
                set(t, "limits", key, toml::Value::from(vec![a, b]));
            }
        })?;
        Ok(Self {
            rest,
            ..self.clone()
        })
    }

    /// The law and gain set these checks are for.
    pub fn controller(&self) -> (LawKind, &str) {
        (self.law, &self.gains)
    }

    /// Validate a `[trajectory]` section (`origin` names it in the messages) in place of
    /// the configuration's; the first error if any.
    pub fn check_trajectory_text(&self, text: &str, origin: &str) -> Result<Config, String> {
        self.check_section(text, origin, true)
    }

    fn check_section(&self, text: &str, origin: &str, located: bool) -> Result<Config, String> {
        let table: toml::Table = text.parse().map_err(|e| syntax_error(origin, text, &e))?;
        if let Some(other) = table.keys().find(|k| *k != "trajectory") {
            return Err(format!(
                "{origin}: `{other}`: a trajectory file holds only a [trajectory] section (with [trajectory.waypoints])"
            ));
        }
        if !table.contains_key("trajectory") {
            return Err(format!(
                "{origin}: no [trajectory] section (move_duration_s, cycles, sequence, [trajectory.waypoints])"
            ));
        }
        // The section first, so that line numbers in the messages are the file's.
        let combined = format!("{text}\n{}", self.rest);
        Config::from_str(&combined, origin).map_err(|e| first_error(&e, located))
    }

    /// One quintic from `from` to `to` in `duration_s`, checked along the whole path.
    pub fn check_move(
        &self,
        from: &Pose,
        to: &Pose,
        duration_s: f64,
        origin: &str,
    ) -> Result<(), String> {
        let [fx, fy, ft] = deg(from);
        let [tx, ty, tt] = deg(to);
        let text = format!(
            "[trajectory]\nmove_duration_s = {duration_s:?}\ncycles = 1\nsequence = [\"current\", \"target\"]\n\n[trajectory.waypoints]\ncurrent = [{fx:?}, {fy:?}, {ft:?}]\ntarget = [{tx:?}, {ty:?}, {tt:?}]\n"
        );
        self.check_section(&text, origin, false).map(|_| ())
    }

    /// The duration of a move at the configured approach speeds (at least 0.2 s).
    pub fn approach_duration(&self, from: &Pose, to: &Pose) -> f64 {
        let rt = &self.cfg.realtime;
        QuinticMove::duration_for_speed(
            from,
            to,
            rt.approach_speed_m_s,
            rt.approach_speed_deg_s.to_radians(),
            0.2,
        )
    }

    /// Plan and check a `move-to`.
    pub fn plan_move(
        &self,
        from: Pose,
        to: Pose,
        duration_s: Option<f64>,
    ) -> Result<QuinticMove, String> {
        if !(to.iter().all(|v| v.is_finite())) {
            return Err("move-to: the target pose must be finite numbers".into());
        }
        // The box first: a target far outside it would otherwise be refused for the
        // duration its distance implies, which names the wrong problem.
        let l = self.cfg.limits_si();
        if !l.in_workspace(&to) {
            return Err(format!(
                "move-to: the target ({:.2} mm, {:.2} mm, {:.3}°) is outside the workspace: allowed x [{:.1}, {:.1}] mm, y [{:.1}, {:.1}] mm, θ [{:.1}, {:.1}]° (limits.workspace_x_m, workspace_y_m, workspace_theta_deg)",
                to.x * 1e3,
                to.y * 1e3,
                to.z.to_degrees(),
                l.workspace_min[0] * 1e3,
                l.workspace_max[0] * 1e3,
                l.workspace_min[1] * 1e3,
                l.workspace_max[1] * 1e3,
                l.workspace_min[2].to_degrees(),
                l.workspace_max[2].to_degrees()
            ));
        }
        self.targets.check_target("move-to: the target", &to)?;
        let duration_s = match duration_s {
            Some(d) if (MOVE_DURATION_MIN_S..=MOVE_DURATION_MAX_S).contains(&d) => d,
            Some(d) => return Err(format!("move-to: {}, got {d}", move_duration_range())),
            None => self.approach_duration(&from, &to),
        };
        let quintic = QuinticMove {
            from,
            to,
            duration_s,
        };
        self.targets
            .check_path(&self.cfg, "move-to", &quintic, &self.gains, self.law)?;
        self.check_move(&from, &to, duration_s, "move-to")?;
        Ok(quintic)
    }

    /// The trajectory of a `run` and its `cycles`: the text the client sent (`(name,
    /// text)`, checked; the daemon opens no file for a client), or the configuration's.
    pub fn run_trajectory(&self, sent: Option<(&str, &str)>) -> Result<(Trajectory, u32), String> {
        match sent {
            None => Ok((
                self.cfg.trajectory().map_err(|e| e.to_string())?,
                self.cfg.trajectory.cycles,
            )),
            Some((name, text)) => {
                let cfg = self.check_trajectory_text(text, name)?;
                Ok((
                    cfg.trajectory().map_err(|e| e.to_string())?,
                    cfg.trajectory.cycles,
                ))
            }
        }
    }

    /// A run's waypoints in the box targets must lie in, its approach and moves in the
    /// stable region of this law and gain set.
    pub fn check_run_targets(
        &self,
        approach: &QuinticMove,
        trajectory: &Trajectory,
    ) -> Result<(), String> {
        self.targets
            .check_run(&self.cfg, approach, trajectory, &self.gains, self.law)
    }

    /// The gain set's linearised loop at the configured rate (same message as
    /// `check-config` and `run`).
    pub fn check_gains(&self, gains: &str, law: LawKind) -> Result<(), String> {
        self.cfg
            .check_gain_stability(gains, law)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn validator() -> Validator {
        Validator::new(Config::embedded_default(), dualv_config::EMBEDDED_TOML).expect("validator")
    }

    #[test]
    fn a_target_far_outside_the_workspace_is_refused_for_that_reason() {
        let v = validator();
        let e = v
            .plan_move(Pose::new(0.0, 0.0, 0.0), Pose::new(5.0, 0.0, 0.0), None)
            .expect_err("5 m away");
        assert!(e.contains("outside the workspace"), "{e}");
        assert!(e.contains("limits.workspace_x_m"), "{e}");
    }

    #[test]
    fn moves_are_checked_with_the_configuration_messages() {
        let v = validator();
        let here = Pose::new(0.01, -0.02, 5f64.to_radians());
        v.plan_move(here, Pose::new(0.0, 0.0, 0.0), None)
            .expect("reachable");
        let e = v
            .plan_move(here, Pose::new(0.5, 0.0, 0.0), Some(2.0))
            .expect_err("far away");
        assert!(e.contains("workspace"), "{e}");
        let e = v
            .plan_move(here, Pose::new(0.0, 0.0, 0.0), Some(-1.0))
            .expect_err("negative duration");
        assert!(e.contains("duration"), "{e}");
    }

    #[test]
    fn the_duration_range_is_the_one_the_path_check_accepts() {
        let v = validator();
        let here = Pose::new(0.0, 0.0, 0.0);
        let near = Pose::new(0.001, 0.0, 0.0);
        for d in [MOVE_DURATION_MIN_S, MOVE_DURATION_MAX_S] {
            v.plan_move(here, near, Some(d))
                .unwrap_or_else(|e| panic!("{d} s is in range: {e}"));
        }
        for d in [0.0, 0.049, 60.01, 3600.0, f64::NAN, f64::INFINITY] {
            let e = v.plan_move(here, near, Some(d)).expect_err("out of range");
            assert!(e.contains("--duration must be in [0.05, 60] s"), "{d}: {e}");
            assert!(!e.contains("trajectory.move_duration_s"), "{e}");
        }
    }

    #[test]
    fn a_syntax_error_gives_its_position_never_the_text() {
        let v = validator();
        let text = "[trajectory]\nsecret: hunter2 = 1\n";
        let e = v.check_trajectory_text(text, "t.toml").expect_err("syntax");
        assert!(
            e.starts_with("t.toml:2:") && e.contains(": TOML syntax error: "),
            "{e}"
        );
        assert!(!e.contains("hunter2") && !e.contains('^'), "{e}");
    }

    #[test]
    fn run_waypoints_in_the_margin_and_moves_outside_the_region_are_refused() {
        let v = validator();
        let at_rest = QuinticMove {
            from: Pose::zeros(),
            to: Pose::zeros(),
            duration_s: 0.2,
        };
        let out_and_back = |p: Pose| {
            Trajectory::new(vec![Pose::zeros(), p, Pose::zeros()], 1.0, 1).expect("trajectory")
        };
        let e = v
            .check_run_targets(&at_rest, &out_and_back(Pose::new(0.05, 0.0, 0.0)))
            .expect_err("x = 50 mm is within the margin of the 60 mm face");
        assert!(
            e.contains("run: waypoint 2 of the sequence") && e.contains("limits.workspace_x_m[1]"),
            "{e}"
        );
        let e = v
            .check_run_targets(
                &at_rest,
                &out_and_back(Pose::new(0.02, 0.072, (-25f64).to_radians())),
            )
            .expect_err("outside soft's region");
        assert!(
            e.contains("run: move 1 of the sequence: the target")
                && e.contains("outside the region where gain set `soft` is stable"),
            "{e}"
        );
        // Another gain set, stable there: the same run passes.
        v.for_controller(LawKind::Rise, "tuned")
            .expect("tuned")
            .check_run_targets(
                &at_rest,
                &out_and_back(Pose::new(0.02, 0.072, (-25f64).to_radians())),
            )
            .expect("tuned is stable over the whole box");
        let own = v.cfg.trajectory().expect("the configuration's");
        v.check_run_targets(&at_rest, &own)
            .expect("the shipped trajectory lies inside the box targets must lie in");
    }

    #[test]
    fn trajectory_files_are_checked_like_the_configuration() {
        let v = validator();
        let ok = "[trajectory]\nmove_duration_s = 1.0\ncycles = 1\nsequence = [\"O\", \"A\", \"O\"]\n[trajectory.waypoints]\nO = [0.0, 0.0, 0.0]\nA = [0.01, 0.01, 5.0]\n";
        v.check_trajectory_text(ok, "t.toml").expect("valid");
        let outside = ok.replace("A = [0.01, 0.01, 5.0]", "A = [0.09, 0.01, 5.0]");
        let e = v
            .check_trajectory_text(&outside, "t.toml")
            .expect_err("outside");
        assert!(e.starts_with("t.toml:"), "{e}");
        assert!(e.contains("waypoint `A`"), "{e}");
        let typo = ok.replace("cycles", "cycels");
        let e = v.check_trajectory_text(&typo, "t.toml").expect_err("typo");
        assert!(e.contains("trajectory.cycles"), "{e}");
        let e = v
            .check_trajectory_text("[limits]\ntorque_nm = 1.0\n", "t.toml")
            .expect_err("not a trajectory");
        assert!(e.contains("only a [trajectory]"), "{e}");
    }
}
