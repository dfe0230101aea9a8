//! Errors of encoding and decoding LCM messages.

/// The largest message LCM carries (2^28 bytes), for encoding and decoding alike.
pub const MAX_MESSAGE_SIZE: usize = 1 << 28;

/// Why a message could not be decoded. Decoding never panics and never allocates more than the
/// remaining input can hold.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("message of {len} bytes is over LCM's maximum of 268435456 bytes (2^28)")]
    TooLarge { len: usize },
    #[error("message of {len} bytes is too short to hold the 8-byte fingerprint")]
    TooShort { len: usize },
    #[error("fingerprint 0x{found:016x} is not {type_name}'s (0x{expected:016x}): another type on this channel, or another version of its .lcm file")]
    WrongFingerprint { type_name: &'static str, expected: u64, found: u64 },
    #[error(
        "fingerprint 0x{found:016x} is none of the {known} LCM types of this build (see `cdsp lcm types`)"
    )]
    UnknownFingerprint { found: u64, known: usize },
    #[error("{type_name}.{field}: {problem}")]
    Field { type_name: &'static str, field: String, problem: FieldProblem },
    #[error("{type_name}: {extra} bytes left over after the message (a different type with the same fingerprint, or corrupted data)")]
    TrailingBytes { type_name: &'static str, extra: usize },
}

/// What was wrong with one field's bytes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FieldProblem {
    #[error("truncated: needs {needed} bytes at offset {offset}, only {remaining} left")]
    Truncated { offset: usize, needed: usize, remaining: usize },
    #[error("negative array length {0}")]
    NegativeLength(i64),
    #[error("array of {count} elements needs at least {needed} bytes, only {remaining} left")]
    LengthExceedsInput { count: usize, needed: u128, remaining: usize },
    #[error("array of {count} elements that encode to no byte (an empty inner dimension, or a struct without members) is over what is left ({left}) of this message's allowance of {allowance} such elements (its length in bytes + {slack}): a corrupted or hostile length", slack = crate::wire::ZERO_SIZE_SLACK)]
    TooManyEmptyElements { count: usize, left: usize, allowance: usize },
    #[error("string length {0} is invalid: it counts the NUL terminator, so it must be at least 1")]
    BadStringLength(i64),
    #[error("string of {len} bytes is not NUL-terminated")]
    MissingNul { len: usize },
    #[error("string has a NUL byte inside it (at byte {at}), which LCM's C and Java decoders would cut off")]
    InteriorNul { at: usize },
    #[error("string is not valid UTF-8 (error after {valid_up_to} valid bytes)")]
    BadUtf8 { valid_up_to: usize },
    #[error("fixed-size array could not be built")]
    ArraySize,
}

impl DecodeError {
    /// A problem in field `field` of type `type_name` (used by generated code).
    pub fn field(type_name: &'static str, field: &str, problem: FieldProblem) -> DecodeError {
        DecodeError::Field { type_name, field: field.to_string(), problem }
    }

    /// Re-roots an error of a nested type at the outer type's field (`pose_model_t.position_gmm.means`).
    pub fn within(self, type_name: &'static str, field: &str) -> DecodeError {
        match self {
            DecodeError::Field { field: inner, problem, .. } => {
                DecodeError::Field { type_name, field: format!("{field}.{inner}"), problem }
            }
            other => other,
        }
    }
}

/// Why a value could not be encoded (or built from JSON).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("{type_name}.{field}: has {actual} elements but its length member `{length_field}` is {expected}: set `{length_field}` to the array's length")]
    LengthMismatch {
        type_name: &'static str,
        field: String,
        length_field: &'static str,
        expected: i64,
        actual: usize,
    },
    #[error("{type_name}.{field}: string has a NUL byte at byte {at}, which LCM strings cannot carry")]
    StringHasNul { type_name: &'static str, field: String, at: usize },
    #[error("encoded message would be {len} bytes, over LCM's maximum of 268435456 bytes (2^28)")]
    TooLarge { len: usize },
    #[error("JSON for {type_name}: at `{path}`: {problem}")]
    Json { type_name: String, path: String, problem: String },
    #[error("unknown LCM type `{0}`: not one of this build's types (see `cdsp lcm types`)")]
    UnknownType(String),
}

impl EncodeError {
    /// Re-roots an error of a nested type at the outer type's field.
    pub fn within(self, type_name: &'static str, field: &str) -> EncodeError {
        match self {
            EncodeError::LengthMismatch { field: inner, length_field, expected, actual, .. } => {
                EncodeError::LengthMismatch {
                    type_name,
                    field: format!("{field}.{inner}"),
                    length_field,
                    expected,
                    actual,
                }
            }
            EncodeError::StringHasNul { field: inner, at, .. } => {
                EncodeError::StringHasNul { type_name, field: format!("{field}.{inner}"), at }
            }
            other => other,
        }
    }
}
