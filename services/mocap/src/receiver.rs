//! Receiving NatNet frames of data on a UDP socket: the source filter, the decoder and the
//! conversion to the world frame, shared by the driver and `quadpipe mocap probe`.
//!
//! One receive buffer is allocated when the receiver is made; a datagram is decoded in place
//! into a fixed-size frame, so receiving allocates nothing.
//!
//! A frame is stamped with the time its datagram arrived, which the kernel records
//! (SO_TIMESTAMPNS), not the time the driver got round to reading it: a driver held up for
//! 40 ms reads the frames queued meanwhile microseconds apart, and stamped then they would
//! look fresh and their motion would seem to take no time (SPEC §2: the publisher stamps).

use quadpipe_shared::devices::BodyReading;
use quadpipe_shared::poll;
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::proto::natnet::{motive_to_world, parse_frame, Frame, NatNetError, MAX_RIGID_BODIES};
use std::io;
use std::mem::{size_of, MaybeUninit};
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, SocketAddrV4, SocketAddrV6, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

/// Largest UDP payload; NatNet frames are far smaller, so a datagram is never cut short.
const RECEIVE_BUFFER_LEN: usize = 65_536;
/// Room for the receive timestamp's control message (32 bytes), as `u64`s for cmsghdr's
/// alignment.
const CONTROL_WORDS: usize = 8;

/// Why a datagram was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejectReason {
    /// It did not come from the configured server address (IP and port).
    WrongSource,
    /// Not a NatNet message at all, or a frame of data that does not decode.
    Malformed,
    /// A well-formed NatNet header with another message id (a server-info reply, a model
    /// description): not an error, but nothing to publish.
    OtherMessage,
}

impl RejectReason {
    pub const ALL: [RejectReason; 3] = [RejectReason::WrongSource, RejectReason::Malformed, RejectReason::OtherMessage];

    pub fn name(self) -> &'static str {
        match self {
            RejectReason::WrongSource => "wrong_source",
            RejectReason::Malformed => "malformed",
            RejectReason::OtherMessage => "other_message",
        }
    }
}

/// What one receive produced.
// The frame stays inline: boxing it would allocate per datagram.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// Nothing arrived within the receive timeout.
    Idle,
    /// A decoded frame of data from the server, stamped (CLOCK_MONOTONIC) when its datagram
    /// arrived, or when it was read if the kernel gave no arrival time
    /// (`stamped_on_arrival` false).
    Frame { stamp_ns: u64, stamped_on_arrival: bool, source: SocketAddr, frame: Frame },
    Rejected {
        source: SocketAddr,
        reason: RejectReason,
        /// The decoder's error, for a malformed datagram.
        error: Option<NatNetError>,
    },
}

/// A UDP socket receiving NatNet frames of data.
pub struct NatNetReceiver {
    socket: UdpSocket,
    buf: Box<[u8]>,
    control: [u64; CONTROL_WORDS],
    server: Option<SocketAddr>,
    /// Why the kernel will not record arrival times, if it will not.
    timestamp_error: Option<io::Error>,
}

/// One datagram in `buf`.
struct Datagram {
    len: usize,
    source: SocketAddr,
    stamp_ns: u64,
    stamped_on_arrival: bool,
}

impl NatNetReceiver {
    /// Receives on `socket`, waiting at most `timeout` per call to [`NatNetReceiver::receive`].
    /// With `server`, only datagrams from that exact address (IP and port) are decoded.
    /// Asks the kernel to record each datagram's arrival time; if it cannot, frames are
    /// stamped when read ([`NatNetReceiver::timestamp_error`] says why).
    pub fn new(socket: UdpSocket, server: Option<SocketAddr>, timeout: Duration) -> io::Result<Self> {
        socket.set_nonblocking(false)?;
        socket.set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        let timestamp_error = set_receive_timestamps(&socket, true).err();
        Ok(NatNetReceiver {
            socket,
            buf: vec![0u8; RECEIVE_BUFFER_LEN].into_boxed_slice(),
            control: [0; CONTROL_WORDS],
            server,
            timestamp_error,
        })
    }

    /// Why frames are stamped when read rather than on arrival (the socket option could not
    /// be set); `None` when the kernel records arrival times.
    pub fn timestamp_error(&self) -> Option<&io::Error> {
        self.timestamp_error.as_ref()
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Waits until a datagram is there to receive, at most `timeout_ns` (with the precision of
    /// a high-resolution timer, which the socket's own timeout does not have). False when the
    /// time ran out or a signal came first (a stop request is then seen at once).
    pub fn wait_readable(&self, timeout_ns: u64) -> io::Result<bool> {
        let waited = poll::wait_interruptible(self.socket.as_raw_fd(), libc::POLLIN, Duration::from_nanos(timeout_ns))?;
        Ok(waited == poll::Waited::Ready)
    }

    /// Waits for one datagram (up to the timeout) and classifies it. An error is a failing
    /// socket, never bad input.
    pub fn receive(&mut self) -> io::Result<Outcome> {
        let Some(Datagram { len, source, stamp_ns, stamped_on_arrival }) = self.receive_datagram()? else {
            return Ok(Outcome::Idle);
        };
        if self.server.is_some_and(|server| server != source) {
            return Ok(Outcome::Rejected { source, reason: RejectReason::WrongSource, error: None });
        }
        let datagram = self.buf.get(..len).unwrap_or(&[]);
        Ok(match parse_frame(datagram) {
            Ok(frame) => Outcome::Frame { stamp_ns, stamped_on_arrival, source, frame },
            Err(NatNetError::NotFrameOfData { id }) if is_natnet_message(id) => Outcome::Rejected {
                source,
                reason: RejectReason::OtherMessage,
                error: Some(NatNetError::NotFrameOfData { id }),
            },
            Err(error) => Outcome::Rejected { source, reason: RejectReason::Malformed, error: Some(error) },
        })
    }

    /// One `recvmsg` (up to the socket's read timeout) into `buf`, with its arrival time;
    /// `None` when nothing came.
    fn receive_datagram(&mut self) -> io::Result<Option<Datagram>> {
        let mut name = MaybeUninit::<libc::sockaddr_storage>::zeroed();
        let mut iov = libc::iovec { iov_base: self.buf.as_mut_ptr().cast(), iov_len: self.buf.len() };
        // SAFETY: all-zero is a valid msghdr (null pointers, zero lengths).
        let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
        msg.msg_name = name.as_mut_ptr().cast();
        msg.msg_namelen = size_of::<libc::sockaddr_storage>() as libc::socklen_t;
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = self.control.as_mut_ptr().cast();
        msg.msg_controllen = size_of::<[u64; CONTROL_WORDS]>() as _;
        // SAFETY: every pointer in `msg` points into memory owned here (the name, the iovec
        // over `buf`, `control`) with the lengths given, and outlives the call.
        let received = unsafe { libc::recvmsg(self.socket.as_raw_fd(), &mut msg, 0) };
        let Ok(len) = usize::try_from(received) else {
            let e = io::Error::last_os_error();
            return if is_timeout(&e) { Ok(None) } else { Err(e) };
        };
        let read_at = ReadTime::now();
        // SAFETY: recvmsg filled in `msg_namelen` bytes of the name (zeroed beyond them).
        let source = socket_addr(unsafe { name.assume_init_ref() })
            .unwrap_or(SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0)));
        let (stamp_ns, stamped_on_arrival) = match arrival_realtime_ns(&msg) {
            Some(arrived) => (read_at.monotonic_ns_at(arrived), true),
            None => (read_at.monotonic_ns, false),
        };
        Ok(Some(Datagram { len: len.min(self.buf.len()), source, stamp_ns, stamped_on_arrival }))
    }
}

/// Turns the kernel's receive timestamps (SO_TIMESTAMPNS) on or off.
fn set_receive_timestamps(socket: &UdpSocket, on: bool) -> io::Result<()> {
    let value = libc::c_int::from(on);
    // SAFETY: the option value is a c_int we own, with its size given.
    let set = unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_TIMESTAMPNS,
            (&value as *const libc::c_int).cast(),
            size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if set == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// The arrival time (CLOCK_REALTIME, ns) in a received message's control data, if there.
fn arrival_realtime_ns(msg: &libc::msghdr) -> Option<i128> {
    // SAFETY: `msg` is the msghdr recvmsg just filled in; the CMSG_* walk stays within
    // `msg_controllen` bytes of its control buffer, and the timespec is read unaligned.
    unsafe {
        let mut cmsg = libc::CMSG_FIRSTHDR(msg);
        while let Some(header) = cmsg.as_ref() {
            let fits = header.cmsg_len >= libc::CMSG_LEN(size_of::<libc::timespec>() as u32) as _;
            if header.cmsg_level == libc::SOL_SOCKET && header.cmsg_type == libc::SCM_TIMESTAMPNS && fits {
                let ts = std::ptr::read_unaligned(libc::CMSG_DATA(cmsg).cast::<libc::timespec>());
                // All zero: the kernel had no time for this datagram.
                return (ts.tv_sec != 0 || ts.tv_nsec != 0)
                    .then(|| i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec));
            }
            cmsg = libc::CMSG_NXTHDR(msg, cmsg);
        }
    }
    None
}

/// Both clocks read together just after a datagram was read: the kernel's arrival time is
/// CLOCK_REALTIME, every stamp CLOCK_MONOTONIC.
#[derive(Debug, Clone, Copy)]
struct ReadTime {
    monotonic_ns: u64,
    /// The realtime clock's lead over the monotonic one, read between two monotonic reads.
    realtime_minus_monotonic_ns: i128,
}

impl ReadTime {
    fn now() -> Self {
        let before = monotonic_ns();
        let realtime = realtime_ns();
        let monotonic_ns = monotonic_ns();
        let midway = i128::from(before) + (i128::from(monotonic_ns) - i128::from(before)) / 2;
        ReadTime { monotonic_ns, realtime_minus_monotonic_ns: realtime - midway }
    }

    /// A realtime instant on the monotonic clock, never later than the read (a realtime clock
    /// stepped back since the datagram arrived would put it in the future).
    fn monotonic_ns_at(&self, realtime_ns: i128) -> u64 {
        let monotonic = realtime_ns - self.realtime_minus_monotonic_ns;
        u64::try_from(monotonic.clamp(0, i128::from(self.monotonic_ns))).unwrap_or(self.monotonic_ns)
    }
}

fn realtime_ns() -> i128 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_REALTIME always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
    i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec)
}

/// The sender's address as recvmsg gave it (as `recv_from` would make it).
fn socket_addr(name: &libc::sockaddr_storage) -> Option<SocketAddr> {
    match libc::c_int::from(name.ss_family) {
        libc::AF_INET => {
            // SAFETY: an AF_INET name is a sockaddr_in, which sockaddr_storage is sized and
            // aligned for.
            let v4 = unsafe { &*(name as *const libc::sockaddr_storage).cast::<libc::sockaddr_in>() };
            let ip = Ipv4Addr::from(u32::from_be(v4.sin_addr.s_addr));
            Some(SocketAddr::V4(SocketAddrV4::new(ip, u16::from_be(v4.sin_port))))
        }
        libc::AF_INET6 => {
            // SAFETY: as above, for sockaddr_in6.
            let v6 = unsafe { &*(name as *const libc::sockaddr_storage).cast::<libc::sockaddr_in6>() };
            let ip = Ipv6Addr::from(v6.sin6_addr.s6_addr);
            Some(SocketAddr::V6(SocketAddrV6::new(ip, u16::from_be(v6.sin6_port), v6.sin6_flowinfo, v6.sin6_scope_id)))
        }
        _ => None,
    }
}

/// A receive that ran into its read timeout.
fn is_timeout(e: &io::Error) -> bool {
    matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted)
}

/// Message ids NatNet 4.1 defines (NAT_CONNECT 0 .. NAT_UNDEFINED 999999 aside).
fn is_natnet_message(id: u16) -> bool {
    id <= 10 || id == 100
}

/// The rigid bodies of a frame in the world frame (z up), in wire order. Bodies with a
/// negative id (no role can have one) are left out.
#[derive(Debug, Clone, Copy)]
pub struct WorldBodies {
    bodies: [BodyReading; MAX_RIGID_BODIES],
    len: usize,
}

impl WorldBodies {
    pub fn from_frame(frame: &Frame, up_axis_is_y: bool) -> Self {
        let mut out = WorldBodies {
            bodies: [BodyReading {
                id: 0,
                position_m: [0.0; 3],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                tracked: false,
                mean_error_m: 0.0,
            }; MAX_RIGID_BODIES],
            len: 0,
        };
        for body in frame.rigid_bodies() {
            let Ok(id) = u32::try_from(body.id) else {
                continue;
            };
            let Some(slot) = out.bodies.get_mut(out.len) else {
                break;
            };
            let (position_m, orientation_xyzw) = motive_to_world(body.position, body.orientation, up_axis_is_y);
            *slot = BodyReading {
                id,
                position_m,
                orientation_xyzw,
                tracked: body.tracking_valid,
                mean_error_m: body.mean_error,
            };
            out.len += 1;
        }
        out
    }

    pub fn as_slice(&self) -> &[BodyReading] {
        self.bodies.get(..self.len).unwrap_or(&[])
    }
}

/// The frame number as a pose sample carries it (Motive's are never negative).
pub fn frame_number(frame: &Frame) -> u64 {
    u64::try_from(frame.frame_number).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadpipe_shared::proto::natnet::{encode_frame, FrameSuffix};

    fn frame_datagram(frame_number: i32) -> Vec<u8> {
        let mut buf = vec![0u8; 512];
        let len = encode_frame(frame_number, &[], &FrameSuffix::default(), &mut buf).unwrap();
        buf.truncate(len);
        buf
    }

    #[test]
    fn an_arrival_time_goes_onto_the_monotonic_clock_and_never_after_the_read() {
        let read = ReadTime { monotonic_ns: 5_000_000_000, realtime_minus_monotonic_ns: 1_700_000_000_000_000_000 };
        let realtime_at_read = 1_700_000_005_000_000_000;
        assert_eq!(read.monotonic_ns_at(realtime_at_read - 40_000_000), 4_960_000_000);
        // A realtime clock stepped back after the arrival, or forward past boot.
        assert_eq!(read.monotonic_ns_at(realtime_at_read + 1_000_000), 5_000_000_000);
        assert_eq!(read.monotonic_ns_at(0), 0);
        assert_eq!(read.monotonic_ns_at(i128::MAX), 5_000_000_000);
    }

    #[test]
    fn without_kernel_timestamps_a_frame_is_stamped_when_read() {
        let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let dest = socket.local_addr().unwrap();
        let mut rx = NatNetReceiver::new(socket, Some(sender.local_addr().unwrap()), Duration::from_secs(5)).unwrap();
        assert!(rx.timestamp_error().is_none());
        set_receive_timestamps(&rx.socket, false).unwrap();
        sender.send_to(&frame_datagram(3), dest).unwrap();
        let before = monotonic_ns();
        let outcome = rx.receive().unwrap();
        let after = monotonic_ns();
        let Outcome::Frame { stamp_ns, stamped_on_arrival, source, frame } = outcome else {
            panic!("{outcome:?}");
        };
        assert!(!stamped_on_arrival);
        assert!((before..=after).contains(&stamp_ns), "{before} <= {stamp_ns} <= {after}");
        assert_eq!((source, frame.frame_number), (sender.local_addr().unwrap(), 3));
    }
}
