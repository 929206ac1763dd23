//! `Pipeline::step` in every mission state (issue 2; SPEC §10: p99 ≤ 2 µs).
//!
//! Each state is reached by flying the lockstep simulation until the flight core is in it;
//! the bench then steps a copy of that pipeline with a fresh pose, RC and servo sample every
//! cycle (the heaviest cycle the loop sees).
//!
//! Beside it, taking a keyframe of that pipeline's state (what control does once a second while
//! recording), its checksum alone (part of taking one), and reading one back (what `quadpipe
//! replay` does to start from it).
//!
//! `cargo bench --bench pipeline`

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use quadpipe_shared::config::Config;
use quadpipe_shared::fsm::QuadState;
use quadpipe_shared::keyframe::Keyframe;
use quadpipe_shared::msg::{Event, PoseSample, RcSample, ServoStatus};
use quadpipe_shared::{Inputs, Pipeline};
use quadpipe_sim::lockstep::Lockstep;

/// Flies `mission` until the core reports `state`; returns the pipeline and the last inputs.
fn reach(cfg: &Config, mission: Event, state: QuadState) -> (Pipeline, u64, PoseSample, RcSample, ServoStatus) {
    let world = cfg.load_world().expect("world");
    let mut sim = Lockstep::new(cfg, &world, mission, 3);
    let mut pose = PoseSample::default();
    let mut rc = RcSample::default();
    let mut servo = ServoStatus::default();
    for _ in 0..120_000 {
        sim.step();
        if let Some(p) = sim.last_inputs.pose {
            pose = p;
        }
        if let Some(r) = sim.last_inputs.rc {
            rc = r;
        }
        if let Some(s) = sim.last_inputs.servo {
            servo = s;
        }
        if sim.pipeline.quad_state() == state && pose.seq > 0 && rc.seq > 0 && servo.seq > 0 {
            return (sim.pipeline.clone(), sim.now_ns(), pose, rc, servo);
        }
    }
    panic!("never reached {state:?} in {mission:?}");
}

/// A copy of `sample` stamped `t`, `k` sequence numbers on.
fn restamp<T: Copy + Restamp>(sample: T, t: u64, k: u64) -> T {
    let mut s = sample;
    s.set(t, k);
    s
}

trait Restamp {
    fn set(&mut self, t: u64, k: u64);
}

macro_rules! restamp_impl {
    ($($t:ty),*) => {$(
        impl Restamp for $t {
            fn set(&mut self, t: u64, k: u64) {
                self.stamp_ns = t;
                self.seq += k;
            }
        }
    )*};
}
restamp_impl!(PoseSample, RcSample, ServoStatus);

fn bench_states(c: &mut Criterion) {
    let cfg = Config::load_default().expect("default config");
    let cases = [
        ("hover", Event::Hover, QuadState::Hover),
        ("transit", Event::Transit, QuadState::Transit),
        ("move_without_block", Event::PickPlace, QuadState::MoveWithoutBlock),
        ("pick_up_block", Event::PickPlace, QuadState::PickUpBlock),
        ("move_with_block", Event::PickPlace, QuadState::MoveWithBlock),
        ("drop_off_block", Event::Chase, QuadState::DropOffBlock),
    ];
    let mut group = c.benchmark_group("pipeline_step");
    for (name, mission, state) in cases {
        let (pipeline, now, pose, rc, servo) = reach(&cfg, mission, state);
        group.bench_function(name, |b| {
            let mut k = 0u64;
            b.iter_batched_ref(
                || pipeline.clone(),
                |p| {
                    k += 1;
                    let t = now + k * 1_000_000;
                    let inputs = Inputs {
                        poses: &[restamp(pose, t, k)],
                        rc: &[restamp(rc, t, k)],
                        servo: &[restamp(servo, t, k)],
                        tune: &[],
                        overflowed: 0,
                    };
                    std::hint::black_box(p.step(t, &inputs));
                },
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

fn bench_keyframes(c: &mut Criterion) {
    let cfg = Config::load_default().expect("default config");
    let (pipeline, ..) = reach(&cfg, Event::PickPlace, QuadState::MoveWithBlock);
    let mut keyframe = Keyframe::of_core_built_from(&cfg);
    let mut group = c.benchmark_group("keyframe");
    group.bench_function("capture_move_with_block", |b| {
        b.iter(|| keyframe.capture(7, std::hint::black_box(&pipeline)).expect("it fits"))
    });
    keyframe.capture(7, &pipeline).expect("it fits");
    eprintln!("keyframe of move_with_block: {} bytes", keyframe.len);
    group.bench_function("checksum_move_with_block", |b| b.iter(|| std::hint::black_box(&keyframe).content_checksum()));
    group.bench_function("read_back_move_with_block", |b| b.iter(|| keyframe.pipeline().expect("it reads")));
    group.finish();
}

criterion_group!(benches, bench_states, bench_keyframes);
criterion_main!(benches);
