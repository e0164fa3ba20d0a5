//! Run output: CSV of every period, and a PNG of reference vs measured force, error and `u`
//! against time, laid out like the thesis's figures 3-4 to 4-8 (plotters, bitmap backend).
//! Text is drawn with DejaVu Sans from the system (Debian `fonts-dejavu-core`).

use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use thiserror::Error;

use super::Run;

/// Why output could not be written.
#[derive(Debug, Error)]
pub enum OutputError {
    /// File system.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// No font to draw text with.
    #[error("no TrueType font for plot text: install fonts-dejavu-core (looked in {0})")]
    NoFont(String),
    /// The plotting library failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
}

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Register the plot font (once); the error names where it was looked for.
pub fn ensure_font() -> Result<(), OutputError> {
    static FONT: OnceLock<bool> = OnceLock::new();
    let ok = *FONT.get_or_init(|| {
        FONT_PATHS.iter().any(|p| {
            std::fs::read(p).ok().is_some_and(|bytes| {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
            })
        })
    });
    if ok {
        Ok(())
    } else {
        Err(OutputError::NoFont(FONT_PATHS.join(", ")))
    }
}

/// Write every sample as CSV.
pub fn write_csv(run: &Run, path: &Path) -> Result<(), OutputError> {
    let io = |source| OutputError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    writeln!(
        w,
        "t_s,f_ref_n,force_n,force_meas_n,pu_pa,x_m,v_est_m_s,u,saturated,s_pa,phi_pa,supply_pa,neighbor_x_m,rho1,rho2"
    )
    .map_err(io)?;
    for s in &run.samples {
        writeln!(
            w,
            "{:.4},{:.4},{:.4},{:.4},{:.1},{:.7},{:.6},{:.6},{},{:.1},{:.1},{:.0},{:.7},{:.5},{:.5}",
            s.t,
            s.f_ref,
            s.force_n,
            s.force_meas_n,
            s.pu_pa,
            s.x_m,
            s.v_est_m_s,
            s.u,
            u8::from(s.saturated),
            s.s_pa,
            s.phi_pa,
            s.supply_pa,
            s.neighbor_x_m,
            s.rho[0],
            s.rho[1]
        )
        .map_err(io)?;
    }
    w.flush().map_err(io)
}

pub(crate) fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

/// The error of a plotting-library failure while drawing `path`.
pub(crate) fn plot_error(path: &Path, e: &dyn std::fmt::Display) -> OutputError {
    OutputError::Plot {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Draw `chart`'s legend: the series' labels in a bordered white box, text `font` pixels high.
pub(crate) fn draw_legend<'a, 'b: 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    font: i32,
    path: &Path,
) -> Result<(), OutputError> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", font))
        .draw()
        .map_err(|e| plot_error(path, &e))
}

/// One trace of a run's plot: its legend, its colour and what it reads of a sample.
type Series<'a> = (&'a str, RGBColor, Box<dyn Fn(&super::Sample) -> f64>);

/// The run plot's panels, top to bottom: each one's axis label and its traces.
fn trace_panels() -> [(&'static str, Vec<Series<'static>>); 3] {
    [
        (
            "force (N)",
            vec![
                ("reference", RGBColor(200, 30, 30), Box::new(|x| x.f_ref)),
                ("measured", RGBColor(20, 60, 200), Box::new(|x| x.force_n)),
            ],
        ),
        (
            "error (N)",
            vec![(
                "F - F_ref",
                RGBColor(20, 130, 40),
                Box::new(|x| x.force_n - x.f_ref),
            )],
        ),
        (
            "valve input u",
            vec![("u", RGBColor(90, 40, 140), Box::new(|x| x.u))],
        ),
    ]
}

/// The run plot's title: scenario, controller, plant and the RMS error after the settle time.
fn run_title(run: &Run) -> String {
    format!(
        "{} - {} on {} - RMS error {:.2} % after {} s",
        run.scenario.name,
        run.scenario.controller.name(),
        run.scenario.plant,
        run.metrics.rms_error_pct,
        run.scenario.settle_s
    )
}

/// Claim `path` for an image about to be drawn: a new file (never over one), so that a
/// missing directory or a refused write is a plain error naming the path, not the plotting
/// backend's debug text.
pub fn new_image(path: &Path) -> Result<(), OutputError> {
    std::fs::File::create_new(path)
        .map(drop)
        .map_err(|source| OutputError::Io {
            path: path.display().to_string(),
            source,
        })
}

/// Draw the run's force, error and `u` traces to a PNG.
pub fn write_plot(run: &Run, path: &Path) -> Result<(), OutputError> {
    ensure_font()?;
    new_image(path)?;
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let s = &run.samples;
    let t_end = s.last().map_or(1.0, |x| x.t);
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let title = run_title(run);
    let root = root
        .titled(&title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let panels = root.split_evenly((3, 1));
    let specs = trace_panels();
    for (area, (label, series)) in panels.iter().zip(specs.iter()) {
        draw_trace_panel(area, label, series, s, t_end, path)?;
    }
    root.present().map_err(|e| err(&e))
}

/// One panel of the run plot: `series` of the samples against time, with a legend.
fn draw_trace_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    label: &str,
    series: &[Series],
    s: &[super::Sample],
    t_end: f64,
    path: &Path,
) -> Result<(), OutputError> {
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let y = range(series.iter().flat_map(|(_, _, f)| s.iter().map(f)));
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, y.0..y.1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(&e))?;
    for (name, color, f) in series {
        let c = *color;
        chart
            .draw_series(LineSeries::new(s.iter().map(|x| (x.t, f(x))), c))
            .map_err(|e| err(&e))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    draw_legend(&mut chart, 14, path)
}

/// The exceedance curve of `v`: each value (at least 1) against the share of values from it up.
fn exceedance(v: &[f64]) -> Vec<(f64, f64)> {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    v.iter()
        .enumerate()
        .map(|(i, &x)| (x.max(1.0), (n - i as f64) / n))
        .collect()
}

/// Latency distributions as exceedance curves (the fraction of samples above each latency, log
/// scales), one line per named series of microsecond values: `tools/bench`'s wake-up plot.
pub fn write_latency_plot(
    series: &[(&str, Vec<f64>)],
    title: &str,
    path: &Path,
) -> Result<(), OutputError> {
    ensure_font()?;
    let draw = |e: &dyn std::fmt::Display| plot_error(path, e);
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw(&e))?;
    let hi = series
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .fold(10.0f64, f64::max)
        * 1.5;
    let n_max = series
        .iter()
        .map(|(_, v)| v.len())
        .max()
        .unwrap_or(1)
        .max(2) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d((1.0f64..hi).log_scale(), (0.5 / n_max..1.0f64).log_scale())
        .map_err(|e| draw(&e))?;
    chart
        .configure_mesh()
        .x_desc("latency, us")
        .y_desc("fraction of wake-ups above")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| draw(&e))?;
    let colors = [BLUE, RED, GREEN, BLACK];
    for (k, (name, v)) in series.iter().enumerate() {
        let pts = exceedance(v);
        let c = colors[k % colors.len()];
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(|e| draw(&e))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    draw_legend(&mut chart, 16, path)?;
    root.present().map_err(|e| draw(&e))?;
    Ok(())
}
