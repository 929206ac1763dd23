//! The mocap driver against the simulator's NatNet server over real loopback UDP sockets, and
//! against hand-made datagrams: conversion, role mapping, the source filter, hostile input.

use quadpipe_mocap::{bind, MocapDriver, Outcome, Settings, Stats};
use quadpipe_shared::config::Config;
use quadpipe_shared::devices::role_ids;
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::{Body, PoseSample};
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns};
use quadpipe_shared::proto::natnet::{encode_frame, parse_frame, FrameSuffix, RigidBody};
use quadpipe_shared::test_support::{InstanceResidue, ServingThread};
use quadpipe_sim::emulate::natnet::NatNetServer;
use quadpipe_sim::world::{MocapBody, MocapFrame};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use quadpipe_shared::alloc_count;

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;

const DEADLINE: Duration = Duration::from_secs(5);

fn instance(suffix: &str) -> String {
    format!("t{}{}", std::process::id(), suffix)
}

fn localhost() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

type Running = ServingThread<Stats>;

/// What the tests against a hand-made server hold, dropped last: the test's bus, and the
/// instance's residue check.
struct TestBus {
    _bus: Bus,
    _residue: InstanceResidue,
}

/// The driver on instance `suffix`, listening for a hand-made server's datagrams: the test's
/// bus, the server's socket, the driver's address, the running driver and a pose subscriber.
fn against_a_server(
    suffix: &str,
    up_axis_is_y: bool,
) -> (TestBus, UdpSocket, SocketAddr, Running, iceoryx2::port::subscriber::Subscriber<ipc::Svc, PoseSample, ()>) {
    let inst = instance(suffix);
    let residue = InstanceResidue(inst.clone());
    let server = UdpSocket::bind(localhost()).unwrap();
    let socket = bind(localhost()).unwrap();
    let dest = socket.local_addr().unwrap();
    let driver = start_driver(&inst, settings(server.local_addr().unwrap(), dest, up_axis_is_y), socket);
    let bus = Bus::open(&inst, "test").unwrap();
    let sub = bus.subscriber(&ipc::POSE).unwrap();
    (TestBus { _bus: bus, _residue: residue }, server, dest, driver, sub)
}

fn start_driver(instance: &str, settings: Settings, socket: UdpSocket) -> Running {
    let instance = instance.to_string();
    ServingThread::start(
        DEADLINE,
        move || {
            let bus = Bus::open(&instance, "mocap").expect("bus");
            let driver = MocapDriver::new(&settings, socket, &bus).expect("driver");
            (bus, driver)
        },
        MocapDriver::run,
    )
}

fn settings(server: SocketAddr, listen: SocketAddr, up_axis_is_y: bool) -> Settings {
    let cfg = Config::load_default().unwrap();
    Settings { listen, server, up_axis_is_y, ids: role_ids(&cfg.mocap), loan_ahead_ns: 100_000, fifo_priority: None }
}

/// Polls the subscriber until `want` accepts a sample or the deadline passes; returns every
/// sample seen.
fn wait_for(
    sub: &iceoryx2::port::subscriber::Subscriber<ipc::Svc, PoseSample, ()>,
    want: impl Fn(&PoseSample) -> bool,
) -> (Option<PoseSample>, Vec<PoseSample>) {
    let end = Instant::now() + DEADLINE;
    let mut seen = Vec::new();
    while Instant::now() < end {
        while let Ok(Some(sample)) = sub.receive() {
            let s = *sample.payload();
            seen.push(s);
            if want(&s) {
                return (Some(s), seen);
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    (None, seen)
}

fn world_frame(frame_number: u64) -> MocapFrame {
    let (s, c) = (0.3f64.sin(), 0.3f64.cos());
    MocapFrame {
        frame_number,
        capture_ns: 1_000_000_000 + frame_number * 8_333_333,
        bodies: [
            MocapBody {
                id: 1,
                position_m: [0.25, -1.5, 1.125],
                // 0.6 rad of yaw about world z.
                orientation_xyzw: [0.0, 0.0, s, c],
                tracked: true,
                mean_error_m: 0.0005,
            },
            MocapBody {
                id: 2,
                position_m: [1.5, 0.0, 0.75],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                tracked: false,
                mean_error_m: 0.0,
            },
            MocapBody {
                id: 3,
                position_m: [-0.5, 1.0, 0.0],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                tracked: true,
                mean_error_m: 0.001,
            },
        ],
    }
}

fn assert_close(a: [f64; 3], b: [f64; 3]) {
    for i in 0..3 {
        assert!((a[i] - b[i]).abs() < 1e-6, "{a:?} != {b:?}");
    }
}

/// A datagram as Motive would send it, from Motive-frame rigid bodies.
fn datagram(frame_number: i32, bodies: &[RigidBody]) -> Vec<u8> {
    let mut buf = vec![0u8; 2048];
    let len = encode_frame(frame_number, bodies, &FrameSuffix::default(), &mut buf).unwrap();
    buf.truncate(len);
    buf
}

#[test]
fn publishes_the_rigid_bodies_the_emulator_sent_in_the_world_frame() {
    let inst = instance("mcemu");
    let _residue = InstanceResidue(inst.clone());
    let mut server = NatNetServer::bind(localhost()).unwrap();
    let socket = bind(localhost()).unwrap();
    let dest = socket.local_addr().unwrap();
    let driver = start_driver(&inst, settings(server.local_addr(), dest, true), socket);
    let bus = Bus::open(&inst, "test").unwrap();
    let sub = bus.subscriber(&ipc::POSE).unwrap();

    let sent = world_frame(42);
    server.send_frame(&sent, dest, true).unwrap();
    let (got, _) = wait_for(&sub, |s| s.frame_number == 42);
    let got = got.expect("a pose sample for frame 42");

    for (role, body) in Body::ALL.into_iter().zip(sent.bodies.iter()) {
        let b = got.body(role);
        assert_eq!(b.id, body.id, "{role:?}");
        assert_eq!(b.is_tracked(), body.tracked, "{role:?}");
        assert_close(b.position_m, body.position_m);
        for i in 0..4 {
            assert!((b.orientation_xyzw[i] - body.orientation_xyzw[i]).abs() < 1e-6);
        }
        assert!((b.mean_error_m - body.mean_error_m).abs() < 1e-9);
    }
    assert_eq!(got.seq, 1);

    server.send_frame(&world_frame(43), dest, true).unwrap();
    let (next, _) = wait_for(&sub, |s| s.frame_number == 43);
    let next = next.expect("frame 43");
    assert_eq!(next.seq, 2, "seq advances by one per sample");
    assert!(next.stamp_ns > got.stamp_ns);
    let stats = driver.stop();
    assert_eq!(stats.published, 2);
}

#[test]
fn converts_motive_y_up_to_world_z_up_and_maps_roles_by_id() {
    let (_bus, server, dest, driver, sub) = against_a_server("mcyup", true);

    // Wire order differs from role order, and an unknown id rides along.
    let body =
        |id, position, orientation| RigidBody { id, position, orientation, mean_error: 0.0, tracking_valid: true };
    let bodies = [
        body(3, [-0.5, 0.25, -1.0], [0.0, 0.0, 0.0, 1.0]),
        body(17, [9.0, 9.0, 9.0], [0.0, 0.0, 0.0, 1.0]),
        body(1, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3, 0.927]),
    ];
    server.send_to(&datagram(5, &bodies), dest).unwrap();
    let (got, _) = wait_for(&sub, |s| s.frame_number == 5);
    let got = got.expect("frame 5");

    let quad = got.body(Body::Quad);
    // (x_w, y_w, z_w) = (x_m, -z_m, y_m)
    assert_close(quad.position_m, [1.0, -3.0, 2.0]);
    let q = quad.orientation_xyzw;
    for (a, b) in q.iter().zip([0.1, -0.3, 0.2, 0.927]) {
        assert!((a - b).abs() < 1e-6, "{q:?}");
    }
    let dropoff = got.body(Body::Dropoff);
    assert_eq!(dropoff.id, 3);
    assert_close(dropoff.position_m, [-0.5, 1.0, 0.25]);
    assert!(!got.body(Body::Pickup).is_tracked(), "id 2 was not in the frame");
    driver.stop();
}

#[test]
fn z_up_streams_pass_through_unrotated() {
    let (_bus, server, dest, driver, sub) = against_a_server("mczup", false);
    let quad = RigidBody {
        id: 1,
        position: [1.0, 2.0, 3.0],
        orientation: [0.0, 0.0, 0.0, 1.0],
        mean_error: 0.0,
        tracking_valid: true,
    };
    server.send_to(&datagram(9, &[quad]), dest).unwrap();
    let (got, _) = wait_for(&sub, |s| s.frame_number == 9);
    assert_close(got.expect("frame 9").body(Body::Quad).position_m, [1.0, 2.0, 3.0]);
    driver.stop();
}

#[test]
fn ignores_datagrams_from_another_source_port_and_malformed_ones() {
    let inst = instance("mcsrc");
    let _residue = InstanceResidue(inst.clone());
    let mut server = NatNetServer::bind(localhost()).unwrap();
    let rogue = UdpSocket::bind(localhost()).unwrap();
    assert_ne!(rogue.local_addr().unwrap(), server.local_addr());
    let socket = bind(localhost()).unwrap();
    let dest = socket.local_addr().unwrap();
    let driver = start_driver(&inst, settings(server.local_addr(), dest, true), socket);
    let bus = Bus::open(&inst, "test").unwrap();
    let sub = bus.subscriber(&ipc::POSE).unwrap();

    // Well-formed frames, same IP, another port: all must be dropped.
    let mut spoofed = world_frame(666);
    spoofed.bodies[0].position_m = [50.0, 50.0, 50.0];
    let mut rogue_server = NatNetServer::bind(localhost()).unwrap();
    assert_ne!(rogue_server.local_addr(), server.local_addr());
    for _ in 0..5 {
        rogue_server.send_frame(&spoofed, dest, true).unwrap();
    }
    rogue.send_to(&datagram(667, &[]), dest).unwrap();
    server.send_frame(&world_frame(100), dest, true).unwrap();
    let (got, seen) = wait_for(&sub, |s| s.frame_number == 100);
    assert!(got.is_some(), "the server's frame got through");
    assert!(
        seen.iter().all(|s| s.frame_number == 100 && s.body(Body::Quad).position_m[0] < 10.0),
        "a spoofed frame was published: {seen:?}"
    );
    let stats = driver.stop();
    assert_eq!(stats.rejected_wrong_source, 6, "{stats:?}");
    assert_eq!(stats.published, 1, "{stats:?}");
}

#[test]
fn hostile_datagrams_from_the_server_are_counted_never_published() {
    let (_bus, server, dest, driver, sub) = against_a_server("mchost", true);

    let valid = datagram(3, &[RigidBody { id: 1, tracking_valid: true, ..RigidBody::default() }]);
    let mut hostile: Vec<Vec<u8>> = Vec::new();
    // Every strict prefix of a valid frame (the header's payload size no longer fits).
    for len in 0..valid.len() {
        hostile.push(valid[..len].to_vec());
    }
    // Random bytes behind a frame-of-data header (xorshift, fixed seed).
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    for _ in 0..200 {
        let mut random = [0u8; 300];
        for b in random.iter_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *b = x as u8;
        }
        random[0] = 7;
        random[1] = 0;
        hostile.push(random.to_vec());
    }
    // A server-info reply (message 1) is not a frame of data.
    hostile.push(vec![1, 0, 0, 0]);
    let decodable = hostile.iter().filter(|d| parse_frame(d).is_ok()).count() as u64;

    // In chunks, each closed by a valid frame the test waits for, so no datagram is lost to
    // a full socket buffer.
    let mut markers = 0u64;
    for (i, chunk) in hostile.chunks(16).enumerate() {
        for d in chunk {
            server.send_to(d, dest).unwrap();
        }
        let marker = 1_000 + i as i32;
        let mut frame = valid.clone();
        frame[4..8].copy_from_slice(&marker.to_le_bytes());
        server.send_to(&frame, dest).unwrap();
        markers += 1;
        let (got, _) = wait_for(&sub, |s| s.frame_number == marker as u64);
        assert!(got.is_some(), "marker frame {marker} got through");
    }
    let stats = driver.stop();
    assert_eq!(stats.rejected_other_message, 1, "{stats:?}");
    assert_eq!(stats.published, markers + decodable, "{stats:?}");
    assert_eq!(stats.rejected_malformed, hostile.len() as u64 - 1 - decodable, "{stats:?}");
    assert!(stats.rejected_malformed >= valid.len() as u64, "every prefix is malformed: {stats:?}");
}

#[test]
fn handling_a_datagram_allocates_nothing() {
    let inst = instance("mcalloc");
    let _residue = InstanceResidue(inst.clone());
    let mut server = NatNetServer::bind(localhost()).unwrap();
    let rogue = UdpSocket::bind(localhost()).unwrap();
    let socket = bind(localhost()).unwrap();
    let dest = socket.local_addr().unwrap();
    let bus = Bus::open(&inst, "mocap").unwrap();
    let sub = bus.subscriber(&ipc::POSE).unwrap();
    let mut driver = MocapDriver::new(&settings(server.local_addr(), dest, true), socket, &bus).unwrap();

    // Warm up every path once (first publish, first log line of each kind).
    server.send_frame(&world_frame(1), dest, true).unwrap();
    rogue.send_to(&datagram(2, &[]), dest).unwrap();
    for _ in 0..2 {
        driver.poll_once();
    }
    const N: u64 = 50;
    for i in 0..N {
        server.send_frame(&world_frame(10 + i), dest, true).unwrap();
        rogue.send_to(&datagram(2, &[]), dest).unwrap();
    }
    let before = alloc_count::allocations();
    for _ in 0..2 * N {
        driver.poll_once();
    }
    let allocations = alloc_count::allocations() - before;
    let stats = driver.stats();
    assert_eq!(stats.published, N + 1, "{stats:?}");
    assert_eq!(stats.rejected_wrong_source, N + 1, "{stats:?}");
    let per_publish = allocations_per_publish(&bus);
    assert_eq!(
        allocations,
        N * per_publish,
        "allocations while handling {} datagrams, beyond iceoryx2's {per_publish} per loan",
        2 * N
    );
    while let Ok(Some(_)) = sub.receive() {}
}

/// iceoryx2 0.10 allocates the shared state of each loaned sample (an `Arc`) itself; that is
/// the IPC layer's, not the driver's, so the test discounts it.
fn allocations_per_publish(bus: &Bus) -> u64 {
    let publisher = bus.publisher(&ipc::POSE).unwrap();
    let sample = PoseSample::default();
    ipc::publish(&publisher, &sample).unwrap();
    let before = alloc_count::allocations();
    for _ in 0..10 {
        ipc::publish(&publisher, &sample).unwrap();
    }
    let per_publish = (alloc_count::allocations() - before) / 10;
    assert!(per_publish <= 1, "iceoryx2 now allocates {per_publish} times per sample");
    per_publish
}

/// Streams `frames` frames, one every `period`, to a driver loaning `loan_ahead_ns` ahead;
/// returns its counts once every sample arrived.
fn stream_at_a_steady_rate(test: &str, loan_ahead_ns: u64, frames: u64, period: Duration) -> Stats {
    let inst = instance(test);
    let _residue = InstanceResidue(inst.clone());
    let mut server = NatNetServer::bind(localhost()).unwrap();
    let socket = bind(localhost()).unwrap();
    let dest = socket.local_addr().unwrap();
    let mut settings = settings(server.local_addr(), dest, true);
    settings.loan_ahead_ns = loan_ahead_ns;
    let driver = start_driver(&inst, settings, socket);
    let bus = Bus::open(&inst, "test").unwrap();
    let sub = bus.subscriber(&ipc::POSE).unwrap();
    let period_ns = period.as_nanos() as u64;
    let start = quadpipe_shared::process::monotonic_ns();
    for i in 0..frames {
        quadpipe_shared::process::sleep_until_ns(start + i * period_ns);
        server.send_frame(&world_frame(100 + i), dest, true).unwrap();
    }
    let (last, seen) = wait_for(&sub, |s| s.frame_number == 100 + frames - 1);
    assert!(last.is_some(), "the last frame arrived ({} samples seen)", seen.len());
    let stats = driver.stop();
    assert_eq!(stats.published, frames, "{stats:?}");
    stats
}

#[test]
fn at_a_steady_frame_rate_the_pose_sample_is_loaned_before_its_frame_arrives() {
    // A lead of a fifth of the period: this VM's sleeps wake up to a few hundred µs late, more
    // than the 100 µs of the default, so with that the share here would be whatever the host did.
    let stats = stream_at_a_steady_rate("mcahead", 1_000_000, 60, Duration::from_millis(5));
    // The first two frames teach the period; after that nearly every one finds its loan.
    eprintln!("loaned ahead: {} of {} frames", stats.published_loaned_ahead, stats.published);
    assert!(stats.published_loaned_ahead >= 30, "{stats:?}");
    let off = stream_at_a_steady_rate("mcnoahead", 0, 20, Duration::from_millis(5));
    assert_eq!(off.published_loaned_ahead, 0, "{off:?}");
}

#[test]
fn frames_queued_while_the_driver_is_held_up_keep_the_times_they_arrived() {
    let inst = instance("mcstamp");
    let _residue = InstanceResidue(inst.clone());
    let mut server = NatNetServer::bind(localhost()).unwrap();
    let socket = bind(localhost()).unwrap();
    let dest = socket.local_addr().unwrap();
    let bus = Bus::open(&inst, "mocap").unwrap();
    let sub = bus.subscriber(&ipc::POSE).unwrap();
    let mut driver = MocapDriver::new(&settings(server.local_addr(), dest, true), socket, &bus).unwrap();

    // Three frames 8 ms apart, all queued before the driver reads any (it is "held up").
    const PERIOD_NS: u64 = 8_000_000;
    let start = monotonic_ns();
    let mut sent_ns = Vec::new();
    for i in 0..3 {
        sleep_until_ns(start + i * PERIOD_NS);
        sent_ns.push(monotonic_ns());
        server.send_frame(&world_frame(20 + i), dest, true).unwrap();
    }
    let mut samples: Vec<(PoseSample, u64)> = Vec::new();
    for _ in 0..20 {
        if samples.len() == 3 {
            break;
        }
        driver.poll_once();
        let read_ns = monotonic_ns();
        while let Ok(Some(sample)) = sub.receive() {
            samples.push((*sample.payload(), read_ns));
        }
    }
    assert_eq!(samples.len(), 3, "{:?}", driver.stats());
    for (i, (sample, read_ns)) in samples.iter().enumerate() {
        assert_eq!(sample.frame_number, 20 + i as u64);
        assert!(sample.stamp_ns <= *read_ns, "frame {i} stamped {} ns after it was read", sample.stamp_ns - read_ns);
        assert!(sample.stamp_ns + 1_000_000 >= sent_ns[i], "frame {i} stamped before it was sent");
    }
    for pair in samples.windows(2) {
        let gap_ns = pair[1].0.stamp_ns - pair[0].0.stamp_ns;
        assert!(gap_ns >= 5_000_000, "frames sent 8 ms apart stamped {gap_ns} ns apart");
    }
    assert_eq!(driver.stats().stamped_at_read, 0, "{:?}", driver.stats());
}

#[test]
fn a_frame_with_no_arrival_time_is_stamped_when_read_and_counted() {
    let inst = instance("mcnostamp");
    let _residue = InstanceResidue(inst.clone());
    let socket = bind(localhost()).unwrap();
    let dest = socket.local_addr().unwrap();
    let bus = Bus::open(&inst, "mocap").unwrap();
    let sub = bus.subscriber(&ipc::POSE).unwrap();
    let mut driver = MocapDriver::new(&settings(localhost(), dest, true), socket, &bus).unwrap();
    let frame = parse_frame(&datagram(4, &[])).unwrap();
    driver.handle(&Outcome::Frame { stamp_ns: 1_000, stamped_on_arrival: false, source: localhost(), frame });
    let stats = driver.stats();
    assert_eq!((stats.published, stats.stamped_at_read), (1, 1), "{stats:?}");
    let (got, _) = wait_for(&sub, |s| s.frame_number == 4);
    assert_eq!(got.expect("frame 4").stamp_ns, 1_000);
}

#[test]
fn a_repeated_or_late_datagram_is_counted_not_published() {
    let (_bus, server, dest, driver, sub) = against_a_server("mcdup", true);
    let quad = [RigidBody { id: 1, tracking_valid: true, ..RigidBody::default() }];

    // The same datagram twice (a stuck server, a duplicating network), then a late one.
    for n in [5, 5, 6, 4, 7] {
        server.send_to(&datagram(n, &quad), dest).unwrap();
    }
    let (got, seen) = wait_for(&sub, |s| s.frame_number == 7);
    assert!(got.is_some(), "frame 7 got through");
    let numbers: Vec<u64> = seen.iter().map(|s| s.frame_number).collect();
    assert_eq!(numbers, [5, 6, 7], "{seen:?}");
    let seqs: Vec<u64> = seen.iter().map(|s| s.seq).collect();
    assert_eq!(seqs, [1, 2, 3]);
    let stats = driver.stop();
    assert_eq!((stats.frames, stats.published), (5, 3), "{stats:?}");
    assert_eq!((stats.duplicate_frames, stats.out_of_order_frames), (1, 1), "{stats:?}");
}

#[test]
fn a_server_that_restarts_its_frame_numbers_is_followed_and_gaps_are_counted() {
    let (_bus, server, dest, driver, sub) = against_a_server("mcrestart", true);
    let quad = [RigidBody { id: 1, tracking_valid: true, ..RigidBody::default() }];

    // Frames 501 and 502 never arrive; then the server restarts at 1.
    for n in [500, 503, 1, 2] {
        server.send_to(&datagram(n, &quad), dest).unwrap();
    }
    let (got, seen) = wait_for(&sub, |s| s.frame_number == 2);
    assert!(got.is_some(), "frame 2 after the restart got through: {seen:?}");
    let numbers: Vec<u64> = seen.iter().map(|s| s.frame_number).collect();
    assert_eq!(numbers, [500, 503, 1, 2]);
    let stats = driver.stop();
    assert_eq!((stats.published, stats.server_restarts, stats.missed_frames), (4, 1, 2), "{stats:?}");
    assert_eq!((stats.duplicate_frames, stats.out_of_order_frames), (0, 0), "{stats:?}");
}
