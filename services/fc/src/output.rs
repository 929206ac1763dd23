//! The S.BUS line to the flight controller: frames built from the selected sticks and written
//! without ever blocking the 1 kHz loop.
//!
//! The port is opened 100000 baud 8E2, as S.BUS requires; the line inversion is done in
//! hardware (an inverter, or a UART with TX inversion), not here. A pty ignores baud rate and
//! parity. Writes are non-blocking: a frame the port takes only in part is finished before the
//! next one starts, so the flight controller never sees a torn frame; a frame that finds the
//! port still busy is not written (the loop tries again at its next tick, and counts the frame
//! dropped only once the next one is due).

use crate::watchdog::Sticks;
use quadpipe_shared::msg::PWM_NEUTRAL_US;
use quadpipe_shared::proto::sbus::{self, SbusFlags, SbusFrame, CHANNELS, FRAME_LEN};
use serialport::{DataBits, FlowControl, Parity, StopBits, TTYPort};
use std::io::{self, Write};
use std::os::fd::AsRawFd;
use std::time::Duration;

pub const SBUS_BAUD: u32 = 100_000;

/// Opens the S.BUS port, 100000 8E2, non-blocking.
pub fn open(path: &str) -> Result<TTYPort, serialport::Error> {
    let port = serialport::new(path, SBUS_BAUD)
        .data_bits(DataBits::Eight)
        .parity(Parity::Even)
        .stop_bits(StopBits::Two)
        .flow_control(FlowControl::None)
        .timeout(Duration::ZERO)
        .open_native()?;
    set_nonblocking(&port)?;
    Ok(port)
}

fn set_nonblocking(port: &TTYPort) -> io::Result<()> {
    let fd = port.as_raw_fd();
    // SAFETY: fcntl on a descriptor the port owns; F_GETFL/F_SETFL take and return ints.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    if flags < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: as above.
    if unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// The S.BUS frame for these sticks: thrust, roll, pitch, yaw on `channels`, every other
/// channel 1500 µs (the pilot's aux switches mean quadpipe's mode and event, not functions of
/// the flight controller, and its own mode channel must stay where it was set up).
pub fn frame(sticks: &Sticks, channels: &[usize; 4], failsafe: bool) -> [u8; FRAME_LEN] {
    let mut us = [PWM_NEUTRAL_US; CHANNELS];
    for (&value, &channel) in sticks.iter().zip(channels) {
        if let Some(slot) = us.get_mut(channel) {
            *slot = value;
        }
    }
    let flags = SbusFlags { failsafe, ..SbusFlags::default() };
    // Raw values from `from_us` are at most 2047, so encoding cannot fail.
    sbus::encode(&SbusFrame::from_us(&us, flags)).unwrap_or([0; FRAME_LEN])
}

/// What became of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Written {
    /// Handed to the port (possibly its tail still queued here).
    Sent,
    /// The port was still busy with the previous frame.
    Dropped,
}

pub struct SbusPort {
    port: TTYPort,
    pending: [u8; FRAME_LEN],
    pending_start: usize,
    pending_end: usize,
}

impl SbusPort {
    pub fn new(port: TTYPort) -> Self {
        SbusPort { port, pending: [0; FRAME_LEN], pending_start: 0, pending_end: 0 }
    }

    /// Writes the rest of a partly written frame; true when nothing is left.
    pub fn flush_pending(&mut self) -> io::Result<bool> {
        while self.pending_start < self.pending_end {
            let rest = self.pending.get(self.pending_start..self.pending_end).unwrap_or(&[]);
            match self.port.write(rest) {
                Ok(0) => return Ok(false),
                Ok(n) => self.pending_start += n,
                Err(e) if busy(&e) => return Ok(false),
                Err(e) => return Err(e),
            }
        }
        Ok(true)
    }

    /// Writes one frame, never blocking.
    pub fn write_frame(&mut self, bytes: &[u8; FRAME_LEN]) -> io::Result<Written> {
        if !self.flush_pending()? {
            return Ok(Written::Dropped);
        }
        let n = match self.port.write(bytes) {
            Ok(n) => n,
            Err(e) if busy(&e) => return Ok(Written::Dropped),
            Err(e) => return Err(e),
        };
        if n == 0 {
            return Ok(Written::Dropped);
        }
        if n < FRAME_LEN {
            self.pending = *bytes;
            self.pending_start = n;
            self.pending_end = FRAME_LEN;
        }
        Ok(Written::Sent)
    }
}

/// The port cannot take bytes right now (its timeout is zero and the fd non-blocking).
fn busy(e: &io::Error) -> bool {
    matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_puts_the_sticks_on_their_channels_and_neutral_elsewhere() {
        let bytes = frame(&[1600, 1450, 1550, 1300], &[2, 0, 1, 3], false);
        let f = sbus::decode(&bytes).unwrap();
        assert_eq!(f.channel_us(2), Some(1600));
        assert_eq!(f.channel_us(0), Some(1450));
        assert_eq!(f.channel_us(1), Some(1550));
        assert_eq!(f.channel_us(3), Some(1300));
        for c in 4..CHANNELS {
            assert_eq!(f.channel_us(c), Some(1500));
        }
        assert!(!f.flags.failsafe);
        assert!(sbus::decode(&frame(&[1500; 4], &[0, 1, 2, 3], true)).unwrap().flags.failsafe);
    }
}
