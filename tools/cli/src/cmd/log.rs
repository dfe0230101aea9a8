//! `cdsp log …`: read LCM log files (as written by `lcm-logger` or our executors).
//!
//! `cdsp log cat FILE` prints every event as one JSON line
//! `{"utime":…,"channel":…,"type":"cdsp.joint_state_t","msg":{…}}`, decoding our types by
//! fingerprint; an event it cannot decode is printed with `"type":null` and an `"error"` instead
//! of stopping the listing. `cdsp log info FILE` summarises channels, types and the time span.
//! `cat` selects with `--channel REGEX`, `--from`/`--to`, `--trial N` ([`super::log_filter`]);
//! `cdsp log slice` writes such a selection as a new log ([`super::log_slice`]) and
//! `cdsp log diff A B` compares two logs ([`super::log_diff`]), `cdsp log merge` puts the logs of
//! several hosts on one timeline ([`super::log_merge`]). Every one of them reads through
//! [`super::log_read`], so a file that is not a complete log is an error naming the byte offset
//! where it stops making sense (exit status 2); `--lenient` reads what it can and warns.

use super::log_filter::{self, SelectArgs};
use super::log_read::LogReader;
use nodes::lcm::eventlog::LogEvent;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum LogCommand {
    /// Print every event as a JSON line (utime, channel, type, msg).
    Cat {
        /// The LCM log file.
        file: PathBuf,
        #[command(flatten)]
        select: SelectArgs,
        /// Print what can be read of a damaged log (the skipped byte ranges go to stderr).
        #[arg(long)]
        lenient: bool,
    },
    /// Per-channel counts, types and the time span of a log.
    Info {
        /// The LCM log file.
        file: PathBuf,
        /// Summarise what can be read of a damaged log (the skipped byte ranges go to stderr).
        #[arg(long)]
        lenient: bool,
    },
    /// Compare two logs channel by channel: exit 0 identical, 1 different, 2 on an error.
    Diff(super::log_diff::DiffArgs),
    /// Write a selection of a log (a trial, a time window, channels) as a new log.
    Slice(super::log_slice::SliceArgs),
    /// Merge the logs of several hosts onto one timeline (clock offsets from heartbeats).
    Merge(super::log_merge::MergeArgs),
}

/// One event as a JSON line; undecodable payloads are marked, never fatal.
pub fn event_json(ev: &LogEvent) -> String {
    let head =
        format!("{{\"utime\":{},\"channel\":{}", ev.timestamp, serde_json::Value::String(ev.channel.clone()));
    match lcmtypes::decode_any(&ev.data) {
        Ok((ty, msg)) => format!("{head},\"type\":\"{ty}\",\"msg\":{msg}}}"),
        Err(e) => format!(
            "{head},\"type\":null,\"size\":{},\"error\":{}}}",
            ev.data.len(),
            serde_json::Value::String(e.to_string())
        ),
    }
}

pub fn run(cmd: LogCommand) -> anyhow::Result<()> {
    match cmd {
        LogCommand::Cat { file, select, lenient } => {
            let sel = log_filter::prepare(&file, &select, lenient)?;
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            let damage = log_filter::scan(&file, &sel, lenient, |_, _, ev, keep| {
                // A closed downstream (e.g. `| head`) ends the listing.
                Ok(!keep || writeln!(out, "{}", event_json(&ev)).is_ok())
            })?;
            out.flush().ok();
            log_filter::warn_damage(&file, &damage);
            Ok(())
        }
        LogCommand::Diff(a) => super::log_diff::run(a),
        LogCommand::Slice(a) => super::log_slice::run(a),
        LogCommand::Merge(a) => super::log_merge::run(a),
        LogCommand::Info { file, lenient } => {
            let mut log = LogReader::open(&file, lenient)?;
            let mut per: BTreeMap<String, (u64, u64, BTreeMap<String, u64>)> = BTreeMap::new();
            let (mut first, mut last, mut n) = (i64::MAX, i64::MIN, 0u64);
            while let Some((_, ev)) = log.next_event()? {
                n += 1;
                first = first.min(ev.timestamp);
                last = last.max(ev.timestamp);
                let ty = lcmtypes::decode_any(&ev.data)
                    .map(|(t, _)| t.to_string())
                    .unwrap_or_else(|_| "(undecodable)".into());
                let e = per.entry(ev.channel).or_default();
                e.0 += 1;
                e.1 += ev.data.len() as u64;
                *e.2.entry(ty).or_default() += 1;
            }
            log_filter::warn_damage(&file, log.damage());
            if n == 0 {
                println!("{}: no events", file.display());
                return Ok(());
            }
            println!("{}: {} events over {:.3} s", file.display(), n, (last - first) as f64 / 1e6);
            println!("{:<28} {:>8} {:>12}  types", "channel", "events", "bytes");
            for (ch, (count, bytes, types)) in per {
                let t: Vec<String> = types.into_iter().map(|(t, c)| format!("{t}×{c}")).collect();
                println!("{ch:<28} {count:>8} {bytes:>12}  {}", t.join(", "));
            }
            Ok(())
        }
    }
}
