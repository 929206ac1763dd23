//! What an injection did, as one JSON line or one human line.

use serde::{Deserialize, Serialize};

/// Control's acknowledgement of one injected tune command (from `control/telemetry`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TuneAck {
    pub request_id: u64,
    /// PID axis the command named.
    pub axis: String,
    /// What was wrong with it: `kp_nan`, `kp_huge` or `min_above_max`.
    pub sent: String,
    /// `msg::TuneResult` code and name (`applied`, `rejected_not_finite`, ...).
    pub code: u8,
    pub result: String,
    pub rejected: bool,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct InjectReport {
    pub fault: String,
    pub instance: String,
    /// Service published on (`process` for a kill or a freeze).
    pub service: String,
    /// Samples or commands sent (processes signalled, for a kill or a freeze).
    pub published: u64,
    /// Schedule slots dropped because the injector fell behind by more than its lag budget.
    pub skipped: u64,
    /// CLOCK_MONOTONIC of the first and last action (0 when nothing was done).
    pub started_ns: u64,
    pub ended_ns: u64,
    pub rate_hz: Option<f64>,
    pub param: u32,
    /// Sequence numbers of the first and last sample published.
    pub seq_first: Option<u64>,
    pub seq_last: Option<u64>,
    /// The stop flag ended the injection early.
    pub stopped: bool,
    /// `tune-bad`: acknowledgements seen, and commands that got none.
    pub tune_acks: Vec<TuneAck>,
    pub tune_unacknowledged: u64,
    /// `kill`: the processes signalled.
    pub killed_pids: Vec<u32>,
    /// `freeze`: the processes stopped, and those of them gone (killed, by `up` perhaps) by
    /// the time they were to go on.
    pub frozen_pids: Vec<u32>,
    pub gone_when_resumed: Vec<u32>,
    /// Things that went wrong without stopping the injection (a bad tune applied, a fault
    /// command nobody received, a killed process still alive). Empty when all is well.
    pub problems: Vec<String>,
}

impl InjectReport {
    pub(crate) fn new(fault: String, instance: &str, service: &str, rate_hz: Option<f64>, param: u32) -> Self {
        Self { fault, instance: instance.to_string(), service: service.to_string(), rate_hz, param, ..Self::default() }
    }

    /// Notes one action without a sequence number (a process signalled).
    pub(crate) fn note_action(&mut self, now_ns: u64) {
        if self.published == 0 {
            self.started_ns = now_ns;
        }
        self.published += 1;
        self.ended_ns = now_ns;
    }

    /// Notes one published sample.
    pub(crate) fn note_published(&mut self, now_ns: u64, seq: u64) {
        if self.published == 0 {
            self.seq_first = Some(seq);
        }
        self.note_action(now_ns);
        self.seq_last = Some(seq);
    }

    /// True when nothing in [`InjectReport::problems`] went wrong.
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self)
            .unwrap_or_else(|e| serde_json::json!({ "fault": self.fault, "error": e.to_string() }))
    }

    /// One line for people.
    pub fn summary_line(&self) -> String {
        let seconds = self.ended_ns.saturating_sub(self.started_ns) as f64 * 1e-9;
        let what = if self.service == "process" {
            format!("{} process(es) signalled", self.published)
        } else {
            format!("{} published on {}", self.published, self.service)
        };
        let mut line = format!("{}: {what} (instance {}) over {seconds:.3} s", self.fault, self.instance);
        if self.skipped > 0 {
            line.push_str(&format!(", {} slots skipped (fell behind)", self.skipped));
        }
        if !self.tune_acks.is_empty() || self.tune_unacknowledged > 0 {
            let rejected = self.tune_acks.iter().filter(|a| a.rejected).count();
            line.push_str(&format!(
                ", {rejected}/{} acknowledged commands rejected, {} unacknowledged",
                self.tune_acks.len(),
                self.tune_unacknowledged
            ));
        }
        if !self.killed_pids.is_empty() {
            let pids: Vec<String> = self.killed_pids.iter().map(u32::to_string).collect();
            line.push_str(&format!(", killed pid {}", pids.join(", ")));
        }
        if !self.frozen_pids.is_empty() {
            let pids: Vec<String> = self.frozen_pids.iter().map(u32::to_string).collect();
            line.push_str(&format!(", froze pid {}", pids.join(", ")));
        }
        if !self.gone_when_resumed.is_empty() {
            let pids: Vec<String> = self.gone_when_resumed.iter().map(u32::to_string).collect();
            line.push_str(&format!(" (pid {} gone before it was resumed)", pids.join(", ")));
        }
        if self.stopped {
            line.push_str(", stopped early");
        }
        for p in &self.problems {
            line.push_str(&format!("; PROBLEM: {p}"));
        }
        line
    }
}
