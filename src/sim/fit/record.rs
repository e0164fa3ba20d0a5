//! One link's experiment out of a log: finlog's MCAP samples (as JSON) or its CSV export
//! (`finlog export`), cut to the cycles the experiment ran (`links.N.ident.status` = running)
//! or to `--from`/`--to`. Every cycle must be there with a good sensor frame: the fit
//! integrates the force model from one sample to the next and cannot bridge a hole.

use serde_json::Value;
use thiserror::Error;

use crate::contract::IdentStatus;
use crate::model::N_LINKS;

/// Why a log cannot be fitted.
#[derive(Debug, Error, PartialEq)]
pub enum RecordError {
    /// A column the fit needs is not in the log.
    #[error("the log has no `{0}` (a finforced state log of schema 5 or later is needed)")]
    Column(String),
    /// No link of that number.
    #[error("link {0}: links are 1..=4")]
    Link(usize),
    /// Nothing left to fit.
    #[error("{0}")]
    Empty(String),
    /// A hole in the cycles.
    #[error("cycle {after} is followed by cycle {next}: the fit needs every cycle (a logger gap or a daemon restart inside the range; cut around it with --from/--to)")]
    Gap {
        /// Last cycle before the hole.
        after: u64,
        /// First after it.
        next: u64,
    },
    /// A cycle whose sensor frame failed (the daemon held the last reading).
    #[error("cycle {0}: link's sensor frame failed there (the reading is a held one); cut around it with --from/--to")]
    BadInput(u64),
    /// A CSV that does not parse.
    #[error("CSV line {line}: {why}")]
    Csv {
        /// 1-based line.
        line: usize,
        /// Why.
        why: String,
    },
}

/// What the fit reads of one link, one value per cycle.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Record {
    /// Link, 0-based.
    pub link: usize,
    /// Control period, s.
    pub dt: f64,
    /// First cycle.
    pub first_cycle: u64,
    /// Time of the first sample from the start of the log, s.
    pub t0_s: f64,
    /// Valve command sent.
    pub u: Vec<f64>,
    /// Load-cell force, N.
    pub f: Vec<f64>,
    /// DVRT position, m.
    pub x: Vec<f64>,
    /// Supply pressure, Pa.
    pub ps: Vec<f64>,
    /// The experiment's status in the last sample taken (`None`: no experiment in range).
    pub status: Option<IdentStatus>,
    /// From the SYNC to the valve command taking effect, samples: 0 in lock-step (the
    /// emulator integrates each period with the command of the cycle before it), else the
    /// mean of `t_sent - t_wake` (the valve driver applies a command as it arrives).
    pub delay_samples: f64,
}

/// Which samples to take.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Range {
    /// From this many seconds after the log's first sample.
    pub from_s: Option<f64>,
    /// To this many.
    pub to_s: Option<f64>,
}

struct Row {
    cycle: u64,
    dt: f64,
    u: f64,
    f: f64,
    x: f64,
    ps: f64,
    ok: bool,
    status: u8,
    /// Lock-step cycle (no schedule).
    lockstep: bool,
    /// Send time after wake, s.
    sent_s: f64,
}

impl Record {
    /// From samples as JSON (finlog's MCAP messages).
    pub fn from_json(samples: &[Value], link: usize, range: Range) -> Result<Self, RecordError> {
        let mut r = JsonRecord::new(link)?;
        for v in samples {
            r.push(v)?;
        }
        r.finish(range)
    }

    /// From a CSV export (`finlog export`): a header of flattened names (`links.2.u`), then
    /// one line per cycle.
    pub fn from_csv(text: &str, link: usize, range: Range) -> Result<Self, RecordError> {
        check_link(link)?;
        let mut lines = text.lines();
        let first = lines
            .next()
            .ok_or_else(|| RecordError::Empty("the CSV is empty".into()))?;
        let header = crate::csv::split(first).map_err(|why| RecordError::Csv { line: 1, why })?;
        let mut rows = vec![];
        for (i, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let cells =
                crate::csv::split(line).map_err(|why| RecordError::Csv { line: i + 2, why })?;
            if cells.len() != header.len() {
                return Err(RecordError::Csv {
                    line: i + 2,
                    why: format!("{} cells, the header has {}", cells.len(), header.len()),
                });
            }
            let get = |name: &str| -> Result<f64, RecordError> {
                let c = header
                    .iter()
                    .position(|h| *h == name)
                    .ok_or_else(|| RecordError::Column(name.to_string()))?;
                cells[c]
                    .trim()
                    .parse::<f64>()
                    .map_err(|e| RecordError::Csv {
                        line: i + 2,
                        why: format!("{name} = {:?}: {e}", cells[c]),
                    })
            };
            rows.push(row(&get, link)?);
        }
        Self::from_rows(&rows, link, range)
    }

    /// The record of `rows` in `range`: the experiment's cycles there if any, else all of them.
    fn from_rows(rows: &[Row], link: usize, range: Range) -> Result<Self, RecordError> {
        let (c0, dt) = first_period(rows)?;
        let t = |r: &Row| (r.cycle.saturating_sub(c0)) as f64 * dt;
        let in_time = |r: &Row| {
            range.from_s.is_none_or(|a| t(r) >= a) && range.to_s.is_none_or(|b| t(r) <= b)
        };
        let running = IdentStatus::Running as u8;
        let has_experiment = rows.iter().any(|r| r.status == running && in_time(r));
        let chosen: Vec<&Row> = rows
            .iter()
            .filter(|r| in_time(r) && (!has_experiment || r.status == running))
            .collect();
        // the experiment's cycles, or the whole range: contiguous, every frame good
        let Some(a) = chosen.first() else {
            return Err(RecordError::Empty(format!(
                "no samples of link {} between --from and --to",
                link + 1
            )));
        };
        let mut out = Record {
            link,
            dt,
            first_cycle: a.cycle,
            t0_s: t(a),
            status: None,
            ..Record::default()
        };
        let prev = out.take_contiguous(&chosen)?;
        // how the experiment ended: the first sample after the chosen ones
        if has_experiment {
            let end = prev.unwrap_or(0) + 1;
            out.status = rows
                .iter()
                .find(|r| r.cycle == end)
                .and_then(|r| IdentStatus::from_code(r.status))
                .or(Some(IdentStatus::Running));
        }
        Ok(out)
    }

    /// Append the chosen rows (no holes, good frames) and their mean delay; returns the last cycle.
    fn take_contiguous(&mut self, chosen: &[&Row]) -> Result<Option<u64>, RecordError> {
        let dt = self.dt;
        let mut prev: Option<u64> = None;
        for r in chosen {
            if let Some(p) = prev {
                if r.cycle != p + 1 {
                    return Err(RecordError::Gap {
                        after: p,
                        next: r.cycle,
                    });
                }
            }
            if !r.ok {
                return Err(RecordError::BadInput(r.cycle));
            }
            prev = Some(r.cycle);
            self.u.push(r.u);
            self.f.push(r.f);
            self.x.push(r.x);
            self.ps.push(r.ps);
            if !r.lockstep {
                self.delay_samples += r.sent_s / dt;
            }
        }
        self.delay_samples /= chosen.len() as f64;
        Ok(prev)
    }

    /// Samples.
    pub fn len(&self) -> usize {
        self.u.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }
}

/// The first row's cycle and control period, refusing no rows or a period outside (0, 0.1) s.
fn first_period(rows: &[Row]) -> Result<(u64, f64), RecordError> {
    let first = rows
        .first()
        .ok_or_else(|| RecordError::Empty("the log has no samples".into()))?;
    let (c0, dt) = (first.cycle, first.dt);
    if !(dt > 0.0 && dt < 0.1) {
        return Err(RecordError::Empty(format!(
            "period_s = {dt} in the first sample"
        )));
    }
    Ok((c0, dt))
}

fn check_link(link: usize) -> Result<(), RecordError> {
    if link < N_LINKS {
        Ok(())
    } else {
        Err(RecordError::Link(link.wrapping_add(1)))
    }
}

/// A [`Record`] built one logged sample at a time, so a long MCAP log is never held as JSON
/// (`finforce::logger::mcap::scan`).
pub struct JsonRecord {
    link: usize,
    rows: Vec<Row>,
}

impl JsonRecord {
    /// For link `link` (1..=4).
    pub fn new(link: usize) -> Result<Self, RecordError> {
        check_link(link)?;
        Ok(Self { link, rows: vec![] })
    }

    /// The next sample of the log (a state as JSON).
    pub fn push(&mut self, v: &Value) -> Result<(), RecordError> {
        let get = |path: &str| -> Result<f64, RecordError> {
            path.split('.')
                .try_fold(v, |v, k| match k.parse::<usize>() {
                    Ok(i) => v.get(i),
                    Err(_) => v.get(k),
                })
                .and_then(Value::as_f64)
                .ok_or_else(|| RecordError::Column(path.to_string()))
        };
        self.rows.push(row(&get, self.link)?);
        Ok(())
    }

    /// The record of the samples pushed, cut to `range`.
    pub fn finish(self, range: Range) -> Result<Record, RecordError> {
        Record::from_rows(&self.rows, self.link, range)
    }
}

fn row(get: &dyn Fn(&str) -> Result<f64, RecordError>, n: usize) -> Result<Row, RecordError> {
    let l = |k: &str| get(&format!("links.{n}.{k}"));
    Ok(Row {
        cycle: get("cycle")? as u64,
        dt: get("period_s")?,
        u: l("u")?,
        f: l("force_n")?,
        x: l("position_m")?,
        ps: get("supply_pa")?,
        ok: l("input_ok")? == 1.0,
        status: l("ident.status")? as u8,
        lockstep: get("wake_latency_ns")? >= crate::contract::NO_SCHEDULE as f64,
        sent_s: (get("t_sent_ns")? - get("t_wake_ns")?) * 1e-9,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::CycleState;

    fn states(n: usize, running: std::ops::Range<usize>) -> Vec<Value> {
        (0..n)
            .map(|k| {
                let mut s = CycleState {
                    cycle: 100 + k as u64,
                    period_s: 0.0025,
                    supply_pa: 8e6,
                    ..CycleState::default()
                };
                let l = &mut s.links[2];
                l.input_ok = 1;
                l.u = k as f64;
                l.ident.status = if running.contains(&k) {
                    1
                } else if k >= running.end {
                    2
                } else {
                    0
                };
                serde_json::to_value(s).unwrap()
            })
            .collect()
    }

    #[test]
    fn the_experiments_cycles_are_taken_and_how_it_ended() {
        let r = Record::from_json(&states(50, 10..40), 2, Range::default()).unwrap();
        assert_eq!(r.len(), 30);
        assert_eq!(r.u[0], 10.0);
        assert_eq!(r.first_cycle, 110);
        assert_eq!(r.status, Some(IdentStatus::Done));
        // --from/--to cut inside it
        let cut = Range {
            from_s: Some(0.05),
            to_s: Some(0.06),
        };
        let r = Record::from_json(&states(50, 10..40), 2, cut).unwrap();
        assert_eq!((r.u[0], r.len()), (20.0, 5));
    }

    #[test]
    fn holes_bad_frames_and_missing_columns_are_named() {
        let mut s = states(50, 10..40);
        s.remove(20);
        let e = Record::from_json(&s, 2, Range::default()).unwrap_err();
        assert_eq!(
            e,
            RecordError::Gap {
                after: 119,
                next: 121
            }
        );
        let mut s = states(50, 10..40);
        s[15]["links"][2]["input_ok"] = 0.into();
        let e = Record::from_json(&s, 2, Range::default()).unwrap_err();
        assert_eq!(e, RecordError::BadInput(115));
        let mut s = states(5, 0..5);
        s[0].as_object_mut().unwrap().remove("period_s");
        let e = Record::from_json(&s, 2, Range::default()).unwrap_err();
        assert_eq!(e, RecordError::Column("period_s".into()));
        assert_eq!(
            Record::from_json(&s, 4, Range::default()).unwrap_err(),
            RecordError::Link(5)
        );
    }

    #[test]
    fn a_csv_export_reads_the_same() {
        let s = states(50, 10..40);
        let mut cols = vec![];
        crate::logger::mcap::flatten(&s[0], "", &mut cols);
        let header: Vec<String> = cols.iter().map(|(k, _)| k.clone()).collect();
        let mut text = header.join(",") + "\n";
        for v in &s {
            let mut c = vec![];
            crate::logger::mcap::flatten(v, "", &mut c);
            text += &(c
                .iter()
                .map(|(_, v)| v.as_str())
                .collect::<Vec<_>>()
                .join(",")
                + "\n");
        }
        let a = Record::from_csv(&text, 2, Range::default()).unwrap();
        let b = Record::from_json(&s, 2, Range::default()).unwrap();
        assert_eq!(a, b);
        let col = header.iter().position(|h| h == "cycle").unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let mut cells: Vec<&str> = lines[1].split(',').collect();
        cells[col] = "x";
        lines[1] = cells.join(",");
        let bad = lines.join("\n");
        assert!(matches!(
            Record::from_csv(&bad, 2, Range::default()),
            Err(RecordError::Csv { line: 2, .. })
        ));
    }
}
