//! The SVG plots of a matrix run: across scenarios, the tracking error and the operator's
//! effort against the link's delay, the time in HOLD against random loss and the recovery
//! against an outage's length; per scenario, its timeline (tracking error, the delay
//! configured and measured, the slave's state, the faults). A plot without data is skipped,
//! and so are scenarios whose run failed (`error`: their metrics measure nothing).

use std::collections::BTreeSet;
use std::ops::Range;
use std::path::Path;

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::report::{Report, ScenarioReport, Timeline, Verdict};
use crate::scenario::{Direction, Fault, Mode, Transport};

/// The re-arm target after the link's return, ms. It is `crate::metrics::RECOVERY_MS`,
/// repeated here so that the plots do not depend on the metrics module.
const RECOVERY_TARGET_MS: f64 = 300.0;

/// Size of the plots across scenarios, px.
const SIZE: (u32, u32) = (900, 500);
/// Size of a timeline, px.
const TIMELINE_SIZE: (u32, u32) = (900, 640);
/// Room for the y labels and their description, px (the same on every panel of a timeline,
/// so that their time axes line up).
const Y_LABEL_PX: u32 = 64;
/// Margin around a chart, px.
const MARGIN: u32 = 12;
/// The axes' tick labels.
const LABEL_FONT: (&str, u32) = ("sans-serif", 12);
/// The axes' descriptions.
const DESC_FONT: (&str, u32) = ("sans-serif", 14);

const BLUE: RGBColor = RGBColor(31, 87, 180);
const RED: RGBColor = RGBColor(200, 40, 40);
const GREEN: RGBColor = RGBColor(40, 160, 70);
const ORANGE: RGBColor = RGBColor(235, 140, 20);
const PURPLE: RGBColor = RGBColor(130, 50, 170);
const GREY: RGBColor = RGBColor(160, 160, 160);
const DARK_GREY: RGBColor = RGBColor(90, 90, 90);
const INIT_COLOUR: RGBColor = RGBColor(150, 175, 210);

/// The file of the tracking error against the delay.
const TRACKING_FILE: &str = "tracking-vs-delay.svg";
/// The file of the effort against the delay.
const EFFORT_FILE: &str = "effort-vs-delay.svg";
/// The file of the time in HOLD against the loss.
const HOLD_FILE: &str = "hold-vs-loss.svg";
/// The file of the recovery against the outage's length.
const RECOVERY_FILE: &str = "recovery-vs-outage.svg";

/// Writes every plot of a report into `dir` (created if needed) and returns the file names
/// written (relative to `dir`), in a stable order: the plots across scenarios, then one
/// timeline per scenario (`timeline-<name>.svg`) in the order of `timelines`.
///
/// # Errors
///
/// When `dir` cannot be created or a plot cannot be drawn or written.
pub fn write_all(dir: &Path, report: &Report, timelines: &[Timeline]) -> Result<Vec<String>> {
    let mut written = Vec::new();
    // Created before the first plot only: nothing to draw leaves no directory behind.
    let make_dir =
        || std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()));
    for plot in summary_plots(report) {
        if plot.has_data() {
            make_dir()?;
            draw_xy(&dir.join(plot.file), &plot)?;
            written.push(plot.file.to_owned());
        }
    }
    let mut names = BTreeSet::new();
    for tl in timelines {
        let file = timeline_file(&tl.name);
        // A name seen twice would overwrite the first one's plot: the first one stays.
        if !timeline_has_data(tl) || !names.insert(file.clone()) {
            continue;
        }
        make_dir()?;
        draw_timeline(&dir.join(&file), tl)?;
        written.push(file);
    }
    Ok(written)
}

/// The file name of scenario `name`'s timeline plot, `timeline-<name>.svg` (the name made
/// safe for a file name: see [`file_safe`]).
pub(crate) fn timeline_file(name: &str) -> String {
    format!("timeline-{}.svg", file_safe(name))
}

/// `name` with anything but ASCII letters, digits, `.`, `-` and `_` replaced by `_`.
fn file_safe(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "_".to_owned() } else { s }
}

// ---------------------------------------------------------------------------------------
// The data of the plots across scenarios.

/// One series of an x-y plot.
struct Series {
    /// Its legend.
    label: String,
    /// Its points, sorted by x.
    points: Vec<(f64, f64)>,
    /// Its colour.
    colour: RGBColor,
    /// Dashed (a reference, or a second quantity of the same colour) rather than solid.
    dashed: bool,
    /// A marker on every point.
    markers: bool,
}

impl Series {
    /// A solid line with markers through `points` (sorted here).
    fn new(label: impl Into<String>, points: Vec<(f64, f64)>, colour: RGBColor) -> Self {
        let mut points = points;
        points.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
        Self {
            label: label.into(),
            points,
            colour,
            dashed: false,
            markers: true,
        }
    }

    /// The same, dashed.
    fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }

    /// The same, without markers.
    fn plain(mut self) -> Self {
        self.markers = false;
        self
    }
}

/// An x-y plot across scenarios.
struct XyPlot {
    /// File name.
    file: &'static str,
    /// Title.
    title: String,
    /// The x axis' description, with its unit.
    x_desc: &'static str,
    /// The y axis'.
    y_desc: &'static str,
    /// A logarithmic x axis (every x is positive).
    log_x: bool,
    /// The series; the plot is drawn when one of `primary` of them has a point.
    series: Vec<Series>,
    /// How many of the first `series` are data (the others are references).
    primary: usize,
    /// Horizontal reference lines: value and legend.
    hlines: Vec<(f64, String)>,
}

impl XyPlot {
    /// Whether there is anything to draw.
    fn has_data(&self) -> bool {
        self.series
            .iter()
            .take(self.primary)
            .any(|s| !s.points.is_empty())
    }
}

/// Scenarios whose run was made (an `error` measured nothing).
fn measured(report: &Report) -> impl Iterator<Item = &ScenarioReport> {
    report
        .scenarios
        .iter()
        .filter(|r| r.verdict != Verdict::Error)
}

/// A constant delay (with or without jitter) over TCP in the TMI mode: no faults, no loss.
fn is_constant_delay(r: &ScenarioReport) -> bool {
    let s = &r.scenario;
    s.faults.is_empty()
        && s.link.loss <= 0.0
        && s.link.bursts.is_none()
        && s.transport == Transport::Tcp
        && s.mode == Mode::Tmi
}

/// Only random loss (possibly none) in the TMI mode: no faults, no delay, no jitter, no
/// bursts.
fn is_random_loss(r: &ScenarioReport) -> bool {
    let s = &r.scenario;
    s.faults.is_empty()
        && s.link.delay_ms <= 0.0
        && s.link.jitter_ms <= 0.0
        && s.link.bursts.is_none()
        && s.mode == Mode::Tmi
}

/// The length of the scenario's one fault when it is an outage resetting both directions
/// (TMI mode), s.
fn reset_outage_s(r: &ScenarioReport) -> Option<f64> {
    let s = &r.scenario;
    match s.faults.as_slice() {
        [
            Fault::Outage {
                for_s,
                direction: Direction::Both,
                reset: true,
                ..
            },
        ] if s.mode == Mode::Tmi && *for_s > 0.0 => Some(*for_s),
        _ => None,
    }
}

/// `(x, y)` of the constant-delay scenarios without (`jitter` false) or with jitter.
fn delay_points(
    report: &Report,
    jitter: bool,
    y: impl Fn(&ScenarioReport) -> f64,
) -> Vec<(f64, f64)> {
    measured(report)
        .filter(|r| is_constant_delay(r) && (r.scenario.link.jitter_ms > 0.0) == jitter)
        .map(|r| (r.scenario.link.delay_ms, y(r)))
        .collect()
}

/// The plots across scenarios, drawn or not.
fn summary_plots(report: &Report) -> Vec<XyPlot> {
    let tracking = |r: &ScenarioReport| r.metrics.tracking_error_m.mean * 1e3;
    let lag = |r: &ScenarioReport| r.metrics.speed_x_delay_m * 1e3;
    let effort = |r: &ScenarioReport| r.metrics.effort_j * 1e3;
    // The lag alone, from the scenarios without jitter when there are any (with jitter the
    // same delays would be drawn twice).
    let mut reference = delay_points(report, false, lag);
    if reference.is_empty() {
        reference = delay_points(report, true, lag);
    }
    let tracking_plot = XyPlot {
        file: TRACKING_FILE,
        title: "Tracking error vs one-way delay (TCP, TMI, constant delay)".to_owned(),
        x_desc: "one-way delay (ms)",
        y_desc: "tracking error, mean (mm)",
        log_x: false,
        series: vec![
            Series::new("no jitter", delay_points(report, false, tracking), BLUE),
            Series::new("jitter", delay_points(report, true, tracking), RED),
            Series::new("speed x delay", reference, DARK_GREY)
                .dashed()
                .plain(),
        ],
        primary: 2,
        hlines: Vec::new(),
    };
    let effort_plot = XyPlot {
        file: EFFORT_FILE,
        title: "Operator effort vs one-way delay (TCP, TMI, constant delay)".to_owned(),
        x_desc: "one-way delay (ms)",
        y_desc: "effort int F_h . xdot dt (mJ)",
        log_x: false,
        series: vec![
            Series::new("no jitter", delay_points(report, false, effort), BLUE),
            Series::new("jitter", delay_points(report, true, effort), RED),
        ],
        primary: 2,
        hlines: Vec::new(),
    };
    let loss_points = |t: Transport| -> Vec<(f64, f64)> {
        measured(report)
            .filter(|r| is_random_loss(r) && r.scenario.transport == t)
            .map(|r| (r.scenario.link.loss * 100.0, r.metrics.hold_s))
            .collect()
    };
    let (tcp_loss, udp_loss) = (loss_points(Transport::Tcp), loss_points(Transport::Udp));
    // A loss of 0 alone (the clean link) is no curve against the loss.
    let any_loss = tcp_loss.iter().chain(&udp_loss).any(|p| p.0 > 0.0);
    let hold_plot = XyPlot {
        file: HOLD_FILE,
        title: "Time in HOLD vs random loss (TMI, no delay)".to_owned(),
        x_desc: "random loss (%)",
        y_desc: "time in HOLD (s)",
        log_x: false,
        series: vec![
            Series::new("tcp", tcp_loss, BLUE),
            Series::new("udp", udp_loss, RED),
        ],
        primary: if any_loss { 2 } else { 0 },
        hlines: Vec::new(),
    };
    let outage_points = |t: Transport, y: fn(&ScenarioReport) -> f64| -> Vec<(f64, f64)> {
        measured(report)
            .filter(|r| r.scenario.transport == t)
            .filter_map(|r| reset_outage_s(r).map(|x| (x, y(r))))
            .collect()
    };
    let recovery = |r: &ScenarioReport| r.metrics.recovery_ms_max;
    let rearm = |r: &ScenarioReport| r.metrics.rearm_ms_max;
    let recovery_plot = XyPlot {
        file: RECOVERY_FILE,
        title: "Recovery vs outage length (reset, both directions, TMI)".to_owned(),
        x_desc: "outage length (s)",
        y_desc: "after the link's return, max (ms)",
        log_x: true,
        series: vec![
            Series::new(
                "tcp: ENABLED again",
                outage_points(Transport::Tcp, recovery),
                BLUE,
            ),
            Series::new(
                "udp: ENABLED again",
                outage_points(Transport::Udp, recovery),
                RED,
            ),
            Series::new(
                "tcp: re-armed (left HOLD)",
                outage_points(Transport::Tcp, rearm),
                BLUE,
            )
            .dashed(),
            Series::new(
                "udp: re-armed (left HOLD)",
                outage_points(Transport::Udp, rearm),
                RED,
            )
            .dashed(),
        ],
        primary: 4,
        hlines: vec![(
            RECOVERY_TARGET_MS,
            format!("re-arm target {RECOVERY_TARGET_MS} ms"),
        )],
    };
    vec![tracking_plot, effort_plot, hold_plot, recovery_plot]
}

// ---------------------------------------------------------------------------------------
// Drawing.

/// A plotting failure of `file`, as an error.
fn err<E: std::fmt::Display>(file: &Path) -> impl Fn(E) -> anyhow::Error + '_ {
    move |e| anyhow!("cannot draw {}: {e}", file.display())
}

/// A chart with `f64` axes (`X` the x axis' coordinate) on an SVG drawing area.
type Chart<'a, 'b, X = RangedCoordf64> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, RangedCoordf64>>;

/// A white SVG canvas of `size` pixels writing to `file`.
fn canvas(file: &Path, size: (u32, u32)) -> Result<DrawingArea<SVGBackend<'_>, Shift>> {
    let root = SVGBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE).map_err(err(file))?;
    Ok(root)
}

/// `lo..hi` of data, widened to a drawable range: `pad_lo` and `pad_hi` of its width below
/// and above, and around a single value a range of its own.
fn axis(lo: f64, hi: f64, pad_lo: f64, pad_hi: f64) -> Range<f64> {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() && lo <= hi {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let w = hi - lo;
    if w <= 1e-12 * hi.abs().max(1.0) {
        let h = (0.1 * lo.abs()).max(1.0);
        return (lo - h)..(hi + h);
    }
    (lo - pad_lo * w)..(hi + pad_hi * w)
}

/// The range of values `ys` from 0 (or below it, for negative values) with `headroom` of
/// the width above; `0..1` when all are 0.
fn y_axis(ys: impl IntoIterator<Item = f64>, headroom: f64) -> Range<f64> {
    let (lo, hi) = ys
        .into_iter()
        .filter(|y| y.is_finite())
        .fold((0.0f64, 0.0f64), |(lo, hi), y| (lo.min(y), hi.max(y)));
    if hi - lo <= 1e-12 {
        return lo..(lo + 1.0);
    }
    let w = hi - lo;
    let below = if lo < 0.0 { 0.05 * w } else { 0.0 };
    (lo - below)..(hi + headroom * w)
}

/// The smallest and largest of `xs` (`(inf, -inf)` when empty).
fn min_max(xs: impl IntoIterator<Item = f64>) -> (f64, f64) {
    xs.into_iter()
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        })
}

/// `v` with at most 2 decimals, trailing zeros dropped (also the report's tables).
pub(crate) fn short(v: f64) -> String {
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_owned()
    } else {
        s.to_owned()
    }
}

/// A legend mark: a short line in `style`.
fn line_mark(style: ShapeStyle) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style)
}

/// A legend mark: a dashed short line in `style`.
fn dashed_mark(
    style: ShapeStyle,
) -> impl Fn((i32, i32)) -> DashedPathElement<std::array::IntoIter<(i32, i32), 2>, i32> {
    move |(x, y)| DashedPathElement::new([(x, y), (x + 20, y)], 6, 4, style)
}

/// A legend mark: a small box in `style`.
fn box_mark(style: ShapeStyle) -> impl Fn((i32, i32)) -> Rectangle<(i32, i32)> {
    move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], style)
}

/// Draws the legend of the labelled series at `position`.
fn draw_legend<'a, 'b: 'a, X: Ranged<ValueType = f64>>(
    chart: &mut Chart<'a, 'b, X>,
    position: SeriesLabelPosition,
    file: &Path,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err(file))
}

/// Draws an x-y plot into `file`.
fn draw_xy(file: &Path, plot: &XyPlot) -> Result<()> {
    let root = canvas(file, SIZE)?;
    let (x_lo, x_hi) = min_max(
        plot.series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0)),
    );
    // Room above for the legend.
    let y = y_axis(
        plot.series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .chain(plot.hlines.iter().map(|h| h.0)),
        0.35,
    );
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(&plot.title, ("sans-serif", 20))
        .margin(MARGIN)
        .x_label_area_size(40)
        .y_label_area_size(Y_LABEL_PX);
    if plot.log_x {
        let x = if x_lo > 0.0 && x_lo <= x_hi {
            (x_lo / 1.6)..(x_hi * 1.6)
        } else {
            0.1..10.0
        };
        let x_ends = x.clone();
        let mut chart = builder
            .build_cartesian_2d(x.log_scale(), y)
            .map_err(err(file))?;
        let fmt = |v: &f64| short(*v);
        chart
            .configure_mesh()
            .x_desc(plot.x_desc)
            .y_desc(plot.y_desc)
            .label_style(LABEL_FONT)
            .axis_desc_style(DESC_FONT)
            .light_line_style(WHITE)
            .x_label_formatter(&fmt)
            .draw()
            .map_err(err(file))?;
        draw_xy_series(&mut chart, plot, x_ends, file)?;
    } else {
        let x = axis(x_lo, x_hi, 0.05, 0.05);
        let x_ends = x.clone();
        let mut chart = builder.build_cartesian_2d(x, y).map_err(err(file))?;
        chart
            .configure_mesh()
            .x_desc(plot.x_desc)
            .y_desc(plot.y_desc)
            .label_style(LABEL_FONT)
            .axis_desc_style(DESC_FONT)
            .draw()
            .map_err(err(file))?;
        draw_xy_series(&mut chart, plot, x_ends, file)?;
    }
    root.present().map_err(err(file))?;
    Ok(())
}

/// Draws the series, reference lines and legend of `plot` on `chart`, whose x axis spans
/// `x`.
fn draw_xy_series<'a, 'b: 'a, X: Ranged<ValueType = f64>>(
    chart: &mut Chart<'a, 'b, X>,
    plot: &XyPlot,
    x: Range<f64>,
    file: &Path,
) -> Result<()> {
    for s in plot.series.iter().filter(|s| !s.points.is_empty()) {
        let style = s.colour.stroke_width(2);
        let anno = if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(s.points.clone(), 8, 5, style))
                .map_err(err(file))?
        } else {
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))
                .map_err(err(file))?
        };
        if s.dashed {
            anno.label(s.label.as_str()).legend(dashed_mark(style));
        } else {
            anno.label(s.label.as_str()).legend(line_mark(style));
        }
        if s.markers {
            let c = s.colour;
            chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(err(file))?;
        }
    }
    for (v, label) in &plot.hlines {
        let style = BLACK.stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(
                [(x.start, *v), (x.end, *v)],
                4,
                4,
                style,
            ))
            .map_err(err(file))?
            .label(label.as_str())
            .legend(dashed_mark(style));
    }
    draw_legend(chart, SeriesLabelPosition::UpperLeft, file)
}

// ---------------------------------------------------------------------------------------
// Timelines.

/// Whether a timeline has anything to draw.
fn timeline_has_data(tl: &Timeline) -> bool {
    !(tl.t_s.is_empty()
        && tl.tracking_error_m.is_empty()
        && tl.transit_ms.is_empty()
        && tl.configured_delay_ms.is_empty()
        && tl.faults.is_empty())
}

/// The states of the slave in the order of the legend, with their colours.
const STATES: [(&str, RGBColor); 7] = [
    ("init", INIT_COLOUR),
    ("aligning", ORANGE),
    ("enabled", GREEN),
    ("hold", RED),
    ("fault", PURPLE),
    ("off", GREY),
    ("other", DARK_GREY),
];

/// The colour of a state (anything unknown is `other`).
fn state_colour(state: &str) -> RGBColor {
    STATES
        .iter()
        .find(|(s, _)| *s == state)
        .map_or(DARK_GREY, |(_, c)| *c)
}

/// The legend's name of a state (anything unknown is `other`).
fn state_name(state: &str) -> &'static str {
    STATES
        .iter()
        .find(|(s, _)| *s == state)
        .map_or("other", |(s, _)| s)
}

/// The spans of equal state, `(from_s, to_s, state)`: each sample's state holds until the
/// next sample, the last one until `t_end`.
fn state_spans<'a>(t_s: &[f64], state: &'a [String], t_end: f64) -> Vec<(f64, f64, &'a str)> {
    let mut out: Vec<(f64, f64, &str)> = Vec::new();
    let n = t_s.len().min(state.len());
    for i in 0..n {
        let from = t_s[i];
        let to = if i + 1 < n {
            t_s[i + 1]
        } else {
            t_end.max(from)
        };
        let s = state_name(&state[i]);
        match out.last_mut() {
            Some(last) if last.2 == s => last.1 = to,
            _ => out.push((from, to, s)),
        }
    }
    out
}

/// A timeline's panel: a chart over time `x` of `y`, with `x_label_px` for the x labels.
fn time_panel<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    x: Range<f64>,
    y: Range<f64>,
    x_label_px: u32,
    file: &Path,
) -> Result<Chart<'a, 'b>> {
    ChartBuilder::on(area)
        .margin_left(MARGIN)
        .margin_right(MARGIN)
        .margin_top(6)
        .margin_bottom(4)
        .x_label_area_size(x_label_px)
        .y_label_area_size(Y_LABEL_PX)
        .build_cartesian_2d(x, y)
        .map_err(err(file))
}

/// Shades the faults' spans over the height `y` of `chart`, labelled with their names when
/// `labels`.
fn shade_faults<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    tl: &Timeline,
    y: &Range<f64>,
    min_width_s: f64,
    labels: bool,
    file: &Path,
) -> Result<()> {
    let style = GREY.mix(0.3).filled();
    let mut first = true;
    for (from, to, label) in &tl.faults {
        let (from, to) = (from.min(*to), from.max(*to));
        let to = to.max(from + min_width_s);
        let anno = chart
            .draw_series(std::iter::once(Rectangle::new(
                [(from, y.start), (to, y.end)],
                style,
            )))
            .map_err(err(file))?;
        if first && labels {
            anno.label("fault").legend(box_mark(style));
        }
        first = false;
        if labels {
            let text = ("sans-serif", 13).into_font().color(&BLACK);
            chart
                .draw_series(std::iter::once(Text::new(
                    label.clone(),
                    (from, y.end),
                    text,
                )))
                .map_err(err(file))?;
        }
    }
    Ok(())
}

/// Draws a scenario's timeline into `file`.
fn draw_timeline(file: &Path, tl: &Timeline) -> Result<()> {
    let (t_lo, t_hi) = min_max(
        tl.t_s
            .iter()
            .copied()
            .chain(
                [
                    &tl.tracking_error_m,
                    &tl.transit_ms,
                    &tl.configured_delay_ms,
                ]
                .into_iter()
                .flatten()
                .map(|p| p.0),
            )
            .chain(tl.faults.iter().flat_map(|f| [f.0, f.1])),
    );
    let x = if t_lo <= t_hi {
        (t_lo.min(0.0))..(t_hi.max(t_lo.min(0.0) + 1e-3))
    } else {
        0.0..1.0
    };
    let t_end = x.end;
    // A fault of no length still shows (0.4 % of the time axis).
    let min_width_s = 0.004 * (x.end - x.start);

    let root = canvas(file, TIMELINE_SIZE)?;
    let body = root
        .titled(
            &format!("{}: tracking, delay and slave state", tl.name),
            ("sans-serif", 20),
        )
        .map_err(err(file))?;
    let (top, rest) = body.split_vertically(250);
    let (mid, rest) = rest.split_vertically(220);
    let (band, legend) = rest.split_vertically(rest.dim_in_pixel().1.saturating_sub(26));

    // Tracking error.
    let tracking: Vec<(f64, f64)> = tl
        .tracking_error_m
        .iter()
        .map(|&(t, e)| (t, e * 1e3))
        .collect();
    let y = y_axis(tracking.iter().map(|p| p.1), 0.25);
    let mut chart = time_panel(&top, x.clone(), y.clone(), 28, file)?;
    chart
        .configure_mesh()
        .label_style(LABEL_FONT)
        .axis_desc_style(DESC_FONT)
        .y_desc("tracking error (mm)")
        .draw()
        .map_err(err(file))?;
    shade_faults(&mut chart, tl, &y, min_width_s, true, file)?;
    if !tracking.is_empty() {
        let style = BLUE.stroke_width(1);
        chart
            .draw_series(LineSeries::new(tracking, style))
            .map_err(err(file))?
            .label("tracking error")
            .legend(line_mark(style));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight, file)?;

    // Delay, configured and measured.
    let (configured, transit) = (&tl.configured_delay_ms, &tl.transit_ms);
    let y = y_axis(configured.iter().chain(transit.iter()).map(|p| p.1), 0.3);
    let mut chart = time_panel(&mid, x.clone(), y.clone(), 28, file)?;
    chart
        .configure_mesh()
        .label_style(LABEL_FONT)
        .axis_desc_style(DESC_FONT)
        .y_desc("one-way delay (ms)")
        .draw()
        .map_err(err(file))?;
    shade_faults(&mut chart, tl, &y, min_width_s, false, file)?;
    if !transit.is_empty() {
        let colour = RED.mix(0.6);
        chart
            .draw_series(transit.iter().map(|&p| Circle::new(p, 2, colour.filled())))
            .map_err(err(file))?
            .label("setpoint transit (measured)")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, colour.filled()));
    }
    if !configured.is_empty() {
        let style = BLUE.stroke_width(2);
        chart
            .draw_series(LineSeries::new(configured.iter().copied(), style))
            .map_err(err(file))?
            .label("configured one-way delay")
            .legend(line_mark(style));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight, file)?;

    // The slave's state.
    let mut chart = time_panel(&band, x, 0.0..1.0, 40, file)?;
    chart
        .configure_mesh()
        .label_style(LABEL_FONT)
        .axis_desc_style(DESC_FONT)
        .x_desc("t (s)")
        .y_desc("slave")
        .y_labels(0)
        .disable_y_mesh()
        .draw()
        .map_err(err(file))?;
    let spans = state_spans(&tl.t_s, &tl.state, t_end);
    chart
        .draw_series(spans.iter().map(|(from, to, s)| {
            Rectangle::new([(*from, 0.0), (*to, 1.0)], state_colour(s).filled())
        }))
        .map_err(err(file))?;
    // Each span's name inside it, where it fits.
    let label = ("sans-serif", 12)
        .into_font()
        .color(&WHITE)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for (from, to, s) in &spans {
        let (px0, _) = chart.backend_coord(&(*from, 0.5));
        let (px1, _) = chart.backend_coord(&(*to, 0.5));
        if px1 - px0 >= 8 * s.len() as i32 + 8 {
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((*from, 0.5))
                        + Text::new((*s).to_owned(), (4, 0), label.clone()),
                ))
                .map_err(err(file))?;
        }
    }
    // The legend of the states seen, in a row below the band.
    let seen: BTreeSet<&str> = spans.iter().map(|s| s.2).collect();
    let mut px = (MARGIN + Y_LABEL_PX) as i32;
    let text = ("sans-serif", 13).into_font().color(&BLACK);
    for (s, c) in STATES.iter().filter(|(s, _)| seen.contains(s)) {
        legend
            .draw(&Rectangle::new([(px, 6), (px + 14, 18)], c.filled()))
            .map_err(err(file))?;
        legend
            .draw(&Text::new(*s, (px + 18, 5), text.clone()))
            .map_err(err(file))?;
        px += 18 + 8 * s.len() as i32 + 16;
    }
    root.present().map_err(err(file))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{Check, Machine, MeanMax, Metrics};
    use crate::scenario::{Jitter, Scenario};

    fn scenario_report(s: Scenario, m: Metrics, verdict: Verdict) -> ScenarioReport {
        ScenarioReport {
            scenario: s,
            metrics: m,
            checks: vec![Check {
                expect: "no HOLD once ENABLED".to_owned(),
                pass: verdict == Verdict::Pass,
                measured: "0 HOLD entries".to_owned(),
            }],
            verdict,
            error: None,
            files: None,
        }
    }

    fn report(scenarios: Vec<ScenarioReport>) -> Report {
        Report {
            tool: "teleop-lab 0.1.0".to_owned(),
            started_utc: "2026-12-19T18:40:00Z".to_owned(),
            quick: true,
            margins: crate::metrics::Margins::TARGETS,
            machine: Machine {
                host: "h".to_owned(),
                cpus: 4,
                kernel: "6.1".to_owned(),
                bare_loop_before: Default::default(),
                bare_loop_after: Default::default(),
            },
            passed: scenarios
                .iter()
                .filter(|r| r.verdict == Verdict::Pass)
                .count(),
            failed: scenarios
                .iter()
                .filter(|r| r.verdict != Verdict::Pass)
                .count(),
            scenarios,
        }
    }

    fn delay(d: f64, jitter_ms: f64) -> ScenarioReport {
        let name = if jitter_ms > 0.0 {
            format!("tcp-delay-{d}-jitter-{jitter_ms}")
        } else {
            format!("tcp-delay-{d}")
        };
        let mut s = Scenario::new(name, Transport::Tcp, Mode::Tmi, 6.0);
        s.link.delay_ms = d;
        s.link.jitter_ms = jitter_ms;
        s.link.jitter = Jitter::Normal;
        let m = Metrics {
            tracking_error_m: MeanMax {
                mean: 1e-4 + d * 1e-5,
                max: 2e-4 + d * 2e-5,
            },
            speed_x_delay_m: d * 1e-5,
            effort_j: 0.01 + d * 1e-4,
            enabled_s: 4.0,
            ..Metrics::default()
        };
        scenario_report(s, m, Verdict::Pass)
    }

    fn loss(t: Transport, p: f64) -> ScenarioReport {
        let mut s = Scenario::new(
            format!("{}-loss-{}", t.as_str(), p * 100.0),
            t,
            Mode::Tmi,
            6.0,
        );
        s.link.loss = p;
        let m = Metrics {
            hold_s: p * 3.0,
            ..Metrics::default()
        };
        scenario_report(s, m, Verdict::Pass)
    }

    fn reset(t: Transport, for_s: f64, verdict: Verdict) -> ScenarioReport {
        let mut s = Scenario::new(format!("{}-reset-{for_s}", t.as_str()), t, Mode::Tmi, 8.0);
        s.faults.push(Fault::Outage {
            at_s: 5.0,
            for_s,
            direction: Direction::Both,
            reset: true,
        });
        let m = Metrics {
            faults: 1,
            detect_ms_max: 40.0,
            rearm_ms_max: 120.0 + for_s,
            recovery_ms_max: 900.0 + for_s,
            ..Metrics::default()
        };
        scenario_report(s, m, verdict)
    }

    fn timeline(name: &str) -> Timeline {
        let t_s: Vec<f64> = (0..200).map(|i| f64::from(i) * 0.05).collect();
        let state = t_s
            .iter()
            .map(|&t| {
                if t < 1.0 {
                    "init"
                } else if t < 2.0 {
                    "aligning"
                } else if (5.0..6.0).contains(&t) {
                    "hold"
                } else if (6.0..6.5).contains(&t) {
                    "weird"
                } else {
                    "enabled"
                }
                .to_owned()
            })
            .collect();
        Timeline {
            name: name.to_owned(),
            tracking_error_m: t_s[20..]
                .iter()
                .map(|&t| (t, 1e-3 * (t * 3.0).sin().abs()))
                .collect(),
            transit_ms: t_s
                .iter()
                .map(|&t| (t, 100.0 + 5.0 * (t * 7.0).cos()))
                .collect(),
            configured_delay_ms: t_s.iter().map(|&t| (t, 100.0)).collect(),
            faults: vec![
                (5.0, 6.0, "reset 1 s".to_owned()),
                (8.0, 8.0, "x | y".to_owned()),
            ],
            t_s,
            state,
        }
    }

    fn svg(path: &Path) -> String {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        assert!(text.contains("<svg"), "{} is no SVG", path.display());
        text
    }

    #[test]
    fn a_full_report_writes_every_plot() {
        let r = report(vec![
            delay(0.0, 0.0),
            delay(100.0, 0.0),
            delay(100.0, 10.0),
            delay(300.0, 0.0),
            loss(Transport::Udp, 0.05),
            loss(Transport::Tcp, 0.2),
            reset(Transport::Tcp, 1.0, Verdict::Pass),
            reset(Transport::Udp, 1.0, Verdict::Fail),
            reset(Transport::Udp, 30.0, Verdict::Pass),
            // Measured nothing: left out.
            reset(Transport::Tcp, 10.0, Verdict::Error),
        ]);
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("plots");
        let tls = [timeline("tcp-reset-1"), timeline("a/b c")];
        let files = write_all(&out, &r, &tls).expect("plots");
        assert_eq!(
            files,
            [
                TRACKING_FILE,
                EFFORT_FILE,
                HOLD_FILE,
                RECOVERY_FILE,
                "timeline-tcp-reset-1.svg",
                "timeline-a_b_c.svg"
            ]
        );
        for f in &files {
            let text = svg(&out.join(f));
            assert!(text.len() > 1000, "{f}: {} bytes", text.len());
        }
        let tracking = svg(&out.join(TRACKING_FILE));
        assert!(tracking.contains("speed x delay"));
        let timeline = svg(&out.join("timeline-tcp-reset-1.svg"));
        assert!(timeline.contains("reset 1 s"));
        assert!(timeline.contains("hold"));
    }

    #[test]
    fn empty_inputs_write_nothing() {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("plots");
        let files = write_all(&out, &report(Vec::new()), &[]).expect("plots");
        assert!(files.is_empty());
        assert!(!out.exists());
        // A timeline without samples, and scenarios none of the plots wants.
        let mut s = Scenario::new("tcp-master-kill-rehab", Transport::Tcp, Mode::Rehab, 8.0);
        s.faults.push(Fault::KillMaster {
            at_s: 5.0,
            restart_after_s: 2.0,
        });
        let r = report(vec![
            scenario_report(s, Metrics::default(), Verdict::Pass),
            // A clean link alone is no curve against the loss.
            scenario_report(
                Scenario::new("udp-clean", Transport::Udp, Mode::Tmi, 6.0),
                Metrics::default(),
                Verdict::Error,
            ),
        ]);
        let files = write_all(&out, &r, &[Timeline::default()]).expect("plots");
        assert!(files.is_empty(), "{files:?}");
        assert!(!out.exists());
    }

    #[test]
    fn odd_data_draws() {
        // One point each, all zeros, and a timeline of one sample.
        let mut d = delay(0.0, 0.0);
        d.metrics = Metrics::default();
        let mut l = loss(Transport::Udp, 0.01);
        l.metrics = Metrics::default();
        let mut o = reset(Transport::Tcp, 2.0, Verdict::Pass);
        o.metrics = Metrics::default();
        let r = report(vec![d, l, o]);
        let tl = Timeline {
            name: "one".to_owned(),
            t_s: vec![0.0],
            state: vec!["enabled".to_owned()],
            ..Timeline::default()
        };
        let faults_only = Timeline {
            name: "faults-only".to_owned(),
            faults: vec![(1.0, 1.0, "kill".to_owned())],
            ..Timeline::default()
        };
        let dir = tempfile::tempdir().expect("temp dir");
        let files = write_all(dir.path(), &r, &[tl, faults_only]).expect("plots");
        assert_eq!(files.len(), 6, "{files:?}");
        for f in &files {
            svg(&dir.path().join(f));
        }
    }

    #[test]
    fn states_merge_into_spans() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let s: Vec<String> = ["init", "init", "hold", "nonsense"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
        assert_eq!(
            state_spans(&t, &s, 4.0),
            [(0.0, 2.0, "init"), (2.0, 3.0, "hold"), (3.0, 4.0, "other")]
        );
        assert!(state_spans(&[], &[], 1.0).is_empty());
        assert_eq!(file_safe("a/b c"), "a_b_c");
        assert_eq!(short(1.5), "1.5");
        assert_eq!(short(30.0), "30");
    }
}
