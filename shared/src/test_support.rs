//! Helpers for the tests that run a service's loop in a thread of the test process.

use crate::ipc::Bus;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

/// A driver serving in its own thread (iceoryx2 ports stay in the thread that made them).
/// Stopped and joined on `stop` or on drop.
pub struct ServingThread<T: Send + 'static> {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<T>>,
}

impl<T: Send + 'static> ServingThread<T> {
    /// Runs `setup` in a new thread (it opens the device and the bus, which must outlive the
    /// driver), waits at most `ready_within` for it, then `serve`s there until stopped.
    pub fn start<D: 'static>(
        ready_within: Duration,
        setup: impl FnOnce() -> (Bus, D) + Send + 'static,
        serve: fn(&mut D, &AtomicBool) -> T,
    ) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                let (_bus, mut driver) = setup();
                let _ = ready_tx.send(());
                serve(&mut driver, &stop)
            })
        };
        ready_rx.recv_timeout(ready_within).expect("the driver became ready");
        ServingThread { stop, thread: Some(thread) }
    }

    /// Stops the driver and returns what it served.
    pub fn stop(mut self) -> T {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().expect("running").join().expect("driver thread")
    }
}

impl<T: Send + 'static> Drop for ServingThread<T> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

pub use crate::ipc::InstanceResidue;

/// A device path that can be moved to another device, as udev's `/dev/serial/by-id/…` link
/// follows an adapter unplugged and plugged back in: a symlink in a directory of its own,
/// removed on drop.
pub struct ReplugPath {
    dir: std::path::PathBuf,
    link: String,
}

impl ReplugPath {
    /// A link named `name` pointing at `target`.
    pub fn new(name: &str, target: &str) -> Self {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("quadpipe-replug-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a directory for the device link");
        let link = dir.join(name).to_string_lossy().into_owned();
        let path = ReplugPath { dir, link };
        path.plug(target);
        path
    }

    pub fn path(&self) -> &str {
        &self.link
    }

    /// Points the link at `target`, atomically (a reopen sees the old device or the new one).
    pub fn plug(&self, target: &str) {
        let staged = format!("{}.new", self.link);
        let _ = std::fs::remove_file(&staged);
        std::os::unix::fs::symlink(target, &staged).expect("stage the device link");
        std::fs::rename(&staged, &self.link).expect("move the device link");
    }
}

impl Drop for ReplugPath {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
