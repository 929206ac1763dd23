//! Receiving NatNet frames of data on a UDP socket: the source filter, the decoder and the
//! conversion to the world frame, shared by the driver and `quadpipe mocap probe`.
//!
//! One receive buffer is allocated when the receiver is made; a datagram is decoded in place
//! into a fixed-size frame, so receiving allocates nothing.

use quadpipe_shared::devices::BodyReading;
use quadpipe_shared::poll;
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::proto::natnet::{motive_to_world, parse_frame, Frame, NatNetError, MAX_RIGID_BODIES};
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

/// Largest UDP payload; NatNet frames are far smaller, so a datagram is never cut short.
const RECEIVE_BUFFER_LEN: usize = 65_536;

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
    /// A decoded frame of data from the server, stamped when `recv_from` returned.
    Frame { stamp_ns: u64, source: SocketAddr, frame: Frame },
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
    server: Option<SocketAddr>,
}

impl NatNetReceiver {
    /// Receives on `socket`, waiting at most `timeout` per call to [`NatNetReceiver::receive`].
    /// With `server`, only datagrams from that exact address (IP and port) are decoded.
    pub fn new(socket: UdpSocket, server: Option<SocketAddr>, timeout: Duration) -> io::Result<Self> {
        socket.set_nonblocking(false)?;
        socket.set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        Ok(NatNetReceiver { socket, buf: vec![0u8; RECEIVE_BUFFER_LEN].into_boxed_slice(), server })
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
        let (len, source) = match self.socket.recv_from(&mut self.buf) {
            Ok(got) => got,
            Err(e) if is_timeout(&e) => return Ok(Outcome::Idle),
            Err(e) => return Err(e),
        };
        let stamp_ns = monotonic_ns();
        if self.server.is_some_and(|server| server != source) {
            return Ok(Outcome::Rejected { source, reason: RejectReason::WrongSource, error: None });
        }
        let datagram = self.buf.get(..len).unwrap_or(&[]);
        Ok(match parse_frame(datagram) {
            Ok(frame) => Outcome::Frame { stamp_ns, source, frame },
            Err(NatNetError::NotFrameOfData { id }) if is_natnet_message(id) => Outcome::Rejected {
                source,
                reason: RejectReason::OtherMessage,
                error: Some(NatNetError::NotFrameOfData { id }),
            },
            Err(error) => Outcome::Rejected { source, reason: RejectReason::Malformed, error: Some(error) },
        })
    }
}

/// A `recv_from` that ran into its read timeout.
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
