//! Helpers for the tests that run a service's loop in a thread of the test process.

use crate::ipc::{self, Bus};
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

/// Removes what an instance left in shared memory: the resources of its dead nodes, and its
/// global segment once no node is alive (declare it first in a test, so it drops last, after
/// every thread and node of the instance).
pub struct InstanceResidue(pub String);

impl Drop for InstanceResidue {
    fn drop(&mut self) {
        let _ = ipc::cleanup_dead_nodes(&self.0);
        ipc::remove_instance_residue(&self.0);
    }
}
