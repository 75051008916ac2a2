//! Process data objects (CiA 301 §7.2.2, PDO; §7.5.2.35–38, objects 0x1400–0x1BFF):
//! declarative mappings, RPDO encoding, TPDO decoding, and the SDO writes that configure
//! a mapping in the order drives accept.
//!
//! A mapping is a list of [`MappedObject`]s, each `index << 16 | sub << 8 | bits` in the
//! mapping parameter (0x16xx for RPDOs, 0x1Axx for TPDOs); the mapped objects are packed
//! little endian in that order into at most 8 bytes. The drive backend maps only whole
//! bytes (8/16/32-bit objects), which covers every CiA 402 process value it uses.
//!
//! Dummy entries (CiA 301 §7.4.7.1, "dummy mapping"): an RPDO entry may name one of the
//! static data-type objects 0x0002 INTEGER8, 0x0003 INTEGER16, 0x0004 INTEGER32, 0x0005
//! UNSIGNED8, 0x0006 UNSIGNED16, 0x0007 UNSIGNED32 (sub 0, the type's length): the
//! receiving node skips that many bytes. With them one frame can carry values for several
//! nodes, each mapping its own bytes and skipping the others' ([`broadcast_torque_mapping`]).
//!
//! Configuration order (CiA 301 §7.2.2.4, "PDO mapping procedure"):
//! 1. disable the PDO: COB-ID (sub 1 of 0x14xx / 0x18xx) with bit 31 set;
//! 2. mapping count (sub 0 of 0x16xx / 0x1Axx) = 0;
//! 3. the entries, sub 1..;
//! 4. mapping count = number of entries;
//! 5. transmission type (sub 2 of the communication parameter) = 1, on every SYNC;
//! 6. COB-ID with bit 31 clear.

use std::fmt;

use super::frame::{rpdo_cob_id, tpdo_cob_id};
use super::sdo::SdoData;

/// Maximum number of entries of one mapping supported here (8 bytes, whole bytes).
pub const MAX_ENTRIES: usize = 8;
/// COB-ID bit 31: the PDO does not exist / is not valid (CiA 301 table 70).
pub const COB_ID_INVALID: u32 = 1 << 31;
/// COB-ID bit 30: no RTR allowed on this PDO (TPDOs).
pub const COB_ID_NO_RTR: u32 = 1 << 30;
/// Transmission type 1: synchronous, on every SYNC (CiA 301 table 71).
pub const TRANSMISSION_SYNC_EVERY: u8 = 1;

/// Direction of a PDO seen from the drive (CiA 301 naming).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoKind {
    /// Receive PDO: master → drive (commands).
    Rpdo,
    /// Transmit PDO: drive → master (feedback).
    Tpdo,
}

impl PdoKind {
    /// Communication parameter index of PDO `pdo` (1..=4): 0x1400+ / 0x1800+.
    pub const fn comm_index(self, pdo: u8) -> u16 {
        let off = pdo.saturating_sub(1) as u16;
        match self {
            PdoKind::Rpdo => 0x1400 + off,
            PdoKind::Tpdo => 0x1800 + off,
        }
    }

    /// Mapping parameter index of PDO `pdo` (1..=4): 0x1600+ / 0x1A00+.
    pub const fn map_index(self, pdo: u8) -> u16 {
        let off = pdo.saturating_sub(1) as u16;
        match self {
            PdoKind::Rpdo => 0x1600 + off,
            PdoKind::Tpdo => 0x1A00 + off,
        }
    }

    /// The default COB-ID of PDO `pdo` of `node` (predefined connection set), 0 when out
    /// of range.
    pub const fn default_cob_id(self, pdo: u8, node: u8) -> u16 {
        let id = match self {
            PdoKind::Rpdo => rpdo_cob_id(pdo, node),
            PdoKind::Tpdo => tpdo_cob_id(pdo, node),
        };
        match id {
            Some(id) => id,
            None => 0,
        }
    }
}

/// One mapping entry: an object dictionary entry and its length in bits.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct MappedObject {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Length in bits.
    pub bits: u8,
}

impl fmt::Debug for MappedObject {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X}:{:02X}/{}", self.index, self.sub, self.bits)
    }
}

impl MappedObject {
    /// 0x6040 controlword (u16).
    pub const CONTROLWORD: Self = Self::new(0x6040, 0, 16);
    /// 0x6041 statusword (u16).
    pub const STATUSWORD: Self = Self::new(0x6041, 0, 16);
    /// 0x6060 modes of operation (i8).
    pub const MODES_OF_OPERATION: Self = Self::new(0x6060, 0, 8);
    /// 0x6061 modes of operation display (i8).
    pub const MODES_OF_OPERATION_DISPLAY: Self = Self::new(0x6061, 0, 8);
    /// 0x6064 position actual value (i32, increments).
    pub const POSITION_ACTUAL: Self = Self::new(0x6064, 0, 32);
    /// 0x606C velocity actual value (i32, velocity units: increments/s here).
    pub const VELOCITY_ACTUAL: Self = Self::new(0x606C, 0, 32);
    /// 0x6071 target torque (i16, per mille of 0x6076).
    pub const TARGET_TORQUE: Self = Self::new(0x6071, 0, 16);
    /// 0x6077 torque actual value (i16, per mille of 0x6076).
    pub const TORQUE_ACTUAL: Self = Self::new(0x6077, 0, 16);

    /// An entry.
    pub const fn new(index: u16, sub: u8, bits: u8) -> Self {
        Self { index, sub, bits }
    }

    /// The dummy entry of data-type object `index` (0x0002..=0x0007), with the type's
    /// length; `None` for other indices.
    pub const fn dummy(index: u16) -> Option<Self> {
        match dummy_bits(index) {
            Some(bits) => Some(Self::new(index, 0, bits)),
            None => None,
        }
    }

    /// An INTEGER16 dummy (0x0003): skips 2 bytes.
    pub const DUMMY_I16: Self = Self::new(0x0003, 0, 16);

    /// True for a CiA 301 dummy entry: a data-type object 0x0002..=0x0007, sub 0, with
    /// exactly the type's length.
    pub const fn is_dummy(self) -> bool {
        match dummy_bits(self.index) {
            Some(bits) => self.sub == 0 && self.bits == bits,
            None => false,
        }
    }

    /// The 32-bit value written to the mapping parameter: `index << 16 | sub << 8 | bits`.
    pub const fn entry(self) -> u32 {
        ((self.index as u32) << 16) | ((self.sub as u32) << 8) | self.bits as u32
    }

    /// Parse a mapping parameter value.
    pub const fn from_entry(value: u32) -> Self {
        Self {
            index: (value >> 16) as u16,
            sub: (value >> 8) as u8,
            bits: value as u8,
        }
    }

    /// The CiA 402 process value this entry carries, if it is one the backend knows.
    pub const fn signal(self) -> Option<Signal> {
        if self.sub != 0 {
            return None;
        }
        Some(match self.index {
            0x6040 => Signal::Controlword,
            0x6041 => Signal::Statusword,
            0x6060 => Signal::ModesOfOperation,
            0x6061 => Signal::ModesOfOperationDisplay,
            0x6064 => Signal::PositionActual,
            0x606C => Signal::VelocityActual,
            0x6071 => Signal::TargetTorque,
            0x6077 => Signal::TorqueActual,
            _ => return None,
        })
    }
}

/// Length in bits of the static data type `index` usable as a dummy entry (CiA 301
/// table 44): 0x0002 INTEGER8, 0x0003 INTEGER16, 0x0004 INTEGER32, 0x0005 UNSIGNED8,
/// 0x0006 UNSIGNED16, 0x0007 UNSIGNED32.
pub const fn dummy_bits(index: u16) -> Option<u8> {
    match index {
        0x0002 | 0x0005 => Some(8),
        0x0003 | 0x0006 => Some(16),
        0x0004 | 0x0007 => Some(32),
        _ => None,
    }
}

/// The RPDO mapping of the drive of `axis` (0-based) in the broadcast-torque layout: one
/// frame of `axes` INTEGER16 torques in axis order; this drive maps 0x6071 target torque
/// on its own two bytes and INTEGER16 dummies (0x0003) on the others'. `None` when
/// `axis >= axes` or the frame would exceed 8 bytes.
pub fn broadcast_torque_mapping(axis: usize, axes: usize) -> Option<PdoMapping> {
    if axis >= axes || axes > 4 {
        return None;
    }
    let mut objs = [MappedObject::DUMMY_I16; 4];
    objs[axis] = MappedObject::TARGET_TORQUE;
    PdoMapping::new(PdoKind::Rpdo, &objs[..axes]).ok()
}

/// The payload of the broadcast-torque RPDO: `torques` (per mille) INTEGER16 little
/// endian in axis order; returns the bytes and the length (2 per axis).
pub fn pack_torques<const N: usize>(torques: &[i16; N]) -> ([u8; 8], usize) {
    let mut out = [0u8; 8];
    for (chunk, t) in out.chunks_exact_mut(2).zip(torques) {
        chunk.copy_from_slice(&t.to_le_bytes());
    }
    (out, (2 * N).min(8))
}

/// The CiA 402 process values the backend maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// 0x6040, RPDO.
    Controlword,
    /// 0x6041, TPDO.
    Statusword,
    /// 0x6060, RPDO.
    ModesOfOperation,
    /// 0x6061, TPDO.
    ModesOfOperationDisplay,
    /// 0x6064, TPDO.
    PositionActual,
    /// 0x606C, TPDO.
    VelocityActual,
    /// 0x6071, RPDO.
    TargetTorque,
    /// 0x6077, TPDO.
    TorqueActual,
}

impl Signal {
    /// Every signal.
    pub const ALL: [Signal; 8] = [
        Signal::Controlword,
        Signal::Statusword,
        Signal::ModesOfOperation,
        Signal::ModesOfOperationDisplay,
        Signal::PositionActual,
        Signal::VelocityActual,
        Signal::TargetTorque,
        Signal::TorqueActual,
    ];

    /// The mapping entry of this signal.
    pub const fn object(self) -> MappedObject {
        match self {
            Signal::Controlword => MappedObject::CONTROLWORD,
            Signal::Statusword => MappedObject::STATUSWORD,
            Signal::ModesOfOperation => MappedObject::MODES_OF_OPERATION,
            Signal::ModesOfOperationDisplay => MappedObject::MODES_OF_OPERATION_DISPLAY,
            Signal::PositionActual => MappedObject::POSITION_ACTUAL,
            Signal::VelocityActual => MappedObject::VELOCITY_ACTUAL,
            Signal::TargetTorque => MappedObject::TARGET_TORQUE,
            Signal::TorqueActual => MappedObject::TORQUE_ACTUAL,
        }
    }

    /// The PDO direction this signal can be mapped into.
    pub const fn kind(self) -> PdoKind {
        match self {
            Signal::Controlword | Signal::ModesOfOperation | Signal::TargetTorque => PdoKind::Rpdo,
            _ => PdoKind::Tpdo,
        }
    }

    const fn bit(self) -> u16 {
        1 << (self as u16)
    }
}

/// A set of [`Signal`]s (bit set, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SignalSet(u16);

impl SignalSet {
    /// The empty set.
    pub const EMPTY: Self = Self(0);

    /// Add a signal.
    pub const fn with(self, s: Signal) -> Self {
        Self(self.0 | s.bit())
    }

    /// Membership.
    pub const fn contains(self, s: Signal) -> bool {
        self.0 & s.bit() != 0
    }

    /// Union.
    pub const fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }

    /// Intersection is non-empty.
    pub const fn intersects(self, other: Self) -> bool {
        self.0 & other.0 != 0
    }

    /// True when empty.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

/// The process values of one drive, both directions. The master writes the RPDO fields
/// and reads the TPDO fields; the emulator does the opposite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PdoValues {
    /// 0x6040.
    pub controlword: u16,
    /// 0x6041.
    pub statusword: u16,
    /// 0x6060.
    pub modes_of_operation: i8,
    /// 0x6061.
    pub modes_of_operation_display: i8,
    /// 0x6064, increments.
    pub position_actual: i32,
    /// 0x606C, increments/s.
    pub velocity_actual: i32,
    /// 0x6071, per mille of rated torque.
    pub target_torque: i16,
    /// 0x6077, per mille of rated torque.
    pub torque_actual: i16,
}

impl PdoValues {
    /// The raw value of a signal, zero-extended to 32 bits.
    pub const fn get(&self, s: Signal) -> u32 {
        match s {
            Signal::Controlword => self.controlword as u32,
            Signal::Statusword => self.statusword as u32,
            Signal::ModesOfOperation => self.modes_of_operation as u8 as u32,
            Signal::ModesOfOperationDisplay => self.modes_of_operation_display as u8 as u32,
            Signal::PositionActual => self.position_actual as u32,
            Signal::VelocityActual => self.velocity_actual as u32,
            Signal::TargetTorque => self.target_torque as u16 as u32,
            Signal::TorqueActual => self.torque_actual as u16 as u32,
        }
    }

    /// Set a signal from raw little-endian bits (truncated to the signal's size).
    pub const fn set(&mut self, s: Signal, raw: u32) {
        match s {
            Signal::Controlword => self.controlword = raw as u16,
            Signal::Statusword => self.statusword = raw as u16,
            Signal::ModesOfOperation => self.modes_of_operation = raw as u8 as i8,
            Signal::ModesOfOperationDisplay => self.modes_of_operation_display = raw as u8 as i8,
            Signal::PositionActual => self.position_actual = raw as i32,
            Signal::VelocityActual => self.velocity_actual = raw as i32,
            Signal::TargetTorque => self.target_torque = raw as u16 as i16,
            Signal::TorqueActual => self.torque_actual = raw as u16 as i16,
        }
    }
}

/// Why a mapping was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MappingError {
    /// More than [`MAX_ENTRIES`] entries.
    TooManyEntries(usize),
    /// The entries add up to more than 64 bits.
    TooLong {
        /// Total bits.
        bits: u32,
    },
    /// An entry that is not a whole number of bytes (8, 16, 24 or 32 bits).
    NotByteAligned(MappedObject),
    /// An object the backend does not know (strict mappings only).
    UnknownObject(MappedObject),
    /// A known object with the wrong length.
    WrongSize(MappedObject),
    /// A known object in the wrong direction (e.g. statusword in an RPDO).
    WrongDirection(MappedObject),
    /// The same signal twice in one mapping.
    Duplicate(MappedObject),
}

impl fmt::Display for MappingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MappingError::TooManyEntries(n) => {
                write!(
                    f,
                    "{n} mapping entries, at most {MAX_ENTRIES} are supported"
                )
            }
            MappingError::TooLong { bits } => write!(f, "mapping of {bits} bits exceeds 64"),
            MappingError::NotByteAligned(o) => write!(f, "{o:?} is not a whole number of bytes"),
            MappingError::UnknownObject(o) => write!(f, "{o:?} is not a known CiA 402 object"),
            MappingError::WrongSize(o) => write!(f, "{o:?} has the wrong length"),
            MappingError::WrongDirection(o) => {
                write!(f, "{o:?} cannot be mapped in this PDO direction")
            }
            MappingError::Duplicate(o) => write!(f, "{o:?} is mapped twice"),
        }
    }
}

impl std::error::Error for MappingError {}

/// Why a received PDO was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoError {
    /// Payload length differs from the mapping's (CiA 301: a short PDO is not processed,
    /// EMCY 0x8210; a long one is EMCY 0x8220).
    Length {
        /// Bytes the mapping needs.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
}

impl fmt::Display for PdoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            PdoError::Length { expected, got } => {
                write!(f, "PDO of {got} bytes, the mapping has {expected}")
            }
        }
    }
}

impl std::error::Error for PdoError {}

/// A compiled mapping: fixed capacity, `Copy`, no heap, so encoding and decoding in the
/// control cycle allocate nothing.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct PdoMapping {
    entries: [MappedObject; MAX_ENTRIES],
    count: u8,
}

impl fmt::Debug for PdoMapping {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.entries()).finish()
    }
}

impl PdoMapping {
    /// A strict mapping for the master: only known CiA 402 signals, in the direction
    /// `kind`, with their exact sizes, each at most once, ≤ 64 bits; in an RPDO also
    /// dummy entries ([`MappedObject::is_dummy`]), which carry nothing.
    pub fn new(kind: PdoKind, objects: &[MappedObject]) -> Result<Self, MappingError> {
        let m = Self::generic(objects)?;
        let mut seen = SignalSet::EMPTY;
        for &o in m.entries() {
            if kind == PdoKind::Rpdo && o.is_dummy() {
                continue;
            }
            let s = o.signal().ok_or(MappingError::UnknownObject(o))?;
            if s.object().bits != o.bits {
                return Err(MappingError::WrongSize(o));
            }
            if s.kind() != kind {
                return Err(MappingError::WrongDirection(o));
            }
            if seen.contains(s) {
                return Err(MappingError::Duplicate(o));
            }
            seen = seen.with(s);
        }
        Ok(m)
    }

    /// A permissive mapping (any whole-byte objects, ≤ 64 bits): unknown objects encode
    /// as zeros and are skipped when decoding. The emulator uses it after checking the
    /// entries against its own object dictionary.
    pub fn generic(objects: &[MappedObject]) -> Result<Self, MappingError> {
        if objects.len() > MAX_ENTRIES {
            return Err(MappingError::TooManyEntries(objects.len()));
        }
        let mut bits = 0u32;
        let mut entries = [MappedObject::default(); MAX_ENTRIES];
        for (slot, &o) in entries.iter_mut().zip(objects) {
            if o.bits == 0 || o.bits % 8 != 0 || o.bits > 32 {
                return Err(MappingError::NotByteAligned(o));
            }
            bits += u32::from(o.bits);
            *slot = o;
        }
        if bits > 64 {
            return Err(MappingError::TooLong { bits });
        }
        Ok(Self {
            entries,
            count: objects.len() as u8,
        })
    }

    /// The entries in order.
    pub fn entries(&self) -> &[MappedObject] {
        &self.entries[..usize::from(self.count).min(MAX_ENTRIES)]
    }

    /// Payload length in bytes.
    pub fn byte_len(&self) -> usize {
        self.entries().iter().map(|o| usize::from(o.bits / 8)).sum()
    }

    /// The known signals this mapping carries.
    pub fn signals(&self) -> SignalSet {
        self.entries()
            .iter()
            .filter_map(|o| o.signal())
            .fold(SignalSet::EMPTY, SignalSet::with)
    }

    /// Pack `values` into a payload; returns the bytes and the length.
    pub fn encode(&self, values: &PdoValues) -> ([u8; 8], usize) {
        let mut out = [0u8; 8];
        let mut at = 0usize;
        for o in self.entries() {
            let n = usize::from(o.bits / 8);
            let raw = o.signal().map_or(0, |s| values.get(s)).to_le_bytes();
            for (dst, src) in out.iter_mut().skip(at).take(n).zip(raw) {
                *dst = src;
            }
            at += n;
        }
        (out, at.min(8))
    }

    /// Unpack a received payload into `values`; returns the signals updated. The payload
    /// must have exactly the mapping's length; on error `values` is left untouched.
    pub fn decode(&self, data: &[u8], values: &mut PdoValues) -> Result<SignalSet, PdoError> {
        let expected = self.byte_len();
        if data.len() != expected {
            return Err(PdoError::Length {
                expected,
                got: data.len(),
            });
        }
        let mut updated = SignalSet::EMPTY;
        let mut at = 0usize;
        for o in self.entries() {
            let n = usize::from(o.bits / 8);
            if let Some(s) = o.signal() {
                let mut raw = [0u8; 4];
                for (dst, src) in raw.iter_mut().zip(data.iter().skip(at).take(n)) {
                    *dst = *src;
                }
                values.set(s, u32::from_le_bytes(raw));
                updated = updated.with(s);
            }
            at += n;
        }
        Ok(updated)
    }
}

/// One SDO write of a configuration sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoWrite {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// The value.
    pub data: SdoData,
}

impl SdoWrite {
    const fn new(index: u16, sub: u8, data: SdoData) -> Self {
        Self { index, sub, data }
    }
}

/// The SDO writes that configure PDO `pdo` (1..=4) of `node`, appended to `out` in the
/// CiA 301 order of the module documentation. With `mapping == None` the PDO is only
/// disabled (COB-ID bit 31 set), so that unused PDOs cost no bus time.
pub fn configuration_writes(
    kind: PdoKind,
    pdo: u8,
    node: u8,
    mapping: Option<&PdoMapping>,
    out: &mut Vec<SdoWrite>,
) {
    configuration_writes_with_cob_id(kind, pdo, kind.default_cob_id(pdo, node), mapping, out);
}

/// As [`configuration_writes`], with the COB-ID `cob_id` instead of the predefined
/// connection set's (e.g. an RPDO that several nodes receive: the broadcast torque).
pub fn configuration_writes_with_cob_id(
    kind: PdoKind,
    pdo: u8,
    cob_id: u16,
    mapping: Option<&PdoMapping>,
    out: &mut Vec<SdoWrite>,
) {
    let comm = kind.comm_index(pdo);
    let map = kind.map_index(pdo);
    let flags = match kind {
        PdoKind::Rpdo => 0,
        PdoKind::Tpdo => COB_ID_NO_RTR,
    };
    let cob = u32::from(cob_id) | flags;
    out.push(SdoWrite::new(comm, 1, SdoData::u32(cob | COB_ID_INVALID)));
    let Some(m) = mapping else {
        return;
    };
    out.push(SdoWrite::new(map, 0, SdoData::u8(0)));
    for (i, o) in m.entries().iter().enumerate() {
        out.push(SdoWrite::new(map, i as u8 + 1, SdoData::u32(o.entry())));
    }
    out.push(SdoWrite::new(map, 0, SdoData::u8(m.entries().len() as u8)));
    out.push(SdoWrite::new(comm, 2, SdoData::u8(TRANSMISSION_SYNC_EVERY)));
    out.push(SdoWrite::new(comm, 1, SdoData::u32(cob)));
}

/// What the PDO tests here and the master's tests compare writes with.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::SdoWrite;

    /// The SDO writes as `(index, sub, value)`.
    pub(crate) fn triples(writes: &[SdoWrite]) -> Vec<(u16, u8, u32)> {
        writes
            .iter()
            .map(|s| (s.index, s.sub, s.data.as_u32()))
            .collect()
    }

    /// RPDO1 of the broadcast-torque layout for the third of four axes: COB-ID 0x200
    /// disabled, the mapping with dummies (0x0003) around its torque, enabled again.
    pub(crate) const BROADCAST_RPDO1_NODE3_WRITES: [(u16, u8, u32); 9] = [
        (0x1400, 1, 0x8000_0200),
        (0x1600, 0, 0),
        (0x1600, 1, 0x0003_0010),
        (0x1600, 2, 0x0003_0010),
        (0x1600, 3, 0x6071_0010),
        (0x1600, 4, 0x0003_0010),
        (0x1600, 0, 4),
        (0x1400, 2, 1),
        (0x1400, 1, 0x0000_0200),
    ];
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn tpdo1() -> PdoMapping {
        PdoMapping::new(
            PdoKind::Tpdo,
            &[MappedObject::STATUSWORD, MappedObject::POSITION_ACTUAL],
        )
        .unwrap()
    }

    #[test]
    fn entries_match_the_notes() {
        assert_eq!(MappedObject::CONTROLWORD.entry(), 0x6040_0010);
        assert_eq!(MappedObject::TARGET_TORQUE.entry(), 0x6071_0010);
        assert_eq!(MappedObject::STATUSWORD.entry(), 0x6041_0010);
        assert_eq!(MappedObject::POSITION_ACTUAL.entry(), 0x6064_0020);
        assert_eq!(MappedObject::VELOCITY_ACTUAL.entry(), 0x606C_0020);
        assert_eq!(
            MappedObject::from_entry(0x6064_0020),
            MappedObject::POSITION_ACTUAL
        );
        assert_eq!(PdoKind::Rpdo.comm_index(1), 0x1400);
        assert_eq!(PdoKind::Tpdo.map_index(2), 0x1A01);
        assert_eq!(PdoKind::Tpdo.default_cob_id(1, 3), 0x183);
    }

    #[test]
    fn rpdo_encode_known_bytes() {
        let m = PdoMapping::new(
            PdoKind::Rpdo,
            &[MappedObject::CONTROLWORD, MappedObject::TARGET_TORQUE],
        )
        .unwrap();
        let v = PdoValues {
            controlword: 0x000F,
            target_torque: -100,
            ..PdoValues::default()
        };
        let (d, n) = m.encode(&v);
        assert_eq!(&d[..n], &[0x0F, 0x00, 0x9C, 0xFF]);
    }

    #[test]
    fn tpdo_decode_known_bytes() {
        let mut v = PdoValues::default();
        // statusword 0x0237 (operation enabled), position 0x00100000 (one rev at 2^20).
        let got = tpdo1()
            .decode(&[0x37, 0x02, 0x00, 0x00, 0x10, 0x00], &mut v)
            .unwrap();
        assert!(got.contains(Signal::Statusword) && got.contains(Signal::PositionActual));
        assert!(!got.contains(Signal::VelocityActual));
        assert_eq!(v.statusword, 0x0237);
        assert_eq!(v.position_actual, 1 << 20);
        assert_eq!(
            tpdo1().decode(&[0; 5], &mut v),
            Err(PdoError::Length {
                expected: 6,
                got: 5
            })
        );
        assert_eq!(v.statusword, 0x0237, "untouched on error");
    }

    #[test]
    fn strict_mapping_rejects() {
        assert_eq!(
            PdoMapping::new(PdoKind::Rpdo, &[MappedObject::STATUSWORD]),
            Err(MappingError::WrongDirection(MappedObject::STATUSWORD))
        );
        let odd = MappedObject::new(0x6041, 0, 32);
        assert_eq!(
            PdoMapping::new(PdoKind::Tpdo, &[odd]),
            Err(MappingError::WrongSize(odd))
        );
        let unknown = MappedObject::new(0x2000, 1, 16);
        assert_eq!(
            PdoMapping::new(PdoKind::Tpdo, &[unknown]),
            Err(MappingError::UnknownObject(unknown))
        );
        assert_eq!(
            PdoMapping::new(
                PdoKind::Tpdo,
                &[MappedObject::POSITION_ACTUAL, MappedObject::POSITION_ACTUAL]
            ),
            Err(MappingError::Duplicate(MappedObject::POSITION_ACTUAL))
        );
        assert_eq!(
            PdoMapping::generic(&[MappedObject::POSITION_ACTUAL; 3]),
            Err(MappingError::TooLong { bits: 96 })
        );
        assert_eq!(
            PdoMapping::generic(&[MappedObject::new(1, 0, 8); 9]),
            Err(MappingError::TooManyEntries(9))
        );
        let bit = MappedObject::new(0x6041, 0, 1);
        assert_eq!(
            PdoMapping::generic(&[bit]),
            Err(MappingError::NotByteAligned(bit))
        );
    }

    #[test]
    fn configuration_order() {
        let mut w = Vec::new();
        configuration_writes(PdoKind::Tpdo, 1, 2, Some(&tpdo1()), &mut w);
        let seq = fixtures::triples(&w);
        assert_eq!(
            seq,
            vec![
                (0x1800, 1, 0xC000_0182),
                (0x1A00, 0, 0),
                (0x1A00, 1, 0x6041_0010),
                (0x1A00, 2, 0x6064_0020),
                (0x1A00, 0, 2),
                (0x1800, 2, 1),
                (0x1800, 1, 0x4000_0182),
            ]
        );
        w.clear();
        configuration_writes(PdoKind::Rpdo, 3, 2, None, &mut w);
        assert_eq!(w.len(), 1);
        assert_eq!(
            (w[0].index, w[0].sub, w[0].data.as_u32()),
            (0x1402, 1, 0x8000_0402)
        );
    }

    #[test]
    fn dummy_entries() {
        for (index, bits) in [
            (0x0002, 8),
            (0x0003, 16),
            (0x0004, 32),
            (0x0005, 8),
            (0x0006, 16),
            (0x0007, 32),
        ] {
            let d = MappedObject::dummy(index).unwrap();
            assert_eq!(d.entry(), (u32::from(index) << 16) | bits, "{d:?}");
            assert!(d.is_dummy());
            assert!(!MappedObject::new(index, 0, bits as u8 * 2).is_dummy());
            assert!(!MappedObject::new(index, 1, bits as u8).is_dummy());
        }
        assert_eq!(MappedObject::dummy(0x0008), None);
        assert_eq!(MappedObject::DUMMY_I16.entry(), 0x0003_0010);
        assert!(!MappedObject::TARGET_TORQUE.is_dummy());
        // Accepted in RPDOs only.
        let m = PdoMapping::new(
            PdoKind::Rpdo,
            &[MappedObject::DUMMY_I16, MappedObject::TARGET_TORQUE],
        )
        .unwrap();
        assert_eq!(m.byte_len(), 4);
        assert_eq!(
            PdoMapping::new(
                PdoKind::Tpdo,
                &[MappedObject::DUMMY_I16, MappedObject::STATUSWORD]
            ),
            Err(MappingError::UnknownObject(MappedObject::DUMMY_I16))
        );
    }

    #[test]
    fn broadcast_torque_each_axis_takes_its_own_bytes() {
        let torques = [100i16, -200, 300, -32768];
        let (d, n) = pack_torques(&torques);
        assert_eq!(n, 8);
        assert_eq!(d, [0x64, 0x00, 0x38, 0xFF, 0x2C, 0x01, 0x00, 0x80]);
        for (axis, &torque) in torques.iter().enumerate() {
            let m = broadcast_torque_mapping(axis, 4).unwrap();
            assert_eq!(m.byte_len(), 8);
            let entries: Vec<u32> = m.entries().iter().map(|o| o.entry()).collect();
            for (i, e) in entries.iter().enumerate() {
                let want = if i == axis { 0x6071_0010 } else { 0x0003_0010 };
                assert_eq!(*e, want, "axis {axis} entry {i}");
            }
            let mut v = PdoValues {
                controlword: 0x0F,
                ..PdoValues::default()
            };
            let got = m.decode(&d[..n], &mut v).unwrap();
            assert_eq!(got, SignalSet::EMPTY.with(Signal::TargetTorque));
            assert_eq!(v.target_torque, torque);
            assert_eq!(v.controlword, 0x0F, "untouched");
        }
        assert!(broadcast_torque_mapping(4, 4).is_none());
        assert!(broadcast_torque_mapping(0, 5).is_none());
        assert_eq!(pack_torques(&[1i16, 2]).1, 4);
        let mut w = Vec::new();
        configuration_writes_with_cob_id(
            PdoKind::Rpdo,
            1,
            0x200,
            broadcast_torque_mapping(2, 4).as_ref(),
            &mut w,
        );
        let seq = fixtures::triples(&w);
        assert_eq!(seq, fixtures::BROADCAST_RPDO1_NODE3_WRITES);
    }

    fn any_object() -> impl Strategy<Value = MappedObject> {
        prop_oneof![
            Just(MappedObject::CONTROLWORD),
            Just(MappedObject::STATUSWORD),
            Just(MappedObject::POSITION_ACTUAL),
            Just(MappedObject::VELOCITY_ACTUAL),
            Just(MappedObject::TARGET_TORQUE),
            Just(MappedObject::TORQUE_ACTUAL),
            Just(MappedObject::MODES_OF_OPERATION_DISPLAY),
            (
                any::<u16>(),
                any::<u8>(),
                prop_oneof![Just(8u8), Just(16), Just(24), Just(32)]
            )
                .prop_map(|(i, s, b)| MappedObject::new(i, s, b)),
        ]
    }

    proptest! {
        #[test]
        fn decode_any_payload(objs in proptest::collection::vec(any_object(), 0..6),
                              data in proptest::collection::vec(any::<u8>(), 0..12)) {
            if let Ok(m) = PdoMapping::generic(&objs) {
                let mut v = PdoValues::default();
                match m.decode(&data, &mut v) {
                    Ok(updated) => {
                        prop_assert_eq!(data.len(), m.byte_len());
                        prop_assert!(m.signals().union(updated) == m.signals());
                    }
                    Err(PdoError::Length { expected, got }) => {
                        prop_assert_eq!(expected, m.byte_len());
                        prop_assert_eq!(got, data.len());
                    }
                }
            }
        }

        #[test]
        fn tpdo_round_trip(sw in any::<u16>(), pos in any::<i32>(), tq in any::<i16>()) {
            let m = PdoMapping::new(
                PdoKind::Tpdo,
                &[MappedObject::POSITION_ACTUAL, MappedObject::STATUSWORD, MappedObject::TORQUE_ACTUAL],
            )
            .unwrap();
            let v = PdoValues { statusword: sw, position_actual: pos, torque_actual: tq, ..PdoValues::default() };
            let (d, n) = m.encode(&v);
            prop_assert_eq!(n, 8);
            let mut back = PdoValues::default();
            m.decode(&d[..n], &mut back).unwrap();
            prop_assert_eq!(back, v);
        }
    }
}
