//! `quadpipe spy`: what flows on a running instance's bus. Every topic of SPEC §3 that exists is
//! subscribed to (none is created); once a second a table of each one's rate, samples received,
//! gaps in its publishers' sequence numbers, its publishers and other subscribers, and how old
//! its newest sample's stamp is. `--echo TOPIC` prints every sample of one topic as it comes.
//!
//! A spy is one more subscriber: every send of every publisher writes one more queue. Run it
//! beside a flight, not inside a latency benchmark.

use super::CliError;
use quadpipe_shared::ipc::{self, Bus, IpcError, Payload, SeqTracker, Tap, Topic};
use quadpipe_shared::msg::Stamped;
use quadpipe_shared::process::{monotonic_ns, shutdown_flag, stopping};
use quadpipe_shared::values::{Number, UNTIL_STOPPED};
use serde_json::{json, Map, Value};
use std::io::Write;
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct SpyArgs {
    /// iceoryx2 instance to watch [default: $QUADPIPE_INSTANCE or main].
    #[arg(long)]
    instance: Option<String>,
    /// Stop after this many seconds, at most 86400 [default: at Ctrl-C]. Topics not there yet
    /// are looked for until then (the spy may start before the flight); if none of the
    /// instance's has appeared by then, the spy fails (exit 1).
    #[arg(long, value_parser = Number::run_seconds().hint(UNTIL_STOPPED))]
    seconds: Option<f64>,
    /// Print every sample of this topic (e.g. mocap/pose) as it arrives; if the topic has not
    /// appeared by the end of the run (`--seconds`, Ctrl-C), the spy fails (exit 1).
    #[arg(long, value_name = "TOPIC")]
    echo: Option<String>,
    /// At the end, one line of JSON with each topic's totals (instead of the tables).
    #[arg(long)]
    json: bool,
    /// System configuration file whose `control_loop.cpu` the spy keeps off [default:
    /// $QUADPIPE_CONFIG, else ./config/default.toml, else the source tree's].
    #[arg(long, value_name = "FILE")]
    config: Option<std::path::PathBuf>,
}

/// How often the topics are read: every buffer holds far more than this at its topic's rate.
const POLL: Duration = Duration::from_millis(10);
/// How often the table is printed.
const REPORT_NS: u64 = 1_000_000_000;
/// How often topics not there yet are looked for.
const LOOK_NS: u64 = 200_000_000;
/// Samples taken from one topic in one poll, at most.
const MAX_PER_POLL: usize = 4096;

/// One topic's figures at a moment.
#[derive(Debug, Clone, PartialEq)]
struct TopicStats {
    name: &'static str,
    open: bool,
    received: u64,
    gaps: u64,
    publishers: usize,
    /// Subscribers other than the spy.
    subscribers: usize,
    newest_stamp_ns: Option<u64>,
    /// When the spy subscribed.
    opened_ns: Option<u64>,
}

impl TopicStats {
    /// Age of the newest sample's stamp at `now_ns`, when the stamp is on this clock (not ahead of
    /// it, nor more than an hour behind).
    fn newest_age_ns(&self, now_ns: u64) -> Option<u64> {
        const HOUR_NS: u64 = 3_600_000_000_000;
        self.newest_stamp_ns.filter(|&s| s <= now_ns && now_ns - s < HOUR_NS).map(|s| now_ns - s)
    }

    /// Seconds since the spy subscribed (0 if it never did).
    fn watched_s(&self, now_ns: u64) -> f64 {
        self.opened_ns.map_or(0.0, |t| now_ns.saturating_sub(t) as f64 / 1e9)
    }

    fn rate_while_watched(&self, now_ns: u64) -> f64 {
        rate_hz(self.received, 0, self.watched_s(now_ns))
    }
}

trait Watch {
    fn name(&self) -> &'static str;
    /// Subscribes, if the topic's service exists now and is not subscribed yet.
    fn try_open(&mut self, bus: &Bus, now_ns: u64) -> Result<(), IpcError>;
    /// Takes what is waiting; writes each sample to `echo` when given. Fails only when the
    /// write does (the reader went away).
    fn take(&mut self, echo: Option<&mut dyn Write>) -> std::io::Result<()>;
    fn stats(&self) -> TopicStats;
}

struct Watched<T: Payload> {
    topic: &'static Topic<T>,
    tap: Option<Tap<T>>,
    tracker: SeqTracker,
    newest_stamp_ns: Option<u64>,
    opened_ns: Option<u64>,
}

impl<T: Payload + Stamped> Watch for Watched<T> {
    fn name(&self) -> &'static str {
        self.topic.name
    }

    fn try_open(&mut self, bus: &Bus, now_ns: u64) -> Result<(), IpcError> {
        if self.tap.is_none() {
            self.tap = bus.tap(self.topic)?;
            self.opened_ns = self.tap.is_some().then_some(now_ns);
        }
        Ok(())
    }

    fn take(&mut self, mut echo: Option<&mut dyn Write>) -> std::io::Result<()> {
        let Some(tap) = &self.tap else { return Ok(()) };
        for _ in 0..MAX_PER_POLL {
            let Ok(Some(sample)) = tap.subscriber.receive() else { break };
            let payload = *sample.payload();
            self.tracker.note(sample.origin(), payload.seq());
            self.newest_stamp_ns = Some(payload.stamp_ns());
            if let Some(out) = echo.as_mut() {
                writeln!(out, "{} {:?}", self.topic.name, payload)?;
            }
        }
        Ok(())
    }

    fn stats(&self) -> TopicStats {
        TopicStats {
            name: self.topic.name,
            open: self.tap.is_some(),
            received: self.tracker.received,
            gaps: self.tracker.lost(),
            publishers: self.tap.as_ref().map_or(0, |t| t.publishers()),
            subscribers: self.tap.as_ref().map_or(0, |t| t.subscribers().saturating_sub(1)),
            newest_stamp_ns: self.newest_stamp_ns,
            opened_ns: self.opened_ns,
        }
    }
}

fn watch<T: Payload + Stamped>(topic: &'static Topic<T>) -> Box<dyn Watch> {
    Box::new(Watched { topic, tap: None, tracker: SeqTracker::default(), newest_stamp_ns: None, opened_ns: None })
}

/// Every topic of SPEC §3, in [`ipc::TOPIC_NAMES`] order.
fn every_topic() -> Vec<Box<dyn Watch>> {
    vec![
        watch(&ipc::POSE),
        watch(&ipc::RC),
        watch(&ipc::SERVO_STATUS),
        watch(&ipc::PWM),
        watch(&ipc::SERVO_GOAL),
        watch(&ipc::TELEMETRY),
        watch(&ipc::TUNE),
        watch(&ipc::TUNE_RESULT),
        watch(&ipc::FC_OUTPUT),
        watch(&ipc::SIM_TRUTH),
        watch(&ipc::SIM_FAULT),
    ]
}

pub fn run(args: &SpyArgs) -> Result<(), CliError> {
    if let Some(topic) = &args.echo {
        if !ipc::TOPIC_NAMES.contains(&topic.as_str()) {
            return Err(CliError::Usage(format!(
                "--echo {topic}: no such topic; the topics are {}",
                ipc::TOPIC_NAMES.join(", ")
            )));
        }
    }
    let instance = args.instance.clone().unwrap_or_else(ipc::instance_from_env);
    ipc::validate_instance(&instance).map_err(|e| CliError::Usage(e.to_string()))?;
    quadpipe_shared::cpus::keep_tool_off_control_cpu("quadpipe spy", args.config.as_deref())?;
    let stop = shutdown_flag();
    let _residue = ipc::InstanceResidue(instance.clone());
    let bus = Bus::open(&instance, "quadpipe-spy").map_err(|e| CliError::Failed(e.to_string()))?;
    let mut topics = every_topic();
    let started = monotonic_ns();
    let end = args.seconds.map(|s| started.saturating_add(quadpipe_shared::s_to_ns(s)));
    if !args.json {
        // Not `eprintln!`: a terminal gone (`spy 2>&1 | head`) must not make it panic.
        let until = if end.is_some() { "" } else { " (Ctrl-C to stop)" };
        let _ = writeln!(std::io::stderr(), "spy: watching instance {instance:?}{until}");
    }
    let mut previous: Vec<u64> = vec![0; topics.len()];
    let mut last_report = started;
    let mut next_look = started;
    // The last error opening each topic (a topic is retried until it opens).
    let mut failures = std::collections::BTreeMap::new();
    let mut stdout = std::io::stdout().lock();
    // Whoever reads stdout went away (`spy --echo … | head`): stop as at the end.
    let mut reader_gone = false;
    while !reader_gone {
        let now = monotonic_ns();
        if stopping(&stop) || end.is_some_and(|e| now >= e) {
            break;
        }
        if now >= next_look {
            for t in topics.iter_mut() {
                if let Err(e) = t.try_open(&bus, now) {
                    failures.insert(t.name(), e.to_string());
                }
            }
            next_look = now + LOOK_NS;
        }
        reader_gone |= take_all(&mut topics, args.echo.as_deref(), &mut stdout).is_err();
        let now = monotonic_ns();
        if now >= last_report + REPORT_NS && !args.json && args.echo.is_none() {
            let stats: Vec<TopicStats> = topics.iter().map(|t| t.stats()).collect();
            let window_s = (now - last_report) as f64 / 1e9;
            let rates: Vec<f64> = stats.iter().zip(&previous).map(|(s, &p)| rate_hz(s.received, p, window_s)).collect();
            let t = table(&stats, &rates, now, &format!("{:.1} s", (now - started) as f64 / 1e9));
            reader_gone |= writeln!(stdout, "{t}").and_then(|()| stdout.flush()).is_err();
            previous = stats.iter().map(|s| s.received).collect();
            last_report = now;
        }
        let left = end.map_or(POLL, |e| Duration::from_nanos(e.saturating_sub(monotonic_ns())).min(POLL));
        std::thread::sleep(left);
    }
    if !reader_gone {
        reader_gone = take_all(&mut topics, args.echo.as_deref(), &mut stdout).is_err();
    }
    let now = monotonic_ns();
    let stats: Vec<TopicStats> = topics.iter().map(|t| t.stats()).collect();
    let seconds = (now - started) as f64 / 1e9;
    let failures: Vec<String> = failures.iter().map(|(topic, e)| format!("{topic}: {e}")).collect();
    for f in &failures {
        let _ = writeln!(std::io::stderr(), "spy: could not watch {f}");
    }
    if !reader_gone {
        let end_of_run = if args.json {
            Some(summary_json(&instance, &stats, seconds, now, &failures).to_string())
        } else if args.echo.is_some() {
            None
        } else {
            let rates: Vec<f64> = stats.iter().map(|s| s.rate_while_watched(now)).collect();
            Some(table(&stats, &rates, now, &format!("whole run, {seconds:.1} s")))
        };
        if let Some(end_of_run) = end_of_run {
            let _ = writeln!(stdout, "{end_of_run}");
        }
    }
    // Nothing of the instance was running: that is what the spy found, and it is not a success.
    if stats.iter().all(|s| !s.open) {
        return Err(CliError::Failed(format!(
            "no topic of instance {instance:?} appeared in {seconds:.1} s: is `quadpipe up --instance {instance}` \
             running?"
        )));
    }
    if let Some(echoed) = args.echo.as_deref() {
        let appeared = topics.iter().zip(&stats).any(|(t, s)| t.name() == echoed && s.open);
        if !appeared {
            return Err(CliError::Failed(format!(
                "--echo {echoed}: the topic did not appear on instance {instance:?} in {seconds:.1} s (other topics did)"
            )));
        }
    }
    Ok(())
}

/// Takes what waits on every topic, echoing the `echo` topic's samples to `out`.
fn take_all(topics: &mut [Box<dyn Watch>], echo: Option<&str>, out: &mut dyn Write) -> std::io::Result<()> {
    for t in topics.iter_mut() {
        let echoed = echo == Some(t.name());
        t.take(echoed.then_some(&mut *out))?;
    }
    Ok(())
}

/// The table of every topic: `rates` (one per topic) and the totals since the spy started.
fn table(stats: &[TopicStats], rates: &[f64], now_ns: u64, heading: &str) -> String {
    let mut out = format!(
        "--- {heading} ---\n{:<20} {:>9} {:>9} {:>6} {:>5} {:>5} {:>11}",
        "topic", "rate Hz", "received", "gaps", "pubs", "subs", "newest age"
    );
    for (i, s) in stats.iter().enumerate() {
        if !s.open {
            out.push_str(&format!("\n{:<20} {:>9}", s.name, "(none)"));
            continue;
        }
        let rate = rates.get(i).copied().unwrap_or(0.0);
        let age = s.newest_age_ns(now_ns).map_or("-".to_string(), |a| format!("{:.1} ms", a as f64 / 1e6));
        out.push_str(&format!(
            "\n{:<20} {:>9.1} {:>9} {:>6} {:>5} {:>5} {:>11}",
            s.name, rate, s.received, s.gaps, s.publishers, s.subscribers, age
        ));
    }
    out
}

fn rate_hz(received: u64, before: u64, window_s: f64) -> f64 {
    if window_s > 0.0 {
        received.saturating_sub(before) as f64 / window_s
    } else {
        0.0
    }
}

fn summary_json(instance: &str, stats: &[TopicStats], seconds: f64, now_ns: u64, failures: &[String]) -> Value {
    let mut topics = Map::new();
    for s in stats {
        topics.insert(
            s.name.to_string(),
            json!({
                "open": s.open,
                "received": s.received,
                "rate_hz": s.rate_while_watched(now_ns),
                "watched_s": s.watched_s(now_ns),
                "gaps": s.gaps,
                "publishers": s.publishers,
                "subscribers": s.subscribers,
                "newest_age_ns": s.newest_age_ns(now_ns),
            }),
        );
    }
    // Where the spy ran: off the control loop's CPU.
    let cpus = quadpipe_shared::cpus::cpus_allowed_now();
    json!({ "instance": instance, "seconds": seconds, "topics": topics, "errors": failures, "cpus": cpus })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(name: &'static str, open: bool, received: u64, stamp: Option<u64>) -> TopicStats {
        TopicStats {
            name,
            open,
            received,
            gaps: 0,
            publishers: 1,
            subscribers: 2,
            newest_stamp_ns: stamp,
            opened_ns: None,
        }
    }

    #[test]
    fn every_topic_is_watched_once_in_the_listed_order() {
        let names: Vec<&str> = every_topic().iter().map(|t| t.name()).collect();
        assert_eq!(names, ipc::TOPIC_NAMES.to_vec());
    }

    #[test]
    fn the_rate_is_over_the_window_and_an_empty_window_has_none() {
        assert_eq!(rate_hz(360, 240, 1.0), 120.0);
        assert_eq!(rate_hz(100, 0, 2.0), 50.0);
        assert_eq!(rate_hz(5, 0, 0.0), 0.0);
        assert_eq!(rate_hz(3, 5, 1.0), 0.0, "a count never runs backwards into a negative rate");
    }

    #[test]
    fn a_stamp_not_on_this_clock_has_no_age() {
        let now = 10_000_000_000_000;
        assert_eq!(stats("a", true, 1, Some(now - 3_000_000)).newest_age_ns(now), Some(3_000_000));
        assert_eq!(stats("a", true, 1, Some(now + 1)).newest_age_ns(now), None, "ahead of now");
        assert_eq!(stats("a", true, 1, Some(5)).newest_age_ns(now), None, "hours behind: another clock");
        assert_eq!(stats("a", true, 0, None).newest_age_ns(now), None);
    }

    #[test]
    fn the_table_has_a_row_per_topic_and_marks_the_absent_ones() {
        let now = 10_000_000_000_000;
        let t = table(
            &[stats("mocap/pose", true, 360, Some(now - 2_500_000)), stats("rc/input", false, 0, None)],
            &[120.0, 0.0],
            now,
            "3.0 s",
        );
        let rows: Vec<&str> = t.lines().collect();
        assert_eq!(rows.len(), 4, "{t}");
        assert!(rows[0].contains("3.0 s"), "{t}");
        let pose: Vec<&str> = rows[2].split_whitespace().collect();
        assert_eq!(pose, ["mocap/pose", "120.0", "360", "0", "1", "2", "2.5", "ms"], "{t}");
        assert!(rows[3].starts_with("rc/input") && rows[3].contains("(none)"), "{t}");
    }
}
