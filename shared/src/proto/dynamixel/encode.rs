//! Encoding: framing (byte stuffing, length, CRC) and the typed instruction and status builders.

use super::codes::{Instruction, StatusError};
use super::crc::crc16;
use super::error::EncodeError;
use super::{BROADCAST_ID, CRC_LEN, HEADER, MAX_DEVICE_ID, PREFIX_LEN, STUFF_BYTE, STUFF_PATTERN};

/// The longest packet `encode_*` can produce for `params_len` parameter bytes (including a
/// status packet's error byte), with worst-case byte stuffing. Use it to size output buffers.
pub const fn max_encoded_len(params_len: usize) -> usize {
    let region = params_len.saturating_add(2);
    region.saturating_add(region / 3).saturating_add(PREFIX_LEN + CRC_LEN)
}

/// Writes one packet into a caller buffer, stuffing the instruction-to-parameters region.
struct Writer<'o> {
    out: &'o mut [u8],
    pos: usize,
    /// The last three bytes of the stuffed region, for spotting `FF FF FD`.
    tail: [u8; 3],
}

impl<'o> Writer<'o> {
    /// Writes the header, reserved byte, ID and a placeholder length, then the instruction.
    fn start(out: &'o mut [u8], id: u8, instruction: Instruction) -> Result<Self, EncodeError> {
        let mut writer = Self { out, pos: 0, tail: [0; 3] };
        for byte in HEADER {
            writer.raw(byte)?;
        }
        writer.raw(id)?;
        writer.raw(0)?;
        writer.raw(0)?;
        writer.byte(instruction.code())?;
        Ok(writer)
    }

    fn raw(&mut self, byte: u8) -> Result<(), EncodeError> {
        let slot = self.out.get_mut(self.pos).ok_or(EncodeError::BufferTooSmall)?;
        *slot = byte;
        self.pos += 1;
        Ok(())
    }

    /// One byte of the stuffed region.
    fn byte(&mut self, byte: u8) -> Result<(), EncodeError> {
        self.raw(byte)?;
        self.shift_tail(byte);
        if self.tail == STUFF_PATTERN {
            self.raw(STUFF_BYTE)?;
            self.shift_tail(STUFF_BYTE);
        }
        Ok(())
    }

    fn shift_tail(&mut self, byte: u8) {
        self.tail = [self.tail[1], self.tail[2], byte];
    }

    fn bytes(&mut self, bytes: &[u8]) -> Result<(), EncodeError> {
        bytes.iter().try_for_each(|&b| self.byte(b))
    }

    fn u16(&mut self, value: u16) -> Result<(), EncodeError> {
        self.bytes(&value.to_le_bytes())
    }

    /// Fills in the length, appends the CRC and returns the packet's total length.
    fn finish(mut self) -> Result<usize, EncodeError> {
        let len = self.pos - PREFIX_LEN + CRC_LEN;
        let len = u16::try_from(len).map_err(|_| EncodeError::TooLong)?;
        let len_field = self.out.get_mut(5..PREFIX_LEN).ok_or(EncodeError::BufferTooSmall)?;
        len_field.copy_from_slice(&len.to_le_bytes());
        let body = self.out.get(..self.pos).ok_or(EncodeError::BufferTooSmall)?;
        let crc = crc16(body);
        for byte in crc.to_le_bytes() {
            self.raw(byte)?;
        }
        Ok(self.pos)
    }
}

fn check_packet_id(id: u8) -> Result<(), EncodeError> {
    if id <= MAX_DEVICE_ID || id == BROADCAST_ID {
        Ok(())
    } else {
        Err(EncodeError::InvalidId(id))
    }
}

fn check_device_id(id: u8) -> Result<(), EncodeError> {
    if id <= MAX_DEVICE_ID {
        Ok(())
    } else {
        Err(EncodeError::InvalidId(id))
    }
}

/// Frames any instruction with already-built parameter bytes (stuffing, length and CRC are
/// added). Returns the packet length written at the start of `out`.
pub fn encode_packet(id: u8, instruction: Instruction, params: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    check_packet_id(id)?;
    let mut writer = Writer::start(out, id, instruction)?;
    writer.bytes(params)?;
    writer.finish()
}

/// PING `id` (or [`BROADCAST_ID`]).
pub fn encode_ping(id: u8, out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_packet(id, Instruction::PING, &[], out)
}

/// READ `length` bytes from `address` of device `id`.
pub fn encode_read(id: u8, address: u16, length: u16, out: &mut [u8]) -> Result<usize, EncodeError> {
    check_packet_id(id)?;
    let mut writer = Writer::start(out, id, Instruction::READ)?;
    writer.u16(address)?;
    writer.u16(length)?;
    writer.finish()
}

/// WRITE `data` from `address` of device `id`.
pub fn encode_write(id: u8, address: u16, data: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_address_data(id, Instruction::WRITE, address, data, out)
}

/// REG_WRITE `data` from `address` of device `id` (executed on the next ACTION).
pub fn encode_reg_write(id: u8, address: u16, data: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_address_data(id, Instruction::REG_WRITE, address, data, out)
}

fn encode_address_data(
    id: u8,
    instruction: Instruction,
    address: u16,
    data: &[u8],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    check_packet_id(id)?;
    let mut writer = Writer::start(out, id, instruction)?;
    writer.u16(address)?;
    writer.bytes(data)?;
    writer.finish()
}

/// ACTION: run the registered REG_WRITE on `id` (or every device with [`BROADCAST_ID`]).
pub fn encode_action(id: u8, out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_packet(id, Instruction::ACTION, &[], out)
}

/// REBOOT device `id`.
pub fn encode_reboot(id: u8, out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_packet(id, Instruction::REBOOT, &[], out)
}

/// FACTORY_RESET device `id`; `option` is 0xFF (all), 0x01 (all but ID) or 0x02 (all but ID
/// and baud rate).
pub fn encode_factory_reset(id: u8, option: u8, out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_packet(id, Instruction::FACTORY_RESET, &[option], out)
}

/// SYNC_READ (broadcast): every device in `ids` answers, in list order, with a status packet
/// holding `length` bytes from `address`.
pub fn encode_sync_read(address: u16, length: u16, ids: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    ids.iter().try_for_each(|&id| check_device_id(id))?;
    let mut writer = Writer::start(out, BROADCAST_ID, Instruction::SYNC_READ)?;
    writer.u16(address)?;
    writer.u16(length)?;
    writer.bytes(ids)?;
    writer.finish()
}

/// SYNC_WRITE (broadcast) of `L` bytes from `address` on each `(id, data)` device; the
/// per-device length is `L`. E.g. goal positions:
/// `encode_sync_write(30, &[(1, 512u16.to_le_bytes()), (2, 300u16.to_le_bytes())], out)`.
pub fn encode_sync_write<const L: usize>(
    address: u16,
    entries: &[(u8, [u8; L])],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let length = u16::try_from(L).map_err(|_| EncodeError::TooLong)?;
    sync_write_from(address, length, entries.iter().map(|(id, data)| (*id, &data[..])), out)
}

/// SYNC_WRITE (broadcast) of `length` bytes from `address`, each entry's data given as a
/// slice; an entry whose data is not exactly `length` bytes is an error.
pub fn encode_sync_write_slices(
    address: u16,
    length: u16,
    entries: &[(u8, &[u8])],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    sync_write_from(address, length, entries.iter().copied(), out)
}

pub(super) fn sync_write_from<'d>(
    address: u16,
    length: u16,
    entries: impl Iterator<Item = (u8, &'d [u8])> + Clone,
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let expected = usize::from(length);
    for (id, data) in entries.clone() {
        check_device_id(id)?;
        if data.len() != expected {
            return Err(EncodeError::DataLength { id, expected, got: data.len() });
        }
    }
    let mut writer = Writer::start(out, BROADCAST_ID, Instruction::SYNC_WRITE)?;
    writer.u16(address)?;
    writer.u16(length)?;
    for (id, data) in entries {
        writer.byte(id)?;
        writer.bytes(data)?;
    }
    writer.finish()
}

/// A device's STATUS packet (device side): `error`, then `params` (for READ / SYNC_READ the
/// data read; for PING [`PingInfo::to_params`]; empty for writes).
pub fn encode_status(id: u8, error: StatusError, params: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    check_device_id(id)?;
    let mut writer = Writer::start(out, id, Instruction::STATUS)?;
    writer.byte(error.0)?;
    writer.bytes(params)?;
    writer.finish()
}

/// The parameters of a PING status packet: model number and firmware version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PingInfo {
    /// The device's model number (XL-320: 350).
    pub model_number: u16,
    /// The firmware version.
    pub firmware: u8,
}

impl PingInfo {
    /// Parses a PING status packet's parameters (exactly 3 bytes).
    pub fn from_params(params: &[u8]) -> Option<Self> {
        match *params {
            [lo, hi, firmware] => Some(Self { model_number: u16::from_le_bytes([lo, hi]), firmware }),
            _ => None,
        }
    }

    /// The 3 parameter bytes of the PING status packet.
    pub const fn to_params(self) -> [u8; 3] {
        let [lo, hi] = self.model_number.to_le_bytes();
        [lo, hi, self.firmware]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_encoded_len_bounds_worst_case_stuffing() {
        let data = [0xFF, 0xFF, 0xFD].repeat(20);
        let mut out = [0u8; 256];
        let n = encode_status(1, StatusError(0xFF), &data, &mut out).unwrap();
        assert!(n <= max_encoded_len(data.len()));
        let n = encode_write(1, 0xFFFF, &data, &mut out).unwrap();
        assert!(n <= max_encoded_len(data.len() + 2));
    }
}
