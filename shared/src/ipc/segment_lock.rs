//! One advisory lock (flock) over the instances' global segments. Creating a node holds it
//! shared and removing a segment holds it exclusive, so no segment is removed between a process
//! opening it and that process's node becoming alive (which is when the remover would see it).

use crate::stderr_line;
use std::fs::{File, OpenOptions};
use std::os::fd::AsRawFd;
use std::os::unix::fs::PermissionsExt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long node creation waits for a remover, and a remover for node creations, before going
/// on: both hold the lock for milliseconds, so only a stopped process makes either wait this.
pub const LOCK_WAIT: Duration = Duration::from_secs(2);
const RETRY_EVERY: Duration = Duration::from_millis(1);

/// The lock file, one for every instance (never removed: an advisory lock's file must outlive
/// every holder, and one empty file is all it leaves). A fixed path beside iceoryx2's own root
/// (`/tmp/iceoryx2`), not `$TMPDIR`: every process of every user must take the same lock.
pub const LOCK_PATH: &str = "/tmp/quadpipe-iceoryx2-segments.lock";

/// A held lock, released on drop (closing the file releases its flock).
pub struct SegmentLock {
    _file: File,
}

impl SegmentLock {
    /// Held by a node's creation. `None` when the lock file cannot be opened or a remover held
    /// it longer than `wait`: the node is created anyway, as it was before there was a lock.
    pub fn shared_within(wait: Duration) -> Option<Self> {
        Self::take(libc::LOCK_SH, wait)
    }

    /// Held while deciding to remove a segment and removing it. `None` when it could not be
    /// had within `wait`; the caller then leaves the segment, which is the safe side.
    pub fn exclusive_within(wait: Duration) -> Option<Self> {
        Self::take(libc::LOCK_EX, wait)
    }

    fn take(kind: libc::c_int, wait: Duration) -> Option<Self> {
        let file = open_lock_file()?;
        let deadline = Instant::now() + wait;
        loop {
            // SAFETY: flock on a descriptor this function owns; it neither reads nor writes memory.
            if unsafe { libc::flock(file.as_raw_fd(), kind | libc::LOCK_NB) } == 0 {
                return Some(Self { _file: file });
            }
            let error = std::io::Error::last_os_error().raw_os_error();
            if !matches!(error, Some(libc::EWOULDBLOCK) | Some(libc::EINTR)) || Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(RETRY_EVERY);
        }
    }
}

fn open_lock_file() -> Option<File> {
    // Made by the first run, readable by all whatever its umask; a run of another user, who may
    // not write it, opens it for reading, which is all flock needs.
    let opened = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(LOCK_PATH)
        .inspect(|file| {
            let _ = file.set_permissions(std::fs::Permissions::from_mode(0o644));
        })
        .or_else(|_| OpenOptions::new().read(true).open(LOCK_PATH));
    match opened {
        Ok(file) => Some(file),
        Err(e) => {
            static WARNED: AtomicBool = AtomicBool::new(false);
            if !WARNED.swap(true, Ordering::Relaxed) {
                stderr_line!(
                    "warning: cannot open {LOCK_PATH} ({e}): nodes are created unlocked and no instance's \
                     global segment is removed (make the file readable by this user, or remove it)"
                );
            }
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_holders_exclude_an_exclusive_one_and_not_each_other() {
        let first = SegmentLock::shared_within(LOCK_WAIT).expect("the lock file opens");
        let second = SegmentLock::shared_within(Duration::ZERO);
        assert!(second.is_some(), "a second node creation waited for the first");
        assert!(SegmentLock::exclusive_within(Duration::ZERO).is_none(), "a remover ran during a node creation");
        drop((first, second));
        // Other tests of this crate may be creating nodes at this moment, so wait as a remover does.
        let remover = SegmentLock::exclusive_within(LOCK_WAIT * 5);
        assert!(remover.is_some(), "a remover never got the lock after the creations ended");
        assert!(SegmentLock::shared_within(Duration::ZERO).is_none(), "a node creation ran during a removal");
    }
}
