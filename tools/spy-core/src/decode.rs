//! Turning a payload into a typed JSON value, behind a trait so that the spy does not care
//! where type definitions come from.
//!
//! [`CompiledTypes`] decodes the types compiled into this build (`lcmtypes::decode_any`, by
//! fingerprint). Any `Fn(&[u8]) -> Decoded + Send` is a [`Decoder`] too, so a run-time type
//! database (types parsed from `.lcm` files) plugs in as a closure, and [`Layered`] puts one
//! decoder in front of another (the database first, the compiled types for what it lacks).
//!
//! ```
//! use lcmtypes::{cdsp, LcmMessage};
//! use spy_core::decode::{CompiledTypes, Decoded, Decoder};
//! let bytes = cdsp::SimClock::new(5, 1).encode().unwrap();
//! let Decoded::Message { type_name, value } = CompiledTypes.decode(&bytes) else { panic!() };
//! assert_eq!((type_name.as_str(), value["tick"].as_i64()), ("cdsp.sim_clock_t", Some(1)));
//! let unknown = [0x01, 0x23, 0x45, 0x67, 0x89, 0xab, 0xcd, 0xef, 0];
//! assert_eq!(CompiledTypes.decode(&unknown), Decoded::UnknownType { fingerprint: 0x0123456789abcdef });
//! ```

use serde_json::Value;

/// What a payload is.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// A message of a known type.
    Message { type_name: String, value: Value },
    /// A fingerprint of no known type.
    UnknownType { fingerprint: u64 },
    /// A known type whose bytes do not decode, or a payload too short for a fingerprint.
    Invalid { type_name: Option<String>, fingerprint: Option<u64>, error: String },
}

impl Decoded {
    pub fn is_message(&self) -> bool {
        matches!(self, Decoded::Message { .. })
    }

    /// What the type column shows.
    pub fn label(&self) -> TypeLabel {
        match self {
            Decoded::Message { type_name, .. } => TypeLabel::Known(type_name.clone()),
            Decoded::UnknownType { fingerprint } => TypeLabel::Unknown(*fingerprint),
            Decoded::Invalid { type_name: Some(t), .. } => TypeLabel::Known(t.clone()),
            Decoded::Invalid { fingerprint: Some(f), .. } => TypeLabel::Unknown(*f),
            Decoded::Invalid { .. } => TypeLabel::NoFingerprint,
        }
    }
}

/// A channel's type as far as the spy knows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TypeLabel {
    Known(String),
    /// Shown as `?? 0x<fingerprint>`, as lcm-spy does.
    Unknown(u64),
    /// Payload shorter than a fingerprint.
    NoFingerprint,
}

impl TypeLabel {
    /// The `"type"` of the JSON report: the type name, or the fingerprint in hex for an
    /// unknown type, or null.
    pub fn json(&self) -> Value {
        match self {
            TypeLabel::Known(t) => Value::String(t.clone()),
            TypeLabel::Unknown(f) => Value::String(format!("0x{f:016x}")),
            TypeLabel::NoFingerprint => Value::Null,
        }
    }
}

impl std::fmt::Display for TypeLabel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TypeLabel::Known(t) => f.write_str(t),
            TypeLabel::Unknown(fp) => write!(f, "?? 0x{fp:016x}"),
            TypeLabel::NoFingerprint => f.write_str("?? (under 8 bytes)"),
        }
    }
}

/// Something that decodes payloads.
pub trait Decoder: Send {
    fn decode(&self, payload: &[u8]) -> Decoded;
}

impl<F: Fn(&[u8]) -> Decoded + Send> Decoder for F {
    fn decode(&self, payload: &[u8]) -> Decoded {
        self(payload)
    }
}

/// The types compiled into this build (the `lcmtypes` crate).
#[derive(Debug, Clone, Copy, Default)]
pub struct CompiledTypes;

impl Decoder for CompiledTypes {
    fn decode(&self, payload: &[u8]) -> Decoded {
        let fingerprint = lcmtypes::wire::peek_fingerprint(payload).ok();
        match lcmtypes::decode_any(payload) {
            Ok((name, value)) => Decoded::Message { type_name: name.to_string(), value },
            Err(lcmtypes::DecodeError::UnknownFingerprint { found, .. }) => {
                Decoded::UnknownType { fingerprint: found }
            }
            Err(e) => Decoded::Invalid {
                type_name: fingerprint.and_then(lcmtypes::type_name_of).map(str::to_string),
                fingerprint,
                error: e.to_string(),
            },
        }
    }
}

/// `first`, and `then` for the payloads whose type `first` does not know.
pub struct Layered<A, B> {
    pub first: A,
    pub then: B,
}

impl<A: Decoder, B: Decoder> Decoder for Layered<A, B> {
    fn decode(&self, payload: &[u8]) -> Decoded {
        match self.first.decode(payload) {
            Decoded::UnknownType { .. } => self.then.decode(payload),
            known => known,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lcmtypes::{cdsp, LcmMessage};

    #[test]
    fn bad_bytes_of_a_known_type_name_the_type_and_the_problem() {
        let mut b = cdsp::Heartbeat { node: "x".into(), ..Default::default() }.encode().unwrap();
        b.truncate(b.len() - 3);
        let d = CompiledTypes.decode(&b);
        let Decoded::Invalid { type_name, fingerprint, error } = &d else { panic!("{d:?}") };
        assert_eq!(type_name.as_deref(), Some("cdsp.heartbeat_t"));
        assert_eq!(*fingerprint, Some(cdsp::Heartbeat::FINGERPRINT));
        assert!(error.contains("truncated"), "{error}");
        assert_eq!(d.label(), TypeLabel::Known("cdsp.heartbeat_t".into()));
        assert!(!d.is_message());
    }

    #[test]
    fn short_payloads_have_no_type() {
        let d = CompiledTypes.decode(&[1, 2, 3]);
        assert_eq!(d.label(), TypeLabel::NoFingerprint);
        assert_eq!(d.label().json(), Value::Null);
        assert_eq!(TypeLabel::Unknown(0xab).to_string(), "?? 0x00000000000000ab");
        assert_eq!(TypeLabel::Unknown(0xab).json(), "0x00000000000000ab");
    }

    #[test]
    fn a_closure_in_front_of_the_compiled_types_adds_a_type() {
        let extra = |p: &[u8]| {
            if p.starts_with(&[0xee; 8]) {
                Decoded::Message { type_name: "other.thing_t".into(), value: Value::from(p.len()) }
            } else {
                Decoded::UnknownType { fingerprint: lcmtypes::wire::peek_fingerprint(p).unwrap_or(0) }
            }
        };
        let d = Layered { first: extra, then: CompiledTypes };
        assert_eq!(d.decode(&[0xee; 9]).label(), TypeLabel::Known("other.thing_t".into()));
        let hb = cdsp::Heartbeat::default().encode().unwrap();
        assert_eq!(d.decode(&hb).label(), TypeLabel::Known("cdsp.heartbeat_t".into()));
        assert_eq!(d.decode(&[0xdd; 8]).label(), TypeLabel::Unknown(0xdddd_dddd_dddd_dddd));
    }
}
