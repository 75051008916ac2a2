//! Every exit status of `dualvd`, in one place. The commands re-export the ones they use
//! under their old paths (`run::EXIT_FAULT`, `serve::ctl::EXIT_REFUSED`, …).

/// Exit status of a command refused before anything moved (bad configuration or
/// command line, drives that cannot be enabled, real-time set-up refused).
pub const EXIT_USAGE: u8 = 2;

/// Exit status of a run that ended in `Fault`, whatever else failed with it (the unit does
/// not auto-restart on it: after a motion fault a person decides, not systemd). A panic of
/// the control thread is a fault too.
pub const EXIT_FAULT: u8 = 3;

/// Exit status of a run that ended without a fault but not cleanly: the controlled stop
/// was cut short by its timeout (torque then set to zero at once), or the evidence is
/// incomplete (telemetry or statistics could not be fully written).
pub const EXIT_INCOMPLETE: u8 = 4;

/// `check-config`: the configuration is invalid.
pub const EXIT_INVALID: u8 = 2;

/// `ctl`: success.
pub const EXIT_OK: u8 = 0;
/// `ctl`: no daemon to talk to.
pub const EXIT_NO_DAEMON: u8 = 1;
/// `ctl`: the daemon refused the command.
pub const EXIT_REFUSED: u8 = 2;
