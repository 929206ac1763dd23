//! Sequence numbers of injected samples: from a range no real publisher reaches, distinct per
//! injection, so the flight core never mistakes one for a repeat of a real sample.

use quadpipe_shared::fault_samples::injected_seq_base;
pub use quadpipe_shared::fault_samples::{is_injected_seq, INJECTED_SEQ_FLOOR};
use std::sync::atomic::{AtomicU64, Ordering};

/// The first seq of a new injection by this process.
pub fn next_base() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    injected_seq_base(std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadpipe_shared::fault_samples::SEQS_PER_INJECTION;

    #[test]
    fn bases_are_distinct_and_in_the_injected_range() {
        let a = next_base();
        let b = next_base();
        assert_ne!(a, b);
        for base in [a, b] {
            assert!(is_injected_seq(base) && base < 1 << 61);
            assert!(is_injected_seq(base + SEQS_PER_INJECTION - 1));
        }
    }
}
