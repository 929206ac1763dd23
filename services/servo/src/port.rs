//! The serial line under a [`ServoBus`](crate::bus::ServoBus): send bytes, and wait a bounded
//! time for bytes to arrive.
//!
//! [`TTYPort`] (a real UART, a USB adapter or a pty) is driven at the file-descriptor level:
//! `ppoll` with a nanosecond timeout, then a non-blocking read, so that a timeout never
//! allocates (serialport's own `Read` builds a boxed `io::Error` for every timeout) and waits
//! exactly as long as asked. Any other `Read + Write` works through [`IoPort`].

pub use serialport::TTYPort;

use serialport::{ClearBuffer, SerialPort};
use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::time::Duration;

/// A half-duplex serial line as the bus master sees it.
pub trait Port {
    /// Writes all of `bytes`, waiting at most `timeout` for the line to take them.
    fn send(&mut self, bytes: &[u8], timeout: Duration) -> io::Result<()>;
    /// Waits up to `timeout` for bytes and reads what is there into `buf`; `Ok(0)` when
    /// nothing arrived in time.
    fn receive(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
    /// Replaces a failed line by the device now at `path` (a USB adapter plugged back in);
    /// on error the old line is kept (a serial port's own lock on it released).
    fn reopen(&mut self, path: &str, baud: u32) -> io::Result<()>;
}

impl Port for TTYPort {
    fn send(&mut self, mut bytes: &[u8], timeout: Duration) -> io::Result<()> {
        let fd = self.as_raw_fd();
        while !bytes.is_empty() {
            if !quadpipe_shared::poll::wait(fd, libc::POLLOUT, timeout)? {
                return Err(io::ErrorKind::TimedOut.into());
            }
            // SAFETY: `bytes` is valid for `bytes.len()` bytes of reads.
            let n = unsafe { libc::write(fd, bytes.as_ptr().cast(), bytes.len()) };
            if n < 0 {
                let e = io::Error::last_os_error();
                match e.kind() {
                    io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => continue,
                    _ => return Err(e),
                }
            }
            bytes = bytes.get(n as usize..).unwrap_or_default();
        }
        Ok(())
    }

    fn receive(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        let fd = self.as_raw_fd();
        if !quadpipe_shared::poll::wait(fd, libc::POLLIN, timeout)? {
            return Ok(0);
        }
        // SAFETY: `buf` is valid for `buf.len()` bytes of writes.
        let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
        if n >= 0 {
            return Ok(n as usize);
        }
        let e = io::Error::last_os_error();
        match e.kind() {
            io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => Ok(0),
            _ => Err(e),
        }
    }

    fn reopen(&mut self, path: &str, baud: u32) -> io::Result<()> {
        // Our own lock on the old descriptor would make the same device look busy.
        // SAFETY: flock on a descriptor this port owns.
        unsafe { libc::flock(self.as_raw_fd(), libc::LOCK_UN) };
        *self = open(path, baud).map_err(io::Error::other)?;
        Ok(())
    }
}

/// Any `Read + Write` as a [`Port`]. Its reads must not block for long: the timeout is only
/// honoured between reads (`Ok(0)`, `WouldBlock` and `TimedOut` all mean "nothing yet").
#[derive(Debug)]
pub struct IoPort<T>(pub T);

impl<T: Read + Write> Port for IoPort<T> {
    fn send(&mut self, bytes: &[u8], _timeout: Duration) -> io::Result<()> {
        self.0.write_all(bytes)?;
        self.0.flush()
    }

    fn receive(&mut self, buf: &mut [u8], _timeout: Duration) -> io::Result<usize> {
        match self.0.read(buf) {
            Ok(n) => Ok(n),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(0)
            }
            Err(e) => Err(e),
        }
    }

    fn reopen(&mut self, _path: &str, _baud: u32) -> io::Result<()> {
        Err(io::Error::new(io::ErrorKind::Unsupported, "an in-memory line cannot be reopened"))
    }
}

/// Why a serial port could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error("cannot open serial port {path} at {baud} baud: {reason}")]
    Open { path: String, baud: u32, reason: String },
    #[error("serial port {path} is in use by another process (it holds the lock on it)")]
    Busy { path: String },
}

/// Opens `path` at `baud` (8N1, raw), takes an advisory exclusive lock on it and drops
/// whatever was waiting in its buffers.
///
/// The lock is `flock`, not `TIOCEXCL`: it goes away with the process however it ends, while
/// `TIOCEXCL` would stay set on a pty whose other end keeps the slave open (the simulator) and
/// lock every later opener out.
pub fn open(path: &str, baud: u32) -> Result<TTYPort, OpenError> {
    let failed = |reason: String| OpenError::Open { path: path.to_string(), baud, reason };
    if held_by_another_process(path) {
        return Err(OpenError::Busy { path: path.to_string() });
    }
    let port = serialport::new(path, baud)
        .timeout(Duration::from_millis(100))
        .exclusive(false)
        .open_native()
        .map_err(|e| failed(describe_serial_error(&e)))?;
    let fd = port.as_raw_fd();
    // SAFETY: flock on a descriptor we own.
    if unsafe { libc::flock(fd, libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = io::Error::last_os_error();
        return Err(match e.kind() {
            io::ErrorKind::WouldBlock => OpenError::Busy { path: path.to_string() },
            _ => failed(e.to_string()),
        });
    }
    set_nonblocking(fd).map_err(|e| failed(e.to_string()))?;
    port.clear(ClearBuffer::All).map_err(|e| failed(describe_serial_error(&e)))?;
    Ok(port)
}

/// True when another process holds the advisory lock on `path` (serialport's own open would
/// only say it cannot take a shared lock).
fn held_by_another_process(path: &str) -> bool {
    let Ok(c_path) = std::ffi::CString::new(path) else {
        return false;
    };
    // SAFETY: a valid NUL-terminated path; the descriptor is closed below.
    let fd = unsafe { libc::open(c_path.as_ptr(), libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK | libc::O_CLOEXEC) };
    if fd < 0 {
        return false;
    }
    // SAFETY: flock and close on the descriptor just opened.
    let busy = unsafe { libc::flock(fd, libc::LOCK_EX | libc::LOCK_NB) } != 0
        && io::Error::last_os_error().kind() == io::ErrorKind::WouldBlock;
    // SAFETY: as above.
    unsafe { libc::close(fd) };
    busy
}

fn describe_serial_error(e: &serialport::Error) -> String {
    e.description.clone()
}

fn set_nonblocking(fd: i32) -> io::Result<()> {
    // SAFETY: fcntl on a descriptor we own.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    if flags < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: as above.
    if unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}
