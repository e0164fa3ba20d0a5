//! `finsim fit`: a link's hydraulics from an identification experiment's log.
//!
//! The model is the design note's force equation (docs/design/control.md) with
//! what the plant description adds (`model/plant.rs`): the load cell reads the piston force
//! less the seal friction, so over one sample
//!
//! `F[k+1] - F[k] = th1 T phibar[k] - th2 (x[k+1] - x[k]) - th3 T Fmean[k]
//!                  - b (v[k+1] - v[k]) - Fc (tanh(v[k+1] / vs) - tanh(v[k] / vs))`
//!
//! with `th1 = A Kt / Bp`, `th2 = A^2 / Bp` (the hydraulic stiffness `4 Be / Vt` times `A^2`),
//! `th3 = C_l / Bp` (cross-port leakage), `b` and `Fc` the viscous and Coulomb seal friction,
//! `vs` = 1 mm/s, and `phibar` the sample mean of `DZ(s) sqrt(Ps - sgn(DZ(s)) F / A)` for the
//! spool `s` following the logged command through a second-order valve (`spool_hz`,
//! `spool_damping`) after `delay` samples, `DZ` the overlap `dead_zone`.
//!
//! Separable least squares: for each `(delay, spool_hz, spool_damping, dead_zone)` the five
//! linear factors are solved in closed form; the nonlinear four are searched (a grid, then
//! coordinate descent). Both sides are low-passed alike (zero phase, offline), which leaves
//! the relation exact and the load-cell noise out of band. Standard errors: the linear
//! factors' from the normal equations, the nonlinear ones' from the residual's curvature,
//! both with the residual's autocorrelation counted (the samples are not independent). The
//! velocity is the zero-phase smoothed derivative of the position (offline, so no lag).

pub mod frf;
pub mod record;
pub mod report;

use nalgebra::{DMatrix, DVector, SMatrix};

use crate::control::linalg::expm;
use crate::model::plant::COULOMB_V_SCALE_M_S;
pub use record::{JsonRecord, Range, Record, RecordError};

/// Spool sub-steps per sample for `phibar`.
const NSUB: usize = 4;

/// What the fit takes from outside the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Piston area from the geometry, m^2.
    pub area_m2: f64,
    /// Nominal fluid volume, m^3 (to express the stiffness as a bulk modulus).
    pub volume_m3: f64,
    /// Low-pass of both sides of the regression, Hz.
    pub lowpass_hz: f64,
    /// Low-pass of the position before differentiating it, Hz.
    pub velocity_hz: f64,
}

/// An estimate and its standard error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Est {
    /// Value.
    pub value: f64,
    /// One standard error.
    pub se: f64,
}

impl Est {
    /// Relative standard error.
    pub fn rel(&self) -> f64 {
        (self.se / self.value).abs()
    }
}

/// Why a fit failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FitError {
    /// The record is too short.
    #[error("{0} samples: the fit needs at least 2 s of data")]
    TooShort(usize),
    /// The valve never moved enough.
    #[error("the valve command hardly moved (rms {0:.4}): nothing to identify")]
    NotExcited(f64),
    /// The regression is singular.
    #[error("the data do not determine the model (singular regression): excite the link more")]
    Singular,
}

/// The fitted model of one link.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Fit {
    /// `th1 = A Kt / Bp`, N/s per sqrt(Pa).
    pub th1: Est,
    /// `th2 = A^2 / Bp`, N/m.
    pub th2: Est,
    /// Leakage `th3 = C_l / Bp`, 1/s (`None`: not identifiable, fitted as 0).
    pub th3: Option<Est>,
    /// Viscous seal friction, N s/m.
    pub viscous_n_s_per_m: Est,
    /// Coulomb seal friction, N.
    pub coulomb_n: Est,
    /// Flow gain `Kt = th1 A / th2`, m^3/s/sqrt(Pa).
    pub kt: Est,
    /// Hydraulic stiffness `4 Be / Vt = th2 / A^2`, Pa/m^3.
    pub stiffness_pa_per_m3: Est,
    /// Bulk modulus with the nominal volume, Pa.
    pub bulk_modulus_pa: Est,
    /// Leakage coefficient `C_l = th3 Bp`, m^3/s/Pa.
    pub leakage_m3_s_per_pa: Option<Est>,
    /// Overlap, fraction of full stroke.
    pub dead_zone: Est,
    /// Spool natural frequency, Hz.
    pub spool_hz: Est,
    /// Spool damping.
    pub spool_damping: Est,
    /// Transport delay assumed, samples (the log's, [`Record::delay_samples`]).
    pub delay_samples: f64,
    /// Mean supply over the record, Pa.
    pub ps_mean_pa: f64,
    /// RMS of the (low-passed) one-sample residual, N.
    pub residual_rms_n: f64,
    /// Share of the (low-passed) force change the model explains.
    pub r2: f64,
    /// Samples used.
    pub samples: usize,
    /// Their period, s.
    pub dt: f64,
    /// The options it ran with.
    #[serde(skip)]
    pub opts: FitOptions,
}

/// The nonlinear part of the model.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Nl {
    delay: f64,
    spool_hz: f64,
    zeta: f64,
    dz: f64,
}

/// Everything that does not change with the nonlinear parameters.
struct Prepared<'a> {
    rec: &'a Record,
    area: f64,
    lp: Biquad,
    /// Low-passed `y` and the fixed regressors (`r2..r5`), as columns.
    y: Vec<f64>,
    fixed: [Vec<f64>; 4],
    /// The fixed regressors as they are.
    raw: [Vec<f64>; 4],
}

/// A linear solve for one nonlinear point.
struct Solved {
    theta: DVector<f64>,
    rss: f64,
    gram: DMatrix<f64>,
    resid: Vec<f64>,
}

/// Fit `rec` (one experiment of one link).
pub fn fit(rec: &Record, opts: FitOptions) -> Result<Fit, FitError> {
    check_fittable(rec)?;
    let prep = Prepared::new(rec, opts);
    // 1. spool bandwidth on a grid at typical overlaps and damping
    let delay = rec.delay_samples.clamp(0.0, 4.0);
    let best = prep.grid_search(delay);
    // 2. coordinate descent on (dead zone, log spool, damping) at the best delay
    let nl = prep.descend(best);
    let (sol, cov, with_leak) = prep.solve_final(nl)?;
    let [se_dz, se_lsp, se_z] = prep.nonlinear_se(&sol, nl, with_leak);
    Ok(prep.report(
        &sol,
        &cov,
        nl,
        [se_dz, se_lsp * nl.spool_hz, se_z],
        with_leak,
        opts,
    ))
}

/// Refuse a record too short (under 2 s) or whose valve command hardly moved.
fn check_fittable(rec: &Record) -> Result<(), FitError> {
    let n = rec.len();
    if (n as f64) * rec.dt < 2.0 {
        return Err(FitError::TooShort(n));
    }
    let urms = (rec.u.iter().map(|u| u * u).sum::<f64>() / n as f64).sqrt();
    if urms < 1e-3 {
        return Err(FitError::NotExcited(urms));
    }
    Ok(())
}

impl<'a> Prepared<'a> {
    fn new(rec: &'a Record, opts: FitOptions) -> Self {
        let fs = 1.0 / rec.dt;
        let lp = Biquad::lowpass(opts.lowpass_hz.min(0.4 * fs), fs);
        let vlp = Biquad::lowpass(opts.velocity_hz.min(0.4 * fs), fs);
        let xs = vlp.filtfilt(&rec.x);
        let n = rec.len();
        let v: Vec<f64> = (0..n)
            .map(|k| {
                let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
                (xs[b] - xs[a]) / ((b - a).max(1) as f64 * rec.dt)
            })
            .collect();
        let m = n - 1;
        let y: Vec<f64> = (0..m).map(|k| rec.f[k + 1] - rec.f[k]).collect();
        let r2: Vec<f64> = (0..m).map(|k| -(rec.x[k + 1] - rec.x[k])).collect();
        let r3: Vec<f64> = (0..m)
            .map(|k| -rec.dt * 0.5 * (rec.f[k] + rec.f[k + 1]))
            .collect();
        let r4: Vec<f64> = (0..m).map(|k| -(v[k + 1] - v[k])).collect();
        let th = |v: f64| (v / COULOMB_V_SCALE_M_S).tanh();
        let r5: Vec<f64> = (0..m).map(|k| -(th(v[k + 1]) - th(v[k]))).collect();
        Self {
            rec,
            area: opts.area_m2,
            y: lp.filtfilt(&y),
            fixed: [
                lp.filtfilt(&r2),
                lp.filtfilt(&r3),
                lp.filtfilt(&r4),
                lp.filtfilt(&r5),
            ],
            raw: [r2, r3, r4, r5],
            lp,
        }
    }

    /// The best point of a coarse grid over spool bandwidth and overlap, at the delay `delay`.
    fn grid_search(&self, delay: f64) -> Nl {
        let mut best = (
            f64::INFINITY,
            Nl {
                delay,
                spool_hz: 60.0,
                zeta: 0.7,
                dz: 0.02,
            },
        );
        for i in 0..16 {
            let spool_hz = 8.0 * (300.0f64 / 8.0).powf(i as f64 / 15.0);
            for dz in [0.0, 0.02, 0.05] {
                let nl = Nl {
                    delay,
                    spool_hz,
                    zeta: 0.7,
                    dz,
                };
                let rss = self.solve(nl).map_or(f64::INFINITY, |s| s.rss);
                if rss < best.0 {
                    best = (rss, nl);
                }
            }
        }
        best.1
    }

    /// Coordinate descent from `nl` on dead zone, log spool bandwidth and damping, delay held.
    fn descend(&self, mut nl: Nl) -> Nl {
        let rss_of = |nl: Nl| self.solve(nl).map_or(f64::INFINITY, |s| s.rss);
        for _ in 0..4 {
            nl.dz = golden(|dz| rss_of(Nl { dz, ..nl }), 0.0, 0.15, 24);
            let ls = golden(
                |l| {
                    rss_of(Nl {
                        spool_hz: l.exp(),
                        ..nl
                    })
                },
                (5.0f64).ln(),
                (400.0f64).ln(),
                24,
            );
            nl.spool_hz = ls.exp();
            nl.zeta = golden(|z| rss_of(Nl { zeta: z, ..nl }), 0.2, 1.6, 20);
        }
        nl
    }

    /// The final solve at `nl` and its covariance, leakage (the flag) only if the data show it.
    fn solve_final(&self, nl: Nl) -> Result<(Solved, DMatrix<f64>, bool), FitError> {
        let mut sol = self.solve(nl).ok_or(FitError::Singular)?;
        let mut with_leak = true;
        let mut cov = covariance(&sol, self.inflation(&sol.resid));
        // leakage only when the data show it
        if sol.theta[2] <= 0.0 || sol.theta[2].abs() < 2.0 * cov[(2, 2)].sqrt() {
            with_leak = false;
            sol = self.solve_with(nl, false).ok_or(FitError::Singular)?;
            cov = covariance(&sol, self.inflation(&sol.resid));
        }
        Ok((sol, cov, with_leak))
    }

    /// Standard errors of dead zone, log spool bandwidth and damping from the residual's curvature.
    fn nonlinear_se(&self, sol: &Solved, nl: Nl, with_leak: bool) -> [f64; 3] {
        let sig2 = sol.rss / (sol.resid.len() as f64 - 9.0).max(1.0) * self.inflation(&sol.resid);
        let curv = |f: &dyn Fn(f64) -> f64, x: f64, h: f64| {
            let c = (f(x + h) - 2.0 * f(x) + f(x - h)) / (h * h);
            if c > 0.0 {
                (sig2 / c).sqrt()
            } else {
                f64::INFINITY
            }
        };
        let rss_leak = |nl: Nl| {
            self.solve_with(nl, with_leak)
                .map_or(f64::INFINITY, |s| s.rss)
        };
        let dz_h = 0.002;
        let se_dz = curv(&|dz| rss_leak(Nl { dz, ..nl }), nl.dz.max(dz_h), dz_h);
        let se_lsp = curv(
            &|l| {
                rss_leak(Nl {
                    spool_hz: l.exp(),
                    ..nl
                })
            },
            nl.spool_hz.ln(),
            0.03,
        );
        let se_z = curv(&|z| rss_leak(Nl { zeta: z, ..nl }), nl.zeta, 0.03);
        [se_dz, se_lsp, se_z]
    }

    /// `T phibar[k]` for every sample.
    fn phibar(&self, nl: Nl) -> Vec<f64> {
        let rec = self.rec;
        let h = rec.dt / NSUB as f64;
        let (phi, gam) = spool_step(nl.spool_hz, nl.zeta, h);
        let n = rec.len();
        // the command in force `tau` samples after sample 0
        let u_at = |tau: f64| {
            let i = (tau - nl.delay).floor();
            rec.u[(i.max(0.0) as usize).min(n - 1)].clamp(-1.0, 1.0)
        };
        let mut q = [u_at(0.0), 0.0];
        let g = |s: f64, pu: f64, ps: f64| {
            let o = dz_open(s, nl.dz);
            o * (ps - o.signum() * pu).max(0.01 * ps).sqrt()
        };
        let mut out = Vec::with_capacity(n - 1);
        for k in 0..n - 1 {
            let ps = rec.ps[k].max(1.0e5);
            let (p0, p1) = (rec.f[k] / self.area, rec.f[k + 1] / self.area);
            let mut acc = 0.0;
            let mut g0 = g(q[0], p0, ps);
            for j in 0..NSUB {
                let u = u_at(k as f64 + (j as f64 + 0.5) / NSUB as f64);
                let s0 = q[0];
                q = [
                    phi[(0, 0)] * s0 + phi[(0, 1)] * q[1] + gam[0] * u,
                    phi[(1, 0)] * s0 + phi[(1, 1)] * q[1] + gam[1] * u,
                ];
                let a = (j + 1) as f64 / NSUB as f64;
                let g1 = g(q[0], p0 + a * (p1 - p0), ps);
                acc += 0.5 * (g0 + g1);
                g0 = g1;
            }
            out.push(rec.dt * acc / NSUB as f64);
        }
        out
    }

    fn solve(&self, nl: Nl) -> Option<Solved> {
        self.solve_with(nl, true)
    }

    /// The linear factors `[th1, th2, th3, b, Fc]` at `nl` (`th3` fixed at 0 without leakage).
    fn solve_with(&self, nl: Nl, leak: bool) -> Option<Solved> {
        let r1 = self.lp.filtfilt(&self.phibar(nl));
        let cols: Vec<&[f64]> = [&r1[..]]
            .into_iter()
            .chain(self.fixed.iter().map(Vec::as_slice))
            .enumerate()
            .filter(|(i, _)| leak || *i != 2)
            .map(|(_, c)| c)
            .collect();
        // skip the filters' edges
        let skip = (0.5 / self.rec.dt) as usize;
        let m = self.y.len();
        if m <= 2 * skip + 10 {
            return None;
        }
        let rows = skip..m - skip;
        let p = cols.len();
        let scale: Vec<f64> = cols
            .iter()
            .map(|c| {
                let s = (rows.clone().map(|k| c[k] * c[k]).sum::<f64>()).sqrt();
                if s > 0.0 {
                    1.0 / s
                } else {
                    1.0
                }
            })
            .collect();
        let (g, b) = self.normal_equations(&cols, &scale, rows.clone());
        let gi = g.clone().try_inverse()?;
        let ts = &gi * &b;
        let resid: Vec<f64> = rows
            .clone()
            .map(|k| self.y[k] - (0..p).map(|i| ts[i] * scale[i] * cols[i][k]).sum::<f64>())
            .collect();
        let rss = resid.iter().map(|r| r * r).sum();
        let (theta, gram) = physical(&ts, &gi, &scale, leak);
        Some(Solved {
            theta,
            rss,
            gram,
            resid,
        })
    }

    /// The normal equations `G theta = b` of the scaled columns `cols` over `rows`.
    fn normal_equations(
        &self,
        cols: &[&[f64]],
        scale: &[f64],
        rows: std::ops::Range<usize>,
    ) -> (DMatrix<f64>, DVector<f64>) {
        let p = cols.len();
        let mut g = DMatrix::<f64>::zeros(p, p);
        let mut b = DVector::<f64>::zeros(p);
        for k in rows {
            for i in 0..p {
                let ci = cols[i][k] * scale[i];
                b[i] += ci * self.y[k];
                for j in i..p {
                    g[(i, j)] += ci * cols[j][k] * scale[j];
                }
            }
        }
        for i in 0..p {
            for j in 0..i {
                g[(i, j)] = g[(j, i)];
            }
        }
        (g, b)
    }

    /// Variance inflation of correlated residuals: `1 + 2 sum (1 - k/L) rho_k`.
    fn inflation(&self, r: &[f64]) -> f64 {
        let n = r.len();
        let c0: f64 = r.iter().map(|v| v * v).sum::<f64>() / n as f64;
        if c0 <= 0.0 {
            return 1.0;
        }
        // at least 4 lags, at most a quarter of the residuals (none of a very short record)
        let lag = ((4.0 / (self.lp.cut_hz * self.rec.dt)) as usize)
            .max(4)
            .min(n / 4);
        let mut s = 1.0;
        for k in 1..lag {
            let ck: f64 = (0..n - k).map(|i| r[i] * r[i + k]).sum::<f64>() / n as f64;
            s += 2.0 * (1.0 - k as f64 / lag as f64) * ck / c0;
        }
        s.max(1.0)
    }

    /// The fit's figures: the final solve's factors, what derives from them, the goodness of fit.
    fn report(
        &self,
        sol: &Solved,
        cov: &DMatrix<f64>,
        nl: Nl,
        [se_dz, se_hz, se_z]: [f64; 3],
        leak: bool,
        opts: FitOptions,
    ) -> Fit {
        let t = &sol.theta;
        let e = |i: usize| Est {
            value: t[i],
            se: cov[(i, i)].max(0.0).sqrt(),
        };
        let (th1, th2) = (e(0), e(1));
        let a = self.area;
        let stiff = t[1] / (a * a);
        let bp = a * a / t[1];
        Fit {
            th1,
            th2,
            th3: leak.then(|| e(2)),
            viscous_n_s_per_m: e(3),
            coulomb_n: e(4),
            kt: flow_gain(t, cov, a, th1, th2),
            stiffness_pa_per_m3: est(stiff, th2.rel() * stiff),
            bulk_modulus_pa: est(
                stiff * opts.volume_m3 / 4.0,
                th2.rel() * stiff * opts.volume_m3 / 4.0,
            ),
            leakage_m3_s_per_pa: leak.then(|| est(t[2] * bp, e(2).se * bp)),
            dead_zone: est(nl.dz, se_dz),
            spool_hz: est(nl.spool_hz, se_hz),
            spool_damping: est(nl.zeta, se_z),
            delay_samples: nl.delay,
            ps_mean_pa: self.rec.ps.iter().sum::<f64>() / self.rec.len() as f64,
            residual_rms_n: (sol.rss / sol.resid.len() as f64).sqrt(),
            r2: self.r2(sol),
            samples: self.rec.len(),
            dt: self.rec.dt,
            opts,
        }
    }

    /// Share of the (low-passed) force change `sol` explains over the rows it fitted.
    fn r2(&self, sol: &Solved) -> f64 {
        let ssy: f64 = self.y.iter().map(|v| v * v).sum::<f64>() * sol.resid.len() as f64
            / self.y.len() as f64;
        if ssy > 0.0 {
            1.0 - sol.rss / ssy
        } else {
            0.0
        }
    }
}

/// An estimate of `value` with standard error `se`.
fn est(value: f64, se: f64) -> Est {
    Est { value, se }
}

/// The flow gain `Kt = th1 A / th2` and its standard error by the delta method.
fn flow_gain(t: &DVector<f64>, cov: &DMatrix<f64>, a: f64, th1: Est, th2: Est) -> Est {
    let kt = t[0] * a / t[1];
    let rel = (th1.rel().powi(2) + th2.rel().powi(2) - 2.0 * cov[(0, 1)] / (t[0] * t[1]))
        .max(0.0)
        .sqrt();
    est(kt, rel * kt.abs())
}

/// Undo the columns' `scale` on the factors and `gi`, with `th3 = 0` put back without leakage.
fn physical(
    ts: &DVector<f64>,
    gi: &DMatrix<f64>,
    scale: &[f64],
    leak: bool,
) -> (DVector<f64>, DMatrix<f64>) {
    let mut theta = DVector::<f64>::zeros(5);
    let mut gram = DMatrix::<f64>::zeros(5, 5);
    let idx: Vec<usize> = (0..5).filter(|i| leak || *i != 2).collect();
    for (a, &i) in idx.iter().enumerate() {
        theta[i] = ts[a] * scale[a];
        for (bb, &j) in idx.iter().enumerate() {
            gram[(i, j)] = gi[(a, bb)] * scale[a] * scale[bb];
        }
    }
    (theta, gram)
}

fn covariance(sol: &Solved, inflation: f64) -> DMatrix<f64> {
    let dof = (sol.resid.len() as f64 - 9.0).max(1.0);
    &sol.gram * (sol.rss / dof * inflation)
}

/// The force the fitted model predicts `horizon` samples ahead of each measured one, from the
/// logged command and motion alone (`None` for the first `horizon` samples): how well the
/// model carries the force over a stretch, which the one-sample residual cannot show.
pub fn predict(rec: &Record, fit: &Fit, horizon: usize) -> Vec<Option<f64>> {
    let prep = Prepared::new(rec, fit.opts);
    let nl = Nl {
        delay: fit.delay_samples,
        spool_hz: fit.spool_hz.value,
        zeta: fit.spool_damping.value,
        dz: fit.dead_zone.value,
    };
    let r1 = prep.phibar(nl);
    let th = [
        fit.th2.value,
        fit.th3.map_or(0.0, |t| t.value),
        fit.viscous_n_s_per_m.value,
        fit.coulomb_n.value,
    ];
    let inc: Vec<f64> = (0..r1.len())
        .map(|k| fit.th1.value * r1[k] + (0..4).map(|i| th[i] * prep.raw[i][k]).sum::<f64>())
        .collect();
    (0..rec.len())
        .map(|k| {
            (k >= horizon).then(|| rec.f[k - horizon] + inc[k - horizon..k].iter().sum::<f64>())
        })
        .collect()
}

/// The overlap's effective opening: 0 inside it, then linear to 1 at full stroke.
pub fn dz_open(s: f64, dz: f64) -> f64 {
    let s = s.clamp(-1.0, 1.0);
    if s.abs() <= dz {
        0.0
    } else {
        (s - s.signum() * dz) / (1.0 - dz)
    }
}

/// Exact zero-order-hold step of `s'' = w^2 (u - s) - 2 zeta w s'` over `h`.
fn spool_step(hz: f64, zeta: f64, h: f64) -> (SMatrix<f64, 2, 2>, [f64; 2]) {
    let w = std::f64::consts::TAU * hz;
    let a = SMatrix::<f64, 3, 3>::new(0.0, 1.0, 0.0, -w * w, -2.0 * zeta * w, w * w, 0.0, 0.0, 0.0);
    let e = expm(a * h);
    (
        SMatrix::<f64, 2, 2>::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]),
        [e[(0, 2)], e[(1, 2)]],
    )
}

/// Golden-section search for the minimum of `f` on `[a, b]`.
fn golden(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64, iters: usize) -> f64 {
    let r = 0.5 * (5.0f64.sqrt() - 1.0);
    let mut c = b - r * (b - a);
    let mut d = a + r * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..iters {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - r * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + r * (b - a);
            fd = f(d);
        }
    }
    if fc < fd {
        c
    } else {
        d
    }
}

/// A second-order Butterworth low-pass (bilinear transform), run forward and backward.
#[derive(Debug, Clone, Copy)]
pub struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    /// Cutoff, Hz.
    pub cut_hz: f64,
}

impl Biquad {
    /// Cutoff `cut_hz` at sample rate `fs`.
    pub fn lowpass(cut_hz: f64, fs: f64) -> Self {
        let k = (std::f64::consts::PI * cut_hz / fs).tan();
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let norm = 1.0 / (1.0 + k / q + k * k);
        let b0 = k * k * norm;
        Self {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm],
            cut_hz,
        }
    }

    fn run(&self, x: impl Iterator<Item = f64>, first: f64) -> Vec<f64> {
        // start at rest on the first value: no step at the edge
        let (mut x1, mut x2, mut y1, mut y2) = (first, first, first, first);
        x.map(|x0| {
            let y0 =
                self.b[0] * x0 + self.b[1] * x1 + self.b[2] * x2 - self.a[0] * y1 - self.a[1] * y2;
            (x2, x1, y2, y1) = (x1, x0, y1, y0);
            y0
        })
        .collect()
    }

    /// Zero-phase filtering (forward, then backward).
    pub fn filtfilt(&self, x: &[f64]) -> Vec<f64> {
        if x.is_empty() {
            return vec![];
        }
        let f = self.run(x.iter().copied(), x[0]);
        let last = *f.last().unwrap_or(&0.0);
        let mut b = self.run(f.iter().rev().copied(), last);
        b.reverse();
        b
    }
}
