//! This build's type catalog: the `.lcm` sources of every compiled type with their fingerprints,
//! as one `cdsp.type_catalog_t` message. Session logs carry it as their first event on
//! [`CHANNEL`] (`cdsp lab` publishes it before any node starts; the lockstep session recorder
//! writes it first), so a reader that lacks some of the types (an older or newer build, another
//! project's tool) can decode them from their definitions: `lcm-typedb`'s `TypeDb` does.
//!
//! No node subscribes to [`CHANNEL`], so the lockstep protocol never counts or waits for it.
//!
//! ```
//! use lcmtypes::LcmMessage;
//! let cat = lcmtypes::catalog::this_build(0);
//! let i = cat.type_names.iter().position(|n| n == "cdsp.joint_state_t").unwrap();
//! assert_eq!(cat.fingerprints[i] as u64, lcmtypes::cdsp::JointState::FINGERPRINT);
//! assert!(cat.file_names.iter().any(|f| f == "joint_state_t.lcm"));
//! ```

use crate::{all_types, cdsp, LcmMessage};

/// The channel a session's type catalog is published and logged on.
pub const CHANNEL: &str = "CDSP_TYPE_CATALOG";

include!(concat!(env!("OUT_DIR"), "/lcm_sources.rs"));

/// The catalog of this build's types, stamped `utime`.
pub fn this_build(utime: i64) -> cdsp::TypeCatalog {
    let types = all_types();
    cdsp::TypeCatalog {
        utime,
        build: format!("cdsp lcmtypes {}", env!("CARGO_PKG_VERSION")),
        num_files: LCM_SOURCES.len() as i32,
        file_names: LCM_SOURCES.iter().map(|(f, _)| f.to_string()).collect(),
        sources: LCM_SOURCES.iter().map(|(_, s)| s.to_string()).collect(),
        num_types: types.len() as i32,
        type_names: types.iter().map(|(n, _)| n.to_string()).collect(),
        fingerprints: types.iter().map(|(_, f)| *f as i64).collect(),
    }
}

/// [`this_build`] encoded, ready to publish or log.
pub fn this_build_bytes(utime: i64) -> Vec<u8> {
    // Cannot fail: the lengths match by construction, .lcm sources hold no NUL (lcmgen read them
    // as text) and the whole is a few tens of kB (the unit test encodes it).
    this_build(utime).encode().expect("this build's type catalog encodes")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_catalog_holds_every_type_and_file_and_round_trips() {
        let bytes = this_build_bytes(5);
        let cat = cdsp::TypeCatalog::decode(&bytes).unwrap();
        assert_eq!(cat.type_names.len(), all_types().len());
        assert!(cat.file_names.iter().any(|f| f == "type_catalog_t.lcm"), "it describes itself");
        assert!(cat.sources.iter().all(|s| s.contains("package cdsp;")));
        assert!(bytes.len() < 64 * 1024, "{} bytes: one udpm datagram", bytes.len());
        assert_eq!(cat.utime, 5);
    }
}
