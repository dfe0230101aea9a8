//! Names are data, never paths: the one check for the task, arm and node names that arrive in
//! messages, specs and command lines.
//!
//! A name is 1 to [`NAME_MAX`] characters of `a-z`, `0-9`, `_` and `-`, starting with a letter or
//! a digit. That is every name the lab uses (`wire-insertion`, `left`, `baxter_driver`), and it
//! cannot spell a path: no `/`, no `.`, no `..`, nothing hidden, no upper case that would collide
//! on a case-insensitive file system. Every boundary checks with [`check_name`] before a name is
//! used (a `DEMO_CONTROL`, a `TRAIN_REQUEST`, a `PLAN_REQUEST`, a `DEMONSTRATION`, a
//! `POSE_MODEL`, the session spec, the trainer's `--tasks`), and files are built only with
//! [`file_under`], which checks the name again and joins it to the configured directory.
//!
//! ```
//! use nodes::names::{check_name, file_under};
//! assert!(check_name("task", "wire-insertion").is_ok());
//! let err = check_name("task", "../../escape").unwrap_err().to_string();
//! assert!(err.contains("task \"../../escape\"") && err.contains("'.'"), "{err}");
//! let p = file_under(std::path::Path::new("/data/demos"), "task", "pouring", "demo_3.json").unwrap();
//! assert_eq!(p, std::path::Path::new("/data/demos/pouring/demo_3.json"));
//! ```

use crate::NodeError;
use std::path::{Path, PathBuf};

/// The longest name accepted (characters).
pub const NAME_MAX: usize = 64;

/// What a name may be made of, for messages that say so.
pub const NAME_RULE: &str = "1 to 64 characters of a-z, 0-9, '_' and '-', starting with a letter or digit";

/// Checks that `name` is a valid name of a `kind` ("task", "arm", "node"): see the module docs.
pub fn check_name(kind: &'static str, name: &str) -> Result<(), NodeError> {
    let bad = |problem: String| {
        // Quote at most the first NAME_MAX characters: a hostile name may be megabytes long.
        let shown: String = name.chars().take(NAME_MAX).collect();
        let more = if name.chars().count() > NAME_MAX { "…" } else { "" };
        Err(NodeError::BadName { kind, name: format!("{shown:?}{more}"), problem })
    };
    if name.is_empty() {
        return bad(format!("empty; a {kind} name is {NAME_RULE}"));
    }
    let n = name.chars().count();
    if n > NAME_MAX {
        return bad(format!("{n} characters; a {kind} name is {NAME_RULE}"));
    }
    if let Some(c) = name.chars().find(|c| !matches!(c, 'a'..='z' | '0'..='9' | '_' | '-')) {
        return bad(format!("has {c:?}; a {kind} name is {NAME_RULE}"));
    }
    if name.starts_with(['_', '-']) {
        return bad(format!("starts with {:?}; a {kind} name is {NAME_RULE}", &name[..1]));
    }
    Ok(())
}

/// `dir/name/file`: the only way the lab builds a path under a directory named after a name. `name` is checked with [`check_name`]; `file` is the caller's own constant
/// pattern (`demo_3.json`) and must be one plain component.
pub fn file_under(dir: &Path, kind: &'static str, name: &str, file: &str) -> Result<PathBuf, NodeError> {
    check_name(kind, name)?;
    let f = Path::new(file);
    let plain =
        f.components().count() == 1 && matches!(f.components().next(), Some(std::path::Component::Normal(_)));
    if !plain {
        return Err(NodeError::rejected(format!("file name {file:?}"), "not one plain path component"));
    }
    Ok(dir.join(name).join(f))
}

/// `dir/<name>.json`: a file named after a checked name (the trainer's models).
pub fn json_under(dir: &Path, kind: &'static str, name: &str) -> Result<PathBuf, NodeError> {
    check_name(kind, name)?;
    Ok(dir.join(format!("{name}.json")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lab_names_pass_and_paths_do_not() {
        for ok in ["wire-insertion", "block-assembly", "pouring", "left", "baxter_driver", "t", "a1"] {
            check_name("task", ok).unwrap();
        }
        let long = "a".repeat(NAME_MAX + 1);
        for bad in ["", "../x", "..", ".", "a/b", "a\\b", "Wire", "-x", "_x", "a b", "a\0b", "é", &long] {
            let e = check_name("task", bad).unwrap_err().to_string();
            assert!(e.starts_with("task \""), "{bad:?}: {e}");
        }
        let e = check_name("task", &"x".repeat(100_000)).unwrap_err().to_string();
        assert!(e.len() < 300 && e.contains("100000 characters"), "{e}");
    }

    #[test]
    fn files_stay_under_their_directory() {
        let d = Path::new("/d");
        assert!(file_under(d, "task", "../up", "demo_1.json").is_err());
        assert!(file_under(d, "task", "ok", "../demo_1.json").is_err());
        assert!(file_under(d, "task", "ok", "/abs").is_err());
        assert_eq!(json_under(d, "task", "ok").unwrap(), Path::new("/d/ok.json"));
        assert!(json_under(d, "task", "a/b").is_err());
    }
}
