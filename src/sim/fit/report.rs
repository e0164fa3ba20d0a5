//! What `finsim fit` hands the user: the fit with its frequency responses, the modes and
//! warnings, the `estimates = { ... }` block `link.estimates` and `finctl set --estimates`
//! take as is, a text summary and a PNG (measured responses against the fitted model, and
//! the measured force against the model's prediction over the experiment).

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Complex;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::frf::{self, FrfPoint, Mode, SAFE_MODE_HZ};
use super::{fit, predict, Est, Fit, FitError, FitOptions, Record};
use crate::control::model::{Estimates, Identified, LinkEstimates};
use crate::sim::output::{draw_legend, ensure_font, plot_error, range, OutputError};

/// Samples ahead the model's force prediction runs (50 ms at 400 Hz).
pub const PREDICT_SAMPLES: usize = 20;

/// A fitted experiment.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The fit.
    pub fit: Fit,
    /// Measured command -> force response.
    pub force: Vec<FrfPoint>,
    /// Measured command -> position response.
    pub position: Vec<FrfPoint>,
    /// The fitted model's command -> force response at the same frequencies.
    pub model: Vec<FrfPoint>,
    /// Lightly damped modes of the measured force response, lowest first.
    pub modes: Vec<Mode>,
    /// Highest frequency up to which the force response is coherent, Hz.
    pub coherent_to_hz: f64,
    /// What the user must know before using the estimates.
    pub warnings: Vec<String>,
    /// The force predicted [`PREDICT_SAMPLES`] ahead.
    pub predicted: Vec<Option<f64>>,
    /// RMS of measured minus predicted force, N.
    pub predict_rms_n: f64,
}

/// Fit `rec` and measure its responses.
pub fn analyse(rec: &Record, opts: FitOptions) -> Result<Analysis, FitError> {
    let f = fit(rec, opts)?;
    let dt = rec.dt;
    // windows of about 2.5 s: 0.4 Hz resolution at 400 Hz
    let nseg = ((2.5 / dt) as usize).next_power_of_two();
    let hi = 0.45 / dt;
    let force = frf::welch(&rec.u, &rec.f, dt, nseg, 0.3, hi);
    let position = frf::welch(&rec.u, &rec.x, dt, nseg, 0.3, hi);
    let model = model_response(&f, &force, &position, dt);
    let modes = modes_against(&force, &model);
    let coherent_to_hz = frf::coherent_to_hz(&force);
    let warnings = warnings(&modes, coherent_to_hz);
    let predicted = predict(rec, &f, PREDICT_SAMPLES);
    let predict_rms_n = rms_off(&predicted, &rec.f);
    Ok(Analysis {
        fit: f,
        force,
        position,
        model,
        modes,
        coherent_to_hz,
        warnings,
        predicted,
        predict_rms_n,
    })
}

/// The fitted model's command -> force response, driven by the measured position response.
fn model_response(f: &Fit, force: &[FrfPoint], position: &[FrfPoint], dt: f64) -> Vec<FrfPoint> {
    force
        .iter()
        .zip(position)
        .map(|(p, x)| {
            let hx = Complex::from_polar(x.mag, x.phase_deg.to_radians());
            let h = frf::model_force_response(f, p.hz, hx, dt);
            FrfPoint {
                hz: p.hz,
                mag: h.norm(),
                phase_deg: h.arg().to_degrees(),
                coherence: 1.0,
            }
        })
        .collect()
}

/// The measured force response's lightly damped modes, each marked if the model has it too.
fn modes_against(force: &[FrfPoint], model: &[FrfPoint]) -> Vec<Mode> {
    let model_modes = frf::modes(model);
    let mut modes = frf::modes(force);
    for m in &mut modes {
        m.in_model = model_modes.iter().any(|k| (k.hz / m.hz - 1.0).abs() < 0.15);
    }
    modes
}

/// Why the estimates may be unsafe for arc: a low mode the model lacks, or too little coherence.
fn warnings(modes: &[Mode], coherent_to_hz: f64) -> Vec<String> {
    let mut warnings = vec![];
    for m in modes.iter().filter(|m| !m.in_model && m.hz < SAFE_MODE_HZ) {
        warnings.push(format!(
            "a lightly damped mode at {:.1} Hz (damping {:.3}) that the hydraulic model does not \
             have: a linkage or load-cell mode below {SAFE_MODE_HZ} Hz makes arc's default poles \
             unsafe (design note); lower them before running arc on this link",
            m.hz, m.damping
        ));
    }
    if coherent_to_hz < SAFE_MODE_HZ {
        warnings.push(format!(
            "the response is coherent (0.8) only up to {coherent_to_hz:.0} Hz: a mode between \
             there and {SAFE_MODE_HZ} Hz cannot be excluded: check with a second experiment up \
             there (finctl ident --f0 20 --f1 120)"
        ));
    }
    warnings
}

/// RMS of measured minus predicted force over the samples that have a prediction.
fn rms_off(predicted: &[Option<f64>], measured: &[f64]) -> f64 {
    let se: Vec<f64> = predicted
        .iter()
        .zip(measured)
        .filter_map(|(p, m)| p.map(|p| (p - m).powi(2)))
        .collect();
    (se.iter().sum::<f64>() / se.len().max(1) as f64).sqrt()
}

impl Analysis {
    /// The estimates, as `link.estimates` takes them.
    pub fn estimates(&self) -> LinkEstimates {
        let f = &self.fit;
        LinkEstimates {
            hydraulics: Estimates {
                area_m2: f.opts.area_m2,
                kt: f.kt.value,
                ps_pa: f.ps_mean_pa,
                volume_m3: f.opts.volume_m3,
                bulk_modulus_pa: f.bulk_modulus_pa.value,
            },
            identified: Identified {
                dead_zone: Some(f.dead_zone.value.clamp(0.0, 0.3)),
                spool_hz: Some(f.spool_hz.value),
                spool_damping: Some(f.spool_damping.value.clamp(0.1, 2.0)),
                coulomb_n: Some(f.coulomb_n.value.max(0.0)),
            },
        }
    }

    /// The TOML file: a comment naming the source, then `estimates = { ... }`.
    pub fn estimates_toml(&self, source: &str, link: usize) -> String {
        let e = self.estimates();
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# finsim fit {source} --link {}: paste the line below into that [[link]] of the",
            link + 1
        );
        let _ = writeln!(
            s,
            "# finforced configuration, or apply it live: finctl set --link {} --estimates FILE",
            link + 1
        );
        let _ = writeln!(
            s,
            "# ({} samples, residual {:.2} N rms, R^2 {:.5}; volume and area are the nominal \
             geometry, the bulk modulus carries the fitted stiffness)",
            self.fit.samples, self.fit.residual_rms_n, self.fit.r2
        );
        let _ = writeln!(
            s,
            "estimates = {{ area_m2 = {:e}, kt = {:e}, ps_pa = {:.0}, volume_m3 = {:e}, \
             bulk_modulus_pa = {:.4e}, dead_zone = {:.4}, spool_hz = {:.2}, spool_damping = {:.3}, \
             coulomb_n = {:.2} }}",
            e.hydraulics.area_m2,
            e.hydraulics.kt,
            e.hydraulics.ps_pa,
            e.hydraulics.volume_m3,
            e.hydraulics.bulk_modulus_pa,
            e.identified.dead_zone.unwrap_or(0.0),
            e.identified.spool_hz.unwrap_or(0.0),
            e.identified.spool_damping.unwrap_or(0.0),
            e.identified.coulomb_n.unwrap_or(0.0),
        );
        s
    }

    /// A human summary: every estimate with its standard error.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        self.write_headline(&mut s);
        for (name, text) in estimate_rows(&self.fit) {
            let _ = writeln!(s, "  {name:<28} {text}");
        }
        self.write_response(&mut s);
        s
    }

    /// The summary's first line: samples, residual, R^2 and how far off the prediction runs.
    fn write_headline(&self, s: &mut String) {
        let f = &self.fit;
        let _ = writeln!(
            s,
            "fit of {} samples ({:.1} s): residual {:.2} N rms per sample, R^2 {:.5}, force {} \
             ms ahead {:.1} N rms",
            f.samples,
            f.samples as f64 * self.dt(),
            f.residual_rms_n,
            f.r2,
            PREDICT_SAMPLES as f64 * self.dt() * 1e3,
            self.predict_rms_n
        );
    }

    /// The summary's frequency-response lines: coherence, each mode, then the warnings.
    fn write_response(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "frequency response: coherent up to {:.0} Hz",
            self.coherent_to_hz
        );
        for m in &self.modes {
            let _ = writeln!(
                s,
                "  lightly damped mode at {:.1} Hz, damping {:.3}, {:.0} dB above its sides ({})",
                m.hz,
                m.damping,
                m.prominence_db,
                if m.in_model {
                    "the hydraulic model has it"
                } else {
                    "not in the hydraulic model"
                }
            );
        }
        for w in &self.warnings {
            let _ = writeln!(s, "warning: {w}");
        }
    }

    fn dt(&self) -> f64 {
        self.fit.dt
    }
}

/// The summary's estimate rows, in order: each name with its value and standard error.
fn estimate_rows(f: &Fit) -> Vec<(&'static str, String)> {
    let pm = |e: Est, unit: &str, scale: f64, prec: usize| {
        format!(
            "{:.*} +- {:.*} {unit}",
            prec,
            e.value * scale,
            prec,
            e.se * scale
        )
    };
    let leakage = match f.leakage_m3_s_per_pa {
        Some(l) => pm(l, "e-15 m^3/s/Pa", 1e15, 2),
        None => "not identifiable from these data (fitted as 0)".into(),
    };
    vec![
        ("flow gain Kt", pm(f.kt, "e-9 m^3/s/sqrt(Pa)", 1e9, 3)),
        (
            "hydraulic stiffness 4Be/Vt",
            pm(f.stiffness_pa_per_m3, "e12 Pa/m^3", 1e-12, 3),
        ),
        (
            "  as bulk modulus (nom. Vt)",
            pm(f.bulk_modulus_pa, "MPa", 1e-6, 1),
        ),
        ("th1 = A Kt / Bp", pm(f.th1, "N/s/sqrt(Pa)", 1.0, 3)),
        ("th2 = A^2 / Bp", pm(f.th2, "kN/m", 1e-3, 2)),
        ("overlap", pm(f.dead_zone, "% of stroke", 100.0, 2)),
        ("spool bandwidth", pm(f.spool_hz, "Hz", 1.0, 1)),
        ("spool damping", pm(f.spool_damping, "", 1.0, 3)),
        (
            "seal friction, viscous",
            pm(f.viscous_n_s_per_m, "N s/m", 1.0, 0),
        ),
        ("seal friction, Coulomb", pm(f.coulomb_n, "N", 1.0, 2)),
        ("leakage", leakage),
        (
            "transport delay (from log)",
            format!("{:.2} samples", f.delay_samples),
        ),
        ("mean supply", format!("{:.2} MPa", f.ps_mean_pa * 1e-6)),
    ]
}

/// What a frequency-response panel reads of each point.
type Get = fn(&FrfPoint) -> f64;

/// The plot's frequency-response panels, top to bottom: axis label and what it reads of a point.
const FREQ_PANELS: [(&str, Get); 4] = [
    ("|F/u| (dB N)", |p| 20.0 * p.mag.max(1e-12).log10()),
    ("phase (deg)", |p| p.phase_deg),
    ("coherence", |p| p.coherence),
    ("|x/u| (dB m)", |p| 20.0 * p.mag.max(1e-12).log10()),
];

/// A magnitude in decibels (floored at -240 dB).
fn db(m: f64) -> f64 {
    20.0 * m.max(1e-12).log10()
}

/// Draw the responses and the force traces.
pub fn write_plot(a: &Analysis, rec: &Record, title: &str, path: &Path) -> Result<(), OutputError> {
    ensure_font()?;
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let root = BitMapBackend::new(path, (1200, 1450)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let panels = root.split_evenly((5, 1));
    for (k, &panel) in FREQ_PANELS.iter().enumerate() {
        draw_response_panel(&panels[k], a, k, panel, path)?;
    }
    draw_force_panel(&panels[4], a, rec, path)?;
    root.present().map_err(|e| err(&e))
}

/// What frequency panel `k` draws: each series' legend, colour and points.
fn response_series(a: &Analysis, k: usize) -> Vec<(&'static str, RGBColor, &[FrfPoint])> {
    if k == 2 {
        vec![
            ("u -> F", RGBColor(20, 60, 200), &a.force[..]),
            ("u -> x", RGBColor(20, 140, 60), &a.position[..]),
        ]
    } else if k == 3 {
        vec![("measured u -> x", RGBColor(20, 140, 60), &a.position[..])]
    } else {
        vec![
            ("measured u -> F", RGBColor(20, 60, 200), &a.force[..]),
            ("fitted model", RGBColor(200, 30, 30), &a.model[..]),
        ]
    }
}

/// The y range of frequency panel `k`, which draws `series`.
fn response_y_range(
    a: &Analysis,
    k: usize,
    series: &[(&str, RGBColor, &[FrfPoint])],
) -> (f64, f64) {
    if k == 2 {
        (0.0, 1.05)
    } else if k == 3 {
        range(a.position.iter().map(|q| db(q.mag)))
    } else if k == 1 {
        (-185.0, 185.0)
    } else {
        range(
            series
                .iter()
                .flat_map(|(_, _, p)| p.iter().map(|q| db(q.mag))),
        )
    }
}

/// Frequency panel `k` (log frequency axis): its series as `get` reads them, with a legend.
fn draw_response_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    a: &Analysis,
    k: usize,
    (label, get): (&str, Get),
    path: &Path,
) -> Result<(), OutputError> {
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let lo = a.force.first().map_or(0.3, |p| p.hz);
    let hi = a.force.last().map_or(200.0, |p| p.hz);
    let series = response_series(a, k);
    let y = response_y_range(a, k, &series);
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(70)
        .build_cartesian_2d((lo..hi).log_scale(), y.0..y.1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("frequency (Hz)")
        .y_desc(label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(&e))?;
    for (name, c, pts) in series {
        chart
            .draw_series(LineSeries::new(pts.iter().map(|p| (p.hz, get(p))), c))
            .map_err(|e| err(&e))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    draw_legend(&mut chart, 14, path)
}

/// The bottom panel: the measured force and the model's prediction of it against time.
fn draw_force_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    a: &Analysis,
    rec: &Record,
    path: &Path,
) -> Result<(), OutputError> {
    let err = |e: &dyn std::fmt::Display| plot_error(path, e);
    let t = |k: usize| rec.t0_s + k as f64 * rec.dt;
    let t_end = t(rec.len().saturating_sub(1)).max(rec.t0_s + rec.dt);
    let y = range(rec.f.iter().copied());
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(70)
        .build_cartesian_2d(rec.t0_s..t_end, y.0..y.1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("force (N)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(&e))?;
    let blue = RGBColor(20, 60, 200);
    let red = RGBColor(200, 30, 30);
    chart
        .draw_series(LineSeries::new(
            rec.f.iter().enumerate().map(|(k, f)| (t(k), *f)),
            blue,
        ))
        .map_err(|e| err(&e))?
        .label("measured")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue));
    let label = format!(
        "model, {} ms ahead ({:.1} N rms off)",
        (PREDICT_SAMPLES as f64 * rec.dt * 1e3).round(),
        a.predict_rms_n
    );
    chart
        .draw_series(LineSeries::new(
            a.predicted
                .iter()
                .enumerate()
                .filter_map(|(k, p)| p.map(|p| (t(k), p))),
            red,
        ))
        .map_err(|e| err(&e))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red));
    draw_legend(&mut chart, 14, path)
}
