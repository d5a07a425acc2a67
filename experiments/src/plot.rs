//! The figures, as PNGs: Fig. 64 (error, r, u and Q3 against time for the four methods),
//! Fig. 61 (bars of T_max, t_d, t_s and d_eff), Fig. 23 (T1, T2 and Q3 of the
//! estimators), Fig. 18 (a shape filled during occlusion against the truth) and the
//! robustness sweep's success rates.

use std::path::Path;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::jacobian::JacobianStudy;
use crate::run::RunResult;
use crate::scenario::Method;

const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn e<E: std::fmt::Debug>(err: E) -> anyhow::Error {
    anyhow::anyhow!("plotting: {err:?}")
}

/// Registers DejaVu Sans once per process (plotters keeps it for the process's life).
fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let font = std::fs::read(FONT)
                .map_err(|e| format!("the plots need the DejaVu Sans font at {FONT} (Debian package fonts-dejavu-core): {e}"))?;
            let font: &'static [u8] = Box::leak(font.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, font)
                .map_err(|_| format!("{FONT} is not a usable font"))
        })
        .clone()
        .map_err(anyhow::Error::msg)
}

/// One colour per method, the same in every figure.
pub fn method_colour(m: Method) -> RGBColor {
    match m {
        Method::Cm1 => RGBColor(230, 120, 20),
        Method::Cm2 => RGBColor(120, 80, 190),
        Method::Cm3 => RGBColor(200, 30, 40),
        Method::Cm4 => RGBColor(30, 110, 200),
    }
}

fn palette(i: usize) -> RGBColor {
    [RGBColor(200, 30, 40), RGBColor(30, 110, 200), RGBColor(230, 120, 20), RGBColor(120, 80, 190)][i % 4]
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

/// Named, coloured (x, y) points: one line of a panel.
type Series = (String, RGBColor, Vec<(f64, f64)>);

/// A line panel: one series per entry of `series`, optional dashed horizontal lines,
/// optional log scale (points at or below zero are left out there).
#[allow(clippy::too_many_arguments)]
fn line_panel(
    area: &Area<'_>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    dashed: &[f64],
    log: bool,
    legend: bool,
) -> anyhow::Result<()> {
    let x_max = series.iter().flat_map(|s| s.2.iter().map(|p| p.0)).fold(1.0, f64::max);
    let ys = series.iter().flat_map(|s| s.2.iter().map(|p| p.1)).chain(dashed.iter().copied());
    let mut chart = ChartBuilder::on(area);
    chart.caption(title, ("sans-serif", 16)).margin(8).x_label_area_size(28).y_label_area_size(62);
    let lines = Lines { x_max, x_label, y_label, series, dashed, legend };
    if log {
        let positive: Vec<f64> = ys.filter(|v| *v > 0.0 && v.is_finite()).collect();
        let lo = positive.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = positive.iter().copied().fold(0.0, f64::max);
        let (lo, hi) = if lo.is_finite() && hi > 0.0 { (lo * 0.7, hi * 1.4) } else { (1e-6, 1.0) };
        let c = chart.build_cartesian_2d(0.0..x_max, (lo..hi).log_scale()).map_err(e)?;
        lines.draw(c, &|v| format!("{v:.0e}"), &|y| y > 0.0)
    } else {
        let (lo, hi) = range(ys);
        let c = chart.build_cartesian_2d(0.0..x_max, lo..hi).map_err(e)?;
        lines.draw(c, &|v| format!("{v:.3}"), &|_| true)
    }
}

/// What a line panel draws, whatever its y scale.
struct Lines<'a> {
    x_max: f64,
    x_label: &'a str,
    y_label: &'a str,
    series: &'a [Series],
    dashed: &'a [f64],
    legend: bool,
}

impl Lines<'_> {
    fn draw<'b, Y>(
        &self,
        mut c: ChartContext<'b, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, Y>>,
        y_format: &dyn Fn(&f64) -> String,
        keep: &dyn Fn(f64) -> bool,
    ) -> anyhow::Result<()>
    where
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        c.configure_mesh()
            .x_desc(self.x_label)
            .y_desc(self.y_label)
            .max_light_lines(1)
            .y_label_formatter(y_format)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        for d in self.dashed {
            c.draw_series(DashedLineSeries::new([(0.0, *d), (self.x_max, *d)], 6, 4, BLACK.stroke_width(1))).map_err(e)?;
        }
        for (name, colour, points) in self.series {
            let colour = *colour;
            let s = c
                .draw_series(LineSeries::new(points.iter().copied().filter(|p| keep(p.1)), colour.stroke_width(2)))
                .map_err(e)?;
            if self.legend {
                s.label(name.as_str()).legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
            }
        }
        if self.legend {
            c.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 12)).draw().map_err(e)?;
        }
        Ok(())
    }
}

/// One bar of a grouped bar chart: its method, its height (none: not drawn), and
/// whether it is faded (a run that did not converge).
type Bar = (Method, Option<f64>, bool);

/// Groups of bars side by side, one colour per method, with the methods' legend.
fn grouped_bars(
    area: &Area<'_>,
    caption: (&str, u32),
    y_max: f64,
    y_label: &str,
    groups: &[(String, Vec<Bar>)],
    legend_label: &dyn Fn(Method) -> String,
) -> anyhow::Result<()> {
    let mut c = ChartBuilder::on(area)
        .caption(caption.0, ("sans-serif", caption.1))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..groups.len().max(1) as f64, 0.0..y_max)
        .map_err(e)?;
    let labels: Vec<&str> = groups.iter().map(|g| g.0.as_str()).collect();
    c.configure_mesh()
        .disable_x_mesh()
        .x_labels(groups.len() * 2 + 1)
        .x_label_formatter(&|x| {
            // Only the tick at a group's centre carries its name.
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.26 { labels.get(i).map(|l| l.to_string()).unwrap_or_default() } else { String::new() }
        })
        .y_desc(y_label)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(e)?;
    for (gi, (_, bars)) in groups.iter().enumerate() {
        let width = 0.8 / bars.len().max(1) as f64;
        for (bi, (method, value, faded)) in bars.iter().enumerate() {
            let Some(v) = value else { continue };
            let x0 = gi as f64 + 0.1 + bi as f64 * width;
            let colour = method_colour(*method);
            let style = if *faded { colour.mix(0.35).filled() } else { colour.filled() };
            c.draw_series([Rectangle::new([(x0, 0.0), (x0 + width * 0.9, *v)], style)]).map_err(e)?;
        }
    }
    for m in Method::ALL {
        let colour = method_colour(m);
        c.draw_series([Rectangle::new([(0.0, 0.0), (0.0, 0.0)], colour.filled())])
            .map_err(e)?
            .label(legend_label(m))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], colour.filled()));
    }
    c.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 11)).draw().map_err(e)?;
    Ok(())
}

/// Fig. 64 for one experiment: ‖s* − s_k‖ (log), Q3, r_x, r_y, r_z with the task box
/// dashed, and ‖u_k‖∞, one line per method.
pub fn fig64(title: &str, runs: &[&RunResult], path: &Path) -> anyhow::Result<()> {
    ensure_font()?;
    anyhow::ensure!(!runs.is_empty(), "no runs to plot");
    let root = BitMapBackend::new(path, (1500, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(e)?;
    let panels = root.split_evenly((2, 3));
    let series = |f: &dyn Fn(&crate::metrics::TracePoint) -> Option<f64>| -> Vec<Series> {
        runs.iter()
            .map(|r| {
                let m = r.scenario.method;
                (
                    format!("{} {}", m.label(), m.description()),
                    method_colour(m),
                    r.trace.iter().filter_map(|t| f(t).map(|v| (t.tick as f64, v))).collect(),
                )
            })
            .collect()
    };
    let threshold = runs[0].metrics.threshold;
    line_panel(&panels[0], "feature error ||s* - s_k||", "servo tick", "error", &series(&|t| t.error), &[threshold], true, true)?;
    line_panel(&panels[1], "manipulability Q3 (eq. 39), log scale", "servo tick", "Q3", &series(&|t| t.q3), &[], true, false)?;
    let ws = runs[0].workspace;
    for (axis, name) in ["r_x (m)", "r_y (m)", "r_z (m)"].iter().enumerate() {
        line_panel(
            &panels[2 + axis],
            &format!("end effector {name}; dashed: task workspace"),
            "servo tick",
            name,
            &series(&|t| Some(t.r[axis])),
            &[ws.min_m[axis], ws.max_m[axis]],
            false,
            false,
        )?;
    }
    line_panel(
        &panels[5],
        "velocity command max|u_k| (m/s); dashed: saturation",
        "servo tick",
        "m/s",
        &series(&|t| Some(t.u.iter().fold(0.0, |a: f64, b| a.max(b.abs())))),
        &[0.01],
        false,
        false,
    )?;
    root.present().map_err(e)?;
    Ok(())
}

/// Fig. 61: one panel per metric, a group of bars per experiment, one bar per method.
pub fn fig61(groups: &[(String, Vec<&RunResult>)], path: &Path) -> anyhow::Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1400, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let root = root
        .titled("Performance per experiment and method (faded: did not converge)", ("sans-serif", 22))
        .map_err(e)?;
    let panels = root.split_evenly((2, 2));
    type Get = fn(&RunResult) -> Option<f64>;
    let metrics: [(&str, Get); 4] = [
        ("T_max (servo ticks)", |r| Some(r.metrics.t_max as f64)),
        ("t_d (ticks to 10 %)", |r| r.metrics.t_d.map(|v| v as f64)),
        ("t_s (ticks 10 % to threshold)", |r| r.metrics.t_s.map(|v| v as f64)),
        ("d_eff (m)", |r| Some(r.metrics.d_eff_m)),
    ];
    for (panel, (name, get)) in panels.iter().zip(metrics) {
        let hi = groups.iter().flat_map(|g| g.1.iter().filter_map(|r| get(r))).fold(0.0, f64::max).max(1e-9) * 1.15;
        let bars: Vec<(String, Vec<Bar>)> = groups
            .iter()
            .map(|(label, runs)| (label.clone(), runs.iter().map(|r| (r.scenario.method, get(r), !r.metrics.converged)).collect()))
            .collect();
        grouped_bars(panel, (name, 16), hi, "", &bars, &|m| format!("{} {}", m.label(), m.description()))?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Fig. 23: a row per object, T1, T2 and Q3 of each estimator against the step.
pub fn fig23(studies: &[JacobianStudy], path: &Path) -> anyhow::Result<()> {
    ensure_font()?;
    anyhow::ensure!(!studies.is_empty(), "no studies to plot");
    let root = BitMapBackend::new(path, (1500, 330 * studies.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let rows = root.split_evenly((studies.len(), 3));
    for (si, st) in studies.iter().enumerate() {
        type Get = fn(&crate::jacobian::EstimatorCurves) -> &Vec<f64>;
        let getters: [(&str, Get, bool); 3] = [("T1", |c| &c.t1, true), ("T2", |c| &c.t2, true), ("Q3", |c| &c.q3, true)];
        for (pi, (name, get, log)) in getters.iter().enumerate() {
            let series: Vec<Series> = st
                .curves
                .iter()
                .enumerate()
                .map(|(i, c)| (c.name.clone(), palette(i), get(c).iter().enumerate().map(|(k, v)| (k as f64, *v)).collect()))
                .collect();
            line_panel(&rows[si * 3 + pi], &format!("{}: {name}", st.object.experiment()), "babbling step", name, &series, &[], *log, pi == 0)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Fig. 18: the camera's view of one occluded frame, in the image plane seen from the
/// camera (x right, y down): the true shape, the points the camera saw, and the points
/// the predictor filled in.
pub fn fig18(
    title: &str,
    truth: &[[f64; 3]],
    fused: &[[f64; 3]],
    visible: &[bool],
    path: &Path,
) -> anyhow::Result<()> {
    ensure_font()?;
    let proj = |p: &[f64; 3]| (p[0] / p[2], p[1] / p[2]);
    let all: Vec<(f64, f64)> = truth.iter().chain(fused).map(proj).collect();
    let (x0, x1) = range(all.iter().map(|p| p.0));
    let (y0, y1) = range(all.iter().map(|p| p.1));
    let root = BitMapBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut c = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y1..y0)
        .map_err(e)?;
    c.configure_mesh().x_desc("x/z").y_desc("y/z").label_style(("sans-serif", 12)).draw().map_err(e)?;
    c.draw_series(LineSeries::new(truth.iter().map(proj), BLACK.stroke_width(2)))
        .map_err(e)?
        .label("true shape")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK.stroke_width(2)));
    let seen = RGBColor(30, 150, 60);
    c.draw_series(fused.iter().zip(visible).filter(|(_, v)| **v).map(|(p, _)| Circle::new(proj(p), 4, seen.filled())))
        .map_err(e)?
        .label("seen by the camera")
        .legend(move |(x, y)| Circle::new((x + 8, y), 4, seen.filled()));
    let filled = RGBColor(200, 30, 40);
    c.draw_series(fused.iter().zip(visible).filter(|(_, v)| !**v).map(|(p, _)| Cross::new(proj(p), 5, filled.stroke_width(2))))
        .map_err(e)?
        .label("filled from the prediction")
        .legend(move |(x, y)| Cross::new((x + 8, y), 5, filled.stroke_width(2)));
    c.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 13)).draw().map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// One line of [`fill_error`]: its object, its name and its (servo tick, mm) points.
pub type FillLine = (crate::scenario::Object, String, Vec<(f64, f64)>);

/// The fill error against the servo tick: one panel per object, one named line per fill
/// (ticks without hidden points are left out).
pub fn fill_error(lines: &[FillLine], path: &Path) -> anyhow::Result<()> {
    ensure_font()?;
    let mut objects: Vec<crate::scenario::Object> = Vec::new();
    for (o, ..) in lines {
        if !objects.contains(o) {
            objects.push(*o);
        }
    }
    anyhow::ensure!(!objects.is_empty(), "no fill errors to plot");
    let root = BitMapBackend::new(path, (1500, 380)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let panels = root.split_evenly((1, objects.len()));
    for (area, object) in panels.iter().zip(&objects) {
        let series: Vec<Series> = lines
            .iter()
            .filter(|(o, ..)| o == object)
            .enumerate()
            .map(|(i, (_, name, points))| (name.clone(), palette(i), points.clone()))
            .collect();
        line_panel(area, &format!("{}: fill error", object.experiment()), "servo tick", "mm", &series, &[], false, true)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Bars of the success rate per method for each group of the robustness sweep.
pub fn success_rates(groups: &[(String, Vec<(Method, f64)>)], path: &Path) -> anyhow::Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1200, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let bars: Vec<(String, Vec<Bar>)> = groups
        .iter()
        .map(|(label, rates)| (label.clone(), rates.iter().map(|(m, v)| (*m, Some(*v), false)).collect()))
        .collect();
    grouped_bars(&root, ("Robustness sweep: success rate per method", 20), 1.1, "converged fraction", &bars, &|m| m.label().to_owned())?;
    root.present().map_err(e)?;
    Ok(())
}
