//! NMT module control (CiA 301 §7.2.8.3.1, "NMT services"): COB-ID 0x000, two bytes
//! `[command specifier, node id]`, node id 0 addressing every node.

use super::frame::{COB_NMT, CanFrame, DecodeError};

/// NMT command specifier (CiA 301 §7.2.8.3.1.1..5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    /// 0x01: start remote node → operational.
    Start,
    /// 0x02: stop remote node → stopped.
    Stop,
    /// 0x80: enter pre-operational.
    EnterPreOperational,
    /// 0x81: reset node (application and communication).
    ResetNode,
    /// 0x82: reset communication.
    ResetCommunication,
}

impl NmtCommand {
    /// The command specifier byte.
    pub const fn code(self) -> u8 {
        match self {
            NmtCommand::Start => 0x01,
            NmtCommand::Stop => 0x02,
            NmtCommand::EnterPreOperational => 0x80,
            NmtCommand::ResetNode => 0x81,
            NmtCommand::ResetCommunication => 0x82,
        }
    }

    /// Parse a command specifier byte.
    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            0x01 => Some(NmtCommand::Start),
            0x02 => Some(NmtCommand::Stop),
            0x80 => Some(NmtCommand::EnterPreOperational),
            0x81 => Some(NmtCommand::ResetNode),
            0x82 => Some(NmtCommand::ResetCommunication),
            _ => None,
        }
    }
}

/// An NMT module control request: `command` to `node` (0 = all nodes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NmtRequest {
    /// What to do.
    pub command: NmtCommand,
    /// Addressed node, 0 for all.
    pub node: u8,
}

impl NmtRequest {
    /// True when this request addresses `node` (directly or through node 0).
    pub const fn addresses(&self, node: u8) -> bool {
        self.node == 0 || self.node == node
    }
}

/// Encode an NMT request (`node` 0 = broadcast).
pub const fn encode(command: NmtCommand, node: u8) -> CanFrame {
    CanFrame::from_parts(COB_NMT, 2, [command.code(), node, 0, 0, 0, 0, 0, 0])
}

/// Decode an NMT request from any id and payload. Exactly two bytes on id 0x000, a known
/// command and a node id 0..=127.
pub fn decode(id: u16, data: &[u8]) -> Result<NmtRequest, DecodeError> {
    if id != COB_NMT {
        return Err(DecodeError::UnexpectedId(id));
    }
    let &[cmd, node] = data else {
        return Err(DecodeError::Length(data.len()));
    };
    let command = NmtCommand::from_code(cmd).ok_or(DecodeError::UnknownCommand(cmd))?;
    if node > 127 {
        return Err(DecodeError::UnknownCommand(node));
    }
    Ok(NmtRequest { command, node })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_vectors() {
        // NMT start all, pre-op node 3, stop all (candump: 000#0100, 000#8003, 000#0200).
        assert_eq!(encode(NmtCommand::Start, 0).payload(), &[0x01, 0x00]);
        assert_eq!(
            encode(NmtCommand::EnterPreOperational, 3).payload(),
            &[0x80, 0x03]
        );
        assert_eq!(encode(NmtCommand::Stop, 0).id, 0x000);
        assert_eq!(
            decode(0, &[0x82, 5]),
            Ok(NmtRequest {
                command: NmtCommand::ResetCommunication,
                node: 5
            })
        );
        assert_eq!(decode(0, &[0x03, 5]), Err(DecodeError::UnknownCommand(3)));
        assert_eq!(decode(0, &[0x01]), Err(DecodeError::Length(1)));
        assert_eq!(
            decode(0x80, &[0x01, 0]),
            Err(DecodeError::UnexpectedId(0x80))
        );
        assert!(decode(0, &[0x01, 0]).is_ok_and(|r| r.addresses(9)));
    }

    proptest! {
        #[test]
        fn decode_any_frame(id in any::<u16>(), data in proptest::collection::vec(any::<u8>(), 0..12)) {
            if let Ok(req) = decode(id, &data) {
                let f = encode(req.command, req.node);
                prop_assert_eq!(f.payload(), &data[..]);
            }
        }
    }
}
