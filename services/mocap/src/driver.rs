//! The driver loop: NatNet frames from the configured server → `mocap/pose` samples.

use crate::ahead::FrameClock;
use crate::order::{FrameOrder, Verdict};
use crate::receiver::{frame_number, NatNetReceiver, Outcome, RejectReason, WorldBodies};
use quadpipe_shared::config::MocapConfig;
use quadpipe_shared::devices::{pose_sample, role_ids};
use quadpipe_shared::ipc::{self, Bus, IpcError, Loan, Svc};
use quadpipe_shared::msg::PoseSample;
use quadpipe_shared::process::RateLimit;
use quadpipe_shared::process::{monotonic_ns, stopping};
use quadpipe_shared::proto::natnet::NatNetError;
use quadpipe_shared::stderr_line;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// How long one receive waits, so a shutdown request is noticed promptly.
pub const RECEIVE_TIMEOUT: Duration = Duration::from_millis(50);
/// At most one report per reason per this interval.
const LOG_INTERVAL_NS: u64 = 1_000_000_000;

/// What the driver needs to know, resolved from config and command line.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub listen: SocketAddr,
    /// The only address datagrams are accepted from.
    pub server: SocketAddr,
    pub up_axis_is_y: bool,
    /// Rigid-body ids of quad, pickup, dropoff.
    pub ids: [u32; 3],
    /// How long before the next frame is due its pose sample is loaned (0: when it arrives).
    pub loan_ahead_ns: u64,
    /// SCHED_FIFO priority asked for when serving (None: normal scheduling).
    pub fifo_priority: Option<i32>,
}

impl Settings {
    /// From `[mocap]`, whose addresses the config loader already checked.
    pub fn from_config(cfg: &MocapConfig) -> Result<Self, DriverError> {
        Ok(Settings {
            listen: parse_addr("mocap.listen", &cfg.listen)?,
            server: parse_source_addr("mocap.server", &cfg.server)?,
            up_axis_is_y: cfg.up_axis == "y",
            ids: role_ids(cfg),
            loan_ahead_ns: quadpipe_shared::s_to_ns(cfg.loan_ahead_us * 1e-6),
            fifo_priority: (cfg.priority > 0).then_some(cfg.priority),
        })
    }
}

pub fn parse_addr(what: &str, text: &str) -> Result<SocketAddr, DriverError> {
    quadpipe_shared::values::socket_address(text).map_err(|e| DriverError::Usage(format!("{what} {e}")))
}

/// [`parse_addr`] for the address frames come from: one a sender can have.
pub fn parse_source_addr(what: &str, text: &str) -> Result<SocketAddr, DriverError> {
    quadpipe_shared::values::source_address(text).map_err(|e| DriverError::Usage(format!("{what} {e}")))
}

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("{0}")]
    Usage(String),
    #[error("cannot bind UDP {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("UDP socket on {addr}: {source}")]
    Socket { addr: String, source: std::io::Error },
    #[error("{0}")]
    Ipc(#[from] IpcError),
}

/// Binds the listening socket (unicast).
pub fn bind(listen: SocketAddr) -> Result<UdpSocket, DriverError> {
    UdpSocket::bind(listen).map_err(|source| DriverError::Bind { addr: listen, source })
}

/// Counts since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Stats {
    /// Frames of data from the server that decoded.
    pub frames: u64,
    pub published: u64,
    /// Of `frames`, dropped for repeating the frame number of the last one taken.
    pub duplicate_frames: u64,
    /// Of `frames`, dropped for a frame number older than the last one taken.
    pub out_of_order_frames: u64,
    /// Frame numbers going back that were taken as the server restarting (`order::Verdict`).
    pub server_restarts: u64,
    /// Frame numbers skipped between frames taken: frames the server sent that never arrived.
    pub missed_frames: u64,
    /// Of `frames`, stamped when read because the kernel gave no arrival time.
    pub stamped_at_read: u64,
    pub rejected_wrong_source: u64,
    pub rejected_malformed: u64,
    pub rejected_other_message: u64,
    /// Frames whose rigid bodies decoded but whose later sections did not (still published).
    pub suffix_errors: u64,
    pub publish_errors: u64,
    /// Of `published`, those sent in a sample loaned before their frame arrived.
    pub published_loaned_ahead: u64,
}

impl Stats {
    pub fn rejected(&self, reason: RejectReason) -> u64 {
        match reason {
            RejectReason::WrongSource => self.rejected_wrong_source,
            RejectReason::Malformed => self.rejected_malformed,
            RejectReason::OtherMessage => self.rejected_other_message,
        }
    }

    fn count_rejected(&mut self, reason: RejectReason) {
        let slot = match reason {
            RejectReason::WrongSource => &mut self.rejected_wrong_source,
            RejectReason::Malformed => &mut self.rejected_malformed,
            RejectReason::OtherMessage => &mut self.rejected_other_message,
        };
        *slot += 1;
    }
}

/// One log limiter per reason of [`RejectReason::ALL`], plus publishing and socket errors.
struct Logs {
    rejected: [RateLimit; 3],
    suffix: RateLimit,
    publish: RateLimit,
    socket: RateLimit,
    dropped: RateLimit,
    restart: RateLimit,
    /// Frames stamped when read are reported once.
    stamped_at_read: bool,
}

impl Logs {
    fn new() -> Self {
        let r = RateLimit::new(LOG_INTERVAL_NS);
        Logs { rejected: [r; 3], suffix: r, publish: r, socket: r, dropped: r, restart: r, stamped_at_read: false }
    }
}

pub struct MocapDriver {
    rx: NatNetReceiver,
    /// The next pose sample, loaned ahead (dropped before the publisher it came from).
    loan: Option<Loan<PoseSample>>,
    /// The `FrameClock::loan_at` that `loan` was taken for.
    loaned_for: Option<u64>,
    clock: FrameClock,
    order: FrameOrder,
    publisher: iceoryx2::port::publisher::Publisher<Svc, PoseSample, ()>,
    settings: Settings,
    seq: u64,
    stats: Stats,
    logs: Logs,
}

impl MocapDriver {
    /// Takes the bound socket and creates the `mocap/pose` publisher: after this the driver
    /// is serving (the binary prints READY).
    pub fn new(settings: &Settings, socket: UdpSocket, bus: &Bus) -> Result<Self, DriverError> {
        let rx = NatNetReceiver::new(socket, Some(settings.server), RECEIVE_TIMEOUT)
            .map_err(|source| DriverError::Socket { addr: settings.listen.to_string(), source })?;
        Ok(MocapDriver {
            rx,
            loan: None,
            loaned_for: None,
            clock: FrameClock::new(settings.loan_ahead_ns),
            order: FrameOrder::new(),
            publisher: bus.publisher(&ipc::POSE)?,
            settings: settings.clone(),
            seq: 0,
            stats: Stats::default(),
            logs: Logs::new(),
        })
    }

    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Serves until `stop` is set; returns the counts. Asks for SCHED_FIFO for the calling
    /// thread first, when configured.
    pub fn run(&mut self, stop: &AtomicBool) -> Stats {
        if let Some(priority) = self.settings.fifo_priority {
            if let Err(e) = quadpipe_shared::process::sched_fifo(priority) {
                stderr_line!(
                    "quadpipe-mocap: SCHED_FIFO priority {priority} not permitted ({e}); running with normal scheduling, so loans ahead and frames may be taken late — run as root, grant CAP_SYS_NICE, or set mocap.priority = 0"
                );
            }
        }
        let mut watchdog = quadpipe_shared::process::WatchdogFeeder::from_env();
        while !stopping(stop) {
            self.poll_once();
            watchdog.feed(monotonic_ns());
        }
        self.stats
    }

    /// One wait (up to [`RECEIVE_TIMEOUT`]) and whatever it calls for: the loan ahead of the
    /// next frame when that is due first, else a receive.
    pub fn poll_once(&mut self) {
        if !self.loan_ahead() {
            return;
        }
        match self.rx.receive() {
            Ok(outcome) => self.handle(&outcome),
            Err(e) => {
                if let Some(held) = self.logs.socket.allow(monotonic_ns()) {
                    stderr_line!(
                        "quadpipe-mocap: receive on {} failed: {e} ({held} more not shown)",
                        self.settings.listen
                    );
                }
                // A failing socket returns at once; do not spin on it.
                std::thread::sleep(RECEIVE_TIMEOUT);
            }
        }
    }

    /// Loans the next frame's sample once its loan time has come, waiting for that unless a
    /// datagram arrives first. False when it woke with neither (come back).
    fn loan_ahead(&mut self) -> bool {
        let now = monotonic_ns();
        let Some(at) = self.clock.loan_at(now) else { return true };
        if self.loaned_for == Some(at) {
            return true;
        }
        if now < at {
            let wait_ns = (at - now).min(RECEIVE_TIMEOUT.as_nanos() as u64);
            match self.rx.wait_readable(wait_ns) {
                Ok(false) if monotonic_ns() >= at => {}
                Ok(false) => return false,
                // A datagram first (or a failing socket, which the receive reports).
                Ok(true) | Err(_) => return true,
            }
        }
        // A loan taken for a frame that never came has gone cold again: a fresh one.
        self.loan = None;
        self.loan = self.publisher.loan_uninit().ok();
        self.loaned_for = Some(at);
        true
    }

    /// Publishes a frame, or counts and reports a rejection. Allocates nothing.
    pub fn handle(&mut self, outcome: &Outcome) {
        match outcome {
            Outcome::Idle => {}
            Outcome::Frame { stamp_ns, stamped_on_arrival, frame, .. } => {
                self.stats.frames += 1;
                if !stamped_on_arrival {
                    self.stats.stamped_at_read += 1;
                    self.report_stamped_at_read();
                }
                if !self.take_in_order(frame.frame_number) {
                    return;
                }
                self.clock.on_frame(*stamp_ns);
                if let Err(e) = frame.suffix {
                    self.stats.suffix_errors += 1;
                    self.report_suffix(*stamp_ns, &e);
                }
                let bodies = WorldBodies::from_frame(frame, self.settings.up_axis_is_y);
                let sample =
                    pose_sample(frame_number(frame), *stamp_ns, self.seq + 1, bodies.as_slice(), self.settings.ids);
                self.publish(&sample);
            }
            Outcome::Rejected { source, reason, error } => {
                self.stats.count_rejected(*reason);
                self.report_rejection(*source, *reason, error.as_ref());
            }
        }
    }

    /// Whether a frame with this frame number is newer than the last one taken (or the server
    /// restarted); counts and reports those dropped.
    fn take_in_order(&mut self, frame_number: i32) -> bool {
        let last = self.order.last();
        let verdict = self.order.take(frame_number);
        match verdict {
            Verdict::Next { missed } => {
                self.stats.missed_frames = self.stats.missed_frames.saturating_add(missed);
                return true;
            }
            Verdict::Restart { from } => {
                self.stats.server_restarts += 1;
                if let Some(held) = self.logs.restart.allow(monotonic_ns()) {
                    stderr_line!(
                        "quadpipe-mocap: NatNet frame number went back from {from} to {frame_number}: taken as the server restarting ({} so far, {held} not shown)",
                        self.stats.server_restarts
                    );
                }
                return true;
            }
            Verdict::Duplicate => self.stats.duplicate_frames += 1,
            Verdict::OutOfOrder => self.stats.out_of_order_frames += 1,
        }
        if let Some(held) = self.logs.dropped.allow(monotonic_ns()) {
            stderr_line!(
                "quadpipe-mocap: dropped NatNet frame {frame_number}: not newer than frame {} ({} duplicate and {} out of order so far, {held} not shown)",
                last.unwrap_or_default(),
                self.stats.duplicate_frames,
                self.stats.out_of_order_frames
            );
        }
        false
    }

    fn report_stamped_at_read(&mut self) {
        if std::mem::replace(&mut self.logs.stamped_at_read, true) {
            return;
        }
        let why = match self.rx.timestamp_error() {
            Some(e) => format!("SO_TIMESTAMPNS could not be set: {e}"),
            None => "the kernel gave a datagram no receive timestamp".to_string(),
        };
        stderr_line!(
            "quadpipe-mocap: warning: {why}; frames are stamped when read, so a driver held up makes poses look younger than they are (counted in stamped_at_read; reported once)"
        );
    }

    fn publish(&mut self, sample: &PoseSample) {
        let loan = self.loan.take();
        let loaned_ahead = loan.is_some();
        match ipc::publish_loaned(&self.publisher, loan, sample) {
            Ok(_) => {
                self.seq = sample.seq;
                self.stats.published += 1;
                self.stats.published_loaned_ahead += u64::from(loaned_ahead);
            }
            Err(e) => {
                self.stats.publish_errors += 1;
                if let Some(held) = self.logs.publish.allow(monotonic_ns()) {
                    stderr_line!("quadpipe-mocap: publishing mocap/pose failed: {e} ({held} more not shown)");
                }
            }
        }
    }

    fn report_rejection(&mut self, source: SocketAddr, reason: RejectReason, error: Option<&NatNetError>) {
        let index = RejectReason::ALL.iter().position(|r| *r == reason).unwrap_or(0);
        let Some(limit) = self.logs.rejected.get_mut(index) else {
            return;
        };
        let Some(held) = limit.allow(monotonic_ns()) else {
            return;
        };
        let total = self.stats.rejected(reason);
        match (reason, error) {
            (RejectReason::WrongSource, _) => stderr_line!(
                "quadpipe-mocap: ignored a datagram from {source}: only {} is accepted ({total} so far, {held} not shown)",
                self.settings.server
            ),
            (_, Some(e)) => stderr_line!(
                "quadpipe-mocap: ignored a {} datagram from {source}: {e} ({total} so far, {held} not shown)",
                reason.name()
            ),
            (_, None) => stderr_line!(
                "quadpipe-mocap: ignored a {} datagram from {source} ({total} so far, {held} not shown)",
                reason.name()
            ),
        }
    }

    fn report_suffix(&mut self, now_ns: u64, error: &NatNetError) {
        if let Some(held) = self.logs.suffix.allow(now_ns) {
            stderr_line!(
                "quadpipe-mocap: frame tail after the rigid bodies is malformed ({error}); rigid bodies used ({} so far, {held} not shown)",
                self.stats.suffix_errors
            );
        }
    }
}
