//! NMT error control by heartbeat (CiA 301 §7.2.8.3.2.2) and the boot-up message
//! (§7.2.8.3.2.3): COB-ID `0x700 + n`, one byte with the producer's NMT state. The
//! producer period is object 0x1017 (u16 ms), the consumer entries object 0x1016
//! (`node << 16 | time_ms`, u32 per sub-index).

use super::frame::{COB_HEARTBEAT_BASE, CanFrame, CobKind, DecodeError, heartbeat_cob_id};

/// NMT state reported in a heartbeat (CiA 301 table 53).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    /// 0x00: the boot-up message (node entered pre-operational after initialisation).
    BootUp,
    /// 0x04: stopped.
    Stopped,
    /// 0x05: operational.
    Operational,
    /// 0x7F: pre-operational.
    PreOperational,
}

impl NmtState {
    /// The state byte on the wire.
    pub const fn code(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// Parse a state byte. Bit 7 is the node-guarding toggle bit (reserved, 0, in
    /// heartbeats) and is ignored.
    pub const fn from_code(code: u8) -> Option<Self> {
        match code & 0x7F {
            0x00 => Some(NmtState::BootUp),
            0x04 => Some(NmtState::Stopped),
            0x05 => Some(NmtState::Operational),
            0x7F => Some(NmtState::PreOperational),
            _ => None,
        }
    }
}

/// A decoded heartbeat or boot-up message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    /// Producer node id.
    pub node: u8,
    /// Its NMT state.
    pub state: NmtState,
}

/// Encode the heartbeat (or, with [`NmtState::BootUp`], the boot-up message) of `node`.
pub const fn encode(node: u8, state: NmtState) -> CanFrame {
    CanFrame::from_parts(
        heartbeat_cob_id(node),
        1,
        [state.code(), 0, 0, 0, 0, 0, 0, 0],
    )
}

/// Decode a heartbeat from any id and payload: id `0x701..=0x77F`, exactly one byte.
pub fn decode(id: u16, data: &[u8]) -> Result<Heartbeat, DecodeError> {
    let CobKind::Heartbeat { node } = CobKind::classify(id) else {
        return Err(DecodeError::UnexpectedId(id));
    };
    let &[state] = data else {
        return Err(DecodeError::Length(data.len()));
    };
    let state = NmtState::from_code(state).ok_or(DecodeError::UnknownCommand(state))?;
    Ok(Heartbeat { node, state })
}

/// Value of one heartbeat consumer entry (object 0x1016 sub 1..): watch `node`, time out
/// after `time_ms` (0 disables the entry).
pub const fn consumer_entry(node: u8, time_ms: u16) -> u32 {
    ((node as u32) << 16) | time_ms as u32
}

/// Split a heartbeat consumer entry into `(node, time_ms)`.
pub const fn split_consumer_entry(value: u32) -> (u8, u16) {
    (((value >> 16) & 0xFF) as u8, (value & 0xFFFF) as u16)
}

const _: () = assert!(COB_HEARTBEAT_BASE == 0x700);

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_vectors() {
        assert_eq!(encode(1, NmtState::BootUp).id, 0x701);
        assert_eq!(encode(1, NmtState::BootUp).payload(), &[0x00]);
        assert_eq!(encode(4, NmtState::PreOperational).payload(), &[0x7F]);
        assert_eq!(
            decode(0x703, &[0x05]),
            Ok(Heartbeat {
                node: 3,
                state: NmtState::Operational
            })
        );
        // Node-guarding toggle bit ignored.
        assert_eq!(
            decode(0x703, &[0x84]).map(|h| h.state),
            Ok(NmtState::Stopped)
        );
        assert_eq!(decode(0x703, &[0x06]), Err(DecodeError::UnknownCommand(6)));
        assert_eq!(decode(0x703, &[]), Err(DecodeError::Length(0)));
        assert_eq!(decode(0x700, &[0]), Err(DecodeError::UnexpectedId(0x700)));
        assert_eq!(decode(0x603, &[0]), Err(DecodeError::UnexpectedId(0x603)));
        assert_eq!(consumer_entry(0x7F, 250), 0x007F_00FA);
        assert_eq!(split_consumer_entry(0x007F_00FA), (0x7F, 250));
    }

    proptest! {
        #[test]
        fn decode_any_frame(id in any::<u16>(), data in proptest::collection::vec(any::<u8>(), 0..12)) {
            if let Ok(hb) = decode(id, &data) {
                prop_assert_eq!(encode(hb.node, hb.state).id, id);
                prop_assert_eq!(data.len(), 1);
            }
        }
    }
}
