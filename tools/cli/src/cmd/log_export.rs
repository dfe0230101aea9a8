//! `cdsp log export LOG --mcap OUT.mcap`: an LCM log as an MCAP file that Foxglove, Lichtblick
//! and PlotJuggler open (MCAP has no LCM profile; JSON with a JSON Schema per type is what
//! they all read).
//!
//! Every decodable event becomes one message: topic = the LCM channel, `json` encoding, the
//! JSON of `cdsp log cat`'s `msg`, log and publish time = the event's timestamp (µs → ns), the
//! sequence its index on its channel. Each (channel, type) pair is one MCAP channel, whose
//! schema (`jsonschema`, named after the LCM type) comes from the type's definition, with the
//! LCM type, fingerprint and where its definition came from in the channel's metadata.
//! Undecodable events are not exported; the summary counts them per channel.
//!
//! ```text
//! $ cdsp log export out/lab/session.lcmlog --mcap out/lab/session.mcap
//! cdsp log export: wrote out/lab/session.mcap: 81234 messages on 21 channels with 16 schemas
//! ```

use super::log::LogDecoder;
use anyhow::{bail, Context as _};
use nodes::lcm::eventlog::EventLog;
use std::collections::BTreeMap;
use std::path::Path;

/// What an export wrote.
#[derive(Debug, Default)]
pub struct ExportSummary {
    pub messages: u64,
    pub channels: usize,
    pub schemas: usize,
    /// Per LCM channel: events not exported, and the first one's error.
    pub undecodable: BTreeMap<String, (u64, String)>,
}

/// Writes every decodable event of `file` (on `channels`, or all if empty) into `out`.
pub fn export_mcap(
    file: &Path,
    out: &Path,
    mut dec: LogDecoder,
    channels: &[String],
) -> anyhow::Result<ExportSummary> {
    let mut log = EventLog::open(file)?;
    let sink = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?,
    );
    let opts = mcap::WriteOptions::new().profile("").library(format!("cdsp {}", env!("CARGO_PKG_VERSION")));
    let mut w = mcap::Writer::with_options(sink, opts).context("starting the MCAP file")?;
    let mut schemas: BTreeMap<u64, u16> = BTreeMap::new();
    // (channel, fingerprint) -> (MCAP channel id, messages so far)
    let mut mcap_channels: BTreeMap<(String, u64), (u16, u32)> = BTreeMap::new();
    let mut s = ExportSummary::default();
    while let Some(ev) = log.read_next().with_context(|| format!("reading {}", file.display()))? {
        if !channels.is_empty() && !channels.contains(&ev.channel) {
            dec.learn(&ev);
            continue;
        }
        let d = match dec.decode(&ev) {
            Ok(d) => d,
            Err(e) => {
                let u = s.undecodable.entry(ev.channel.clone()).or_insert_with(|| (0, e.to_string()));
                u.0 += 1;
                continue;
            }
        };
        let Ok(time) = u64::try_from(ev.timestamp) else {
            bail!(
                "{}: event {} on {} has a negative timestamp ({} µs), which MCAP cannot hold",
                file.display(),
                ev.eventnum,
                ev.channel,
                ev.timestamp
            );
        };
        let schema_id = match schemas.get(&d.fingerprint) {
            Some(id) => *id,
            None => {
                let schema = dec
                    .db()
                    .json_schema(d.fingerprint)
                    .with_context(|| format!("no definition of {} to write its schema from", d.type_name))?;
                let id = w.add_schema(&d.type_name, "jsonschema", &serde_json::to_vec(&schema)?)?;
                schemas.insert(d.fingerprint, id);
                id
            }
        };
        let key = (ev.channel.clone(), d.fingerprint);
        if !mcap_channels.contains_key(&key) {
            let origin = match d.origin {
                lcm_typedb::Origin::Compiled => "compiled",
                lcm_typedb::Origin::Dir => "dir",
                lcm_typedb::Origin::Catalog => "catalog",
            };
            let meta = BTreeMap::from([
                ("lcm_type".to_string(), d.type_name.clone()),
                ("lcm_fingerprint".to_string(), format!("0x{:016x}", d.fingerprint)),
                ("lcm_definition".to_string(), origin.to_string()),
            ]);
            let id = w.add_channel(schema_id, &ev.channel, "json", &meta)?;
            mcap_channels.insert(key.clone(), (id, 0));
        }
        let (id, seq) = mcap_channels.get_mut(&key).expect("inserted above");
        let header = mcap::records::MessageHeader {
            channel_id: *id,
            sequence: *seq,
            log_time: time.saturating_mul(1000),
            publish_time: time.saturating_mul(1000),
        };
        *seq = seq.wrapping_add(1);
        w.write_to_known_channel(&header, &serde_json::to_vec(&d.value)?)
            .with_context(|| format!("writing {}", out.display()))?;
        s.messages += 1;
    }
    w.finish().with_context(|| format!("finishing {}", out.display()))?;
    s.channels = mcap_channels.len();
    s.schemas = schemas.len();
    Ok(s)
}
