//! Decoded packets and their device-side interpretation.

use super::codes::{Instruction, StatusError};
use super::encode::{
    encode_action, encode_factory_reset, encode_packet, encode_ping, encode_read, encode_reboot, encode_reg_write,
    encode_status, encode_sync_read, encode_write, sync_write_from,
};
use super::error::{DecodeError, EncodeError};

/// A complete, CRC-checked packet with the byte stuffing removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet<'a> {
    /// The packet ID (the addressed device, or the answering device for a status packet).
    pub id: u8,
    /// The instruction code; [`Instruction::STATUS`] for a device's answer.
    pub instruction: Instruction,
    /// The ERROR byte of a status packet; `None` for instruction packets.
    pub error: Option<StatusError>,
    /// The parameters (after the ERROR byte for a status packet), unstuffed.
    pub params: &'a [u8],
}

impl<'a> Packet<'a> {
    /// True for a device's status packet.
    pub fn is_status(&self) -> bool {
        self.error.is_some()
    }

    /// Encodes the packet again (instruction or status) into `out`.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        match self.error {
            Some(error) => encode_status(self.id, error, self.params, out),
            None => encode_packet(self.id, self.instruction, self.params, out),
        }
    }

    /// Device side: what an instruction packet asks for.
    pub fn request(&self) -> Result<Request<'a>, DecodeError> {
        if self.is_status() {
            return Err(DecodeError::NotARequest);
        }
        let params = self.params;
        let bad = DecodeError::BadParams { instruction: self.instruction.code(), len: params.len() };
        match self.instruction {
            Instruction::PING => no_params(params, Request::Ping, bad),
            Instruction::ACTION => no_params(params, Request::Action, bad),
            Instruction::REBOOT => no_params(params, Request::Reboot, bad),
            Instruction::FACTORY_RESET => match *params {
                [option] => Ok(Request::FactoryReset { option }),
                _ => Err(bad),
            },
            Instruction::READ => match *params {
                [a0, a1, l0, l1] => {
                    Ok(Request::Read { address: u16::from_le_bytes([a0, a1]), length: u16::from_le_bytes([l0, l1]) })
                }
                _ => Err(bad),
            },
            Instruction::WRITE => {
                let (address, data) = split_address(params).ok_or(bad)?;
                Ok(Request::Write { address, data })
            }
            Instruction::REG_WRITE => {
                let (address, data) = split_address(params).ok_or(bad)?;
                Ok(Request::RegWrite { address, data })
            }
            Instruction::SYNC_READ => {
                let (address, length, ids) = split_address_length(params).ok_or(bad)?;
                Ok(Request::SyncRead(SyncRead { address, length, ids }))
            }
            Instruction::SYNC_WRITE => {
                let (address, length, records) = split_address_length(params).ok_or(bad)?;
                if records.len() % (usize::from(length) + 1) != 0 {
                    return Err(bad);
                }
                Ok(Request::SyncWrite(SyncWrite { address, length, records }))
            }
            other => Err(DecodeError::UnsupportedInstruction(other.code())),
        }
    }
}

fn no_params<'a>(params: &[u8], request: Request<'a>, bad: DecodeError) -> Result<Request<'a>, DecodeError> {
    if params.is_empty() {
        Ok(request)
    } else {
        Err(bad)
    }
}

fn split_address(params: &[u8]) -> Option<(u16, &[u8])> {
    match params {
        [a0, a1, rest @ ..] => Some((u16::from_le_bytes([*a0, *a1]), rest)),
        _ => None,
    }
}

fn split_address_length(params: &[u8]) -> Option<(u16, u16, &[u8])> {
    match params {
        [a0, a1, l0, l1, rest @ ..] => Some((u16::from_le_bytes([*a0, *a1]), u16::from_le_bytes([*l0, *l1]), rest)),
        _ => None,
    }
}

/// What an instruction packet asks a device to do (device side).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request<'a> {
    /// Answer with [`PingInfo`].
    ///
    /// [`PingInfo`]: super::PingInfo
    Ping,
    /// Answer with `length` bytes from `address`.
    Read {
        /// First control-table address.
        address: u16,
        /// Number of bytes.
        length: u16,
    },
    /// Write `data` from `address`.
    Write {
        /// First control-table address.
        address: u16,
        /// The bytes to write.
        data: &'a [u8],
    },
    /// Register a write of `data` from `address` until ACTION.
    RegWrite {
        /// First control-table address.
        address: u16,
        /// The bytes to write.
        data: &'a [u8],
    },
    /// Execute the registered write.
    Action,
    /// Reset to factory defaults with this option byte.
    FactoryReset {
        /// 0xFF all, 0x01 all but ID, 0x02 all but ID and baud rate.
        option: u8,
    },
    /// Reboot.
    Reboot,
    /// Several devices answer, in list order.
    SyncRead(SyncRead<'a>),
    /// Several devices write their own data.
    SyncWrite(SyncWrite<'a>),
}

impl Request<'_> {
    /// Encodes this request addressed to `id` (SYNC_READ and SYNC_WRITE always go to
    /// [`BROADCAST_ID`] and ignore `id`).
    ///
    /// [`BROADCAST_ID`]: super::BROADCAST_ID
    pub fn encode(&self, id: u8, out: &mut [u8]) -> Result<usize, EncodeError> {
        match *self {
            Request::Ping => encode_ping(id, out),
            Request::Read { address, length } => encode_read(id, address, length, out),
            Request::Write { address, data } => encode_write(id, address, data, out),
            Request::RegWrite { address, data } => encode_reg_write(id, address, data, out),
            Request::Action => encode_action(id, out),
            Request::FactoryReset { option } => encode_factory_reset(id, option, out),
            Request::Reboot => encode_reboot(id, out),
            Request::SyncRead(sync) => encode_sync_read(sync.address, sync.length, sync.ids, out),
            Request::SyncWrite(sync) => sync_write_from(sync.address, sync.length, sync.entries(), out),
        }
    }
}

/// The parameters of a SYNC_READ: read `length` bytes from `address` on each of `ids`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncRead<'a> {
    /// First control-table address.
    pub address: u16,
    /// Bytes per device.
    pub length: u16,
    /// The devices, in the order they must answer.
    pub ids: &'a [u8],
}

impl SyncRead<'_> {
    /// Where `id` is in the answer order, `None` if it is not asked.
    pub fn slot_of(&self, id: u8) -> Option<usize> {
        self.ids.iter().position(|&x| x == id)
    }
}

/// The parameters of a SYNC_WRITE: `length` bytes from `address`, per device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncWrite<'a> {
    /// First control-table address.
    pub address: u16,
    /// Bytes per device.
    pub length: u16,
    /// `(id, data...)` records, each `1 + length` bytes (checked by [`Packet::request`]).
    records: &'a [u8],
}

impl<'a> SyncWrite<'a> {
    /// The `(id, data)` entries in packet order.
    pub fn entries(&self) -> SyncWriteEntries<'a> {
        SyncWriteEntries { chunks: self.records.chunks_exact(usize::from(self.length) + 1) }
    }

    /// The data for device `id` (the first entry for it), `None` if it is not addressed.
    pub fn data_for(&self, id: u8) -> Option<&'a [u8]> {
        self.entries().find(|(x, _)| *x == id).map(|(_, data)| data)
    }

    /// The number of devices addressed.
    pub fn len(&self) -> usize {
        self.records.len() / (usize::from(self.length) + 1)
    }

    /// True when no device is addressed.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }
}

/// Iterator over a SYNC_WRITE's `(id, data)` entries.
#[derive(Debug, Clone)]
pub struct SyncWriteEntries<'a> {
    chunks: core::slice::ChunksExact<'a, u8>,
}

impl<'a> Iterator for SyncWriteEntries<'a> {
    type Item = (u8, &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        let (id, data) = self.chunks.next()?.split_first()?;
        Some((*id, data))
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.chunks.size_hint()
    }
}
