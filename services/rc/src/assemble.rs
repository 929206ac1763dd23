//! From the receiver's byte stream to complete sets of channels: frame alignment by the idle
//! gap, decoding, accumulation across the frames of a pair, and the lost-frame rule. Pure (time
//! is an argument) and allocation-free.
//!
//! - Alignment: Spektrum frames carry no sync byte. The bytes of one frame arrive together;
//!   a read that comes at least [`MIN_INTER_FRAME_GAP_NS`] after the previous read with data
//!   starts a new frame. Before the first such gap every byte is discarded.
//! - A *cycle* is complete when every channel the configuration uses (thrust, roll, pitch,
//!   yaw, mode, event) has arrived since the last cycle: once per frame pair with eight
//!   channels in two frames, at the frame that completes the configured set, so the sticks
//!   are never a frame late. The other channels carry their newest value (an aux channel of
//!   the second frame is the previous pair's), or 1500 µs until one arrives.
//! - A late read: when one read completes several cycles (the reader was held up and the
//!   bytes of several frame periods waited for it), only the newest is emitted. They all
//!   arrived by the time the read returned, which is the only time known for any of them, so
//!   the older ones could go out only as stale sticks stamped as new (counted as superseded).
//! - Silence: a line quiet for longer than two of the slowest frame periods (DSM2's 22 ms)
//!   lost frames, whether or not the receiver got to count them; a cycle begun before it is
//!   abandoned, so that channels from before the silence never go out as part of one after it.
//! - Lost frames: the header holds the receiver's fade (lost-frame) counter (byte 0 of an
//!   internal remote, both bytes of an external one). When it changes, the receiver reports
//!   lost frames, and the cycle that frame belongs to is not emitted; a receiver that lost the
//!   link sends nothing. Either way the flight core sees RC go stale.
//! - The header is not checked against the system byte (external remotes put a fade count
//!   there); the servo words are decoded at the configured resolution, and a frame that does
//!   not decode drops alignment until the next gap.

use quadpipe_shared::msg::{PWM_NEUTRAL_US, RC_CHANNELS};
use quadpipe_shared::proto::spektrum::{
    RcChannels, Resolution, SpektrumFrame, SpektrumSync, MAX_CHANNELS, MIN_INTER_FRAME_GAP_NS,
};

/// Counts since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct AssemblyStats {
    pub bytes: u64,
    /// Frames that decoded.
    pub frames: u64,
    /// Frames that did not decode, or were cut short by a gap.
    pub rejected_frames: u64,
    /// Complete cycles emitted.
    pub cycles: u64,
    /// Complete cycles not emitted because a newer one completed in the same read.
    pub superseded_cycles: u64,
    /// Complete cycles withheld because the receiver reported lost frames.
    pub lost_cycles: u64,
}

/// The longest a line carrying frames stays quiet: two of DSM2's 22 ms frame periods.
const MAX_QUIET_NS: u64 = 2 * 22_000_000;

pub struct Assembler {
    sync: SpektrumSync,
    channels: RcChannels,
    required: u16,
    fresh: u16,
    last_header: Option<[u8; 2]>,
    cycle_lost: bool,
    last_data_ns: Option<u64>,
    stats: AssemblyStats,
}

impl Assembler {
    /// `required`: channel ids that make a cycle complete (ids a frame cannot carry, 12 and
    /// up, are ignored).
    pub fn new(resolution: Resolution, required: &[usize]) -> Self {
        let required = required.iter().filter(|&&c| c < MAX_CHANNELS).fold(0u16, |mask, &c| mask | 1 << c);
        Assembler {
            sync: SpektrumSync::new(resolution, None),
            channels: RcChannels::new(),
            required,
            fresh: 0,
            last_header: None,
            cycle_lost: false,
            last_data_ns: None,
            stats: AssemblyStats::default(),
        }
    }

    /// The line is known to have been quiet since `now_ns` (the port was just opened and its
    /// input flushed): the first bytes after a gap from here start a frame, and a cycle begun
    /// before is abandoned, so that its channels are never sent as part of the next one.
    pub fn quiet_since(&mut self, now_ns: u64) {
        self.last_data_ns = Some(now_ns);
        self.fresh = 0;
        self.cycle_lost = false;
    }

    /// Takes the bytes of one read, which returned at `now_ns`; returns the channel values (µs,
    /// index = Spektrum channel id) of the newest cycle they complete.
    pub fn push_read(&mut self, now_ns: u64, bytes: &[u8]) -> Option<[u16; RC_CHANNELS]> {
        if bytes.is_empty() {
            return None;
        }
        let quiet_ns = self.last_data_ns.map(|last| now_ns.saturating_sub(last));
        let after_gap = quiet_ns.is_some_and(|q| q >= MIN_INTER_FRAME_GAP_NS);
        let after_silence = quiet_ns.is_some_and(|q| q > MAX_QUIET_NS);
        self.last_data_ns = Some(now_ns);
        if after_gap {
            self.sync.gap();
        }
        if after_silence {
            self.fresh = 0;
        }
        self.stats.bytes += bytes.len() as u64;
        let mut newest = None;
        for &byte in bytes {
            if let Some(frame) = self.sync.push(byte) {
                if let Some(channels) = self.take_frame(&frame) {
                    if newest.replace(channels).is_some() {
                        self.stats.superseded_cycles += 1;
                    }
                }
            }
        }
        self.stats.cycles += u64::from(newest.is_some());
        self.stats.frames = self.sync.frames();
        self.stats.rejected_frames = self.sync.rejected();
        newest
    }

    fn take_frame(&mut self, frame: &SpektrumFrame) -> Option<[u16; RC_CHANNELS]> {
        if self.last_header.is_some_and(|h| h != frame.header) {
            self.cycle_lost = true;
        }
        self.last_header = Some(frame.header);
        self.channels.apply(frame);
        for update in frame.updates() {
            self.fresh |= 1 << update.channel;
        }
        if self.fresh & self.required != self.required {
            return None;
        }
        self.fresh = 0;
        if std::mem::take(&mut self.cycle_lost) {
            self.stats.lost_cycles += 1;
            return None;
        }
        let mut out = [PWM_NEUTRAL_US; RC_CHANNELS];
        for (i, slot) in out.iter_mut().enumerate() {
            if let Some(us) = self.channels.get(i) {
                *slot = us;
            }
        }
        Some(out)
    }

    pub fn stats(&self) -> AssemblyStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadpipe_shared::proto::spektrum::{encode_frames, System, FRAME_LEN};

    const MS: u64 = 1_000_000;
    const REQUIRED: [usize; 6] = [0, 1, 2, 3, 4, 5];

    fn pair(system: System, fades: u8, us: &[u16; 8]) -> [u8; 2 * FRAME_LEN] {
        let mut frames = [[0u8; FRAME_LEN]; 2];
        assert_eq!(encode_frames(system, fades, us, &mut frames).unwrap(), 2);
        let mut out = [0u8; 2 * FRAME_LEN];
        out[..FRAME_LEN].copy_from_slice(&frames[0]);
        out[FRAME_LEN..].copy_from_slice(&frames[1]);
        out
    }

    fn collect(a: &mut Assembler, now_ns: u64, bytes: &[u8]) -> Vec<[u16; 8]> {
        a.push_read(now_ns, bytes).into_iter().collect()
    }

    const US: [u16; 8] = [1100, 1600, 1400, 1550, 2000, 1625, 1234, 1800];

    /// Within the 1 µs the positions quantise to.
    fn assert_near(got: &[u16], want: &[u16]) {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!(g.abs_diff(*w) <= 1, "{got:?} != {want:?}");
        }
    }

    #[test]
    fn a_cycle_waits_for_a_configured_channel_in_the_second_frame() {
        let mut a = Assembler::new(Resolution::Bits11, &[0, 1, 2, 3, 7, 5]);
        a.quiet_since(0);
        let bytes = pair(System::Dsmx11ms2048, 0, &US);
        assert!(collect(&mut a, 11 * MS, &bytes[..FRAME_LEN]).is_empty());
        let got = collect(&mut a, 11 * MS + 100_000, &bytes[FRAME_LEN..]);
        assert_eq!(got.len(), 1);
        assert_near(&got[0], &US);
    }

    #[test]
    fn a_late_read_of_two_cycles_emits_only_the_newest() {
        let mut a = Assembler::new(Resolution::Bits11, &REQUIRED);
        a.quiet_since(0);
        let newer = [1700, 1300, 1600, 1450, 1000, 1375, 1234, 1800];
        let mut bytes = pair(System::Dsmx11ms2048, 0, &US).to_vec();
        bytes.extend_from_slice(&pair(System::Dsmx11ms2048, 0, &newer));
        let got = collect(&mut a, 22 * MS, &bytes);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_near(&got[0][..7], &newer[..7]);
        assert_eq!((a.stats().cycles, a.stats().superseded_cycles), (1, 1), "{:?}", a.stats());
    }

    #[test]
    fn a_cycle_begun_before_an_outage_is_not_finished_after_it() {
        let mut a = Assembler::new(Resolution::Bits11, &[0, 1, 2, 3, 7, 5]);
        a.quiet_since(0);
        let before = pair(System::Dsmx11ms2048, 0, &US);
        assert!(collect(&mut a, 11 * MS, &before[..FRAME_LEN]).is_empty());
        // The line went down and was reopened a second later.
        let reopened_ns = 11 * MS + 1_000_000_000;
        a.quiet_since(reopened_ns);
        let newer = [1700, 1300, 1600, 1450, 1000, 1375, 1234, 1900];
        let after = pair(System::Dsmx11ms2048, 0, &newer);
        let got = collect(&mut a, reopened_ns + 11 * MS, &after[FRAME_LEN..]);
        assert!(got.is_empty(), "a cycle of channels from before the outage: {got:?}");
        // Every configured channel since the outage: a cycle of the new values only.
        let got = collect(&mut a, reopened_ns + 22 * MS, &after[..FRAME_LEN]);
        assert_eq!(got.len(), 1);
        assert_near(&got[0], &newer);
    }

    #[test]
    fn a_cycle_begun_before_the_line_fell_silent_is_not_finished_after_it() {
        let mut a = Assembler::new(Resolution::Bits11, &[0, 1, 2, 3, 7, 5]);
        a.quiet_since(0);
        let before = pair(System::Dsmx11ms2048, 0, &US);
        assert!(collect(&mut a, 11 * MS, &before[..FRAME_LEN]).is_empty());
        // Nothing for 100 ms on a line that stayed open, the fade counter unchanged.
        let newer = [1700, 1300, 1600, 1450, 1000, 1375, 1234, 1900];
        let after = pair(System::Dsmx11ms2048, 0, &newer);
        let got = collect(&mut a, 111 * MS, &after[FRAME_LEN..]);
        assert!(got.is_empty(), "a cycle of channels from before the silence: {got:?}");
        let got = collect(&mut a, 122 * MS, &after[..FRAME_LEN]);
        assert_eq!(got.len(), 1);
        assert_near(&got[0], &newer);
        // DSM2's 22 ms between the frames of a pair is no silence.
        let slow = pair(System::Dsm2_22ms1024, 0, &US);
        let mut a = Assembler::new(Resolution::Bits10, &[0, 1, 2, 3, 7, 5]);
        a.quiet_since(0);
        assert!(collect(&mut a, 22 * MS, &slow[..FRAME_LEN]).is_empty());
        assert_eq!(collect(&mut a, 44 * MS, &slow[FRAME_LEN..]).len(), 1);
    }

    #[test]
    fn one_cycle_per_frame_pair_after_the_first_gap() {
        let mut a = Assembler::new(Resolution::Bits11, &REQUIRED);
        let bytes = pair(System::Dsmx11ms2048, 0, &US);
        // No gap seen yet: the first pair is discarded.
        assert!(collect(&mut a, 0, &bytes).is_empty());
        let got = collect(&mut a, 11 * MS, &bytes);
        assert_eq!(got.len(), 1);
        assert_near(&got[0][..7], &US[..7]);
        assert_eq!(got[0][7], 1500, "channel 7 (second frame) not seen yet");
        let got = collect(&mut a, 22 * MS, &bytes);
        assert_eq!(got.len(), 1);
        assert_near(&got[0], &US);
        assert_eq!(a.stats().cycles, 2);
    }

    #[test]
    fn quiet_since_lets_the_first_frame_after_opening_count() {
        let mut a = Assembler::new(Resolution::Bits10, &REQUIRED);
        a.quiet_since(0);
        let got = collect(&mut a, 30 * MS, &pair(System::Dsm2_22ms1024, 0, &US));
        assert_eq!(got.len(), 1);
        assert_near(&got[0][..7], &US[..7]);
    }

    #[test]
    fn a_frame_split_across_reads_inside_the_gap_is_one_frame() {
        let mut a = Assembler::new(Resolution::Bits11, &REQUIRED);
        a.quiet_since(0);
        let bytes = pair(System::Dsmx11ms2048, 0, &US);
        assert!(collect(&mut a, 11 * MS, &bytes[..5]).is_empty());
        assert!(collect(&mut a, 11 * MS + 300_000, &bytes[5..15]).is_empty());
        assert_eq!(collect(&mut a, 11 * MS + 600_000, &bytes[15..]).len(), 1);
    }

    #[test]
    fn joining_mid_frame_resynchronises_at_the_next_gap() {
        let mut a = Assembler::new(Resolution::Bits11, &REQUIRED);
        a.quiet_since(0);
        let bytes = pair(System::Dsmx11ms2048, 0, &US);
        // The tail of a pair, right after opening (no gap before it): discarded.
        assert!(collect(&mut a, MS, &bytes[7..]).is_empty());
        assert_eq!(collect(&mut a, 12 * MS, &bytes).len(), 1);
    }

    #[test]
    fn a_receiver_reporting_lost_frames_gets_no_cycle() {
        let mut a = Assembler::new(Resolution::Bits11, &REQUIRED);
        a.quiet_since(0);
        let mut t = 0;
        let mut send = |a: &mut Assembler, fades| {
            t += 11 * MS;
            collect(a, t, &pair(System::Dsmx11ms2048, fades, &US)).len()
        };
        assert_eq!(send(&mut a, 0), 1);
        assert_eq!(send(&mut a, 1), 0, "fade counter advanced");
        assert_eq!(send(&mut a, 2), 0);
        assert_eq!(send(&mut a, 2), 1, "no new losses");
        assert_eq!(a.stats().lost_cycles, 2);
    }

    #[test]
    fn garbage_never_panics_and_resynchronises() {
        let mut a = Assembler::new(Resolution::Bits11, &REQUIRED);
        let mut x: u32 = 12345;
        let mut t = 0;
        for _ in 0..500 {
            let mut junk = [0u8; 23];
            for b in junk.iter_mut() {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                *b = (x >> 16) as u8;
            }
            t += 3 * MS;
            a.push_read(t, &junk);
        }
        t += 20 * MS;
        assert!(collect(&mut a, t, &pair(System::Dsmx11ms2048, 0, &US)).len() <= 1);
        t += 20 * MS;
        assert_eq!(collect(&mut a, t, &pair(System::Dsmx11ms2048, 0, &US)).len(), 1);
    }
}
