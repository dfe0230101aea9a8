//! `cdsp log …`: read LCM log files (as written by `lcm-logger` or our executors).
//!
//! `cdsp log cat FILE` prints every event as one JSON line
//! `{"utime":…,"channel":…,"type":"cdsp.joint_state_t","msg":{…}}`; an event it cannot decode
//! is printed with `"type":null` and an `"error"` instead of stopping the listing.
//! `cdsp log info FILE` summarises channels, types and the time span. `cdsp log export FILE
//! --mcap OUT` writes an MCAP file (`log_export`). `cat` selects with `--channel REGEX`,
//! `--from`/`--to`, `--trial N` ([`super::log_filter`]); `cdsp log slice` writes such a selection
//! as a new log ([`super::log_slice`]), `cdsp log diff A B` compares two logs
//! ([`super::log_diff`]) and `cdsp log merge` puts the logs of several hosts on one timeline
//! ([`super::log_merge`]). `cat`, `info`, `slice` and `diff` read through [`super::log_read`], so a
//! file that is not a complete log is an error naming the byte offset where it stops making sense
//! (exit status 2); `--lenient` reads what it can and warns.
//!
//! Types are resolved by fingerprint in a `lcm_typedb::TypeDb`: the `.lcm` files under each
//! `--types DIR` first (they add types and override compiled ones), then the types compiled
//! into this binary, then the type catalogs the log carries itself (an event on
//! `CDSP_TYPE_CATALOG`, which `cdsp lab` and the session recorder put first): a log of an older
//! or newer build, or of another project, decodes without its `.lcm` files at hand. A message
//! decoded from a directory's or a catalog's definition says so in `"definition"`.
//!
//! ```text
//! $ cdsp log cat session.lcmlog --channel HEARTBEAT_TRAINER | head -1
//! {"utime":…,"channel":"HEARTBEAT_TRAINER","type":"cdsp.heartbeat_t","msg":{…}}
//! $ cdsp log cat other.lcmlog --types ../other/lcmtypes
//! ```

use super::log_filter::{self, SelectArgs};
use super::log_read::LogReader;
use anyhow::Context as _;
use lcm_typedb::{Decoded, Origin, TypeDb};
use nodes::lcm::eventlog::LogEvent;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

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
        /// Also decode the types defined by the .lcm files under DIR (recursively; repeatable,
        /// all taken as one set); they override compiled types of the same fingerprint.
        #[arg(long, value_name = "DIR")]
        types: Vec<PathBuf>,
    },
    /// Per-channel counts, types and the time span of a log.
    Info {
        /// The LCM log file.
        file: PathBuf,
        /// Summarise what can be read of a damaged log (the skipped byte ranges go to stderr).
        #[arg(long)]
        lenient: bool,
        /// Also decode the types defined by the .lcm files under DIR (see `cat`).
        #[arg(long, value_name = "DIR")]
        types: Vec<PathBuf>,
    },
    /// Convert a log into another format (MCAP: one JSON-schema channel per LCM channel and type).
    Export {
        /// The LCM log file.
        file: PathBuf,
        /// Write an MCAP file here (Foxglove, Lichtblick, PlotJuggler open it).
        #[arg(long, value_name = "OUT.mcap")]
        mcap: PathBuf,
        /// Only events on this channel (exact name; repeatable).
        #[arg(long)]
        channel: Vec<String>,
        /// Also decode the types defined by the .lcm files under DIR (see `cat`).
        #[arg(long, value_name = "DIR")]
        types: Vec<PathBuf>,
    },
    /// Compare two logs channel by channel: exit 0 identical, 1 different, 2 on an error.
    Diff(super::log_diff::DiffArgs),
    /// Write a selection of a log (a trial, a time window, channels) as a new log.
    Slice(super::log_slice::SliceArgs),
    /// Merge the logs of several hosts onto one timeline (clock offsets from heartbeats).
    Merge(super::log_merge::MergeArgs),
}

/// The type database of `--types DIR...` over the compiled types.
pub fn type_db(dirs: &[PathBuf]) -> anyhow::Result<TypeDb> {
    if dirs.is_empty() {
        return Ok(TypeDb::compiled());
    }
    let refs: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
    let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    TypeDb::load_dirs(&refs).with_context(|| format!("loading the LCM types under {}", names.join(", ")))
}

/// Decodes a log's events in order, learning the type catalogs it carries on the way.
pub struct LogDecoder {
    db: TypeDb,
    file: String,
}

impl LogDecoder {
    pub fn new(db: TypeDb, file: &Path) -> LogDecoder {
        LogDecoder { db, file: file.display().to_string() }
    }

    pub fn db(&self) -> &TypeDb {
        &self.db
    }

    /// Adds the definitions of `ev` if it is a type catalog (a broken one is reported on
    /// stderr and otherwise ignored: the events are still listed).
    pub fn learn(&mut self, ev: &LogEvent) {
        if TypeDb::is_catalog(&ev.data) {
            let label = format!("{} (event {}, {})", self.file, ev.eventnum, ev.channel);
            if let Err(e) = self.db.add_catalog_bytes(&ev.data, &label) {
                eprintln!("cdsp log: ignoring a type catalog: {e}");
            }
        }
    }

    /// Decodes one event, after [`LogDecoder::learn`].
    pub fn decode(&mut self, ev: &LogEvent) -> Result<Decoded, lcm_typedb::DecodeError> {
        self.learn(ev);
        self.db.decode(&ev.data)
    }
}

/// One event as a JSON line; undecodable payloads are marked, never fatal.
pub fn event_json(ev: &LogEvent, decoded: &Result<Decoded, lcm_typedb::DecodeError>) -> String {
    let head =
        format!("{{\"utime\":{},\"channel\":{}", ev.timestamp, serde_json::Value::String(ev.channel.clone()));
    match decoded {
        Ok(d) => {
            let definition = match d.origin {
                Origin::Compiled => String::new(),
                Origin::Dir => ",\"definition\":\"dir\"".into(),
                Origin::Catalog => ",\"definition\":\"catalog\"".into(),
            };
            format!(
                "{head},\"type\":{}{definition},\"msg\":{}}}",
                serde_json::Value::String(d.type_name.clone()),
                d.value
            )
        }
        Err(e) => format!(
            "{head},\"type\":null,\"size\":{},\"error\":{}}}",
            ev.data.len(),
            serde_json::Value::String(e.to_string())
        ),
    }
}

pub fn run(cmd: LogCommand) -> anyhow::Result<()> {
    match cmd {
        LogCommand::Cat { file, select, lenient, types } => {
            let mut dec = LogDecoder::new(type_db(&types)?, &file);
            let sel = log_filter::prepare(&file, &select, lenient)?;
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            let damage = log_filter::scan(&file, &sel, lenient, |_, _, ev, keep| {
                if !keep {
                    dec.learn(&ev); // a catalog counts whatever the selection says
                    return Ok(true);
                }
                // A closed downstream (e.g. `| head`) ends the listing.
                Ok(writeln!(out, "{}", event_json(&ev, &dec.decode(&ev))).is_ok())
            })?;
            out.flush().ok();
            log_filter::warn_damage(&file, &damage);
            Ok(())
        }
        LogCommand::Diff(a) => super::log_diff::run(a),
        LogCommand::Slice(a) => super::log_slice::run(a),
        LogCommand::Merge(a) => super::log_merge::run(a),
        LogCommand::Info { file, lenient, types } => {
            let mut dec = LogDecoder::new(type_db(&types)?, &file);
            let mut log = LogReader::open(&file, lenient)?;
            let mut per: BTreeMap<String, (u64, u64, BTreeMap<String, u64>)> = BTreeMap::new();
            let (mut first, mut last, mut n) = (i64::MAX, i64::MIN, 0u64);
            while let Some((_, ev)) = log.next_event()? {
                n += 1;
                first = first.min(ev.timestamp);
                last = last.max(ev.timestamp);
                let ty = match dec.decode(&ev) {
                    Ok(d) if d.origin == Origin::Compiled => d.type_name,
                    Ok(d) => format!(
                        "{} ({})",
                        d.type_name,
                        if d.origin == Origin::Dir { "dir" } else { "catalog" }
                    ),
                    Err(_) => "(undecodable)".into(),
                };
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
        LogCommand::Export { file, mcap, channel, types } => {
            let dec = LogDecoder::new(type_db(&types)?, &file);
            let s = super::log_export::export_mcap(&file, &mcap, dec, &channel)?;
            eprintln!(
                "cdsp log export: wrote {}: {} messages on {} channels with {} schemas",
                mcap.display(),
                s.messages,
                s.channels,
                s.schemas
            );
            for (ch, (count, error)) in &s.undecodable {
                eprintln!("cdsp log export: {count} events on {ch} not exported (undecodable: {error})");
            }
            Ok(())
        }
    }
}
