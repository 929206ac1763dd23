//! An in-memory servo bus with the timing of a real line: every instruction takes its time on
//! the wire, each servo answers after its return delay, and the bytes of an answer come at the
//! baud's pace. What each servo answers is set by the test while the bus master holds the line.

use quadpipe_servo::port::Port;
use quadpipe_servo::{ServoBus, Timing};
use quadpipe_shared::msg::SERVO_COUNT;
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns};
use quadpipe_shared::proto::dynamixel::{
    decode, encode_status, PingInfo, Request, StatusError, DEFAULT_CAPACITY, HEADER,
};
use quadpipe_shared::proto::xl320::{FLAGS_ADDRESS, FLAGS_LEN, MODEL_NUMBER, READING_ADDRESS, READING_LEN};
use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Present position 512, speed 5, load -7.
pub const READING: [u8; READING_LEN as usize] = [0x00, 0x02, 0x05, 0x00, 0x07, 0x04];
/// The XL-320's default return delay (250 × 2 µs).
pub const RETURN_DELAY_NS: u64 = 500_000;

/// How one servo answers whatever it is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    Answer,
    Silent,
    Refuse(StatusError),
}

pub struct FakeLine {
    ids: [u8; SERVO_COUNT],
    byte_ns: u64,
    replies: Arc<Mutex<[Reply; SERVO_COUNT]>>,
    /// Bytes on their way to the master, with the time each has fully arrived.
    inbox: VecDeque<(u64, u8)>,
    /// When the line is next free to carry a byte.
    line_free_ns: u64,
}

impl FakeLine {
    /// The line and the handle that sets what each servo answers (all answer at first).
    pub fn new(ids: [u8; SERVO_COUNT], baud: u32) -> (Self, Arc<Mutex<[Reply; SERVO_COUNT]>>) {
        let replies = Arc::new(Mutex::new([Reply::Answer; SERVO_COUNT]));
        let line = Self {
            ids,
            byte_ns: 10 * 1_000_000_000 / u64::from(baud),
            replies: Arc::clone(&replies),
            inbox: VecDeque::new(),
            line_free_ns: 0,
        };
        (line, replies)
    }

    fn reply_of(&self, id: u8) -> Option<Reply> {
        let slot = self.ids.iter().position(|&x| x == id)?;
        let replies = self.replies.lock().unwrap_or_else(|e| e.into_inner());
        Some(replies[slot])
    }

    /// Puts `id`'s status packet on the line after its return delay; false if it stays silent.
    fn answer(&mut self, id: u8, address: u16, length: u16) -> bool {
        let params: Vec<u8> = match (address, length) {
            (READING_ADDRESS, READING_LEN) => READING.to_vec(),
            (FLAGS_ADDRESS, FLAGS_LEN) => vec![0, 0],
            _ => vec![0; usize::from(length)],
        };
        self.status(id, &params)
    }

    fn status(&mut self, id: u8, params: &[u8]) -> bool {
        let (error, params) = match self.reply_of(id) {
            None | Some(Reply::Silent) => return false,
            Some(Reply::Answer) => (StatusError::NONE, params),
            Some(Reply::Refuse(error)) => (error, &[][..]),
        };
        let mut packet = [0u8; DEFAULT_CAPACITY];
        let n = encode_status(id, error, params, &mut packet).expect("a status packet fits");
        let mut at = self.line_free_ns + RETURN_DELAY_NS;
        for &byte in &packet[..n] {
            at += self.byte_ns;
            self.inbox.push_back((at, byte));
        }
        self.line_free_ns = at;
        true
    }
}

impl Port for FakeLine {
    fn send(&mut self, bytes: &[u8], _timeout: Duration) -> io::Result<()> {
        let start = monotonic_ns().max(self.line_free_ns);
        self.line_free_ns = start + bytes.len() as u64 * self.byte_ns;
        let mut scratch = [0u8; DEFAULT_CAPACITY];
        let Some(at) = bytes.windows(HEADER.len()).position(|w| w == HEADER) else {
            return Ok(());
        };
        let Ok((packet, _)) = decode(&bytes[at..], &mut scratch) else {
            return Ok(());
        };
        let id = packet.id;
        match packet.request() {
            Ok(Request::Ping) => {
                let info = PingInfo { model_number: MODEL_NUMBER, firmware: 1 };
                self.status(id, &info.to_params());
            }
            Ok(Request::Read { address, length }) => {
                self.answer(id, address, length);
            }
            Ok(Request::Write { .. }) => {
                self.status(id, &[]);
            }
            Ok(Request::SyncRead(sync)) => {
                // Each servo answers after the one listed before it: a silent one stops the chain.
                for &id in sync.ids {
                    if !self.answer(id, sync.address, sync.length) {
                        break;
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn receive(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        let until = monotonic_ns().saturating_add(timeout.as_nanos() as u64);
        // The line's own wait: until the next byte has arrived, or the timeout.
        let first_due = self.inbox.front().map_or(until, |&(at, _)| at.min(until));
        sleep_until_ns(first_due);
        let now = monotonic_ns();
        let mut n = 0;
        while let (Some(&(at, byte)), Some(slot)) = (self.inbox.front(), buf.get_mut(n)) {
            if at > now {
                break;
            }
            *slot = byte;
            n += 1;
            self.inbox.pop_front();
        }
        Ok(n)
    }

    fn reopen(&mut self, _path: &str, _baud: u32) -> io::Result<()> {
        Err(io::Error::new(io::ErrorKind::Unsupported, "an in-memory line cannot be reopened"))
    }
}

/// A bus master on a [`FakeLine`] of `ids` at `timing.baud`.
pub fn fake_bus(ids: [u8; SERVO_COUNT], timing: Timing) -> (ServoBus<FakeLine>, Arc<Mutex<[Reply; SERVO_COUNT]>>) {
    let (line, replies) = FakeLine::new(ids, timing.baud);
    (ServoBus::new(line, "fake", timing), replies)
}
