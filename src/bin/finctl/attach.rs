//! `finctl attach`: the live view of a running finforced. On a terminal, a ratatui screen:
//! the daemon line, the per-link table, reference against measured force of the selected
//! link, the event list (faults, e-stop, generations, gaps) and histograms of the published
//! wake-up latency and compute time; keys for the e-stop and the reset. Without a terminal
//! (a pipe, a journal), a status block every `--interval` seconds. The state comes from
//! [`finforce::monitor::Monitor`]; this file only draws and reads keys.

use finforce::outln;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::source::Source;
use anyhow::Result;
use finforce::daemon::command::Command;
use finforce::model::N_LINKS;
use finforce::monitor::{Monitor, BIN_EDGES_US};
use finforce::view;
use finforce::view::{controller_name, fault_name, mode_name, setpoint_text, state_name};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, BarChart, Block, Borders, Chart, Dataset, GraphType, List, ListItem, Paragraph, Row,
    Table,
};
use ratatui::Frame;

/// Options of `finctl attach`.
#[derive(clap::Args)]
pub struct AttachArgs {
    /// Seconds of force trace on screen (at most 600).
    #[arg(long, default_value_t = 4.0, value_parser = |s: &str| crate::bounded_seconds(s, 600.0))]
    window: f64,
    /// Without a terminal: seconds between status blocks.
    #[arg(long, default_value_t = 1.0, value_parser = crate::parse_seconds)]
    interval: f64,
    /// Detach after this many seconds (default: until q, Ctrl-C or SIGTERM).
    #[arg(long, value_parser = crate::parse_seconds)]
    duration: Option<f64>,
}

/// What the screen shows besides the state.
#[derive(Debug, Clone, Default)]
pub struct Ui {
    /// Link whose force trace is drawn (0-based).
    pub link: usize,
    /// The answer to the last key command.
    pub message: String,
}

/// Attach until told to stop.
pub fn attach(args: &AttachArgs, me: &str) -> Result<()> {
    let sub = Source::open(me)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let end = args
        .duration
        .map(|d| Instant::now() + Duration::from_secs_f64(d));
    let done = || stop.load(Ordering::Relaxed) || end.is_some_and(|e| Instant::now() >= e);
    let mut m = Monitor::new(Duration::from_secs_f64(args.window), 400.0);
    if !std::io::stdout().is_terminal() {
        return periodic(&sub, &mut m, args.interval, done);
    }
    let mut term = ratatui::init();
    let mut ui = Ui::default();
    let mut cmd = crate::source::Commander::new(&format!("{me}-key"));
    let res = (|| -> Result<()> {
        while !done() {
            while let Some(s) = sub.next()? {
                m.push(&s);
            }
            if let Some(lost) = sub.link_lost() {
                ui.message = lost;
            }
            term.draw(|f| draw(f, &m, &ui))?;
            if event::poll(Duration::from_millis(50))? {
                if let Event::Key(k) = event::read()? {
                    if k.kind != KeyEventKind::Press {
                        continue;
                    }
                    let ctrl_c =
                        k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                    match k.code {
                        _ if ctrl_c => break,
                        KeyCode::Char('q') | KeyCode::Esc => break,
                        KeyCode::Char('e') | KeyCode::Char(' ') => {
                            ui.message = send(&mut cmd, &sub, &Command::EStop)
                        }
                        KeyCode::Char('r') => {
                            ui.message = send(&mut cmd, &sub, &Command::Reset { mask: 0x0F })
                        }
                        KeyCode::Char(c @ '1'..='4') => ui.link = usize::from(c as u8 - b'1'),
                        _ => {}
                    }
                }
            }
        }
        Ok(())
    })();
    ratatui::restore();
    res
}

/// A command from a key, answered in one line.
fn send(cmd: &mut crate::source::Commander, sub: &Source, c: &Command) -> String {
    let r = cmd.call(sub, c, Duration::from_secs(2));
    match r {
        Ok(r) if r.is_accepted() => format!("{c}: accepted at cycle {}: {}", r.cycle, r.reason()),
        Ok(r) => format!("{c}: REJECTED: {}", r.reason()),
        Err(e) => format!("{c}: {e}"),
    }
}

fn periodic(sub: &Source, m: &mut Monitor, interval: f64, done: impl Fn() -> bool) -> Result<()> {
    let mut next = Instant::now();
    let mut shown = 0;
    while !done() {
        if let Some(s) = sub.wait(Duration::from_millis(50))? {
            m.push(&s);
            while let Some(s) = sub.next()? {
                m.push(&s);
            }
        }
        if Instant::now() >= next {
            next += Duration::from_secs_f64(interval);
            if let Some(lost) = sub.link_lost() {
                outln!("{lost}")?;
            }
            if let Some(s) = &m.latest {
                let ev: Vec<&String> = m.events().skip(shown).collect();
                shown += ev.len();
                for e in ev {
                    outln!("event {e}")?;
                }
                outln!("{}", view::to_text(s).trim_end_matches('\n'))?;
                outln!(
                    "samples {}, missed {}, {}, compute p99 {} us\n",
                    m.samples,
                    m.missed,
                    wake_text(m),
                    m.compute.quantile_ns(0.99) / 1000
                )?;
            } else {
                outln!("attached: no state yet")?;
            }
        }
    }
    Ok(())
}

/// The wake-up latency in the text view: none in lock-step.
fn wake_text(m: &Monitor) -> String {
    if m.lockstep {
        "wake lock-step: no schedule".into()
    } else {
        format!("wake p99 {} us", m.wake.quantile_ns(0.99) / 1000)
    }
}

/// The whole screen.
pub fn draw(f: &mut Frame, m: &Monitor, ui: &Ui) {
    let [head, table, middle, bottom, help] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Length(N_LINKS as u16 + 3),
        Constraint::Min(8),
        Constraint::Length(9),
        Constraint::Length(1),
    ])
    .areas(f.area());
    f.render_widget(header(m), head);
    f.render_widget(link_table(m), table);
    let [chart, events] =
        Layout::horizontal([Constraint::Percentage(65), Constraint::Percentage(35)]).areas(middle);
    let [force_chart, power_chart] =
        Layout::vertical([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(chart);
    draw_trace(f, m, ui.link, force_chart);
    draw_power(f, m, ui.link, power_chart);
    f.render_widget(event_list(m, events.height), events);
    let [wake, compute] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(bottom);
    draw_bins(f, m, 0, "wake-up latency", wake);
    draw_bins(f, m, 1, "compute", compute);
    let help_line = if ui.message.is_empty() {
        "e/space E-STOP   r reset all   1-4 force trace of link   q quit".to_string()
    } else {
        ui.message.clone()
    };
    f.render_widget(Paragraph::new(help_line), help);
}

fn header(m: &Monitor) -> Paragraph<'static> {
    let Some(s) = &m.latest else {
        return Paragraph::new("finforced: attached, waiting for state");
    };
    let estop = if s.estop == 1 {
        Span::styled(
            " E-STOP ",
            Style::new()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
        )
    } else {
        Span::raw("e-stop no")
    };
    Paragraph::new(vec![
        Line::from(vec![
            Span::styled(
                format!("finforced {} ", state_name(s.state)),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!(
                "cycle {}  supply {:.2} MPa  ",
                s.cycle,
                s.supply_pa / 1e6
            )),
            estop,
        ]),
        Line::from(format!(
            "generation {}  swim {:.2} Hz  overruns {}  samples {}  missed {}  error frames {}",
            s.generation, s.swim_freq_hz, s.overruns, m.samples, m.missed, s.error_frames
        )),
    ])
}

/// `arc`'s adapted hydraulic factors, or a dash for the other controllers.
fn adapted(l: &finforce::ipc::LinkSample) -> String {
    if controller_name(l.controller) == "arc" && l.arc.rho1 > 0.0 {
        format!("{:.2}/{:.2}", l.arc.rho1, l.arc.rho2)
    } else {
        "-".into()
    }
}

/// The last complete period's mean mechanical and hydraulic power and the efficiency, or
/// this cycle's powers before one completed.
fn power_text(p: &finforce::control::power::PowerSample) -> String {
    if p.periods > 0 {
        format!(
            "{:.0}/{:.0} {:.0}%",
            p.mean_mech_w,
            p.mean_hydraulic_w,
            100.0 * p.efficiency
        )
    } else {
        format!("{:.0}/{:.0}", p.mech_w, p.hydraulic_w)
    }
}

fn link_table(m: &Monitor) -> Table<'static> {
    let head = Row::new([
        "link",
        "mode",
        "ctrl",
        "force N",
        "ref",
        "err N",
        "pos mm",
        "u",
        "rho1/rho2",
        "P W mech/hyd",
        "fault",
        "setpoint",
    ])
    .style(Style::new().add_modifier(Modifier::BOLD));
    let rows = m.latest.iter().flat_map(|s| {
        s.links
            .iter()
            .enumerate()
            .map(move |(n, l)| link_row(n, l, s.swim_freq_hz))
    });
    let widths = [
        Constraint::Length(4),
        Constraint::Length(8),
        Constraint::Length(12),
        Constraint::Length(8),
        Constraint::Length(10),
        Constraint::Length(7),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Length(10),
        Constraint::Length(14),
        Constraint::Length(14),
        Constraint::Min(20),
    ];
    Table::new(rows.collect::<Vec<_>>(), widths)
        .header(head)
        .block(Block::default().borders(Borders::ALL).title("links"))
}

/// Link `n`'s row of the table, red when it is in fault, yellow in contact.
fn link_row(n: usize, l: &finforce::ipc::LinkSample, swim_freq_hz: f64) -> Row<'static> {
    let fault = fault_name(l.fault);
    let contact = l.contact.latched == 1;
    let style = if fault.is_some() {
        Style::new().fg(Color::Red)
    } else if contact {
        Style::new().fg(Color::Yellow)
    } else {
        Style::new()
    };
    let reference = if l.mode == 1 {
        format!("{:.2} mm", l.reference * 1e3)
    } else {
        format!("{:.1} N", l.reference)
    };
    Row::new([
        (n + 1).to_string(),
        mode_name(l.mode).into(),
        controller_name(l.controller).into(),
        format!("{:.1}", l.force_n),
        reference,
        format!("{:.1}", l.error_n),
        format!("{:.2}", l.position_m * 1e3),
        format!("{:.3}", l.u),
        adapted(l),
        power_text(&l.power),
        fault
            .unwrap_or(if contact { "CONTACT" } else { "-" })
            .into(),
        setpoint_text(l, swim_freq_hz),
    ])
    .style(style)
}

fn draw_trace(f: &mut Frame, m: &Monitor, link: usize, area: Rect) {
    let meas: Vec<(f64, f64)> = m.trace(link).map(|p| (p.t_s, p.measured_n)).collect();
    let reference: Vec<(f64, f64)> = m
        .trace(link)
        .filter(|p| p.reference_n.is_finite())
        .map(|p| (p.t_s, p.reference_n))
        .collect();
    let (t0, t1) = match (meas.first(), meas.last()) {
        (Some(a), Some(b)) if b.0 > a.0 => (a.0, b.0),
        (Some(a), _) => (a.0, a.0 + 1.0),
        _ => (0.0, 1.0),
    };
    let (lo, hi) = meas
        .iter()
        .chain(&reference)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        });
    let (lo, hi) = if lo.is_finite() && hi > lo {
        let pad = 0.1 * (hi - lo);
        (lo - pad, hi + pad)
    } else {
        (-1.0, 1.0)
    };
    let chart = Chart::new(vec![
        Dataset::default()
            .name("reference")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Yellow))
            .data(&reference),
        Dataset::default()
            .name("measured")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Cyan))
            .data(&meas),
    ])
    .block(
        Block::default()
            .borders(Borders::ALL)
            .title(format!("link {} force, N (keys 1-4)", link + 1)),
    )
    .x_axis(
        Axis::default()
            .bounds([t0, t1])
            .labels([format!("{t0:.1} s"), format!("{t1:.1} s")]),
    )
    .y_axis(
        Axis::default()
            .bounds([lo, hi])
            .labels([format!("{lo:.0}"), format!("{hi:.0}")]),
    );
    f.render_widget(chart, area);
}

/// Link `link`'s mechanical and hydraulic power over the trace.
fn draw_power(f: &mut Frame, m: &Monitor, link: usize, area: Rect) {
    let mech: Vec<(f64, f64)> = m.trace(link).map(|p| (p.t_s, p.mech_w)).collect();
    let hyd: Vec<(f64, f64)> = m.trace(link).map(|p| (p.t_s, p.hydraulic_w)).collect();
    let (t0, t1) = match (mech.first(), mech.last()) {
        (Some(a), Some(b)) if b.0 > a.0 => (a.0, b.0),
        (Some(a), _) => (a.0, a.0 + 1.0),
        _ => (0.0, 1.0),
    };
    let (lo, hi) = mech
        .iter()
        .chain(&hyd)
        .filter(|p| p.1.is_finite())
        .fold((0.0f64, 1.0f64), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    let chart = Chart::new(vec![
        Dataset::default()
            .name("hydraulic")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Magenta))
            .data(&hyd),
        Dataset::default()
            .name("mechanical")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Green))
            .data(&mech),
    ])
    .block(
        Block::default()
            .borders(Borders::ALL)
            .title(format!("link {} power, W", link + 1)),
    )
    .x_axis(Axis::default().bounds([t0, t1]))
    .y_axis(
        Axis::default()
            .bounds([lo, hi])
            .labels([format!("{lo:.0}"), format!("{hi:.0}")]),
    );
    f.render_widget(chart, area);
}

fn event_list(m: &Monitor, height: u16) -> List<'static> {
    let n = usize::from(height.saturating_sub(2));
    let mut items: Vec<ListItem> = m
        .events()
        .rev()
        .take(n)
        .map(|e| {
            let style = if e.contains("FAULT") || e.contains("E-STOP") {
                Style::new().fg(Color::Red)
            } else {
                Style::new()
            };
            ListItem::new(e.clone()).style(style)
        })
        .collect();
    items.reverse();
    List::new(items).block(Block::default().borders(Borders::ALL).title("events"))
}

fn bin_labels() -> [String; BIN_EDGES_US.len() + 1] {
    std::array::from_fn(|i| match i {
        0 => format!("<{}", BIN_EDGES_US[0]),
        i if i == BIN_EDGES_US.len() => format!(">{}", BIN_EDGES_US[i - 1]),
        i => format!("<{}", BIN_EDGES_US[i]),
    })
}

fn draw_bins(f: &mut Frame, m: &Monitor, which: usize, title: &str, area: Rect) {
    let labels = bin_labels();
    let data: Vec<(&str, u64)> = labels
        .iter()
        .zip(m.bins[which])
        .map(|(l, c)| (l.as_str(), c))
        .collect();
    let h = if which == 0 { &m.wake } else { &m.compute };
    let title = if which == 0 && m.lockstep {
        format!("{title}: lock-step, no schedule")
    } else {
        format!(
            "{title} us: p50 {} p99 {} max {}",
            h.quantile_ns(0.5) / 1000,
            h.quantile_ns(0.99) / 1000,
            if h.n == 0 { 0 } else { h.max_ns / 1000 }
        )
    };
    let chart = BarChart::default()
        .block(Block::default().borders(Borders::ALL).title(title))
        .data(data.as_slice())
        .bar_width(5)
        .bar_gap(1);
    f.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::*;
    use finforce::daemon::fault::FaultCode;
    use finforce::ipc::CycleState;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn screen(m: &Monitor, ui: &Ui) -> String {
        let mut t = Terminal::new(TestBackend::new(140, 40)).unwrap();
        t.draw(|f| draw(f, m, ui)).unwrap();
        let buf = t.backend().buffer().clone();
        let mut out = String::new();
        for y in 0..buf.area.height {
            for x in 0..buf.area.width {
                out.push_str(buf[(x, y)].symbol());
            }
            out.push('\n');
        }
        out
    }

    #[test]
    fn the_screen_shows_links_faults_estop_and_timing() {
        let mut m = Monitor::new(Duration::from_secs(1), 400.0);
        for k in 0..400u64 {
            let mut s = CycleState {
                cycle: k,
                state: 1,
                t_wake_ns: k * 2_500_000,
                wake_latency_ns: 30_000,
                compute_ns: 5_000,
                supply_pa: 8.27e6,
                generation: 1,
                ..CycleState::default()
            };
            s.links[2].mode = 3;
            s.links[2].controller = 4;
            s.links[2].arc.rho1 = 1.23;
            s.links[2].arc.rho2 = 0.87;
            s.links[2].setpoint.ks_n_per_m = 35_000.0;
            s.links[2].reference = 100.0 * (k as f64 * 0.05).sin();
            s.links[2].force_n = 95.0 * (k as f64 * 0.05).sin();
            s.links[2].power.mech_w = 20.0 * (k as f64 * 0.05).sin();
            s.links[2].power.hydraulic_w = 300.0;
            s.links[2].power.periods = 2;
            s.links[2].power.mean_mech_w = 1.5;
            s.links[2].power.mean_hydraulic_w = 33.0;
            s.links[2].power.efficiency = 0.074;
            if k >= 300 {
                s.links[1].fault = FaultCode::SensorLate as u8;
                s.estop = 1;
                s.state = 3;
            }
            m.push(&s);
        }
        let ui = Ui {
            link: 2,
            message: String::new(),
        };
        let out = screen(&m, &ui);
        for want in [
            "finforced e-stop",
            "cycle 399",
            "8.27 MPa",
            "E-STOP",
            "spring",
            "Ks 35000 N/m",
            "arc",
            "1.23/0.87",
            "sensor-late",
            "link 2: FAULT sensor-late",
            "link 3 force, N",
            "link 3 power, W",
            "P W mech/hyd",
            "2/33 7%",
            "wake-up latency us: p50 30 p99 30",
            "compute us: p50 5 p99 5",
            "e/space E-STOP",
        ] {
            assert!(out.contains(want), "{want:?} not on screen:\n{out}");
        }
        // the trace is drawn (braille cells in the chart)
        assert!(
            out.chars().any(|c| ('\u{2801}'..='\u{28ff}').contains(&c)),
            "{out}"
        );
        let ui = Ui {
            link: 0,
            message: "e-stop: accepted at cycle 12".into(),
        };
        let out = screen(&m, &ui);
        assert!(out.contains("link 1 force") && out.contains("accepted at cycle 12"));
    }

    #[test]
    fn a_lock_step_daemon_has_no_wake_up_latency_to_show() {
        let mut m = Monitor::new(Duration::from_secs(1), 400.0);
        for k in 0..10u64 {
            m.push(&CycleState {
                cycle: k,
                wake_latency_ns: finforce::contract::NO_SCHEDULE,
                compute_ns: 5_000,
                ..CycleState::default()
            });
        }
        let ui = Ui {
            link: 2,
            message: String::new(),
        };
        let out = screen(&m, &ui);
        assert!(
            out.contains("wake-up latency: lock-step, no schedule"),
            "{out}"
        );
        assert!(out.contains("compute us: p50 5"), "{out}");
        assert_eq!(wake_text(&m), "wake lock-step: no schedule");
        assert_eq!(m.wake.n, 0);
    }
}
