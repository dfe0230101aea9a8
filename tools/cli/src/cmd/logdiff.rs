//! The core of `cdsp log diff`: decoded, per-channel comparison of two LCM logs. Pure: it is fed
//! events and returns a [`DiffReport`]; reading files and printing live in `log_diff`.
//!
//! Messages are paired by channel and index on that channel (the k-th `POSE_COMMAND` of log a
//! with the k-th of log b), never by global event order: two loggers of one session interleave
//! channels differently. A pair whose bytes are equal is equal. Otherwise both are decoded by
//! fingerprint and compared field by field ([`compare`]): fields in name order (the decoded
//! JSON's), arrays element by element, every number within `tolerance` of the other counting as
//! equal (integers too), `--ignore-field` paths skipped. The first differing field is reported
//! with its path (`position[1]`, `certificate.content_hash`) and both values; the largest
//! absolute difference is kept per numeric field, array indices folded (`position[*]`).
//! Undecodable payloads are compared as bytes. Decoded values cannot tell NaN from ±∞ (both
//! decode to JSON `null`), so without tolerance or ignored fields a pair that decodes equal but
//! whose bytes differ is reported at its first differing byte.
//!
//! Channels reserved by LCM ([`is_lcm_reserved`]) are left out unless `all_channels`, and so are
//! channels outside the `--channel` patterns; both are counted under `not_compared`.
//!
//! ```no_run
//! # fn f(a: Vec<nodes::lcm::eventlog::LogEvent>, b: Vec<nodes::lcm::eventlog::LogEvent>) {
//! use crate::cmd::logdiff::{DiffOptions, Differ, Side};
//! let mut d = Differ::new(DiffOptions::default());
//! for (i, e) in a.into_iter().enumerate() { d.push(Side::A, i as u64, e); }
//! for (i, e) in b.into_iter().enumerate() { d.push(Side::B, i as u64, e); }
//! let report = d.finish();
//! println!("{}", report.identical);
//! # }
//! ```

use super::log_filter::{is_lcm_reserved, ChannelFilter};
use nodes::lcm::eventlog::LogEvent;
use serde_json::{json, Value};
use std::collections::{BTreeMap, VecDeque};

/// One step of a field path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    Key(String),
    Index(usize),
    /// `[*]` in a pattern: any index.
    AnyIndex,
}

/// A field path such as `joint_angles[3][1]` or `certificate.content_hash`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FieldPath(pub Vec<Step>);

impl FieldPath {
    /// Parses `a.b[3][*].c`; an empty or malformed path is an error saying why.
    pub fn parse(s: &str) -> Result<Self, String> {
        let err = |why: &str| Err(format!("field path {s:?}: {why}"));
        let mut steps = Vec::new();
        let mut rest = s;
        while !rest.is_empty() {
            if let Some(r) = rest.strip_prefix('[') {
                let Some(end) = r.find(']') else { return err("an unclosed [") };
                let inner = &r[..end];
                steps.push(if inner == "*" {
                    Step::AnyIndex
                } else {
                    match inner.parse::<usize>() {
                        Ok(i) => Step::Index(i),
                        Err(_) => return err("an index must be a number or *"),
                    }
                });
                rest = &r[end + 1..];
            } else {
                let r = if steps.is_empty() {
                    rest
                } else if let Some(r) = rest.strip_prefix('.') {
                    r
                } else {
                    return err("expected . or [ after a field");
                };
                let end = r.find(['.', '[']).unwrap_or(r.len());
                if end == 0 {
                    return err("an empty field name");
                }
                steps.push(Step::Key(r[..end].to_string()));
                rest = &r[end..];
            }
        }
        if steps.is_empty() {
            return err("empty");
        }
        Ok(Self(steps))
    }

    /// Whether this pattern is a prefix of `path` (`[*]` matching any index): `certificate`
    /// covers `certificate.content_hash`, `position[*]` every element.
    pub fn covers(&self, path: &[Step]) -> bool {
        self.0.len() <= path.len()
            && self.0.iter().zip(path).all(|(p, s)| match (p, s) {
                (Step::AnyIndex, Step::Index(_)) => true,
                _ => p == s,
            })
    }
}

/// The text of a path; `fold` writes every index as `[*]`.
fn path_text(path: &[Step], fold: bool) -> String {
    let mut s = String::new();
    for st in path {
        match st {
            Step::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Step::Index(_) if fold => s.push_str("[*]"),
            Step::Index(i) => s.push_str(&format!("[{i}]")),
            Step::AnyIndex => s.push_str("[*]"),
        }
    }
    s
}

/// How to compare.
#[derive(Debug, Clone, Default)]
pub struct DiffOptions {
    /// Numbers within this absolute distance are equal.
    pub tolerance: f64,
    /// Fields not compared.
    pub ignore: Vec<FieldPath>,
    /// Channels compared (all if empty).
    pub channels: ChannelFilter,
    /// Compare LCM's reserved channels too.
    pub all_channels: bool,
}

impl DiffOptions {
    fn exact(&self) -> bool {
        self.tolerance == 0.0 && self.ignore.is_empty()
    }
}

/// The first differing field of a pair.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldDiff {
    /// Its path; `(type)` when the types differ, `(payload byte K)` for a byte difference.
    pub field: String,
    pub a: Value,
    pub b: Value,
    /// How many fields of the pair differ (this one included).
    pub count: usize,
}

/// Compares two decoded messages. `numeric` sees every pair of numbers that differ at all, with
/// the path and |a − b| (within tolerance or not); the result is the first field that differs
/// beyond the tolerance, or `None`.
pub fn compare(
    a: &Value,
    b: &Value,
    opts: &DiffOptions,
    numeric: &mut dyn FnMut(&[Step], f64),
) -> Option<FieldDiff> {
    let mut first = None;
    let mut count = 0;
    let mut path = Vec::new();
    walk(a, b, opts, &mut path, numeric, &mut |p, a, b| {
        count += 1;
        if first.is_none() {
            first = Some((path_text(p, false), a.clone(), b.clone()));
        }
    });
    first.map(|(field, a, b)| FieldDiff { field, a, b, count })
}

fn walk(
    a: &Value,
    b: &Value,
    opts: &DiffOptions,
    path: &mut Vec<Step>,
    numeric: &mut dyn FnMut(&[Step], f64),
    differ: &mut dyn FnMut(&[Step], &Value, &Value),
) {
    if opts.ignore.iter().any(|p| p.covers(path)) {
        return;
    }
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for k in keys {
                path.push(Step::Key(k.clone()));
                let (va, vb) = (x.get(k).unwrap_or(&Value::Null), y.get(k).unwrap_or(&Value::Null));
                walk(va, vb, opts, path, numeric, differ);
                path.pop();
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                path.push(Step::Index(i));
                walk(va, vb, opts, path, numeric, differ);
                path.pop();
            }
            if x.len() != y.len() {
                path.push(Step::Key("length".into()));
                differ(path, &json!(x.len()), &json!(y.len()));
                path.pop();
            }
        }
        (Value::Number(x), Value::Number(y)) => {
            let d = match (x.as_i64(), y.as_i64()) {
                (Some(i), Some(j)) => (i as i128 - j as i128).unsigned_abs() as f64,
                _ => (x.as_f64().unwrap_or(f64::NAN) - y.as_f64().unwrap_or(f64::NAN)).abs(),
            };
            if d != 0.0 {
                numeric(path, d);
            }
            if d.is_nan() || d > opts.tolerance {
                differ(path, a, b);
            }
        }
        _ if a == b => {}
        _ => differ(path, a, b),
    }
}

/// Which log an event comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    A,
    B,
}

/// A message that differs between the logs (or exists in only one).
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Its index among its channel's messages.
    pub index: u64,
    /// The message's own `utime` (simulated time in lockstep sessions), or its log timestamp.
    pub utime: i64,
    /// The first differing field; `None`: the message exists in one log only.
    pub field: Option<String>,
    /// The field's values; when only one log has the message, that side holds the whole decoded
    /// message (a string saying how many bytes, if it does not decode) and the other null.
    pub a: Value,
    pub b: Value,
    /// The log that has the message when the other does not.
    pub only_in: Option<Side>,
    /// How many fields differ.
    pub fields_differing: usize,
    /// Its position among all events of log a (of log b for a message only b has): orders the
    /// channels' first differences.
    pub position: u64,
}

/// The largest |a − b| of one numeric field (indices folded).
#[derive(Debug, Clone, PartialEq)]
pub struct MaxAbs {
    pub value: f64,
    /// Index on the channel of the pair where it occurred, and the field's exact path there.
    pub index: u64,
    pub field: String,
}

/// One channel's comparison.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChannelDiff {
    /// Messages in log a and in log b.
    pub a: u64,
    pub b: u64,
    /// Messages that differ (beyond the tolerance), or exist in one log only.
    pub differing: u64,
    pub first: Option<Difference>,
    /// Per numeric field (`position[*]`), the largest absolute difference seen.
    pub max_abs: BTreeMap<String, MaxAbs>,
}

/// Why a channel was not compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Excluded {
    /// LCM's own ([`is_lcm_reserved`]).
    Reserved,
    /// Not matched by `--channel`.
    NotSelected,
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct DiffReport {
    pub channels: BTreeMap<String, ChannelDiff>,
    /// Channels left out, with their counts in a and b.
    pub not_compared: BTreeMap<String, (Excluded, u64, u64)>,
    pub identical: bool,
    /// The channel and the difference that comes first in log a.
    pub first_divergence: Option<(String, Difference)>,
}

#[derive(Default)]
struct ChannelState {
    pending: [VecDeque<(u64, LogEvent)>; 2],
    paired: u64,
    diff: ChannelDiff,
}

/// Pairs and compares the events of two logs, fed in any interleaving of the two.
pub struct Differ {
    opts: DiffOptions,
    channels: BTreeMap<String, ChannelState>,
    not_compared: BTreeMap<String, (Excluded, u64, u64)>,
}

impl Differ {
    pub fn new(opts: DiffOptions) -> Self {
        Self { opts, channels: BTreeMap::new(), not_compared: BTreeMap::new() }
    }

    /// Takes the event at `position` of log `side` (positions count every event of that log).
    pub fn push(&mut self, side: Side, position: u64, ev: LogEvent) {
        let why = if !self.opts.all_channels && is_lcm_reserved(&ev.channel) {
            Some(Excluded::Reserved)
        } else if !self.opts.channels.matches(&ev.channel) {
            Some(Excluded::NotSelected)
        } else {
            None
        };
        if let Some(why) = why {
            let e = self.not_compared.entry(ev.channel).or_insert((why, 0, 0));
            match side {
                Side::A => e.1 += 1,
                Side::B => e.2 += 1,
            }
            return;
        }
        let st = self.channels.entry(ev.channel.clone()).or_default();
        let s = side as usize;
        match side {
            Side::A => st.diff.a += 1,
            Side::B => st.diff.b += 1,
        }
        st.pending[s].push_back((position, ev));
        while !st.pending[0].is_empty() && !st.pending[1].is_empty() {
            let (pa, ea) = st.pending[0].pop_front().expect("a");
            let (_, eb) = st.pending[1].pop_front().expect("b");
            let index = st.paired;
            st.paired += 1;
            if let Some(d) = compare_pair(&ea, &eb, index, pa, &self.opts, &mut st.diff.max_abs) {
                st.diff.differing += 1;
                st.diff.first.get_or_insert(d);
            }
        }
    }

    /// Ends both logs: messages left unpaired exist in one log only.
    pub fn finish(mut self) -> DiffReport {
        for st in self.channels.values_mut() {
            for (s, pending) in st.pending.iter_mut().enumerate() {
                let extra = pending.len() as u64;
                if let Some((pos, ev)) = pending.front() {
                    let msg = decoded(ev)
                        .map(|(_, v)| v)
                        .unwrap_or_else(|_| json!(format!("({} undecodable bytes)", ev.data.len())));
                    let (a, b, side) =
                        if s == 0 { (msg, Value::Null, Side::A) } else { (Value::Null, msg, Side::B) };
                    st.diff.first.get_or_insert(Difference {
                        index: st.paired,
                        utime: utime_of(ev),
                        field: None,
                        a,
                        b,
                        only_in: Some(side),
                        fields_differing: 0,
                        position: *pos,
                    });
                }
                st.diff.differing += extra;
                pending.clear();
            }
        }
        let channels: BTreeMap<String, ChannelDiff> =
            self.channels.into_iter().map(|(c, st)| (c, st.diff)).collect();
        let first_divergence = channels
            .iter()
            .filter_map(|(c, d)| d.first.as_ref().map(|f| (c, f)))
            .min_by_key(|(c, f)| (f.position, (*c).clone()))
            .map(|(c, f)| (c.clone(), f.clone()));
        DiffReport {
            identical: first_divergence.is_none(),
            channels,
            not_compared: self.not_compared,
            first_divergence,
        }
    }
}

fn decoded(ev: &LogEvent) -> Result<(&'static str, Value), String> {
    lcmtypes::decode_any(&ev.data).map_err(|e| e.to_string())
}

/// A message's own `utime` field, else its log timestamp.
fn utime_of(ev: &LogEvent) -> i64 {
    decoded(ev).ok().and_then(|(_, v)| v.get("utime").and_then(Value::as_i64)).unwrap_or(ev.timestamp)
}

fn compare_pair(
    ea: &LogEvent,
    eb: &LogEvent,
    index: u64,
    position: u64,
    opts: &DiffOptions,
    max_abs: &mut BTreeMap<String, MaxAbs>,
) -> Option<Difference> {
    if ea.data == eb.data {
        return None;
    }
    let (da, db) = (decoded(ea), decoded(eb));
    let fd = match (&da, &db) {
        (Ok((ta, va)), Ok((tb, vb))) if ta == tb => {
            let mut seen = |p: &[Step], d: f64| {
                let e = max_abs.entry(path_text(p, true)).or_insert(MaxAbs {
                    value: 0.0,
                    index,
                    field: String::new(),
                });
                if d > e.value {
                    *e = MaxAbs { value: d, index, field: path_text(p, false) };
                }
            };
            match compare(va, vb, opts, &mut seen) {
                Some(fd) => Some(fd),
                None if opts.exact() => Some(byte_diff(&ea.data, &eb.data)),
                None => None,
            }
        }
        (Ok(_), Ok(_)) | (Ok(_), Err(_)) | (Err(_), Ok(_)) => {
            let name = |d: &Result<(&str, Value), String>| match d {
                Ok((t, _)) => Value::String(t.to_string()),
                Err(e) => Value::String(format!("undecodable: {e}")),
            };
            Some(FieldDiff { field: "(type)".into(), a: name(&da), b: name(&db), count: 1 })
        }
        (Err(_), Err(_)) => Some(byte_diff(&ea.data, &eb.data)),
    }?;
    Some(Difference {
        index,
        utime: da.as_ref().ok().and_then(|(_, v)| v.get("utime")?.as_i64()).unwrap_or(ea.timestamp),
        field: Some(fd.field),
        a: fd.a,
        b: fd.b,
        only_in: None,
        fields_differing: fd.count,
        position,
    })
}

/// The first byte where two payloads differ (or where the shorter one ends).
fn byte_diff(a: &[u8], b: &[u8]) -> FieldDiff {
    let k = a.iter().zip(b).position(|(x, y)| x != y).unwrap_or(a.len().min(b.len()));
    let at = |d: &[u8]| d.get(k).map_or(json!("(end)"), |x| json!(format!("0x{x:02x}")));
    FieldDiff { field: format!("(payload byte {k})"), a: at(a), b: at(b), count: 1 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lcmtypes::{cdsp, LcmMessage};

    fn cmd(x: f64, plan: i64) -> cdsp::PoseCommand {
        cdsp::PoseCommand {
            utime: 10_000,
            plan_id: plan,
            arm: "left".into(),
            position: [0.5, x, 0.2],
            orientation: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    fn ev(channel: &str, data: Vec<u8>) -> LogEvent {
        LogEvent { eventnum: 0, timestamp: 77, channel: channel.into(), data }
    }

    fn opts(tol: f64, ignore: &[&str]) -> DiffOptions {
        DiffOptions {
            tolerance: tol,
            ignore: ignore.iter().map(|p| FieldPath::parse(p).unwrap()).collect(),
            ..Default::default()
        }
    }

    fn none(_: &[Step], _: f64) {}

    #[test]
    fn paths_parse_print_and_cover() {
        let p = FieldPath::parse("joint_angles[3][1]").unwrap();
        assert_eq!(path_text(&p.0, false), "joint_angles[3][1]");
        assert_eq!(path_text(&p.0, true), "joint_angles[*][*]");
        assert!(FieldPath::parse("certificate")
            .unwrap()
            .covers(&FieldPath::parse("certificate.x").unwrap().0));
        assert!(FieldPath::parse("a[*]").unwrap().covers(&p_of("a[4].b")));
        assert!(!FieldPath::parse("a[1]").unwrap().covers(&p_of("a[4]")));
        assert!(!FieldPath::parse("utime").unwrap().covers(&p_of("source_utime")));
        for bad in ["", "a[", "a[x]", "a..b", "[1]x"] {
            assert!(FieldPath::parse(bad).is_err(), "{bad}");
        }
    }

    fn p_of(s: &str) -> Vec<Step> {
        FieldPath::parse(s).unwrap().0
    }

    #[test]
    fn the_first_differing_field_has_its_path_and_values() {
        let (a, b) = (cmd(0.1, 2).to_json(), cmd(0.1005, 2).to_json());
        let d = compare(&a, &b, &opts(0.0, &[]), &mut none).unwrap();
        assert_eq!(
            (d.field.as_str(), d.a.clone(), d.b.clone(), d.count),
            ("position[1]", json!(0.1), json!(0.1005), 1)
        );
        assert!(compare(&a, &b, &opts(1e-3, &[]), &mut none).is_none(), "within tolerance");
        assert!(compare(&a, &b, &opts(0.0, &["position"]), &mut none).is_none(), "ignored");
        assert!(compare(&a, &b, &opts(0.0, &["position[1]"]), &mut none).is_none());
        assert!(compare(&a, &b, &opts(0.0, &["position[0]"]), &mut none).is_some());
        // Nested fields and strings.
        let x = json!({"certificate": {"content_hash": "ab", "ok": true}, "n": [[1, 2], [3, 4]]});
        let y = json!({"certificate": {"content_hash": "cd", "ok": true}, "n": [[1, 2], [3, 5]]});
        let d = compare(&x, &y, &opts(0.0, &[]), &mut none).unwrap();
        assert_eq!((d.field.as_str(), d.count), ("certificate.content_hash", 2));
        let d = compare(&x, &y, &opts(0.0, &["certificate"]), &mut none).unwrap();
        assert_eq!((d.field.as_str(), d.a, d.b), ("n[1][1]", json!(4), json!(5)));
        // Lengths, nulls (non-finite floats) and types of values.
        let d = compare(&json!({"v": [1.0]}), &json!({"v": [1.0, 2.0]}), &opts(0.0, &[]), &mut none).unwrap();
        assert_eq!((d.field.as_str(), d.a, d.b), ("v.length", json!(1), json!(2)));
        assert!(compare(&json!({"v": null}), &json!({"v": null}), &opts(0.0, &[]), &mut none).is_none());
        let d = compare(&json!({"v": null}), &json!({"v": 1.0}), &opts(10.0, &[]), &mut none).unwrap();
        assert_eq!(d.field, "v", "a non-finite value is never within tolerance of a number");
    }

    #[test]
    fn integers_compare_exactly_even_when_huge() {
        let (a, b) = (json!({"t": i64::MAX}), json!({"t": i64::MAX - 1}));
        let mut seen = Vec::new();
        let d = compare(&a, &b, &opts(0.0, &[]), &mut |p, d| seen.push((path_text(p, false), d)));
        assert_eq!(d.unwrap().field, "t");
        assert_eq!(seen, vec![("t".to_string(), 1.0)]);
    }

    #[test]
    fn pairs_go_by_channel_and_index_not_by_interleaving() {
        let enc = |m: &cdsp::PoseCommand| m.encode().unwrap();
        let hb =
            |n: i64| cdsp::Heartbeat { utime: n, node: "x".into(), ..Default::default() }.encode().unwrap();
        let mut d = Differ::new(DiffOptions::default());
        // Log a: P0 H0 P1 H1 ; log b: H0 H1 P0 P1' (P1 differs in position[1]).
        for (i, e) in [ev("P", enc(&cmd(0.1, 2))), ev("H", hb(1)), ev("P", enc(&cmd(0.2, 2))), ev("H", hb(2))]
            .into_iter()
            .enumerate()
        {
            d.push(Side::A, i as u64, e);
        }
        for (i, e) in
            [ev("H", hb(1)), ev("H", hb(2)), ev("P", enc(&cmd(0.1, 2))), ev("P", enc(&cmd(0.25, 2)))]
                .into_iter()
                .enumerate()
        {
            d.push(Side::B, i as u64, e);
        }
        d.push(Side::B, 4, ev("LCM_SELF_TEST", b"lcm self test".to_vec()));
        let r = d.finish();
        assert!(!r.identical);
        assert_eq!(r.channels["H"].differing, 0);
        let p = &r.channels["P"];
        assert_eq!((p.a, p.b, p.differing), (2, 2, 1));
        let f = p.first.as_ref().unwrap();
        assert_eq!((f.index, f.utime, f.field.as_deref(), f.position), (1, 10_000, Some("position[1]"), 2));
        let m = &p.max_abs["position[*]"];
        assert!((m.value - 0.05).abs() < 1e-12 && m.index == 1 && m.field == "position[1]");
        assert_eq!(r.first_divergence.as_ref().unwrap().0, "P");
        assert_eq!(r.not_compared["LCM_SELF_TEST"], (Excluded::Reserved, 0, 1));
    }

    #[test]
    fn extra_messages_unknown_types_and_the_earliest_divergence() {
        let mut d = Differ::new(DiffOptions {
            channels: ChannelFilter::new(&["A|B|J|LCM_.*".into()]).unwrap(),
            all_channels: true,
            ..Default::default()
        });
        d.push(Side::A, 0, ev("J", vec![1, 2, 3]));
        d.push(Side::B, 0, ev("J", vec![1, 9, 3]));
        d.push(Side::A, 1, ev("A", cmd(0.1, 1).encode().unwrap()));
        d.push(Side::A, 2, ev("B", vec![0]));
        d.push(Side::B, 1, ev("B", vec![0]));
        d.push(Side::B, 2, ev("B", vec![0]));
        d.push(Side::A, 3, ev("LCM_SELF_TEST", vec![]));
        d.push(Side::A, 4, ev("Z", vec![]));
        let r = d.finish();
        let j = r.channels["J"].first.as_ref().unwrap();
        assert_eq!(
            (j.field.as_deref(), j.a.clone(), j.b.clone()),
            (Some("(payload byte 1)"), json!("0x02"), json!("0x09"))
        );
        let a = &r.channels["A"];
        assert_eq!((a.a, a.b, a.differing), (1, 0, 1));
        let f = a.first.as_ref().unwrap();
        assert_eq!((f.index, f.field.clone(), f.b.clone(), f.only_in), (0, None, Value::Null, Some(Side::A)));
        assert_eq!(f.a["plan_id"], 1);
        let b = r.channels["B"].first.as_ref().unwrap();
        assert_eq!(
            (b.only_in, b.a.clone(), b.b.clone()),
            (Some(Side::B), Value::Null, json!("(1 undecodable bytes)"))
        );
        assert_eq!(r.channels["B"].first.as_ref().unwrap().index, 1, "b has one more");
        assert_eq!(r.first_divergence.as_ref().unwrap().0, "J", "earliest in log a");
        assert!(r.channels.contains_key("LCM_SELF_TEST"), "--all-channels compares LCM's own");
        assert_eq!(r.not_compared["Z"], (Excluded::NotSelected, 1, 0));
    }

    #[test]
    fn equal_decoding_with_different_bytes_is_caught_in_exact_mode_only() {
        // NaN and +inf both decode to null.
        let mut m = cmd(f64::NAN, 1);
        let a = m.encode().unwrap();
        m.position[1] = f64::INFINITY;
        let b = m.encode().unwrap();
        let run = |o: DiffOptions| {
            let mut d = Differ::new(o);
            d.push(Side::A, 0, ev("P", a.clone()));
            d.push(Side::B, 0, ev("P", b.clone()));
            d.finish()
        };
        let r = run(DiffOptions::default());
        assert!(r.channels["P"].first.as_ref().unwrap().field.as_ref().unwrap().starts_with("(payload byte"));
        assert!(run(opts(1e-9, &[])).identical);
        let r = run(opts(0.0, &["utime"]));
        assert!(r.identical);
    }

    #[test]
    fn another_type_on_a_channel_is_a_type_difference() {
        let mut d = Differ::new(DiffOptions::default());
        d.push(Side::A, 0, ev("P", cmd(0.1, 1).encode().unwrap()));
        d.push(Side::B, 0, ev("P", cdsp::SimClock::new(1, 1).encode().unwrap()));
        let r = d.finish();
        let f = r.channels["P"].first.clone().unwrap();
        assert_eq!(
            (f.field.unwrap(), f.a, f.b),
            ("(type)".to_string(), json!("cdsp.pose_command_t"), json!("cdsp.sim_clock_t"))
        );
    }
}
