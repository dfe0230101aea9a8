//! `cdsp log merge A B … -o OUT`: the logs of several hosts on one timeline.
//!
//! Each host's `lcm-logger` stamps events with its own wall clock, so a log is first shifted by
//! its offset to the first log's clock (the reference): `--offset FILE=SECONDS` gives one (added
//! to FILE's timestamps), otherwise it is estimated from heartbeats. Multicast reaches every
//! host, so two loggers usually hold the same `HEARTBEAT_*` messages, byte for byte; the same
//! heartbeat received at `ta` in A and `tb` in B puts B's clock `ta − tb` behind A's, up to the
//! difference of the two hosts' receive latencies. The estimate is the median of those
//! differences; a log that shares heartbeats only with another non-reference log is placed
//! through it; a log that shares none with any placed log keeps offset 0, and the report says so.
//!
//! The events of every log are then merged in timestamp order, stably (equal times keep the
//! order of the logs on the command line, and a log's own order). For the same reason loggers
//! hold the same messages, a merge would have most of them twice: an event whose channel and
//! bytes equal those of an event of another log already written within `--dedup-window`
//! seconds is dropped as the same message heard twice (`--keep-duplicates` keeps them). The
//! output is written to `OUT.partial` and renamed when complete.
//!
//! ```text
//! $ cdsp log merge robot-pc.lcmlog workstation.lcmlog -o session.lcmlog
//! ```

use super::log_filter;
use super::log_read::LogReader;
use anyhow::Context as _;
use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::eventlog::{EventLog, LogEvent};
use std::collections::{BTreeMap, BinaryHeap, HashMap, VecDeque};
use std::path::{Path, PathBuf};

/// `cdsp log merge` flags.
#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// The logs to merge (the first is the reference clock).
    #[arg(required = true, num_args = 1..)]
    pub files: Vec<PathBuf>,
    /// The merged log (must not be one of the inputs).
    #[arg(short, long)]
    pub out: PathBuf,
    /// FILE=SECONDS: add SECONDS to FILE's timestamps instead of estimating (repeatable).
    #[arg(long = "offset", value_name = "FILE=SECONDS")]
    pub offsets: Vec<String>,
    /// Do not estimate offsets from heartbeats (logs without --offset keep their timestamps).
    #[arg(long)]
    pub no_auto_offset: bool,
    /// Keep events that another log already holds (the same message heard by two loggers).
    #[arg(long)]
    pub keep_duplicates: bool,
    /// Seconds within which equal events of two logs are taken for one message.
    #[arg(long, default_value_t = 1.0)]
    pub dedup_window: f64,
    /// Merge what can be read of damaged logs (the skipped byte ranges go to stderr).
    #[arg(long)]
    pub lenient: bool,
}

/// How a log's offset was chosen.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// The first log: the timeline's clock.
    Reference,
    /// From `--offset`.
    Given,
    /// From heartbeats shared with log `with`: how many, and the spread (max − min, µs) of the
    /// differences, which bounds the latency noise in the estimate.
    Estimated { with: usize, shared: usize, spread_us: i64 },
    /// No heartbeats in common with a placed log (or estimation off): timestamps kept.
    Unplaced,
}

/// A log's offset (µs, added to its timestamps) and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Offset {
    pub us: i64,
    pub source: Source,
}

/// An event's content: channel and bytes.
pub type Key = (String, Vec<u8>);

/// The heartbeats of one log: content → first receive timestamp.
pub type Heartbeats = BTreeMap<Key, i64>;

/// Offsets for every log from `given` (`--offset`) and, with `auto`, the heartbeats they share.
/// Log 0 is the reference unless given an offset; logs are placed one at a time, each through the
/// placed log it shares the most heartbeats with (ties: the earlier log), so the result does
/// not depend on hash order.
pub fn estimate_offsets(hb: &[Heartbeats], given: &[Option<i64>], auto: bool) -> Vec<Offset> {
    let mut out: Vec<Option<Offset>> =
        given.iter().map(|g| g.map(|us| Offset { us, source: Source::Given })).collect();
    if out[0].is_none() {
        out[0] = Some(Offset { us: 0, source: Source::Reference });
    }
    if auto {
        place_by_heartbeats(hb, &mut out);
    }
    out.into_iter().map(|o| o.unwrap_or(Offset { us: 0, source: Source::Unplaced })).collect()
}

/// Places unplaced logs one per round: the (unplaced, placed) pair sharing the most heartbeats.
fn place_by_heartbeats(hb: &[Heartbeats], out: &mut [Option<Offset>]) {
    loop {
        let mut best: Option<(usize, usize, Vec<i64>)> = None;
        for j in (0..hb.len()).filter(|&j| out[j].is_none()) {
            for i in (0..hb.len()).filter(|&i| out[i].is_some()) {
                let diffs: Vec<i64> =
                    hb[j].iter().filter_map(|(k, tj)| hb[i].get(k).map(|ti| ti - tj)).collect();
                if !diffs.is_empty() && best.as_ref().is_none_or(|b| diffs.len() > b.2.len()) {
                    best = Some((j, i, diffs));
                }
            }
        }
        let Some((j, i, mut diffs)) = best else { break };
        diffs.sort_unstable();
        let median = diffs[diffs.len() / 2];
        let spread_us = diffs[diffs.len() - 1] - diffs[0];
        let base = out[i].as_ref().expect("placed").us;
        out[j] = Some(Offset {
            us: base + median,
            source: Source::Estimated { with: i, shared: diffs.len(), spread_us },
        });
    }
}

/// Drops an event when another log's equal event (channel and bytes) was written within the
/// window before it; each written event stands for at most one event of each other log.
pub struct Dedup {
    window_us: i64,
    /// Written events still in the window, by content.
    recent: HashMap<Key, VecDeque<Written>>,
    /// The same, oldest first, for eviction.
    order: VecDeque<(i64, Key)>,
}

/// An event written in the window: its log, and the logs whose copy it already stands for.
struct Written {
    log: usize,
    matched: Vec<usize>,
}

impl Dedup {
    pub fn new(window_us: i64) -> Self {
        Self { window_us, recent: HashMap::new(), order: VecDeque::new() }
    }

    /// Whether `ev` of log `from` (in merged order) repeats an event already written.
    pub fn is_duplicate(&mut self, from: usize, ev: &LogEvent) -> bool {
        while let Some((t, _)) = self.order.front() {
            if *t >= ev.timestamp - self.window_us {
                break;
            }
            let (_, key) = self.order.pop_front().expect("front");
            if let Some(q) = self.recent.get_mut(&key) {
                q.pop_front();
                if q.is_empty() {
                    self.recent.remove(&key);
                }
            }
        }
        let key = (ev.channel.clone(), ev.data.clone());
        if let Some(q) = self.recent.get_mut(&key) {
            if let Some(w) = q.iter_mut().find(|w| w.log != from && !w.matched.contains(&from)) {
                w.matched.push(from);
                return true;
            }
        }
        self.recent.entry(key.clone()).or_default().push_back(Written { log: from, matched: Vec::new() });
        self.order.push_back((ev.timestamp, key));
        false
    }
}

/// One log's next event in the merge: ordered by time, then log, then position (a min-heap).
struct Head {
    t: i64,
    log: usize,
    pos: u64,
    ev: LogEvent,
}

impl PartialEq for Head {
    fn eq(&self, o: &Self) -> bool {
        (self.t, self.log, self.pos) == (o.t, o.log, o.pos)
    }
}
impl Eq for Head {}
impl PartialOrd for Head {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Head {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (o.t, o.log, o.pos).cmp(&(self.t, self.log, self.pos))
    }
}

/// What the merge did with one log's events.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Tally {
    pub written: u64,
    pub duplicates: u64,
    /// Events earlier than the log's previous event (kept in the log's order).
    pub backwards: u64,
}

/// Merges event streams (already shifted) in time order, stably; `emit` gets each kept event.
/// An event earlier than its log's previous one is merged at the previous one's time, so a log
/// that goes back in time keeps its own order (and is counted in [`Tally::backwards`]).
pub fn merge<I, E>(
    mut logs: Vec<I>,
    mut dedup: Option<Dedup>,
    mut emit: impl FnMut(&LogEvent) -> Result<(), E>,
) -> Result<Vec<Tally>, E>
where
    I: Iterator<Item = Result<LogEvent, E>>,
{
    let mut tally = vec![Tally::default(); logs.len()];
    let mut heap = BinaryHeap::new();
    let next = |log: usize, pos: u64, floor: i64, it: &mut I, heap: &mut BinaryHeap<Head>| -> Result<(), E> {
        if let Some(ev) = it.next().transpose()? {
            heap.push(Head { t: ev.timestamp.max(floor), log, pos, ev });
        }
        Ok(())
    };
    for (i, it) in logs.iter_mut().enumerate() {
        next(i, 0, i64::MIN, it, &mut heap)?;
    }
    while let Some(Head { t, log, pos, ev }) = heap.pop() {
        if ev.timestamp < t {
            tally[log].backwards += 1;
        }
        next(log, pos + 1, t, &mut logs[log], &mut heap)?;
        if dedup.as_mut().is_some_and(|d| d.is_duplicate(log, &ev)) {
            tally[log].duplicates += 1;
            continue;
        }
        emit(&ev)?;
        tally[log].written += 1;
    }
    Ok(tally)
}

/// `FILE=SECONDS` → the index of FILE among `files` and the offset in µs.
fn parse_offset(arg: &str, files: &[PathBuf]) -> anyhow::Result<(usize, i64)> {
    let (f, s) = arg
        .rsplit_once('=')
        .with_context(|| format!("--offset {arg:?}: write FILE=SECONDS, e.g. --offset b.lcmlog=-0.25"))?;
    let secs: f64 = s
        .parse()
        .ok()
        .filter(|x: &f64| x.is_finite())
        .with_context(|| format!("--offset {arg:?}: {s:?} is not a number of seconds"))?;
    let same = |p: &Path| {
        p == Path::new(f)
            || matches!((p.canonicalize(), Path::new(f).canonicalize()), (Ok(a), Ok(b)) if a == b)
    };
    let i = files
        .iter()
        .position(|p| same(p))
        .with_context(|| format!("--offset {arg:?}: {f} is not one of the logs to merge"))?;
    Ok((i, (secs * 1e6).round() as i64))
}

/// The heartbeats of a log (events on `HEARTBEAT_*` that decode as `heartbeat_t`).
fn heartbeats(path: &Path, lenient: bool) -> anyhow::Result<Heartbeats> {
    let mut r = LogReader::open(path, lenient)?;
    let mut m = Heartbeats::new();
    while let Some((_, ev)) = r.next_event()? {
        if ev.channel.starts_with("HEARTBEAT_") && cdsp::Heartbeat::decode(&ev.data).is_ok() {
            m.entry((ev.channel, ev.data)).or_insert(ev.timestamp);
        }
    }
    Ok(m)
}

fn describe(o: &Offset, files: &[PathBuf]) -> String {
    match &o.source {
        Source::Reference => "reference clock".into(),
        Source::Given => "given".into(),
        Source::Estimated { with, shared, spread_us } => format!(
            "estimated from {shared} heartbeats shared with {}; the differences span {:.3} ms",
            files[*with].display(),
            *spread_us as f64 / 1e3
        ),
        Source::Unplaced => "not estimated: no heartbeats shared with the other logs; timestamps kept".into(),
    }
}

pub fn run(a: MergeArgs) -> anyhow::Result<()> {
    for f in &a.files {
        if let (Ok(i), Ok(o)) = (f.canonicalize(), a.out.canonicalize()) {
            anyhow::ensure!(i != o, "{}: the merge would overwrite a log it reads", a.out.display());
        }
    }
    anyhow::ensure!(
        a.dedup_window.is_finite() && a.dedup_window >= 0.0,
        "--dedup-window {}: a non-negative number of seconds",
        a.dedup_window
    );
    let mut given = vec![None; a.files.len()];
    for arg in &a.offsets {
        let (i, us) = parse_offset(arg, &a.files)?;
        anyhow::ensure!(given[i].is_none(), "--offset given twice for {}", a.files[i].display());
        given[i] = Some(us);
    }
    let auto = !a.no_auto_offset && a.files.len() > 1;
    let hb: Vec<Heartbeats> = if auto {
        a.files.iter().map(|f| heartbeats(f, a.lenient)).collect::<Result<_, _>>()?
    } else {
        vec![Heartbeats::new(); a.files.len()]
    };
    let offsets = estimate_offsets(&hb, &given, auto);

    let mut readers = Vec::new();
    for (f, o) in a.files.iter().zip(&offsets) {
        let mut r = LogReader::open(f, a.lenient)?;
        let us = o.us;
        readers.push(std::iter::from_fn(move || match r.next_event() {
            Ok(Some((_, mut ev))) => {
                ev.timestamp += us;
                Some(Ok(ev))
            }
            Ok(None) => {
                log_filter::warn_damage(r.path(), r.damage());
                None
            }
            Err(e) => Some(Err(anyhow::Error::from(e))),
        }));
    }
    let partial = PathBuf::from(format!("{}.partial", a.out.display()));
    let mut w = EventLog::create(&partial)?;
    let dedup = (!a.keep_duplicates).then(|| Dedup::new((a.dedup_window * 1e6).round() as i64));
    let res = merge(readers, dedup, |ev| w.write(ev).map_err(anyhow::Error::from));
    drop(w);
    let tally = match res {
        Ok(t) => t,
        Err(e) => {
            let _ = std::fs::remove_file(&partial);
            return Err(e);
        }
    };
    std::fs::rename(&partial, &a.out)
        .with_context(|| format!("renaming {} to {}", partial.display(), a.out.display()))?;
    let written: u64 = tally.iter().map(|t| t.written).sum();
    let dups: u64 = tally.iter().map(|t| t.duplicates).sum();
    println!(
        "{}: {written} events from {} logs ({dups} duplicates of events of another log dropped)",
        a.out.display(),
        a.files.len()
    );
    for ((f, o), t) in a.files.iter().zip(&offsets).zip(&tally) {
        let back = if t.backwards > 0 {
            format!(", {} events earlier than their predecessor (kept in the log's order)", t.backwards)
        } else {
            String::new()
        };
        println!(
            "  {}: offset {:+.6} s ({}); {} events written, {} duplicates{back}",
            f.display(),
            o.us as f64 / 1e6,
            describe(o, &a.files),
            t.written,
            t.duplicates
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(t: i64, ch: &str, data: &[u8]) -> LogEvent {
        LogEvent { eventnum: 0, timestamp: t, channel: ch.into(), data: data.to_vec() }
    }

    fn run_merge(logs: Vec<Vec<LogEvent>>, dedup: Option<Dedup>) -> (Vec<(i64, String)>, Vec<Tally>) {
        let its: Vec<_> = logs.into_iter().map(|v| v.into_iter().map(Ok::<_, ()>)).collect();
        let mut out = Vec::new();
        let t = merge(its, dedup, |e| {
            out.push((e.timestamp, String::from_utf8(e.data.clone()).unwrap()));
            Ok(())
        })
        .unwrap();
        (out, t)
    }

    #[test]
    fn merge_orders_by_time_and_keeps_ties_in_command_line_order() {
        let a = vec![ev(10, "X", b"a1"), ev(20, "X", b"a2"), ev(20, "X", b"a3"), ev(40, "X", b"a4")];
        let b = vec![ev(5, "Y", b"b1"), ev(20, "Y", b"b2"), ev(30, "Y", b"b3")];
        let (out, t) = run_merge(vec![a, b], None);
        let names: Vec<&str> = out.iter().map(|(_, n)| n.as_str()).collect();
        assert_eq!(names, ["b1", "a1", "a2", "a3", "b2", "b3", "a4"]);
        assert_eq!(t.iter().map(|t| t.written).collect::<Vec<_>>(), [4, 3]);
    }

    #[test]
    fn a_log_that_goes_back_in_time_keeps_its_own_order() {
        let a = vec![ev(10, "X", b"a1"), ev(50, "X", b"a2"), ev(20, "X", b"a3"), ev(60, "X", b"a4")];
        let b = vec![ev(30, "Y", b"b1"), ev(55, "Y", b"b2")];
        let (out, t) = run_merge(vec![a, b], None);
        let names: Vec<&str> = out.iter().map(|(_, n)| n.as_str()).collect();
        assert_eq!(names, ["a1", "b1", "a2", "a3", "b2", "a4"]);
        assert_eq!(t[0].backwards, 1);
    }

    #[test]
    fn the_same_message_in_two_logs_is_written_once() {
        // Both loggers heard M1 and M2; only A heard M3 (lost at B); B heard its own M4 twice
        // (published twice with the same bytes), A heard it once.
        let a = vec![ev(100, "C", b"M1"), ev(200, "C", b"M2"), ev(300, "C", b"M3"), ev(400, "C", b"M4")];
        let b = vec![ev(101, "C", b"M1"), ev(199, "C", b"M2"), ev(401, "C", b"M4"), ev(402, "C", b"M4")];
        let (out, t) = run_merge(vec![a.clone(), b.clone()], Some(Dedup::new(50)));
        let names: Vec<&str> = out.iter().map(|(_, n)| n.as_str()).collect();
        assert_eq!(names, ["M1", "M2", "M3", "M4", "M4"]);
        // Whichever copy comes first is written: B's M2 (199) before A's (200).
        assert_eq!((t[0].duplicates, t[1].duplicates, t[1].written), (1, 2, 2));
        // Outside the window they are different messages.
        let (out, _) = run_merge(vec![a, b], Some(Dedup::new(0)));
        assert_eq!(out.len(), 8);
    }

    fn hbs(pairs: &[(&str, i64)]) -> Heartbeats {
        pairs.iter().map(|(k, t)| (("HEARTBEAT_X".to_string(), k.as_bytes().to_vec()), *t)).collect()
    }

    #[test]
    fn offsets_are_the_median_difference_and_chain_through_other_logs() {
        // B runs 5 s ahead of A (its timestamps are larger); C shares heartbeats only with B and
        // runs 2 s behind B; D shares none.
        let a = hbs(&[("1", 1_000_000), ("2", 2_000_000), ("3", 3_000_000)]);
        let b = hbs(&[("1", 6_000_100), ("2", 7_000_050), ("3", 8_000_900), ("9", 9_000_000)]);
        let c = hbs(&[("9", 7_000_000)]);
        let d = hbs(&[("7", 1)]);
        let o = estimate_offsets(&[a, b, c, d], &[None, None, None, None], true);
        assert_eq!(o[0], Offset { us: 0, source: Source::Reference });
        assert_eq!(
            o[1],
            Offset { us: -5_000_100, source: Source::Estimated { with: 0, shared: 3, spread_us: 850 } }
        );
        assert_eq!(o[2].us, -5_000_100 + 2_000_000);
        assert_eq!(o[2].source, Source::Estimated { with: 1, shared: 1, spread_us: 0 });
        assert_eq!(o[3], Offset { us: 0, source: Source::Unplaced });
    }

    #[test]
    fn given_offsets_win_and_estimation_can_be_off() {
        let a = hbs(&[("1", 1_000)]);
        let b = hbs(&[("1", 5_000)]);
        let o = estimate_offsets(&[a.clone(), b.clone()], &[None, Some(7)], true);
        assert_eq!(o[1], Offset { us: 7, source: Source::Given });
        let o = estimate_offsets(&[a.clone(), b.clone()], &[Some(-1_000), None], true);
        assert_eq!((o[0].source.clone(), o[1].us), (Source::Given, -5_000));
        let o = estimate_offsets(&[a, b], &[None, None], false);
        assert_eq!(o[1].source, Source::Unplaced);
    }

    #[test]
    fn offset_arguments_name_an_input_and_a_number() {
        let files = vec![PathBuf::from("a.lcmlog"), PathBuf::from("dir/b=1.lcmlog")];
        assert_eq!(parse_offset("dir/b=1.lcmlog=-0.25", &files).unwrap(), (1, -250_000));
        assert_eq!(parse_offset("a.lcmlog=3", &files).unwrap(), (0, 3_000_000));
        for (bad, why) in [
            ("c.lcmlog=1", "not one of the logs"),
            ("a.lcmlog=x", "not a number"),
            ("a.lcmlog", "FILE=SECONDS"),
        ] {
            let e = parse_offset(bad, &files).unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }
}
