//! The bus master: instruction out, status packets back, with a per-reply timeout, bounded
//! retries and resynchronisation after garbage.
//!
//! Every byte that comes back goes through one [`StreamDecoder`], which skips garbage and bad
//! CRCs; a status packet that is not the awaited answer (another ID, the wrong length, a late
//! answer to an earlier exchange, our own instruction echoed by an RS-485 adapter) is counted
//! and dropped. Before each instruction the line is purged of leftovers, and when a wait times
//! out the decoder is flushed ([`StreamDecoder::flush_next`]) so that a corrupt length field
//! cannot swallow the packets behind it.
//!
//! Nothing here allocates after [`ServoBus::new`]: buffers are fixed arrays and errors carry
//! no strings.

use crate::error::{BusError, OnPort, Op};
use crate::port::Port;
use quadpipe_shared::config::ServoConfig;
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::proto::dynamixel::{
    encode_ping, encode_read, encode_sync_read, encode_sync_write, encode_write, max_encoded_len, DecoderStats,
    EncodeError, ErrorNumber, Packet, PingInfo, StatusError, StreamDecoder, CRC_LEN, DEFAULT_CAPACITY, MAX_DEVICE_ID,
    PREFIX_LEN,
};
use quadpipe_shared::proto::xl320::{
    ServoFlags, ServoReading, FLAGS_ADDRESS, FLAGS_LEN, READING_ADDRESS, READING_LEN, REG_GOAL_POSITION,
    REG_TORQUE_ENABLE,
};
use std::ops::RangeInclusive;
use std::time::Duration;

/// The most IDs one sync read or sync write may address.
pub const MAX_SYNC_IDS: usize = 32;
/// Room for the longest instruction: a sync write of 4 bytes to [`MAX_SYNC_IDS`] devices.
const TX_CAPACITY: usize = max_encoded_len(4 + MAX_SYNC_IDS * 5);
/// How long the line may take to accept an instruction before it counts as failed.
const SEND_TIMEOUT: Duration = Duration::from_millis(50);
/// Reads of leftovers before an instruction, so a babbling line cannot hold the master.
const PURGE_READS: usize = 8;
/// Bits per byte on the wire (start, 8 data, stop).
const BITS_PER_BYTE: u64 = 10;
/// Parameters of a PING's status packet: model number and firmware version.
const PING_REPLY_PARAMS: usize = 3;

/// How long to wait and how often to try.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// Wait for one status packet beyond its own time on the wire, counted from the end of
    /// the instruction (or from the previous status packet of a sync read).
    pub reply_timeout_ns: u64,
    /// Tries of an exchange before it fails: 1 + the configured retries.
    pub tries: u32,
    /// The line's bit rate, for the time an instruction takes to leave and a reply to come.
    pub baud: u32,
}

impl Timing {
    pub fn from_config(cfg: &ServoConfig) -> Self {
        Self {
            reply_timeout_ns: (cfg.reply_timeout_ms * 1e6).round().max(1.0) as u64,
            tries: cfg.retries.saturating_add(1),
            baud: cfg.baud.max(1),
        }
    }

    fn transmit_ns(&self, bytes: usize) -> u64 {
        bytes as u64 * BITS_PER_BYTE * 1_000_000_000 / u64::from(self.baud)
    }

    /// How long one status packet answering `op` takes on the wire (without byte stuffing,
    /// which a reading rarely needs); 0 for an instruction without an answer.
    fn reply_transmit_ns(&self, op: Op) -> u64 {
        let params = match op {
            Op::Ping => PING_REPLY_PARAMS,
            Op::Read { length, .. } | Op::SyncRead { length, .. } => usize::from(length),
            Op::Write { .. } => 0,
            Op::SyncWrite { .. } => return 0,
        };
        // The prefix, the instruction and error bytes, the data and the CRC.
        self.transmit_ns(PREFIX_LEN + 2 + params + CRC_LEN)
    }
}

/// How much an exchange may spend: tries, and a time by which the last try must have ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Budget {
    pub tries: u32,
    /// CLOCK_MONOTONIC ns; a try is only started if its timeout ends before this.
    pub deadline_ns: u64,
    /// Whether packets already on the line may be the answer. Normally they are purged before
    /// the instruction goes out; a read straight after a sync read of the same address and
    /// length may instead take a late answer to that sync read, which carries the same data.
    pub late_ok: bool,
}

impl Budget {
    pub const fn tries(tries: u32) -> Self {
        Self { tries, deadline_ns: u64::MAX, late_ok: false }
    }

    pub const fn until(self, deadline_ns: u64) -> Self {
        Self { deadline_ns, ..self }
    }

    pub const fn late_ok(self) -> Self {
        Self { late_ok: true, ..self }
    }
}

/// What a successful status packet said besides its data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Answer {
    /// The hardware-alert bit: the servo reports a hardware error (read address 50).
    pub alert: bool,
}

/// One servo's present state, as `quadpipe servo read` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ServoSnapshot {
    pub reading: ServoReading,
    pub flags: ServoFlags,
}

/// Exchanges and what went wrong in them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusStats {
    /// Instructions sent (every try counts).
    pub sent: u64,
    /// Status packets accepted as answers.
    pub replies: u64,
    /// Waits that ended without the (complete set of) answers.
    pub timeouts: u64,
    /// Tries after the first.
    pub retries: u64,
    /// Answers with a processing error.
    pub refused: u64,
    /// Packets left on the line from earlier exchanges, dropped before sending.
    pub stale: u64,
    /// Packets that arrived during a wait but were not the awaited answer.
    pub unrelated: u64,
}

enum Verdict {
    Unrelated,
    Progress,
    Done,
}

/// A Dynamixel Protocol 2.0 bus master over a [`Port`].
pub struct ServoBus<P> {
    port: P,
    name: String,
    timing: Timing,
    decoder: StreamDecoder,
    tx: [u8; TX_CAPACITY],
    rx: [u8; DEFAULT_CAPACITY],
    stats: BusStats,
    /// When the instructions sent so far have left the line (CLOCK_MONOTONIC ns): the port
    /// takes bytes faster than the baud carries them, so a read after a sync write waits for
    /// both to go out.
    line_free_ns: u64,
}

impl<P: Port> ServoBus<P> {
    /// `name` (the device path) appears in error messages.
    pub fn new(port: P, name: impl Into<String>, timing: Timing) -> Self {
        Self {
            port,
            name: name.into(),
            timing,
            decoder: StreamDecoder::new(),
            tx: [0; TX_CAPACITY],
            rx: [0; DEFAULT_CAPACITY],
            stats: BusStats::default(),
            line_free_ns: 0,
        }
    }

    pub fn port_name(&self) -> &str {
        &self.name
    }

    pub fn timing(&self) -> Timing {
        self.timing
    }

    /// The configured tries, no deadline.
    pub fn default_budget(&self) -> Budget {
        Budget::tries(self.timing.tries)
    }

    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// What the decoder threw away: CRC errors, garbage bytes, truncated packets.
    pub fn decoder_stats(&self) -> DecoderStats {
        self.decoder.stats()
    }

    /// `error` with this bus's port name, for showing.
    pub fn describe<'a>(&'a self, error: &'a BusError) -> OnPort<'a> {
        OnPort { error, port: &self.name }
    }

    pub fn into_port(self) -> P {
        self.port
    }

    /// Reopens the line under its name (see [`Port::reopen`]); what the old one left half
    /// received is dropped.
    pub fn reopen(&mut self) -> std::io::Result<()> {
        self.port.reopen(&self.name, self.timing.baud)?;
        self.decoder = StreamDecoder::new();
        self.line_free_ns = 0;
        Ok(())
    }

    // ------------------------------------------------------------------ single-servo exchanges

    /// PING: the servo's model number and firmware version.
    pub fn ping(&mut self, id: u8) -> Result<PingInfo, BusError> {
        self.ping_within(id, self.default_budget())
    }

    pub fn ping_within(&mut self, id: u8, budget: Budget) -> Result<PingInfo, BusError> {
        let op = Op::Ping;
        let n = encode_ping(id, &mut self.tx).map_err(|source| BusError::Encode { op, source })?;
        self.exchange(id, op, n, budget, |packet| PingInfo::from_params(packet.params)).map(|(info, _)| info)
    }

    /// Every ID in `ids` that answers a PING, in ascending order: `found(id, info)`. Returns how
    /// many answered. Only a failing line stops the scan.
    pub fn scan(&mut self, ids: RangeInclusive<u8>, mut found: impl FnMut(u8, PingInfo)) -> Result<usize, BusError> {
        let mut count = 0;
        for id in ids.filter(|&id| id <= MAX_DEVICE_ID) {
            match self.ping(id) {
                Ok(info) => {
                    found(id, info);
                    count += 1;
                }
                Err(e @ (BusError::Io { .. } | BusError::Encode { .. })) => return Err(e),
                Err(_) => {}
            }
        }
        Ok(count)
    }

    /// READ `out.len()` bytes from `address` of servo `id` into `out`.
    pub fn read(&mut self, id: u8, address: u16, out: &mut [u8], budget: Budget) -> Result<Answer, BusError> {
        let length = u16::try_from(out.len()).unwrap_or(u16::MAX);
        let op = Op::Read { address, length };
        let n = encode_read(id, address, length, &mut self.tx).map_err(|source| BusError::Encode { op, source })?;
        self.exchange(id, op, n, budget, |packet| {
            if packet.params.len() != usize::from(length) {
                return None;
            }
            out.get_mut(..packet.params.len())?.copy_from_slice(packet.params);
            Some(())
        })
        .map(|(_, answer)| answer)
    }

    /// Present position, speed and load (6 bytes at 37).
    pub fn read_reading(&mut self, id: u8, budget: Budget) -> Result<(ServoReading, Answer), BusError> {
        let mut bytes = [0u8; READING_LEN as usize];
        let answer = self.read(id, READING_ADDRESS, &mut bytes, budget)?;
        Ok((ServoReading::from_bytes(&bytes), answer))
    }

    /// Moving and hardware error status (2 bytes at 49).
    pub fn read_flags(&mut self, id: u8, budget: Budget) -> Result<ServoFlags, BusError> {
        let mut bytes = [0u8; FLAGS_LEN as usize];
        self.read(id, FLAGS_ADDRESS, &mut bytes, budget)?;
        Ok(ServoFlags::from_bytes(&bytes))
    }

    /// Reading and flags of one servo, with the configured retries.
    pub fn read_state(&mut self, id: u8) -> Result<ServoSnapshot, BusError> {
        let budget = self.default_budget();
        let (reading, _) = self.read_reading(id, budget)?;
        let flags = self.read_flags(id, budget)?;
        Ok(ServoSnapshot { reading, flags })
    }

    /// WRITE `data` at `address` of servo `id` and wait for its status packet (status return
    /// level 2, the XL-320's default).
    pub fn write(&mut self, id: u8, address: u16, data: &[u8], budget: Budget) -> Result<Answer, BusError> {
        let op = Op::Write { address };
        let n = encode_write(id, address, data, &mut self.tx).map_err(|source| BusError::Encode { op, source })?;
        self.exchange(id, op, n, budget, |packet| packet.params.is_empty().then_some(())).map(|(_, answer)| answer)
    }

    pub fn set_torque(&mut self, id: u8, on: bool) -> Result<Answer, BusError> {
        let budget = self.default_budget();
        self.write(id, REG_TORQUE_ENABLE.address, &[u8::from(on)], budget)
    }

    pub fn set_goal(&mut self, id: u8, goal: u16) -> Result<Answer, BusError> {
        let budget = self.default_budget();
        self.write(id, REG_GOAL_POSITION.address, &goal.to_le_bytes(), budget)
    }

    // ------------------------------------------------------------------ sync exchanges

    /// SYNC_WRITE of `L` bytes at `address` to each `(id, data)`; no status packets come back.
    pub fn sync_write<const L: usize>(&mut self, address: u16, entries: &[(u8, [u8; L])]) -> Result<(), BusError> {
        let op = Op::SyncWrite { address, length: u16::try_from(L).unwrap_or(u16::MAX) };
        let n = encode_sync_write(address, entries, &mut self.tx).map_err(|source| BusError::Encode { op, source })?;
        self.send(op, n, true)
    }

    /// Goal positions for `ids`, in one SYNC_WRITE.
    pub fn sync_write_goals<const N: usize>(&mut self, ids: &[u8; N], goals: &[u16; N]) -> Result<(), BusError> {
        let entries: [(u8, [u8; 2]); N] = std::array::from_fn(|i| (ids[i], goals[i].to_le_bytes()));
        self.sync_write(REG_GOAL_POSITION.address, &entries)
    }

    /// Torque enable for `ids`, in one SYNC_WRITE.
    pub fn sync_write_torque<const N: usize>(&mut self, ids: &[u8; N], on: &[bool; N]) -> Result<(), BusError> {
        let entries: [(u8, [u8; 1]); N] = std::array::from_fn(|i| (ids[i], [u8::from(on[i])]));
        self.sync_write(REG_TORQUE_ENABLE.address, &entries)
    }

    /// SYNC_READ of `length` bytes at `address` from `ids`: `on_reply(slot, result, data)` for
    /// every servo that answers (`slot` indexes `ids`; `data` is empty for a refusal). Waits
    /// until all have answered or one reply timeout (beyond a reply's time on the wire) passes
    /// without a new answer; only started if, with every servo answering, it ends before
    /// `deadline_ns`. Returns the answered slots as a bit mask (bit `slot`). No retries: read
    /// the missing ones singly.
    pub fn sync_read(
        &mut self,
        address: u16,
        length: u16,
        ids: &[u8],
        deadline_ns: u64,
        mut on_reply: impl FnMut(usize, Result<Answer, StatusError>, &[u8]),
    ) -> Result<u32, BusError> {
        let op = Op::SyncRead { address, length };
        if ids.len() > MAX_SYNC_IDS {
            let source = EncodeError::TooLong;
            return Err(BusError::Encode { op, source });
        }
        if ids.is_empty() {
            return Ok(0);
        }
        let n =
            encode_sync_read(address, length, ids, &mut self.tx).map_err(|source| BusError::Encode { op, source })?;
        if self.try_ends_ns(op, n, ids.len()) > deadline_ns {
            let id = ids.first().copied().unwrap_or_default();
            return Err(BusError::OutOfTime { id, op });
        }
        let all = u32::MAX >> (32 - ids.len());
        let mut answered = 0u32;
        self.send(op, n, true)?;
        let complete = self.await_replies(op, |packet| {
            let Some(slot) = ids.iter().position(|&id| id == packet.id) else {
                return Verdict::Unrelated;
            };
            let bit = 1u32 << slot;
            let Some(error) = packet.error else {
                return Verdict::Unrelated;
            };
            if answered & bit != 0 {
                return Verdict::Unrelated;
            }
            if error.number() != 0 {
                on_reply(slot, Err(error), &[]);
            } else if packet.params.len() == usize::from(length) {
                on_reply(slot, Ok(Answer { alert: error.alert() }), packet.params);
            } else {
                return Verdict::Unrelated;
            }
            answered |= bit;
            if answered == all {
                Verdict::Done
            } else {
                Verdict::Progress
            }
        })?;
        self.stats.replies += u64::from(answered.count_ones());
        if !complete {
            self.stats.timeouts += 1;
        }
        Ok(answered)
    }

    // ------------------------------------------------------------------ the exchange itself

    /// Sends the `n`-byte instruction in `tx` to `id` and waits for its status packet, trying
    /// again while the budget lasts. `accept` turns an error-free status packet from `id` into
    /// the result, or `None` when it is not the awaited answer. A refusal with the CRC error
    /// (the instruction arrived corrupted) is tried again like a lost reply; any other refusal
    /// is final.
    fn exchange<T>(
        &mut self,
        id: u8,
        op: Op,
        n: usize,
        budget: Budget,
        mut accept: impl FnMut(&Packet<'_>) -> Option<T>,
    ) -> Result<(T, Answer), BusError> {
        let mut tries = 0;
        let mut crc_refusal = None;
        loop {
            let failed = match crc_refusal {
                Some(error) => BusError::Refused { id, op, error },
                None => BusError::NoReply { id, op, timeout_ns: self.timing.reply_timeout_ns, tries },
            };
            if tries >= budget.tries {
                return Err(failed);
            }
            if self.try_ends_ns(op, n, 1) > budget.deadline_ns {
                return Err(if tries == 0 { BusError::OutOfTime { id, op } } else { failed });
            }
            // A late answer to the previous try is as good as an answer to this one.
            let purge = tries == 0 && !budget.late_ok;
            if tries > 0 {
                self.stats.retries += 1;
            }
            tries += 1;
            self.send(op, n, purge)?;
            let mut outcome: Option<Result<(T, Answer), StatusError>> = None;
            self.await_replies(op, |packet| {
                let Some(error) = packet.error else {
                    return Verdict::Unrelated;
                };
                if packet.id != id {
                    return Verdict::Unrelated;
                }
                if error.number() != 0 {
                    outcome = Some(Err(error));
                    return Verdict::Done;
                }
                match accept(packet) {
                    Some(value) => {
                        outcome = Some(Ok((value, Answer { alert: error.alert() })));
                        Verdict::Done
                    }
                    None => Verdict::Unrelated,
                }
            })?;
            match outcome {
                Some(Ok(value)) => {
                    self.stats.replies += 1;
                    return Ok(value);
                }
                Some(Err(error)) => {
                    self.stats.refused += 1;
                    if error.kind() != Some(ErrorNumber::Crc) {
                        return Err(BusError::Refused { id, op, error });
                    }
                    crc_refusal = Some(error);
                }
                None => {
                    self.stats.timeouts += 1;
                    crc_refusal = None;
                }
            }
        }
    }

    /// When a try of the `n`-byte instruction `op` sent now ends at the latest if `replies`
    /// status packets all come: the instruction, after what is still going out, then the
    /// replies' time on the wire and one reply timeout.
    fn try_ends_ns(&self, op: Op, n: usize, replies: usize) -> u64 {
        let replies_ns = self.timing.reply_transmit_ns(op).saturating_mul(replies as u64);
        monotonic_ns()
            .max(self.line_free_ns)
            .saturating_add(self.timing.transmit_ns(n))
            .saturating_add(replies_ns)
            .saturating_add(self.timing.reply_timeout_ns)
    }

    /// Puts the `n`-byte instruction in `tx` on the line, first dropping leftovers if `purge`.
    fn send(&mut self, op: Op, n: usize, purge: bool) -> Result<(), BusError> {
        if purge {
            self.purge().map_err(|source| BusError::Io { op, source })?;
        }
        let bytes = self.tx.get(..n).unwrap_or_default();
        let start_ns = monotonic_ns().max(self.line_free_ns);
        self.port.send(bytes, SEND_TIMEOUT).map_err(|source| BusError::Io { op, source })?;
        self.line_free_ns = start_ns.saturating_add(self.timing.transmit_ns(n));
        self.stats.sent += 1;
        Ok(())
    }

    fn purge(&mut self) -> std::io::Result<()> {
        for _ in 0..PURGE_READS {
            if self.fill(Duration::ZERO)? == 0 {
                break;
            }
            while self.decoder.next_packet().is_some() {
                self.stats.stale += 1;
            }
        }
        while self.decoder.flush_next().is_some() {
            self.stats.stale += 1;
        }
        Ok(())
    }

    /// Reads what arrives within `timeout` into the decoder (never more than it can take).
    fn fill(&mut self, timeout: Duration) -> std::io::Result<usize> {
        let free = DEFAULT_CAPACITY.saturating_sub(self.decoder.buffered());
        let buf = self.rx.get_mut(..free).unwrap_or_default();
        let n = self.port.receive(buf, timeout)?;
        let taken = self.decoder.feed(self.rx.get(..n).unwrap_or_default());
        debug_assert_eq!(taken, n, "a drained decoder takes what fits");
        Ok(n)
    }

    /// Feeds status packets to `judge` until it says `Done` (true) or a reply timeout beyond
    /// the next reply's time on the wire passes without `Progress` (false). The first wait
    /// starts once the instruction just sent has left the line.
    fn await_replies(&mut self, op: Op, mut judge: impl FnMut(&Packet<'_>) -> Verdict) -> Result<bool, BusError> {
        let next_reply_ns = self.timing.reply_transmit_ns(op).saturating_add(self.timing.reply_timeout_ns);
        let mut deadline = monotonic_ns().max(self.line_free_ns).saturating_add(next_reply_ns);
        loop {
            while let Some(packet) = self.decoder.next_packet() {
                match judge(&packet) {
                    Verdict::Unrelated => self.stats.unrelated += 1,
                    Verdict::Progress => deadline = monotonic_ns().saturating_add(next_reply_ns),
                    Verdict::Done => return Ok(true),
                }
            }
            let now = monotonic_ns();
            if now >= deadline {
                // The line is idle: a packet still incomplete never will be; the complete
                // ones a corrupt length field was hiding are judged now.
                while let Some(packet) = self.decoder.flush_next() {
                    match judge(&packet) {
                        Verdict::Unrelated => self.stats.unrelated += 1,
                        Verdict::Progress => {}
                        Verdict::Done => return Ok(true),
                    }
                }
                return Ok(false);
            }
            self.fill(Duration::from_nanos(deadline - now)).map_err(|source| BusError::Io { op, source })?;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::port::IoPort;
    use quadpipe_shared::proto::dynamixel::encode_status;
    use std::collections::VecDeque;
    use std::io::{Read, Write};

    /// Answers the n-th instruction written with the n-th scripted byte string.
    #[derive(Default)]
    struct Scripted {
        answers: VecDeque<Vec<u8>>,
        inbox: VecDeque<u8>,
        written: usize,
    }

    impl Write for Scripted {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.written += 1;
            if let Some(answer) = self.answers.pop_front() {
                self.inbox.extend(answer);
            }
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Read for Scripted {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.inbox.len());
            for (slot, byte) in buf.iter_mut().zip(self.inbox.drain(..n)) {
                *slot = byte;
            }
            Ok(n)
        }
    }

    fn status(id: u8, params: &[u8]) -> Vec<u8> {
        let mut out = [0u8; 64];
        let n = encode_status(id, StatusError::NONE, params, &mut out).unwrap();
        out[..n].to_vec()
    }

    fn refusal(id: u8, number: ErrorNumber) -> Vec<u8> {
        let mut out = [0u8; 64];
        let n = encode_status(id, StatusError::new(false, Some(number)), &[], &mut out).unwrap();
        out[..n].to_vec()
    }

    fn bus(answers: Vec<Vec<u8>>) -> ServoBus<IoPort<Scripted>> {
        let port = IoPort(Scripted { answers: answers.into(), ..Scripted::default() });
        let timing = Timing { reply_timeout_ns: 2_000_000, tries: 2, baud: 1_000_000 };
        ServoBus::new(port, "scripted", timing)
    }

    const READING: [u8; 6] = [0x00, 0x02, 0x05, 0x00, 0x07, 0x04];

    #[test]
    fn a_reply_behind_a_fake_header_is_still_found() {
        // A header whose length field claims 64 bytes swallows the real reply until the line
        // goes idle; the flush at the timeout then finds it.
        let mut answer = vec![0x13, 0x37, 0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x40, 0x00];
        answer.extend(status(1, &READING));
        let mut bus = bus(vec![answer]);
        let (reading, _) = bus.read_reading(1, bus.default_budget()).expect("found after the flush");
        assert_eq!((reading.position, reading.speed, reading.load), (512, 5, -7));
        assert_eq!(bus.stats().retries, 0);
        assert!(bus.decoder_stats().garbage_bytes >= 2);
    }

    #[test]
    fn another_servos_packet_is_not_the_answer() {
        let mut answer = status(2, &[9, 9, 9, 9, 9, 9]);
        answer.extend(status(1, &[1, 2]));
        answer.extend(status(1, &READING));
        let mut bus = bus(vec![answer]);
        let (reading, _) = bus.read_reading(1, bus.default_budget()).expect("the right answer");
        assert_eq!(reading.position, 512);
        assert_eq!(bus.stats().unrelated, 2);
    }

    #[test]
    fn a_retry_gets_the_answer_the_first_try_missed() {
        let mut bus = bus(vec![vec![], status(1, &READING)]);
        let (reading, _) = bus.read_reading(1, bus.default_budget()).expect("answered on the retry");
        assert_eq!(reading.position, 512);
        assert_eq!(bus.stats().retries, 1);
        assert_eq!(bus.stats().timeouts, 1);
    }

    #[test]
    fn leftovers_are_purged_unless_a_late_answer_is_welcome() {
        let mut bus = bus(vec![]);
        bus.port.0.inbox.extend(status(2, &READING));
        let error = bus.read_reading(2, Budget::tries(1)).expect_err("a leftover is no answer");
        assert!(error.is_silence(), "{error:?}");
        assert_eq!(bus.stats().stale, 1);
        // As after a sync read that gave up on servo 2 just before its answer came.
        bus.port.0.inbox.extend(status(2, &READING));
        let (reading, _) = bus.read_reading(2, Budget::tries(1).late_ok()).expect("the late answer");
        assert_eq!(reading.position, 512);
    }

    #[test]
    fn a_crc_error_refusal_is_tried_again_like_a_lost_reply() {
        let mut retried = bus(vec![refusal(1, ErrorNumber::Crc), status(1, &READING)]);
        let (reading, _) = retried.read_reading(1, retried.default_budget()).expect("answered on the retry");
        assert_eq!(reading.position, 512);
        assert_eq!((retried.stats().refused, retried.stats().retries), (1, 1));

        let mut garbled = bus(vec![refusal(1, ErrorNumber::Crc), refusal(1, ErrorNumber::Crc)]);
        let error = garbled.read_reading(1, garbled.default_budget()).expect_err("refused on every try");
        let crc = |e: &BusError| matches!(e, BusError::Refused { id: 1, error, .. } if error.kind() == Some(ErrorNumber::Crc));
        assert!(crc(&error), "{error:?}");
        assert_eq!(garbled.into_port().0.written, 2);

        let mut refused = bus(vec![refusal(1, ErrorNumber::Access)]);
        let error = refused.read_reading(1, refused.default_budget()).expect_err("an access error is final");
        assert!(matches!(error, BusError::Refused { id: 1, .. }), "{error:?}");
        assert_eq!(refused.into_port().0.written, 1);
    }

    #[test]
    fn silence_uses_every_try_then_fails() {
        let mut bus = bus(vec![]);
        let error = bus.ping(7).expect_err("nobody answers");
        assert!(matches!(error, BusError::NoReply { id: 7, tries: 2, .. }), "{error:?}");
        assert_eq!(bus.into_port().0.written, 2);
    }

    #[test]
    fn no_try_starts_past_the_deadline() {
        let mut bus = bus(vec![]);
        let budget = Budget::tries(3).until(monotonic_ns());
        let error = bus.ping(7).and(bus.ping_within(7, budget)).expect_err("no time");
        assert!(matches!(error, BusError::NoReply { .. }), "the first ping fails first: {error:?}");
        let error = bus.ping_within(7, budget).expect_err("no time");
        assert!(matches!(error, BusError::OutOfTime { id: 7, .. }), "{error:?}");
    }
}
