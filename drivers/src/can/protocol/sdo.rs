//! Expedited SDO transfers (CiA 301 §7.2.4.3, "SDO protocols": initiate download,
//! initiate upload, abort transfer). Requests go client → server on `0x600 + n`,
//! responses server → client on `0x580 + n`, always 8 bytes
//! `[command, index lo, index hi, sub-index, d0, d1, d2, d3]`.
//!
//! Command bytes: download `0x23/0x27/0x2B/0x2F` for 4/3/2/1 bytes (ccs = 1, e = 1,
//! s = 1, n = 4 − size), answered by `0x60`; upload request `0x40`, answered by
//! `0x43/0x47/0x4B/0x4F`; abort `0x80` with the u32 abort code in bytes 4..7.
//!
//! Segmented upload (CiA 301 §7.2.4.3.5–7, for values longer than 4 bytes such as
//! 0x1008 device name): the initiate upload response has e = 0 (`0x41` with the size in
//! bytes 4..7, or `0x40` without it), reported as [`SdoResponse::UploadSegmented`]; the
//! client then asks for each segment with `0x60 | t << 4` ([`SdoRequest::UploadSegment`],
//! t the toggle bit, 0 for the first segment and alternating), and the server answers
//! `t << 4 | n << 1 | c` with 7 − n data bytes in bytes 1..7, c = 1 on the last segment
//! ([`SdoResponse::UploadSegment`]). A toggle bit that did not alternate is aborted with
//! 0x05030000, a missing segment with 0x05040000. Segmented download and block
//! transfers are not implemented (the master never writes long values).
//!
//! [`AbortCode::name`] is the whole table of CiA 301 §7.2.4.3.17; every abort the
//! master reports prints the code with its meaning through [`AbortCode`]'s `Display`.

use std::fmt;

use super::frame::{CanFrame, CobKind, DecodeError, sdo_request_cob_id, sdo_response_cob_id};

/// An SDO abort code (CiA 301 §7.2.4.3.17, table 22).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    /// Toggle bit not alternated.
    pub const TOGGLE_BIT: Self = Self(0x0503_0000);
    /// SDO protocol timed out.
    pub const TIMEOUT: Self = Self(0x0504_0000);
    /// Client/server command specifier not valid or unknown.
    pub const INVALID_COMMAND: Self = Self(0x0504_0001);
    /// Out of memory.
    pub const OUT_OF_MEMORY: Self = Self(0x0504_0005);
    /// Unsupported access to an object.
    pub const UNSUPPORTED_ACCESS: Self = Self(0x0601_0000);
    /// Attempt to read a write-only object.
    pub const WRITE_ONLY: Self = Self(0x0601_0001);
    /// Attempt to write a read-only object.
    pub const READ_ONLY: Self = Self(0x0601_0002);
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: Self = Self(0x0602_0000);
    /// Object cannot be mapped to the PDO.
    pub const NOT_MAPPABLE: Self = Self(0x0604_0041);
    /// The number and length of the objects to be mapped would exceed the PDO length.
    pub const PDO_TOO_LONG: Self = Self(0x0604_0042);
    /// General parameter incompatibility reason.
    pub const PARAMETER_INCOMPATIBLE: Self = Self(0x0604_0043);
    /// General internal incompatibility in the device.
    pub const INTERNAL_INCOMPATIBLE: Self = Self(0x0604_0047);
    /// Access failed due to a hardware error.
    pub const HARDWARE_ERROR: Self = Self(0x0606_0000);
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH_MISMATCH: Self = Self(0x0607_0010);
    /// Data type does not match, length of service parameter too high.
    pub const LENGTH_TOO_HIGH: Self = Self(0x0607_0012);
    /// Data type does not match, length of service parameter too low.
    pub const LENGTH_TOO_LOW: Self = Self(0x0607_0013);
    /// Sub-index does not exist.
    pub const NO_SUB_INDEX: Self = Self(0x0609_0011);
    /// Invalid value for parameter (download only).
    pub const INVALID_VALUE: Self = Self(0x0609_0030);
    /// Value of parameter written too high (download only).
    pub const VALUE_TOO_HIGH: Self = Self(0x0609_0031);
    /// Value of parameter written too low (download only).
    pub const VALUE_TOO_LOW: Self = Self(0x0609_0032);
    /// Resource not available: SDO connection.
    pub const NO_CONNECTION: Self = Self(0x060A_0023);
    /// General error.
    pub const GENERAL: Self = Self(0x0800_0000);
    /// Data cannot be transferred or stored to the application.
    pub const CANNOT_STORE: Self = Self(0x0800_0020);
    /// Data cannot be transferred or stored to the application because of local control.
    pub const LOCAL_CONTROL: Self = Self(0x0800_0021);
    /// Data cannot be transferred or stored because of the present device state.
    pub const DEVICE_STATE: Self = Self(0x0800_0022);
    /// No data available.
    pub const NO_DATA: Self = Self(0x0800_0024);

    /// The CiA 301 name of this code, `None` for codes outside table 22 (vendor codes).
    pub const fn name(self) -> Option<&'static str> {
        Some(match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write only object",
            0x0601_0002 => "attempt to write a read only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => {
                "the number and length of the objects to be mapped would exceed PDO length"
            }
            0x0604_0043 => "general parameter incompatibility reason",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => {
                "data cannot be transferred or stored to the application because of local control"
            }
            0x0800_0022 => {
                "data cannot be transferred or stored to the application because of the present device state"
            }
            0x0800_0023 => {
                "object dictionary dynamic generation fails or no object dictionary is present"
            }
            0x0800_0024 => "no data available",
            _ => return None,
        })
    }
}

impl fmt::Debug for AbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "AbortCode(0x{:08X})", self.0)
    }
}

impl fmt::Display for AbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(n) => write!(f, "0x{:08X} ({n})", self.0),
            None => write!(f, "0x{:08X} (vendor specific)", self.0),
        }
    }
}

/// Up to four little-endian data bytes of an expedited transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoData {
    /// The bytes; those past `size` are zero.
    pub bytes: [u8; 4],
    /// Number of valid bytes, 1..=4.
    pub size: u8,
}

impl SdoData {
    /// From a u8.
    pub const fn u8(v: u8) -> Self {
        Self {
            bytes: [v, 0, 0, 0],
            size: 1,
        }
    }
    /// From an i8.
    pub const fn i8(v: i8) -> Self {
        Self::u8(v as u8)
    }
    /// From a u16.
    pub const fn u16(v: u16) -> Self {
        let b = v.to_le_bytes();
        Self {
            bytes: [b[0], b[1], 0, 0],
            size: 2,
        }
    }
    /// From an i16.
    pub const fn i16(v: i16) -> Self {
        Self::u16(v as u16)
    }
    /// From a u32.
    pub const fn u32(v: u32) -> Self {
        Self {
            bytes: v.to_le_bytes(),
            size: 4,
        }
    }
    /// From an i32.
    pub const fn i32(v: i32) -> Self {
        Self::u32(v as u32)
    }
    /// The value zero-extended to u32 (bytes past `size` ignored).
    pub const fn as_u32(&self) -> u32 {
        let mut b = [0u8; 4];
        let mut i = 0;
        while i < 4 && i < self.size as usize {
            b[i] = self.bytes[i];
            i += 1;
        }
        u32::from_le_bytes(b)
    }
    /// The value sign-extended from `size` bytes to i32.
    pub const fn as_i32(&self) -> i32 {
        let v = self.as_u32();
        match self.size {
            1 => v as u8 as i8 as i32,
            2 => v as u16 as i16 as i32,
            3 => ((v << 8) as i32) >> 8,
            _ => v as i32,
        }
    }
}

/// A client → server request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoRequest {
    /// Expedited initiate download (write up to 4 bytes).
    Download {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The data.
        data: SdoData,
    },
    /// Initiate segmented download (not supported by the emulated server; decoded so
    /// that it can be aborted with the right index).
    DownloadSegmented {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// Initiate upload (read).
    Upload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// Upload segment request (`0x60 | t << 4`): the next segment of a segmented upload.
    UploadSegment {
        /// Toggle bit: 0 for the first segment, alternating.
        toggle: bool,
    },
    /// Abort transfer.
    Abort {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Why.
        code: AbortCode,
    },
}

/// A server → client response.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoResponse {
    /// Initiate download response (`0x60`): the write was accepted.
    DownloadAck {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// Expedited initiate upload response: the value read.
    Upload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The data.
        data: SdoData,
    },
    /// Segmented initiate upload response (value longer than 4 bytes): the segments
    /// follow, one per [`SdoRequest::UploadSegment`].
    UploadSegmented {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Announced size, when indicated.
        size: Option<u32>,
    },
    /// Upload segment response: up to 7 data bytes (no index: the segment belongs to the
    /// transfer in progress with this server).
    UploadSegment {
        /// Toggle bit, equal to the request's.
        toggle: bool,
        /// Last segment (c bit).
        last: bool,
        /// The 7 bytes as received; `data[..len]` are the value's.
        data: [u8; 7],
        /// Number of data bytes, 0..=7 (7 − n).
        len: u8,
    },
    /// Abort transfer.
    Abort {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Why.
        code: AbortCode,
    },
}

impl SdoResponse {
    /// Object index and sub-index the response refers to (`None` for an upload
    /// segment, which carries none).
    pub const fn object(&self) -> Option<(u16, u8)> {
        match *self {
            SdoResponse::DownloadAck { index, sub }
            | SdoResponse::Upload { index, sub, .. }
            | SdoResponse::UploadSegmented { index, sub, .. }
            | SdoResponse::Abort { index, sub, .. } => Some((index, sub)),
            SdoResponse::UploadSegment { .. } => None,
        }
    }

    /// Upload segment response with the bytes of `chunk` (at most 7 are sent).
    pub fn segment(toggle: bool, last: bool, chunk: &[u8]) -> Self {
        let len = chunk.len().min(7);
        let mut data = [0u8; 7];
        data[..len].copy_from_slice(&chunk[..len]);
        SdoResponse::UploadSegment {
            toggle,
            last,
            data,
            len: len as u8,
        }
    }
}

const CMD_DOWNLOAD_ACK: u8 = 0x60;
const CMD_UPLOAD_REQUEST: u8 = 0x40;
const CMD_ABORT: u8 = 0x80;
const CMD_UPLOAD_SEGMENT: u8 = 0x60;

fn header(cmd: u8, index: u16, sub: u8, d: [u8; 4]) -> [u8; 8] {
    let i = index.to_le_bytes();
    [cmd, i[0], i[1], sub, d[0], d[1], d[2], d[3]]
}

/// Command byte of an expedited transfer of `size` bytes with size indicated:
/// `base | (4 − size) << 2 | e | s`.
const fn expedited_cmd(base: u8, size: u8) -> u8 {
    let size = if size == 0 || size > 4 { 4 } else { size };
    base | ((4 - size) << 2) | 0x03
}

/// Encode a request to `node` (id `0x600 + n`, 8 bytes).
pub fn encode_request(node: u8, req: &SdoRequest) -> CanFrame {
    let data = match *req {
        SdoRequest::Download { index, sub, data } => {
            let mut d = data.bytes;
            for b in d.iter_mut().skip(usize::from(data.size.clamp(1, 4))) {
                *b = 0;
            }
            header(expedited_cmd(0x20, data.size), index, sub, d)
        }
        SdoRequest::DownloadSegmented { index, sub } => header(0x20, index, sub, [0; 4]),
        SdoRequest::Upload { index, sub } => header(CMD_UPLOAD_REQUEST, index, sub, [0; 4]),
        SdoRequest::UploadSegment { toggle } => [
            CMD_UPLOAD_SEGMENT | (u8::from(toggle) << 4),
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ],
        SdoRequest::Abort { index, sub, code } => {
            header(CMD_ABORT, index, sub, code.0.to_le_bytes())
        }
    };
    CanFrame::from_parts(sdo_request_cob_id(node), 8, data)
}

/// Encode a response from `node` (id `0x580 + n`, 8 bytes).
pub fn encode_response(node: u8, resp: &SdoResponse) -> CanFrame {
    let data = match *resp {
        SdoResponse::DownloadAck { index, sub } => header(CMD_DOWNLOAD_ACK, index, sub, [0; 4]),
        SdoResponse::Upload { index, sub, data } => {
            let mut d = data.bytes;
            for b in d.iter_mut().skip(usize::from(data.size.clamp(1, 4))) {
                *b = 0;
            }
            header(expedited_cmd(0x40, data.size), index, sub, d)
        }
        SdoResponse::UploadSegmented { index, sub, size } => match size {
            Some(n) => header(0x41, index, sub, n.to_le_bytes()),
            None => header(0x40, index, sub, [0; 4]),
        },
        SdoResponse::UploadSegment {
            toggle,
            last,
            data,
            len,
        } => {
            let n = 7 - len.min(7);
            let cmd = (u8::from(toggle) << 4) | (n << 1) | u8::from(last);
            [
                cmd, data[0], data[1], data[2], data[3], data[4], data[5], data[6],
            ]
        }
        SdoResponse::Abort { index, sub, code } => {
            header(CMD_ABORT, index, sub, code.0.to_le_bytes())
        }
    };
    CanFrame::from_parts(sdo_response_cob_id(node), 8, data)
}

struct Parts {
    cmd: u8,
    index: u16,
    sub: u8,
    d: [u8; 4],
}

fn split(data: &[u8]) -> Result<Parts, DecodeError> {
    let &[cmd, i0, i1, sub, d0, d1, d2, d3] = data else {
        return Err(DecodeError::Length(data.len()));
    };
    Ok(Parts {
        cmd,
        index: u16::from_le_bytes([i0, i1]),
        sub,
        d: [d0, d1, d2, d3],
    })
}

/// Size of an expedited transfer from the command byte: `4 − n` when size is indicated,
/// 4 when it is not.
const fn expedited_size(cmd: u8) -> u8 {
    if cmd & 0x01 != 0 {
        4 - ((cmd >> 2) & 0x03)
    } else {
        4
    }
}

fn data_of(cmd: u8, mut d: [u8; 4]) -> SdoData {
    let size = expedited_size(cmd);
    for b in d.iter_mut().skip(usize::from(size)) {
        *b = 0;
    }
    SdoData { bytes: d, size }
}

/// Decode a client request from any id and payload (server side). Returns the addressed
/// node and the request; download segments and block transfers are rejected as
/// [`DecodeError::UnknownCommand`].
pub fn decode_request(id: u16, data: &[u8]) -> Result<(u8, SdoRequest), DecodeError> {
    let CobKind::SdoRequest { node } = CobKind::classify(id) else {
        return Err(DecodeError::UnexpectedId(id));
    };
    let p = split(data)?;
    let req = match p.cmd >> 5 {
        1 if p.cmd & 0x02 != 0 => SdoRequest::Download {
            index: p.index,
            sub: p.sub,
            data: data_of(p.cmd, p.d),
        },
        1 => SdoRequest::DownloadSegmented {
            index: p.index,
            sub: p.sub,
        },
        2 => SdoRequest::Upload {
            index: p.index,
            sub: p.sub,
        },
        3 => SdoRequest::UploadSegment {
            toggle: p.cmd & 0x10 != 0,
        },
        4 => SdoRequest::Abort {
            index: p.index,
            sub: p.sub,
            code: AbortCode(u32::from_le_bytes(p.d)),
        },
        _ => return Err(DecodeError::UnknownCommand(p.cmd)),
    };
    Ok((node, req))
}

/// Decode a server response from any id and payload (client side). Returns the
/// responding node and the response; download segment and block responses are rejected
/// as [`DecodeError::UnknownCommand`].
pub fn decode_response(id: u16, data: &[u8]) -> Result<(u8, SdoResponse), DecodeError> {
    let CobKind::SdoResponse { node } = CobKind::classify(id) else {
        return Err(DecodeError::UnexpectedId(id));
    };
    let p = split(data)?;
    let resp = match p.cmd >> 5 {
        0 => {
            let mut d = [0u8; 7];
            d.copy_from_slice(&data[1..8]);
            SdoResponse::UploadSegment {
                toggle: p.cmd & 0x10 != 0,
                last: p.cmd & 0x01 != 0,
                data: d,
                len: 7 - ((p.cmd >> 1) & 0x07),
            }
        }
        3 => SdoResponse::DownloadAck {
            index: p.index,
            sub: p.sub,
        },
        2 if p.cmd & 0x02 != 0 => SdoResponse::Upload {
            index: p.index,
            sub: p.sub,
            data: data_of(p.cmd, p.d),
        },
        2 => SdoResponse::UploadSegmented {
            index: p.index,
            sub: p.sub,
            size: (p.cmd & 0x01 != 0).then(|| u32::from_le_bytes(p.d)),
        },
        4 => SdoResponse::Abort {
            index: p.index,
            sub: p.sub,
            code: AbortCode(u32::from_le_bytes(p.d)),
        },
        _ => return Err(DecodeError::UnknownCommand(p.cmd)),
    };
    Ok((node, resp))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn download_u16_is_0x2b() {
        // Write 0x1017:00 = 100 ms on node 1: 601#2B 17 10 00 64 00 00 00.
        let f = encode_request(
            1,
            &SdoRequest::Download {
                index: 0x1017,
                sub: 0,
                data: SdoData::u16(100),
            },
        );
        assert_eq!(f.id, 0x601);
        assert_eq!(
            f.payload(),
            &[0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0x00, 0x00]
        );
        assert_eq!(
            decode_request(f.id, f.payload()),
            Ok((
                1,
                SdoRequest::Download {
                    index: 0x1017,
                    sub: 0,
                    data: SdoData::u16(100)
                }
            ))
        );
    }

    #[test]
    fn download_sizes() {
        let cmd = |d: SdoData| {
            encode_request(
                3,
                &SdoRequest::Download {
                    index: 0x6060,
                    sub: 0,
                    data: d,
                },
            )
            .data[0]
        };
        assert_eq!(cmd(SdoData::u32(0)), 0x23);
        assert_eq!(
            cmd(SdoData {
                bytes: [1, 2, 3, 4],
                size: 3
            }),
            0x27
        );
        assert_eq!(cmd(SdoData::i16(-1)), 0x2B);
        assert_eq!(cmd(SdoData::i8(10)), 0x2F);
        // Mode of operation = 10 (CST): 603#2F 60 60 00 0A 00 00 00.
        let f = encode_request(
            3,
            &SdoRequest::Download {
                index: 0x6060,
                sub: 0,
                data: SdoData::i8(10),
            },
        );
        assert_eq!(f.payload(), &[0x2F, 0x60, 0x60, 0x00, 0x0A, 0, 0, 0]);
    }

    #[test]
    fn abort_0x80_not_mappable() {
        // 581#80 00 1A 01 41 00 04 06: 0x1A00:01 cannot be mapped.
        let raw = [0x80, 0x00, 0x1A, 0x01, 0x41, 0x00, 0x04, 0x06];
        let (node, r) = decode_response(0x581, &raw).expect("valid abort");
        assert_eq!(node, 1);
        assert_eq!(
            r,
            SdoResponse::Abort {
                index: 0x1A00,
                sub: 1,
                code: AbortCode::NOT_MAPPABLE
            }
        );
        assert_eq!(
            AbortCode(0x0604_0041).name(),
            Some("object cannot be mapped to the PDO")
        );
        assert_eq!(encode_response(1, &r).payload(), &raw);
        assert_eq!(
            AbortCode::NO_OBJECT.to_string(),
            "0x06020000 (object does not exist in the object dictionary)"
        );
        assert_eq!(AbortCode(0x1234_5678).name(), None);
    }

    #[test]
    fn upload_and_responses() {
        // Read 0x6076:00 on node 2: 602#40 76 60 00 00 00 00 00.
        let f = encode_request(
            2,
            &SdoRequest::Upload {
                index: 0x6076,
                sub: 0,
            },
        );
        assert_eq!(f.payload(), &[0x40, 0x76, 0x60, 0, 0, 0, 0, 0]);
        // Answer 127000 = 0x0001_F018: 582#43 76 60 00 18 F0 01 00.
        let raw = [0x43, 0x76, 0x60, 0x00, 0x18, 0xF0, 0x01, 0x00];
        let (_, r) = decode_response(0x582, &raw).expect("valid upload");
        match r {
            SdoResponse::Upload { index, sub, data } => {
                assert_eq!((index, sub), (0x6076, 0));
                assert_eq!(data.as_u32(), 127_000);
            }
            other => panic!("unexpected {other:?}"),
        }
        // 0x4F: one byte, 0x6061 = 10; 0x4B two bytes sign extended.
        let (_, r) =
            decode_response(0x582, &[0x4F, 0x61, 0x60, 0, 0x0A, 0xFF, 0xFF, 0xFF]).expect("valid");
        assert!(
            matches!(r, SdoResponse::Upload { data, .. } if data.as_i32() == 10 && data.size == 1)
        );
        let (_, r) =
            decode_response(0x582, &[0x4B, 0x71, 0x60, 0, 0xFF, 0xFF, 9, 9]).expect("valid");
        assert!(matches!(r, SdoResponse::Upload { data, .. } if data.as_i32() == -1));
        let (_, r) = decode_response(0x582, &[0x60, 0x17, 0x10, 0, 0, 0, 0, 0]).expect("valid");
        assert_eq!(
            r,
            SdoResponse::DownloadAck {
                index: 0x1017,
                sub: 0
            }
        );
        let (_, r) = decode_response(0x582, &[0x41, 0x08, 0x10, 0, 20, 0, 0, 0]).expect("valid");
        assert_eq!(
            r,
            SdoResponse::UploadSegmented {
                index: 0x1008,
                sub: 0,
                size: Some(20)
            }
        );
        assert_eq!(
            decode_response(0x582, &[0x60, 0, 0, 0]),
            Err(DecodeError::Length(4))
        );
        assert_eq!(
            decode_response(0x582, &[0xA0, 0, 0, 0, 0, 0, 0, 0]),
            Err(DecodeError::UnknownCommand(0xA0))
        );
        assert_eq!(
            decode_response(0x602, &[0x60, 0, 0, 0, 0, 0, 0, 0]),
            Err(DecodeError::UnexpectedId(0x602))
        );
        assert_eq!(
            decode_request(0x582, &[0x40, 0, 0, 0, 0, 0, 0, 0]),
            Err(DecodeError::UnexpectedId(0x582))
        );
    }

    #[test]
    fn upload_segments_per_cia_301() {
        // Segment request, toggle 0 then 1: 602#60 00.., 602#70 00..
        let f = encode_request(2, &SdoRequest::UploadSegment { toggle: false });
        assert_eq!(f.payload(), &[0x60, 0, 0, 0, 0, 0, 0, 0]);
        let f = encode_request(2, &SdoRequest::UploadSegment { toggle: true });
        assert_eq!(f.payload(), &[0x70, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(
            decode_request(f.id, f.payload()),
            Ok((2, SdoRequest::UploadSegment { toggle: true }))
        );
        // A full middle segment: t = 0, n = 0, c = 0 → 0x00 and 7 bytes.
        let (_, r) = decode_response(0x582, b"\x00dualv-e").expect("segment");
        assert_eq!(r, SdoResponse::segment(false, false, b"dualv-e"));
        // Last segment with 3 bytes, toggle 1: 0x10 | (7 − 3) << 1 | 1 = 0x19.
        let s = SdoResponse::segment(true, true, b"emu");
        let f = encode_response(2, &s);
        assert_eq!(f.payload(), &[0x19, b'e', b'm', b'u', 0, 0, 0, 0]);
        assert_eq!(decode_response(f.id, f.payload()), Ok((2, s)));
        assert_eq!(s.object(), None);
        // Empty last segment: n = 7 → 0x0F.
        let f = encode_response(2, &SdoResponse::segment(false, true, b""));
        assert_eq!(f.data[0], 0x0F);
        // Initiate without size indicated: 0x40.
        let r = SdoResponse::UploadSegmented {
            index: 0x1008,
            sub: 0,
            size: None,
        };
        assert_eq!(encode_response(2, &r).data[0], 0x40);
    }

    #[test]
    fn abort_table_is_complete() {
        // CiA 301 §7.2.4.3.17, every code of the list.
        let codes = [
            0x0503_0000u32,
            0x0504_0000,
            0x0504_0001,
            0x0504_0002,
            0x0504_0003,
            0x0504_0004,
            0x0504_0005,
            0x0601_0000,
            0x0601_0001,
            0x0601_0002,
            0x0602_0000,
            0x0604_0041,
            0x0604_0042,
            0x0604_0043,
            0x0604_0047,
            0x0606_0000,
            0x0607_0010,
            0x0607_0012,
            0x0607_0013,
            0x0609_0011,
            0x0609_0030,
            0x0609_0031,
            0x0609_0032,
            0x0609_0036,
            0x060A_0023,
            0x0800_0000,
            0x0800_0020,
            0x0800_0021,
            0x0800_0022,
            0x0800_0023,
            0x0800_0024,
        ];
        for c in codes {
            assert!(AbortCode(c).name().is_some(), "0x{c:08X}");
        }
        assert_eq!(
            AbortCode(0x0800_0024).to_string(),
            "0x08000024 (no data available)"
        );
    }

    #[test]
    fn sdo_data_sign_extension() {
        let d = SdoData {
            bytes: [0xFF, 0xFF, 0x80, 0x55],
            size: 3,
        };
        assert_eq!(d.as_u32(), 0x0080_FFFF);
        assert_eq!(d.as_i32(), -0x7F_0001);
        assert_eq!(SdoData::i32(-5).as_i32(), -5);
    }

    proptest! {
        #[test]
        fn decode_response_any_frame(id in any::<u16>(), data in proptest::collection::vec(any::<u8>(), 0..12)) {
            if let Ok((node, r)) = decode_response(id, &data) {
                prop_assert_eq!(data.len(), 8);
                let f = encode_response(node, &r);
                prop_assert_eq!(f.id, id);
                // Re-decoding the canonical encoding yields the same response.
                prop_assert_eq!(decode_response(f.id, f.payload()), Ok((node, r)));
            }
        }

        #[test]
        fn decode_request_any_frame(id in any::<u16>(), data in proptest::collection::vec(any::<u8>(), 0..12)) {
            if let Ok((node, r)) = decode_request(id, &data) {
                prop_assert_eq!(data.len(), 8);
                let f = encode_request(node, &r);
                prop_assert_eq!(decode_request(f.id, f.payload()), Ok((node, r)));
            }
        }

        #[test]
        fn expedited_round_trip(node in 1u8..=127, index in any::<u16>(), sub in any::<u8>(), v in any::<u32>(), size in 1u8..=4) {
            let mut bytes = v.to_le_bytes();
            for b in bytes.iter_mut().skip(usize::from(size)) { *b = 0; }
            let data = SdoData { bytes, size };
            let req = SdoRequest::Download { index, sub, data };
            let f = encode_request(node, &req);
            prop_assert_eq!(decode_request(f.id, f.payload()), Ok((node, req)));
            let resp = SdoResponse::Upload { index, sub, data };
            let f = encode_response(node, &resp);
            prop_assert_eq!(decode_response(f.id, f.payload()), Ok((node, resp)));
        }
    }
}
