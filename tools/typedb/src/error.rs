//! Errors of loading type definitions and of decoding messages.

use lcmtypes::FieldProblem;

/// Why definitions could not be loaded into a [`crate::TypeDb`].
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// A syntax error (with file, line and column), a type defined twice (with both places), a
    /// member of an unknown type, a file that cannot be read, a directory without `.lcm` files.
    #[error(transparent)]
    Lcm(#[from] lcmgen::Error),
    #[error("{label}: not a type catalog: {error}")]
    NotACatalog { label: String, error: lcmtypes::DecodeError },
    #[error("{label}: the type catalog says {type_name} has fingerprint 0x{listed:016x}, but its definition there gives 0x{computed:016x}: the catalog is inconsistent (edited or corrupted)")]
    CatalogMismatch { label: String, type_name: String, listed: u64, computed: u64 },
    #[error("{label}: the type catalog lists {type_name}, which none of its {files} .lcm sources defines")]
    CatalogMissingType { label: String, type_name: String, files: usize },
    #[error("{label}: the type catalog has {names} type names but {fingerprints} fingerprints, or {files} file names but {sources} sources")]
    CatalogShape { label: String, names: usize, fingerprints: usize, files: usize, sources: usize },
    #[error("`{0}` is not a type compiled into this build (see `cdsp lcm types`)")]
    UnknownCompiledType(String),
}

/// Why a message could not be decoded. Decoding never panics, and allocates no more than the
/// compiled types' decoders do (see `lcmtypes::wire`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// From a compiled type's decoder, or the size checks every decoder makes first.
    #[error(transparent)]
    Compiled(#[from] lcmtypes::DecodeError),
    #[error("fingerprint 0x{found:016x} is none of the {known} LCM types known here ({compiled} compiled into this build, {from_dirs} from type directories, {from_catalogs} from type catalogs): pass the directory of its .lcm files with --types DIR")]
    UnknownFingerprint { found: u64, known: usize, compiled: usize, from_dirs: usize, from_catalogs: usize },
    #[error("{type_name}.{field}: {problem}")]
    Field { type_name: String, field: String, problem: FieldProblem },
    #[error("{type_name}.{field}: structs nested more than {max} deep")]
    TooDeep { type_name: String, field: String, max: usize },
    #[error("{type_name}: {extra} bytes left over after the message (a different type with the same fingerprint, or corrupted data)")]
    TrailingBytes { type_name: String, extra: usize },
}
