//! A classic CAN 2.0A data frame, independent of any socket library, and the CANopen
//! COB-ID layout of the predefined connection set (CiA 301 §7.3.3, "pre-defined
//! connection set").
//!
//! Every CANopen service of the drive backend is addressed by an 11-bit COB-ID made of a
//! 4-bit function code and the 7-bit node id: `cob_id = function << 7 | node`. The helpers
//! here build those ids and classify an arbitrary received id back into a [`CobKind`];
//! classification is total (every `u16` maps to a kind, unknown ones to
//! [`CobKind::Unknown`]) so that nothing received from the bus can make it panic.

use std::fmt;

/// Highest 11-bit identifier (CAN 2.0A).
pub const MAX_STANDARD_ID: u16 = 0x7FF;
/// Maximum payload of a classic CAN frame.
pub const MAX_DATA_LEN: usize = 8;

/// NMT service (CiA 301 §7.2.8.3.2): `[command, node]`, node 0 addresses all nodes.
pub const COB_NMT: u16 = 0x000;
/// SYNC (CiA 301 §7.2.5, object 0x1005): 0 bytes, or 1 counter byte (0x1019).
pub const COB_SYNC: u16 = 0x080;
/// EMCY base (CiA 301 §7.2.7, object 0x1014): EMCY of node n is `0x080 + n`.
pub const COB_EMCY_BASE: u16 = 0x080;
/// TPDO1..4 bases (drive → master), CiA 301 §7.3.3: `0x180/0x280/0x380/0x480 + n`.
pub const COB_TPDO_BASE: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
/// RPDO1..4 bases (master → drive), CiA 301 §7.3.3: `0x200/0x300/0x400/0x500 + n`.
pub const COB_RPDO_BASE: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
/// SDO server → client (response) base, CiA 301 §7.2.4: `0x580 + n`.
pub const COB_SDO_TX_BASE: u16 = 0x580;
/// SDO client → server (request) base, CiA 301 §7.2.4: `0x600 + n`.
pub const COB_SDO_RX_BASE: u16 = 0x600;
/// NMT error control (heartbeat / boot-up) base, CiA 301 §7.2.8.3.2: `0x700 + n`.
pub const COB_HEARTBEAT_BASE: u16 = 0x700;

/// Why a [`CanFrame`] could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// The identifier does not fit in 11 bits.
    IdOutOfRange(u16),
    /// More than 8 data bytes.
    TooLong(usize),
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            FrameError::IdOutOfRange(id) => write!(f, "CAN id 0x{id:X} exceeds 11 bits"),
            FrameError::TooLong(n) => write!(f, "{n} data bytes exceed the classic CAN 8"),
        }
    }
}

impl std::error::Error for FrameError {}

/// Why a received payload was rejected by one of the protocol decoders. Shared by all of
/// them; `Copy`, so rejecting a frame in the control cycle allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The identifier does not belong to the service being decoded.
    UnexpectedId(u16),
    /// The payload length is not one the service allows.
    Length(usize),
    /// A command, state or specifier byte with no meaning in the service.
    UnknownCommand(u8),
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            DecodeError::UnexpectedId(id) => write!(f, "unexpected CAN id 0x{id:03X}"),
            DecodeError::Length(n) => write!(f, "unexpected payload length {n}"),
            DecodeError::UnknownCommand(b) => write!(f, "unknown command byte 0x{b:02X}"),
        }
    }
}

impl std::error::Error for DecodeError {}

/// A classic CAN 2.0A data frame (11-bit id, 0..8 bytes). `Copy`, 11 bytes, no heap.
///
/// The fields are public for cheap construction in tests and pattern matching; the
/// invariants (`id <= 0x7FF`, `len <= 8`) are upheld by the constructors, and every
/// reader ([`CanFrame::payload`]) clamps, so a hand-built out-of-range frame cannot cause
/// a panic either.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    /// 11-bit identifier (COB-ID).
    pub id: u16,
    /// Number of valid bytes in `data` (0..=8).
    pub len: u8,
    /// Payload; bytes past `len` are zero when built by the constructors.
    pub data: [u8; 8],
}

impl CanFrame {
    /// Build a frame from an id and a payload of at most 8 bytes.
    pub fn new(id: u16, payload: &[u8]) -> Result<Self, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::IdOutOfRange(id));
        }
        if payload.len() > MAX_DATA_LEN {
            return Err(FrameError::TooLong(payload.len()));
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Ok(Self {
            id,
            len: payload.len() as u8,
            data,
        })
    }

    /// Build a frame from a fixed 8-byte buffer of which the first `len` bytes count.
    /// `id` is masked to 11 bits and `len` clamped to 8: for encoders whose inputs are
    /// already known to be in range.
    pub const fn from_parts(id: u16, len: usize, data: [u8; 8]) -> Self {
        let len = if len > MAX_DATA_LEN {
            MAX_DATA_LEN
        } else {
            len
        };
        Self {
            id: id & MAX_STANDARD_ID,
            len: len as u8,
            data,
        }
    }

    /// The valid payload bytes (`len` clamped to 8).
    pub fn payload(&self) -> &[u8] {
        let n = usize::from(self.len).min(MAX_DATA_LEN);
        &self.data[..n]
    }

    /// The CANopen classification of this frame's id.
    pub fn kind(&self) -> CobKind {
        CobKind::classify(self.id)
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // candump style: `183#27 02 00 10 00 00`.
        write!(f, "{:03X}#", self.id)?;
        for (i, b) in self.payload().iter().enumerate() {
            if i > 0 {
                write!(f, " ")?;
            }
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// The CANopen service an 11-bit COB-ID belongs to in the predefined connection set
/// (CiA 301 §7.3.3, table 72). `pdo` numbers are 1..=4; `node` is 1..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobKind {
    /// 0x000: NMT module control.
    Nmt,
    /// 0x080: SYNC.
    Sync,
    /// 0x081..=0x0FF: EMCY of a node.
    Emcy { node: u8 },
    /// 0x100: TIME stamp.
    Time,
    /// TPDO `pdo` of a node (drive → master).
    Tpdo { pdo: u8, node: u8 },
    /// RPDO `pdo` of a node (master → drive).
    Rpdo { pdo: u8, node: u8 },
    /// 0x581..: SDO response from a server (drive).
    SdoResponse { node: u8 },
    /// 0x601..: SDO request to a server (drive).
    SdoRequest { node: u8 },
    /// 0x701..: heartbeat or boot-up of a node.
    Heartbeat { node: u8 },
    /// Anything else: node id 0 on a per-node service, the unused function codes 0xD and
    /// 0xF (LSS 0x7E4/0x7E5 among them), ids above 0x7FF.
    Unknown(u16),
}

impl CobKind {
    /// Classify an identifier. Total: never panics, any `u16` accepted.
    pub const fn classify(id: u16) -> CobKind {
        if id > MAX_STANDARD_ID {
            return CobKind::Unknown(id);
        }
        let function = id >> 7;
        let node = (id & 0x7F) as u8;
        match (function, node) {
            (0x0, 0) => CobKind::Nmt,
            (0x1, 0) => CobKind::Sync,
            (0x1, n) => CobKind::Emcy { node: n },
            (0x2, 0) => CobKind::Time,
            (_, 0) => CobKind::Unknown(id),
            (0x3, n) => CobKind::Tpdo { pdo: 1, node: n },
            (0x4, n) => CobKind::Rpdo { pdo: 1, node: n },
            (0x5, n) => CobKind::Tpdo { pdo: 2, node: n },
            (0x6, n) => CobKind::Rpdo { pdo: 2, node: n },
            (0x7, n) => CobKind::Tpdo { pdo: 3, node: n },
            (0x8, n) => CobKind::Rpdo { pdo: 3, node: n },
            (0x9, n) => CobKind::Tpdo { pdo: 4, node: n },
            (0xA, n) => CobKind::Rpdo { pdo: 4, node: n },
            (0xB, n) => CobKind::SdoResponse { node: n },
            (0xC, n) => CobKind::SdoRequest { node: n },
            (0xE, n) => CobKind::Heartbeat { node: n },
            _ => CobKind::Unknown(id),
        }
    }
}

/// True for a valid CANopen node id (1..=127, CiA 301 §7.3.2).
pub const fn is_valid_node_id(node: u8) -> bool {
    node >= 1 && node <= 127
}

/// COB-ID of TPDO `pdo` (1..=4) of `node`; `None` out of range.
pub const fn tpdo_cob_id(pdo: u8, node: u8) -> Option<u16> {
    if pdo < 1 || pdo > 4 || !is_valid_node_id(node) {
        return None;
    }
    Some(COB_TPDO_BASE[(pdo - 1) as usize] + node as u16)
}

/// COB-ID of RPDO `pdo` (1..=4) of `node`; `None` out of range.
pub const fn rpdo_cob_id(pdo: u8, node: u8) -> Option<u16> {
    if pdo < 1 || pdo > 4 || !is_valid_node_id(node) {
        return None;
    }
    Some(COB_RPDO_BASE[(pdo - 1) as usize] + node as u16)
}

/// COB-ID of the EMCY of `node` (`0x080 + n`).
pub const fn emcy_cob_id(node: u8) -> u16 {
    COB_EMCY_BASE + (node & 0x7F) as u16
}

/// COB-ID of SDO requests to `node` (`0x600 + n`).
pub const fn sdo_request_cob_id(node: u8) -> u16 {
    COB_SDO_RX_BASE + (node & 0x7F) as u16
}

/// COB-ID of SDO responses from `node` (`0x580 + n`).
pub const fn sdo_response_cob_id(node: u8) -> u16 {
    COB_SDO_TX_BASE + (node & 0x7F) as u16
}

/// COB-ID of the heartbeat / boot-up of `node` (`0x700 + n`).
pub const fn heartbeat_cob_id(node: u8) -> u16 {
    COB_HEARTBEAT_BASE + (node & 0x7F) as u16
}

/// The SYNC frame without counter (CiA 301 §7.2.5, 0x1019 = 0).
pub const fn sync_frame() -> CanFrame {
    CanFrame::from_parts(COB_SYNC, 0, [0; 8])
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn classify_known_ids() {
        assert_eq!(CobKind::classify(0x000), CobKind::Nmt);
        assert_eq!(CobKind::classify(0x080), CobKind::Sync);
        assert_eq!(CobKind::classify(0x083), CobKind::Emcy { node: 3 });
        assert_eq!(CobKind::classify(0x181), CobKind::Tpdo { pdo: 1, node: 1 });
        assert_eq!(CobKind::classify(0x284), CobKind::Tpdo { pdo: 2, node: 4 });
        assert_eq!(CobKind::classify(0x202), CobKind::Rpdo { pdo: 1, node: 2 });
        assert_eq!(
            CobKind::classify(0x57F),
            CobKind::Rpdo { pdo: 4, node: 127 }
        );
        assert_eq!(CobKind::classify(0x581), CobKind::SdoResponse { node: 1 });
        assert_eq!(CobKind::classify(0x601), CobKind::SdoRequest { node: 1 });
        assert_eq!(CobKind::classify(0x701), CobKind::Heartbeat { node: 1 });
        assert_eq!(CobKind::classify(0x180), CobKind::Unknown(0x180));
        assert_eq!(CobKind::classify(0x7E5), CobKind::Unknown(0x7E5));
        assert_eq!(CobKind::classify(0x77F), CobKind::Heartbeat { node: 127 });
        assert_eq!(CobKind::classify(0x800), CobKind::Unknown(0x800));
        assert_eq!(CobKind::classify(0x100), CobKind::Time);
    }

    #[test]
    fn helpers_round_trip() {
        for node in 1..=127u8 {
            for pdo in 1..=4u8 {
                let t = tpdo_cob_id(pdo, node).unwrap();
                assert_eq!(CobKind::classify(t), CobKind::Tpdo { pdo, node });
                let r = rpdo_cob_id(pdo, node).unwrap();
                assert_eq!(CobKind::classify(r), CobKind::Rpdo { pdo, node });
            }
            assert_eq!(CobKind::classify(emcy_cob_id(node)), CobKind::Emcy { node });
            assert_eq!(
                CobKind::classify(sdo_request_cob_id(node)),
                CobKind::SdoRequest { node }
            );
            assert_eq!(
                CobKind::classify(sdo_response_cob_id(node)),
                CobKind::SdoResponse { node }
            );
            assert_eq!(
                CobKind::classify(heartbeat_cob_id(node)),
                CobKind::Heartbeat { node }
            );
        }
        assert_eq!(tpdo_cob_id(0, 1), None);
        assert_eq!(tpdo_cob_id(5, 1), None);
        assert_eq!(rpdo_cob_id(1, 0), None);
        assert_eq!(rpdo_cob_id(1, 128), None);
    }

    #[test]
    fn frame_constructors() {
        let f = CanFrame::new(0x123, &[1, 2, 3]).unwrap();
        assert_eq!(f.payload(), &[1, 2, 3]);
        assert_eq!(format!("{f:?}"), "123#01 02 03");
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::IdOutOfRange(0x800))
        );
        assert_eq!(CanFrame::new(1, &[0; 9]), Err(FrameError::TooLong(9)));
        let g = CanFrame::from_parts(0xFFFF, 200, [7; 8]);
        assert_eq!(g.id, 0x7FF);
        assert_eq!(g.payload().len(), 8);
        let h = CanFrame {
            id: 0xFFFF,
            len: 255,
            data: [0; 8],
        };
        assert_eq!(h.payload().len(), 8);
        assert_eq!(sync_frame().payload(), &[] as &[u8]);
    }

    proptest! {
        #[test]
        fn classify_never_panics(id in any::<u16>()) {
            let _ = CobKind::classify(id);
        }

        #[test]
        fn new_accepts_exactly_valid_inputs(id in any::<u16>(), data in proptest::collection::vec(any::<u8>(), 0..16)) {
            match CanFrame::new(id, &data) {
                Ok(f) => {
                    prop_assert!(id <= MAX_STANDARD_ID && data.len() <= 8);
                    prop_assert_eq!(f.payload(), &data[..]);
                }
                Err(_) => prop_assert!(id > MAX_STANDARD_ID || data.len() > 8),
            }
        }
    }
}
