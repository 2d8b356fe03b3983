//! SVG plots of the studies, the paper's Figs. 5-8 redrawn from our results.

use std::ops::Range;
use std::path::Path as FsPath;

use control::PlanarRobot;
use control::nalgebra::{Matrix2, SVector, Vector2};
use control::spd;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::study::{Fig5Result, Mat2, ScenarioResult, Workspace};
use control::path::Path;

/// A plotting failure, with the file it concerns.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {file}: {message}")]
pub struct PlotError {
    /// File being drawn.
    pub file: String,
    /// What went wrong.
    pub message: String,
}

fn err<E: std::fmt::Display>(file: &FsPath) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError {
        file: file.display().to_string(),
        message: e.to_string(),
    }
}

const MASTER_COLOUR: RGBColor = RGBColor(31, 87, 180);
const SLAVE_COLOUR: RGBColor = RGBColor(200, 40, 40);
const TELEOP_COLOUR: RGBColor = RGBColor(20, 150, 60);
const REHAB_COLOUR: RGBColor = RGBColor(40, 160, 70);
const GREY: RGBColor = RGBColor(170, 170, 170);

fn m2(m: &Mat2) -> Matrix2<f64> {
    Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1])
}

/// Outline of the ellipse of `m` centred at `c`, drawn `scale` metres per unit.
fn ellipse_points(c: [f64; 2], m: &Mat2, scale: f64) -> Vec<(f64, f64)> {
    let axes = spd::ellipse_axes(&m2(m));
    let (a, ua) = axes[0];
    let (b, ub) = axes[1];
    (0..=72)
        .map(|k| {
            let t = k as f64 / 72.0 * std::f64::consts::TAU;
            let p = ua * (a * t.cos() * scale) + ub * (b * t.sin() * scale);
            (c[0] + p.x, c[1] + p.y)
        })
        .collect()
}

/// Joint positions of a planar robot's links (base, each link end), task frame.
fn link_points<const N: usize>(robot: &PlanarRobot<N>, q: &SVector<f64, N>) -> Vec<(f64, f64)> {
    let mut p = Vector2::zeros();
    let mut out = vec![(0.0, 0.0)];
    for j in 0..robot.n_links {
        let a = robot.link_angle(q, j);
        p += Vector2::new(a.cos(), a.sin()) * robot.lengths[j];
        out.push((p.x, p.y));
    }
    out
}

/// A chart with `f64` axes on an SVG drawing area.
type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A white SVG canvas of `size` pixels writing to `file`.
fn canvas(
    file: &FsPath,
    size: (u32, u32),
) -> Result<DrawingArea<SVGBackend<'_>, Shift>, PlotError> {
    let root = SVGBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE).map_err(err(file))?;
    Ok(root)
}

/// A chart on `area` with a `(text, font size in px)` caption, `margin` px around it, 36 px
/// for the x labels and `y_label_px` for the y labels.
fn framed<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    (caption, caption_px): (&str, u32),
    margin: u32,
    y_label_px: u32,
    x: Range<f64>,
    y: Range<f64>,
    file: &FsPath,
) -> Result<Chart<'a, 'b>, PlotError> {
    ChartBuilder::on(area)
        .caption(caption, ("sans-serif", caption_px))
        .margin(margin)
        .x_label_area_size(36)
        .y_label_area_size(y_label_px)
        .build_cartesian_2d(x, y)
        .map_err(err(file))
}

/// A chart of task-frame positions: metres on both axes, no light grid lines.
fn plane_chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    caption: (&str, u32),
    margin: u32,
    x: Range<f64>,
    y: Range<f64>,
    file: &FsPath,
) -> Result<Chart<'a, 'b>, PlotError> {
    let mut chart = framed(area, caption, margin, 48, x, y, file)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .light_line_style(WHITE)
        .draw()
        .map_err(err(file))?;
    Ok(chart)
}

/// A chart over time, `0..t_end` s, of values in `y` described by `y_desc`.
fn time_chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    caption: (&str, u32),
    t_end: f64,
    y: Range<f64>,
    y_desc: &str,
    file: &FsPath,
) -> Result<Chart<'a, 'b>, PlotError> {
    let mut chart = framed(area, caption, 12, 60, 0.0..t_end, y, file)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .draw()
        .map_err(err(file))?;
    Ok(chart)
}

/// A legend mark: a short line in `style`.
fn line_mark(style: impl Into<ShapeStyle>) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    let style = style.into();
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style)
}

/// A legend mark: a small box in `style`.
fn box_mark(style: ShapeStyle) -> impl Fn((i32, i32)) -> Rectangle<(i32, i32)> {
    move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], style)
}

/// Draws a line through `points` in `style`, listed in the legend as `label` with a
/// [`line_mark`] in `mark`.
fn labelled_line<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    points: impl IntoIterator<Item = (f64, f64)>,
    style: ShapeStyle,
    label: impl Into<String>,
    mark: impl Into<ShapeStyle>,
    file: &FsPath,
) -> Result<(), PlotError> {
    let mark: ShapeStyle = mark.into();
    chart
        .draw_series(LineSeries::new(points, style))
        .map_err(err(file))?
        .label(label)
        .legend(line_mark(mark));
    Ok(())
}

/// Draws the legend of the labelled series at `position`.
fn draw_legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
    file: &FsPath,
) -> Result<(), PlotError> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err(file))
}

/// Ellipse drawing scale for the ellipsoid plots: metres of plot per (m/rad) of semi-axis.
pub const ELLIPSE_SCALE_FIG5: f64 = 0.3;
/// Ellipse drawing scale along the trajectory.
pub const ELLIPSE_SCALE_FIG7: f64 = 0.08;

/// Fig. 5: robots and ellipses before and after the null-space optimisation.
pub fn fig5(file: &FsPath, r: &Fig5Result) -> Result<(), PlotError> {
    let e = err(file);
    let master = control::paper::master();
    let slave = control::paper::slave();
    let root = canvas(file, (1200, 560))?;
    let panels = root.split_evenly((1, 2));
    let theta = SVector::from(r.slave_theta);
    for (i, panel) in panels.iter().enumerate() {
        let after = i == 1;
        let title = if after {
            format!(
                "(b) after: teleop. ME area {:.4} ({:+.1} %), nu {:.4}",
                r.teleop_area_after, r.area_increase_pct, r.nu_after
            )
        } else {
            format!(
                "(a) initial: teleop. ME area {:.4}, nu {:.4}",
                r.teleop_area_before, r.nu_before
            )
        };
        let mut chart = plane_chart(panel, (&title, 17), 12, -0.15..0.75, -0.6..0.3, file)?;
        if after {
            let stride = (r.q_series.len() / 25).max(1);
            for q in r.q_series.iter().step_by(stride) {
                chart
                    .draw_series(LineSeries::new(
                        link_points(&master, &SVector::from(*q)),
                        GREY.stroke_width(1),
                    ))
                    .map_err(&e)?;
            }
        }
        let q = SVector::from(if after { r.q_after } else { r.q_before });
        labelled_line(
            &mut chart,
            link_points(&slave, &theta),
            SLAVE_COLOUR.stroke_width(4),
            "slave",
            SLAVE_COLOUR.stroke_width(3),
            file,
        )?;
        labelled_line(
            &mut chart,
            link_points(&master, &q),
            MASTER_COLOUR.stroke_width(3),
            "master",
            MASTER_COLOUR.stroke_width(3),
            file,
        )?;
        let (mme, tme) = if after {
            (&r.master_me_after, &r.teleop_me_after)
        } else {
            (&r.master_me_before, &r.teleop_me_before)
        };
        let s = ELLIPSE_SCALE_FIG5;
        labelled_line(
            &mut chart,
            ellipse_points(r.ee_m, &r.slave_me, s),
            SLAVE_COLOUR.stroke_width(2),
            "slave ME",
            SLAVE_COLOUR,
            file,
        )?;
        labelled_line(
            &mut chart,
            ellipse_points(r.ee_m, mme, s),
            MASTER_COLOUR.stroke_width(2),
            "master ME",
            MASTER_COLOUR,
            file,
        )?;
        chart
            .draw_series(std::iter::once(Polygon::new(
                ellipse_points(r.ee_m, tme, s),
                TELEOP_COLOUR.mix(0.35).filled(),
            )))
            .map_err(&e)?
            .label("teleoperation ME")
            .legend(box_mark(TELEOP_COLOUR.mix(0.35).filled()));
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, file)?;
    }
    root.present().map_err(&e)?;
    Ok(())
}

/// The Fig. 5 study over time: TMI and teleoperation-ellipse area.
pub fn fig5_convergence(file: &FsPath, r: &Fig5Result) -> Result<(), PlotError> {
    let e = err(file);
    let root = canvas(file, (900, 420))?;
    let panels = root.split_evenly((1, 2));
    let t_end = r.nu_series.last().map_or(1.0, |v| v[0]).max(1e-3);
    for (i, panel) in panels.iter().enumerate() {
        let (label, idx) = if i == 0 {
            ("TMI nu", 1)
        } else {
            ("teleoperation ME area", 2)
        };
        let vals: Vec<f64> = r.nu_series.iter().map(|v| v[idx]).collect();
        let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.1).max(1e-6);
        let caption = format!("Fig. 5 study: {label} over time");
        let mut chart = time_chart(
            panel,
            (&caption, 16),
            t_end,
            (lo - pad)..(hi + pad),
            label,
            file,
        )?;
        chart
            .draw_series(LineSeries::new(
                r.nu_series.iter().map(|v| (v[0], v[idx])),
                MASTER_COLOUR.stroke_width(2),
            ))
            .map_err(&e)?;
    }
    root.present().map_err(&e)?;
    Ok(())
}

/// Fig. 6: the three workspaces and the path.
pub fn fig6(
    file: &FsPath,
    spaces: &[(&Workspace, RGBColor)],
    path: &Path,
) -> Result<(), PlotError> {
    let e = err(file);
    let root = canvas(file, (760, 760))?;
    // A square window around every point, so nothing is clipped and metres look like metres.
    let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for p in spaces.iter().flat_map(|(w, _)| w.points.iter()) {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    let half = 0.5 * (x1 - x0).max(y1 - y0) + 0.05;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let mut chart = plane_chart(
        &root,
        ("Fig. 6: workspaces and the W path (task frame)", 18),
        12,
        (cx - half)..(cx + half),
        (cy - half)..(cy + half),
        file,
    )?;
    for (ws, colour) in spaces {
        let c = *colour;
        chart
            .draw_series(
                ws.points
                    .iter()
                    .map(|p| Circle::new((p[0], p[1]), 1, c.mix(0.5).filled())),
            )
            .map_err(&e)?
            .label(format!("{} ({:.3} m^2)", ws.robot, ws.area_m2))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
    }
    labelled_line(
        &mut chart,
        path.points.iter().map(|p| (p.x, p.y)),
        BLACK.stroke_width(3),
        "reference path",
        BLACK.stroke_width(3),
        file,
    )?;
    draw_legend(&mut chart, SeriesLabelPosition::LowerLeft, file)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// Colour of the workspace of each robot in Fig. 6 (redundant master, 2-DoF master, slave).
pub const WORKSPACE_COLOURS: [RGBColor; 3] = [MASTER_COLOUR, SLAVE_COLOUR, REHAB_COLOUR];

/// Fig. 7: ellipses along the path for each scenario.
pub fn fig7(file: &FsPath, runs: &[&ScenarioResult], path: &Path) -> Result<(), PlotError> {
    let e = err(file);
    let root = canvas(file, (1500, 560))?;
    let panels = root.split_evenly((1, runs.len().max(1)));
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in &path.points {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    let pad = 0.07;
    for (panel, run) in panels.iter().zip(runs) {
        let caption = format!(
            "{}: mean teleop. ME area {:.4}",
            run.scenario.as_str(),
            run.mean_teleop_area
        );
        let mut chart = plane_chart(
            panel,
            (&caption, 16),
            10,
            (x0 - pad)..(x1 + pad),
            (y0 - pad)..(y1 + pad),
            file,
        )?;
        chart
            .draw_series(LineSeries::new(
                path.points.iter().map(|p| (p.x, p.y)),
                BLACK.stroke_width(1),
            ))
            .map_err(&e)?;
        let s = ELLIPSE_SCALE_FIG7;
        for (k, snap) in run.ellipses.iter().enumerate() {
            let first = k == 0;
            let a = chart
                .draw_series(std::iter::once(Polygon::new(
                    ellipse_points(snap.at_m, &snap.teleop_me, s),
                    TELEOP_COLOUR.mix(0.3).filled(),
                )))
                .map_err(&e)?;
            if first {
                a.label("teleoperation ME")
                    .legend(box_mark(TELEOP_COLOUR.mix(0.3).filled()));
            }
            let b = chart
                .draw_series(LineSeries::new(
                    ellipse_points(snap.at_m, &snap.slave_me, s),
                    SLAVE_COLOUR,
                ))
                .map_err(&e)?;
            if first {
                b.label("slave ME").legend(line_mark(SLAVE_COLOUR));
            }
            let c = chart
                .draw_series(LineSeries::new(
                    ellipse_points(snap.at_m, &snap.master_me, s),
                    MASTER_COLOUR,
                ))
                .map_err(&e)?;
            if first {
                c.label("master ME").legend(line_mark(MASTER_COLOUR));
            }
        }
        draw_legend(&mut chart, SeriesLabelPosition::LowerRight, file)?;
    }
    root.present().map_err(&e)?;
    Ok(())
}

/// Fig. 8: cumulative user effort over time for each scenario.
pub fn fig8(file: &FsPath, runs: &[&ScenarioResult]) -> Result<(), PlotError> {
    let e = err(file);
    let root = canvas(file, (900, 560))?;
    let t_end = runs
        .iter()
        .filter_map(|r| r.series.t_s.last().copied())
        .fold(1.0, f64::max);
    let w_max = runs
        .iter()
        .flat_map(|r| r.series.effort_j.iter().copied())
        .fold(0.0, f64::max)
        * 1e3;
    let mut chart = time_chart(
        &root,
        ("Fig. 8: user effort W(t) = int F_h . xdot dt", 18),
        t_end,
        0.0..(w_max * 1.05).max(1e-6),
        "W (mJ)",
        file,
    )?;
    let styles = [
        MASTER_COLOUR.stroke_width(2),
        SLAVE_COLOUR.stroke_width(2),
        REHAB_COLOUR.stroke_width(2),
    ];
    for (run, style) in runs.iter().zip(styles) {
        let effort_mj = run
            .series
            .t_s
            .iter()
            .zip(&run.series.effort_j)
            .map(|(t, w)| (*t, w * 1e3));
        let label = format!("{} ({:.3} mJ)", run.scenario.as_str(), run.effort_j * 1e3);
        labelled_line(&mut chart, effort_mj, style, label, style, file)?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, file)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// Gap between each scenario's effort and the TMI one over time.
pub fn effort_gap(file: &FsPath, runs: &[&ScenarioResult]) -> Result<(), PlotError> {
    let e = err(file);
    let Some(base) = runs.first() else {
        return Ok(());
    };
    let root = canvas(file, (900, 460))?;
    let gaps: Vec<Vec<(f64, f64)>> = runs[1..]
        .iter()
        .map(|r| {
            r.series
                .t_s
                .iter()
                .zip(&r.series.effort_j)
                .zip(&base.series.effort_j)
                .map(|((t, w), w0)| (*t, (w - w0) * 1e3))
                .collect()
        })
        .collect();
    let lo = gaps.iter().flatten().map(|p| p.1).fold(0.0, f64::min);
    let hi = gaps.iter().flatten().map(|p| p.1).fold(0.0, f64::max);
    let t_end = base.series.t_s.last().copied().unwrap_or(1.0).max(1e-3);
    let pad = ((hi - lo) * 0.1).max(1e-6);
    let mut chart = time_chart(
        &root,
        ("Effort gap to the TMI controller, W_mode(t) - W_tmi(t)", 17),
        t_end,
        (lo - pad)..(hi + pad),
        "gap (mJ)",
        file,
    )?;
    let styles = [SLAVE_COLOUR.stroke_width(2), REHAB_COLOUR.stroke_width(2)];
    for ((gap, run), style) in gaps.iter().zip(&runs[1..]).zip(styles) {
        labelled_line(
            &mut chart,
            gap.iter().copied(),
            style,
            run.scenario.as_str(),
            style,
            file,
        )?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, file)?;
    root.present().map_err(&e)?;
    Ok(())
}
