//! The driver loop: the satellite's serial bytes → `rc/input` samples, one per complete
//! cycle of channels (the newest, when a late read completes several).

use crate::assemble::{Assembler, AssemblyStats};
use quadpipe_shared::config::RcConfig;
use quadpipe_shared::devices::rc_sample;
use quadpipe_shared::ipc::{self, Bus, IpcError, Svc};
use quadpipe_shared::msg::{RcSample, RC_CHANNELS};
use quadpipe_shared::process::RateLimit;
use quadpipe_shared::process::{monotonic_ns, stopping};
use quadpipe_shared::proto::spektrum::Resolution;
use quadpipe_shared::reconnect::{LineStats, Reconnect};
use quadpipe_shared::stderr_line;
use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits, TTYPort};
use std::io::{self, Read};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// How long one read waits, so a shutdown request is noticed promptly. Far longer than a
/// frame takes to arrive, far shorter than the inter-frame gap matters to it: a read returns
/// as soon as bytes are there.
pub const READ_TIMEOUT: Duration = Duration::from_millis(20);
const LOG_INTERVAL_NS: u64 = 1_000_000_000;
/// Bytes taken per read; a late read catches up on several frames at once (and publishes the
/// newest cycle among them).
const READ_CHUNK: usize = 256;

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("cannot open serial port {path}: {source}")]
    Open { path: String, source: serialport::Error },
    #[error("{0}")]
    DeviceMissing(#[from] quadpipe_shared::device_wait::DeviceWaitError),
    #[error("{0}")]
    Ipc(#[from] IpcError),
}

/// Opens the receiver's port: 8N1 at `baud` (115200 for a satellite), input flushed so that
/// alignment starts clean.
pub fn open(path: &str, baud: u32) -> Result<TTYPort, DriverError> {
    let error = |source| DriverError::Open { path: path.to_string(), source };
    let port = serialport::new(path, baud)
        .data_bits(DataBits::Eight)
        .parity(Parity::None)
        .stop_bits(StopBits::One)
        .flow_control(FlowControl::None)
        .timeout(READ_TIMEOUT)
        .open_native()
        .map_err(error)?;
    port.clear(ClearBuffer::Input).map_err(error)?;
    Ok(port)
}

pub fn resolution(cfg: &RcConfig) -> Resolution {
    if cfg.resolution == 1024 {
        Resolution::Bits10
    } else {
        Resolution::Bits11
    }
}

/// Counts since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Stats {
    #[serde(flatten)]
    pub assembly: AssemblyStats,
    pub published: u64,
    pub publish_errors: u64,
    pub read_errors: u64,
    /// Failures of the serial line and its reopens.
    pub line: LineStats,
}

struct Publishing {
    publisher: iceoryx2::port::publisher::Publisher<Svc, RcSample, ()>,
    cfg: RcConfig,
    seq: u64,
    published: u64,
    errors: u64,
    log: RateLimit,
}

impl Publishing {
    fn publish(&mut self, channels: [u16; RC_CHANNELS], stamp_ns: u64) {
        let sample = rc_sample(channels, stamp_ns, self.seq + 1, false, &self.cfg);
        match ipc::publish(&self.publisher, &sample) {
            Ok(_) => {
                self.seq += 1;
                self.published += 1;
            }
            Err(e) => {
                self.errors += 1;
                if let Some(held) = self.log.allow(stamp_ns) {
                    stderr_line!("quadpipe-rc: publishing rc/input failed: {e} ({held} more not shown)");
                }
            }
        }
    }
}

pub struct RcDriver {
    /// `None` while the line is down and being reopened.
    port: Option<TTYPort>,
    baud: u32,
    line: Reconnect,
    assembler: Assembler,
    out: Publishing,
    buf: [u8; READ_CHUNK],
    read_errors: u64,
    rejected_log: RateLimit,
    rejected_reported: u64,
}

impl RcDriver {
    /// Takes the opened port and creates the `rc/input` publisher: after this the driver is
    /// serving (the binary prints READY). A line that fails later is reopened under the
    /// port's path (see [`quadpipe_shared::reconnect`]).
    pub fn new(cfg: &RcConfig, port: TTYPort, bus: &Bus) -> Result<Self, DriverError> {
        let required = [
            cfg.thrust_channel,
            cfg.roll_channel,
            cfg.pitch_channel,
            cfg.yaw_channel,
            cfg.mode_channel,
            cfg.event_channel,
        ];
        let mut assembler = Assembler::new(resolution(cfg), &required);
        assembler.quiet_since(monotonic_ns());
        let path = port.name().unwrap_or_default();
        Ok(RcDriver {
            port: Some(port),
            baud: cfg.baud,
            line: Reconnect::new("quadpipe-rc", path),
            assembler,
            out: Publishing {
                publisher: bus.publisher(&ipc::RC)?,
                cfg: cfg.clone(),
                seq: 0,
                published: 0,
                errors: 0,
                log: RateLimit::new(LOG_INTERVAL_NS),
            },
            buf: [0; READ_CHUNK],
            read_errors: 0,
            rejected_log: RateLimit::new(LOG_INTERVAL_NS),
            rejected_reported: 0,
        })
    }

    pub fn stats(&self) -> Stats {
        Stats {
            assembly: self.assembler.stats(),
            published: self.out.published,
            publish_errors: self.out.errors,
            read_errors: self.read_errors,
            line: self.line.stats(),
        }
    }

    /// Serves until `stop` is set; returns the counts.
    pub fn run(&mut self, stop: &AtomicBool) -> Stats {
        let mut watchdog = quadpipe_shared::process::WatchdogFeeder::from_env();
        while !stopping(stop) {
            self.poll_once();
            watchdog.feed(monotonic_ns());
        }
        self.stats()
    }

    /// One read (waits up to [`READ_TIMEOUT`]) and the samples it completes; with the line
    /// down, a reopen when one is due.
    pub fn poll_once(&mut self) {
        let Some(port) = self.port.as_mut() else {
            self.reopen();
            return;
        };
        match port.read(&mut self.buf) {
            Ok(n) => {
                let now_ns = monotonic_ns();
                let bytes = self.buf.get(..n).unwrap_or(&[]);
                // One stamp per read: of the cycles it completes only the newest goes out, so
                // that control never takes an older one as the newest.
                if let Some(channels) = self.assembler.push_read(now_ns, bytes) {
                    self.out.publish(channels, now_ns);
                }
                self.report_rejected(now_ns);
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => {
                self.read_errors += 1;
                self.port = None;
                self.line.failed(monotonic_ns(), &e);
            }
        }
    }

    fn reopen(&mut self) {
        let baud = self.baud;
        self.port = self.line.reopen(monotonic_ns(), |path| open(path, baud));
        if self.port.is_some() {
            // Whatever arrived before the outage belongs to no frame that can be finished.
            self.assembler.quiet_since(monotonic_ns());
        } else {
            std::thread::sleep(READ_TIMEOUT);
        }
    }

    fn report_rejected(&mut self, now_ns: u64) {
        let rejected = self.assembler.stats().rejected_frames;
        if rejected == self.rejected_reported {
            return;
        }
        if self.rejected_log.allow(now_ns).is_some() {
            stderr_line!(
                "quadpipe-rc: dropped {} frame(s) that did not decode or were cut short ({rejected} in all); resynchronising on the next gap",
                rejected - self.rejected_reported
            );
            self.rejected_reported = rejected;
        }
    }
}
