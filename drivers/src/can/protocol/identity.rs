//! Which drive the master talks to: the CiA 301 identity object 0x1018 (vendor id
//! mandatory; product code, revision and serial number optional) and the optional
//! visible strings 0x1008 manufacturer device name, 0x1009 hardware version, 0x100A
//! software version (read by segmented SDO upload). The master reads them at bring-up,
//! compares them with an optional expected identity per axis, and exposes them
//! ([`crate::can::CanMaster::identities`]) for logs, `rt-stats.json` and experiment metadata.

use std::fmt;

/// What a string object absent from the drive (0x1008..0x100A are optional) reads as.
pub const UNKNOWN: &str = "unknown";

/// The identity one drive reported at bring-up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DriveIdentity {
    /// CANopen node id.
    pub node_id: u8,
    /// 0x1018:01 vendor id (mandatory in CiA 301).
    pub vendor_id: u32,
    /// 0x1018:02 product code, `None` when the drive lacks the sub-index.
    pub product_code: Option<u32>,
    /// 0x1018:03 revision number.
    pub revision: Option<u32>,
    /// 0x1018:04 serial number.
    pub serial_number: Option<u32>,
    /// 0x1008 manufacturer device name, [`UNKNOWN`] when absent.
    pub device_name: String,
    /// 0x1009 manufacturer hardware version, [`UNKNOWN`] when absent.
    pub hardware_version: String,
    /// 0x100A manufacturer software version, [`UNKNOWN`] when absent.
    pub software_version: String,
}

fn opt_hex(v: Option<u32>) -> String {
    v.map_or_else(|| UNKNOWN.to_owned(), |v| format!("0x{v:08X}"))
}

impl DriveIdentity {
    /// The identity as a JSON object (no dependency on a JSON crate here: the daemon
    /// embeds it as is). Strings are escaped; absent numbers are `null`.
    pub fn to_json(&self) -> String {
        let num = |v: Option<u32>| v.map_or_else(|| "null".to_owned(), |v| v.to_string());
        format!(
            "{{\"node_id\":{},\"vendor_id\":{},\"product_code\":{},\"revision\":{},\"serial_number\":{},\"device_name\":{},\"hardware_version\":{},\"software_version\":{}}}",
            self.node_id,
            self.vendor_id,
            num(self.product_code),
            num(self.revision),
            num(self.serial_number),
            json_string(&self.device_name),
            json_string(&self.hardware_version),
            json_string(&self.software_version),
        )
    }
}

impl fmt::Display for DriveIdentity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "node {}: vendor 0x{:08X}, product {}, revision {}, serial {}, name \"{}\", hardware \"{}\", software \"{}\"",
            self.node_id,
            self.vendor_id,
            opt_hex(self.product_code),
            opt_hex(self.revision),
            opt_hex(self.serial_number),
            self.device_name.escape_debug(),
            self.hardware_version.escape_debug(),
            self.software_version.escape_debug(),
        )
    }
}

/// A JSON string literal for `s`.
pub fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The identity a configuration expects of one axis's drive; `None` fields are not
/// checked. A mismatch refuses the bring-up.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ExpectedIdentity {
    /// 0x1018:01.
    pub vendor_id: Option<u32>,
    /// 0x1018:02.
    pub product_code: Option<u32>,
    /// 0x1018:03.
    pub revision: Option<u32>,
    /// 0x1018:04.
    pub serial_number: Option<u32>,
    /// 0x1008.
    pub device_name: Option<String>,
}

impl ExpectedIdentity {
    /// Nothing expected.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// The first mismatch with `got`.
    pub fn mismatch(&self, got: &DriveIdentity) -> Option<Mismatch> {
        let hex = |v: u32| format!("0x{v:08X}");
        let checks = [
            (1, "vendor id", self.vendor_id, Some(got.vendor_id)),
            (2, "product code", self.product_code, got.product_code),
            (3, "revision", self.revision, got.revision),
            (4, "serial number", self.serial_number, got.serial_number),
        ];
        for (sub, what, want, have) in checks {
            if let Some(w) = want
                && have != Some(w)
            {
                return Some(Mismatch {
                    object: (0x1018, sub),
                    what,
                    expected: hex(w),
                    got: opt_hex(have),
                });
            }
        }
        if let Some(name) = &self.device_name
            && *name != got.device_name
        {
            return Some(Mismatch {
                object: (0x1008, 0),
                what: "device name",
                expected: format!("\"{name}\""),
                got: format!("\"{}\"", got.device_name),
            });
        }
        None
    }
}

/// One difference between the expected and the reported identity.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mismatch {
    /// The object `index:sub`.
    pub object: (u16, u8),
    /// Its name.
    pub what: &'static str,
    /// The configured value.
    pub expected: String,
    /// What the drive reported.
    pub got: String,
}

impl fmt::Display for Mismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "0x{:04X}:{:02X} {} is {}, expected {}",
            self.object.0, self.object.1, self.what, self.got, self.expected
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id() -> DriveIdentity {
        DriveIdentity {
            node_id: 2,
            vendor_id: 0x9A,
            product_code: Some(7),
            revision: None,
            serial_number: Some(1002),
            device_name: "drive \"x\"".into(),
            hardware_version: UNKNOWN.into(),
            software_version: "1.0".into(),
        }
    }

    #[test]
    fn mismatch_names_the_object() {
        let mut e = ExpectedIdentity {
            vendor_id: Some(0x9A),
            ..ExpectedIdentity::default()
        };
        assert_eq!(e.mismatch(&id()), None);
        e.revision = Some(3);
        let m = e.mismatch(&id()).map(|m| m.to_string());
        assert_eq!(
            m.as_deref(),
            Some("0x1018:03 revision is unknown, expected 0x00000003")
        );
        e.revision = None;
        e.device_name = Some("other".into());
        assert_eq!(e.mismatch(&id()).map(|m| m.object), Some((0x1008, 0)));
    }

    #[test]
    fn json_escapes() {
        let j = id().to_json();
        assert!(j.contains(r#""device_name":"drive \"x\"""#), "{j}");
        assert!(j.contains(r#""revision":null"#), "{j}");
        assert!(j.contains(r#""vendor_id":154"#), "{j}");
    }
}
