//! `cdsp lcm …`: the LCM message types.
//!
//! `cdsp lcm types` prints one line per type, `package.type 0x<16 hex digits>`, sorted by name.
//! By default it lists the types compiled into this binary (the `lcmtypes` registry, generated
//! from `lcmtypes/lcm/*.lcm` at build time), so it works anywhere the binary is copied. With
//! `--lcm-dir DIR` (or `CDSP_LCM_DIR`) it parses the `.lcm` files under DIR at run time with
//! lcmgen instead, e.g. to check files edited since the build:
//!
//! ```text
//! $ cdsp lcm types
//! cdsp.certificate_t 0x…
//! $ cdsp lcm types --lcm-dir lcmtypes/lcm
//! ```
//!
//! `cdsp lcm channels` prints the channel registry (`nodes::lab::registry`): every channel of a
//! lab session with its type, publishers, subscribers, rate and delivery class, as a table, or
//! with `--json` as one JSON array.

use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum LcmCommand {
    /// List every LCM type with its fingerprint: `package.type 0x<16 hex digits>`, sorted.
    Types {
        /// Parse the .lcm files under this directory (recursively) instead of listing the types
        /// compiled into this binary [env: CDSP_LCM_DIR].
        #[arg(long)]
        lcm_dir: Option<PathBuf>,
    },
    /// The channel registry: every lab channel, its type, who publishes and subscribes, its rate
    /// and delivery class.
    Channels {
        /// One JSON array instead of the table.
        #[arg(long)]
        json: bool,
    },
}

/// The table `cdsp lcm channels` prints: one row per channel, columns padded.
pub fn channel_table() -> String {
    use nodes::lab::registry::{Bus, Delivery, CHANNELS};
    let list = |p: &[nodes::lab::registry::Party]| {
        if p.is_empty() {
            "-".to_string()
        } else {
            p.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",")
        }
    };
    let mut rows = vec![["CHANNEL", "TYPE", "FROM", "TO", "DELIVERY", "RATE"].map(String::from)];
    for c in CHANNELS {
        let delivery = match c.delivery {
            Delivery::Reliable => "reliable",
            Delivery::Stream => "stream",
        };
        let name = if c.bus == Bus::Acks { format!("{} (ack URL)", c.name) } else { c.name.to_string() };
        rows.push([
            name,
            c.type_name.to_string(),
            list(c.publishers),
            list(c.subscribers),
            delivery.to_string(),
            c.rate.to_string(),
        ]);
    }
    let widths: Vec<usize> =
        (0..6).map(|i| rows.iter().map(|r| r[i].chars().count()).max().unwrap_or(0)).collect();
    let mut out = String::new();
    for r in &rows {
        let cells: Vec<String> = r.iter().zip(&widths).map(|(c, w)| format!("{c:<w$}")).collect();
        out += cells.join("  ").trim_end();
        out.push('\n');
    }
    out
}

/// The lines `cdsp lcm types` prints.
pub fn type_lines(lcm_dir: Option<&std::path::Path>) -> anyhow::Result<Vec<String>> {
    let mut list: Vec<(String, u64)> = match lcm_dir {
        None => lcmtypes::all_types().iter().map(|(n, f)| (n.to_string(), *f)).collect(),
        Some(dir) => lcmgen::TypeSet::load_dirs(&[dir])?.list(),
    };
    list.sort();
    Ok(list.into_iter().map(|(n, f)| format!("{n} 0x{f:016x}")).collect())
}

pub fn run(c: LcmCommand) -> anyhow::Result<()> {
    match c {
        LcmCommand::Types { lcm_dir } => {
            let lcm_dir = lcm_dir.or_else(|| std::env::var_os("CDSP_LCM_DIR").map(PathBuf::from));
            for line in type_lines(lcm_dir.as_deref())? {
                println!("{line}");
            }
            Ok(())
        }
        LcmCommand::Channels { json } => {
            if json {
                println!("{}", serde_json::to_string_pretty(&nodes::lab::registry::to_json())?);
            } else {
                print!("{}", channel_table());
            }
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_channel_table_lists_every_registry_channel_with_its_type() {
        let t = channel_table();
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), nodes::lab::registry::CHANNELS.len() + 1);
        assert!(lines[0].starts_with("CHANNEL"));
        let pose = lines.iter().find(|l| l.starts_with("POSE_COMMAND ")).unwrap();
        assert!(
            pose.contains("cdsp.pose_command_t")
                && pose.contains("pose_generator")
                && pose.contains("stream")
        );
        assert!(lines.iter().any(|l| l.starts_with("SIM_ACK (ack URL)")));
    }

    #[test]
    fn compiled_and_run_time_lists_agree() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../lcmtypes/lcm");
        let compiled = type_lines(None).unwrap();
        assert_eq!(compiled, type_lines(Some(&dir)).unwrap());
        assert!(
            compiled
                .iter()
                .any(|l| l.starts_with("cdsp.joint_state_t 0x")
                    && l.len() == "cdsp.joint_state_t 0x".len() + 16)
        );
        let mut sorted = compiled.clone();
        sorted.sort();
        assert_eq!(compiled, sorted);
    }
}
