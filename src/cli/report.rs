//! `quadpipe report FILE.mcap`: what a recorded flight did, from the flight core's own outputs:
//! time in each mission and failsafe state, the position error and the PWM of each stick while
//! the outer loop flew (how far each stick travelled), the picks and releases; and a plot (SVG)
//! of position against set point, the PWM sent and the position error over the flight.

use super::flight_file::{Cut, FlightFile, Item};
use super::{print_json, CliError};
use plotters::prelude::*;
use quadpipe_shared::failsafe::FailsafeState;
use quadpipe_shared::fsm::QuadState;
use quadpipe_shared::record::CycleRecord;
use quadpipe_shared::stdout_line;
use quadpipe_shared::values::Claimed;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// A recording made by `quadpipe up --record FILE`, `quadpipe record --out FILE` or `quadpipe sim --record FILE`.
    #[arg(value_name = "FILE.mcap")]
    file: PathBuf,
    /// Where the plot goes [default: FILE with the extension .svg].
    #[arg(long, value_name = "FILE.svg")]
    out: Option<PathBuf>,
    /// Print the figures as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Points a plotted series keeps at most (more only thickens the lines).
const MAX_POINTS: usize = 4000;

/// The points to plot, one every `stride` cycles from the first: when the buffer fills, every
/// other point goes and the stride doubles, so that it spans the whole flight in bounded memory.
#[derive(Debug, Default)]
struct Thinned {
    points: Vec<Point>,
    stride: u64,
    /// Points offered so far.
    offered: u64,
    /// The latest point offered, kept so that the plot ends where the flight did.
    latest: Option<Point>,
}

impl Thinned {
    fn add(&mut self, point: Point) {
        self.stride = self.stride.max(1);
        if self.offered % self.stride == 0 {
            if self.points.len() == 2 * MAX_POINTS {
                let mut i = 0;
                self.points.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride *= 2;
            }
            if self.offered % self.stride == 0 {
                self.points.push(point);
            }
        }
        self.offered += 1;
        self.latest = Some(point);
    }

    /// The points to plot, the latest last, at most `MAX_POINTS + 1`.
    fn plotted(&self) -> Vec<Point> {
        let step = self.points.len().div_ceil(MAX_POINTS).max(1);
        let mut points: Vec<Point> = self.points.iter().step_by(step).copied().collect();
        if let Some(latest) = self.latest.filter(|l| points.last().is_none_or(|p| p.t_s < l.t_s)) {
            points.push(latest);
        }
        points
    }
}

/// Sub-buckets per power of two of [`Distances`]: a distance is known to 1 part in 2^12.
const SUB_BUCKETS: usize = 1 << 11;
/// Powers of two [`Distances`] spans, from 2^-20 m (~1 µm) to 2^10 m; ones outside count at
/// the ends (the maximum is kept exact).
const OCTAVES: usize = 30;
const LOWEST_OCTAVE: i32 = -20;

/// Distances (≥ 0, finite) in bounded memory: their count, maximum, and a log-linear histogram
/// to read percentiles from, each to within 1 part in 4096 of the value (or 1 µm, below 1 µm).
#[derive(Debug)]
struct Distances {
    count: u64,
    max: f64,
    min: f64,
    buckets: Box<[u64]>,
}

impl Default for Distances {
    fn default() -> Self {
        Distances { count: 0, max: 0.0, min: f64::INFINITY, buckets: vec![0; SUB_BUCKETS * OCTAVES].into_boxed_slice() }
    }
}

impl Distances {
    fn bucket(d: f64) -> usize {
        let lowest = 2f64.powi(LOWEST_OCTAVE);
        if d < lowest {
            return 0;
        }
        // d = 2^e · m, m in [1, 2).
        let e = d.log2().floor() as i32;
        let octave = (e - LOWEST_OCTAVE).clamp(0, OCTAVES as i32 - 1);
        let m = d / 2f64.powi(LOWEST_OCTAVE + octave);
        let sub = (((m - 1.0) * SUB_BUCKETS as f64) as usize).min(SUB_BUCKETS - 1);
        octave as usize * SUB_BUCKETS + sub
    }

    /// The middle of bucket `i`.
    fn value_of(i: usize) -> f64 {
        let (octave, sub) = (i / SUB_BUCKETS, i % SUB_BUCKETS);
        2f64.powi(LOWEST_OCTAVE + octave as i32) * (1.0 + (sub as f64 + 0.5) / SUB_BUCKETS as f64)
    }

    fn add(&mut self, d: f64) {
        self.count += 1;
        self.max = self.max.max(d);
        self.min = self.min.min(d);
        self.buckets[Self::bucket(d)] += 1;
    }

    /// The distance of rank `round((count − 1) · p)` in ascending order, as the middle of its
    /// bucket (within the smallest and largest seen).
    fn percentile(&self, p: f64) -> Option<f64> {
        let rank = ((self.count.checked_sub(1)? as f64) * p).round() as u64;
        let mut seen = 0;
        let i = self.buckets.iter().position(|n| {
            seen += n;
            seen > rank
        })?;
        Some(Self::value_of(i).clamp(self.min, self.max))
    }
}

/// One plotted instant.
#[derive(Debug, Clone, Copy)]
struct Point {
    t_s: f64,
    position: [f64; 3],
    setpoint: [f64; 3],
    pwm: [f64; 4],
    error_m: f64,
}

/// Figures over the whole flight, and the points to plot.
#[derive(Debug, Default)]
struct Flight {
    cycles: u64,
    first_ns: Option<u64>,
    last_ns: u64,
    quad_cycles: BTreeMap<&'static str, u64>,
    failsafe_cycles: BTreeMap<&'static str, u64>,
    /// Position error norms of the cycles where the outer loop flew, m.
    errors: Distances,
    last: Option<CycleRecord>,
    points: Thinned,
    sticks: StickActivity,
    /// Records passed over because they could not be read, and why the first could not.
    damaged: u64,
    first_damage: Option<String>,
}

/// The PWM sent per stick while the outer loop flew: how far it travelled (the sum of its
/// changes between consecutive cycles) and how its values spread. A stick that travels far with
/// little effect on the flight is chattering on noise.
#[derive(Debug)]
struct StickActivity {
    cycles: u64,
    /// Consecutive flown cycles the travel was summed over.
    intervals: u64,
    travel_us: [f64; 4],
    previous: Option<[u16; 4]>,
    /// Per stick, the cycles at each µs from 1000 to 2000 (values outside it at the ends).
    histogram: Box<[[u64; 1001]; 4]>,
}

impl Default for StickActivity {
    fn default() -> Self {
        StickActivity {
            cycles: 0,
            intervals: 0,
            travel_us: [0.0; 4],
            previous: None,
            histogram: Box::new([[0; 1001]; 4]),
        }
    }
}

/// The sticks in the order `StickActivity` keeps them.
const STICKS: [&str; 4] = ["thrust", "pitch", "roll", "yaw"];

impl StickActivity {
    fn add(&mut self, pwm: Option<[u16; 4]>) {
        let Some(pwm) = pwm else {
            self.previous = None;
            return;
        };
        self.cycles += 1;
        self.intervals += u64::from(self.previous.is_some());
        for (i, us) in pwm.iter().enumerate() {
            if let Some(previous) = self.previous {
                self.travel_us[i] += f64::from(us.abs_diff(previous[i]));
            }
            self.histogram[i][usize::from(us.clamp(&1000, &2000) - 1000)] += 1;
        }
        self.previous = Some(pwm);
    }

    fn percentile_us(&self, stick: usize, p: f64) -> Option<u64> {
        let rank = ((self.cycles.checked_sub(1)? as f64) * p).round() as u64;
        let mut seen = 0;
        self.histogram[stick]
            .iter()
            .position(|n| {
                seen += n;
                seen > rank
            })
            .map(|i| 1000 + i as u64)
    }

    fn to_json(&self, seconds_per_cycle: f64) -> Value {
        let flown_s = self.intervals as f64 * seconds_per_cycle;
        let per_stick: serde_json::Map<String, Value> = STICKS
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let travel = if flown_s > 0.0 { Some(self.travel_us[i] / flown_s) } else { None };
                let p = |q| self.percentile_us(i, q);
                let stick = json!({ "travel_us_per_s": travel, "p1_us": p(0.01), "p50_us": p(0.5), "p99_us": p(0.99) });
                (name.to_string(), stick)
            })
            .collect();
        json!({ "cycles": self.cycles, "sticks": per_stick })
    }
}

impl Flight {
    fn add(&mut self, r: &CycleRecord) {
        let t = &r.telemetry;
        self.cycles += 1;
        let first = *self.first_ns.get_or_insert(r.now_ns);
        self.last_ns = r.now_ns;
        let quad = QuadState::from_u8(t.quad_state).map_or("unknown", |q| q.name());
        *self.quad_cycles.entry(quad).or_default() += 1;
        let failsafe = FailsafeState::from_u8(t.failsafe).map_or("unknown", |f| f.name());
        *self.failsafe_cycles.entry(failsafe).or_default() += 1;
        let error_m = t.position_error_m.iter().map(|e| e * e).sum::<f64>().sqrt();
        // The core reports an error of exactly zero (and the position as set point) when the
        // outer loop does not fly.
        let flew = t.position_error_m != [0.0; 3];
        if flew && error_m.is_finite() {
            self.errors.add(error_m);
        }
        self.sticks.add(flew.then_some([r.pwm.thrust_us, r.pwm.pitch_us, r.pwm.roll_us, r.pwm.yaw_us]));
        self.points.add(Point {
            t_s: r.now_ns.saturating_sub(first) as f64 / 1e9,
            position: t.position_m,
            setpoint: t.setpoint_m,
            pwm: [r.pwm.thrust_us, r.pwm.pitch_us, r.pwm.roll_us, r.pwm.yaw_us].map(f64::from),
            error_m: if flew { error_m } else { f64::NAN },
        });
        self.last = Some(*r);
    }

    fn seconds(&self) -> f64 {
        self.first_ns.map_or(0.0, |f| self.last_ns.saturating_sub(f) as f64 / 1e9)
    }

    fn to_json(&self, file: &Path, plot: &Path, cut: &Cut) -> Value {
        let period_s = if self.cycles > 1 { self.seconds() / (self.cycles - 1) as f64 } else { 0.0 };
        let seconds = |m: &BTreeMap<&'static str, u64>| -> BTreeMap<String, f64> {
            m.iter().map(|(k, n)| (k.to_string(), *n as f64 * period_s)).collect()
        };
        let errors = &self.errors;
        let last = self.last.map(|r| r.telemetry);
        json!({
            "file": file.display().to_string(),
            "plot": plot.display().to_string(),
            "cycles": self.cycles,
            "seconds": self.seconds(),
            "file_complete": *cut == Cut::End,
            "damaged": self.damaged,
            "first_damage": self.first_damage,
            "quad_state_seconds": seconds(&self.quad_cycles),
            "failsafe_seconds": seconds(&self.failsafe_cycles),
            "setpoint_distance_m": {
                "cycles": errors.count,
                "p50": errors.percentile(0.5),
                "p99": errors.percentile(0.99),
                "max": (errors.count > 0).then_some(errors.max),
            },
            "stick_activity": self.sticks.to_json(period_s),
            "picks": last.map(|t| t.picks),
            "releases": last.map(|t| t.releases),
        })
    }
}

pub fn run(args: &ReportArgs) -> Result<(), CliError> {
    let plot = args.out.clone().unwrap_or_else(|| args.file.with_extension("svg"));
    if plot.extension().is_none_or(|e| !e.eq_ignore_ascii_case("svg")) {
        return Err(CliError::Usage(format!("--out {}: the plot is SVG; name a .svg file", plot.display())));
    }
    let file = FlightFile::open(&args.file).map_err(CliError::Usage)?;
    // Opened now (not truncated): a plot that cannot be written is a bad argument, found before
    // the recording is read; one the claim created is removed if no plot is drawn.
    let claimed = Claimed::file("--out", &plot).map_err(CliError::Usage)?;
    if same_file(&args.file, &plot) {
        return Err(CliError::Usage(format!(
            "--out {}: is the recording itself ({}); the plot would be written over it: name another .svg",
            plot.display(),
            args.file.display()
        )));
    }
    file.config().map_err(CliError::Usage)?;
    let stop = quadpipe_shared::process::shutdown_flag();
    let mut flight = Flight::default();
    let cut = file
        .for_each(|item| {
            match item {
                Item::Cycle(r) => flight.add(r),
                Item::Damaged { why, .. } => {
                    flight.damaged += 1;
                    flight.first_damage.get_or_insert(why);
                }
                Item::Keyframe(_) | Item::UnreadableKeyframe(_) => {}
            }
            !quadpipe_shared::process::stopping(&stop)
        })
        .map_err(CliError::Usage)?;
    if quadpipe_shared::process::stopping(&stop) && cut == Cut::Stopped {
        // `claimed` goes with the return: a plot file this run created is removed.
        return Err(CliError::Interrupted(format!(
            "report: stopped by a signal while reading {} ({} cycle records read); no plot written",
            args.file.display(),
            flight.cycles
        )));
    }
    if flight.cycles == 0 {
        return Err(CliError::Failed(match &flight.first_damage {
            Some(why) => format!(
                "{}: no cycle record could be read: {} damaged (the first: {why})",
                args.file.display(),
                flight.damaged
            ),
            None => format!("{}: no cycle records to report on", args.file.display()),
        }));
    }
    draw(&flight, &plot).map_err(|e| CliError::Failed(format!("cannot draw {}: {e}", plot.display())))?;
    claimed.keep();
    let summary = flight.to_json(&args.file, &plot, &cut);
    if args.json {
        print_json(&summary);
    } else {
        print_text(&summary, &cut);
    }
    Ok(())
}

fn print_text(s: &Value, cut: &Cut) {
    for line in text(s, cut) {
        stdout_line!("{line}");
    }
}

/// The report as text, a line each.
fn text(s: &Value, cut: &Cut) -> Vec<String> {
    let mut lines = Vec::new();
    lines.push(format!(
        "quadpipe report: {}: {} cycles, {:.1} s",
        s["file"].as_str().unwrap_or(""),
        s["cycles"],
        s["seconds"].as_f64().unwrap_or(0.0)
    ));
    match cut {
        Cut::Truncated(why) => lines.push(format!("  the file ends early ({why}): reported what it holds")),
        Cut::Damaged(why) => {
            lines.push(format!("  DAMAGED: {why}, so nothing after it can be read: reported what came before"))
        }
        Cut::End | Cut::Stopped => {}
    }
    if let Some(why) = s["first_damage"].as_str() {
        lines.push(format!("  {} damaged records passed over (the first: {why})", s["damaged"]));
    }
    for (title, key) in [("mission state", "quad_state_seconds"), ("failsafe", "failsafe_seconds")] {
        let parts: Vec<String> = s[key]
            .as_object()
            .into_iter()
            .flatten()
            .map(|(k, v)| format!("{k} {:.1} s", v.as_f64().unwrap_or(0.0)))
            .collect();
        lines.push(format!("  {title}: {}", parts.join(", ")));
    }
    let e = &s["setpoint_distance_m"];
    let m = |k: &str| e[k].as_f64().map_or("-".to_string(), |v| format!("{v:.3}"));
    lines.push(format!(
        "  distance to the set point while flying, m: p50 {} p99 {} max {} ({} cycles)",
        m("p50"),
        m("p99"),
        m("max"),
        e["cycles"]
    ));
    let sticks = &s["stick_activity"]["sticks"];
    let parts: Vec<String> = STICKS
        .iter()
        .map(|name| {
            let k = &sticks[*name];
            format!("{name} {:.0} µs/s ({}–{})", k["travel_us_per_s"].as_f64().unwrap_or(0.0), k["p1_us"], k["p99_us"])
        })
        .collect();
    match s["stick_activity"]["cycles"].as_u64() {
        Some(0) | None => lines.push("  stick travel while flying: none (the outer loop never flew)".into()),
        Some(_) => lines.push(format!("  stick travel while flying (p1–p99 µs): {}", parts.join(", "))),
    }
    lines.push(format!("  picks {} releases {}", s["picks"], s["releases"]));
    lines.push(format!("  plot: {}", s["plot"].as_str().unwrap_or("")));
    lines
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;
type Panel<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;
type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// One panel over the flight's time, `y` on the vertical axis, its mesh drawn.
fn time_chart<'a, 'b>(
    panel: &'a Panel<'b>,
    caption: &str,
    t_end: f64,
    y: std::ops::Range<f64>,
) -> Result<Chart<'a, 'b>, Box<dyn std::error::Error>> {
    let mut chart = ChartBuilder::on(panel)
        .caption(caption, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_end, y)?;
    chart.configure_mesh().x_desc("s").draw()?;
    Ok(chart)
}

fn draw(flight: &Flight, path: &Path) -> DrawResult {
    let points = flight.points.plotted();
    let t_end = points.last().map_or(1.0, |p| p.t_s).max(1e-3);
    let root = SVGBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((3, 1));
    let axes = [("x", RED), ("y", GREEN), ("z", BLUE)];

    let range = |values: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) =
            values.filter(|v| v.is_finite()).fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
        if lo > hi {
            (0.0, 1.0)
        } else {
            let pad = ((hi - lo) * 0.05).max(0.05);
            (lo - pad, hi + pad)
        }
    };

    let (lo, hi) = range(&mut points.iter().flat_map(|p| p.position.into_iter().chain(p.setpoint)));
    let mut chart = time_chart(&panels[0], "position (solid) and set point (thin), m", t_end, lo..hi)?;
    for (i, (name, color)) in axes.iter().enumerate() {
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.t_s, p.position[i])), color.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 15, y)], color.stroke_width(2)));
        chart.draw_series(LineSeries::new(points.iter().map(|p| (p.t_s, p.setpoint[i])), color.mix(0.5)))?;
    }
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE.mix(0.8)).draw()?;

    let (lo, hi) = range(&mut points.iter().flat_map(|p| p.pwm));
    let mut chart = time_chart(&panels[1], "PWM sent, µs", t_end, lo..hi)?;
    for (i, (name, color)) in [("thrust", BLACK), ("pitch", RED), ("roll", GREEN), ("yaw", BLUE)].iter().enumerate() {
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.t_s, p.pwm[i])), color))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 15, y)], color));
    }
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE.mix(0.8)).draw()?;

    let (_, hi) = range(&mut points.iter().map(|p| p.error_m));
    let mut chart =
        time_chart(&panels[2], "distance to the set point while the outer loop flies, m", t_end, 0.0..hi.max(0.01))?;
    // Gaps (not flying) break the line rather than joining across them.
    for run in points.split(|p| !p.error_m.is_finite()).filter(|r| !r.is_empty()) {
        chart.draw_series(LineSeries::new(run.iter().map(|p| (p.t_s, p.error_m)), MAGENTA))?;
    }
    root.present()?;
    Ok(())
}

/// Whether two paths name one file (one through a link, say).
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(a), Ok(b)) => (a.dev(), a.ino()) == (b.dev(), b.ino()),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stick_activity_sums_the_travel_between_flown_cycles_and_reads_percentiles() {
        let mut a = StickActivity::default();
        a.add(Some([1500, 1500, 1500, 1500]));
        a.add(Some([1510, 1490, 1500, 2100]));
        a.add(None); // not flying: no travel counted across the gap
        a.add(Some([1400, 1500, 1500, 900]));
        assert_eq!(a.cycles, 3);
        assert_eq!(a.travel_us, [10.0, 10.0, 0.0, 600.0]);
        assert_eq!([0.0, 0.5, 1.0].map(|p| a.percentile_us(0, p)), [Some(1400), Some(1500), Some(1510)]);
        // Values outside 1000–2000 count at the ends.
        assert_eq!([0.0, 1.0].map(|p| a.percentile_us(3, p)), [Some(1000), Some(2000)]);
        assert_eq!(StickActivity::default().percentile_us(0, 0.5), None);
        let json = a.to_json(0.001);
        // Over the one interval between flown cycles (the gap breaks the second).
        assert_eq!(json["sticks"]["pitch"]["travel_us_per_s"].as_f64(), Some(10.0 / 0.001));
    }

    fn point(cycle: u64) -> Point {
        Point { t_s: cycle as f64 * 1e-3, position: [0.0; 3], setpoint: [0.0; 3], pwm: [1500.0; 4], error_m: 0.1 }
    }

    #[test]
    fn the_points_kept_to_plot_stay_bounded_and_span_the_whole_flight_evenly() {
        let mut thinned = Thinned::default();
        // An hour at 1 kHz, and a little.
        let cycles = 3_600_007;
        for cycle in 0..cycles {
            thinned.add(point(cycle));
            assert!(thinned.points.len() <= 2 * MAX_POINTS, "{} points after {cycle} cycles", thinned.points.len());
        }
        let plotted = thinned.plotted();
        assert!(plotted.len() > MAX_POINTS / 2 && plotted.len() <= MAX_POINTS + 1, "{}", plotted.len());
        assert_eq!(plotted[0].t_s, 0.0);
        assert_eq!(plotted.last().map(|p| p.t_s), Some((cycles - 1) as f64 * 1e-3));
        // Evenly spaced (but for the last, the flight's end).
        let step = plotted[1].t_s - plotted[0].t_s;
        assert!(plotted[..plotted.len() - 1].windows(2).all(|w| ((w[1].t_s - w[0].t_s) - step).abs() < 1e-6));
        // A short flight keeps every cycle.
        let mut short = Thinned::default();
        (0..100).for_each(|cycle| short.add(point(cycle)));
        assert_eq!(short.plotted().len(), 100);
    }

    #[test]
    fn the_distance_percentiles_are_the_sorted_distances_to_1_part_in_4096_and_the_max_exact() {
        let mut distances = Distances::default();
        // Spread over six decades, in no order.
        let mut all: Vec<f64> =
            (0..200_001u64).map(|i| 1e-5 * 10f64.powf(((i * 7919) % 200_001) as f64 / 33_333.5)).collect();
        all.push(0.0);
        all.iter().for_each(|d| distances.add(*d));
        all.sort_by(f64::total_cmp);
        for p in [0.0, 0.01, 0.5, 0.99, 1.0] {
            let exact = all[((all.len() as f64 - 1.0) * p).round() as usize];
            let read = distances.percentile(p).unwrap();
            assert!((read - exact).abs() <= (exact / 4096.0).max(1e-6), "p{p}: {read} against {exact}");
        }
        assert_eq!((distances.count, distances.max), (all.len() as u64, *all.last().unwrap()));
        assert_eq!(Distances::default().percentile(0.5), None);
    }

    #[test]
    fn a_flight_that_never_flew_reports_no_stick_figures_rather_than_nulls() {
        let mut flight = Flight::default();
        for seq in 0..50 {
            flight.add(&CycleRecord { seq, now_ns: seq * 1_000_000, ..Default::default() });
        }
        let summary = flight.to_json(Path::new("f.mcap"), Path::new("f.svg"), &Cut::End);
        let said = text(&summary, &Cut::End).join("\n");
        assert!(!said.contains("null"), "{said}");
        assert!(said.contains("stick travel while flying: none"), "{said}");
        assert!(said.contains("p50 - p99 - max - (0 cycles)"), "{said}");
    }
}
