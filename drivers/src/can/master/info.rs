//! What bring-up learnt and why it refused, in words: the drives' identities, the last
//! [`BringUpFailure`] (node, step, object `index:sub`, SDO abort code with its CiA 301
//! §7.2.4.3.17 meaning, every axis concerned), and [`NodeDiagnostics`] of one node.
//! Written by bring-up only, never in the cycle; [`SharedCanInfo`] hands them to the
//! daemon's other threads.

use std::fmt;
use std::sync::{Arc, Mutex, PoisonError};

use super::{CanMaster, NodeRt};
use crate::can::protocol::cia402::State;
use crate::can::protocol::emcy::Emcy;
use crate::can::protocol::heartbeat::NmtState;
use crate::can::protocol::identity::DriveIdentity;
use crate::can::protocol::sdo::AbortCode;
use crate::can::transport::bus::CanBus;
use crate::drive::BringUpStep;
use crate::{AXES, DriveError};

/// Why a bring-up was refused, in words: the node, the object `index:sub`, the SDO abort
/// code with its CiA 301 meaning, and every axis concerned. Bring-up errors stay small
/// `Copy` [`DriveError`]s; this is their explanation, kept by the master
/// ([`CanMaster::bring_up_failure`], [`SharedCanInfo`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BringUpFailure {
    /// First axis concerned (0-based), as in the `DriveError`.
    pub axis: usize,
    /// Its node id.
    pub node_id: u8,
    /// The step.
    pub step: BringUpStep,
    /// The object, when an SDO transfer failed or a value was refused.
    pub object: Option<(u16, u8)>,
    /// The SDO abort code, when there was one.
    pub abort: Option<AbortCode>,
    /// Every axis concerned (0-based), the first included.
    pub axes: Vec<usize>,
    /// The whole explanation.
    pub message: String,
}

impl fmt::Display for BringUpFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

/// What bring-up learnt, shared with the daemon (written only by bring-up, never in the
/// cycle).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CanInfo {
    /// The identity of each axis's drive, axis order (empty before a bring-up reached
    /// the identity step).
    pub identities: Vec<DriveIdentity>,
    /// The last bring-up refusal, cleared by a successful bring-up.
    pub failure: Option<BringUpFailure>,
}

/// A handle on the master's [`CanInfo`] for another thread (clone it before the master
/// moves into the control loop).
#[derive(Debug, Clone, Default)]
pub struct SharedCanInfo(Arc<Mutex<CanInfo>>);

impl SharedCanInfo {
    /// A copy of what is known now.
    pub fn snapshot(&self) -> CanInfo {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    pub(super) fn set(&self, info: CanInfo) {
        *self.0.lock().unwrap_or_else(PoisonError::into_inner) = info;
    }
}

/// What the master last knew about one node, for the supervisor and reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeDiagnostics {
    /// CANopen node id.
    pub node_id: u8,
    /// Last statusword received.
    pub statusword: u16,
    /// Its decoded state.
    pub state: Option<State>,
    /// Last NMT state from a heartbeat, if any was seen.
    pub nmt: Option<NmtState>,
    /// Last non-zero EMCY.
    pub last_emcy: Option<Emcy>,
    /// Consecutive cycles with incomplete TPDOs.
    pub missed_cycles: u32,
    /// Last position actual (increments).
    pub position_increments: i32,
}

/// "node 3 (axis 3), node 4 (axis 4)": the nodes of `axes` for a refusal message.
pub(super) fn axis_list(nodes: &[NodeRt], axes: &[usize]) -> String {
    axes.iter()
        .map(|&a| format!("node {} (axis {})", nodes[a].node_id, a + 1))
        .collect::<Vec<_>>()
        .join(", ")
}

impl<B: CanBus> CanMaster<B> {
    /// The identities the drives reported at the last bring-up, axis order (empty before
    /// one).
    pub fn identities(&self) -> &[DriveIdentity] {
        &self.identities
    }

    /// Why the last bring-up was refused, in words (`None` after a successful one).
    pub fn bring_up_failure(&self) -> Option<&BringUpFailure> {
        self.failure.as_ref()
    }

    /// A handle through which another thread reads the identities and the last refusal.
    pub fn shared_info(&self) -> SharedCanInfo {
        self.info.clone()
    }

    pub(super) fn publish_info(&self) {
        self.info.set(CanInfo {
            identities: self.identities.clone(),
            failure: self.failure.clone(),
        });
    }

    /// What the master knows about the node of `axis` (0-based), `None` out of range.
    pub fn diagnostics(&self, axis: usize) -> Option<NodeDiagnostics> {
        let n = self.nodes.get(axis)?;
        Some(NodeDiagnostics {
            node_id: n.node_id,
            statusword: n.values.statusword,
            state: State::from_statusword(n.values.statusword),
            nmt: n.nmt,
            last_emcy: n.last_emcy,
            missed_cycles: n.missed,
            position_increments: n.values.position_actual,
        })
    }

    /// Record why the bring-up of `axes` (the first is reported) is refused.
    pub(super) fn refuse(
        &mut self,
        axes: &[usize],
        step: BringUpStep,
        object: Option<(u16, u8)>,
        abort: Option<AbortCode>,
        code: u32,
        message: String,
    ) -> DriveError {
        let axis = axes.first().copied().unwrap_or(0);
        self.failure = Some(BringUpFailure {
            axis,
            node_id: self.nodes[axis].node_id,
            step,
            object,
            abort,
            axes: axes.to_vec(),
            message,
        });
        DriveError::BringUp { axis, step, code }
    }

    /// Keep the explanation of a bring-up outcome: none after success; after a failure
    /// without one (a bus error), the error's own words.
    pub(super) fn note_outcome(&mut self, r: Result<(), DriveError>) {
        match r {
            Ok(()) => self.failure = None,
            Err(e) if self.failure.is_none() => {
                let axis = match e {
                    DriveError::DriveFault { axis, .. }
                    | DriveError::NoResponse { axis, .. }
                    | DriveError::BringUp { axis, .. } => axis.min(AXES - 1),
                    _ => 0,
                };
                self.failure = Some(BringUpFailure {
                    axis,
                    node_id: self.nodes[axis].node_id,
                    step: match e {
                        DriveError::BringUp { step, .. } => step,
                        _ => BringUpStep::StateMachine,
                    },
                    object: None,
                    abort: None,
                    axes: vec![axis],
                    message: format!("bring-up refused: {e}"),
                });
            }
            Err(_) => {}
        }
        self.publish_info();
    }
}
