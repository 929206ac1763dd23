//! Waiting on a file descriptor with `ppoll`: nanosecond timeouts for the drivers' devices.

use std::io;
use std::time::Duration;

/// Waits for `events` on `fd` for at most `timeout`, with a high-resolution timer (a socket's or
/// a tty's own timeout has jiffy resolution); false on timeout. A hung-up line is an error,
/// not a wait. An interrupted wait is resumed.
pub fn wait(fd: i32, events: libc::c_short, timeout: Duration) -> io::Result<bool> {
    let mut pfd = libc::pollfd { fd, events, revents: 0 };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    loop {
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if rc > 0 {
            if pfd.revents & (libc::POLLERR | libc::POLLNVAL) != 0
                || (pfd.revents & libc::POLLHUP != 0 && pfd.revents & events == 0)
            {
                return Err(io::ErrorKind::BrokenPipe.into());
            }
            return Ok(true);
        }
        if rc == 0 {
            return Ok(false);
        }
        let e = io::Error::last_os_error();
        if e.kind() != io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}
