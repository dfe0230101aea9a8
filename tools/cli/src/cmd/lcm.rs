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
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
