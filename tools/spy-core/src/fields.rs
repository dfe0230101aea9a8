//! A decoded message (JSON) as a list of field paths and values: what the field view shows line
//! by line, and how a numeric field is picked out of each message for a plot.
//!
//! Paths are written as in the `.lcm` file: `position[0]`, `gmm.means[1][2]`.
//!
//! ```
//! use spy_core::fields::{flatten, FieldPath};
//! let v = serde_json::json!({"utime": 5, "q": [0.5, 1.5], "name": "arm"});
//! let lines = flatten(&v, 100);
//! let shown: Vec<String> = lines.iter().map(|f| format!("{} = {}", f.path, f.text)).collect();
//! assert_eq!(shown, ["name = \"arm\"", "q[0] = 0.5", "q[1] = 1.5", "utime = 5"]);
//! let p: FieldPath = "q[1]".parse().unwrap();
//! assert_eq!(p.number(&v), Some(1.5));
//! ```

use serde_json::Value;

/// One step of a path: a struct member or an array index.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Step {
    Member(String),
    Index(usize),
}

/// Where a field sits in a message.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Default)]
pub struct FieldPath(pub Vec<Step>);

impl std::fmt::Display for FieldPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, s) in self.0.iter().enumerate() {
            match s {
                Step::Member(m) if i == 0 => f.write_str(m)?,
                Step::Member(m) => write!(f, ".{m}")?,
                Step::Index(k) => write!(f, "[{k}]")?,
            }
        }
        Ok(())
    }
}

impl std::str::FromStr for FieldPath {
    type Err = String;

    /// `a.b[2][0]`; an empty string is the whole message.
    fn from_str(s: &str) -> Result<Self, String> {
        let mut steps = Vec::new();
        for part in s.split('.').filter(|p| !p.is_empty()) {
            let (name, mut rest) = part.split_at(part.find('[').unwrap_or(part.len()));
            if !name.is_empty() {
                steps.push(Step::Member(name.to_string()));
            }
            while let Some(r) = rest.strip_prefix('[') {
                let end = r.find(']').ok_or_else(|| format!("field path {s:?}: `[` without `]`"))?;
                let k =
                    r[..end].parse().map_err(|_| format!("field path {s:?}: bad index {:?}", &r[..end]))?;
                steps.push(Step::Index(k));
                rest = &r[end + 1..];
            }
            if !rest.is_empty() {
                return Err(format!("field path {s:?}: unexpected {rest:?}"));
            }
        }
        Ok(FieldPath(steps))
    }
}

impl FieldPath {
    /// The value at this path.
    pub fn get<'v>(&self, v: &'v Value) -> Option<&'v Value> {
        self.0.iter().try_fold(v, |v, s| match s {
            Step::Member(m) => v.get(m),
            Step::Index(k) => v.get(k),
        })
    }

    /// The value at this path as a number (booleans as 0 and 1), if it is one.
    pub fn number(&self, v: &Value) -> Option<f64> {
        match self.get(v)? {
            Value::Number(n) => n.as_f64(),
            Value::Bool(b) => Some(*b as u8 as f64),
            _ => None,
        }
    }
}

/// One line of the field view.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub path: FieldPath,
    /// The value as text (strings quoted, non-finite floats `null` as decoded).
    pub text: String,
    /// Whether the field can be plotted.
    pub numeric: bool,
}

/// Every leaf of `v` in path order, at most `limit` of them (a field view of a whole
/// demonstration would otherwise hold tens of thousands of lines). Empty arrays and objects
/// are leaves, shown as `[]` and `{}`.
pub fn flatten(v: &Value, limit: usize) -> Vec<Field> {
    let mut out = Vec::new();
    walk(v, &mut FieldPath::default(), limit, &mut out);
    out
}

fn walk(v: &Value, path: &mut FieldPath, limit: usize, out: &mut Vec<Field>) {
    if out.len() >= limit {
        return;
    }
    match v {
        Value::Object(o) if !o.is_empty() => {
            for (k, x) in o {
                path.0.push(Step::Member(k.clone()));
                walk(x, path, limit, out);
                path.0.pop();
            }
        }
        Value::Array(a) if !a.is_empty() => {
            for (i, x) in a.iter().enumerate() {
                path.0.push(Step::Index(i));
                walk(x, path, limit, out);
                path.0.pop();
            }
        }
        leaf => out.push(Field {
            path: path.clone(),
            text: leaf.to_string(),
            numeric: matches!(leaf, Value::Number(_) | Value::Bool(_)),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn paths_print_and_parse_back() {
        for s in ["utime", "a.b[2][0]", "m[1].c", "x"] {
            let p: FieldPath = s.parse().unwrap();
            assert_eq!(p.to_string(), s);
        }
        assert_eq!("a[1".parse::<FieldPath>().unwrap_err(), "field path \"a[1\": `[` without `]`");
        assert!("a[x]".parse::<FieldPath>().is_err());
        assert!("a[1]b".parse::<FieldPath>().is_err());
    }

    #[test]
    fn nested_structs_and_arrays_flatten_to_leaves() {
        let v = json!({"g": {"means": [[1, 2], []]}, "ok": true, "s": "x", "e": {}});
        let f = flatten(&v, 100);
        let paths: Vec<String> = f.iter().map(|f| f.path.to_string()).collect();
        assert_eq!(paths, ["e", "g.means[0][0]", "g.means[0][1]", "g.means[1]", "ok", "s"]);
        let numeric: Vec<bool> = f.iter().map(|f| f.numeric).collect();
        assert_eq!(numeric, [false, true, true, false, true, false]);
        assert_eq!(flatten(&v, 2).len(), 2);
        let p: FieldPath = "g.means[0][1]".parse().unwrap();
        assert_eq!(p.number(&v), Some(2.0));
        assert_eq!("ok".parse::<FieldPath>().unwrap().number(&v), Some(1.0));
        assert_eq!("s".parse::<FieldPath>().unwrap().number(&v), None);
        assert_eq!("g.means[5]".parse::<FieldPath>().unwrap().number(&v), None);
    }
}
