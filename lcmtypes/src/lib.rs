//! The CDSP stack's LCM message types: package `cdsp`, defined in `lcmtypes/lcm/*.lcm` and
//! generated at build time by our own generator (`lcmgen`), wire-compatible with lcm-gen
//! (same fingerprints, same bytes; the integration tests prove it against lcm-gen's output).
//!
//! Every type is a plain Rust struct in module [`cdsp`] named after its LCM name without `_t`
//! in CamelCase (`cdsp.joint_state_t` → [`cdsp::JointState`]), with public fields named as in
//! the `.lcm` file, `[T; N]` for fixed and `Vec<T>` for variable dimensions, the LCM constants
//! as associated constants ([`cdsp::JointCommand::POSITION`]), and an implementation of
//! [`LcmMessage`]. [`decode_any`] decodes any of them by fingerprint (for logs and spies),
//! [`all_types`] lists them, and [`catalog`] describes them (their `.lcm` sources) for the
//! logs this build writes.
//!
//! ```
//! use lcmtypes::{cdsp, LcmMessage};
//! let msg = cdsp::SimClock::new(1_000_000, 100);
//! let bytes = msg.encode().unwrap();
//! assert_eq!(&bytes[..8], &cdsp::SimClock::FINGERPRINT.to_be_bytes());
//! assert_eq!(cdsp::SimClock::decode(&bytes).unwrap(), msg);
//! let (name, json) = lcmtypes::decode_any(&bytes).unwrap();
//! assert_eq!(name, "cdsp.sim_clock_t");
//! assert_eq!(json["tick"], 100);
//! ```
//!
//! Decoding is defensive: hostile bytes (truncated, wrong fingerprint, negative or huge lengths,
//! bad UTF-8, a string without its NUL, trailing bytes, over 2^28 bytes) give a [`DecodeError`]
//! naming the type and field; nothing panics and no allocation exceeds what the input can hold
//! (elements that encode to no byte, such as the rows of an array whose inner dimension is 0,
//! are valid and limited per message instead: see [`wire`]).

pub mod catalog;
mod error;
pub mod wire;

pub use error::{DecodeError, EncodeError, FieldProblem, MAX_MESSAGE_SIZE};

/// A generated LCM message type.
pub trait LcmMessage: Sized + Clone + PartialEq + std::fmt::Debug + Default {
    /// The LCM type name, `package.type_t`.
    const TYPE_NAME: &'static str;
    /// The full fingerprint (nested types included), as lcm-gen computes it.
    const FINGERPRINT: u64;

    /// Writes the fields without the fingerprint (how a nested member is encoded).
    fn encode_body(&self, w: &mut wire::Writer) -> Result<(), EncodeError>;
    /// Reads the fields without the fingerprint.
    fn decode_body(r: &mut wire::Reader<'_>) -> Result<Self, DecodeError>;
    /// JSON of the fields: keys are the LCM field names, nested types objects, arrays lists,
    /// byte arrays lists of integers, booleans booleans; non-finite floats `null`.
    fn to_json(&self) -> serde_json::Value;
    /// The inverse of [`LcmMessage::to_json`]: every field required, unknown keys refused.
    fn from_json(v: &serde_json::Value) -> Result<Self, EncodeError>;

    /// The message as LCM sends it: the 8-byte big-endian fingerprint, then the fields.
    /// Fails if a variable array's length member disagrees with its `Vec`, a string holds a
    /// NUL byte, or the message would exceed 2^28 bytes.
    fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        let mut w = wire::Writer::new();
        w.u64(Self::FINGERPRINT);
        self.encode_body(&mut w)?;
        if w.len() > MAX_MESSAGE_SIZE {
            return Err(EncodeError::TooLarge { len: w.len() });
        }
        Ok(w.into_bytes())
    }

    /// Decodes a whole message (fingerprint first; trailing bytes are refused).
    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let found = wire::peek_fingerprint(bytes)?;
        if found != Self::FINGERPRINT {
            return Err(DecodeError::WrongFingerprint {
                type_name: Self::TYPE_NAME,
                expected: Self::FINGERPRINT,
                found,
            });
        }
        let mut r = wire::Reader::new(bytes);
        r.u64().map_err(|p| DecodeError::field(Self::TYPE_NAME, "(fingerprint)", p))?;
        let v = Self::decode_body(&mut r)?;
        if r.remaining() != 0 {
            return Err(DecodeError::TrailingBytes { type_name: Self::TYPE_NAME, extra: r.remaining() });
        }
        Ok(v)
    }
}

include!(concat!(env!("OUT_DIR"), "/lcmtypes_generated.rs"));

impl cdsp::SimClock {
    /// A clock at `utime`, `tick` with no channel counts (warm-up and end ticks, tests).
    pub fn new(utime: i64, tick: i64) -> Self {
        Self { utime, tick, num_channels: 0, channels: Vec::new(), counts: Vec::new(), lasts: Vec::new() }
    }
}

/// Types generated from `tests/fixtures/lcm` (LCM's tutorial `exlcm.example_t`, a type with every
/// primitive and dimension kind, cross-package and recursive types) for the cross-checks.
#[cfg(feature = "test-fixtures")]
pub mod fixtures {
    include!(concat!(env!("OUT_DIR"), "/lcmtypes_fixtures.rs"));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registry_is_sorted_unique_and_matches_the_types() {
        let all = all_types();
        assert!(all.len() >= 18);
        assert!(all.windows(2).all(|w| w[0].0 < w[1].0), "sorted by name");
        let mut fps: Vec<u64> = all.iter().map(|(_, f)| *f).collect();
        fps.sort();
        fps.dedup();
        assert_eq!(fps.len(), all.len(), "fingerprints are unique");
        assert_eq!(type_name_of(cdsp::PoseModel::FINGERPRINT), Some("cdsp.pose_model_t"));
        assert_eq!(type_name_of(0), None);
        for (name, fp) in all {
            let bytes = encode_json(name, &default_json(name)).unwrap();
            assert_eq!(&bytes[..8], &fp.to_be_bytes(), "{name}");
            assert_eq!(decode_any(&bytes).unwrap(), (*name, default_json(name)));
        }
    }

    fn default_json(name: &str) -> serde_json::Value {
        macro_rules! d {
            ($($t:ty),*) => {
                $(if name == <$t>::TYPE_NAME { return <$t>::default().to_json(); })*
            };
        }
        use cdsp::*;
        d!(
            Certificate,
            DemoControl,
            DeliveryAck,
            Demonstration,
            EStop,
            EndpointState,
            Gmm,
            Heartbeat,
            JointCommand,
            JointState,
            NodeConfig,
            PlanRequest,
            PlanStatus,
            PoseCommand,
            PoseModel,
            SimAck,
            SimClock,
            SimNack,
            SimRepair,
            TeachGuide,
            TrainRequest,
            TrainStatus,
            TypeCatalog
        );
        panic!("no default for {name}")
    }

    #[test]
    fn constants_and_layout_follow_the_lcm_files() {
        assert_eq!(cdsp::JointCommand::POSITION, 1);
        assert_eq!(cdsp::JointCommand::RAW_POSITION, 4);
        assert_eq!(cdsp::DemoControl::DISCARD, 3);
        assert_eq!(cdsp::PlanStatus::CONVERGED, 2);
        let e = cdsp::EndpointState { orientation: [1.0, 0.0, 0.0, 0.0], ..Default::default() };
        // fingerprint, utime, arm (4 + NUL), 3 + 4 + 3 + 3 doubles, out_of_reach
        assert_eq!(e.encode().unwrap().len(), 8 + 8 + 5 + 13 * 8 + 1);
        let pm = cdsp::PoseModel::default();
        assert_eq!(pm.m_p, [[0.0; 3]; 3]);
    }
}
