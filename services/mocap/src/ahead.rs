//! When to loan the next pose sample: `lead` before the next frame is due. iceoryx2's publish
//! path left alone for a frame period (8 ms at 120 Hz) is cold on this kind of VM, and the
//! first loan after the pause takes most of that cost; loaned shortly before the frame, the
//! hop after it is shorter (figures in docs/realtime.md). The frame period is learnt from the
//! stream, so the driver needs no rate setting and follows a server whose rate changes. The loan
//! is timed by the shortest recent gap, not the mean one, so that frames that come early (on a
//! coarser clock, as the simulator's 1 ms ticks send 120 Hz frames 8, 8, 9 ms apart, or with
//! network jitter) find their loan taken too.

/// Shortest and longest frame period believed (1 kHz .. 10 Hz); other gaps (a burst of queued
/// datagrams, a pause) teach nothing.
const MIN_PERIOD_NS: u64 = 1_000_000;
const MAX_PERIOD_NS: u64 = 100_000_000;
/// Gaps in a row that do not fit the learnt period before it is learnt again.
const RELEARN_AFTER: u32 = 8;

#[derive(Debug, Clone, Copy)]
pub struct FrameClock {
    lead_ns: u64,
    period_ns: Option<u64>,
    /// The shortest recent gap that fitted the period: it follows a shorter gap at once and
    /// drifts back towards the period by an eighth of the difference each frame.
    shortest_gap_ns: Option<u64>,
    last_ns: Option<u64>,
    misfits: u32,
}

impl FrameClock {
    /// `lead_ns` 0: never loan ahead.
    pub fn new(lead_ns: u64) -> Self {
        Self { lead_ns, period_ns: None, shortest_gap_ns: None, last_ns: None, misfits: 0 }
    }

    pub fn period_ns(&self) -> Option<u64> {
        self.period_ns
    }

    /// A frame arrived at `stamp_ns`.
    pub fn on_frame(&mut self, stamp_ns: u64) {
        let gap = self.last_ns.map(|last| stamp_ns.saturating_sub(last));
        self.last_ns = Some(stamp_ns.max(self.last_ns.unwrap_or(0)));
        let Some(gap) = gap else { return };
        match self.period_ns {
            // About a period (a lost frame doubles the gap, a late one halves the next): a
            // slow average, so that one late frame hardly moves it.
            Some(p) if gap >= p / 2 && gap <= p + p / 2 => {
                let period = (p - p / 8 + gap / 8).clamp(MIN_PERIOD_NS, MAX_PERIOD_NS);
                let shortest = self.shortest_gap_ns.unwrap_or(period).min(period);
                self.shortest_gap_ns = Some(gap.min(shortest + (period - shortest) / 8));
                self.period_ns = Some(period);
                self.misfits = 0;
            }
            Some(_) => {
                self.misfits += 1;
                if self.misfits >= RELEARN_AFTER {
                    self.period_ns = None;
                    self.shortest_gap_ns = None;
                    self.misfits = 0;
                }
            }
            None if (MIN_PERIOD_NS..=MAX_PERIOD_NS).contains(&gap) => {
                self.period_ns = Some(gap);
                self.shortest_gap_ns = Some(gap);
            }
            None => {}
        }
    }

    /// When to loan for the next frame due, as seen at `now_ns`: `lead` before the first frame
    /// after the last one that is not yet half a period overdue (a lost frame moves it on by a
    /// period), the next one reckoned at the shortest recent gap. `None` while the period is
    /// unknown or with no lead.
    pub fn loan_at(&self, now_ns: u64) -> Option<u64> {
        let (period, last) = (self.period_ns?, self.last_ns?);
        if self.lead_ns == 0 {
            return None;
        }
        let first_gap = self.shortest_gap_ns.unwrap_or(period).min(period);
        let overdue = now_ns.saturating_sub(last.saturating_add(period + period / 2));
        let frames_ahead = 1 + overdue.div_ceil(period);
        let due = last.saturating_add(first_gap).saturating_add((frames_ahead - 1).saturating_mul(period));
        Some(due.saturating_sub(self.lead_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn clock_at_120_hz() -> FrameClock {
        let mut c = FrameClock::new(100_000);
        for i in 0..4 {
            c.on_frame(10 * MS + i * 8_333_333);
        }
        c
    }

    #[test]
    fn the_loan_is_due_lead_before_the_next_frame_and_moves_on_when_a_frame_is_lost() {
        let c = clock_at_120_hz();
        let last = 10 * MS + 3 * 8_333_333;
        assert_eq!(c.period_ns(), Some(8_333_333));
        assert_eq!(c.loan_at(last + MS), Some(last + 8_333_333 - 100_000));
        // Up to half a period late the frame is still awaited; then the next one is.
        assert_eq!(c.loan_at(last + 12 * MS), Some(last + 8_333_333 - 100_000));
        assert_eq!(c.loan_at(last + 13 * MS), Some(last + 2 * 8_333_333 - 100_000));
        assert_eq!(c.loan_at(last + 30 * MS), Some(last + 4 * 8_333_333 - 100_000));
    }

    #[test]
    fn frames_on_a_coarser_clock_are_each_loaned_for_before_they_come() {
        // 120 Hz frames sent on 1 ms ticks: 8, 8, 9 ms apart. Timed by the mean period
        // (8.33 ms), two in three would come before their loan.
        let mut c = FrameClock::new(100_000);
        let arrival = |k: u64| (10 * MS + k * 8_333_333).div_ceil(MS) * MS;
        for k in 0..6 {
            c.on_frame(arrival(k));
        }
        for k in 6..200 {
            let at = c.loan_at(arrival(k - 1) + 1).expect("the period is known");
            assert!(at < arrival(k), "frame {k}: loan at {at}, frame at {}", arrival(k));
            assert!(arrival(k) - at <= 1_200_000, "frame {k}: loaned {} ns early", arrival(k) - at);
            c.on_frame(arrival(k));
        }
    }

    #[test]
    fn nothing_is_loaned_ahead_before_the_period_is_known_or_without_a_lead() {
        let mut c = FrameClock::new(100_000);
        assert_eq!(c.loan_at(5 * MS), None);
        c.on_frame(5 * MS);
        assert_eq!(c.loan_at(6 * MS), None, "one frame tells no period");
        // Datagrams that queued up arrive microseconds apart: no period in that.
        c.on_frame(5 * MS + 20_000);
        assert_eq!(c.period_ns(), None);
        let mut off = clock_at_120_hz();
        off.lead_ns = 0;
        assert_eq!(off.loan_at(40 * MS), None);
    }

    #[test]
    fn a_late_frame_hardly_moves_the_period_and_a_new_rate_is_learnt() {
        let mut c = clock_at_120_hz();
        let last = 10 * MS + 3 * 8_333_333;
        c.on_frame(last + 8_333_333 + 400_000);
        let p = c.period_ns().unwrap();
        assert!((8_333_333..8_333_333 + 60_000).contains(&p), "{p}");
        // The server goes to 360 Hz: gaps of a third of the period do not fit, then are learnt.
        let mut t = last + 2 * 8_333_333;
        for _ in 0..RELEARN_AFTER + 2 {
            t += 2_777_778;
            c.on_frame(t);
        }
        let p = c.period_ns().unwrap();
        assert!((2_700_000..2_850_000).contains(&p), "{p}");
    }

    #[test]
    fn any_stamps_give_an_answer_without_panicking() {
        let mut c = FrameClock::new(u64::MAX);
        for stamp in [u64::MAX, 0, 3 * MS, u64::MAX - 1, 2 * MS, 4 * MS] {
            c.on_frame(stamp);
            let _ = c.loan_at(stamp);
            let _ = c.loan_at(u64::MAX);
            let _ = c.loan_at(0);
        }
    }
}
