//! `cdsp replay LOG --node NAME`: re-runs one lab node's logic on what it received in a session
//! log and compares everything it publishes with what the log recorded it publishing.
//!
//! The node is rebuilt from the log alone: its `CONFIG_<NODE>` message (seed, heartbeat period,
//! settings; [`nodes::lab::replay::NodeSetup`]). A lockstep log (one with `SIM_CLOCK` ticks) is
//! replayed on its ticks exactly as the lockstep follower runs live; a live log on its
//! timestamps. A log cut out of a session (`cdsp log slice`) replays from its first tick; the
//! node then starts without the state it had built before the window, and its heartbeats and
//! configuration (host messages whose timing and counters depend on the start) are not compared.
//! Files the node would write are compared with the files of the recorded run when those are
//! found (at the recorded path, else under the log's directory), never written.
//!
//! Exit status: 0 identical, 1 diverged, 2 an error (unreadable log, unknown node, a log without
//! that node's configuration or inputs).
//!
//! ```text
//! $ cdsp replay lab/session.lcmlog --node pose_generator
//! $ cdsp replay trial49.lcmlog --node pose_generator --model other/models/wire-insertion.json --json
//! $ cdsp replay lab/session.lcmlog --node baxter_driver --set state_period_us=20000 --until 30
//! ```

use super::log_filter::ChannelFilter;
use super::log_read::LogReader;
use super::logdiff::{Differ, Difference, Side};
use anyhow::{bail, Context as _};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::registry::{self as reg, LabNode};
use nodes::lab::replay::{NodeSetup, NodeVisitor};
use nodes::lcm::eventlog::LogEvent;
use nodes::runtime::lockstep::SIM_CLOCK_CHANNEL;
use nodes::runtime::replay::{replay_traced, FedInput, ReplayMode, TraceOptions, TracedRun};
use nodes::runtime::{Node, NodeHost};
use serde_json::{json, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How many inputs before the first divergence are shown.
const LAST_INPUTS: usize = 5;

/// `cdsp replay` flags.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The session log (`lcm-logger`'s `session.lcmlog`, or a slice of it).
    pub log: PathBuf,
    /// The node to re-run: baxter_driver, demo_logger, trainer, pose_generator, demonstrator.
    #[arg(long)]
    pub node: String,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Write the replayed outputs to this LCM log (timestamps: the node's clock).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Stop at this simulated time (s, the `SIM_CLOCK` utime; for a live log, seconds since the
    /// log's first event); recorded outputs after it are not compared.
    #[arg(long, value_name = "T")]
    pub until: Option<f64>,
    /// What-if (pose_generator): drive with this model file instead of the `POSE_MODEL`s of its
    /// task in the log; `TASK=FILE` also checks that the file is that task's.
    #[arg(long, value_name = "[TASK=]FILE")]
    pub model: Vec<String>,
    /// What-if: change one of the node's settings (`timeout_s=20`, `tol=[0.002,0.03]`,
    /// `seed=7`); repeatable. The settings the log holds are listed by `cdsp log cat LOG
    /// --channel 'CONFIG_.*'`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Compare only the outputs on channels whose whole name matches (repeatable).
    #[arg(long, value_name = "REGEX")]
    pub channel: Vec<String>,
    /// Field comparison (as for `cdsp log diff`); for a live log, `--ignore-field utime` (the
    /// logger's receive times are not the node's).
    #[command(flatten)]
    pub fields: super::log_diff::FieldFlags,
    /// Replay what can be read of a damaged log (the skipped byte ranges go to stderr).
    #[arg(long)]
    pub lenient: bool,
}

/// What the replay found, as printed.
#[derive(Debug)]
pub struct Outcome {
    pub json: Value,
    pub identical: bool,
}

/// Runs the command: `Ok(true)` identical, `Ok(false)` diverged.
pub fn run(a: ReplayArgs) -> anyhow::Result<bool> {
    let outcome = replay(&a)?;
    let text = if a.json { format!("{}\n", outcome.json) } else { summary_text(&outcome.json) };
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes()).and_then(|_| out.flush()).context("writing the report")?;
    Ok(outcome.identical)
}

fn node_names() -> String {
    LabNode::ALL
        .iter()
        .filter(|n| **n != LabNode::SessionRecorder)
        .map(|n| n.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A what-if model: the task it is for and its file's text.
struct ModelSwap {
    task: String,
    path: PathBuf,
    json: String,
}

fn model_swaps(specs: &[String]) -> anyhow::Result<Vec<ModelSwap>> {
    specs
        .iter()
        .map(|s| {
            let (asked, file) = match s.split_once('=') {
                Some((t, f)) => (Some(t), f),
                None => (None, s.as_str()),
            };
            let path = PathBuf::from(file);
            let json = std::fs::read_to_string(&path)
                .with_context(|| format!("--model {}: cannot read the model file", path.display()))?;
            let name = path.display().to_string();
            let task = match asked {
                Some(t) => learner::pose::PoseModel::from_json(&name, &json, t).map(|_| t.to_owned()),
                None => learner::pose::PoseModel::open(&name, &json).map(|(_, t)| t),
            }
            .with_context(|| format!("--model {s}: not a usable pose model"))?;
            Ok(ModelSwap { task, path, json })
        })
        .collect()
}

/// Replaces the model of a `POSE_MODEL` event when a swap applies to its task.
fn swap_model(ev: &mut LogEvent, swaps: &[ModelSwap], used: &mut BTreeSet<usize>) {
    if ev.channel != reg::POSE_MODEL.name() || swaps.is_empty() {
        return;
    }
    let Ok(mut m) = cdsp::PoseModel::decode(&ev.data) else { return };
    let Some(i) = swaps.iter().position(|s| s.task == m.task) else { return };
    m.model_json = swaps[i].json.clone();
    if let Ok(data) = m.encode() {
        ev.data = data;
        used.insert(i);
    }
}

fn sim_tick(ev: &LogEvent) -> Option<cdsp::SimClock> {
    (ev.channel == SIM_CLOCK_CHANNEL).then(|| cdsp::SimClock::decode(&ev.data).ok()).flatten()
}

/// Runs the node over the events; generic over the node type through [`NodeVisitor`].
struct Run {
    events: Vec<(u64, LogEvent)>,
    mode: ReplayMode,
    opts: TraceOptions,
}

impl NodeVisitor for Run {
    type Output = (TracedRun, Vec<String>);
    fn visit<N: Node>(self, host: NodeHost<N>) -> Self::Output {
        let subs = host.node().subscriptions();
        let events = self.events.into_iter().map(Ok::<_, std::convert::Infallible>);
        let run = match replay_traced(host, events, self.mode, self.opts) {
            Ok(r) => r,
            Err(e) => match e {},
        };
        (run, subs)
    }
}

fn replay(a: &ReplayArgs) -> anyhow::Result<Outcome> {
    let node = LabNode::from_name(&a.node).filter(|n| *n != LabNode::SessionRecorder).ok_or_else(|| {
        anyhow::anyhow!("--node {:?}: not a replayable lab node; they are: {}", a.node, node_names())
    })?;
    let swaps = model_swaps(&a.model)?;
    if !swaps.is_empty() && node != LabNode::PoseGenerator {
        bail!("--model: only the pose_generator drives with models (this is {})", node.name());
    }
    let filter = ChannelFilter::new(&a.channel)?;
    let diff_opts = a.fields.options()?;
    if let Some(u) = a.until {
        anyhow::ensure!(u.is_finite(), "--until {u}: not a finite time");
    }
    let path = &a.log;
    let mut reader = LogReader::open(path, a.lenient)?;
    let events = reader.read_all()?;
    super::log_filter::warn_damage(path, reader.damage());
    // A lockstep log as its session stream: each clock once, re-sent messages folded into their
    // channels (what a follower that lost them got by repair), requests dropped.
    let events: Vec<(u64, LogEvent)> =
        nodes::runtime::lockstep::repair::session_stream(events.into_iter().map(|(_, e)| e).collect())
            .events
            .into_iter()
            .enumerate()
            .map(|(i, e)| (i as u64, e))
            .collect();
    if events.is_empty() {
        bail!("{}: the log has no events", path.display());
    }
    // A live log with acknowledged delivery holds the re-sent copies of reliable messages: the
    // node saw (and published) each once.
    let (events, _) =
        nodes::runtime::delivery::first_copies(events.into_iter().map(|(_, e)| e).collect(), |ch| {
            reg::find(ch).is_some_and(|c| c.delivery == reg::Delivery::Reliable)
        });
    let events: Vec<(u64, LogEvent)> = events.into_iter().enumerate().map(|(i, e)| (i as u64, e)).collect();

    // The node's configuration, from the log.
    let config_channel = reg::config_of(node);
    let configs: BTreeSet<String> = events
        .iter()
        .filter(|(_, e)| e.channel.starts_with("CONFIG_"))
        .map(|(_, e)| e.channel.clone())
        .collect();
    let cfg_event = events.iter().find(|(_, e)| e.channel == config_channel).ok_or_else(|| {
        let present: Vec<String> = configs
            .iter()
            .filter_map(|c| {
                LabNode::ALL.iter().find(|n| reg::config_of(**n) == *c).map(|n| n.name().to_owned())
            })
            .collect();
        anyhow::anyhow!(
            "{}: no {config_channel} message: {} did not run in this session, or the log was cut without it \
             (nodes whose configuration is in the log: {})",
            path.display(),
            node.name(),
            if present.is_empty() { "none".to_owned() } else { present.join(", ") }
        )
    })?;
    let cfg = cdsp::NodeConfig::decode(&cfg_event.1.data)
        .map_err(|e| anyhow::anyhow!("{}: {config_channel} does not decode: {e}", path.display()))?;
    let mut setup = NodeSetup::from_config(node, &cfg)?;
    for s in &a.set {
        setup.set(s)?;
    }
    let changed = setup.settings != serde_json::from_str::<Value>(&cfg.settings).unwrap_or(Value::Null)
        || setup.seed != cfg.seed.max(0) as u64;

    // Lockstep or live, and where the session starts.
    let first_tick = events.iter().find_map(|(_, e)| sim_tick(e).filter(|c| c.tick >= 0));
    let mode = if first_tick.is_some() { ReplayMode::Lockstep } else { ReplayMode::Live };
    let mid_session = first_tick.as_ref().is_some_and(|c| c.tick > 0);
    let t0 = events[0].1.timestamp;
    let until = a.until.map(|u| match mode {
        ReplayMode::Lockstep => (u * 1e6).round() as i64,
        ReplayMode::Live => t0 + (u * 1e6).round() as i64,
    });

    // What the log recorded the node publishing.
    let mut published: BTreeSet<String> = reg::publications_of(node).into_iter().collect();
    published.insert(reg::heartbeat_of(node));
    published.insert(config_channel.clone());
    let host_channels = [reg::heartbeat_of(node), config_channel.clone()];
    // Why a channel is left out of the comparison, if it is.
    let excluded = |ch: &str| -> Option<&'static str> {
        if !filter.matches(ch) {
            Some("not selected by --channel")
        } else if changed && ch == config_channel {
            Some("the node's configuration, changed by --set")
        } else if mid_session && host_channels.iter().any(|h| h == ch) {
            Some("a host message of a node replayed from mid-session (its timing and counters depend on the start)")
        } else {
            None
        }
    };
    let compared = |ch: &str| excluded(ch).is_none();

    // A log that starts mid-session: what `cdsp log slice` carried over from before the window
    // (the models, ahead of the first tick) is state the node had, delivered before the first
    // tick rather than in its batch.
    let first_clock_pos =
        events.iter().find(|(_, e)| sim_tick(e).is_some_and(|c| c.tick >= 0)).map(|(p, _)| *p);
    let node_subs: BTreeSet<String> = reg::subscriptions_of(node).into_iter().collect();
    let mut inputs_events = Vec::with_capacity(events.len());
    let mut prelude = Vec::new();
    let mut recorded: Vec<(u64, LogEvent)> = Vec::new();
    let mut used = BTreeSet::new();
    for (pos, mut ev) in events {
        if published.contains(&ev.channel) {
            recorded.push((pos, ev));
            continue;
        }
        swap_model(&mut ev, &swaps, &mut used);
        let carried = mid_session
            && first_clock_pos.is_some_and(|p| pos < p)
            && super::log_slice::carried_over(&ev.channel)
            && node_subs.contains(&ev.channel);
        if carried {
            prelude.push((pos, ev));
        } else {
            inputs_events.push((pos, ev));
        }
    }
    if let Some(i) = (0..swaps.len()).find(|i| !used.contains(i)) {
        bail!(
            "--model {}: the log has no POSE_MODEL of task {:?} for it to replace",
            swaps[i].path.display(),
            swaps[i].task
        );
    }

    let started = Instant::now();
    // A live node's configuration carries its wall clock at start; a configuration from another
    // clock (a lockstep session's simulated time, in a log whose ticks were cut out) would make
    // the replay run its timers across decades: then the node starts at the first event.
    let span = inputs_events.first().zip(inputs_events.last()).map(|(f, l)| (f.1.timestamp, l.1.timestamp));
    let start = (mode == ReplayMode::Live)
        .then_some(cfg.utime)
        .filter(|&t| span.is_some_and(|(f, l)| t >= f - 1_000_000 && t <= l));
    let opts = TraceOptions { until, prelude, start };
    let (run, subs) = setup.build(Run { events: inputs_events, mode, opts })?;
    let seconds = started.elapsed().as_secs_f64();
    if run.inputs.is_empty() {
        bail!(
            "{}: nothing in the log for {} (it subscribes to {}): no input to replay",
            path.display(),
            node.name(),
            subs.join(", ")
        );
    }

    // Compare: the k-th recorded message of a channel with the k-th replayed one.
    let stop_pos = run.stopped_at_until.then(|| run.outputs.last().map_or(0, |o| o.position));
    let mut d = Differ::new(diff_opts);
    let mut not_compared: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    let mut n_recorded = 0u64;
    for (pos, ev) in recorded {
        if let (Some(u), Some(_)) = (until, stop_pos) {
            if message_utime(&ev).unwrap_or(i64::MAX) > u {
                continue;
            }
        }
        if !compared(&ev.channel) {
            not_compared.entry(ev.channel).or_default().0 += 1;
            continue;
        }
        n_recorded += 1;
        d.push(Side::A, pos, ev);
    }
    let mut n_replayed = 0u64;
    let mut replayed_index: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, o) in run.outputs.iter().enumerate() {
        if !compared(&o.out.channel) {
            not_compared.entry(o.out.channel.clone()).or_default().1 += 1;
            continue;
        }
        n_replayed += 1;
        replayed_index.entry(o.out.channel.clone()).or_default().push(i);
        let ev = LogEvent {
            eventnum: i as i64,
            timestamp: o.out.utime,
            channel: o.out.channel.clone(),
            data: o.out.data.clone(),
        };
        d.push(Side::B, o.position, ev);
    }
    let report = d.finish();
    let files = compare_files(&run, path);
    let file_diverged = files.iter().find(|f| f["on_disk"] == "different");

    if let Some(out) = &a.out {
        write_outputs(out, &run)?;
    }

    let first = report.first_divergence.as_ref().map(|(c, diff)| {
        // The inputs fed before the replayed message (or, for a message only recorded, before
        // the recorded one's place in the log).
        let before = replayed_index
            .get(c)
            .and_then(|v| v.get(diff.index as usize))
            .map(|&i| run.outputs[i].inputs_before)
            .unwrap_or_else(|| run.inputs.iter().take_while(|i| i.position < diff.position).count());
        divergence_json(c, diff, &run.inputs[before.saturating_sub(LAST_INPUTS)..before])
    });
    let identical = report.identical && file_diverged.is_none();
    let channels: serde_json::Map<String, Value> = report
        .channels
        .iter()
        .map(|(c, cd)| (c.clone(), json!({"recorded": cd.a, "replayed": cd.b, "differing": cd.differing})))
        .collect();
    let not_compared: serde_json::Map<String, Value> = not_compared
        .into_iter()
        .map(|(c, (r, p))| {
            let why = excluded(&c).unwrap_or("?");
            (c, json!({"recorded": r, "replayed": p, "why": why}))
        })
        .collect();
    let json = json!({
        "node": node.name(),
        "log": path.display().to_string(),
        "mode": match mode { ReplayMode::Lockstep => "lockstep", ReplayMode::Live => "live" },
        "from_tick": first_tick.as_ref().map(|c| c.tick),
        "seed": setup.seed,
        "settings_changed": changed,
        "models_replaced": swaps.iter().map(|s| json!({"task": s.task, "file": s.path.display().to_string()})).collect::<Vec<_>>(),
        "inputs": run.inputs.len(),
        "outputs_recorded": n_recorded,
        "outputs_replayed": n_replayed,
        "identical": identical,
        "first_divergence": first.or_else(|| file_diverged.map(|f| json!({
            "channel": format!("file {}", f["path"].as_str().unwrap_or("?")),
            "index": 0, "utime": f["utime"], "field": "(contents)",
            "recorded": f["recorded_sha256"], "replayed": f["replayed_sha256"], "last_inputs": [],
        }))),
        "channels": channels,
        "not_compared": not_compared,
        "persisted": files,
        "until_utime": until,
        "stopped_at_until": run.stopped_at_until,
        "last_utime": run.last_utime,
        "undecodable_inputs": run.stats.undecodable,
        "replay_seconds": seconds,
    });
    Ok(Outcome { json, identical })
}

/// A message's own `utime` field (simulated time in lockstep), if it has one.
fn message_utime(ev: &LogEvent) -> Option<i64> {
    lcmtypes::decode_any(&ev.data).ok().and_then(|(_, v)| v.get("utime").and_then(Value::as_i64))
}

fn divergence_json(channel: &str, d: &Difference, last: &[FedInput]) -> Value {
    json!({
        "channel": channel,
        "index": d.index,
        "utime": d.utime,
        "field": d.field.clone().unwrap_or_else(|| match d.only_in {
            Some(Side::A) => "(recorded, not replayed)".into(),
            _ => "(replayed, not recorded)".into(),
        }),
        "recorded": d.a,
        "replayed": d.b,
        "fields_differing": d.fields_differing,
        "last_inputs": last.iter().map(|i| json!({"channel": i.channel, "index": i.index, "utime": i.utime})).collect::<Vec<_>>(),
    })
}

fn sha256(b: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(b))
}

/// Each file the node would have written, compared with the recorded run's copy: at the path
/// it names, else under the log's directory by its last one to three path components (a session
/// directory moved elsewhere).
fn compare_files(run: &TracedRun, log: &Path) -> Vec<Value> {
    let base = log.parent().unwrap_or(Path::new("."));
    // The last write of each path is what the recorded run left on disk.
    let mut last: BTreeMap<&Path, usize> = BTreeMap::new();
    for (i, p) in run.persisted.iter().enumerate() {
        last.insert(&p.path, i);
    }
    last.into_values()
        .map(|i| {
            let p = &run.persisted[i];
            let comps: Vec<_> = p.path.components().collect();
            let candidates = std::iter::once(p.path.clone()).chain((1..=3.min(comps.len())).rev().map(|k| {
                let tail: PathBuf = comps[comps.len() - k..].iter().collect();
                base.join(tail)
            }));
            let found = candidates.into_iter().find(|c| c.is_file());
            let (state, at, recorded) = match &found {
                None => ("missing", Value::Null, Value::Null),
                Some(f) => match std::fs::read(f) {
                    Ok(b) if b == p.bytes => ("identical", json!(f.display().to_string()), json!(sha256(&b))),
                    Ok(b) => ("different", json!(f.display().to_string()), json!(sha256(&b))),
                    Err(_) => ("unreadable", json!(f.display().to_string()), Value::Null),
                },
            };
            json!({
                "path": p.path.display().to_string(),
                "utime": p.utime,
                "bytes": p.bytes.len(),
                "on_disk": state,
                "compared_with": at,
                "recorded_sha256": recorded,
                "replayed_sha256": sha256(&p.bytes),
            })
        })
        .collect()
}

fn write_outputs(out: &Path, run: &TracedRun) -> anyhow::Result<()> {
    let mut bytes = Vec::new();
    for (i, o) in run.outputs.iter().enumerate() {
        bytes.extend(super::log_read::encode_event(i as i64, o.out.utime, &o.out.channel, &o.out.data));
    }
    nodes::runtime::persist::write_atomic(out, &bytes, nodes::runtime::persist::Durability::Durable)
        .with_context(|| format!("--out {}: cannot write the replayed outputs", out.display()))
}

fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 70 {
        format!("{}…", s.chars().take(69).collect::<String>())
    } else {
        s
    }
}

/// The human-readable summary.
pub fn summary_text(j: &Value) -> String {
    let mut s = format!(
        "{} replayed from {} ({}{}), seed {}{}: {} inputs fed, {} outputs recorded, {} replayed, in {:.2} s\n",
        j["node"].as_str().unwrap_or("?"),
        j["log"].as_str().unwrap_or("?"),
        j["mode"].as_str().unwrap_or("?"),
        j["from_tick"].as_i64().map(|t| format!(" from tick {t}")).unwrap_or_default(),
        j["seed"],
        if j["settings_changed"] == true { ", settings changed" } else { "" },
        j["inputs"],
        j["outputs_recorded"],
        j["outputs_replayed"],
        j["replay_seconds"].as_f64().unwrap_or(0.0),
    );
    for m in j["models_replaced"].as_array().into_iter().flatten() {
        s += &format!(
            "model replaced{}: {}\n",
            m["task"].as_str().map(|t| format!(" for {t}")).unwrap_or_default(),
            m["file"].as_str().unwrap_or("?")
        );
    }
    let w = j["channels"].as_object().map_or(7, |m| m.keys().map(String::len).max().unwrap_or(7)).max(7);
    s += &format!("{:<w$} {:>9} {:>9} {:>9}\n", "channel", "recorded", "replayed", "differing");
    for (c, v) in j["channels"].as_object().into_iter().flatten() {
        s += &format!(
            "{c:<w$} {:>9} {:>9} {:>9}\n",
            v["recorded"].to_string(),
            v["replayed"].to_string(),
            v["differing"].to_string()
        );
    }
    for (c, v) in j["not_compared"].as_object().into_iter().flatten() {
        s += &format!(
            "not compared: {c} (recorded {}, replayed {}): {}\n",
            v["recorded"],
            v["replayed"],
            v["why"].as_str().unwrap_or("")
        );
    }
    for f in j["persisted"].as_array().into_iter().flatten() {
        s += &format!(
            "file {} ({} bytes): {}\n",
            f["path"].as_str().unwrap_or("?"),
            f["bytes"],
            f["on_disk"].as_str().unwrap_or("?")
        );
    }
    if j["stopped_at_until"] == true {
        s += &format!(
            "stopped at simulated time {:.3} s (--until)\n",
            j["until_utime"].as_f64().unwrap_or(0.0) / 1e6
        );
    }
    match j["first_divergence"].as_object() {
        None => s += "identical\n",
        Some(d) => {
            s += &format!(
                "first divergence: {} #{} at utime {} ({:.3} s): {}\n  recorded: {}\n  replayed: {}\n",
                d["channel"].as_str().unwrap_or("?"),
                d["index"],
                d["utime"],
                d["utime"].as_f64().unwrap_or(0.0) / 1e6,
                d["field"].as_str().unwrap_or("?"),
                short(&d["recorded"]),
                short(&d["replayed"]),
            );
            let last = d["last_inputs"].as_array().cloned().unwrap_or_default();
            if !last.is_empty() {
                s += "  last inputs before it:\n";
                for i in last {
                    s += &format!(
                        "    {} #{} at utime {}\n",
                        i["channel"].as_str().unwrap_or("?"),
                        i["index"],
                        i["utime"]
                    );
                }
            }
            s += "diverged\n";
        }
    }
    s
}
