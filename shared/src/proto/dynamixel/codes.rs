//! Instruction codes and the status error byte.

/// An instruction code (the byte after the length). Unknown codes are representable, so a
/// decoded packet always has one; compare against the associated constants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Instruction(pub u8);

impl Instruction {
    /// Check that a device with the packet's ID exists; it answers with model and firmware.
    pub const PING: Self = Self(0x01);
    /// Read `length` bytes from `address`.
    pub const READ: Self = Self(0x02);
    /// Write bytes from `address`.
    pub const WRITE: Self = Self(0x03);
    /// Like WRITE, but executed only on a later ACTION.
    pub const REG_WRITE: Self = Self(0x04);
    /// Execute the registered REG_WRITE.
    pub const ACTION: Self = Self(0x05);
    /// Reset the control table to factory defaults (one option parameter).
    pub const FACTORY_RESET: Self = Self(0x06);
    /// Reboot the device.
    pub const REBOOT: Self = Self(0x08);
    /// Reset certain information (not implemented at the typed level).
    pub const CLEAR: Self = Self(0x10);
    /// A device's answer to an instruction.
    pub const STATUS: Self = Self(0x55);
    /// Read the same address range from several devices.
    pub const SYNC_READ: Self = Self(0x82);
    /// Write the same address range on several devices.
    pub const SYNC_WRITE: Self = Self(0x83);
    /// Read different address ranges from several devices (not implemented at the typed level).
    pub const BULK_READ: Self = Self(0x92);
    /// Write different address ranges on several devices (not implemented at the typed level).
    pub const BULK_WRITE: Self = Self(0x93);

    /// The wire byte.
    pub const fn code(self) -> u8 {
        self.0
    }

    /// The e-Manual name of a known instruction, `None` for other codes.
    pub const fn name(self) -> Option<&'static str> {
        Some(match self.0 {
            0x01 => "PING",
            0x02 => "READ",
            0x03 => "WRITE",
            0x04 => "REG_WRITE",
            0x05 => "ACTION",
            0x06 => "FACTORY_RESET",
            0x08 => "REBOOT",
            0x10 => "CLEAR",
            0x20 => "CONTROL_TABLE_BACKUP",
            0x55 => "STATUS",
            0x82 => "SYNC_READ",
            0x83 => "SYNC_WRITE",
            0x8A => "FAST_SYNC_READ",
            0x92 => "BULK_READ",
            0x93 => "BULK_WRITE",
            0x9A => "FAST_BULK_READ",
            _ => return None,
        })
    }
}

/// The processing-error number in the low 7 bits of a status packet's ERROR byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ErrorNumber {
    /// Failed to process the instruction packet.
    ResultFail = 0x01,
    /// Undefined instruction, or ACTION without a REG_WRITE.
    Instruction = 0x02,
    /// The CRC of the received packet did not match.
    Crc = 0x03,
    /// Data outside the address's minimum/maximum.
    DataRange = 0x04,
    /// Data shorter than the addressed item.
    DataLength = 0x05,
    /// Data outside the configured limit.
    DataLimit = 0x06,
    /// Write to a read-only or undefined address, read of a write-only or undefined address,
    /// or an EEPROM write while torque is enabled.
    Access = 0x07,
}

impl ErrorNumber {
    /// The number for `value` (low 7 bits of the ERROR byte), `None` for 0 or unknown values.
    pub const fn from_u8(value: u8) -> Option<Self> {
        Some(match value {
            0x01 => Self::ResultFail,
            0x02 => Self::Instruction,
            0x03 => Self::Crc,
            0x04 => Self::DataRange,
            0x05 => Self::DataLength,
            0x06 => Self::DataLimit,
            0x07 => Self::Access,
            _ => return None,
        })
    }
}

/// A status packet's ERROR byte: bit 7 is the hardware alert (read the device's hardware error
/// status register for the cause); bits 6..0 are the processing-error number (0 = success).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct StatusError(pub u8);

impl StatusError {
    /// No alert, no error.
    pub const NONE: Self = Self(0);
    /// The hardware-alert bit.
    pub const ALERT_BIT: u8 = 0x80;

    /// An ERROR byte from its parts.
    pub const fn new(alert: bool, number: Option<ErrorNumber>) -> Self {
        let n = match number {
            Some(n) => n as u8,
            None => 0,
        };
        Self(if alert { n | Self::ALERT_BIT } else { n })
    }

    /// The hardware-alert bit (bit 7).
    pub const fn alert(self) -> bool {
        self.0 & Self::ALERT_BIT != 0
    }

    /// The raw error number (bits 6..0); 0 means the instruction was processed.
    pub const fn number(self) -> u8 {
        self.0 & !Self::ALERT_BIT
    }

    /// The error number as a known kind, `None` when 0 or unknown.
    pub const fn kind(self) -> Option<ErrorNumber> {
        ErrorNumber::from_u8(self.number())
    }

    /// True when there is neither an alert nor an error number.
    pub const fn is_ok(self) -> bool {
        self.0 == 0
    }
}
