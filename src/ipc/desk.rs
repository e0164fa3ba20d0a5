//! The operator desk: finforced's main thread answering `finforce/command`. Each
//! poll takes the queued requests without blocking and decides on each ([`Command::decide`]):
//! a rejected one is answered at once with the reason and changes nothing; the e-stop and
//! resets go to the loop through [`Control`]'s atomics and are answered at once (the e-stop
//! always accepted); a configuration change is built here into new [`Params`], put in the
//! reload slot, and answered once the loop has applied it, with the first cycle that ran
//! with it. SIGHUP reloads go through the same desk, so generations count every change.
//! Main thread only: it allocates and may take the reload lock.

use std::sync::atomic::Ordering;

use super::audit::{AuditPublisher, AuditRecord, ReplayGuard};
use super::command_service::{stamp_ms, unix_ms, CommandReply, CommandServer, Incoming};
use super::config_feed::{ConfigFeedError, ConfigPublisher};
use super::sender::Sender;
use super::IpcError;
use crate::contract::{fault_name, CycleState, IdentStatus, LinkMode};
use crate::daemon::advisory::Advisory;
use crate::daemon::command::{Command, Rejected};
use crate::daemon::config::{Config, NeedsRestart};
use crate::daemon::cycle::{Control, Params};
use crate::model::N_LINKS;

/// An experiment only starts on a link that drives: not faulted, no e-stop.
fn refuse_experiment(link: usize, s: &CycleState) -> Result<(), Rejected> {
    let Some(l) = s.links.get(link) else {
        return Ok(()); // decide() names the link
    };
    if s.estop != 0 {
        return Err(Rejected::NotNow(
            "the e-stop is latched: finctl reset before an experiment".into(),
        ));
    }
    if let Some(name) = fault_name(l.fault) {
        return Err(Rejected::NotNow(format!(
            "link {} is in fault ({name}): finctl reset --link {} before an experiment",
            link + 1,
            link + 1
        )));
    }
    Ok(())
}

/// What happened to one request (for the daemon's log).
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Accepted; applies from `cycle` with configuration `generation`.
    Applied {
        /// Who sent it.
        from: Sender,
        /// The command.
        command: Command,
        /// Generation in force.
        generation: u64,
        /// First cycle it applies to.
        cycle: u64,
    },
    /// Refused; nothing changed.
    Rejected {
        /// Who sent it.
        from: Sender,
        /// The command, when the request decoded.
        command: Option<Command>,
        /// Why.
        reason: Rejected,
    },
}

/// The desk's state: the running configuration and the requests awaiting their cycle.
pub struct Desk {
    server: Option<CommandServer>,
    running: Config,
    generation: u64,
    /// Awaiting their generation: the request, its command, the generation and the note its
    /// reply carries (the advisories it brings in).
    pending: Vec<(Incoming, Command, u64, String)>,
    /// Refuses late and replayed requests.
    replay: ReplayGuard,
    /// Where every decision goes (`finforce/audit`), when published.
    audit: Option<AuditPublisher>,
    /// What the last hand-over brought in outside the measured envelope.
    fresh: Vec<Advisory>,
    /// Advisories not yet taken for the log ([`Desk::take_advisories`]).
    to_log: Vec<Advisory>,
    /// Per link, the generation that started the experiment `running` still asks for.
    experiment: [Option<u64>; N_LINKS],
    /// Where every generation's configuration goes (`finforce/config`), when published.
    feed: Option<ConfigPublisher>,
    /// Publishing failures not yet taken for the log.
    feed_errors: Vec<ConfigFeedError>,
    /// The feed's connection update failed at the last poll.
    feed_failing: bool,
}

impl Desk {
    /// A desk over `running` (the configuration the loop started with, generation 0); with
    /// `server` `None` it only serves reloads.
    pub fn new(running: Config, server: Option<CommandServer>) -> Self {
        let experiment =
            std::array::from_fn(|n| (running.link[n].mode == LinkMode::Ident).then_some(0));
        Self {
            server,
            running,
            generation: 0,
            pending: Vec::new(),
            replay: ReplayGuard::default(),
            audit: None,
            fresh: Vec::new(),
            to_log: Vec::new(),
            feed: None,
            feed_errors: Vec::new(),
            feed_failing: false,
            experiment,
        }
    }

    /// Publish every generation's configuration on `feed`, from the running one (generation
    /// 0 at start) on.
    pub fn with_feed(mut self, feed: ConfigPublisher) -> Self {
        if let Err(e) = feed.publish(self.generation, &self.running) {
            self.feed_errors.push(e);
        }
        self.feed = Some(feed);
        self
    }

    /// Publish every decision on `audit`.
    pub fn with_audit(mut self, audit: AuditPublisher) -> Self {
        self.audit = Some(audit);
        self
    }

    /// What failed on the configuration feed since the last call (for the daemon's log).
    pub fn take_feed_errors(&mut self) -> Vec<ConfigFeedError> {
        std::mem::take(&mut self.feed_errors)
    }

    /// The configuration in force (or about to be: after an accepted change).
    pub fn running(&self) -> &Config {
        &self.running
    }

    /// The advisories that changes handed over since the last call brought in, for the log.
    pub fn take_advisories(&mut self) -> Vec<Advisory> {
        std::mem::take(&mut self.to_log)
    }

    /// Hand `params` (built from `cfg`) to the loop as the next generation.
    fn hand_over(&mut self, cfg: Config, mut params: Params, ctl: &Control) -> u64 {
        self.generation += 1;
        params.generation = self.generation;
        // a change not yet taken by the loop is superseded: `cfg` already contains it
        let old = ctl
            .reload
            .lock()
            .map(|mut slot| slot.replace(Box::new(params)))
            .unwrap_or(None);
        drop(old);
        for n in 0..N_LINKS {
            let (was, now) = (&self.running.link[n], &cfg.link[n]);
            let asks = now.mode == LinkMode::Ident;
            if asks && (was.mode != LinkMode::Ident || was.ident != now.ident) {
                self.experiment[n] = Some(self.generation);
            } else if !asks {
                self.experiment[n] = None;
            }
        }
        if let Some(feed) = &self.feed {
            if let Err(e) = feed.publish(self.generation, &cfg) {
                self.feed_errors.push(e);
            }
        }
        self.fresh = cfg.advisories_since(&self.running);
        self.to_log.extend_from_slice(&self.fresh);
        self.running = cfg;
        self.generation
    }

    /// A whole new configuration (SIGHUP), already built; returns its generation. Refused
    /// whole, nothing changed, when it changes a key fixed at start
    /// ([`Config::reload_check`]).
    pub fn reload(
        &mut self,
        cfg: Config,
        params: Params,
        ctl: &Control,
    ) -> Result<u64, NeedsRestart> {
        cfg.reload_check(&self.running)?;
        Ok(self.hand_over(cfg, params, ctl))
    }

    /// Decide on one command. `Ok(None)`: done now; `Ok(Some(g))`: answered once generation
    /// `g` is applied.
    pub fn submit(&mut self, cmd: &Command, ctl: &Control) -> Result<Option<u64>, Rejected> {
        if let Command::Ident { link, .. } = *cmd {
            refuse_experiment(
                link,
                &ctl.snapshot
                    .lock()
                    .map_or_else(|e| e.into_inner().state, |s| s.state),
            )?;
        }
        let params = cmd.decide(&self.running)?;
        match (*cmd, params) {
            (Command::EStop, _) => {
                ctl.estop.store(true, Ordering::Relaxed);
                Ok(None)
            }
            (Command::Reset { mask }, _) => {
                ctl.reset.fetch_or(mask, Ordering::Relaxed);
                Ok(None)
            }
            (_, Some(p)) => {
                let cfg = p.config.clone();
                Ok(Some(self.hand_over(cfg, p, ctl)))
            }
            (_, None) => Ok(None),
        }
    }

    /// Free what the loop replaced, answer what it has applied, then take every queued
    /// request. Never blocks on the loop; returns what was decided, for the log.
    pub fn poll(&mut self, ctl: &Control) -> Result<Vec<Decision>, IpcError> {
        if let Ok(mut old) = ctl.retired.try_lock() {
            old.take(); // the parameters the loop replaced, freed here
        }
        if let Some(feed) = &self.feed {
            match feed.update() {
                // one line per streak of failures, not one per poll
                Err(e) if !self.feed_failing => {
                    self.feed_errors.push(e.into());
                    self.feed_failing = true;
                }
                Err(_) => {}
                Ok(()) => self.feed_failing = false,
            }
        }
        if let Some(audit) = &self.audit {
            // a failure here shows as the next publish's
            let _ = audit.update();
        }
        let mut out = Vec::new();
        if let Ok(s) = ctl.snapshot.try_lock() {
            let state = s.state;
            drop(s);
            self.experiments_ended(&state);
        }
        self.settle(ctl, &mut out);
        while let Some(server) = &self.server {
            let Some(inc) = server.receive()? else { break };
            if let Some(d) = self.answer(inc, ctl) {
                out.push(d);
            }
        }
        self.settle(ctl, &mut out);
        Ok(out)
    }

    /// Decide on one request: answered now (the decision returned), or kept until the loop
    /// has applied it (`None`).
    fn answer(&mut self, inc: Incoming, ctl: &Control) -> Option<Decision> {
        let now = ctl.cycles.load(Ordering::Relaxed);
        let applied = ctl.applied_gen.load(Ordering::Acquire);
        let cmd = inc.request().decode();
        // the e-stop is taken whatever it holds; anything else only once, and in time
        let fresh = |c: Command, replay: &mut ReplayGuard| match c {
            Command::EStop => Ok(c),
            _ => replay.check(inc.request(), stamp_ms()).map(|()| c),
        };
        let from = inc.sender().clone();
        match cmd
            .clone()
            .and_then(|c| fresh(c, &mut self.replay))
            .and_then(|c| self.submit(&c, ctl).map(|g| (c, g)))
        {
            Ok((c, None)) => {
                let note = match c {
                    Command::EStop => "e-stop latched: every valve neutral",
                    _ => "reset requested: links come back if their inputs are healthy",
                };
                let _ = inc.reply(&CommandReply::accepted(applied, now, note));
                Some(self.audited(
                    Decision::Applied {
                        from,
                        command: c,
                        generation: applied,
                        cycle: now,
                    },
                    note,
                    now,
                ))
            }
            Ok((c, Some(g))) => {
                let note = self
                    .fresh
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("; ");
                self.pending.push((inc, c, g, note));
                None
            }
            Err(reason) => {
                let text = format!("{reason}; nothing changed");
                let _ = inc.reply(&CommandReply::rejected(applied, now, &text));
                let d = Decision::Rejected {
                    from,
                    command: cmd.ok(),
                    reason,
                };
                Some(self.audited(d, &text, now))
            }
        }
    }

    fn settle(&mut self, ctl: &Control, out: &mut Vec<Decision>) {
        let applied = ctl.applied_gen.load(Ordering::Acquire);
        let cycle = ctl.applied_cycle.load(Ordering::Relaxed);
        let (done, wait): (Vec<_>, Vec<_>) = self
            .pending
            .drain(..)
            .partition(|(_, _, g, _)| *g <= applied);
        self.pending = wait;
        for (inc, command, g, advice) in done {
            let mut note = if g == applied {
                "applied".to_string()
            } else {
                "applied, together with a later change".to_string()
            };
            if !advice.is_empty() {
                note = format!("{note}; NOTE {advice}");
            }
            let from = inc.sender().clone();
            let _ = inc.reply(&CommandReply::accepted(applied, cycle, &note));
            let d = Decision::Applied {
                from,
                command,
                generation: g,
                cycle,
            };
            out.push(self.audited(d, &note, cycle));
        }
    }

    /// Publish `d` on the audit feed (a failure goes to the log with the feed's), and pass
    /// it on.
    fn audited(&mut self, d: Decision, note: &str, cycle: u64) -> Decision {
        let Some(audit) = &self.audit else { return d };
        let (from, command, accepted, generation) = match &d {
            Decision::Applied {
                from,
                command,
                generation,
                ..
            } => (from, Some(command.to_string()), true, *generation),
            Decision::Rejected { from, command, .. } => {
                (from, command.map(|c| c.to_string()), false, self.generation)
            }
        };
        let r = AuditRecord {
            unix_ms: unix_ms(),
            cycle,
            generation,
            from: from.clone(),
            command,
            accepted,
            reason: note.to_string(),
        };
        if let Err(e) = audit.publish(&r) {
            self.feed_errors.push(e.into());
        }
        d
    }

    /// An experiment the loop reports over (done or aborted) is over in the running
    /// configuration too: the link's mode there becomes its `then`, as in the loop, so that the
    /// next command does not ask for the experiment again.
    pub fn experiments_ended(&mut self, state: &CycleState) {
        for n in 0..N_LINKS {
            let Some(g) = self.experiment[n] else {
                continue;
            };
            let s = &state.links[n].ident;
            let ended = IdentStatus::from_code(s.status).is_some_and(IdentStatus::ended);
            if ended && s.generation == g {
                let l = &mut self.running.link[n];
                if let Some(i) = l.ident {
                    l.mode = i.then;
                }
                self.experiment[n] = None;
            }
        }
    }

    /// The loop has ended: answer what it never applied.
    pub fn close(&mut self, ctl: &Control) {
        let mut out = Vec::new();
        self.settle(ctl, &mut out);
        for (inc, _, _, _) in self.pending.drain(..) {
            let _ = inc.reply(&CommandReply::rejected(
                ctl.applied_gen.load(Ordering::Acquire),
                ctl.cycles.load(Ordering::Relaxed),
                "finforced stopped before applying it",
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::ident::IdentConfig;

    fn bench() -> Config {
        let mut c =
            Config::from_toml(include_str!("../../systemd/finforced.toml"), "t.toml").unwrap();
        for n in [0, 1, 3] {
            c.link[n].mode = LinkMode::Off;
        }
        c
    }

    fn ended(generation: u64, status: IdentStatus) -> CycleState {
        let mut s = CycleState::default();
        s.links[2].ident.generation = generation;
        s.links[2].ident.status = status as u8;
        s
    }

    #[test]
    fn an_experiments_end_puts_the_link_back_in_its_mode_in_the_running_configuration() {
        let ctl = Control::default();
        let mut desk = Desk::new(bench(), None);
        let exp = Command::Ident {
            link: 2,
            exp: IdentConfig::default(),
        };
        assert_eq!(desk.submit(&exp, &ctl), Ok(Some(1)));
        assert_eq!(desk.running().link[2].mode, LinkMode::Ident);
        // a state from before it (generation 0), or of it still running, changes nothing
        desk.experiments_ended(&ended(0, IdentStatus::Done));
        desk.experiments_ended(&ended(1, IdentStatus::Running));
        assert_eq!(desk.running().link[2].mode, LinkMode::Ident);
        desk.experiments_ended(&ended(1, IdentStatus::AbortedPosition));
        assert_eq!(desk.running().link[2].mode, LinkMode::Spring);
        // the next experiment is a new one again
        assert_eq!(desk.submit(&exp, &ctl), Ok(Some(2)));
        assert_eq!(desk.running().link[2].ident.unwrap().then, LinkMode::Spring);
    }

    #[test]
    fn an_experiment_is_refused_on_a_faulted_link_and_under_the_e_stop() {
        let ctl = Control::default();
        let mut desk = Desk::new(bench(), None);
        let exp = Command::Ident {
            link: 2,
            exp: IdentConfig::default(),
        };
        ctl.snapshot.lock().unwrap().state.links[2].fault = 3;
        let e = desk.submit(&exp, &ctl).unwrap_err();
        assert!(
            e.to_string().contains("link 3 is in fault (bad-crc)"),
            "{e}"
        );
        ctl.snapshot.lock().unwrap().state.links[2].fault = 0;
        ctl.snapshot.lock().unwrap().state.estop = 1;
        let e = desk.submit(&exp, &ctl).unwrap_err();
        assert!(e.to_string().contains("e-stop is latched"), "{e}");
        assert_eq!(
            desk.running().link[2].mode,
            LinkMode::Spring,
            "nothing changed"
        );
    }
}
