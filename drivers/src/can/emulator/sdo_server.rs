//! The SDO server of an emulated node (CiA 301 §7.2.4.3): expedited download and upload
//! on the object dictionary of [`Node`], segmented upload (§7.2.4.3.5–7) of the visible
//! strings with the toggle bit, the abort codes of §7.2.4.3.17, and one transfer per
//! SDO channel at a time.

use super::config::EmulatorConfig;
use super::node::Node;
use crate::can::protocol::frame::CanFrame;
use crate::can::protocol::sdo::{AbortCode, SdoData, SdoRequest, SdoResponse};

impl Node {
    /// Answer one request (`None`: no answer, e.g. to an abort).
    pub(super) fn sdo(
        &mut self,
        req: SdoRequest,
        cfg: &EmulatorConfig,
        out: &mut Vec<CanFrame>,
    ) -> Option<SdoResponse> {
        if !matches!(req, SdoRequest::UploadSegment { .. }) {
            // Any new request ends a segmented upload in progress (CiA 301: one transfer
            // per SDO channel at a time).
            self.upload = None;
        }
        Some(match req {
            SdoRequest::Upload { index, sub } if (0x1008..=0x100A).contains(&index) => {
                match (
                    cfg.has(index).then(|| cfg.visible_string(index)).flatten(),
                    sub,
                ) {
                    (None, _) => SdoResponse::Abort {
                        index,
                        sub,
                        code: AbortCode::NO_OBJECT,
                    },
                    (Some(_), 1..) => SdoResponse::Abort {
                        index,
                        sub,
                        code: AbortCode::NO_SUB_INDEX,
                    },
                    (Some(v), 0) if (1..=4).contains(&v.len()) => {
                        let mut bytes = [0u8; 4];
                        bytes[..v.len()].copy_from_slice(v.as_bytes());
                        SdoResponse::Upload {
                            index,
                            sub,
                            data: SdoData {
                                bytes,
                                size: v.len() as u8,
                            },
                        }
                    }
                    (Some(v), 0) => {
                        self.upload = Some((index, 0, false));
                        SdoResponse::UploadSegmented {
                            index,
                            sub,
                            size: cfg.segmented_size_indicated.then_some(v.len() as u32),
                        }
                    }
                }
            }
            SdoRequest::UploadSegment { toggle } => {
                let Some((index, sent, expected)) = self.upload else {
                    return Some(SdoResponse::Abort {
                        index: 0,
                        sub: 0,
                        code: AbortCode::INVALID_COMMAND,
                    });
                };
                if toggle != expected {
                    self.upload = None;
                    return Some(SdoResponse::Abort {
                        index,
                        sub: 0,
                        code: AbortCode::TOGGLE_BIT,
                    });
                }
                let v = cfg.visible_string(index).unwrap_or("").as_bytes();
                let end = (sent + 7).min(v.len());
                let last = end == v.len();
                self.upload = (!last).then_some((index, end, !toggle));
                // The test hook: the second segment carries the first one's toggle.
                let t = if cfg.segment_toggle_error && sent > 0 {
                    !toggle
                } else {
                    toggle
                };
                SdoResponse::segment(t, last, &v[sent..end])
            }
            SdoRequest::Upload { index, sub } => match self.od_read(index, sub, cfg) {
                Ok(data) => SdoResponse::Upload { index, sub, data },
                Err(code) => SdoResponse::Abort { index, sub, code },
            },
            SdoRequest::Download { index, sub, data } => {
                match self.od_write(index, sub, data, cfg, out) {
                    Ok(()) => SdoResponse::DownloadAck { index, sub },
                    Err(code) => SdoResponse::Abort { index, sub, code },
                }
            }
            SdoRequest::DownloadSegmented { index, sub } => SdoResponse::Abort {
                index,
                sub,
                code: AbortCode::INVALID_COMMAND,
            },
            SdoRequest::Abort { .. } => {
                self.upload = None;
                return None;
            }
        })
    }
}
