//! Dynamixel Protocol 2.0: a pure, allocation-free packet codec for both ends of the bus.
//!
//! The master side (the servo driver) builds instruction packets and decodes status packets;
//! the device side (the simulator's emulated servo bus) decodes instruction packets, interprets
//! them ([`Packet::request`]) and builds status packets ([`encode_status`]).
//!
//! # Wire format (ROBOTIS e-Manual, "DYNAMIXEL Protocol 2.0")
//!
//! ```text
//! FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H
//! ```
//!
//! - `LEN` (little-endian) counts the instruction, the parameters (after byte stuffing) and the
//!   two CRC bytes, so `LEN = stuffed params + 3`.
//! - A status packet has instruction `0x55` followed by an ERROR byte, then its parameters.
//! - The CRC is CRC-16/BUYPASS (polynomial `0x8005`, initial value 0, not reflected, no final
//!   XOR), taken over every byte from the first header byte to the last (stuffed) parameter,
//!   and sent little-endian.
//! - Byte stuffing: in the region from the instruction to the last parameter, every occurrence of
//!   `FF FF FD` is followed by an extra `FD` (`FF FF FD FD`); the length and the CRC cover the
//!   stuffed bytes, and the receiver removes the extra `FD` after checking the CRC.
//!
//! # Instructions
//!
//! Typed builders, typed device-side interpretation ([`Request`]) and round-trip tests exist for:
//! PING (0x01), READ (0x02), WRITE (0x03), REG_WRITE (0x04), ACTION (0x05),
//! FACTORY_RESET (0x06), REBOOT (0x08), SYNC_READ (0x82), SYNC_WRITE (0x83) and
//! STATUS (0x55, [`encode_status`] and [`Packet::error`]).
//!
//! **Not implemented** at the typed level: CLEAR (0x10), CONTROL_TABLE_BACKUP (0x20),
//! FAST_SYNC_READ (0x8A), BULK_READ (0x92), BULK_WRITE (0x93), FAST_BULK_READ (0x9A). These can
//! still be framed with [`encode_packet`] (the caller builds the parameter bytes) and are decoded
//! and CRC-checked like any other packet, but [`Packet::request`] answers
//! [`DecodeError::UnsupportedInstruction`] for them. Protocol 1.0 is not implemented.
//!
//! # Decoding
//!
//! [`StreamDecoder`] takes arbitrary bytes from a serial port, resynchronises on the next
//! `FF FF FD 00` after garbage, bad CRCs, truncated packets and absurd lengths, and counts what
//! it threw away ([`DecoderStats`]). [`decode`] checks one whole packet held in a slice.
//! Neither allocates nor panics on any input.
//!
//! Decoding is lenient in one respect: an unstuffed `FF FF FD` inside a CRC-valid packet (which
//! a compliant transmitter never sends) is kept as is rather than rejected. A corrupt length
//! field makes the decoder wait for that many bytes; when the line goes idle (the driver's
//! response timeout), drain [`StreamDecoder::flush_next`] to drop the stuck candidate and still
//! get the complete packets behind it.

mod codes;
mod crc;
mod encode;
mod error;
mod frame;
mod packet;
mod stream;

pub use codes::{ErrorNumber, Instruction, StatusError};
pub use crc::{crc16, crc16_update};
pub use encode::{
    encode_action, encode_factory_reset, encode_packet, encode_ping, encode_read, encode_reboot, encode_reg_write,
    encode_status, encode_sync_read, encode_sync_write, encode_sync_write_slices, encode_write, max_encoded_len,
    PingInfo,
};
pub use error::{DecodeError, EncodeError};
pub use frame::decode;
pub use packet::{Packet, Request, SyncRead, SyncWrite, SyncWriteEntries};
pub use stream::{DecoderStats, StreamDecoder};

/// The four bytes that start every packet: header `FF FF FD` and the reserved byte `00`.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// The broadcast packet ID: every device executes the instruction.
pub const BROADCAST_ID: u8 = 0xFE;
/// The highest ID a device can have (0..=252; 253 and 255 are never used as IDs).
pub const MAX_DEVICE_ID: u8 = 252;
/// Bytes before the instruction: header, reserved, ID and the two length bytes.
pub const PREFIX_LEN: usize = 7;
/// Bytes of CRC at the end of a packet.
pub const CRC_LEN: usize = 2;
/// The shortest possible packet: prefix, instruction and CRC (a PING).
pub const MIN_PACKET_LEN: usize = PREFIX_LEN + 1 + CRC_LEN;
/// The default capacity of a [`StreamDecoder`]: the longest packet (on the wire, stuffed) it
/// accepts. Longer packets are treated as garbage.
pub const DEFAULT_CAPACITY: usize = 256;

/// The byte pattern after which the transmitter stuffs an extra `0xFD`.
const STUFF_PATTERN: [u8; 3] = [0xFF, 0xFF, 0xFD];
/// The byte inserted after [`STUFF_PATTERN`].
const STUFF_BYTE: u8 = 0xFD;
