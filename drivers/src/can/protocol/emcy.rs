//! Emergency messages (CiA 301 §7.2.7, EMCY object; COB-ID object 0x1014): COB-ID
//! `0x080 + n`, 8 bytes `[error code lo, hi, error register (0x1001), 5 vendor bytes]`.
//! Error code 0x0000 is "error reset / no error": the producer left its error state.
//! CiA 402 drives keep the last code in object 0x603F.

use super::frame::{CanFrame, CobKind, DecodeError, emcy_cob_id};

/// CiA 301 error code "error reset or no error".
pub const ERROR_RESET: u16 = 0x0000;
/// CiA 301 error code "generic error".
pub const GENERIC_ERROR: u16 = 0x1000;
/// CiA 301 error code "life guard error or heartbeat error".
pub const HEARTBEAT_ERROR: u16 = 0x8130;
/// CiA 301 error code "PDO not processed due to length error".
pub const PDO_LENGTH_ERROR: u16 = 0x8210;
/// CiA 301 error code "PDO length exceeded".
pub const PDO_LENGTH_EXCEEDED: u16 = 0x8220;

/// A decoded emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    /// Producer node id.
    pub node: u8,
    /// Emergency error code (CiA 301 table 21, CiA 402 §8 for drive codes).
    pub code: u16,
    /// Error register (object 0x1001): bit 0 generic, 1 current, 2 voltage,
    /// 3 temperature, 4 communication, 5 device profile specific, 7 manufacturer.
    pub register: u8,
    /// Manufacturer-specific bytes (zero where the producer sent fewer).
    pub vendor: [u8; 5],
}

impl Emcy {
    /// True when this message announces the end of the error state.
    pub const fn is_error_reset(&self) -> bool {
        self.code == ERROR_RESET
    }
}

/// Encode an EMCY of `node`.
pub const fn encode(node: u8, code: u16, register: u8, vendor: [u8; 5]) -> CanFrame {
    let c = code.to_le_bytes();
    CanFrame::from_parts(
        emcy_cob_id(node),
        8,
        [
            c[0], c[1], register, vendor[0], vendor[1], vendor[2], vendor[3], vendor[4],
        ],
    )
}

/// Decode an EMCY from any id and payload: id `0x081..=0x0FF`. CiA 301 says 8 bytes;
/// producers that send only the mandatory 3 (code and register) are accepted too, since
/// dropping a fault report is worse than reading a short one. Fewer than 3 bytes, or
/// more than 8, is rejected.
pub fn decode(id: u16, data: &[u8]) -> Result<Emcy, DecodeError> {
    let CobKind::Emcy { node } = CobKind::classify(id) else {
        return Err(DecodeError::UnexpectedId(id));
    };
    if data.len() < 3 || data.len() > 8 {
        return Err(DecodeError::Length(data.len()));
    }
    let mut vendor = [0u8; 5];
    for (v, b) in vendor.iter_mut().zip(&data[3..]) {
        *v = *b;
    }
    Ok(Emcy {
        node,
        code: u16::from_le_bytes([data[0], data[1]]),
        register: data[2],
        vendor,
    })
}

/// A short name of the error class of an EMCY code (CiA 301 table 21, CiA 402 §8),
/// for log lines and reports. Never allocates.
pub const fn describe(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard error or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8250 => "RPDO timeout",
        0x8611 => "following error",
        _ => match code >> 12 {
            0x1 => "generic error",
            0x2 => "current",
            0x3 => "voltage",
            0x4 => "temperature",
            0x5 => "device hardware",
            0x6 => "device software",
            0x7 => "additional modules",
            0x8 => "monitoring",
            0x9 => "external error",
            0xF => match code >> 8 {
                0xFF => "device specific",
                _ => "additional functions",
            },
            _ => "unknown error class",
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_vectors() {
        // Node 2, 0x2310 (continuous over-current), register 0x03.
        let f = encode(2, 0x2310, 0x03, [0; 5]);
        assert_eq!(f.id, 0x082);
        assert_eq!(f.payload(), &[0x10, 0x23, 0x03, 0, 0, 0, 0, 0]);
        let e = decode(0x082, f.payload()).expect("valid EMCY");
        assert_eq!(e.code, 0x2310);
        assert_eq!(e.node, 2);
        assert!(!e.is_error_reset());
        assert!(decode(0x082, &[0, 0, 0]).is_ok_and(|e| e.is_error_reset()));
        assert_eq!(decode(0x082, &[0, 0]), Err(DecodeError::Length(2)));
        assert_eq!(
            decode(0x080, &[0; 8]),
            Err(DecodeError::UnexpectedId(0x080))
        );
        assert_eq!(
            decode(0x182, &[0; 8]),
            Err(DecodeError::UnexpectedId(0x182))
        );
        assert_eq!(describe(0x2310), "current");
        assert_eq!(describe(0x8130), "life guard error or heartbeat error");
        assert_eq!(describe(0xFF01), "device specific");
    }

    proptest! {
        #[test]
        fn decode_any_frame(id in any::<u16>(), data in proptest::collection::vec(any::<u8>(), 0..12)) {
            if let Ok(e) = decode(id, &data) {
                prop_assert!((3..=8).contains(&data.len()));
                let again = encode(e.node, e.code, e.register, e.vendor);
                prop_assert_eq!(again.id, id);
                prop_assert_eq!(&again.payload()[..data.len()], &data[..]);
            }
            let _ = describe(u16::from_le_bytes([data.first().copied().unwrap_or(0), data.get(1).copied().unwrap_or(0)]));
        }
    }
}
