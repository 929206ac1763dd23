//! The newest samples of one input over a cycle, in a fixed buffer that never allocates: when
//! more arrive than it holds, the oldest taken goes, but never the newest of another publisher.
//! A subscriber hands out one publisher's waiting samples before the next publisher's, so with
//! plain "keep the last N received" a flooding publisher whose connection comes later would push
//! out the real publisher's latest sample.

/// Publishers whose newest sample is kept whatever the others send: the real one, and a few
/// fault injectors or restarts beside it. Beyond this many, the one heard from least recently
/// loses the protection.
pub const PROTECTED_PUBLISHERS: usize = 4;

/// Up to `N` samples, each from the publisher `O` that sent it.
#[derive(Debug, Clone, Copy)]
pub struct NewestSamples<T, O, const N: usize> {
    samples: [T; N],
    /// Who sent `samples[i]`, and when it was pushed.
    taken: [Option<Taken<O>>; N],
    len: usize,
    /// Where the oldest sample is once the buffer is full (0 until then): `samples` is a ring
    /// in the order taken, from here.
    oldest: usize,
    /// The newest sample of each protected publisher.
    newest: [Option<Taken<O>>; PROTECTED_PUBLISHERS],
    pushes: u64,
    evicted: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Taken<O> {
    origin: O,
    push: u64,
}

impl<T: Copy + Default, O: Copy, const N: usize> Default for NewestSamples<T, O, N> {
    fn default() -> Self {
        // Room for every protected publisher's newest sample and the one being pushed.
        const { assert!(N >= PROTECTED_PUBLISHERS, "NewestSamples needs N >= PROTECTED_PUBLISHERS") };
        Self {
            samples: [T::default(); N],
            taken: [None; N],
            len: 0,
            oldest: 0,
            newest: [None; PROTECTED_PUBLISHERS],
            pushes: 0,
            evicted: 0,
        }
    }
}

impl<T: Copy, O: Copy + PartialEq, const N: usize> NewestSamples<T, O, N> {
    /// Takes `sample` from `origin`; when full, evicts the oldest sample taken that is not
    /// another protected publisher's newest, and hands it back.
    pub fn push(&mut self, origin: O, sample: T) -> Option<T> {
        self.pushes += 1;
        let taken = Taken { origin, push: self.pushes };
        self.protect(taken);
        let (slot, evicted) = if self.len < N {
            self.len += 1;
            (self.len - 1, None)
        } else {
            let (slot, evicted) = self.evict_oldest_unprotected();
            (slot, Some(evicted))
        };
        self.samples[slot] = sample;
        self.taken[slot] = Some(taken);
        evicted
    }

    /// Records `taken` as its publisher's newest: in that publisher's entry, else a free one,
    /// else the one of the publisher heard from least recently.
    fn protect(&mut self, taken: Taken<O>) {
        let entry = self
            .newest
            .iter()
            .position(|n| n.is_some_and(|n| n.origin == taken.origin))
            .or_else(|| (0..PROTECTED_PUBLISHERS).min_by_key(|&i| self.newest[i].map_or(0, |n| n.push)));
        if let Some(i) = entry {
            self.newest[i] = Some(taken);
        }
    }

    fn is_protected(&self, slot: usize) -> bool {
        self.taken[slot].is_some_and(|t| self.newest.contains(&Some(t)))
    }

    /// Drops the oldest sample that is not a protected publisher's newest, keeping the others
    /// in the order taken; answers the slot freed, now the ring's newest, and the sample dropped.
    fn evict_oldest_unprotected(&mut self) -> (usize, T) {
        let oldest = self.oldest;
        let at = |k: usize| (oldest + k) % N;
        // The pushing publisher's entry already names the sample being pushed, so at most
        // PROTECTED_PUBLISHERS - 1 samples here are protected, and one of the first
        // PROTECTED_PUBLISHERS is not.
        let victim = (0..N).find(|&k| !self.is_protected(at(k))).unwrap_or(0);
        let dropped = self.samples[at(victim)];
        for k in (0..victim).rev() {
            self.samples[at(k + 1)] = self.samples[at(k)];
            self.taken[at(k + 1)] = self.taken[at(k)];
        }
        self.oldest = at(1);
        self.evicted += 1;
        (oldest, dropped)
    }

    /// The samples kept, in no particular order until sorted.
    pub fn as_slice(&self) -> &[T] {
        &self.samples[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Samples evicted to make room since the last `clear`: taken but not kept.
    pub fn evicted(&self) -> u64 {
        self.evicted
    }

    /// Sorts the samples kept by `key`, stably; a later push then evicts in that order.
    pub fn sort_by_key<K: Ord>(&mut self, mut key: impl FnMut(&T) -> K) {
        let len = self.len;
        // The order taken first, which is nearly sorted already, so the insertion sort (which
        // moves the bookkeeping along, and allocates nothing) has little to move.
        self.samples[..len].rotate_left(self.oldest);
        self.taken[..len].rotate_left(self.oldest);
        self.oldest = 0;
        for i in 1..len {
            let mut j = i;
            while j > 0 && key(&self.samples[j]) < key(&self.samples[j - 1]) {
                self.samples.swap(j, j - 1);
                self.taken.swap(j, j - 1);
                j -= 1;
            }
        }
    }

    pub fn clear(&mut self) {
        self.len = 0;
        self.oldest = 0;
        self.newest = [None; PROTECTED_PUBLISHERS];
        self.pushes = 0;
        self.evicted = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sample: (publisher, its sequence number).
    type Sample = (u8, u32);

    fn sorted(buf: &NewestSamples<Sample, u8, 4>) -> Vec<Sample> {
        let mut kept = buf.as_slice().to_vec();
        kept.sort();
        kept
    }

    #[test]
    fn a_single_publisher_keeps_its_newest_samples_and_counts_the_rest() {
        let mut buf = NewestSamples::<Sample, u8, 4>::default();
        for seq in 1..=10 {
            buf.push(0, (0, seq));
        }
        assert_eq!(sorted(&buf), [(0, 7), (0, 8), (0, 9), (0, 10)]);
        assert_eq!((buf.len(), buf.evicted()), (4, 6));
    }

    #[test]
    fn a_flood_taken_after_a_publisher_s_sample_never_evicts_that_sample() {
        let mut buf = NewestSamples::<Sample, u8, 4>::default();
        buf.push(0, (0, 1));
        for seq in 1..=20 {
            buf.push(9, (9, seq));
        }
        assert_eq!(sorted(&buf), [(0, 1), (9, 18), (9, 19), (9, 20)]);
        assert_eq!(buf.evicted(), 21 - 4);
    }

    #[test]
    fn a_publisher_s_own_newer_sample_replaces_its_older_one_first_in_a_flood() {
        let mut buf = NewestSamples::<Sample, u8, 4>::default();
        buf.push(0, (0, 1));
        buf.push(1, (1, 1));
        buf.push(2, (2, 1));
        buf.push(3, (3, 1));
        // Everyone's newest is protected but the pusher's own: its older sample goes.
        buf.push(2, (2, 2));
        assert_eq!(sorted(&buf), [(0, 1), (1, 1), (2, 2), (3, 1)]);
        buf.push(0, (0, 2));
        assert_eq!(sorted(&buf), [(0, 2), (1, 1), (2, 2), (3, 1)]);
    }

    #[test]
    fn beyond_the_protected_publishers_the_one_heard_from_least_recently_loses_its_protection() {
        let mut buf = NewestSamples::<Sample, u8, 4>::default();
        for publisher in 0..4 {
            buf.push(publisher, (publisher, 1));
        }
        buf.push(0, (0, 2));
        // A fifth publisher: 1 was heard from least recently.
        buf.push(4, (4, 1));
        assert_eq!(sorted(&buf), [(0, 2), (2, 1), (3, 1), (4, 1)]);
    }

    #[test]
    fn without_protected_samples_in_the_way_the_oldest_taken_goes_first() {
        let mut buf = NewestSamples::<Sample, u8, 4>::default();
        for (publisher, seq) in [(0, 1), (0, 2), (1, 1), (1, 2)] {
            assert_eq!(buf.push(publisher, (publisher, seq)), None, "room for it");
        }
        // (0, 1) is the oldest and not 0's newest: it goes, and is handed back.
        assert_eq!(buf.push(2, (2, 1)), Some((0, 1)));
        assert_eq!(sorted(&buf), [(0, 2), (1, 1), (1, 2), (2, 1)]);
        // (0, 2) is 0's newest; (1, 1) is the oldest that is not.
        assert_eq!(buf.push(1, (1, 3)), Some((1, 1)));
        assert_eq!(sorted(&buf), [(0, 2), (1, 2), (1, 3), (2, 1)]);
        // Now (1, 2) is no longer 1's newest.
        assert_eq!(buf.push(2, (2, 2)), Some((1, 2)));
        assert_eq!(sorted(&buf), [(0, 2), (1, 3), (2, 1), (2, 2)]);
    }

    #[test]
    fn sorting_orders_the_samples_kept_and_clearing_empties_the_buffer() {
        let mut buf = NewestSamples::<Sample, u8, 4>::default();
        for seq in [5, 1, 9, 3, 7, 2] {
            buf.push(0, (0, seq));
        }
        buf.sort_by_key(|&(_, seq)| seq);
        assert_eq!(buf.as_slice(), [(0, 2), (0, 3), (0, 7), (0, 9)]);
        // The ring follows the sorted order: the smallest goes first.
        buf.push(0, (0, 8));
        buf.sort_by_key(|&(_, seq)| seq);
        assert_eq!(buf.as_slice(), [(0, 3), (0, 7), (0, 8), (0, 9)]);
        buf.clear();
        assert!(buf.is_empty());
        assert_eq!(buf.evicted(), 0);
        buf.push(1, (1, 1));
        assert_eq!(buf.as_slice(), [(1, 1)]);
    }

    #[test]
    fn protection_follows_a_sample_through_a_sort() {
        let mut buf = NewestSamples::<Sample, u8, 4>::default();
        buf.push(0, (0, 100));
        for seq in 1..=3 {
            buf.push(9, (9, seq));
        }
        buf.sort_by_key(|&(_, seq)| seq);
        for seq in 4..=10 {
            buf.push(9, (9, seq));
        }
        assert_eq!(sorted(&buf), [(0, 100), (9, 8), (9, 9), (9, 10)]);
    }
}
