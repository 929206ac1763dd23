//! Which frames of data to take, by their NatNet frame number: a datagram the network
//! duplicated or delivered late is not a new pose, and publishing it as one (with a new seq
//! and a fresh stamp) would hide a stuck server from the frozen check and put an older pose
//! after a newer one.

/// A frame number this far (or further) behind the last one taken is a server that restarted
/// (Motive restarted, a new take, the simulator started again, the i32 counter wrapped), not a
/// late datagram: 3 s at 120 Hz, 1 s at 360 Hz, where a datagram late on the network is late by
/// a few frames at most. A server that restarts before it got this far is recognised instead by
/// [`RESTART_RUN`] frames in a row that are behind the last one taken but count up among
/// themselves, which a repeated datagram does not do, nor a reordered one: a late datagram is
/// one of the frames the last jumps skipped (see `skipped`), and is never counted in the run. So
/// the driver never locks itself out for longer than that run.
pub const RESTART_BACKWARDS: i64 = 360;
pub const RESTART_RUN: u32 = 3;

/// What to do with a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Newer than the last one taken; `missed` frame numbers in between never arrived.
    Next { missed: u64 },
    /// The server restarted: taken, and frame numbers are counted from this one.
    Restart { from: i64 },
    /// The same frame number as the last one taken: dropped.
    Duplicate,
    /// Older than the last one taken: dropped.
    OutOfOrder,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct FrameOrder {
    last: Option<i64>,
    /// The frames dropped in a row since the last one taken: the newest of them and how many
    /// counted up in a row.
    behind: Option<(i64, u32)>,
    /// Which of the 64 frame numbers below `last` were skipped and have not arrived since: bit
    /// `i` is frame `last - 1 - i`.
    skipped: u64,
}

impl FrameOrder {
    pub fn new() -> Self {
        Self::default()
    }

    /// The last frame number taken.
    pub fn last(&self) -> Option<i64> {
        self.last
    }

    /// Judges the next frame to arrive, and takes it unless it is dropped.
    pub fn take(&mut self, number: i32) -> Verdict {
        let number = i64::from(number);
        let Some(last) = self.last else {
            self.last = Some(number);
            return Verdict::Next { missed: 0 };
        };
        if number > last {
            let step = number - last;
            self.skipped = shifted_in(self.skipped, step);
            self.last = Some(number);
            self.behind = None;
            return Verdict::Next { missed: u64::try_from(step - 1).unwrap_or(0) };
        }
        if let Some(bit) = u32::try_from(last - number - 1).ok().filter(|&b| b < u64::BITS) {
            if self.skipped & (1 << bit) != 0 {
                self.skipped &= !(1 << bit);
                return Verdict::OutOfOrder;
            }
        }
        let run = match self.behind {
            Some((newest, run)) if number > newest => run + 1,
            _ => 1,
        };
        if last - number >= RESTART_BACKWARDS || run >= RESTART_RUN {
            self.last = Some(number);
            self.behind = None;
            self.skipped = 0;
            return Verdict::Restart { from: last };
        }
        self.behind = Some((number, run));
        if number == last {
            Verdict::Duplicate
        } else {
            Verdict::OutOfOrder
        }
    }
}

/// The skipped-frames mask after the last frame moves up by `step` (≥ 1): the old bits move
/// `step` further down, the frame that was last is not skipped, those between it and the new last
/// are.
fn shifted_in(skipped: u64, step: i64) -> u64 {
    let Ok(step) = u32::try_from(step) else { return u64::MAX };
    let moved = skipped.checked_shl(step).unwrap_or(0);
    let between = step - 1;
    let newly_skipped = if between >= u64::BITS { u64::MAX } else { (1u64 << between) - 1 };
    moved | newly_skipped
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_counting_up_are_taken_and_gaps_counted() {
        let mut order = FrameOrder::new();
        assert_eq!(order.take(7), Verdict::Next { missed: 0 });
        assert_eq!(order.take(8), Verdict::Next { missed: 0 });
        assert_eq!(order.take(11), Verdict::Next { missed: 2 });
        assert_eq!(order.last(), Some(11));
    }

    #[test]
    fn a_repeated_or_late_frame_is_dropped_and_changes_nothing() {
        let mut order = FrameOrder::new();
        for n in 100..110 {
            order.take(n);
        }
        assert_eq!(order.take(109), Verdict::Duplicate);
        assert_eq!(order.take(107), Verdict::OutOfOrder);
        assert_eq!(order.take(110), Verdict::Next { missed: 0 });
        // A stuck server repeating its last frame is dropped for as long as it repeats it.
        for _ in 0..1_000 {
            assert_eq!(order.take(110), Verdict::Duplicate);
        }
        // The same late frame again and again does not count up: never a restart.
        for _ in 0..1_000 {
            assert_eq!(order.take(105), Verdict::OutOfOrder);
        }
        assert_eq!(order.last(), Some(110));
    }

    #[test]
    fn a_server_restart_is_taken_far_back_at_once_and_near_back_after_a_short_run() {
        let mut order = FrameOrder::new();
        order.take(5_000);
        assert_eq!(order.take(1), Verdict::Restart { from: 5_000 });
        assert_eq!(order.take(2), Verdict::Next { missed: 0 });

        // Restarted 50 frames after it started: frames 1 and 2 are dropped, 3 is taken.
        let mut order = FrameOrder::new();
        for n in 1..=50 {
            order.take(n);
        }
        assert_eq!(order.take(1), Verdict::OutOfOrder);
        assert_eq!(order.take(2), Verdict::OutOfOrder);
        assert_eq!(order.take(3), Verdict::Restart { from: 50 });
        assert_eq!(order.take(4), Verdict::Next { missed: 0 });

        // The i32 counter wrapping is a restart too.
        let mut order = FrameOrder::new();
        order.take(i32::MAX);
        assert_eq!(order.take(0), Verdict::Restart { from: i64::from(i32::MAX) });
    }

    #[test]
    fn late_frames_that_fill_a_gap_are_dropped_not_taken_as_a_restart() {
        let mut order = FrameOrder::new();
        for n in 1..=4 {
            order.take(n);
        }
        assert_eq!(order.take(8), Verdict::Next { missed: 3 });
        for late in [5, 6, 7] {
            assert_eq!(order.take(late), Verdict::OutOfOrder, "frame {late}, late");
        }
        assert_eq!(order.take(9), Verdict::Next { missed: 0 });
        assert_eq!(order.last(), Some(9));

        // Skipped by an earlier jump, arriving after later frames: still late, not a restart.
        assert_eq!(order.take(12), Verdict::Next { missed: 2 });
        assert_eq!(order.take(13), Verdict::Next { missed: 0 });
        for late in [10, 11] {
            assert_eq!(order.take(late), Verdict::OutOfOrder, "frame {late}, late");
        }
        // A late frame seen once already is a repeat: it counts toward a restart run again.
        assert_eq!(order.take(10), Verdict::OutOfOrder);
        assert_eq!(order.take(11), Verdict::OutOfOrder);
        assert_eq!(order.take(12), Verdict::Restart { from: 13 });
    }

    #[test]
    fn any_frame_numbers_give_an_answer_without_panicking() {
        let mut order = FrameOrder::new();
        for n in [i32::MIN, i32::MAX, 0, -1, i32::MIN, 3, 3, 2, 1] {
            let _ = order.take(n);
        }
    }
}
