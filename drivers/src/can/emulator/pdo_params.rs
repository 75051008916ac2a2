//! The PDO parameters of one emulated node (CiA 301 §7.2.2, objects 0x1400–0x1BFF):
//! communication (COB-ID, transmission type) and mapping, compiled for the cycle, and
//! which objects may be mapped (dummy entries, CiA 301 §7.4.7.1, on the receive side).

use super::config::EmulatorConfig;
use crate::can::protocol::pdo::{self, MappedObject, PdoKind, PdoMapping};
use crate::can::protocol::sdo::AbortCode;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct PdoParams {
    pub(super) cob_id: u32,
    pub(super) transmission: u8,
    pub(super) count: u8,
    pub(super) entries: [u32; pdo::MAX_ENTRIES],
    pub(super) compiled: Option<PdoMapping>,
}

impl PdoParams {
    pub(super) fn new(kind: PdoKind, pdo: u8, node: u8, default: &[MappedObject]) -> Self {
        let valid = !default.is_empty();
        let flags = match kind {
            PdoKind::Rpdo => 0,
            PdoKind::Tpdo => pdo::COB_ID_NO_RTR,
        };
        let mut entries = [0u32; pdo::MAX_ENTRIES];
        for (e, o) in entries.iter_mut().zip(default) {
            *e = o.entry();
        }
        let mut p = Self {
            cob_id: u32::from(kind.default_cob_id(pdo, node))
                | flags
                | if valid { 0 } else { pdo::COB_ID_INVALID },
            transmission: 255,
            count: default.len() as u8,
            entries,
            compiled: None,
        };
        p.compile();
        p
    }

    pub(super) fn valid(&self) -> bool {
        self.cob_id & pdo::COB_ID_INVALID == 0
    }

    pub(super) fn id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }

    pub(super) fn objects(&self) -> ([MappedObject; pdo::MAX_ENTRIES], usize) {
        let mut o = [MappedObject::default(); pdo::MAX_ENTRIES];
        let n = usize::from(self.count).min(pdo::MAX_ENTRIES);
        for (d, &e) in o.iter_mut().zip(&self.entries[..n]) {
            *d = MappedObject::from_entry(e);
        }
        (o, n)
    }

    pub(super) fn compile(&mut self) {
        let (o, n) = self.objects();
        self.compiled = PdoMapping::generic(&o[..n]).ok();
    }
}

/// Size in bytes of a mappable object, if `o` is mappable in `kind`.
pub(super) fn mappable(
    kind: PdoKind,
    o: MappedObject,
    cfg: &EmulatorConfig,
) -> Result<(), AbortCode> {
    if !cfg.has(o.index) {
        return Err(AbortCode::NO_OBJECT);
    }
    match o.signal() {
        Some(s) if s.kind() == kind && s.object().bits == o.bits => Ok(()),
        // CiA 301 dummy entries, receive side only.
        None if kind == PdoKind::Rpdo && o.is_dummy() => Ok(()),
        _ => Err(AbortCode::NOT_MAPPABLE),
    }
}
