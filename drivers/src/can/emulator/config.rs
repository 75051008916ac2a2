//! What the emulated drives are: node ids, encoder resolution and mounting, the
//! identity (CiA 301 0x1018, the visible strings 0x1008–0x100A), 0x6076, 0x6502, and
//! the objects they lack. [`EmulatorConfig::from`] a [`CanBusConfig`] wires the emulated
//! robot as the configuration says.

use crate::AXES;
use crate::can::plan::config::CanBusConfig;
use crate::can::protocol::cia402;

/// What the emulated drives are (the drive-side numbers the master checks).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EmulatorConfig {
    /// Node ids, axis order.
    pub node_ids: [u8; AXES],
    /// Encoder increments per revolution, per axis.
    pub encoder_increments_per_rev: [u32; AXES],
    /// How each emulated motor is mounted: −1 = encoder and torque reversed with respect
    /// to the joint angle (0x6064 = −q · N / 2π; a positive target torque turns the joint
    /// the way q decreases). Taken from the configuration's `joint_direction`, so the
    /// emulated robot is wired as the configuration says.
    pub direction: [i8; AXES],
    /// Added to every position actual value (increments): the encoders of an
    /// uncalibrated robot (`dualvd emulate --encoder-offset-counts`). The configuration's
    /// `joint_offset_rad` is NOT applied here: at zero shift the encoders read 0 at q = 0.
    pub start_offset_increments: [i32; AXES],
    /// 0x6076 reported (mN·m).
    pub rated_torque_mnm: u32,
    /// 0x6072 at power on (per mille of rated).
    pub max_torque_permille: u16,
    /// 0x1018:01 vendor id.
    pub vendor_id: u32,
    /// 0x1018:02 product code.
    pub product_code: u32,
    /// 0x1018:03 revision number.
    pub revision: u32,
    /// 0x1018:04 serial number of each axis's drive.
    pub serial_numbers: [u32; AXES],
    /// 0x1008 device name, 0x1009 hardware version, 0x100A software version; `None`:
    /// the object does not exist (they are optional in CiA 301).
    pub device_name: Option<String>,
    /// 0x1009.
    pub hardware_version: Option<String>,
    /// 0x100A.
    pub software_version: Option<String>,
    /// Segmented upload initiate responses indicate the size (`0x41`) or not (`0x40`).
    pub segmented_size_indicated: bool,
    /// Test hook: the server sends the second segment with the wrong toggle bit.
    pub segment_toggle_error: bool,
    /// 0x6502 supported drive modes (bit 9: CST).
    pub supported_modes: u32,
    /// Objects (indices) the emulated drives do not have: SDO access aborts with
    /// 0x06020000 and mapping them is refused the same way.
    pub missing_objects: Vec<u16>,
    /// 0x1017 heartbeat producer time at power on and after a reset (ms; 0 = off).
    pub heartbeat_producer_default_ms: u16,
}

impl From<&CanBusConfig> for EmulatorConfig {
    fn from(c: &CanBusConfig) -> Self {
        Self {
            node_ids: c.node_ids,
            encoder_increments_per_rev: c.encoder_increments_per_rev,
            direction: c.joint_direction,
            start_offset_increments: [0; AXES],
            rated_torque_mnm: c.rated_torque_mnm,
            max_torque_permille: 3000,
            vendor_id: EMULATOR_VENDOR_ID,
            product_code: 0x0000_0402,
            revision: 0x0001_0000,
            serial_numbers: c.node_ids.map(|n| 1000 + u32::from(n)),
            device_name: Some("dualv emulated CiA 402 drive".to_owned()),
            hardware_version: Some("emulator".to_owned()),
            software_version: Some(env!("CARGO_PKG_VERSION").to_owned()),
            segmented_size_indicated: true,
            segment_toggle_error: false,
            supported_modes: cia402::SUPPORTED_MODE_CST,
            missing_objects: Vec::new(),
            heartbeat_producer_default_ms: 0,
        }
    }
}

/// 0x1018:01 of the emulated drives: not a CiA-assigned vendor id (CiA assigns ids
/// to members; this one is outside any use the project makes of real ones).
pub const EMULATOR_VENDOR_ID: u32 = 0x00DE_A1E0;

impl EmulatorConfig {
    pub(super) fn has(&self, index: u16) -> bool {
        !self.missing_objects.contains(&index)
    }

    pub(super) fn visible_string(&self, index: u16) -> Option<&str> {
        match index {
            0x1008 => self.device_name.as_deref(),
            0x1009 => self.hardware_version.as_deref(),
            0x100A => self.software_version.as_deref(),
            _ => None,
        }
    }
}
