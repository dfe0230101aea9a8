//! `lcmgen`: an lcm-gen compatible front end for the LCM type language, and a Rust emitter.
//!
//! * [`parse_str`] / [`parse_file`] read `.lcm` files into the [`ast`];
//! * [`TypeSet`] gathers the structs of several files, checks them as a whole (unknown or
//!   duplicate types, types of infinite size) and computes every fingerprint exactly as lcm-gen
//!   does ([`fingerprint`]);
//! * [`rust::emit`] writes Rust source for the set (used by the `lcmtypes` crate's build script).
//!
//! ```
//! let set = lcmgen::TypeSet::from_sources(&[(
//!     "example_t.lcm",
//!     "package exlcm; struct example_t { int64_t timestamp; double position[3]; double orientation[4];
//!      int32_t num_ranges; int16_t ranges[num_ranges]; string name; boolean enabled; }",
//! )]).unwrap();
//! assert_eq!(set.fingerprint("exlcm.example_t"), Some(0x37553c5361f75516));
//! ```

pub mod ast;
pub mod fingerprint;
mod parser;
pub mod rust;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use ast::{Const, ConstValue, Dim, LcmFile, Member, Pos, Primitive, QualifiedName, Struct, TypeRef};
pub use parser::parse_str;

/// Everything that can go wrong reading, checking or emitting LCM types.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{pos}: {message}")]
    Syntax { pos: Pos, message: String },
    // The cause is in the message (not a `source`), so anyhow chains don't print it twice.
    #[error("cannot read {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("{pos}: type `{name}` is defined twice (first at {first})")]
    DuplicateType { name: String, pos: Pos, first: Pos },
    #[error("{pos}: member `{member}` of `{owner}` has type `{missing}`, which no .lcm file of the set defines (add its file, or fix the package name)")]
    UnknownType { pos: Pos, owner: String, member: String, missing: String },
    #[error("{pos}: `{name}` contains itself through members of fixed size ({path}), so its size is infinite: make one of these arrays variable-length")]
    InfiniteSize { pos: Pos, name: String, path: String },
    #[error("types `{a}` and `{b}` have the same fingerprint 0x{fingerprint:016x} (same member names and types), so a decoder cannot tell them apart: rename a member of one")]
    FingerprintClash { a: String, b: String, fingerprint: u64 },
    #[error("{pos}: {message}")]
    Emit { pos: Pos, message: String },
    #[error("no .lcm files found under {0}")]
    NoFiles(String),
}

/// Reads and parses one `.lcm` file.
pub fn parse_file(path: &Path) -> Result<LcmFile, Error> {
    let src = std::fs::read_to_string(path)
        .map_err(|error| Error::Io { path: path.display().to_string(), error })?;
    parse_str(&src, &path.display().to_string())
}

/// All `.lcm` files under `dir` (recursively), sorted, so the order never depends on the file system.
pub fn find_lcm_files(dir: &Path) -> Result<Vec<PathBuf>, Error> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let rd = std::fs::read_dir(&d).map_err(|error| Error::Io { path: d.display().to_string(), error })?;
        for e in rd {
            let e = e.map_err(|error| Error::Io { path: d.display().to_string(), error })?;
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "lcm") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// A checked set of structs from one or more files, keyed by full name (`pkg.type_t`).
#[derive(Debug, Clone)]
pub struct TypeSet {
    structs: BTreeMap<String, Struct>,
    files: Vec<String>,
}

impl TypeSet {
    /// Builds and checks a set from parsed files.
    pub fn new(files: Vec<LcmFile>) -> Result<TypeSet, Error> {
        let mut structs: BTreeMap<String, Struct> = BTreeMap::new();
        let mut names = Vec::new();
        for f in files {
            names.push(f.path.clone());
            for s in f.structs {
                let full = s.name.full();
                if let Some(first) = structs.get(&full) {
                    return Err(Error::DuplicateType {
                        name: full,
                        pos: s.pos.clone(),
                        first: first.pos.clone(),
                    });
                }
                structs.insert(full, s);
            }
        }
        let set = TypeSet { structs, files: names };
        set.check_references()?;
        set.check_finite()?;
        Ok(set)
    }

    /// Parses `(file name, source)` pairs (handy in tests).
    pub fn from_sources(sources: &[(&str, &str)]) -> Result<TypeSet, Error> {
        let files = sources.iter().map(|(name, src)| parse_str(src, name)).collect::<Result<Vec<_>, _>>()?;
        TypeSet::new(files)
    }

    /// Parses every `.lcm` file under each directory (recursively).
    pub fn load_dirs(dirs: &[&Path]) -> Result<TypeSet, Error> {
        let mut files = Vec::new();
        for d in dirs {
            let found = find_lcm_files(d)?;
            if found.is_empty() {
                return Err(Error::NoFiles(d.display().to_string()));
            }
            for p in found {
                files.push(parse_file(&p)?);
            }
        }
        TypeSet::new(files)
    }

    /// The files the set was built from.
    pub fn files(&self) -> &[String] {
        &self.files
    }

    /// Structs sorted by full name.
    pub fn structs(&self) -> impl Iterator<Item = &Struct> {
        self.structs.values()
    }

    pub fn get(&self, full_name: &str) -> Option<&Struct> {
        self.structs.get(full_name)
    }

    /// The base hash (own members only) of a type.
    pub fn base_hash(&self, full_name: &str) -> Option<u64> {
        self.get(full_name).map(fingerprint::base_hash)
    }

    /// The full wire fingerprint of a type.
    pub fn fingerprint(&self, full_name: &str) -> Option<u64> {
        let s = self.get(full_name)?;
        Some(fingerprint::fingerprint(s, &|n| self.structs.get(n)))
    }

    /// `(full name, fingerprint)` of every type, sorted by name: what `cdsp lcm types` prints.
    pub fn list(&self) -> Vec<(String, u64)> {
        self.structs
            .values()
            .map(|s| (s.name.full(), fingerprint::fingerprint(s, &|n| self.structs.get(n))))
            .collect()
    }

    /// Fails if two types share a fingerprint (a decoder dispatching on it could not tell them apart).
    pub fn check_unique_fingerprints(&self) -> Result<(), Error> {
        let mut seen: BTreeMap<u64, String> = BTreeMap::new();
        for (name, fp) in self.list() {
            if let Some(a) = seen.get(&fp) {
                return Err(Error::FingerprintClash { a: a.clone(), b: name, fingerprint: fp });
            }
            seen.insert(fp, name);
        }
        Ok(())
    }

    /// Smallest encoded size of one value of `ty` without the fingerprint (variable arrays empty).
    pub fn min_wire_size(&self, ty: &TypeRef) -> usize {
        match ty {
            TypeRef::Primitive(p) => p.min_wire_size(),
            TypeRef::User(q) => match self.get(&q.full()) {
                Some(s) => s
                    .members
                    .iter()
                    .map(|m| {
                        if m.dims.iter().any(Dim::is_variable) {
                            0
                        } else {
                            let n = m.dims.iter().fold(1usize, |acc, d| match d {
                                Dim::Fixed { size, .. } => acc.saturating_mul(*size),
                                Dim::Variable { .. } => 0,
                            });
                            n.saturating_mul(self.min_wire_size(&m.ty))
                        }
                    })
                    .fold(0usize, usize::saturating_add),
                None => 0,
            },
        }
    }

    fn check_references(&self) -> Result<(), Error> {
        for s in self.structs.values() {
            for m in &s.members {
                if let TypeRef::User(q) = &m.ty {
                    if !self.structs.contains_key(&q.full()) {
                        return Err(Error::UnknownType {
                            pos: m.pos.clone(),
                            owner: s.name.full(),
                            member: m.name.clone(),
                            missing: q.full(),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// A struct containing itself only through fixed-size members (no variable array on the way)
    /// has no finite encoding; lcm-gen accepts it, but no value of it can exist.
    fn check_finite(&self) -> Result<(), Error> {
        fn visit(set: &TypeSet, name: &str, path: &mut Vec<String>) -> Option<Vec<String>> {
            if path.iter().any(|p| p == name) {
                path.push(name.to_string());
                return Some(path.clone());
            }
            path.push(name.to_string());
            if let Some(s) = set.get(name) {
                for m in &s.members {
                    if let TypeRef::User(q) = &m.ty {
                        if !m.dims.iter().any(Dim::is_variable) {
                            if let Some(cycle) = visit(set, &q.full(), path) {
                                return Some(cycle);
                            }
                        }
                    }
                }
            }
            path.pop();
            None
        }
        for s in self.structs.values() {
            if let Some(cycle) = visit(self, &s.name.full(), &mut Vec::new()) {
                return Err(Error::InfiniteSize {
                    pos: s.pos.clone(),
                    name: s.name.full(),
                    path: cycle.join(" -> "),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
