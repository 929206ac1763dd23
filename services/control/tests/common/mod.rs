//! A control loop on a private iceoryx2 instance, with a feeder node beside it to publish its
//! inputs; `finish` removes the instance's resources.

use quadpipe_control::cycle::{ControlLoop, Ports};
use quadpipe_shared::config::Config;
use quadpipe_shared::ipc::{self, Bus};

pub struct Rig {
    pub control: ControlLoop,
    /// The node the test publishes inputs from.
    pub feed: Bus,
    bus: Bus,
    instance: String,
}

impl Rig {
    /// `tag` keeps the instance apart from other tests running at the same time.
    pub fn new(tag: &str) -> Self {
        let cfg = Config::load_default().unwrap();
        let instance = format!("t{}{tag}", std::process::id() % 100_000);
        let bus = Bus::open(&instance, "control-under-test").unwrap();
        let control = ControlLoop::new(&cfg, Ports::open(&bus).unwrap());
        let feed = Bus::open(&instance, "feeder").unwrap();
        Rig { control, feed, bus, instance }
    }

    /// Publishes each cycle's record and the keyframes, as `--record` does.
    #[allow(dead_code)] // not every test binary that shares this module records
    pub fn record(&mut self) {
        let cfg = Config::load_default().unwrap();
        self.control.recording = Some(quadpipe_control::recording::Recording::open(&self.bus, &cfg).unwrap());
    }

    /// Closes every node (drop the test's publishers first), then removes what is left of the
    /// instance.
    pub fn finish(self) {
        let Rig { control, feed, bus, instance } = self;
        drop((control, feed, bus));
        let _ = ipc::cleanup_dead_nodes(&instance);
        ipc::remove_instance_residue(&instance);
    }
}
