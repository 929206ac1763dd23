//! The iceoryx2 services of SPEC §3, defined once: names, payload types and QoS, and the few
//! calls every process makes (open the bus, publish in place, drain a subscriber).
//!
//! Every run has an *instance* name (default `main`, or `$QUADPIPE_INSTANCE`). The instance is
//! the iceoryx2 file prefix, so two runs on one machine (parallel tests, say) never share a
//! service, and everything a run leaves in shared memory can be found and checked by name.

use crate::config::ConfigSample;
use crate::keyframe::Keyframe;
use crate::msg::{
    FaultCommand, FcOutput, PoseSample, PwmCommand, RcSample, ServoGoal, ServoStatus, SimTruth, Stamped, Telemetry,
    TuneAnswer, TuneCommand,
};
use crate::newest::NewestSamples;
use crate::record::CycleRecord;
use crate::stderr_line;
use core::marker::PhantomData;
use iceoryx2::config::Config as IoxConfig;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::{Node, NodeBuilder, NodeState, NodeView};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use std::fmt::Debug;
use std::time::Duration;

mod segment_lock;
pub use segment_lock::{SegmentLock, LOCK_PATH as SEGMENT_LOCK_PATH, LOCK_WAIT};

/// The iceoryx2 service flavour every process uses: inter-process, single-threaded ports.
pub type Svc = ipc::Service;
/// A subscriber of one topic, as [`Bus::subscriber`] opens it.
pub type TopicSubscriber<T> = Subscriber<Svc, T, ()>;

/// Environment variable naming the instance.
pub const INSTANCE_ENV: &str = "QUADPIPE_INSTANCE";
pub const DEFAULT_INSTANCE: &str = "main";

/// What a topic can carry: a `#[repr(C)]` message iceoryx2 can move without copying.
pub trait Payload: ZeroCopySend + Debug + Copy + 'static {}
impl<T: ZeroCopySend + Debug + Copy + 'static> Payload for T {}

/// A publish-subscribe service: its name, payload and QoS.
#[derive(Debug)]
pub struct Topic<T> {
    pub name: &'static str,
    /// Samples a subscriber buffers; the oldest is overwritten when full (safe overflow), so a
    /// flood can never block a publisher or grow memory.
    pub buffer: usize,
    /// Samples a late-joining subscriber receives on connecting.
    pub history: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    _payload: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    const fn new(name: &'static str, buffer: usize, history: usize) -> Self {
        Self { name, buffer, history, max_publishers: 16, max_subscribers: 16, _payload: PhantomData }
    }

    const fn with_ports(self, max_publishers: usize, max_subscribers: usize) -> Self {
        Self { max_publishers, max_subscribers, ..self }
    }
}

/// 120 Hz from the mocap driver; the buffer holds 25 ms of a 10 kHz flood, so that a stalled
/// cycle does not let a flood overwrite real samples before they are read.
pub const POSE: Topic<PoseSample> = Topic::new("mocap/pose", 256, 1);
pub const RC: Topic<RcSample> = Topic::new("rc/input", 16, 1);
pub const SERVO_STATUS: Topic<ServoStatus> = Topic::new("servo/status", 16, 1);
pub const PWM: Topic<PwmCommand> = Topic::new("control/pwm", 16, 1);
pub const SERVO_GOAL: Topic<ServoGoal> = Topic::new("control/servo_goal", 16, 1);
pub const TELEMETRY: Topic<Telemetry> = Topic::new("control/telemetry", 64, 1);
pub const TUNE: Topic<TuneCommand> = Topic::new("control/tune", 8, 0);
/// Control's answer to each tune command it takes (up to `MAX_TUNES_PER_CYCLE` a cycle). The
/// buffer holds 32 cycles of the most a cycle answers, so that a requester polling every few
/// milliseconds among a burst of other requesters' answers loses none; a requester subscribes
/// before it sends, so it needs no history.
pub const TUNE_RESULT: Topic<TuneAnswer> = Topic::new("control/tune_result", 256, 0);
/// What the flight-controller output stage sent, at its frame rate.
pub const FC_OUTPUT: Topic<FcOutput> = Topic::new("fc/output", 64, 1);
/// The simulated world's true state, for tests and tools.
pub const SIM_TRUTH: Topic<SimTruth> = Topic::new("sim/truth", 16, 1);
/// Device faults for the simulated world to show.
pub const SIM_FAULT: Topic<FaultCommand> = Topic::new("sim/fault", 16, 0);

/// One record per control cycle, published only while recording (`quadpipe up --record`). The
/// buffer holds a second of cycles, so that a recorder writing to a slow disk loses none; one
/// publisher and one subscriber (the recorder) keep its shared memory to ~12.5 MiB (1 028
/// records of 12.5 KiB). Not in [`TOPIC_NAMES`]: a spy could not join it.
pub const RECORD: Topic<CycleRecord> = Topic::new("control/record", 1024, 0).with_ports(1, 1);

/// The flight core's state once a second while recording, so that a recording that starts
/// later replays from it (8 KiB each; the buffer holds eight seconds of them).
pub const KEYFRAME: Topic<Keyframe> = Topic::new("control/keyframe", 8, 0).with_ports(1, 1);

/// The configuration control's flight core was built from, as its texts, while recording: sent
/// once before the first cycle and kept as history, which control hands to a recorder that
/// subscribes later (it looks for new subscribers each recorded cycle).
pub const CONFIG: Topic<ConfigSample> = Topic::new("control/config", 1, 1).with_ports(1, 1);

/// Topic names, for listings and the spy tool.
pub const TOPIC_NAMES: [&str; 11] = [
    POSE.name,
    RC.name,
    SERVO_STATUS.name,
    PWM.name,
    SERVO_GOAL.name,
    TELEMETRY.name,
    TUNE.name,
    TUNE_RESULT.name,
    FC_OUTPUT.name,
    SIM_TRUTH.name,
    SIM_FAULT.name,
];

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IpcError {
    #[error("instance name {0:?}: use 1 to 32 characters from A-Z a-z 0-9 _ -")]
    BadInstance(String),
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx { what: String, detail: String },
}

fn iox_err(what: impl Into<String>) -> impl FnOnce(&dyn Debug) -> IpcError {
    let what = what.into();
    move |e| IpcError::Iceoryx { what, detail: format!("{e:?}") }
}

/// The instance named by `$QUADPIPE_INSTANCE`, or `main` (set empty counts as unset, as an
/// empty `$QUADPIPE_CONFIG` does).
pub fn instance_from_env() -> String {
    std::env::var(INSTANCE_ENV).ok().filter(|name| !name.is_empty()).unwrap_or_else(|| DEFAULT_INSTANCE.to_string())
}

pub fn validate_instance(instance: &str) -> Result<(), IpcError> {
    let ok = !instance.is_empty()
        && instance.len() <= 32
        && instance.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(IpcError::BadInstance(instance.to_string()))
    }
}

/// The file prefix of an instance's iceoryx2 resources.
pub fn file_prefix(instance: &str) -> String {
    format!("qp_{instance}_")
}

/// The iceoryx2 configuration of an instance.
pub fn instance_config(instance: &str) -> Result<IoxConfig, IpcError> {
    validate_instance(instance)?;
    let mut config = IoxConfig::default();
    config.global.prefix = FileName::new(file_prefix(instance).as_bytes()).map_err(|e| iox_err("file prefix")(&e))?;
    Ok(config)
}

/// What cleaning up after dead processes found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cleanup {
    pub alive: usize,
    pub removed: usize,
    pub failed: usize,
}

/// Removes the resources of every dead node of the instance (a crashed process): what a run
/// does before it starts anything.
pub fn cleanup_dead_nodes(instance: &str) -> Result<Cleanup, IpcError> {
    let config = instance_config(instance)?;
    // Removing a dead node opens its services, which hangs on a segment it left empty.
    remove_empty_segments(instance, None, config.global.creation_timeout);
    let mut report = Cleanup::default();
    let mut dead = Vec::new();
    Node::<Svc>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => dead.push(view),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.failed += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| listing_failed(&config, e))?;
    for view in dead {
        // Its details gone: another process is cleaning it up this moment (they go first). Left
        // to that one; iceoryx2 would go at it with its default configuration's paths, not the
        // instance's, and say so on stderr.
        if view.details().is_none() {
            report.failed += 1;
            continue;
        }
        match view.try_remove_stale_resources() {
            Ok(()) => report.removed += 1,
            Err(_) => report.failed += 1,
        }
    }
    Ok(report)
}

/// The nodes of an instance: the names of the live ones, and how many are dead (their process
/// died and left their resources), may not be read by this user (another user's, perhaps alive),
/// or are in no state iceoryx2 can tell (being created or removed, or damaged).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NodeCensus {
    pub alive: Vec<String>,
    pub dead: usize,
    pub inaccessible: usize,
    pub undefined: usize,
}

pub fn node_census(instance: &str) -> Result<NodeCensus, IpcError> {
    let config = instance_config(instance)?;
    let mut census = NodeCensus::default();
    Node::<Svc>::list(&config, |state| {
        match state {
            NodeState::Alive(view) => {
                census.alive.push(view.details().as_ref().map(|d| d.name().as_str().to_string()).unwrap_or_default())
            }
            NodeState::Dead(_) => census.dead += 1,
            NodeState::Inaccessible(_) => census.inaccessible += 1,
            NodeState::Undefined(_) => census.undefined += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| listing_failed(&config, e))?;
    Ok(census)
}

/// A failure to list the instance's nodes; one for want of permission names the directory and
/// its owner (iceoryx2's directories are made by the first user that runs it, root often, and
/// only that user may then list them).
fn listing_failed(config: &IoxConfig, e: iceoryx2::node::NodeListFailure) -> IpcError {
    if e != iceoryx2::node::NodeListFailure::InsufficientPermissions {
        return iox_err("listing nodes")(&e);
    }
    use std::os::unix::fs::MetadataExt;
    let (dir, root) = (config.global.node_dir().to_string(), config.global.root_path().to_string());
    // The first of the two this user can see (the root hides the nodes' directory when it is
    // not searchable).
    let owner = [&dir, &root]
        .into_iter()
        .find_map(|path| std::fs::metadata(path).ok().map(|m| (path, m)))
        .map(|(path, m)| format!(" ({path} is owned by uid {} with mode {:o})", m.uid(), m.mode() & 0o7777))
        .unwrap_or_default();
    IpcError::Iceoryx {
        what: "listing nodes".into(),
        detail: format!(
            "this user (uid {}) may not read iceoryx2's directory {dir}{owner}: run as the user that \
             made it, or give this user read and write access to {root} and what is under it",
            // SAFETY: getuid cannot fail.
            unsafe { libc::getuid() },
        ),
    }
}

/// Names of the live nodes of the instance.
pub fn live_nodes(instance: &str) -> Result<Vec<String>, IpcError> {
    node_census(instance).map(|census| census.alive)
}

/// Names of the services of the instance that still exist.
pub fn services(instance: &str) -> Result<Vec<String>, IpcError> {
    let config = instance_config(instance)?;
    let mut names = Vec::new();
    Svc::list(&config, |details| {
        names.push(details.static_details.name().as_str().to_string());
        CallbackProgression::Continue
    })
    .map_err(|e| iox_err("listing services")(&e))?;
    Ok(names)
}

/// One process's connection to the bus.
pub struct Bus {
    pub instance: String,
    pub config: IoxConfig,
    pub node: Node<Svc>,
}

impl Bus {
    /// Cleans up after dead nodes of the instance, then creates this process's node.
    pub fn open(instance: &str, node_name: &str) -> Result<Self, IpcError> {
        let config = instance_config(instance)?;
        let _creating = SegmentLock::shared_within(LOCK_WAIT);
        cleanup_dead_nodes(instance)?;
        let name = NodeName::new(node_name).map_err(|e| iox_err(format!("node name {node_name:?}"))(&e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            // Processes handle SIGINT/SIGTERM themselves (clean shutdown flags).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| iox_err(format!("creating node {node_name}"))(&e))?;
        Ok(Self { instance: instance.to_string(), config, node })
    }

    fn service<T: Payload>(
        &self,
        topic: &Topic<T>,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>, IpcError> {
        let name = ServiceName::new(topic.name).map_err(|e| iox_err(format!("service name {}", topic.name))(&e))?;
        let hash = iceoryx2::testing::generate_service_hash::<Svc>(&name, MessagingPattern::PublishSubscribe);
        remove_empty_segments(&self.instance, Some(hash.as_str()), self.config.global.creation_timeout);
        let open = || {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .enable_safe_overflow(true)
                .subscriber_max_buffer_size(topic.buffer)
                .history_size(topic.history)
                .subscriber_max_borrowed_samples(2)
                .max_publishers(topic.max_publishers)
                .max_subscribers(topic.max_subscribers)
                .open_or_create()
        };
        match open() {
            Err(e) if left_half_made(&e) => {
                stderr_line!(
                    "warning: iceoryx2 service {} of instance {} was left half made (by a process killed while it \
                     created it: {e:?}); removing it and making it again",
                    topic.name,
                    self.instance
                );
                // SAFETY: nothing can use a service in this state: it has no dynamic part to
                // connect to, and iceoryx2 has waited its creation timeout (1 s) for the one.
                unsafe { force_remove_service(&self.node, &name) }.map_err(|detail| IpcError::Iceoryx {
                    what: format!("removing the half-made service {}", topic.name),
                    detail,
                })?;
                open()
            }
            opened => opened,
        }
        .map_err(|e| iox_err(format!("opening service {}", topic.name))(&e))
    }

    pub fn publisher<T: Payload>(&self, topic: &Topic<T>) -> Result<Publisher<Svc, T, ()>, IpcError> {
        self.service(topic)?
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| iox_err(format!("publisher on {}", topic.name))(&e))
    }

    pub fn subscriber<T: Payload>(&self, topic: &Topic<T>) -> Result<Subscriber<Svc, T, ()>, IpcError> {
        self.service(topic)?
            .subscriber_builder()
            .buffer_size(topic.buffer)
            .create()
            .map_err(|e| iox_err(format!("subscriber on {}", topic.name))(&e))
    }
}

/// Whether opening a service failed because a process was killed while it created it: its
/// static part was left unfinished, or without the dynamic part made after it, and iceoryx2 waits
/// for the creator to finish for ever after (no dead node points at it if the creator died before
/// it tagged the service as its own).
fn left_half_made(error: &PublishSubscribeOpenOrCreateError) -> bool {
    use PublishSubscribeCreateError as Create;
    use PublishSubscribeOpenError as Open;
    matches!(
        error,
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            Open::HangsInCreation | Open::ServiceInCorruptedState
        ) | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
            Create::HangsInCreation | Create::ServiceInCorruptedState
        )
    )
}

/// A subscription to a topic that already exists, for a tool that only watches: opening one
/// never creates the service, and the service's port counts can be read.
pub struct Tap<T: Payload> {
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>,
    pub subscriber: Subscriber<Svc, T, ()>,
}

impl<T: Payload> Tap<T> {
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// Subscribers, this tap's own included.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

impl Bus {
    /// A [`Tap`] on `topic`, or `None` while no process has created its service.
    pub fn tap<T: Payload>(&self, topic: &Topic<T>) -> Result<Option<Tap<T>>, IpcError> {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
        let name = ServiceName::new(topic.name).map_err(|e| iox_err(format!("service name {}", topic.name))(&e))?;
        let service = match self.node.service_builder(&name).publish_subscribe::<T>().open() {
            Ok(service) => service,
            Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(iox_err(format!("opening service {}", topic.name))(&e)),
        };
        let subscriber = service
            .subscriber_builder()
            .buffer_size(topic.buffer)
            .create()
            .map_err(|e| iox_err(format!("subscriber on {}", topic.name))(&e))?;
        Ok(Some(Tap { service, subscriber }))
    }
}

/// Publishes `value`: loans a sample in shared memory, writes it in place, sends it. Returns
/// how many subscribers it reached.
pub fn publish<T: Payload>(publisher: &Publisher<Svc, T, ()>, value: &T) -> Result<usize, IpcError> {
    publish_loaned(publisher, None, value)
}

/// A sample loaned ahead of the moment it is written and sent.
pub type Loan<T> = iceoryx2::sample_mut_uninit::SampleMutUninit<Svc, core::mem::MaybeUninit<T>, ()>;

/// Writes `value` in place into `loan` (taken from `publisher` earlier), or into a sample
/// loaned now when there is none, and sends it.
pub fn publish_loaned<T: Payload>(
    publisher: &Publisher<Svc, T, ()>,
    loan: Option<Loan<T>>,
    value: &T,
) -> Result<usize, IpcError> {
    let sample = match loan {
        Some(sample) => sample,
        None => publisher.loan_uninit().map_err(|e| iox_err("loan")(&e))?,
    };
    sample.write_payload(*value).send().map_err(|e| iox_err("send")(&e))
}

/// Takes every waiting sample: the first `buf.len()` go into `buf` (oldest first), the rest
/// are received and released (they count as overflow). Returns (kept, overflowed). A receive
/// error ends the drain.
pub fn drain<T: Payload>(subscriber: &Subscriber<Svc, T, ()>, buf: &mut [T], max_total: usize) -> (usize, u64) {
    let mut kept = 0;
    let mut overflowed = 0u64;
    for _ in 0..max_total {
        match subscriber.receive() {
            Ok(Some(sample)) => {
                if let Some(slot) = buf.get_mut(kept) {
                    *slot = *sample.payload();
                    kept += 1;
                } else {
                    overflowed += 1;
                }
            }
            Ok(None) | Err(_) => break,
        }
    }
    (kept, overflowed)
}

/// Publishers of one subscription whose sequences are accounted at a time (real publishers,
/// their restarts and test publishers together); beyond them, the one heard from least recently
/// is retired to make room.
pub const TRACKED_PUBLISHERS: usize = 16;
const _: () = assert!(TRACKED_PUBLISHERS > 0, "a new publisher always gets a slot");

/// Per-publisher sequence accounting of one subscription: what was received, and how many
/// samples a publisher sent that never arrived (gaps in its sequence numbers).
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqTracker {
    publishers: [Option<PublisherSeq>; TRACKED_PUBLISHERS],
    /// Publishers retired to make room, and the samples missing from their sequences.
    retired_publishers: u64,
    retired_lost: u64,
    pub received: u64,
    /// Samples received but not passed on (more than a cycle takes).
    pub overflowed: u64,
}

#[derive(Debug, Clone, Copy)]
struct PublisherSeq {
    /// `UniquePublisherId::value`.
    id: u128,
    first: u64,
    last: u64,
    received: u64,
    /// The tracker's `received` at this publisher's last sample.
    last_seen: u64,
}

impl PublisherSeq {
    fn lost(&self) -> u64 {
        (self.last - self.first + 1).saturating_sub(self.received)
    }
}

impl SeqTracker {
    /// Accounts one sample with sequence number `seq` from publisher `id`.
    pub fn note(&mut self, id: UniquePublisherId, seq: u64) {
        self.note_from(id.value(), seq);
    }

    fn note_from(&mut self, id: u128, seq: u64) {
        self.received += 1;
        let seen = self.received;
        if let Some(p) = self.publishers.iter_mut().flatten().find(|p| p.id == id) {
            p.first = p.first.min(seq);
            p.last = p.last.max(seq);
            p.received += 1;
            p.last_seen = seen;
            return;
        }
        // A free slot (last seen 0), else the publisher heard from least recently.
        let slot = (0..TRACKED_PUBLISHERS).min_by_key(|&i| self.publishers[i].map_or(0, |p| p.last_seen)).unwrap_or(0);
        if let Some(retired) = self.publishers[slot].take() {
            self.retired_publishers += 1;
            self.retired_lost += retired.lost();
        }
        self.publishers[slot] = Some(PublisherSeq { id, first: seq, last: seq, received: 1, last_seen: seen });
    }

    /// Samples missing from each publisher's sequence while it was tracked.
    pub fn lost(&self) -> u64 {
        self.retired_lost + self.publishers.iter().flatten().map(PublisherSeq::lost).sum::<u64>()
    }

    /// Publishers seen (one retired and then heard from again counts twice).
    pub fn publishers(&self) -> u64 {
        self.retired_publishers + self.publishers.iter().flatten().count() as u64
    }
}

/// [`NewestSamples`] of one subscription, by publisher.
pub type NewestReceived<T, const N: usize> = NewestSamples<T, UniquePublisherId, N>;

/// Takes every waiting sample (up to `max_total`), accounts each in `tracker` and pushes it into
/// `into`, which keeps the newest (and each publisher's newest: iceoryx2 hands out one
/// publisher's waiting samples before the next one's, and in a flood from one the latest real
/// sample must survive). The samples it evicts to make room count as overflow, and each is
/// handed to `evicted`.
pub fn drain_tracked<T: Payload + Stamped, const N: usize>(
    subscriber: &Subscriber<Svc, T, ()>,
    into: &mut NewestReceived<T, N>,
    max_total: usize,
    tracker: &mut SeqTracker,
    mut evicted: impl FnMut(T),
) {
    for _ in 0..max_total {
        match subscriber.receive() {
            Ok(Some(sample)) => {
                let payload = *sample.payload();
                tracker.note(sample.origin(), payload.seq());
                if let Some(dropped) = into.push(sample.origin(), payload) {
                    tracker.overflowed += 1;
                    evicted(dropped);
                }
            }
            Ok(None) | Err(_) => break,
        }
    }
}

/// What [`remove_instance_residue`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ResidueRemoval {
    /// No node of the instance was alive, and its global segment is gone (or there was none),
    /// with whatever processes killed during their set-up left (see [`remove_instance_residue`]).
    Removed,
    /// A node of the instance is alive, or may not be read by this user (another user's,
    /// perhaps alive), or the nodes could not be listed: left in place.
    InUse,
    /// A node was being created somewhere (the segment lock stayed shared), or the lock file
    /// could not be opened: left in place.
    Busy,
    /// The instance name is not one iceoryx2 accepts.
    BadInstance,
    /// iceoryx2 could not remove the segment (its error).
    Failed(String),
}

/// Removes the instance's global management segment, which iceoryx2 keeps across runs, and what
/// processes killed during their set-up left that iceoryx2 does not remove itself: services half
/// made, segments never given their size, the files of nodes it cannot clean up. Only when no
/// node of the instance is alive (the segment is shared by all of them), and never while another
/// process is creating its node (see [`SegmentLock`]).
pub fn remove_instance_residue(instance: &str) -> ResidueRemoval {
    remove_instance_residue_within(instance, LOCK_WAIT)
}

/// [`remove_instance_residue`], waiting at most `wait` for node creations under way.
pub fn remove_instance_residue_within(instance: &str, wait: Duration) -> ResidueRemoval {
    let Ok(config) = instance_config(instance) else { return ResidueRemoval::BadInstance };
    let Some(_removing) = SegmentLock::exclusive_within(wait) else { return ResidueRemoval::Busy };
    if node_census(instance).map_or(true, |census| !census.alive.is_empty() || census.inaccessible > 0) {
        return ResidueRemoval::InUse;
    }
    remove_empty_segments(instance, None, Duration::ZERO);
    let _ = cleanup_dead_nodes(instance);
    match remove_orphaned_services(&config) {
        Ok(0) => {}
        // The dead nodes whose removal stopped at one of them.
        Ok(_) => drop(cleanup_dead_nodes(instance)),
        Err(e) => return ResidueRemoval::Failed(e),
    }
    if let Err(e) = remove_stale_node_files(&config, instance) {
        return ResidueRemoval::Failed(e);
    }
    // SAFETY: no process uses the instance's domain any more (no live node, and none being
    // created while the lock is held), which is the documented precondition.
    match unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&config) } {
        Ok(_) => ResidueRemoval::Removed,
        Err(e) => ResidueRemoval::Failed(format!("{e:?}")),
    }
}

/// Removes the instance's services that are there with no node alive: what a process killed
/// while it created one left half made (iceoryx2 removes the others with the last node to leave
/// them). Only with no node alive and the segment lock held; returns how many it removed.
fn remove_orphaned_services(config: &IoxConfig) -> Result<usize, String> {
    // Every service an instance's processes open.
    let every = TOPIC_NAMES.iter().chain(&[RECORD.name, KEYFRAME.name, CONFIG.name]);
    let left: Vec<ServiceName> = every
        .filter_map(|name| ServiceName::new(name).ok())
        .filter(|name| static_part(config, name).exists())
        .collect();
    if left.is_empty() {
        return Ok(0);
    }
    let node = NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| format!("creating a node to remove the services left: {e:?}"))?;
    for name in &left {
        // SAFETY: no process uses the instance (no node alive, none being created while the
        // segment lock is held).
        unsafe { force_remove_service(&node, name) }
            .map_err(|e| format!("removing service {name} that was left: {e}"))?;
    }
    Ok(left.len())
}

/// Removes the instance's shared-memory segments (of the service with hash `service`, or all)
/// that are still empty after `wait`: made by a process killed before it gave them their size,
/// which a live one does at once. iceoryx2 0.10 opening one waits for its size for ever (its open
/// loop's empty-mapping case checks no timeout), so a service whose dynamic part was left so
/// hangs whoever opens it, and whoever removes a dead node that used it, until the segment goes.
/// Waits only when there is an empty segment.
fn remove_empty_segments(instance: &str, service: Option<&str>, wait: Duration) {
    let prefix = file_prefix(instance);
    let empty = || -> Vec<std::path::PathBuf> {
        let Ok(entries) = std::fs::read_dir("/dev/shm") else { return Vec::new() };
        entries
            .flatten()
            .filter(|entry| {
                let name = entry.file_name().to_string_lossy().into_owned();
                is_instance_file(&name, &prefix)
                    && service.is_none_or(|hash| name[prefix.len()..].starts_with(hash))
                    && entry.metadata().is_ok_and(|meta| meta.is_file() && meta.len() == 0)
            })
            .map(|entry| entry.path())
            .collect()
    };
    let deadline = std::time::Instant::now() + wait;
    let first = empty();
    // Only those empty throughout: one made meanwhile is a live process's, about to be sized.
    let mut left = first.clone();
    while !left.is_empty() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(1));
        left = empty().into_iter().filter(|path| first.contains(path)).collect();
    }
    for path in left {
        let _ = std::fs::remove_file(path);
    }
}

/// Removes the files of the instance's nodes that iceoryx2 has not removed by now, with no node
/// alive: those of a node killed between writing its details and its monitor (iceoryx2 lists
/// nodes by their monitors, so never sees it), or while it cleaned up after another (iceoryx2
/// takes that node as being cleaned up for ever after). Only with no node alive and the segment
/// lock held (which every node creation of every instance takes); a node's directory goes only
/// if it held this instance's files and nothing else.
fn remove_stale_node_files(config: &IoxConfig, instance: &str) -> Result<(), String> {
    let prefix = file_prefix(instance);
    let remove = |path: &std::path::Path| match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(format!("{}: {e}", path.display())),
        _ => Ok(()),
    };
    let nodes = std::path::PathBuf::from(config.global.node_dir().to_string());
    let Ok(entries) = std::fs::read_dir(&nodes) else { return Ok(()) };
    for entry in entries.flatten() {
        let path = entry.path();
        if is_instance_file(&entry.file_name().to_string_lossy(), &prefix) {
            remove(&path)?;
        } else if path.is_dir() {
            let Ok(inner) = std::fs::read_dir(&path) else { continue };
            let ours: Vec<_> = inner
                .flatten()
                .filter(|file| is_instance_file(&file.file_name().to_string_lossy(), &prefix))
                .map(|file| file.path())
                .collect();
            for file in &ours {
                remove(file)?;
            }
            if !ours.is_empty() || abandoned_empty(&path, config.global.creation_timeout) {
                let _ = std::fs::remove_dir(&path); // fails, as it should, if it holds anything else
            }
        }
    }
    Ok(())
}

/// Whether `dir` is a node directory with nothing in it for `older_than`: its creator was killed
/// between making it and writing its first file, which it does at once. No node creation of
/// quadpipe's is under way while the segment lock is held; the age covers any other user of
/// iceoryx2's directories, whose directory cannot be told from ours by its name.
fn abandoned_empty(dir: &std::path::Path, older_than: Duration) -> bool {
    let empty = std::fs::read_dir(dir).is_ok_and(|mut entries| entries.next().is_none());
    let age = std::fs::metadata(dir).and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok());
    empty && age.is_some_and(|age| age >= older_than)
}

/// Whether `file` is one of the instance's, by its iceoryx2 prefix (`qp_<instance>_`), and not
/// another instance's whose name begins the same way (`a` and `a_b`): iceoryx2's names after the
/// prefix begin with a hash or an id, 20 hex digits or more, or are `node.` and a suffix. (So
/// the files of an instance named `a_` and 20 hex digits would pass for `a`'s.)
fn is_instance_file(file: &str, prefix: &str) -> bool {
    let Some(rest) = file.strip_prefix(prefix) else { return false };
    let first = rest.split(['_', '.']).next().unwrap_or(rest);
    rest.starts_with("node.") || (first.len() >= 20 && first.bytes().all(|b| b.is_ascii_hexdigit()))
}

/// The file of a publish-subscribe service's static part, which every other part of the service
/// hangs from: iceoryx2's name for it (its prefix, the service's hash, its suffix) in its
/// service directory.
fn static_part(config: &IoxConfig, name: &ServiceName) -> std::path::PathBuf {
    let hash = iceoryx2::testing::generate_service_hash::<Svc>(name, MessagingPattern::PublishSubscribe);
    let file =
        format!("{}{}{}", config.global.prefix, hash.as_str(), config.global.service.static_config_storage_suffix);
    std::path::Path::new(&config.global.service_dir().to_string()).join(file)
}

/// Removes a publish-subscribe service by force, with iceoryx2's own removal, and then its
/// static part by its path if iceoryx2 left it: one whose writing never finished, which
/// iceoryx2 takes for a service still being created and so neither opens nor removes.
///
/// # Safety
/// No process may use the service, nor be creating it.
unsafe fn force_remove_service(node: &Node<Svc>, name: &ServiceName) -> Result<(), String> {
    // SAFETY: the caller's.
    unsafe { node.force_remove_service(name, MessagingPattern::PublishSubscribe) }.map_err(|e| format!("{e:?}"))?;
    let path = static_part(node.config(), name);
    match std::fs::remove_file(&path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

/// Removes what an instance left in shared memory when it drops: the resources of its dead
/// nodes, and its global segment once no node is alive. It must drop after the instance's `Bus`
/// and ports, on every path out: as a local, declare it before them; as a struct field, after.
pub struct InstanceResidue(pub String);

impl Drop for InstanceResidue {
    fn drop(&mut self) {
        let _ = cleanup_dead_nodes(&self.0);
        remove_instance_residue(&self.0);
    }
}

/// Files of the instance left in shared memory or in iceoryx2's directory.
pub fn residual_files(instance: &str) -> Vec<String> {
    let prefix = file_prefix(instance);
    let mut found = Vec::new();
    let mut stack = vec![std::path::PathBuf::from("/dev/shm"), std::path::PathBuf::from("/tmp/iceoryx2")];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if is_instance_file(&entry.file_name().to_string_lossy(), &prefix) {
                found.push(path.display().to_string());
            }
        }
    }
    found.sort();
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_seq_tracker_retires_the_publisher_heard_from_least_recently_and_keeps_its_losses() {
        let mut tracker = SeqTracker::default();
        let (driver, restarted_driver) = (1, 2);
        tracker.note_from(driver, 1);
        let mut driver_seq = 1;
        // One more inject run than there are slots, each losing one sample, while the driver
        // goes on publishing (losing one sample once).
        for run in 0..TRACKED_PUBLISHERS as u128 + 1 {
            tracker.note_from(100 + run, 1);
            tracker.note_from(100 + run, 3);
            driver_seq += if run == 8 { 2 } else { 1 };
            tracker.note_from(driver, driver_seq);
        }
        tracker.note_from(restarted_driver, 1);
        tracker.note_from(restarted_driver, 4);
        assert_eq!(tracker.lost(), 17 + 1 + 2, "every inject run's loss, the driver's, the restarted driver's");
        assert_eq!(tracker.publishers(), 19, "the driver, never retired, counted once");
        assert_eq!(tracker.received, 1 + 17 * 3 + 2);
    }

    #[test]
    fn a_drain_keeps_the_real_publisher_s_newest_sample_through_a_flood_from_another() {
        let instance = format!("t{}ipcflood", std::process::id() % 100_000);
        // Dropped after the bus, also when an assertion fails.
        let _residue = InstanceResidue(instance.clone());
        let bus = Bus::open(&instance, "flood-test").unwrap();
        // iceoryx2 hands out one publisher's samples before the next one's, in the order of their
        // connections: both orders.
        for real_connects_first in [true, false] {
            let subscriber = bus.subscriber(&POSE).unwrap();
            let (real, flood) = if real_connects_first {
                let real = bus.publisher(&POSE).unwrap();
                (real, bus.publisher(&POSE).unwrap())
            } else {
                let flood = bus.publisher(&POSE).unwrap();
                (bus.publisher(&POSE).unwrap(), flood)
            };
            publish(&real, &PoseSample { seq: 1000, ..PoseSample::default() }).unwrap();
            for seq in 1..=40 {
                publish(&flood, &PoseSample { seq, ..PoseSample::default() }).unwrap();
            }
            let mut kept = NewestReceived::<PoseSample, 32>::default();
            let mut tracker = SeqTracker::default();
            let mut evicted = Vec::new();
            drain_tracked(&subscriber, &mut kept, 256, &mut tracker, |p| evicted.push(p.seq));
            let mut seqs: Vec<u64> = kept.as_slice().iter().map(|p| p.seq).collect();
            seqs.sort();
            let newest_flood: Vec<u64> = (10..=40).collect();
            assert_eq!(seqs, [newest_flood.as_slice(), &[1000]].concat(), "real first: {real_connects_first}");
            assert_eq!((tracker.received, tracker.overflowed), (41, 9));
            assert_eq!(evicted, (1..=9).collect::<Vec<u64>>(), "the flood's oldest, each handed back");
        }
    }

    #[test]
    fn an_instance_s_files_are_told_from_those_of_an_instance_whose_name_begins_the_same() {
        let a = file_prefix("a");
        for ours in [
            "qp_a_9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt",
            "qp_a_112437a14a36c452eeea7e2aefc2af954fc5a3f2_237684535378529450963576575935.dynamic",
            "qp_a_30ce10ff48c0c66a2b2f78b9558c361a9461dca1.service",
            "qp_a_30ce10ff48c0c66a2b2f78b9558c361a9461dca1.service_tag",
            "qp_a_47613870765295854966719.node_monitor_owner_lock",
            "qp_a_158456374634076906419858200512.port_tag",
            "qp_a_node.details",
        ] {
            assert!(is_instance_file(ours, &a), "{ours} is a's");
        }
        for theirs in [
            "qp_a_b_30ce10ff48c0c66a2b2f78b9558c361a9461dca1.service",
            "qp_a_b_node.details",
            "qp_a_node_node.details",
            "qp_ab_node.details",
            "qp_a-b_47613870765295854966719.node_monitor",
            "iox2_30ce10ff48c0c66a2b2f78b9558c361a9461dca1.service",
        ] {
            assert!(!is_instance_file(theirs, &a), "{theirs} is not a's");
        }
    }

    #[test]
    fn only_a_node_directory_left_empty_for_the_creation_timeout_is_abandoned() {
        let dir = std::env::temp_dir().join(format!("quadpipe-abandoned-node-dir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        assert!(abandoned_empty(&dir, Duration::ZERO), "empty for long enough");
        assert!(
            !abandoned_empty(&dir, Duration::from_secs(3600)),
            "empty, but just made: its node may be being created"
        );
        std::fs::write(dir.join("qp_a_node.details"), b"").unwrap();
        assert!(!abandoned_empty(&dir, Duration::ZERO), "it holds a file");
        assert!(!abandoned_empty(&dir.join("missing"), Duration::ZERO), "not there");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_service_s_static_part_is_where_iceoryx2_writes_it() {
        let config = instance_config("a").unwrap();
        let path = static_part(&config, &ServiceName::new(RC.name).unwrap());
        assert_eq!(
            path,
            std::path::Path::new("/tmp/iceoryx2/services/qp_a_c05a1109af1fbb3026d1ce7cd5d48e1a6a98f273.service")
        );
    }
}
