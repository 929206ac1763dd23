//! The supervisor's lines to the terminal, written by a thread of their own through a bounded
//! queue. A terminal that stops reading (paused with Ctrl-S, a pager that waits, a pipe
//! nobody drains) then costs lines on the terminal, never a blocked child: the threads that
//! read the children's output only queue a line, so a driver's stderr pipe cannot fill and
//! stall the driver (the flight-controller output stage among them). Every line still goes to
//! the run directory's logs.

use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Lines waiting for the terminal before further ones are dropped.
pub const QUEUE_LINES: usize = 1024;

pub struct Terminal {
    queue: SyncSender<String>,
    /// Lines queued and not yet written.
    pending: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
}

impl Terminal {
    /// Writes to stderr.
    pub fn stderr() -> Self {
        Self::new(std::io::stderr(), QUEUE_LINES)
    }

    pub fn new(mut sink: impl Write + Send + 'static, capacity: usize) -> Self {
        let (queue, lines) = sync_channel::<String>(capacity);
        let pending = Arc::new(AtomicU64::new(0));
        let dropped = Arc::new(AtomicU64::new(0));
        let (queued, lost) = (Arc::clone(&pending), Arc::clone(&dropped));
        std::thread::spawn(move || {
            let mut told = 0;
            for line in lines {
                let _ = writeln!(sink, "{line}");
                queued.fetch_sub(1, Ordering::AcqRel);
                let now_lost = lost.load(Ordering::Acquire);
                // Once caught up: how many were dropped since the last notice.
                if now_lost > told && queued.load(Ordering::Acquire) == 0 {
                    let _ = writeln!(
                        sink,
                        "up: {} line(s) not shown: the terminal did not keep up (all are in the run's logs)",
                        now_lost - told
                    );
                    told = now_lost;
                }
            }
        });
        Self { queue, pending, dropped }
    }

    /// Queues `line`; never waits for the terminal.
    pub fn say(&self, line: String) {
        self.pending.fetch_add(1, Ordering::AcqRel);
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = self.queue.try_send(line) {
            self.pending.fetch_sub(1, Ordering::AcqRel);
            self.dropped.fetch_add(1, Ordering::AcqRel);
        }
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Acquire)
    }

    /// Waits (at most `timeout`) until every queued line is written; whether they all were.
    pub fn flush(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.pending.load(Ordering::Acquire) > 0 {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::{channel, Receiver};
    use std::sync::Mutex;

    /// A terminal that takes nothing until it is let go, then records what it gets.
    struct Paused {
        go: Receiver<()>,
        released: bool,
        got: Arc<Mutex<Vec<u8>>>,
    }

    impl Write for Paused {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if !self.released {
                let _ = self.go.recv();
                self.released = true;
            }
            self.got.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_terminal_that_stops_reading_costs_lines_not_a_blocked_writer() {
        let (go, wait) = channel();
        let got = Arc::new(Mutex::new(Vec::new()));
        let terminal = Terminal::new(Paused { go: wait, released: false, got: Arc::clone(&got) }, 8);
        for i in 0..100 {
            terminal.say(format!("line {i}"));
        }
        // The writer holds one line, the queue eight; the rest were dropped, none waited.
        assert!((91..=92).contains(&terminal.dropped()), "{}", terminal.dropped());
        assert!(!terminal.flush(Duration::from_millis(20)));
        go.send(()).unwrap();
        assert!(terminal.flush(Duration::from_secs(5)));
        let text = String::from_utf8(got.lock().unwrap().clone()).unwrap();
        assert!(text.starts_with("line 0\n"), "{text}");
        let shown = text.lines().filter(|l| l.starts_with("line ")).count() as u64;
        assert_eq!(shown + terminal.dropped(), 100, "{text}");
        // The drop notice follows once the queue has drained.
        let notice = format!("up: {} line(s) not shown", terminal.dropped());
        let deadline = Instant::now() + Duration::from_secs(5);
        while !String::from_utf8_lossy(&got.lock().unwrap()).contains(&notice) {
            assert!(Instant::now() < deadline, "no drop notice in {text}");
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}
