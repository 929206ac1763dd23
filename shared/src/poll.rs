//! Waiting on a file descriptor with `ppoll`: nanosecond timeouts for the drivers' devices.

use crate::process::monotonic_ns;
use std::io;
use std::time::Duration;

/// How a [`wait_interruptible`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Waited {
    Ready,
    TimedOut,
    /// A signal arrived first (a stop request, say): the caller looks at its flags.
    Interrupted,
}

/// Waits for `events` on `fd` for at most `timeout`, with a high-resolution timer (a socket's or
/// a tty's own timeout has jiffy resolution); false on timeout. A hung-up line is an error,
/// not a wait. An interrupted wait is resumed for the time that is left.
pub fn wait(fd: i32, events: libc::c_short, timeout: Duration) -> io::Result<bool> {
    let deadline_ns = monotonic_ns().saturating_add(duration_ns(timeout));
    loop {
        let left = Duration::from_nanos(deadline_ns.saturating_sub(monotonic_ns()));
        match wait_interruptible(fd, events, left)? {
            Waited::Ready => return Ok(true),
            Waited::TimedOut => return Ok(false),
            Waited::Interrupted if left.is_zero() => return Ok(false),
            Waited::Interrupted => {}
        }
    }
}

/// [`wait`], but a signal ends the wait (`ppoll` is never restarted after a signal handler,
/// whatever `SA_RESTART` says), so that a loop waiting on its device sees a stop request at once.
pub fn wait_interruptible(fd: i32, events: libc::c_short, timeout: Duration) -> io::Result<Waited> {
    let mut pfd = libc::pollfd { fd, events, revents: 0 };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if rc > 0 {
        if pfd.revents & (libc::POLLERR | libc::POLLNVAL) != 0
            || (pfd.revents & libc::POLLHUP != 0 && pfd.revents & events == 0)
        {
            return Err(io::ErrorKind::BrokenPipe.into());
        }
        return Ok(Waited::Ready);
    }
    if rc == 0 {
        return Ok(Waited::TimedOut);
    }
    let e = io::Error::last_os_error();
    if e.kind() == io::ErrorKind::Interrupted {
        return Ok(Waited::Interrupted);
    }
    Err(e)
}

fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::UdpSocket;
    use std::os::fd::AsRawFd;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Once;
    use std::time::Instant;

    extern "C" fn ignore(_: libc::c_int) {}

    fn install_sigusr1_handler() {
        static ONCE: Once = Once::new();
        ONCE.call_once(|| {
            // SAFETY: a handler that does nothing, installed once (SA_RESTART, as signal-hook's).
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = ignore as extern "C" fn(libc::c_int) as usize;
                action.sa_flags = libc::SA_RESTART;
                libc::sigaction(libc::SIGUSR1, &action, std::ptr::null_mut());
            }
        });
    }

    /// Runs `waiting` on a thread, signalling it every millisecond until it returns or `for_at_most`
    /// has passed; returns what it returned and how long it took.
    fn signalled_while<T: Send>(for_at_most: Duration, waiting: impl FnOnce() -> T + Send) -> (T, Duration) {
        install_sigusr1_handler();
        let done = AtomicBool::new(false);
        let thread = AtomicU64::new(0);
        let start = Instant::now();
        std::thread::scope(|scope| {
            let waiter = scope.spawn(|| {
                // SAFETY: no preconditions.
                thread.store(unsafe { libc::pthread_self() } as u64, Ordering::Release);
                let out = waiting();
                done.store(true, Ordering::Release);
                (out, start.elapsed())
            });
            while !done.load(Ordering::Acquire) && start.elapsed() < for_at_most {
                let id = thread.load(Ordering::Acquire);
                if id != 0 {
                    // SAFETY: the thread is not joined before this loop ends (a signal to a
                    // finished but unjoined thread is harmless).
                    unsafe { libc::pthread_kill(id as libc::pthread_t, libc::SIGUSR1) };
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            waiter.join().expect("the waiting thread panicked")
        })
    }

    #[test]
    fn a_signal_ends_an_interruptible_wait_and_reports_it() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let fd = socket.as_raw_fd();
        let (waited, took) =
            signalled_while(Duration::from_secs(5), || wait_interruptible(fd, libc::POLLIN, Duration::from_secs(20)));
        assert_eq!(waited.unwrap(), Waited::Interrupted);
        assert!(took < Duration::from_secs(20), "the wait ran its whole timeout: {took:?}");
    }

    #[test]
    fn signals_neither_end_a_wait_early_nor_restart_its_timeout() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let fd = socket.as_raw_fd();
        let timeout = Duration::from_millis(200);
        // Signalled for up to 2 s: a wait that restarted its 200 ms at each signal would not end
        // until the signals stopped.
        let (waited, took) = signalled_while(Duration::from_secs(2), || wait(fd, libc::POLLIN, timeout));
        assert!(!waited.unwrap(), "nothing was sent, so the wait must time out");
        assert!(took >= timeout, "ended before its timeout: {took:?}");
        assert!(took < Duration::from_millis(1500), "the signals kept the wait going: {took:?}");
    }

    #[test]
    fn a_datagram_makes_the_socket_ready() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
        sender.send_to(b"x", socket.local_addr().unwrap()).unwrap();
        assert_eq!(
            wait_interruptible(socket.as_raw_fd(), libc::POLLIN, Duration::from_secs(5)).unwrap(),
            Waited::Ready
        );
        assert!(wait(socket.as_raw_fd(), libc::POLLIN, Duration::from_secs(5)).unwrap());
    }
}
