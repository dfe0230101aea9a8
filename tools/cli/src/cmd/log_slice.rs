//! `cdsp log slice LOG OUT`: writes the events `cdsp log cat` would print with the same selection
//! flags (`--trial`, `--from`/`--to`, `--channel`, see [`super::log_filter`]) as a new LCM log,
//! timestamps kept (LCM renumbers the events from 0).
//!
//! A window cut out of a session loses what came before it, so events *before* the window on the
//! channels of [`carried_over`] are written too, first, whatever `--channel` says:
//! `--no-carry-over` leaves them out. Without selection flags a slice is a checked copy, and with
//! `--lenient` a repaired one (the readable events of a damaged log). The output is written to
//! `OUT.partial` and renamed when complete, so a failed slice leaves no half-written log.
//!
//! ```text
//! $ cdsp log slice session.lcmlog trial49.lcmlog --trial 49 --task wire-insertion
//! ```

use super::log_filter::{self, SelectArgs};
use anyhow::Context as _;
use nodes::lab::registry as ch;
use nodes::lcm::eventlog::EventLog;
use std::path::PathBuf;

/// Whether the events on `channel` from before a slice's window are carried into it: what a
/// reader of the window needs from earlier in the session. The session's descriptions (the
/// registry's channels sent once at start: the type catalog, every node's `CONFIG_<NODE>`; and
/// channels named `*_TYPES`, `*_CONFIG` by the same convention elsewhere) and the state a node
/// replaying the window needs (the models the generator drives with): `cdsp replay` rebuilds a
/// node from its configuration, so a slice must keep it.
pub fn carried_over(channel: &str) -> bool {
    let at_start = ch::CHANNELS.iter().any(|c| c.name == channel && matches!(c.rate, ch::Rate::AtStart));
    at_start
        || channel == ch::POSE_MODEL.name()
        || channel == lcmtypes::catalog::CHANNEL
        || channel.ends_with("_TYPES")
        || channel.ends_with("_CONFIG")
}

/// `cdsp log slice` flags.
#[derive(clap::Args, Debug)]
pub struct SliceArgs {
    /// The LCM log to cut.
    pub file: PathBuf,
    /// The new log (must not be FILE).
    pub out: PathBuf,
    #[command(flatten)]
    pub select: SelectArgs,
    /// Do not carry the session's descriptions and models from before the window into the slice.
    #[arg(long)]
    pub no_carry_over: bool,
    /// Slice what can be read of a damaged log (the skipped byte ranges go to stderr).
    #[arg(long)]
    pub lenient: bool,
}

/// Writes the slice; prints how many events it holds.
pub fn run(a: SliceArgs) -> anyhow::Result<()> {
    if let (Ok(i), Ok(o)) = (a.file.canonicalize(), a.out.canonicalize()) {
        anyhow::ensure!(i != o, "{}: the slice would overwrite the log it reads", a.out.display());
    }
    let sel = log_filter::prepare(&a.file, &a.select, a.lenient)?;
    let partial = PathBuf::from(format!("{}.partial", a.out.display()));
    let mut w = EventLog::create(&partial)?;
    let (mut kept, mut carried) = (0u64, 0u64);
    let res = log_filter::scan(&a.file, &sel, a.lenient, |index, t, ev, keep| {
        let carry = !keep && !a.no_carry_over && carried_over(&ev.channel) && sel.before_window(index, t);
        if keep || carry {
            w.write(&ev)?;
            kept += keep as u64;
            carried += carry as u64;
        }
        Ok(true)
    });
    drop(w);
    let damage = match res {
        Ok(d) => d,
        Err(e) => {
            let _ = std::fs::remove_file(&partial);
            return Err(e);
        }
    };
    log_filter::warn_damage(&a.file, &damage);
    std::fs::rename(&partial, &a.out)
        .with_context(|| format!("renaming {} to {}", partial.display(), a.out.display()))?;
    println!(
        "{}: {} events ({kept} selected, {carried} carried over from before the window)",
        a.out.display(),
        kept + carried
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptions_and_models_are_carried_streams_are_not() {
        assert!(carried_over("POSE_MODEL"));
        assert!(carried_over("DRIVER_CONFIG") && carried_over("SESSION_TYPES"));
        assert!(carried_over("CONFIG_POSE_GENERATOR") && carried_over("CONFIG_BAXTER_DRIVER"));
        for c in ["POSE_COMMAND", "JOINT_STATE", "SIM_CLOCK", "PLAN_REQUEST", "CONFIG", "HEARTBEAT_TRAINER"] {
            assert!(!carried_over(c), "{c}");
        }
    }
}
