//! Framing shared by the one-shot and the streaming decoder.

use super::codes::{Instruction, StatusError};
use super::crc::crc16;
use super::error::DecodeError;
use super::packet::Packet;
use super::{CRC_LEN, HEADER, PREFIX_LEN, STUFF_BYTE, STUFF_PATTERN};

/// Why the bytes at the start of a buffer are not (yet) a packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum FrameError {
    /// A valid prefix of a packet; more bytes are needed.
    Incomplete,
    /// Does not start with `FF FF FD`.
    NotHeader,
    /// `FF FF FD` followed by something other than the reserved `00`.
    BadReserved,
    /// ID 253 or 255.
    BadId(u8),
    /// Length field below 3 or the packet longer than allowed.
    BadLength(u16),
    /// CRC mismatch.
    BadCrc { computed: u16, received: u16 },
}

/// Checks the packet at the start of `buf` (at most `max_total` bytes long on the wire) and
/// returns its total length.
pub(super) fn check_frame(buf: &[u8], max_total: usize) -> Result<usize, FrameError> {
    let header_seen = buf.len().min(HEADER.len());
    let header_ok = buf.iter().zip(HEADER).take(3).all(|(b, h)| *b == h);
    if !header_ok {
        return Err(FrameError::NotHeader);
    }
    if header_seen < HEADER.len() {
        return Err(FrameError::Incomplete);
    }
    let (id, len) = match *buf {
        [_, _, _, 0x00, id, l0, l1, ..] => (id, u16::from_le_bytes([l0, l1])),
        [_, _, _, 0x00, ..] => return Err(FrameError::Incomplete),
        _ => return Err(FrameError::BadReserved),
    };
    if id == 0xFD || id == 0xFF {
        return Err(FrameError::BadId(id));
    }
    let total = PREFIX_LEN + usize::from(len);
    if usize::from(len) < 1 + CRC_LEN || total > max_total {
        return Err(FrameError::BadLength(len));
    }
    let frame = buf.get(..total).ok_or(FrameError::Incomplete)?;
    let (body, crc_bytes) = frame.split_at(total - CRC_LEN);
    let received = match *crc_bytes {
        [lo, hi] => u16::from_le_bytes([lo, hi]),
        _ => return Err(FrameError::Incomplete),
    };
    let computed = crc16(body);
    if computed == received {
        Ok(total)
    } else {
        Err(FrameError::BadCrc { computed, received })
    }
}

/// Removes byte stuffing in place; returns the unstuffed length.
fn unstuff_in_place(region: &mut [u8]) -> usize {
    let mut tail = [0u8; 3];
    let mut write = 0;
    for read in 0..region.len() {
        let Some(&byte) = region.get(read) else {
            break;
        };
        let stuffed = tail == STUFF_PATTERN && byte == STUFF_BYTE;
        tail = [tail[1], tail[2], byte];
        if !stuffed {
            if let Some(slot) = region.get_mut(write) {
                *slot = byte;
            }
            write += 1;
        }
    }
    write
}

/// Where the pieces of an unstuffed packet lie within its frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct Layout {
    id: u8,
    instruction: Instruction,
    error: Option<StatusError>,
    params_start: usize,
    params_end: usize,
}

/// Unstuffs `region` (instruction to last parameter, offsets relative to `region`) in place
/// and locates the parts.
pub(super) fn layout_in_place(id: u8, region: &mut [u8]) -> Result<Layout, DecodeError> {
    let len = unstuff_in_place(region);
    let unstuffed = region.get(..len).ok_or(DecodeError::Truncated)?;
    let (&instruction, rest) = unstuffed.split_first().ok_or(DecodeError::Truncated)?;
    let instruction = Instruction(instruction);
    let (error, params_start) = if instruction == Instruction::STATUS {
        let &error = rest.first().ok_or(DecodeError::MissingErrorByte)?;
        (Some(StatusError(error)), 2)
    } else {
        (None, 1)
    };
    Ok(Layout { id, instruction, error, params_start, params_end: len })
}

pub(super) fn packet_from(region: &[u8], layout: Layout) -> Option<Packet<'_>> {
    Some(Packet {
        id: layout.id,
        instruction: layout.instruction,
        error: layout.error,
        params: region.get(layout.params_start..layout.params_end)?,
    })
}

/// Decodes the one packet at the start of `input` (which must begin with the header; bytes
/// after the packet are ignored). The unstuffed instruction and parameters are copied into
/// `scratch` (at least `LEN - 2` bytes; [`DEFAULT_CAPACITY`] always suffices for a packet a
/// [`StreamDecoder`] accepts) and the packet borrows from it. Returns the packet and the number
/// of input bytes it took.
///
/// [`DEFAULT_CAPACITY`]: super::DEFAULT_CAPACITY
/// [`StreamDecoder`]: super::StreamDecoder
pub fn decode<'s>(input: &[u8], scratch: &'s mut [u8]) -> Result<(Packet<'s>, usize), DecodeError> {
    let total = check_frame(input, usize::MAX).map_err(|e| match e {
        FrameError::Incomplete => DecodeError::Truncated,
        FrameError::NotHeader | FrameError::BadReserved => DecodeError::BadHeader,
        FrameError::BadId(id) => DecodeError::BadId(id),
        FrameError::BadLength(len) => DecodeError::BadLength(len),
        FrameError::BadCrc { computed, received } => DecodeError::BadCrc { computed, received },
    })?;
    let id = input.get(4).copied().ok_or(DecodeError::Truncated)?;
    let region = input.get(PREFIX_LEN..total - CRC_LEN).ok_or(DecodeError::Truncated)?;
    let scratch = scratch.get_mut(..region.len()).ok_or(DecodeError::ScratchTooSmall)?;
    scratch.copy_from_slice(region);
    let layout = layout_in_place(id, scratch)?;
    let packet = packet_from(scratch, layout).ok_or(DecodeError::Truncated)?;
    Ok((packet, total))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unstuff_removes_only_the_inserted_byte() {
        let mut region = [0x03, 0xFF, 0xFF, 0xFD, 0xFD, 0xFD, 0x01];
        let n = unstuff_in_place(&mut region);
        assert_eq!(&region[..n], &[0x03, 0xFF, 0xFF, 0xFD, 0xFD, 0x01]);
    }

    #[test]
    fn frame_checks_in_order() {
        assert_eq!(check_frame(&[0xFF, 0xFF], 256), Err(FrameError::Incomplete));
        assert_eq!(check_frame(&[0xFF, 0x00], 256), Err(FrameError::NotHeader));
        assert_eq!(check_frame(&[0xFF, 0xFF, 0xFD, 0xFD, 1], 256), Err(FrameError::BadReserved));
        assert_eq!(check_frame(&[0xFF, 0xFF, 0xFD, 0, 0xFF, 3, 0], 256), Err(FrameError::BadId(0xFF)));
        assert_eq!(check_frame(&[0xFF, 0xFF, 0xFD, 0, 1, 2, 0], 256), Err(FrameError::BadLength(2)));
        assert_eq!(check_frame(&[0xFF, 0xFF, 0xFD, 0, 1, 0xFA, 0], 256), Err(FrameError::BadLength(0xFA)));
        assert_eq!(check_frame(&[0xFF, 0xFF, 0xFD, 0, 1, 3, 0, 1, 0x19], 256), Err(FrameError::Incomplete));
        assert_eq!(check_frame(&[0xFF, 0xFF, 0xFD, 0, 1, 3, 0, 1, 0x19, 0x4E], 256), Ok(10));
    }
}
