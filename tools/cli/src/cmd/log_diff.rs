//! `cdsp log diff A B`: compares two LCM logs channel by channel (the rules are in
//! [`super::logdiff`]) and exits 0 when they are identical, 1 when they differ, 2 when a file is
//! not a complete log (or on any other error).
//!
//! ```text
//! $ cdsp log diff a.lcmlog b.lcmlog --ignore-field utime --tolerance 1e-9
//! $ cdsp log diff a.lcmlog b.lcmlog --channel 'POSE_.*' --json
//! ```
//!
//! Each log is read whole (a lockstep session is folded into its session stream first, unless
//! `--raw`), so memory holds both logs.

use super::log_read::LogReader;
use super::logdiff::{DiffOptions, DiffReport, Differ, Difference, Excluded, FieldPath, Side};
use anyhow::Context as _;
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};

/// `cdsp log diff` flags.
#[derive(clap::Args, Debug)]
pub struct DiffArgs {
    /// The first log.
    pub a: PathBuf,
    /// The second log.
    pub b: PathBuf,
    /// Compare only channels whose whole name matches this regular expression (repeatable).
    #[arg(long, value_name = "REGEX")]
    pub channel: Vec<String>,
    #[command(flatten)]
    pub fields: FieldFlags,
    /// Compare LCM's own channels too (`LCM_*`, `#!*`: udpm's self-test and the like).
    #[arg(long)]
    pub all_channels: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Compare what can be read of damaged logs (the skipped byte ranges go to stderr).
    #[arg(long)]
    pub lenient: bool,
    /// Compare the logs as recorded. By default a lockstep session is compared as its session
    /// stream: each clock tick once (the master repeats a clock whose acks are late), no
    /// requests for lost messages, re-sent messages folded into their channels
    /// (`nodes::runtime::lockstep::session_stream`).
    #[arg(long)]
    pub raw: bool,
}

/// How messages are compared field by field (`cdsp log diff`, `cdsp replay`).
#[derive(clap::Args, Debug, Default)]
pub struct FieldFlags {
    /// Numbers within this absolute distance of each other are equal.
    #[arg(long, value_name = "X", default_value_t = 0.0)]
    pub tolerance: f64,
    /// Do not compare this field (repeatable): `utime`, `certificate`, `position[2]`,
    /// `joint_angles[*][0]`; a path covers everything under it.
    #[arg(long = "ignore-field", value_name = "PATH")]
    pub ignore_field: Vec<String>,
}

impl FieldFlags {
    /// The comparison options these flags give, every channel compared but LCM's own.
    pub fn options(&self) -> anyhow::Result<DiffOptions> {
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            anyhow::bail!("--tolerance {} must be a finite number ≥ 0", self.tolerance);
        }
        let ignore = self
            .ignore_field
            .iter()
            .map(|p| FieldPath::parse(p).map_err(|e| anyhow::anyhow!("--ignore-field: {e}")))
            .collect::<anyhow::Result<_>>()?;
        Ok(DiffOptions { tolerance: self.tolerance, ignore, ..DiffOptions::default() })
    }
}

impl DiffArgs {
    fn options(&self) -> anyhow::Result<DiffOptions> {
        Ok(DiffOptions {
            channels: super::log_filter::ChannelFilter::new(&self.channel)?,
            all_channels: self.all_channels,
            ..self.fields.options()?
        })
    }
}

/// Reads both logs and compares them; `raw`: as recorded, else as session streams.
pub fn diff_files(
    a: &Path,
    b: &Path,
    opts: DiffOptions,
    lenient: bool,
    raw: bool,
) -> anyhow::Result<DiffReport> {
    let mut d = Differ::new(opts);
    for (path, side) in [(a, Side::A), (b, Side::B)] {
        let mut r = LogReader::open(path, lenient)?;
        let events: Vec<_> = r.read_all()?.into_iter().map(|(_, e)| e).collect();
        super::log_filter::warn_damage(r.path(), r.damage());
        let events =
            if raw { events } else { nodes::runtime::lockstep::repair::session_stream(events).events };
        for (i, e) in events.into_iter().enumerate() {
            d.push(side, i as u64, e);
        }
    }
    Ok(d.finish())
}

/// Runs the command; exits 1 itself when the logs differ (errors return, for exit status 2).
pub fn run(args: DiffArgs) -> anyhow::Result<()> {
    let opts = args.options()?;
    let report = diff_files(&args.a, &args.b, opts, args.lenient, args.raw)?;
    let text = if args.json {
        format!("{}\n", report_json(&report, &args.a, &args.b))
    } else {
        report_text(&report, &args.a, &args.b)
    };
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes()).and_then(|_| out.flush()).context("writing the report")?;
    if !report.identical {
        std::process::exit(1);
    }
    Ok(())
}

fn difference_json(d: &Difference) -> Value {
    json!({
        "index": d.index,
        "utime": d.utime,
        "field": d.field,
        "a": d.a,
        "b": d.b,
        "only_in": d.only_in.map(side_name),
        "fields_differing": d.fields_differing,
    })
}

fn side_name(s: Side) -> &'static str {
    match s {
        Side::A => "a",
        Side::B => "b",
    }
}

/// The `--json` object.
pub fn report_json(r: &DiffReport, a: &Path, b: &Path) -> Value {
    let channels: serde_json::Map<String, Value> = r
        .channels
        .iter()
        .map(|(c, d)| {
            let max: serde_json::Map<String, Value> = d
                .max_abs
                .iter()
                .map(|(f, m)| (f.clone(), json!({"value": m.value, "index": m.index, "field": m.field})))
                .collect();
            let v = json!({
                "a": d.a,
                "b": d.b,
                "differing": d.differing,
                "first_difference": d.first.as_ref().map(difference_json),
                "max_abs_diff": max,
            });
            (c.clone(), v)
        })
        .collect();
    let not_compared: serde_json::Map<String, Value> = r
        .not_compared
        .iter()
        .map(|(c, (why, na, nb))| (c.clone(), json!({"a": na, "b": nb, "why": excluded_text(*why)})))
        .collect();
    let first = r.first_divergence.as_ref().map(|(c, d)| {
        let mut v = difference_json(d);
        v["channel"] = json!(c);
        v
    });
    json!({
        "a": a.display().to_string(),
        "b": b.display().to_string(),
        "identical": r.identical,
        "channels": channels,
        "not_compared": not_compared,
        "first_divergence": first,
    })
}

fn excluded_text(e: Excluded) -> &'static str {
    match e {
        Excluded::Reserved => "reserved by LCM (--all-channels compares it)",
        Excluded::NotSelected => "not selected by --channel",
    }
}

/// A value for the table: compact JSON, cut to a readable length.
fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}…", s.chars().take(59).collect::<String>())
    } else {
        s
    }
}

/// A difference for the table: plain between 1e-4 and 1e6, else in scientific notation.
fn number(x: f64) -> String {
    if (1e-4..1e6).contains(&x) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

fn describe(d: &Difference) -> String {
    match &d.field {
        Some(f) => {
            let more = if d.fields_differing > 1 {
                format!(" (+{} more fields)", d.fields_differing - 1)
            } else {
                String::new()
            };
            format!("#{} utime {}: {f}: a {} b {}{more}", d.index, d.utime, short(&d.a), short(&d.b))
        }
        None => format!("#{} utime {}: only in {}", d.index, d.utime, d.only_in.map_or("?", side_name)),
    }
}

/// The human-readable report.
pub fn report_text(r: &DiffReport, a: &Path, b: &Path) -> String {
    let mut s = format!("a: {}\nb: {}\n", a.display(), b.display());
    let w = r.channels.keys().map(|c| c.len()).max().unwrap_or(7).max(7);
    s += &format!("{:<w$} {:>9} {:>9} {:>9}  first difference\n", "channel", "a", "b", "differing");
    for (c, d) in &r.channels {
        let first = d.first.as_ref().map_or("-".to_string(), describe);
        s += &format!("{c:<w$} {:>9} {:>9} {:>9}  {first}\n", d.a, d.b, d.differing);
    }
    for (c, (why, na, nb)) in &r.not_compared {
        s += &format!("not compared: {c} (a {na}, b {nb}): {}\n", excluded_text(*why));
    }
    let maxes: Vec<String> = r
        .channels
        .iter()
        .flat_map(|(c, d)| {
            d.max_abs
                .iter()
                .map(move |(f, m)| format!("  {c} {f}: {} (#{} {})", number(m.value), m.index, m.field))
        })
        .collect();
    if !maxes.is_empty() {
        s += "largest absolute differences:\n";
        for m in maxes {
            s += &m;
            s.push('\n');
        }
    }
    match &r.first_divergence {
        None => s += "identical\n",
        Some((c, d)) => s += &format!("first divergence: {c} {}\ndifferent\n", describe(d)),
    }
    s
}
