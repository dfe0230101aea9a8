//! `lcm-typedb`: LCM types known at run time, and a decoder of any message among them.
//!
//! A [`TypeDb`] knows types from three places, looked up by fingerprint in this order:
//! 1. **directories of `.lcm` files** ([`TypeDb::load_dir`], [`TypeDb::add_dirs`],
//!    [`TypeDb::add_sources`]), parsed at run time with `lcmgen` (the parser and fingerprint code
//!    the build uses): they add types, and override a compiled type of the same fingerprint;
//! 2. **the types compiled into this build** (`lcmtypes`, decoded by the generated code);
//! 3. **type catalogs** found in logs ([`TypeDb::add_catalog_bytes`]): the `.lcm` sources a
//!    session log carries on [`CATALOG_CHANNEL`] (`lcmtypes::catalog`), used for the
//!    fingerprints this build lacks (a log of an older or newer build).
//!
//! [`TypeDb::decode`] turns a message into JSON exactly as the compiled types' `to_json` does
//! (keys are field names, nested types objects, arrays lists, byte arrays lists of integers,
//! non-finite floats `null`), and [`TypeDb::json_schema`] describes that JSON. Pure: no LCM, no
//! I/O except reading the `.lcm` files asked for.
//!
//! ```
//! use lcm_typedb::{Origin, TypeDb};
//! use lcmtypes::LcmMessage;
//! let mut db = TypeDb::compiled();
//! let hb = lcmtypes::cdsp::Heartbeat { node: "trainer".into(), ..Default::default() };
//! let d = db.decode(&hb.encode().unwrap()).unwrap();
//! assert_eq!((d.type_name.as_str(), d.origin), ("cdsp.heartbeat_t", Origin::Compiled));
//! assert_eq!(d.value["node"], "trainer");
//!
//! db.add_sources(&[("other.lcm", "package other; struct ping_t { int64_t utime; string who; }")]).unwrap();
//! let fp = db.fingerprint_of("other.ping_t").unwrap();
//! let mut msg = fp.to_be_bytes().to_vec();
//! msg.extend_from_slice(&7i64.to_be_bytes());
//! msg.extend_from_slice(&[0, 0, 0, 3, b'm', b'e', 0]);
//! let d = db.decode(&msg).unwrap();
//! assert_eq!(d.value, serde_json::json!({"utime": 7, "who": "me"}));
//! assert_eq!(d.origin, Origin::Dir);
//! ```

mod error;
mod layout;
pub mod schema;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use lcmgen::{LcmFile, TypeSet};
use lcmtypes::cdsp::TypeCatalog;
use lcmtypes::wire::{self, Reader, Value};
use lcmtypes::LcmMessage;

pub use error::{DecodeError, LoadError};
pub use layout::MAX_NESTING;
use layout::{FailKind, Table};
/// The channel session logs carry their type catalog on (`lcmtypes::catalog::CHANNEL`).
pub use lcmtypes::catalog::CHANNEL as CATALOG_CHANNEL;

/// Where a type's definition came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Origin {
    /// A directory of `.lcm` files (or sources) given at run time.
    Dir,
    /// Compiled into this build (`lcmtypes`).
    Compiled,
    /// A type catalog embedded in a log.
    Catalog,
}

/// A decoded message.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    /// `package.type_t`.
    pub type_name: String,
    pub fingerprint: u64,
    pub origin: Origin,
    /// The fields as JSON, in the convention of the compiled types' `to_json`.
    pub value: Value,
}

/// A type as the database resolves its fingerprint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeInfo {
    pub name: String,
    pub fingerprint: u64,
    pub origin: Origin,
}

#[derive(Debug, Clone)]
struct Entry {
    table: Arc<Table>,
    idx: usize,
}

impl Entry {
    fn name(&self) -> &str {
        &self.table.types[self.idx].name
    }
}

#[derive(Debug, Clone)]
struct Compiled {
    /// The compiled types' own `.lcm` sources, parsed: for schemas, and to resolve the types a
    /// directory or catalog uses without defining.
    table: Arc<Table>,
    /// Compiled types treated as unknown (to act as a build that lacks them).
    without: BTreeSet<u64>,
}

/// LCM types known at run time. See the crate docs.
#[derive(Debug, Clone, Default)]
pub struct TypeDb {
    compiled: Option<Compiled>,
    dirs: BTreeMap<u64, Entry>,
    catalogs: BTreeMap<u64, Entry>,
}

impl TypeDb {
    /// Knows nothing (not even the compiled types).
    pub fn empty() -> TypeDb {
        TypeDb::default()
    }

    /// The types compiled into this build.
    pub fn compiled() -> TypeDb {
        let set = TypeSet::from_sources(lcmtypes::catalog::LCM_SOURCES)
            // build.rs generated the compiled types from these very sources
            .expect("the compiled types' own .lcm sources parse");
        TypeDb {
            compiled: Some(Compiled { table: Arc::new(Table::new(set)), without: BTreeSet::new() }),
            ..TypeDb::default()
        }
    }

    /// The compiled types except `names` (`cdsp.pose_model_t`): acts as a build that lacks them,
    /// e.g. to check that a log's own catalog suffices.
    pub fn compiled_without(names: &[&str]) -> Result<TypeDb, LoadError> {
        let mut db = TypeDb::compiled();
        let c = db.compiled.as_mut().expect("compiled() sets it");
        for n in names {
            let fp =
                c.table.set.fingerprint(n).ok_or_else(|| LoadError::UnknownCompiledType(n.to_string()))?;
            c.without.insert(fp);
        }
        Ok(db)
    }

    /// The compiled types plus the `.lcm` files under `dir` (recursively).
    pub fn load_dir(dir: &Path) -> Result<TypeDb, LoadError> {
        TypeDb::load_dirs(&[dir])
    }

    /// The compiled types plus the `.lcm` files under every one of `dirs`, taken as one set.
    pub fn load_dirs(dirs: &[&Path]) -> Result<TypeDb, LoadError> {
        let mut db = TypeDb::compiled();
        db.add_dirs(dirs)?;
        Ok(db)
    }

    /// Adds the `.lcm` files under `dirs` as one set: a syntax error names file, line and column;
    /// a type defined twice is refused naming both places; a directory without `.lcm` files is
    /// refused. Its types override known ones of the same fingerprint (so do those of a later
    /// call); of its own types with one fingerprint (the same members: they decode alike) the
    /// first by name names them all. Types it uses without defining are taken from the compiled
    /// types. Returns how many types it defines.
    pub fn add_dirs(&mut self, dirs: &[&Path]) -> Result<usize, LoadError> {
        let mut files = Vec::new();
        for d in dirs {
            let found = lcmgen::find_lcm_files(d)?;
            if found.is_empty() {
                return Err(lcmgen::Error::NoFiles(d.display().to_string()).into());
            }
            for p in found {
                files.push(lcmgen::parse_file(&p)?);
            }
        }
        self.add_files(files)
    }

    /// Adds `(file name, source)` pairs like [`TypeDb::add_dirs`] adds files.
    pub fn add_sources(&mut self, sources: &[(&str, &str)]) -> Result<usize, LoadError> {
        let files =
            sources.iter().map(|(name, src)| lcmgen::parse_str(src, name)).collect::<Result<Vec<_>, _>>()?;
        self.add_files(files)
    }

    fn add_files(&mut self, files: Vec<LcmFile>) -> Result<usize, LoadError> {
        let own: BTreeSet<String> =
            files.iter().flat_map(|f| f.structs.iter().map(|s| s.name.full())).collect();
        let set = self.resolve(files)?;
        let table = Arc::new(Table::new(set));
        let mut taken = BTreeSet::new();
        for (idx, t) in table.types.iter().enumerate() {
            // Types of one fingerprint have the same members, so they decode alike: the first by
            // name gives its name to all of them.
            if own.contains(&t.name) && taken.insert(t.fingerprint) {
                self.dirs.insert(t.fingerprint, Entry { table: table.clone(), idx });
            }
        }
        Ok(own.len())
    }

    /// Whether `bytes` is a type catalog message (`cdsp.type_catalog_t`).
    pub fn is_catalog(bytes: &[u8]) -> bool {
        wire::peek_fingerprint(bytes).is_ok_and(|f| f == TypeCatalog::FINGERPRINT)
    }

    /// Adds the definitions of a type catalog message (see [`TypeDb::add_catalog`]).
    pub fn add_catalog_bytes(&mut self, bytes: &[u8], label: &str) -> Result<usize, LoadError> {
        let cat = TypeCatalog::decode(bytes)
            .map_err(|error| LoadError::NotACatalog { label: label.to_string(), error })?;
        self.add_catalog(&cat, label)
    }

    /// Adds the definitions a type catalog carries, for the fingerprints not known otherwise.
    /// `label` names it in errors (`session.lcmlog, event 0`). Every type the catalog lists must
    /// be defined by its sources with the listed fingerprint. Returns how many fingerprints are
    /// new to the catalog layer.
    pub fn add_catalog(&mut self, cat: &TypeCatalog, label: &str) -> Result<usize, LoadError> {
        let shape = || LoadError::CatalogShape {
            label: label.to_string(),
            names: cat.type_names.len(),
            fingerprints: cat.fingerprints.len(),
            files: cat.file_names.len(),
            sources: cat.sources.len(),
        };
        if cat.type_names.len() != cat.fingerprints.len() || cat.file_names.len() != cat.sources.len() {
            return Err(shape());
        }
        let files = cat
            .file_names
            .iter()
            .zip(&cat.sources)
            .map(|(f, src)| lcmgen::parse_str(src, &format!("{label}/{f}")))
            .collect::<Result<Vec<_>, _>>()?;
        let set = self.resolve(files)?;
        for (name, listed) in cat.type_names.iter().zip(&cat.fingerprints) {
            let computed = set.fingerprint(name).ok_or_else(|| LoadError::CatalogMissingType {
                label: label.to_string(),
                type_name: name.clone(),
                files: cat.file_names.len(),
            })?;
            if computed != *listed as u64 {
                return Err(LoadError::CatalogMismatch {
                    label: label.to_string(),
                    type_name: name.clone(),
                    listed: *listed as u64,
                    computed,
                });
            }
        }
        let table = Arc::new(Table::new(set));
        let mut added = 0;
        for (idx, t) in table.types.iter().enumerate() {
            if let std::collections::btree_map::Entry::Vacant(v) = self.catalogs.entry(t.fingerprint) {
                v.insert(Entry { table: table.clone(), idx });
                added += 1;
            }
        }
        Ok(added)
    }

    /// Builds a checked set from `files`, taking the types they use but do not define from the
    /// compiled types' sources.
    fn resolve(&self, mut files: Vec<LcmFile>) -> Result<TypeSet, LoadError> {
        let mut borrowed = BTreeSet::new();
        loop {
            match TypeSet::new(files.clone()) {
                Err(lcmgen::Error::UnknownType { missing, pos, owner, member }) => {
                    let found = self.compiled.as_ref().and_then(|c| c.table.set.get(&missing));
                    match found {
                        Some(s) if borrowed.insert(missing.clone()) => files.push(LcmFile {
                            path: s.pos.file.clone(),
                            package: s.name.package.clone(),
                            structs: vec![s.clone()],
                        }),
                        _ => return Err(lcmgen::Error::UnknownType { missing, pos, owner, member }.into()),
                    }
                }
                other => return Ok(other?),
            }
        }
    }

    fn compiled_knows(&self, fingerprint: u64) -> Option<&'static str> {
        let c = self.compiled.as_ref()?;
        if c.without.contains(&fingerprint) {
            return None;
        }
        lcmtypes::type_name_of(fingerprint)
    }

    /// The definition the database uses for `fingerprint`, and where it came from.
    pub fn lookup(&self, fingerprint: u64) -> Option<TypeInfo> {
        let info = |name: &str, origin| TypeInfo { name: name.to_string(), fingerprint, origin };
        if let Some(e) = self.dirs.get(&fingerprint) {
            return Some(info(e.name(), Origin::Dir));
        }
        if let Some(n) = self.compiled_knows(fingerprint) {
            return Some(info(n, Origin::Compiled));
        }
        self.catalogs.get(&fingerprint).map(|e| info(e.name(), Origin::Catalog))
    }

    /// The fingerprint of the type named `name`, looked up in the same order as messages.
    pub fn fingerprint_of(&self, name: &str) -> Option<u64> {
        let by_name = |m: &BTreeMap<u64, Entry>| m.iter().find(|(_, e)| e.name() == name).map(|(f, _)| *f);
        by_name(&self.dirs)
            .or_else(|| {
                let fp = self.compiled.as_ref()?.table.set.fingerprint(name)?;
                self.compiled_knows(fp).map(|_| fp)
            })
            .or_else(|| by_name(&self.catalogs))
    }

    /// Every fingerprint the database resolves, with the definition it uses, sorted by name.
    pub fn types(&self) -> Vec<TypeInfo> {
        let mut fps: BTreeSet<u64> = self.dirs.keys().chain(self.catalogs.keys()).copied().collect();
        if self.compiled.is_some() {
            fps.extend(lcmtypes::all_types().iter().map(|(_, f)| *f));
        }
        let mut v: Vec<TypeInfo> = fps.into_iter().filter_map(|f| self.lookup(f)).collect();
        v.sort_by(|a, b| (&a.name, a.fingerprint).cmp(&(&b.name, b.fingerprint)));
        v
    }

    /// The JSON Schema of the decoded JSON of `fingerprint`'s type ([`schema`]).
    pub fn json_schema(&self, fingerprint: u64) -> Option<Value> {
        if let Some(e) = self.dirs.get(&fingerprint) {
            return schema::json_schema(&e.table.set, e.name());
        }
        if let Some(n) = self.compiled_knows(fingerprint) {
            return schema::json_schema(&self.compiled.as_ref()?.table.set, n);
        }
        let e = self.catalogs.get(&fingerprint)?;
        schema::json_schema(&e.table.set, e.name())
    }

    /// Decodes a whole message (fingerprint first; trailing bytes are refused) by its fingerprint.
    pub fn decode(&self, bytes: &[u8]) -> Result<Decoded, DecodeError> {
        let fingerprint = wire::peek_fingerprint(bytes)?;
        if let Some(e) = self.dirs.get(&fingerprint) {
            return decode_dynamic(e, bytes, Origin::Dir);
        }
        if self.compiled_knows(fingerprint).is_some() {
            let (name, value) = lcmtypes::decode_any(bytes)?;
            return Ok(Decoded { type_name: name.to_string(), fingerprint, origin: Origin::Compiled, value });
        }
        if let Some(e) = self.catalogs.get(&fingerprint) {
            return decode_dynamic(e, bytes, Origin::Catalog);
        }
        let compiled = match &self.compiled {
            Some(c) => lcmtypes::all_types().len() - c.without.len(),
            None => 0,
        };
        Err(DecodeError::UnknownFingerprint {
            found: fingerprint,
            known: self.types().len(),
            compiled,
            from_dirs: self.dirs.len(),
            from_catalogs: self.catalogs.len(),
        })
    }
}

fn decode_dynamic(e: &Entry, bytes: &[u8], origin: Origin) -> Result<Decoded, DecodeError> {
    let name = e.name().to_string();
    let mut r = Reader::new(bytes);
    r.u64().map_err(|problem| DecodeError::Field {
        type_name: name.clone(),
        field: "(fingerprint)".into(),
        problem,
    })?;
    let value = e.table.decode_struct(e.idx, &mut r, 0).map_err(|f| match f.kind {
        FailKind::Problem(problem) => DecodeError::Field { type_name: name.clone(), field: f.field, problem },
        FailKind::TooDeep => {
            DecodeError::TooDeep { type_name: name.clone(), field: f.field, max: MAX_NESTING }
        }
    })?;
    if r.remaining() != 0 {
        return Err(DecodeError::TrailingBytes { type_name: name, extra: r.remaining() });
    }
    Ok(Decoded { type_name: name, fingerprint: e.table.types[e.idx].fingerprint, origin, value })
}

#[cfg(test)]
mod tests;
