//! The recorder `up --record FILE` runs beside the flight: a thread of its own (on `up`'s CPUs,
//! never control's) that subscribes to `control/record` before control starts, so that the file
//! begins at control's first cycle, and writes each record as it comes. It drains in batches
//! every few milliseconds rather than being woken per cycle: a wake-up would cost the control
//! loop a notification each cycle, and the topic's buffer holds a second of cycles.

use super::flight_file::{ConfigTexts, FlightWriter};
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::Config;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

const DRAIN_EVERY: Duration = Duration::from_millis(5);
/// The recorder must be subscribed within this.
const READY_TIMEOUT: Duration = Duration::from_secs(10);

/// What a recording holds, for `up`'s summary.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordReport {
    pub path: PathBuf,
    pub records: u64,
    pub first_seq: Option<u64>,
    /// Records control sent that never reached the file (sequence gaps).
    pub lost: u64,
    /// Records of cycles that took more samples than a record holds.
    pub incomplete: u64,
    /// Failed receives (the first is in `error` when nothing else failed).
    pub receive_errors: u64,
    pub bytes: u64,
    /// The first failure; a write failure ends the writing (the file is then short).
    pub error: Option<String>,
    write_failed: bool,
}

impl RecordReport {
    pub fn to_json(&self) -> Value {
        json!({
            "file": self.path.display().to_string(),
            "records": self.records,
            "first_seq": self.first_seq,
            "lost": self.lost,
            "incomplete": self.incomplete,
            "receive_errors": self.receive_errors,
            "bytes": self.bytes,
            "error": self.error,
            "replayable": !self.write_failed && self.lost == 0 && self.incomplete == 0 && self.first_seq == Some(0),
        })
    }
}

pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<RecordReport>,
}

impl Recorder {
    /// Creates `path`, subscribes to `control/record` on `instance` and returns once subscribed.
    pub fn start(instance: &str, path: &Path, cfg: &Config) -> Result<Self, String> {
        let texts = ConfigTexts::of(cfg)?;
        let writer = FlightWriter::create(path, &texts)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let instance = instance.to_string();
        let thread_stop = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || record(&instance, writer, &thread_stop, ready_tx))
            .map_err(|e| format!("cannot start the recorder thread: {e}"))?;
        let failed = match ready_rx.recv_timeout(READY_TIMEOUT) {
            Ok(Ok(())) => return Ok(Self { stop, thread }),
            Ok(Err(e)) => {
                let _ = thread.join();
                format!("recorder: {e}")
            }
            Err(_) => {
                stop.store(true, Ordering::Relaxed);
                format!("recorder: not subscribed to {} within {READY_TIMEOUT:?}", ipc::RECORD.name)
            }
        };
        // Nothing was recorded: leave no file that looks like a recording.
        let _ = std::fs::remove_file(path);
        Err(failed)
    }

    /// Takes what is left (call it once control has exited), closes the file.
    pub fn finish(self) -> RecordReport {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .unwrap_or_else(|_| RecordReport { error: Some("the recorder panicked".into()), ..Default::default() })
    }
}

fn record(
    instance: &str,
    mut writer: FlightWriter,
    stop: &AtomicBool,
    ready: mpsc::Sender<Result<(), String>>,
) -> RecordReport {
    let mut report = RecordReport { path: writer.path.clone(), ..Default::default() };
    let opened = Bus::open(instance, "quadpipe-record")
        .and_then(|bus| bus.subscriber(&ipc::RECORD).map(|s| (bus, s)))
        .map_err(|e| e.to_string());
    let (_bus, subscriber) = match opened {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e.clone()));
            report.error = Some(e);
            return report;
        }
    };
    let mut next_seq = None;
    let mut last_drain = false;
    loop {
        // The stop is looked at before draining, so the last drain comes after it.
        if stop.load(Ordering::Relaxed) {
            last_drain = true;
        }
        loop {
            let sample = match subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    report.receive_errors += 1;
                    report.error.get_or_insert(format!("receiving from {}: {e:?}", ipc::RECORD.name));
                    break;
                }
            };
            let rec = sample.payload();
            report.first_seq.get_or_insert(rec.seq);
            if let Some(expected) = next_seq {
                report.lost += rec.seq.saturating_sub(expected);
            }
            next_seq = Some(rec.seq + 1);
            report.records += 1;
            if rec.left_out != [0; 4] {
                report.incomplete += 1;
            }
            if !report.write_failed {
                if let Err(e) = writer.write(rec) {
                    report.write_failed = true;
                    report.error.get_or_insert(e);
                }
            }
        }
        if last_drain {
            break;
        }
        std::thread::sleep(DRAIN_EVERY);
    }
    let path = writer.path.clone();
    if let Err(e) = writer.finish() {
        report.write_failed = true;
        report.error.get_or_insert(e);
    }
    report.bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    report
}
