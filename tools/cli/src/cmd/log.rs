//! `cdsp log …`: read LCM log files (as written by `lcm-logger` or our executors).
//!
//! `cdsp log cat FILE` prints every event as one JSON line
//! `{"utime":…,"channel":…,"type":"cdsp.joint_state_t","msg":{…}}`, decoding our types by
//! fingerprint; an event it cannot decode is printed with `"type":null` and an `"error"` instead
//! of stopping the listing. `cdsp log info FILE` summarises channels, types and the time span.

use anyhow::Context as _;
use nodes::lcm::eventlog::{EventLog, LogEvent};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum LogCommand {
    /// Print every event as a JSON line (utime, channel, type, msg).
    Cat {
        /// The LCM log file.
        file: PathBuf,
        /// Only events on this channel (exact name; repeatable).
        #[arg(long)]
        channel: Vec<String>,
    },
    /// Per-channel counts, types and the time span of a log.
    Info {
        /// The LCM log file.
        file: PathBuf,
    },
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
        LogCommand::Cat { file, channel } => {
            let mut log = EventLog::open(&file)?;
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            while let Some(ev) = log.read_next()? {
                if !channel.is_empty() && !channel.contains(&ev.channel) {
                    continue;
                }
                if writeln!(out, "{}", event_json(&ev)).is_err() {
                    return Ok(()); // downstream closed (e.g. `| head`)
                }
            }
            out.flush().ok();
            Ok(())
        }
        LogCommand::Info { file } => {
            let mut log = EventLog::open(&file)?;
            let mut per: BTreeMap<String, (u64, u64, BTreeMap<String, u64>)> = BTreeMap::new();
            let (mut first, mut last, mut n) = (i64::MAX, i64::MIN, 0u64);
            while let Some(ev) = log.read_next().with_context(|| format!("reading {}", file.display()))? {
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
