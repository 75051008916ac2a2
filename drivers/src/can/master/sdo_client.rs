//! The master's SDO client (CiA 301 §7.2.4.3): expedited download and upload, segmented
//! upload (§7.2.4.3.5–7) for the visible strings, the abort transfer (§7.2.4.3.17) on a
//! timeout, a toggle error or a length mismatch. Each transfer is bounded by
//! `sdo_timeout` (each segment too). Bring-up and the blocking fault reset only: the
//! control cycle sends no SDO.
//!
//! The `sdo_read`/`sdo_write` forms name the bring-up step they serve, so a failed
//! transfer becomes a [`super::BringUpFailure`] naming node, object and abort code.

use std::time::Instant;

use super::cyclic::bus_error;
use super::info::axis_list;
use super::{BringUpFailure, CanMaster};
use crate::DriveError;
use crate::can::protocol::identity;
use crate::can::protocol::pdo::SdoWrite;
use crate::can::protocol::sdo::{self, AbortCode, SdoData, SdoRequest, SdoResponse};
use crate::can::transport::bus::{BusError, CanBus};
use crate::drive::BringUpStep;

/// Why an SDO transfer failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SdoFailure {
    Abort(AbortCode),
    Bus(BusError),
}

/// Abort codes that say "this object is not there" (as opposed to a failed transfer).
fn is_absent(code: AbortCode) -> bool {
    code == AbortCode::NO_OBJECT || code == AbortCode::NO_SUB_INDEX
}

/// Longest visible string the master uploads (0x1008..0x100A).
const MAX_STRING: usize = 255;

impl<B: CanBus> CanMaster<B> {
    /// The next SDO response from the node of `axis` that `want` accepts, waiting at
    /// most `sdo_timeout`; `None` on timeout. Other responses are counted unexpected.
    fn sdo_response(
        &mut self,
        axis: usize,
        want: impl Fn(&SdoResponse) -> bool,
    ) -> Result<Option<SdoResponse>, BusError> {
        let deadline = Instant::now() + self.cfg.sdo_timeout;
        loop {
            let now = Instant::now();
            let wait = deadline.saturating_duration_since(now);
            let Some(f) = self.recv_one(wait)? else {
                if now >= deadline {
                    return Ok(None);
                }
                continue;
            };
            let Some((from, r)) = self.dispatch(&f, false) else {
                continue;
            };
            if from == axis && want(&r) {
                return Ok(Some(r));
            }
            self.counters.sdo_unexpected += 1;
        }
    }

    /// Send `req` to the node of `axis` and wait (bounded by `sdo_timeout`) for the
    /// response `want` accepts; `None` when none came.
    fn sdo_exchange(
        &mut self,
        axis: usize,
        req: &SdoRequest,
        want: impl Fn(&SdoResponse) -> bool,
    ) -> Result<Option<SdoResponse>, SdoFailure> {
        let node = self.nodes[axis].node_id;
        self.bus
            .send(&sdo::encode_request(node, req))
            .map_err(SdoFailure::Bus)?;
        self.sdo_response(axis, want).map_err(SdoFailure::Bus)
    }

    /// Abort the transfer of `index:sub` with `code` (best effort) and report it.
    fn sdo_abort(&mut self, axis: usize, index: u16, sub: u8, code: AbortCode) -> SdoFailure {
        let node = self.nodes[axis].node_id;
        let _ = self.bus.send(&sdo::encode_request(
            node,
            &SdoRequest::Abort { index, sub, code },
        ));
        SdoFailure::Abort(code)
    }

    /// One expedited SDO transfer to the node of `axis`, bounded by `sdo_timeout`.
    pub(super) fn sdo(
        &mut self,
        axis: usize,
        req: SdoRequest,
    ) -> Result<Option<SdoData>, SdoFailure> {
        let (index, sub) = match req {
            SdoRequest::Download { index, sub, .. }
            | SdoRequest::DownloadSegmented { index, sub }
            | SdoRequest::Upload { index, sub }
            | SdoRequest::Abort { index, sub, .. } => (index, sub),
            SdoRequest::UploadSegment { .. } => (0, 0),
        };
        let obj = Some((index, sub));
        let r = self.sdo_exchange(axis, &req, |r| {
            r.object() == obj
                && matches!(
                    (req, r),
                    (_, SdoResponse::Abort { .. })
                        | (SdoRequest::Download { .. }, SdoResponse::DownloadAck { .. })
                        | (
                            SdoRequest::Upload { .. },
                            SdoResponse::Upload { .. } | SdoResponse::UploadSegmented { .. }
                        )
                )
        })?;
        match r {
            None => Err(self.sdo_abort(axis, index, sub, AbortCode::TIMEOUT)),
            Some(SdoResponse::Abort { code, .. }) => Err(SdoFailure::Abort(code)),
            Some(SdoResponse::Upload { data, .. }) => Ok(Some(data)),
            // A number was expected: a value longer than 4 bytes is not one.
            Some(SdoResponse::UploadSegmented { .. }) => {
                Err(self.sdo_abort(axis, index, sub, AbortCode::LENGTH_TOO_HIGH))
            }
            Some(_) => Ok(None),
        }
    }

    /// Upload `index:sub` whatever its length (CiA 301 §7.2.4.3.5–7): expedited, or
    /// segmented (initiate with or without size, then segments with alternating toggle
    /// bit until the last-segment flag). Aborts with 0x05030000 on a toggle error,
    /// 0x05040000 on a missing answer, 0x06070010 when the bytes differ from the size
    /// announced, 0x05040005 past [`MAX_STRING`] bytes.
    fn sdo_upload_bytes(
        &mut self,
        axis: usize,
        index: u16,
        sub: u8,
    ) -> Result<Vec<u8>, SdoFailure> {
        let obj = Some((index, sub));
        let r = self.sdo_exchange(axis, &SdoRequest::Upload { index, sub }, |r| {
            r.object() == obj
                && matches!(
                    r,
                    SdoResponse::Upload { .. }
                        | SdoResponse::UploadSegmented { .. }
                        | SdoResponse::Abort { .. }
                )
        })?;
        let size = match r {
            None => return Err(self.sdo_abort(axis, index, sub, AbortCode::TIMEOUT)),
            Some(SdoResponse::Upload { data, .. }) => {
                return Ok(data.bytes[..usize::from(data.size.min(4))].to_vec());
            }
            Some(SdoResponse::UploadSegmented { size, .. }) => size,
            Some(SdoResponse::Abort { code, .. }) => return Err(SdoFailure::Abort(code)),
            Some(_) => return Err(self.sdo_abort(axis, index, sub, AbortCode::INVALID_COMMAND)),
        };
        if size.is_some_and(|n| n as usize > MAX_STRING) {
            return Err(self.sdo_abort(axis, index, sub, AbortCode::OUT_OF_MEMORY));
        }
        let mut out = Vec::with_capacity(size.map_or(32, |n| n as usize));
        let mut toggle = false;
        loop {
            let r = self.sdo_exchange(axis, &SdoRequest::UploadSegment { toggle }, |r| {
                matches!(
                    r,
                    SdoResponse::UploadSegment { .. } | SdoResponse::Abort { .. }
                )
            })?;
            match r {
                Some(SdoResponse::UploadSegment {
                    toggle: t,
                    last,
                    data,
                    len,
                }) => {
                    if t != toggle {
                        return Err(self.sdo_abort(axis, index, sub, AbortCode::TOGGLE_BIT));
                    }
                    out.extend_from_slice(&data[..usize::from(len.min(7))]);
                    if out.len() > MAX_STRING {
                        return Err(self.sdo_abort(axis, index, sub, AbortCode::OUT_OF_MEMORY));
                    }
                    if last {
                        if size.is_some_and(|n| n as usize != out.len()) {
                            return Err(self.sdo_abort(
                                axis,
                                index,
                                sub,
                                AbortCode::LENGTH_MISMATCH,
                            ));
                        }
                        return Ok(out);
                    }
                    toggle = !toggle;
                }
                Some(SdoResponse::Abort { code, .. }) => return Err(SdoFailure::Abort(code)),
                _ => return Err(self.sdo_abort(axis, index, sub, AbortCode::TIMEOUT)),
            }
        }
    }

    pub(super) fn sdo_write(
        &mut self,
        axis: usize,
        w: SdoWrite,
        step: BringUpStep,
    ) -> Result<(), DriveError> {
        self.sdo_write_as(axis, w, step, "writing required object")
    }

    pub(super) fn sdo_write_as(
        &mut self,
        axis: usize,
        w: SdoWrite,
        step: BringUpStep,
        what: &str,
    ) -> Result<(), DriveError> {
        self.sdo(
            axis,
            SdoRequest::Download {
                index: w.index,
                sub: w.sub,
                data: w.data,
            },
        )
        .map(|_| ())
        .map_err(|e| self.sdo_refusal(axis, step, (w.index, w.sub), what, e))
    }

    pub(super) fn sdo_read(
        &mut self,
        axis: usize,
        index: u16,
        sub: u8,
        step: BringUpStep,
    ) -> Result<SdoData, DriveError> {
        match self.sdo(axis, SdoRequest::Upload { index, sub }) {
            Ok(Some(d)) => Ok(d),
            Ok(None) => Err(self.sdo_refusal(
                axis,
                step,
                (index, sub),
                "reading required object",
                SdoFailure::Abort(AbortCode::GENERAL),
            )),
            Err(e) => Err(self.sdo_refusal(axis, step, (index, sub), "reading required object", e)),
        }
    }

    /// An optional number: `None` when the drive lacks the object or sub-index.
    pub(super) fn sdo_read_optional(
        &mut self,
        axis: usize,
        index: u16,
        sub: u8,
        step: BringUpStep,
    ) -> Result<Option<SdoData>, DriveError> {
        match self.sdo(axis, SdoRequest::Upload { index, sub }) {
            Ok(d) => Ok(d),
            Err(SdoFailure::Abort(c)) if is_absent(c) => Ok(None),
            Err(e) => Err(self.sdo_refusal(axis, step, (index, sub), "reading object", e)),
        }
    }

    /// An optional visible string: [`identity::UNKNOWN`] when the drive lacks it.
    pub(super) fn read_string(
        &mut self,
        axis: usize,
        index: u16,
        what: &str,
    ) -> Result<String, DriveError> {
        match self.sdo_upload_bytes(axis, index, 0) {
            Ok(b) => Ok(String::from_utf8_lossy(&b)
                .trim_end_matches('\0')
                .to_owned()),
            Err(SdoFailure::Abort(c)) if is_absent(c) => Ok(identity::UNKNOWN.to_owned()),
            Err(e) => Err(self.sdo_refusal(axis, BringUpStep::Identity, (index, 0), what, e)),
        }
    }

    /// The refusal for a failed SDO transfer of `index:sub` (`what` says what it is).
    pub(super) fn sdo_refusal(
        &mut self,
        axis: usize,
        step: BringUpStep,
        (index, sub): (u16, u8),
        what: &str,
        e: SdoFailure,
    ) -> DriveError {
        let who = axis_list(&self.nodes, &[axis]);
        match e {
            SdoFailure::Abort(code) => {
                let message = format!(
                    "bring-up refused at {step:?}: {who}: {what} 0x{index:04X}:{sub:02X}: SDO abort {code}"
                );
                self.refuse(
                    &[axis],
                    step,
                    Some((index, sub)),
                    Some(code),
                    code.0,
                    message,
                )
            }
            SdoFailure::Bus(b) => {
                let err = bus_error(b);
                self.failure = Some(BringUpFailure {
                    axis,
                    node_id: self.nodes[axis].node_id,
                    step,
                    object: Some((index, sub)),
                    abort: None,
                    axes: vec![axis],
                    message: format!(
                        "bring-up refused at {step:?}: {who}: {what} 0x{index:04X}:{sub:02X}: {err}"
                    ),
                });
                err
            }
        }
    }
}
