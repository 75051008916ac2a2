//! The CiA 402 drive state machine (CiA 402-2 §7.3 / IEC 61800-7-201 §5.3, "PDS finite
//! state automaton"): controlword 0x6040 commands, statusword 0x6041 decoding, the
//! master-side sequencer that steps a drive toward *operation enabled*, and the
//! drive-side automaton the emulator runs.

/// Controlword 0x6040 values sent by the master (CiA 402 table "command coding").
pub mod controlword {
    /// Shutdown (transitions 2, 6, 8): → ready to switch on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on (transition 3) / disable operation (transition 5): → switched on.
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation (transition 4, 16): → operation enabled.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage (transitions 7, 9, 10, 12): → switch on disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop (transitions 7, 10, 11).
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset (transition 15) on the rising edge of this bit.
    pub const FAULT_RESET: u16 = 0x0080;
    /// Halt (bit 8).
    pub const HALT: u16 = 0x0100;
}

/// Statusword 0x6041 bits.
pub mod statusword {
    /// Bit 0 ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    /// Bit 1 switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Bit 2 operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Bit 3 fault.
    pub const FAULT: u16 = 1 << 3;
    /// Bit 4 voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Bit 5 quick stop (active low: 0 = quick stop active).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Bit 6 switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Bit 7 warning.
    pub const WARNING: u16 = 1 << 7;
    /// Bit 9 remote (controlword is processed).
    pub const REMOTE: u16 = 1 << 9;
    /// Bit 10 target reached.
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// Bit 11 internal limit active.
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// Bit 12, operation mode specific; in CST: "drive follows the command value"
    /// (set in operation enabled while the target torque is applied). The master's
    /// state decoding masks it out (0x6F / 0x4F).
    pub const FOLLOWS_COMMAND: u16 = 1 << 12;
}

/// Mode of operation 0x6060 / 0x6061: cyclic synchronous torque.
pub const MODE_CST: i8 = 10;
/// Supported drive modes 0x6502, bit 9: CST supported.
pub const SUPPORTED_MODE_CST: u32 = 1 << 9;

/// A state of the CiA 402 automaton as decoded from the statusword.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// (0x4F, 0x00).
    NotReadyToSwitchOn,
    /// (0x4F, 0x40).
    SwitchOnDisabled,
    /// (0x6F, 0x21).
    ReadyToSwitchOn,
    /// (0x6F, 0x23).
    SwitchedOn,
    /// (0x6F, 0x27).
    OperationEnabled,
    /// (0x6F, 0x07).
    QuickStopActive,
    /// (0x4F, 0x0F).
    FaultReactionActive,
    /// (0x4F, 0x08).
    Fault,
}

impl State {
    /// Decode a statusword. Total over `u16`: patterns that match no state (a drive bug
    /// or a corrupted frame) give `None`.
    pub const fn from_statusword(sw: u16) -> Option<State> {
        Some(match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => State::NotReadyToSwitchOn,
            (0x40, _) => State::SwitchOnDisabled,
            (0x0F, _) => State::FaultReactionActive,
            (0x08, _) => State::Fault,
            (_, 0x21) => State::ReadyToSwitchOn,
            (_, 0x23) => State::SwitchedOn,
            (_, 0x27) => State::OperationEnabled,
            (_, 0x07) => State::QuickStopActive,
            _ => return None,
        })
    }

    /// The canonical statusword bits of this state (the masked value, plus voltage
    /// enabled where the power stage is on).
    pub const fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021 | statusword::VOLTAGE_ENABLED,
            State::SwitchedOn => 0x0023 | statusword::VOLTAGE_ENABLED,
            State::OperationEnabled => 0x0027 | statusword::VOLTAGE_ENABLED,
            State::QuickStopActive => 0x0007 | statusword::VOLTAGE_ENABLED,
            State::FaultReactionActive => 0x000F,
            State::Fault => 0x0008,
        }
    }

    /// True in the two fault states.
    pub const fn is_fault(self) -> bool {
        matches!(self, State::Fault | State::FaultReactionActive)
    }
}

/// A command decoded from a controlword by the drive (CiA 402 table "command coding",
/// bits 7, 3, 2, 1, 0). Fault reset is edge-triggered and handled by the automaton.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// 0xxx x110.
    Shutdown,
    /// 0xxx 0111 (also "disable operation").
    SwitchOn,
    /// 0xxx 1111 ("switch on + enable operation" / "enable operation").
    EnableOperation,
    /// 0xxx xx0x.
    DisableVoltage,
    /// 0xxx x01x.
    QuickStop,
    /// 1xxx xxxx (fault reset, acted on at the rising edge).
    FaultReset,
}

impl Command {
    /// Decode a controlword. Total over `u16`.
    pub const fn from_controlword(cw: u16) -> Command {
        if cw & 0x80 != 0 {
            Command::FaultReset
        } else if cw & 0x02 == 0 {
            Command::DisableVoltage
        } else if cw & 0x04 == 0 {
            Command::QuickStop
        } else if cw & 0x01 == 0 {
            Command::Shutdown
        } else if cw & 0x08 == 0 {
            Command::SwitchOn
        } else {
            Command::EnableOperation
        }
    }
}

/// Why the master-side sequencer gave up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnableFailure {
    /// The drive stayed in `state` (or sent an undecodable statusword) for more than the
    /// allowed number of steps.
    Timeout {
        /// Last state seen, `None` for an undecodable statusword.
        state: Option<State>,
        /// Last statusword.
        statusword: u16,
    },
    /// The drive is in fault and fault reset is not allowed, or did not clear after the
    /// allowed number of reset edges.
    Fault {
        /// Last statusword.
        statusword: u16,
    },
}

/// What the master should do after one sequencer step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Send this controlword and step again with the next statusword.
    Send(u16),
    /// Target reached; keep sending this controlword.
    Done(u16),
    /// Give up.
    Failed(EnableFailure),
}

/// Where the sequencer drives the automaton.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// Operation enabled (torque applied).
    OperationEnabled,
    /// Switch on disabled (torque off, fault cleared): what fault reset ends in.
    SwitchOnDisabled,
    /// Ready to switch on (torque off, one `switch on` + `enable operation` away from
    /// torque): where `dualvd serve` keeps idle drives.
    ReadyToSwitchOn,
}

/// Limits of the master-side sequencer. Steps are master cycles (one statusword each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequencerLimits {
    /// Give up when the same state persists for more than this many steps.
    pub max_steps_per_state: u32,
    /// Whether a fault may be reset on the way.
    pub allow_fault_reset: bool,
    /// Rising edges of bit 7 to try before giving up.
    pub max_fault_resets: u32,
    /// Steps bit 7 is held high after an edge before it is dropped for the next edge.
    pub fault_reset_hold_steps: u32,
}

impl Default for SequencerLimits {
    fn default() -> Self {
        Self {
            max_steps_per_state: 200,
            allow_fault_reset: false,
            max_fault_resets: 3,
            fault_reset_hold_steps: 10,
        }
    }
}

/// The master-side sequencer: fed one statusword per cycle, it answers with the
/// controlword that moves the drive one transition closer to the target
/// (2 → 3 → 4 toward operation enabled, 15 for fault reset on the rising edge of bit 7,
/// 12 out of quick stop), with every wait bounded. Pure: no clock, no I/O.
#[derive(Debug, Clone, Copy)]
pub struct Sequencer {
    target: Target,
    limits: SequencerLimits,
    last_state: Option<Option<State>>,
    steps_in_state: u32,
    last_cw: u16,
    resets: u32,
    hold: u32,
}

impl Sequencer {
    /// A sequencer toward `target`.
    pub fn new(target: Target, limits: SequencerLimits) -> Self {
        Self {
            target,
            limits,
            last_state: None,
            steps_in_state: 0,
            last_cw: controlword::DISABLE_VOLTAGE,
            resets: 0,
            hold: 0,
        }
    }

    /// Number of fault-reset edges produced so far.
    pub fn fault_resets(&self) -> u32 {
        self.resets
    }

    /// One step with the statusword just received.
    pub fn step(&mut self, sw: u16) -> Step {
        use controlword as cw;
        let state = State::from_statusword(sw);
        if self.last_state == Some(state) {
            self.steps_in_state = self.steps_in_state.saturating_add(1);
        } else {
            self.last_state = Some(state);
            self.steps_in_state = 0;
        }
        let done = match (self.target, state) {
            (Target::OperationEnabled, Some(State::OperationEnabled)) => Some(cw::ENABLE_OPERATION),
            (Target::SwitchOnDisabled, Some(State::SwitchOnDisabled)) => Some(cw::DISABLE_VOLTAGE),
            (Target::ReadyToSwitchOn, Some(State::ReadyToSwitchOn)) => Some(cw::SHUTDOWN),
            _ => None,
        };
        if let Some(c) = done {
            self.last_cw = c;
            return Step::Done(c);
        }
        if state == Some(State::Fault) {
            return self.fault_step(sw);
        }
        if self.steps_in_state > self.limits.max_steps_per_state {
            return Step::Failed(EnableFailure::Timeout {
                state,
                statusword: sw,
            });
        }
        let next = match (self.target, state) {
            // Waiting states: the drive moves by itself (transitions 1, 14) or the
            // statusword is undecodable; command nothing.
            (_, None | Some(State::NotReadyToSwitchOn | State::FaultReactionActive)) => {
                cw::DISABLE_VOLTAGE
            }
            (Target::SwitchOnDisabled, Some(_)) => cw::DISABLE_VOLTAGE,
            // Transitions 2 (from switch on disabled), 6 (switched on), 8 (operation
            // enabled): shutdown; out of quick stop through switch on disabled (12).
            (Target::ReadyToSwitchOn, Some(State::QuickStopActive)) => cw::DISABLE_VOLTAGE,
            (Target::ReadyToSwitchOn, Some(_)) => cw::SHUTDOWN,
            (Target::OperationEnabled, Some(s)) => match s {
                State::SwitchOnDisabled => cw::SHUTDOWN,
                State::ReadyToSwitchOn => cw::SWITCH_ON,
                State::SwitchedOn => cw::ENABLE_OPERATION,
                State::QuickStopActive => cw::DISABLE_VOLTAGE,
                // Unreachable: handled above.
                State::OperationEnabled
                | State::Fault
                | State::NotReadyToSwitchOn
                | State::FaultReactionActive => cw::DISABLE_VOLTAGE,
            },
        };
        self.last_cw = next;
        Step::Send(next)
    }

    fn fault_step(&mut self, sw: u16) -> Step {
        use controlword as cw;
        if !self.limits.allow_fault_reset {
            return Step::Failed(EnableFailure::Fault { statusword: sw });
        }
        let next = if self.last_cw & cw::FAULT_RESET == 0 {
            if self.resets >= self.limits.max_fault_resets {
                return Step::Failed(EnableFailure::Fault { statusword: sw });
            }
            self.resets += 1;
            self.hold = 0;
            cw::FAULT_RESET
        } else if self.hold < self.limits.fault_reset_hold_steps {
            self.hold += 1;
            cw::FAULT_RESET
        } else {
            cw::DISABLE_VOLTAGE
        };
        // Time spent in fault is bounded by the reset count, not by the state timeout.
        self.steps_in_state = 0;
        self.last_cw = next;
        Step::Send(next)
    }
}

/// Reactions the emulated drive can take on a
/// communication loss (CiA 402 object 0x6007 "abort connection option code").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortConnectionAction {
    /// 0: no action.
    None,
    /// 1: fault signal (→ fault reaction active → fault).
    Fault,
    /// 2: disable voltage (→ switch on disabled).
    DisableVoltage,
    /// 3: quick stop (→ quick stop active → switch on disabled).
    QuickStop,
}

impl AbortConnectionAction {
    /// From the value of 0x6007; negative (manufacturer-specific) and unknown values are
    /// treated as a fault signal, the conservative choice.
    pub const fn from_option_code(code: i16) -> Self {
        match code {
            0 => AbortConnectionAction::None,
            2 => AbortConnectionAction::DisableVoltage,
            3 => AbortConnectionAction::QuickStop,
            _ => AbortConnectionAction::Fault,
        }
    }
}

/// The drive-side automaton (what the emulator runs): transitions 0–16 of CiA 402 on
/// controlwords and internal events. The fault-reset edge is detected here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveAutomaton {
    state: State,
    last_cw: u16,
}

impl Default for DriveAutomaton {
    fn default() -> Self {
        Self::new()
    }
}

impl DriveAutomaton {
    /// Power on: not ready to switch on (transition 0); [`DriveAutomaton::initialised`]
    /// performs transition 1.
    pub const fn new() -> Self {
        Self {
            state: State::NotReadyToSwitchOn,
            last_cw: 0,
        }
    }

    /// Current state.
    pub const fn state(&self) -> State {
        self.state
    }

    /// Statusword of the current state with `extra` bits (e.g. remote, warning) or'ed in.
    pub const fn statusword(&self, extra: u16) -> u16 {
        self.state.statusword_bits() | extra
    }

    /// Transition 1: self-test and initialisation done.
    pub fn initialised(&mut self) {
        if self.state == State::NotReadyToSwitchOn {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// Transition 13: a fault occurred (from any state but fault).
    pub fn fault(&mut self) {
        if !self.state.is_fault() {
            self.state = State::FaultReactionActive;
        }
    }

    /// Internal progress on each drive cycle: transition 14 (fault reaction completed)
    /// and the automatic end of a quick stop (transition 12 with option code ≤ 4).
    pub fn tick(&mut self) {
        match self.state {
            State::FaultReactionActive => self.state = State::Fault,
            State::QuickStopActive => self.state = State::SwitchOnDisabled,
            _ => {}
        }
    }

    /// The abort-connection reaction (object 0x6007), applied only while the power stage
    /// is on.
    pub fn abort_connection(&mut self, action: AbortConnectionAction) {
        if !matches!(
            self.state,
            State::OperationEnabled | State::SwitchedOn | State::ReadyToSwitchOn
        ) {
            return;
        }
        match action {
            AbortConnectionAction::None => {}
            AbortConnectionAction::Fault => self.fault(),
            AbortConnectionAction::DisableVoltage => self.state = State::SwitchOnDisabled,
            AbortConnectionAction::QuickStop => {
                self.state = if self.state == State::OperationEnabled {
                    State::QuickStopActive
                } else {
                    State::SwitchOnDisabled
                }
            }
        }
    }

    /// Apply a controlword. Returns true when a fault reset (transition 15) happened.
    pub fn controlword(&mut self, cw: u16) -> bool {
        let rising =
            cw & controlword::FAULT_RESET != 0 && self.last_cw & controlword::FAULT_RESET == 0;
        self.last_cw = cw;
        if self.state == State::Fault {
            if rising {
                self.state = State::SwitchOnDisabled;
                return true;
            }
            return false;
        }
        let cmd = Command::from_controlword(cw);
        self.state = match (self.state, cmd) {
            (s @ (State::NotReadyToSwitchOn | State::FaultReactionActive | State::Fault), _) => s,
            // Fault reset outside fault: ignored (bit 7 set masks the other bits).
            (s, Command::FaultReset) => s,
            (State::SwitchOnDisabled, Command::Shutdown) => State::ReadyToSwitchOn, // 2
            (State::SwitchOnDisabled, _) => State::SwitchOnDisabled,
            (State::ReadyToSwitchOn, Command::SwitchOn | Command::EnableOperation) => {
                State::SwitchedOn // 3
            }
            (State::ReadyToSwitchOn, Command::DisableVoltage | Command::QuickStop) => {
                State::SwitchOnDisabled // 7
            }
            (State::ReadyToSwitchOn, Command::Shutdown) => State::ReadyToSwitchOn,
            (State::SwitchedOn, Command::EnableOperation) => State::OperationEnabled, // 4
            (State::SwitchedOn, Command::Shutdown) => State::ReadyToSwitchOn,         // 6
            (State::SwitchedOn, Command::DisableVoltage | Command::QuickStop) => {
                State::SwitchOnDisabled // 10
            }
            (State::SwitchedOn, Command::SwitchOn) => State::SwitchedOn,
            (State::OperationEnabled, Command::SwitchOn) => State::SwitchedOn, // 5
            (State::OperationEnabled, Command::Shutdown) => State::ReadyToSwitchOn, // 8
            (State::OperationEnabled, Command::DisableVoltage) => State::SwitchOnDisabled, // 9
            (State::OperationEnabled, Command::QuickStop) => State::QuickStopActive, // 11
            (State::OperationEnabled, Command::EnableOperation) => State::OperationEnabled,
            (State::QuickStopActive, Command::DisableVoltage) => State::SwitchOnDisabled, // 12
            (State::QuickStopActive, Command::EnableOperation) => State::OperationEnabled, // 16
            (State::QuickStopActive, _) => State::QuickStopActive,
        };
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn statusword_table_of_the_notes() {
        assert_eq!(
            State::from_statusword(0x0040),
            Some(State::SwitchOnDisabled)
        );
        assert_eq!(
            State::from_statusword(0x0250),
            Some(State::SwitchOnDisabled)
        );
        assert_eq!(State::from_statusword(0x0021), Some(State::ReadyToSwitchOn));
        assert_eq!(State::from_statusword(0x0231), Some(State::ReadyToSwitchOn));
        assert_eq!(State::from_statusword(0x0023), Some(State::SwitchedOn));
        assert_eq!(
            State::from_statusword(0x0027),
            Some(State::OperationEnabled)
        );
        assert_eq!(
            State::from_statusword(0x1637),
            Some(State::OperationEnabled)
        );
        assert_eq!(State::from_statusword(0x0007), Some(State::QuickStopActive));
        assert_eq!(State::from_statusword(0x0008), Some(State::Fault));
        assert_eq!(State::from_statusword(0x0218), Some(State::Fault));
        assert_eq!(
            State::from_statusword(0x000F),
            Some(State::FaultReactionActive)
        );
        assert_eq!(
            State::from_statusword(0x0000),
            Some(State::NotReadyToSwitchOn)
        );
        assert_eq!(State::from_statusword(0x0001), None);
        assert_eq!(State::from_statusword(0x0041), None);
    }

    #[test]
    fn every_statusword_decodes_consistently() {
        for sw in 0..=u16::MAX {
            if let Some(s) = State::from_statusword(sw) {
                assert_eq!(State::from_statusword(s.statusword_bits()), Some(s));
                assert!(
                    !s.is_fault() || sw & statusword::FAULT != 0,
                    "fault states have bit 3"
                );
            }
        }
    }

    #[test]
    fn command_coding() {
        assert_eq!(Command::from_controlword(0x06), Command::Shutdown);
        assert_eq!(Command::from_controlword(0x07), Command::SwitchOn);
        assert_eq!(Command::from_controlword(0x0F), Command::EnableOperation);
        assert_eq!(Command::from_controlword(0x00), Command::DisableVoltage);
        assert_eq!(Command::from_controlword(0x0D), Command::DisableVoltage);
        assert_eq!(Command::from_controlword(0x02), Command::QuickStop);
        assert_eq!(Command::from_controlword(0x0B), Command::QuickStop);
        assert_eq!(Command::from_controlword(0x80), Command::FaultReset);
        assert_eq!(Command::from_controlword(0x010F), Command::EnableOperation);
    }

    /// Run the sequencer against the automaton with a one-step latency.
    fn run(dev: &mut DriveAutomaton, seq: &mut Sequencer, max: usize) -> (Vec<u16>, Step) {
        let mut sent = Vec::new();
        for _ in 0..max {
            let step = seq.step(dev.statusword(statusword::REMOTE));
            match step {
                Step::Send(cw) => {
                    if sent.last() != Some(&cw) {
                        sent.push(cw);
                    }
                    dev.controlword(cw);
                    dev.tick();
                }
                Step::Done(_) | Step::Failed(_) => return (sent, step),
            }
        }
        (sent, Step::Send(0))
    }

    #[test]
    fn sequencer_enables_in_three_commands() {
        let mut dev = DriveAutomaton::new();
        dev.initialised();
        let mut seq = Sequencer::new(Target::OperationEnabled, SequencerLimits::default());
        let (sent, end) = run(&mut dev, &mut seq, 20);
        assert_eq!(sent, vec![0x06, 0x07, 0x0F]);
        assert_eq!(end, Step::Done(0x0F));
        assert_eq!(dev.state(), State::OperationEnabled);
    }

    #[test]
    fn sequencer_refuses_or_resets_faults() {
        let mut dev = DriveAutomaton::new();
        dev.initialised();
        dev.fault();
        dev.tick();
        assert_eq!(dev.state(), State::Fault);
        let mut seq = Sequencer::new(Target::OperationEnabled, SequencerLimits::default());
        assert_eq!(
            run(&mut dev, &mut seq, 5).1,
            Step::Failed(EnableFailure::Fault { statusword: 0x0208 })
        );
        let limits = SequencerLimits {
            allow_fault_reset: true,
            ..SequencerLimits::default()
        };
        let mut seq = Sequencer::new(Target::OperationEnabled, limits);
        let (sent, end) = run(&mut dev, &mut seq, 50);
        assert_eq!(sent, vec![0x80, 0x06, 0x07, 0x0F]);
        assert_eq!(end, Step::Done(0x0F));
        assert_eq!(seq.fault_resets(), 1);
    }

    #[test]
    fn sequencer_bounds_a_stuck_fault_and_a_stuck_state() {
        // A drive that never leaves fault: the reset edges are bounded.
        let mut seq = Sequencer::new(
            Target::SwitchOnDisabled,
            SequencerLimits {
                allow_fault_reset: true,
                max_fault_resets: 2,
                fault_reset_hold_steps: 1,
                ..SequencerLimits::default()
            },
        );
        let mut edges = 0;
        let mut last = 0;
        let mut failed = false;
        for _ in 0..100 {
            match seq.step(0x0008) {
                Step::Send(cw) => {
                    if cw & 0x80 != 0 && last & 0x80 == 0 {
                        edges += 1;
                    }
                    last = cw;
                }
                Step::Failed(EnableFailure::Fault { .. }) => {
                    failed = true;
                    break;
                }
                other => panic!("unexpected {other:?}"),
            }
        }
        assert!(failed);
        assert_eq!(edges, 2);
        // A drive stuck in ready to switch on.
        let mut seq = Sequencer::new(
            Target::OperationEnabled,
            SequencerLimits {
                max_steps_per_state: 5,
                ..SequencerLimits::default()
            },
        );
        let mut end = None;
        for _ in 0..10 {
            if let Step::Failed(f) = seq.step(0x0231) {
                end = Some(f);
                break;
            }
        }
        assert_eq!(
            end,
            Some(EnableFailure::Timeout {
                state: Some(State::ReadyToSwitchOn),
                statusword: 0x0231
            })
        );
    }

    #[test]
    fn automaton_transitions() {
        let mut d = DriveAutomaton::new();
        d.initialised();
        d.controlword(0x06);
        d.controlword(0x07);
        d.controlword(0x0F);
        assert_eq!(d.state(), State::OperationEnabled);
        d.controlword(0x02);
        assert_eq!(d.state(), State::QuickStopActive);
        d.controlword(0x0F);
        assert_eq!(d.state(), State::OperationEnabled);
        d.controlword(0x00);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        d.controlword(0x06);
        d.controlword(0x0F);
        d.controlword(0x0F);
        assert_eq!(d.state(), State::OperationEnabled);
        d.abort_connection(AbortConnectionAction::Fault);
        assert_eq!(d.state(), State::FaultReactionActive);
        d.controlword(0x80);
        assert_eq!(
            d.state(),
            State::FaultReactionActive,
            "no reset during the reaction"
        );
        d.tick();
        assert_eq!(d.state(), State::Fault);
        assert!(!d.controlword(0x80), "bit 7 already high: no edge");
        assert!(!d.controlword(0x00));
        assert!(d.controlword(0x80));
        assert_eq!(d.state(), State::SwitchOnDisabled);
        assert_eq!(
            AbortConnectionAction::from_option_code(-3),
            AbortConnectionAction::Fault
        );
    }

    proptest! {
        #[test]
        fn automaton_any_controlwords(cws in proptest::collection::vec(any::<u16>(), 0..64)) {
            let mut d = DriveAutomaton::new();
            d.initialised();
            for cw in cws {
                d.controlword(cw);
                d.tick();
                prop_assert!(State::from_statusword(d.statusword(0)).is_some());
            }
        }

        #[test]
        fn sequencer_any_statuswords(sws in proptest::collection::vec(any::<u16>(), 0..300)) {
            let mut s = Sequencer::new(Target::OperationEnabled, SequencerLimits { allow_fault_reset: true, ..SequencerLimits::default() });
            for sw in sws {
                if let Step::Failed(_) = s.step(sw) { break; }
            }
        }
    }
}
