//! `finsim sweep`: a scenario's spring over a grid of stiffness and
//! frequency, offline, in parallel, each point the same closed loop as `finsim run` (the
//! daemon's tail controller against the plant), with its tracking and its power figures
//! (`control::power`, averaged over the reference's periods after the settle time); a CSV and
//! PNG heat maps with the resonances of the spring and of the link marked.
//!
//! The resonances: the load's effective mass `meff` on the virtual spring, `f_s = sqrt(Ks /
//! meff) / 2 pi`, a curve over the map; and the link's hydraulic resonance on the same mass,
//! `f_h = sqrt(4 Be A^2 / (Vt meff)) / 2 pi`, a line (or, above the map, named in the caption).
//! Offline only: it allocates and spawns threads.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use thiserror::Error;

use super::output::{ensure_font, plot_error, OutputError};
use super::{run_on, Scenario, SimError};
use crate::model::PlantParams;

/// Why a sweep could not run.
#[derive(Debug, Error)]
pub enum SweepError {
    /// An axis specification is not `FROM:TO:N`.
    #[error("--{axis} {spec}: {why}")]
    Axis {
        /// The flag.
        axis: &'static str,
        /// What was given.
        spec: String,
        /// What is wrong.
        why: String,
    },
    /// A point did not run.
    #[error("the point Ks {ks_n_per_m} N/m, {freq_hz} Hz: {err}")]
    Point {
        /// Its stiffness.
        ks_n_per_m: f64,
        /// Its frequency.
        freq_hz: f64,
        /// Why.
        err: SimError,
    },
    /// Output failed.
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// Largest number of points on an axis.
pub const MAX_AXIS: usize = 64;

/// Parse `FROM:TO:N`: `N` values from `FROM` to `TO`, spaced geometrically (each axis spans a
/// decade or more, where equal ratios are what matters), or a single value `V`. `lo`/`hi`
/// bound the values.
pub fn parse_axis(
    axis: &'static str,
    spec: &str,
    lo: f64,
    hi: f64,
) -> Result<Vec<f64>, SweepError> {
    let bad = |why: String| SweepError::Axis {
        axis,
        spec: spec.into(),
        why,
    };
    let num = |s: &str| {
        s.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= lo && *v <= hi)
            .ok_or_else(|| bad(format!("'{s}' is not a number in [{lo}, {hi}]")))
    };
    let parts: Vec<&str> = spec.split(':').collect();
    match parts[..] {
        [one] => Ok(vec![num(one)?]),
        [a, b, n] => {
            let (a, b) = (num(a)?, num(b)?);
            let n: usize = n
                .trim()
                .parse()
                .ok()
                .filter(|n| (2..=MAX_AXIS).contains(n))
                .ok_or_else(|| bad(format!("the count '{n}' must be 2..={MAX_AXIS}")))?;
            if b <= a {
                return Err(bad(format!("TO {b} must be above FROM {a}")));
            }
            let r = (b / a).powf(1.0 / (n - 1) as f64);
            Ok((0..n)
                .map(|k| if k == n - 1 { b } else { a * r.powi(k as i32) })
                .collect())
        }
        _ => Err(bad("expected FROM:TO:N (or one value)".into())),
    }
}

/// One point's figures.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Point {
    /// Virtual spring constant, N/m.
    pub ks_n_per_m: f64,
    /// Rest-position frequency, Hz.
    pub freq_hz: f64,
    /// RMS force error over RMS reference, %.
    pub rms_error_pct: f64,
    /// Mean mechanical power into the fin, W.
    pub mean_mech_w: f64,
    /// Net mechanical work per period, J.
    pub work_per_cycle_j: f64,
    /// Energy returned to the fin per period, J.
    pub returned_per_cycle_j: f64,
    /// Mean hydraulic power drawn, W.
    pub mean_hydraulic_w: f64,
    /// Net mechanical work out over hydraulic energy in.
    pub efficiency: f64,
    /// Periods the power figures average.
    pub periods: u64,
    /// Fraction of periods at the valve limit.
    pub saturation_fraction: f64,
    /// No divergence, no end stop.
    pub stable: bool,
}

/// The scenario of one point: `base` with its stiffness and frequency, long enough for
/// `periods` whole periods after the settle time.
pub fn point_scenario(base: &Scenario, ks: f64, freq: f64, periods: u32) -> Scenario {
    let mut s = base.clone();
    s.ks_n_per_m = ks;
    s.x0_freq_hz = freq;
    // one period more than asked: the first after the settle time is partial
    s.duration_s = s.settle_s + f64::from(periods + 1) / freq + 0.1;
    s.name = format!("{}-ks{ks:.0}-f{freq:.3}", base.name);
    s
}

/// Run every (Ks, f) point of the grid on `jobs` threads; `progress(done, total)` after each.
/// Points in row order: Ks outer, f inner.
pub fn run_grid(
    base: &Scenario,
    plant: &PlantParams,
    ks: &[f64],
    freq: &[f64],
    periods: u32,
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<Point>, SweepError> {
    let grid: Vec<(f64, f64)> = ks
        .iter()
        .flat_map(|&k| freq.iter().map(move |&f| (k, f)))
        .collect();
    par_map(&grid, jobs, progress, |&(k, f)| {
        run_point(base, plant, k, f, periods)
    })
}

/// `f` over every item on `jobs` threads, the results in the items' order, `progress(done,
/// total)` after each; the first error stops the other threads taking items, and is returned.
pub(crate) fn par_map<T: Sync, R: Send, E: Send>(
    items: &[T],
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
    f: impl Fn(&T) -> Result<R, E> + Sync,
) -> Result<Vec<R>, E> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<R, E>>>> =
        Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|sc| {
        for _ in 0..jobs.clamp(1, items.len().max(1)) {
            sc.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let r = f(item);
                let failed = r.is_err();
                results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, items.len());
                if failed {
                    // the others stop taking items
                    next.store(items.len(), Ordering::Relaxed);
                    break;
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .flatten()
        .collect()
}

fn run_point(
    base: &Scenario,
    plant: &PlantParams,
    ks: f64,
    freq: f64,
    periods: u32,
) -> Result<Point, SweepError> {
    let s = point_scenario(base, ks, freq, periods);
    let r = run_on(&s, plant).map_err(|err| SweepError::Point {
        ks_n_per_m: ks,
        freq_hz: freq,
        err,
    })?;
    let m = &r.metrics;
    Ok(Point {
        ks_n_per_m: ks,
        freq_hz: freq,
        rms_error_pct: m.rms_error_pct,
        mean_mech_w: m.mean_mech_w,
        work_per_cycle_j: m.work_per_cycle_j,
        returned_per_cycle_j: m.returned_per_cycle_j,
        mean_hydraulic_w: m.mean_hydraulic_w,
        efficiency: m.efficiency,
        periods: m.power_periods,
        saturation_fraction: m.saturation_fraction,
        stable: m.stable,
    })
}

/// The resonances of link `link` (1-based) of `plant`: the spring's at `ks` and the
/// hydraulic one, Hz.
pub fn resonances(plant: &PlantParams, link: usize, ks: f64) -> (f64, f64) {
    let n = link - 1;
    let meff = plant.meff(n);
    let tau = std::f64::consts::TAU;
    (
        (ks / meff).sqrt() / tau,
        plant.links[n].hydraulic_wn(meff) / tau,
    )
}

/// The CSV of the points; with a plant and a link, the spring's and the link's resonance at
/// each (a vehicle's sweep, `finctl sweep`, knows no plant). A new file, never over one.
pub fn write_csv(
    points: &[Point],
    resonance: Option<(&PlantParams, usize)>,
    path: &Path,
) -> Result<(), OutputError> {
    use std::io::Write;
    let io = |source| OutputError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create_new(path).map_err(io)?);
    let extra = if resonance.is_some() {
        ",spring_resonance_hz,hydraulic_resonance_hz"
    } else {
        ""
    };
    writeln!(
        w,
        "ks_n_per_m,freq_hz,rms_error_pct,mean_mech_w,work_per_cycle_j,returned_per_cycle_j,\
         mean_hydraulic_w,efficiency,periods,saturation_fraction,stable{extra}"
    )
    .map_err(io)?;
    for p in points {
        let res = resonance.map_or(String::new(), |(plant, link)| {
            let (s, h) = resonances(plant, link, p.ks_n_per_m);
            format!(",{s:.4},{h:.4}")
        });
        writeln!(
            w,
            "{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.6},{}{res}",
            p.ks_n_per_m,
            p.freq_hz,
            p.rms_error_pct,
            p.mean_mech_w,
            p.work_per_cycle_j,
            p.returned_per_cycle_j,
            p.mean_hydraulic_w,
            p.efficiency,
            p.periods,
            p.saturation_fraction,
            p.stable
        )
        .map_err(io)?;
    }
    w.flush().map_err(io)
}

/// What a heat map shows.
struct Map {
    title: &'static str,
    value: fn(&Point) -> f64,
}

const MAPS: [Map; 4] = [
    Map {
        title: "tracking error, % RMS",
        value: |p| p.rms_error_pct,
    },
    Map {
        title: "mean mechanical power into the fin, W",
        value: |p| p.mean_mech_w,
    },
    Map {
        title: "net work per cycle, J",
        value: |p| p.work_per_cycle_j,
    },
    Map {
        title: "efficiency: net mechanical out / hydraulic in",
        value: |p| p.efficiency,
    },
];

/// A colour from blue (low) through green to red (high).
fn colour(a: f64) -> RGBColor {
    let a = a.clamp(0.0, 1.0);
    let c = HSLColor((1.0 - a) * 0.66, 0.85, 0.5).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// A heat map's chart: cells on index axes, `x` the stiffness's and `y` the frequency's.
type MapChart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// PNG heat maps of the points over (Ks, f), log axes, each cell labelled with its value; the
/// spring's resonance drawn as a curve, the link's hydraulic one as a line or in the caption.
pub fn write_maps(
    points: &[Point],
    ks: &[f64],
    freq: &[f64],
    (plant, link): (&PlantParams, usize),
    title: &str,
    path: &Path,
) -> Result<(), OutputError> {
    let (_, f_h) = resonances(plant, link, ks[0]);
    let caption = format!(
        "{title}; link {link} hydraulic resonance {f_h:.1} Hz; white curve: spring resonance \
         sqrt(Ks/meff)/2pi"
    );
    let axes = Axes {
        x: ks,
        x_desc: "Ks, kN/m",
        freq,
    };
    write_grid_maps(points, &axes, Some((plant, link, f_h)), &caption, path)
}

/// A map grid's axes: the stiffness-like axis `x` (its label) and the frequency.
pub(crate) struct Axes<'a> {
    /// The x axis's values.
    pub x: &'a [f64],
    /// Its label.
    pub x_desc: &'static str,
    /// The frequency axis's values, Hz.
    pub freq: &'a [f64],
}

/// The four heat maps of `points` on `axes` (a point's `ks_n_per_m` is its x value), with the
/// spring and hydraulic resonances of `link` of the plant marked when given, under `caption`.
pub(crate) fn write_grid_maps(
    points: &[Point],
    axes: &Axes,
    resonance: Option<(&PlantParams, usize, f64)>,
    caption: &str,
    path: &Path,
) -> Result<(), OutputError> {
    ensure_font()?;
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let root = BitMapBackend::new(path, (1600, 1250)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(caption, ("sans-serif", 20))
        .map_err(|e| err(&e))?;
    for (area, map) in root.split_evenly((2, 2)).iter().zip(&MAPS) {
        let (lo, span) = value_span(points, map);
        let mut chart = map_axes(area, map.title, axes, path)?;
        draw_cells(&mut chart, points, map, axes.freq.len(), (lo, span), path)?;
        if let Some((plant, link, f_h)) = resonance {
            draw_resonances(&mut chart, axes.x, axes.freq, (plant, link), f_h, path)?;
        }
    }
    root.present().map_err(|e| err(&e))
}

/// Where `x` falls on the index axis of the geometric grid `v`, by its logarithm (0: one value).
fn grid_index(v: &[f64], x: f64) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let step = (v[1] / v[0]).ln();
    (x / v[0]).ln() / step
}

/// The tick label at index `x` of grid `v`: its value (in thousands from 1000), or none between.
fn grid_label(v: &[f64], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() > 0.01 || i < 0.0 {
        return String::new();
    }
    v.get(i as usize).map_or(String::new(), |&y| {
        if y >= 1000.0 {
            format!("{:.0}", y / 1e3)
        } else {
            format!("{y:.2}")
        }
    })
}

/// The colour scale of `map` over the points: its lowest finite value and the span above it.
fn value_span(points: &[Point], map: &Map) -> (f64, f64) {
    let vals: Vec<f64> = points
        .iter()
        .map(map.value)
        .filter(|v| v.is_finite())
        .collect();
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = if hi > lo { hi - lo } else { 1.0 };
    (lo, span)
}

/// One heat map's chart and axes: cell `i` spans `i - 0.5 .. i + 0.5`, labelled with its value.
fn map_axes<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    title: &str,
    axes: &Axes,
    path: &Path,
) -> Result<MapChart<'a, 'b>, OutputError> {
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let (ks, freq) = (axes.x, axes.freq);
    let (nk, nf) = (ks.len(), freq.len());
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(-0.5..nk as f64 - 0.5, -0.5..nf as f64 - 0.5)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(axes.x_desc)
        .y_desc("frequency, Hz")
        .x_labels(nk)
        .y_labels(nf)
        .x_label_formatter(&|x| grid_label(ks, *x))
        .y_label_formatter(&|y| grid_label(freq, *y))
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| err(&e))?;
    Ok(chart)
}

/// What a cell says: its value to a precision that suits its size, or that it was unstable.
fn cell_text(v: f64, stable: bool) -> String {
    if !stable {
        "unstable".to_string()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

/// Every point's cell, coloured by `map`'s value (black when unstable), its value written in.
fn draw_cells(
    chart: &mut MapChart,
    points: &[Point],
    map: &Map,
    nf: usize,
    (lo, span): (f64, f64),
    path: &Path,
) -> Result<(), OutputError> {
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    for (i, p) in points.iter().enumerate() {
        let (a, b) = ((i / nf) as f64, (i % nf) as f64);
        let v = (map.value)(p);
        let fill = if v.is_finite() && p.stable {
            colour((v - lo) / span).filled()
        } else {
            BLACK.filled()
        };
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(a - 0.5, b - 0.5), (a + 0.5, b + 0.5)],
                fill,
            )))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(std::iter::once(Text::new(
                cell_text(v, p.stable),
                (a - 0.35, b + 0.1),
                ("sans-serif", 11).into_font().color(&BLACK),
            )))
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// The spring's resonance as a white curve, the link's hydraulic `f_h` as a line if on the map.
fn draw_resonances(
    chart: &mut MapChart,
    ks: &[f64],
    freq: &[f64],
    (plant, link): (&PlantParams, usize),
    f_h: f64,
    path: &Path,
) -> Result<(), OutputError> {
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let (nk, nf) = (ks.len(), freq.len());
    let (f_lo, f_hi) = (-0.5, nf as f64 - 0.5);
    let curve: Vec<(f64, f64)> = (0..400)
        .map(|k| {
            let x = -0.5 + nk as f64 * k as f64 / 399.0;
            let ks_x = ks[0] * (ks[nk.min(2) - 1] / ks[0]).powf(x);
            (x, grid_index(freq, resonances(plant, link, ks_x).0))
        })
        .filter(|(_, y)| *y >= f_lo && *y <= f_hi)
        .collect();
    chart
        .draw_series(LineSeries::new(curve, WHITE.stroke_width(3)))
        .map_err(|e| err(&e))?;
    let y_h = grid_index(freq, f_h);
    if (f_lo..=f_hi).contains(&y_h) {
        chart
            .draw_series(LineSeries::new(
                [(-0.5, y_h), (nk as f64 - 0.5, y_h)],
                BLACK.stroke_width(2),
            ))
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_are_geometric_and_bad_ones_are_named() {
        let v = parse_axis("ks", "2000:100000:12", 1.0, 1e6).unwrap();
        assert_eq!(v.len(), 12);
        assert_eq!((v[0], v[11]), (2000.0, 100000.0));
        let r = v[1] / v[0];
        assert!(v.windows(2).all(|w| (w[1] / w[0] - r).abs() < 1e-9));
        assert_eq!(parse_axis("freq", "1.5", 0.01, 20.0).unwrap(), vec![1.5]);
        for (spec, want) in [
            ("3:1:4", "TO 1 must be above FROM 3"),
            ("1:3:1", "the count '1' must be 2..=64"),
            ("1:3:x", "the count 'x'"),
            ("1:99:4", "'99' is not a number in [0.01, 20]"),
            ("a:3:4", "'a' is not a number"),
            ("1:2", "expected FROM:TO:N"),
            ("nan", "'nan' is not a number"),
        ] {
            let e = parse_axis("freq", spec, 0.01, 20.0)
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with(&format!("--freq {spec}: ")) && e.contains(want),
                "{e}"
            );
        }
    }

    #[test]
    fn a_grid_runs_every_point_in_order_on_several_threads() {
        let mut base = crate::sim::scenario::by_name("spring-1.0hz").unwrap();
        base.settle_s = 1.0;
        base.controller = crate::control::force::ControllerKind::Arc;
        let plant = crate::model::presets::load("vcuuv").unwrap();
        let calls = AtomicUsize::new(0);
        let ks = [10_000.0, 40_000.0];
        let freq = [0.5, 2.0];
        let pts = run_grid(&base, &plant, &ks, &freq, 2, 3, &|done, total| {
            assert!(done <= total && total == 4);
            calls.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();
        assert_eq!(calls.load(Ordering::Relaxed), 4);
        let order: Vec<(f64, f64)> = pts.iter().map(|p| (p.ks_n_per_m, p.freq_hz)).collect();
        assert_eq!(order, [(1e4, 0.5), (1e4, 2.0), (4e4, 0.5), (4e4, 2.0)]);
        for p in &pts {
            assert!(p.stable && p.periods >= 2, "{p:?}");
            assert!(p.mean_hydraulic_w > 0.0 && p.efficiency > 0.0 && p.efficiency < 1.0);
        }
        // the same point alone gives the same figures (nothing shared between threads)
        let again = run_point(&base, &plant, 4e4, 2.0, 2).unwrap();
        assert_eq!(again, pts[3]);
    }
}
