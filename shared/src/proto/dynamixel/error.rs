//! Errors: why a packet could not be encoded, or bytes are not a valid packet or request.

use thiserror::Error;

/// Why a packet could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum EncodeError {
    /// The output buffer cannot hold the packet; see [`max_encoded_len`].
    ///
    /// [`max_encoded_len`]: super::max_encoded_len
    #[error("output buffer too small for the packet")]
    BufferTooSmall,
    /// The packet's length does not fit the 16-bit length field.
    #[error("packet too long for the 16-bit length field")]
    TooLong,
    /// A packet ID other than 0..=252 or the broadcast ID 254 (or, for a status packet or an
    /// ID inside a sync list, other than 0..=252).
    #[error("invalid Dynamixel ID {0}")]
    InvalidId(u8),
    /// A sync-write entry whose data length differs from the declared length.
    #[error("sync write data for ID {id} has {got} bytes, expected {expected}")]
    DataLength {
        /// The entry's device ID.
        id: u8,
        /// The declared per-device length.
        expected: usize,
        /// The entry's data length.
        got: usize,
    },
}

/// Why bytes are not a valid packet, or a packet is not a valid request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum DecodeError {
    /// The input ends before the packet does.
    #[error("truncated packet")]
    Truncated,
    /// The input does not start with `FF FF FD 00`.
    #[error("bad header")]
    BadHeader,
    /// The packet ID is 253 or 255, which are never used.
    #[error("invalid packet ID {0}")]
    BadId(u8),
    /// The length field is below 3 (instruction + CRC) or above the accepted maximum.
    #[error("bad length field {0}")]
    BadLength(u16),
    /// The CRC does not match.
    #[error("CRC mismatch: computed {computed:#06x}, received {received:#06x}")]
    BadCrc {
        /// The CRC of the received bytes.
        computed: u16,
        /// The CRC field of the packet.
        received: u16,
    },
    /// A status packet without its ERROR byte.
    #[error("status packet without an error byte")]
    MissingErrorByte,
    /// The scratch buffer passed to [`decode`] is smaller than the packet's payload.
    ///
    /// [`decode`]: super::decode
    #[error("scratch buffer too small")]
    ScratchTooSmall,
    /// [`Packet::request`] on a status packet.
    ///
    /// [`Packet::request`]: super::Packet::request
    #[error("status packet is not a request")]
    NotARequest,
    /// [`Packet::request`] on an instruction without a typed interpretation.
    ///
    /// [`Packet::request`]: super::Packet::request
    #[error("unsupported instruction {0:#04x}")]
    UnsupportedInstruction(u8),
    /// The parameters do not have the shape the instruction requires.
    #[error("bad parameters for instruction {instruction:#04x} ({len} bytes)")]
    BadParams {
        /// The instruction code.
        instruction: u8,
        /// The number of parameter bytes received.
        len: usize,
    },
}
