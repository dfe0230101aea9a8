//! Files a node persists, through its context: the one atomic writer, and the replay's record.
//!
//! Nodes never write files themselves. A node calls `ctx.persist(path, bytes)`; the executor
//! applies it at once and hands the result back, so a node can announce something (a model, a
//! demonstration) only after it is on disk. Live and lockstep executors write with
//! [`write_atomic`]: a temporary file beside the target, fsync, rename over the target, fsync of
//! the directory, so a reader (or a crash) sees the old file or the new one, never half of one.
//! The replay executor records the requests instead ([`Persistence::Record`]): a replayed node
//! touches no disk, and what it would have written can be compared with what the recorded run
//! wrote.
//!
//! ```
//! use nodes::runtime::persist::{write_atomic, Durability};
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("models/task.json");
//! write_atomic(&path, b"{}", Durability::Durable).unwrap();
//! assert_eq!(std::fs::read(&path).unwrap(), b"{}");
//! ```

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Whether a write must survive a crash of the machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    /// fsync the file before the rename and the directory after it (data: demos, models,
    /// reports).
    Durable,
    /// Only the rename (progress displays rewritten every second, where an fsync would cost
    /// more than the file is worth; readers still never see half a file).
    Volatile,
}

/// Writes `bytes` to `path` atomically: `DIR/.NAME.tmp`, (fsync), rename to `path`, (fsync of
/// `DIR`), creating `DIR` if needed. On failure the temporary file is removed and `path` is
/// untouched.
pub fn write_atomic(path: &Path, bytes: &[u8], durability: Durability) -> std::io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path names no file"))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir)?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(".tmp");
    let tmp = dir.join(tmp_name);
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        if durability == Durability::Durable {
            f.sync_all()?;
        }
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if durability == Durability::Durable {
        File::open(&dir)?.sync_all()?;
    }
    Ok(())
}

/// One file a node asked to persist.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PersistRequest {
    /// The node's clock when it asked (µs).
    pub utime: i64,
    /// Where the file goes.
    pub path: PathBuf,
    /// Its contents.
    pub bytes: Vec<u8>,
}

/// How an executor applies a node's persist requests.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Persistence {
    /// Write each file with [`write_atomic`] ([`Durability::Durable`]) and report the outcome.
    #[default]
    Disk,
    /// Write nothing; keep every request (replay). Every request succeeds.
    Record(Vec<PersistRequest>),
}

impl Persistence {
    /// Applies one request. A path with a `..` component is refused whatever the executor: a
    /// node's files stay under the directories it was configured with.
    pub fn apply(&mut self, req: PersistRequest) -> Result<(), crate::NodeError> {
        if req.path.components().any(|c| c == std::path::Component::ParentDir) {
            let source = std::io::Error::new(std::io::ErrorKind::InvalidInput, "a `..` in the path");
            return Err(crate::NodeError::Persist { path: req.path, source });
        }
        match self {
            Self::Disk => write_atomic(&req.path, &req.bytes, Durability::Durable)
                .map_err(|source| crate::NodeError::Persist { path: req.path, source }),
            Self::Record(v) => {
                v.push(req);
                Ok(())
            }
        }
    }
    /// Reads `path` back: the last recorded request for it ([`Persistence::Record`]), else the
    /// file on disk.
    pub fn load(&self, path: &Path) -> Result<Vec<u8>, crate::NodeError> {
        if let Self::Record(v) = self {
            if let Some(r) = v.iter().rev().find(|r| r.path == path) {
                return Ok(r.bytes.clone());
            }
        }
        std::fs::read(path)
            .map_err(|e| crate::NodeError::Load { path: path.to_path_buf(), source: Box::new(e) })
    }
    /// The recorded requests (empty for [`Persistence::Disk`]).
    pub fn recorded(&self) -> &[PersistRequest] {
        match self {
            Self::Disk => &[],
            Self::Record(v) => v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_files_and_leaves_no_temporary_behind() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a/b/x.json");
        write_atomic(&p, b"one", Durability::Durable).unwrap();
        write_atomic(&p, b"two", Durability::Volatile).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> =
            std::fs::read_dir(p.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("x.json")]);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file_and_says_where() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.json");
        write_atomic(&p, b"old", Durability::Durable).unwrap();
        // A directory where the file should go: the rename fails.
        let blocked = dir.path().join("sub");
        std::fs::create_dir_all(blocked.join("x.json")).unwrap();
        let mut disk = Persistence::Disk;
        let err = disk
            .apply(PersistRequest { utime: 0, path: blocked.join("x.json"), bytes: b"new".to_vec() })
            .unwrap_err();
        assert!(err.to_string().contains("sub/x.json: not persisted"), "{err}");
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(!blocked.join(".x.json.tmp").exists());
    }

    #[test]
    fn recording_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let mut rec = Persistence::Record(Vec::new());
        let path = dir.path().join("m.json");
        rec.apply(PersistRequest { utime: 3, path: path.clone(), bytes: b"m".to_vec() }).unwrap();
        assert!(!path.exists());
        assert_eq!(rec.recorded().len(), 1);
        assert_eq!(rec.recorded()[0].utime, 3);
        assert_eq!(rec.load(&path).unwrap(), b"m");
        assert!(rec.load(&dir.path().join("other.json")).is_err());
    }

    #[test]
    fn a_path_that_climbs_out_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut disk = Persistence::Disk;
        let path = dir.path().join("sub/../../escape.json");
        let err = disk.apply(PersistRequest { utime: 0, path, bytes: b"x".to_vec() }).unwrap_err();
        assert!(err.to_string().contains("a `..` in the path"), "{err}");
        assert!(!dir.path().parent().unwrap().join("escape.json").exists());
    }
}
