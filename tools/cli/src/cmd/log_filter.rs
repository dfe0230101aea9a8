//! Which events of a log a `cdsp log` command looks at: channel patterns, time windows, lab
//! trials, and the channels LCM reserves for itself.
//!
//! - Channels: `--channel REGEX` (repeatable) keeps the channels whose *whole* name matches one
//!   of the patterns (anchored, as LCM anchors subscriptions), so a plain name such as
//!   `POSE_COMMAND` is an exact match and `HEARTBEAT_.*` a family.
//! - Time: `--from`/`--to` in seconds, `from ≤ t < to` (consecutive windows do not overlap). By
//!   default `t` is the event's log timestamp minus the first event's. With `--sim-time`, `t` is
//!   simulated time: the `utime` of the last `SIM_CLOCK` tick (tick ≥ 0) at or before the event in
//!   the log, in seconds. Events before the first tick have no simulated time and count as before
//!   any `--from`. A log without ticks is refused with `--sim-time`.
//! - Trials: `--trial N [--task NAME]` is trial N of a task (0-based, as `trials.json` numbers
//!   them), found from the log alone: every new `plan_id` on `PLAN_REQUEST` starts a trial (a
//!   goal moved mid-trial keeps its id), numbered per task in order. Its window runs from that
//!   request to the last `PLAN_STATUS` CONVERGED or FAILED of the plan before the next plan
//!   starts; without one (a trial that timed out), to just before the next plan's request, or to
//!   the end of the log.
//! - Reserved channels ([`is_lcm_reserved`]): the traffic LCM's transports make themselves.
//!
//! ```no_run
//! # fn f() -> anyhow::Result<()> {
//! use crate::cmd::log_filter::ChannelFilter;
//! let f = ChannelFilter::new(&["HEARTBEAT_.*".to_string()])?;
//! assert!(f.matches("HEARTBEAT_DRIVER") && !f.matches("X_HEARTBEAT_DRIVER"));
//! # Ok(()) }
//! ```

use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::registry as ch;
use nodes::lcm::eventlog::LogEvent;
use nodes::runtime::lockstep::SIM_CLOCK_CHANNEL;
use std::collections::BTreeMap;
use std::path::Path;

use super::log_read::{Damage, LogReader};

/// Whether `channel` belongs to LCM itself rather than to the application: the udpm transport
/// publishes its start-up self-test on `LCM_SELF_TEST` (lcm_udpm.c, `SELF_TEST_CHANNEL`), a
/// message every process sends at a time of its own, and the mpudpm transport reserves every name
/// starting with `#!` (lcm_mpudpm.c, `RESERVED_CHANNEL_PREFIX`). The rule takes LCM's whole `LCM_`
/// namespace, so housekeeping that follows LCM's naming (the lab's logger probe) stays out too.
pub fn is_lcm_reserved(channel: &str) -> bool {
    channel.starts_with("LCM_") || channel.starts_with("#!")
}

/// `--channel` patterns: a channel passes if its whole name matches one (or if there are none).
#[derive(Debug, Clone, Default)]
pub struct ChannelFilter {
    patterns: Vec<regex::Regex>,
}

impl ChannelFilter {
    /// Compiles the patterns (each anchored at both ends); a bad one is an error naming it.
    pub fn new(patterns: &[String]) -> anyhow::Result<Self> {
        let patterns = patterns
            .iter()
            .map(|p| {
                regex::Regex::new(&format!("^(?:{p})$"))
                    .map_err(|e| anyhow::anyhow!("--channel {p:?} is not a regular expression: {e}"))
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { patterns })
    }

    /// Whether the channel is selected.
    pub fn matches(&self, channel: &str) -> bool {
        self.patterns.is_empty() || self.patterns.iter().any(|p| p.is_match(channel))
    }
}

/// Which clock `--from`/`--to` are read on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Log timestamps, from the first event.
    Log,
    /// Simulated time from the `SIM_CLOCK` ticks.
    Sim,
}

/// Assigns each event, in log order, its time on a [`Clock`] (seconds).
#[derive(Debug, Clone)]
pub struct EventClock {
    clock: Clock,
    first: Option<i64>,
    sim: Option<i64>,
}

impl EventClock {
    pub fn new(clock: Clock) -> Self {
        Self { clock, first: None, sim: None }
    }

    /// The time of `ev`, the next event of the log; `None` before the first tick (sim clock).
    pub fn time_of(&mut self, ev: &LogEvent) -> Option<f64> {
        match self.clock {
            Clock::Log => {
                let first = *self.first.get_or_insert(ev.timestamp);
                Some((ev.timestamp - first) as f64 * 1e-6)
            }
            Clock::Sim => {
                if let Some(t) = sim_tick(ev) {
                    self.sim = Some(t);
                }
                self.sim.map(|t| t as f64 * 1e-6)
            }
        }
    }
}

/// The simulated time (µs) of a `SIM_CLOCK` tick ≥ 0 (warm-up and end ticks carry none).
pub fn sim_tick(ev: &LogEvent) -> Option<i64> {
    if ev.channel != SIM_CLOCK_CHANNEL {
        return None;
    }
    cdsp::SimClock::decode(&ev.data).ok().filter(|c| c.tick >= 0).map(|c| c.utime)
}

/// A lab trial found in a log.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// The task of its plan.
    pub task: String,
    /// Its number among the task's trials (0-based).
    pub number: usize,
    /// The plan id the demonstrator gave it.
    pub plan_id: i64,
    /// Index (among all events of the log) of its first `PLAN_REQUEST`.
    pub first: u64,
    /// Index of its last event: the final status, or before the next plan; `None`: end of log.
    pub last: Option<u64>,
    /// "converged", "failed", or "no final status".
    pub outcome: &'static str,
}

/// Finds the trials of a lab session, fed every event in log order.
#[derive(Debug, Default)]
pub struct TrialScanner {
    trials: Vec<Trial>,
    by_plan: BTreeMap<i64, usize>,
    /// The event index where the next plan started, per trial (ends its window).
    superseded: Vec<Option<u64>>,
    per_task: BTreeMap<String, usize>,
}

impl TrialScanner {
    /// Looks at the event with this index (undecodable plan messages are ignored).
    pub fn feed(&mut self, index: u64, channel: &str, data: &[u8]) {
        if channel == ch::PLAN_REQUEST.name() {
            let Ok(r) = cdsp::PlanRequest::decode(data) else { return };
            if self.by_plan.contains_key(&r.plan_id) {
                return;
            }
            if let Some(prev) = self.superseded.last_mut() {
                prev.get_or_insert(index);
            }
            let n = self.per_task.entry(r.task.clone()).or_default();
            self.by_plan.insert(r.plan_id, self.trials.len());
            self.trials.push(Trial {
                task: r.task,
                number: *n,
                plan_id: r.plan_id,
                first: index,
                last: None,
                outcome: "no final status",
            });
            self.superseded.push(None);
            *n += 1;
        } else if channel == ch::PLAN_STATUS.name() {
            let Ok(s) = cdsp::PlanStatus::decode(data) else { return };
            let Some(&i) = self.by_plan.get(&s.plan_id) else { return };
            if self.superseded[i].is_some() {
                return;
            }
            let outcome = match s.state {
                cdsp::PlanStatus::CONVERGED => "converged",
                cdsp::PlanStatus::FAILED => "failed",
                _ => return,
            };
            self.trials[i].last = Some(index);
            self.trials[i].outcome = outcome;
        }
    }

    /// Every trial, in the order they started.
    pub fn finish(mut self) -> Vec<Trial> {
        for (t, sup) in self.trials.iter_mut().zip(&self.superseded) {
            if t.outcome == "no final status" {
                t.last = sup.map(|i| i - 1);
            }
        }
        self.trials
    }
}

/// Picks trial `number` of `task` (or of the only task) from `trials`; the error says what the log
/// holds instead.
pub fn pick_trial(trials: &[Trial], number: usize, task: Option<&str>) -> Result<Trial, String> {
    let mut tasks: Vec<&str> = trials.iter().map(|t| t.task.as_str()).collect();
    tasks.sort_unstable();
    tasks.dedup();
    let task = match (task, tasks.as_slice()) {
        (Some(t), _) => t,
        (None, []) => return Err("it has no trials (no PLAN_REQUEST)".into()),
        (None, [only]) => *only,
        (None, many) => {
            return Err(format!("it has trials of tasks {}: say which with --task", many.join(", ")))
        }
    };
    let of_task: Vec<&Trial> = trials.iter().filter(|t| t.task == task).collect();
    match of_task.iter().find(|t| t.number == number) {
        Some(t) => Ok((*t).clone()),
        None if of_task.is_empty() => {
            Err(format!("it has no trials of task {task:?} (tasks: {})", tasks.join(", ")))
        }
        None => Err(format!(
            "task {task:?} has trials 0 to {} in it (plan ids {} to {})",
            of_task.len() - 1,
            of_task[0].plan_id,
            of_task[of_task.len() - 1].plan_id
        )),
    }
}

/// What to keep of a log: channels, a time window on a clock, a range of event indices.
#[derive(Debug, Clone)]
pub struct Selection {
    pub channels: ChannelFilter,
    pub clock: Clock,
    pub from: Option<f64>,
    pub to: Option<f64>,
    /// Inclusive event-index range (a trial's window); `None` end: to the end of the log.
    pub range: Option<(u64, Option<u64>)>,
}

impl Selection {
    /// Everything.
    #[cfg(test)]
    pub fn all() -> Self {
        Self { channels: ChannelFilter::default(), clock: Clock::Log, from: None, to: None, range: None }
    }

    /// Whether an event index is past the range (nothing later can be selected).
    pub fn past_range(&self, index: u64) -> bool {
        matches!(self.range, Some((_, Some(last))) if index > last)
    }

    /// Whether an event index is before the start of the window, i.e. before the range or before
    /// `--from` (used for what a slice carries over).
    pub fn before_window(&self, index: u64, time: Option<f64>) -> bool {
        let before_range = matches!(self.range, Some((first, _)) if index < first);
        let before_from = match (self.from, time) {
            (Some(from), Some(t)) => t < from,
            (Some(_), None) => true,
            (None, _) => false,
        };
        before_range || before_from
    }

    /// Whether to keep the event with this index, channel and time (from an [`EventClock`]).
    pub fn keep(&self, index: u64, channel: &str, time: Option<f64>) -> bool {
        if let Some((first, last)) = self.range {
            if index < first || last.is_some_and(|l| index > l) {
                return false;
            }
        }
        if self.from.is_some() || self.to.is_some() {
            let Some(t) = time else { return self.from.is_none() };
            if self.from.is_some_and(|f| t < f) || self.to.is_some_and(|to| t >= to) {
                return false;
            }
        }
        self.channels.matches(channel)
    }
}

/// The selection flags of `cdsp log cat` and `cdsp log slice`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SelectArgs {
    /// Only channels whose whole name matches this regular expression (repeatable: any of them);
    /// a plain name is an exact match, `HEARTBEAT_.*` a family.
    #[arg(long, value_name = "REGEX")]
    pub channel: Vec<String>,
    /// Only events at or after this time (s): from the log's first event, or simulated time with
    /// --sim-time.
    #[arg(long, value_name = "SECONDS")]
    pub from: Option<f64>,
    /// Only events before this time (s), on the same clock as --from.
    #[arg(long, value_name = "SECONDS")]
    pub to: Option<f64>,
    /// Read --from/--to as simulated time: the utime of the last SIM_CLOCK tick before each event.
    #[arg(long)]
    pub sim_time: bool,
    /// Only lab trial N (0-based per task, as trials.json numbers them): from its PLAN_REQUEST to
    /// its final PLAN_STATUS (CONVERGED or FAILED).
    #[arg(long, value_name = "N")]
    pub trial: Option<usize>,
    /// The task of --trial (needed when the log has trials of several tasks).
    #[arg(long, value_name = "NAME", requires = "trial")]
    pub task: Option<String>,
}

impl SelectArgs {
    /// The clock of --from/--to.
    pub fn clock(&self) -> Clock {
        if self.sim_time {
            Clock::Sim
        } else {
            Clock::Log
        }
    }

    /// Whether a pre-pass over the log is needed (trial windows, the check for SIM_CLOCK).
    pub fn needs_scan(&self) -> bool {
        self.trial.is_some() || self.sim_time
    }

    /// Checks the flags that do not need the log.
    pub fn check(&self) -> anyhow::Result<()> {
        for (name, v) in [("--from", self.from), ("--to", self.to)] {
            if v.is_some_and(|v| !v.is_finite()) {
                anyhow::bail!("{name} must be a finite number of seconds");
            }
        }
        if let (Some(f), Some(t)) = (self.from, self.to) {
            if f >= t {
                anyhow::bail!("--from {f} is not before --to {t}: the window is empty");
            }
        }
        Ok(())
    }
}

/// Builds the selection of `args` for the log at `path`: with `--trial` or `--sim-time` it reads
/// the log once first (to find the trial's window, to check that there are ticks).
pub fn prepare(path: &Path, args: &SelectArgs, lenient: bool) -> anyhow::Result<Selection> {
    args.check()?;
    let mut sel = Selection {
        channels: ChannelFilter::new(&args.channel)?,
        clock: args.clock(),
        from: args.from,
        to: args.to,
        range: None,
    };
    if !args.needs_scan() {
        return Ok(sel);
    }
    let mut r = LogReader::open(path, lenient)?;
    let mut trials = TrialScanner::default();
    let mut ticks = false;
    let mut index = 0u64;
    while let Some((_, ev)) = r.next_event()? {
        ticks |= sim_tick(&ev).is_some();
        if args.trial.is_none() && ticks {
            break;
        }
        trials.feed(index, &ev.channel, &ev.data);
        index += 1;
    }
    if args.sim_time && !ticks {
        anyhow::bail!(
            "{}: no {SIM_CLOCK_CHANNEL} ticks, so no simulated time: --sim-time needs a lockstep session's log",
            path.display()
        );
    }
    if let Some(n) = args.trial {
        let t = pick_trial(&trials.finish(), n, args.task.as_deref())
            .map_err(|why| anyhow::anyhow!("{}: no trial {n}: {why}", path.display()))?;
        sel.range = Some((t.first, t.last));
    }
    Ok(sel)
}

/// Reads the log at `path` through `sel`: `f(index, time, event, kept)` for every event up to the
/// end of the selection's range, until `f` returns `false`. Returns what a lenient read skipped.
pub fn scan(
    path: &Path,
    sel: &Selection,
    lenient: bool,
    mut f: impl FnMut(u64, Option<f64>, LogEvent, bool) -> anyhow::Result<bool>,
) -> anyhow::Result<Vec<Damage>> {
    let mut r = LogReader::open(path, lenient)?;
    let mut clock = EventClock::new(sel.clock);
    let mut index = 0u64;
    while let Some((_, ev)) = r.next_event()? {
        if sel.past_range(index) {
            break;
        }
        let t = clock.time_of(&ev);
        let keep = sel.keep(index, &ev.channel, t);
        if !f(index, t, ev, keep)? {
            break;
        }
        index += 1;
    }
    Ok(r.damage().to_vec())
}

/// Prints what a lenient read skipped, naming the file.
pub fn warn_damage(path: &Path, damage: &[Damage]) {
    for d in damage {
        eprintln!("warning: {}: {d}", path.display());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(ts: i64, channel: &str, data: Vec<u8>) -> LogEvent {
        LogEvent { eventnum: 0, timestamp: ts, channel: channel.into(), data }
    }

    fn request(id: i64, task: &str) -> Vec<u8> {
        cdsp::PlanRequest { plan_id: id, task: task.into(), ..Default::default() }.encode().unwrap()
    }

    fn status(id: i64, state: i32) -> Vec<u8> {
        cdsp::PlanStatus { plan_id: id, state, ..Default::default() }.encode().unwrap()
    }

    #[test]
    fn reserved_channels_are_lcm_s_own() {
        assert!(is_lcm_reserved("LCM_SELF_TEST"));
        assert!(is_lcm_reserved("#!mpudpm_CH2PRT_UPD"));
        assert!(!is_lcm_reserved("SIM_CLOCK") && !is_lcm_reserved("POSE_COMMAND"));
        assert!(!is_lcm_reserved("XLCM_SELF_TEST"));
    }

    #[test]
    fn channel_patterns_are_anchored_and_plain_names_are_exact() {
        let f = ChannelFilter::new(&["POSE_COMMAND".into(), "HEARTBEAT_.*".into()]).unwrap();
        assert!(f.matches("POSE_COMMAND") && f.matches("HEARTBEAT_DRIVER"));
        assert!(!f.matches("POSE_COMMAND_2") && !f.matches("XPOSE_COMMAND") && !f.matches("JOINT_STATE"));
        assert!(ChannelFilter::new(&[]).unwrap().matches("ANY"));
        let e = ChannelFilter::new(&["(".into()]).unwrap_err().to_string();
        assert!(e.contains("--channel \"(\""), "{e}");
    }

    #[test]
    fn log_clock_counts_from_the_first_event_and_sim_clock_follows_ticks() {
        let mut c = EventClock::new(Clock::Log);
        assert_eq!(c.time_of(&ev(5_000_000, "A", vec![])), Some(0.0));
        assert_eq!(c.time_of(&ev(7_500_000, "A", vec![])), Some(2.5));
        let mut s = EventClock::new(Clock::Sim);
        let tick = |utime, tick| ev(0, SIM_CLOCK_CHANNEL, cdsp::SimClock::new(utime, tick).encode().unwrap());
        assert_eq!(s.time_of(&ev(0, "A", vec![])), None);
        assert_eq!(s.time_of(&tick(0, -1)), None, "warm-up ticks carry no time");
        assert_eq!(s.time_of(&tick(20_000, 2)), Some(0.02));
        assert_eq!(s.time_of(&ev(0, "A", vec![])), Some(0.02));
        assert_eq!(s.time_of(&tick(30_000, -2)), Some(0.02), "nor does the end tick");
    }

    #[test]
    fn trials_run_from_request_to_final_status_per_task() {
        let evs: Vec<(&str, Vec<u8>)> = vec![
            ("X", vec![]),                                                    // 0
            (ch::PLAN_REQUEST.name(), request(2, "a")),                       // 1: a#0
            (ch::PLAN_STATUS.name(), status(2, cdsp::PlanStatus::RUNNING)),   // 2
            (ch::PLAN_REQUEST.name(), request(2, "a")),                       // 3: goal moved, same trial
            (ch::PLAN_STATUS.name(), status(2, cdsp::PlanStatus::CONVERGED)), // 4
            ("X", vec![]),                                                    // 5
            (ch::PLAN_REQUEST.name(), request(3, "a")),                       // 6: a#1, times out
            ("X", vec![]),                                                    // 7
            (ch::PLAN_REQUEST.name(), request(4, "b")),                       // 8: b#0
            (ch::PLAN_STATUS.name(), status(3, cdsp::PlanStatus::FAILED)),    // 9: too late for plan 3
            (ch::PLAN_STATUS.name(), status(4, cdsp::PlanStatus::FAILED)),    // 10
            (ch::PLAN_REQUEST.name(), request(5, "b")),                       // 11: b#1, to the end
            ("X", vec![]),                                                    // 12
        ];
        let mut s = TrialScanner::default();
        for (i, (c, d)) in evs.iter().enumerate() {
            s.feed(i as u64, c, d);
        }
        let t = s.finish();
        type Row<'a> = (&'a str, usize, i64, u64, Option<u64>, &'a str);
        let w: Vec<Row<'_>> =
            t.iter().map(|t| (t.task.as_str(), t.number, t.plan_id, t.first, t.last, t.outcome)).collect();
        assert_eq!(
            w,
            vec![
                ("a", 0, 2, 1, Some(4), "converged"),
                ("a", 1, 3, 6, Some(7), "no final status"),
                ("b", 0, 4, 8, Some(10), "failed"),
                ("b", 1, 5, 11, None, "no final status"),
            ]
        );
        assert_eq!(pick_trial(&t, 1, Some("b")).unwrap().plan_id, 5);
        let e = pick_trial(&t, 0, None).unwrap_err();
        assert!(e.contains("tasks a, b") && e.contains("--task"), "{e}");
        let e = pick_trial(&t, 2, Some("a")).unwrap_err();
        assert!(e.contains("trials 0 to 1") && e.contains("plan ids 2 to 3"), "{e}");
        assert!(pick_trial(&t, 0, Some("c")).unwrap_err().contains("no trials of task \"c\""));
        assert!(pick_trial(&[], 0, None).unwrap_err().contains("no trials"));
    }

    #[test]
    fn selection_combines_range_window_and_channels() {
        let sel = Selection {
            channels: ChannelFilter::new(&["A|B".into()]).unwrap(),
            clock: Clock::Log,
            from: Some(1.0),
            to: Some(2.0),
            range: Some((3, Some(9))),
        };
        assert!(sel.keep(5, "A", Some(1.0)));
        assert!(!sel.keep(5, "A", Some(2.0)), "--to is exclusive");
        assert!(!sel.keep(5, "A", Some(0.99)));
        assert!(!sel.keep(5, "C", Some(1.5)));
        assert!(!sel.keep(2, "A", Some(1.5)) && !sel.keep(10, "A", Some(1.5)));
        assert!(!sel.keep(5, "A", None), "no simulated time yet: before --from");
        assert!(sel.past_range(10) && !sel.past_range(9));
        assert!(sel.before_window(2, Some(1.5)) && sel.before_window(5, Some(0.5)));
        assert!(!sel.before_window(5, Some(1.5)));
        let open = Selection { from: None, to: Some(2.0), ..Selection::all() };
        assert!(open.keep(0, "Z", None), "before the first tick counts as before --to");
    }

    #[test]
    fn flags_that_cannot_select_anything_are_refused() {
        let a = SelectArgs { from: Some(2.0), to: Some(1.0), ..Default::default() };
        assert!(a.check().unwrap_err().to_string().contains("empty"));
        let a = SelectArgs { from: Some(f64::NAN), ..Default::default() };
        assert!(a.check().is_err());
        assert!(SelectArgs { from: Some(1.0), ..Default::default() }.check().is_ok());
    }
}
