//! `--record`: each cycle's inputs and outputs published on `control/record`, for a recorder
//! to write and `quadpipe replay` to step through again. It runs after the cycle's outputs
//! are sent, so it lengthens none of the measured stages; its own time is `cycle_record`.
//! Once a second of cycles it also sends a keyframe of the flight core's state on
//! `control/keyframe`, so that a recorder that joins a flight under way can be replayed from it.
//! Before the first cycle it sends the configuration's texts on `control/config`, kept as
//! history, so that a recorder records the configuration control flies.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use quadpipe_shared::config::{ConfigSample, ConfigTexts};
use quadpipe_shared::ipc::{self, Bus, IpcError, Svc};
use quadpipe_shared::keyframe::{self, Keyframe};
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::record::CycleRecord;
use quadpipe_shared::{Config, Inputs, Pipeline};

pub struct Recording {
    publisher: Publisher<Svc, CycleRecord, ()>,
    /// Filled each cycle, then copied into the loaned sample (12.5 KiB: kept off the stack).
    record: Box<CycleRecord>,
    keyframe_publisher: Publisher<Svc, Keyframe, ()>,
    /// Holds the configuration sent before the first cycle, for recorders that come later.
    config_publisher: Option<Publisher<Svc, ConfigSample, ()>>,
    /// Why the configuration was not sent (a recorder then records the one it was given).
    pub config_not_sent: Option<String>,
    keyframe: Box<Keyframe>,
    keyframe_every: u64,
    pub keyframes: u64,
    /// Keyframes not sent: the state did not fit, or the publish failed.
    pub keyframe_errors: u64,
    /// Time to take and send each keyframe (also in `hist`, in its cycle's time).
    pub keyframe_hist: hdrhistogram::Histogram<u64>,
    /// Bytes of state in the last keyframe.
    pub keyframe_bytes: u64,
    pub hist: hdrhistogram::Histogram<u64>,
    pub published: u64,
    pub errors: u64,
    /// Cycles that took more samples than a record holds (a replay stops there).
    pub incomplete: u64,
}

impl Recording {
    /// For a control whose flight core is built from `cfg`.
    pub fn open(bus: &Bus, cfg: &Config) -> Result<Self, IpcError> {
        let config_publisher = bus.publisher(&ipc::CONFIG)?;
        let config_not_sent = send_config(&config_publisher, cfg).err();
        Ok(Self {
            publisher: bus.publisher(&ipc::RECORD)?,
            record: Box::default(),
            keyframe_publisher: bus.publisher(&ipc::KEYFRAME)?,
            config_publisher: config_not_sent.is_none().then_some(config_publisher),
            config_not_sent,
            keyframe: Keyframe::of_core_built_from(cfg),
            keyframe_every: keyframe::keyframe_every_cycles(cfg.control_loop.rate_hz),
            keyframes: 0,
            keyframe_errors: 0,
            keyframe_hist: crate::latency::new_histogram(),
            keyframe_bytes: 0,
            hist: crate::latency::new_histogram(),
            published: 0,
            errors: 0,
            incomplete: 0,
        })
    }

    /// Publishes cycle `seq`, which gave `step` the time `now_ns` and `inputs` and left `pipeline`
    /// as it is (with its outputs); every `keyframe_every` cycles, `pipeline`'s keyframe too.
    pub fn publish(&mut self, seq: u64, now_ns: u64, inputs: &Inputs, pipeline: &Pipeline) {
        let start = monotonic_ns();
        let record = &mut *self.record;
        record.capture(now_ns, inputs, pipeline.outputs());
        record.seq = seq;
        record.stamp_ns = start;
        if record.left_out != [0; 4] {
            self.incomplete += 1;
        }
        // Hands a recorder subscribed since the last cycle the configuration before this
        // record, so a recorder with records and no configuration knows control sent none.
        if let Some(config) = &self.config_publisher {
            let _ = config.update_connections();
        }
        match ipc::publish(&self.publisher, record) {
            Ok(_) => self.published += 1,
            Err(_) => self.errors += 1,
        }
        if keyframe::due_after(seq, self.keyframe_every) {
            self.publish_keyframe(seq, pipeline);
        }
        self.hist.saturating_record((monotonic_ns() - start).max(1));
    }

    fn publish_keyframe(&mut self, seq: u64, pipeline: &Pipeline) {
        let keyframe = &mut *self.keyframe;
        let start = monotonic_ns();
        keyframe.stamp_ns = start;
        let sent = keyframe.capture(seq, pipeline).is_ok() && ipc::publish(&self.keyframe_publisher, keyframe).is_ok();
        if sent {
            self.keyframes += 1;
            self.keyframe_bytes = keyframe.len;
        } else {
            self.keyframe_errors += 1;
        }
        self.keyframe_hist.saturating_record((monotonic_ns() - start).max(1));
    }
}

/// Sends the texts `cfg` was loaded from on `control/config`, or says why not.
fn send_config(publisher: &Publisher<Svc, ConfigSample, ()>, cfg: &Config) -> Result<(), String> {
    let mut sample = ConfigSample::of(&ConfigTexts::of(cfg)?)?;
    sample.stamp_ns = monotonic_ns();
    ipc::publish(publisher, &sample).map(|_| ()).map_err(|e| format!("sending {}: {e}", ipc::CONFIG.name))
}
