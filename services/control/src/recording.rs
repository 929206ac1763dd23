//! `--record`: each cycle's inputs and outputs published on `control/record`, for a recorder
//! to write and `quadpipe replay` to step through again. It runs after the cycle's outputs
//! are sent, so it lengthens none of the measured stages; its own time is `cycle_record`.

use iceoryx2::port::publisher::Publisher;
use quadpipe_shared::ipc::{self, Bus, IpcError, Svc};
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::record::CycleRecord;
use quadpipe_shared::{Inputs, Outputs};

pub struct Recording {
    publisher: Publisher<Svc, CycleRecord, ()>,
    /// Filled each cycle, then copied into the loaned sample (12.5 KiB: kept off the stack).
    record: Box<CycleRecord>,
    pub hist: hdrhistogram::Histogram<u64>,
    pub published: u64,
    pub errors: u64,
    /// Cycles that took more samples than a record holds (a replay stops there).
    pub incomplete: u64,
}

impl Recording {
    pub fn open(bus: &Bus) -> Result<Self, IpcError> {
        Ok(Self {
            publisher: bus.publisher(&ipc::RECORD)?,
            record: Box::default(),
            hist: crate::latency::new_histogram(),
            published: 0,
            errors: 0,
            incomplete: 0,
        })
    }

    /// Publishes cycle `seq`, which gave `step` the time `now_ns` and `inputs` and got `outputs`.
    pub fn publish(&mut self, seq: u64, now_ns: u64, inputs: &Inputs, outputs: &Outputs) {
        let start = monotonic_ns();
        let record = &mut *self.record;
        record.capture(now_ns, inputs, outputs);
        record.seq = seq;
        record.stamp_ns = start;
        if record.left_out != [0; 4] {
            self.incomplete += 1;
        }
        match ipc::publish(&self.publisher, record) {
            Ok(_) => self.published += 1,
            Err(_) => self.errors += 1,
        }
        self.hist.saturating_record((monotonic_ns() - start).max(1));
    }
}
