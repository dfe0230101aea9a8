//! Demonstrations of point-to-point motions: loading (CSV `t,x,y[,z]`), validation and the
//! paper's preprocessing (Algorithm 1 step 2, Remark 2).
//!
//! [`preprocess`] turns [`RawDemo`]s into a [`DemoSet`]:
//! - rejects non-finite samples, mismatched dimensions, non-increasing time and demos that never
//!   move, with an error naming the demo and sample;
//! - merges duplicate consecutive points (with a warning) so finite differences stay finite;
//! - velocities, where none are given, by [`crate::derivatives::differentiate`]: first-order
//!   forward differences followed by a third-order median filter (the last sample gets zero
//!   velocity: the motion ends at rest);
//! - the goal is the mean of the demos' end points; a demo ending farther than 1% of the data
//!   radius from it gets a warning; every demo is translated to end exactly at the goal.
//!
//! Warnings are returned in [`DemoSet::warnings`] (the library does no logging of its own).
//!
//! ```
//! use learner::demo::{preprocess, RawDemo};
//! let raw = RawDemo {
//!     name: "demo 0".into(),
//!     t: vec![0.0, 0.1, 0.2, 0.3],
//!     x: vec![vec![1.0, 1.0], vec![0.6, 0.5], vec![0.2, 0.1], vec![0.0, 0.0]],
//!     xd: None,
//! };
//! let set = preprocess(vec![raw]).unwrap();
//! assert_eq!(set.goal, vec![0.0, 0.0]);
//! assert!((set.demos[0].xd[0][0] + 4.0).abs() < 1e-9);
//! ```

use crate::derivatives::differentiate;
use crate::error::{DemoProblem, FileProblem, LearnerError, Result};
use std::path::Path;

/// A demonstration as recorded: times, positions and optionally velocities.
#[derive(Clone, Debug, PartialEq)]
pub struct RawDemo {
    /// Name used in messages (file name, "demo 3", …).
    pub name: String,
    /// Sample times (s), strictly increasing.
    pub t: Vec<f64>,
    /// Positions, one `d`-vector per sample.
    pub x: Vec<Vec<f64>>,
    /// Velocities if the recording has them.
    pub xd: Option<Vec<Vec<f64>>>,
}

/// A preprocessed demonstration ending at the goal.
#[derive(Clone, Debug, PartialEq)]
pub struct Demo {
    /// Name used in messages.
    pub name: String,
    /// Sample times (s).
    pub t: Vec<f64>,
    /// Positions.
    pub x: Vec<Vec<f64>>,
    /// Velocities.
    pub xd: Vec<Vec<f64>>,
}

impl Demo {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.x.len()
    }
    /// `true` if there are no samples.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
    /// Mean sampling interval.
    pub fn dt(&self) -> f64 {
        (self.t[self.t.len() - 1] - self.t[0]) / (self.t.len() - 1) as f64
    }
}

/// Demos of one motion, all ending at `goal`.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoSet {
    /// The demos.
    pub demos: Vec<Demo>,
    /// The common goal `x*`.
    pub goal: Vec<f64>,
    /// Things that were fixed up, each naming the demo (and sample).
    pub warnings: Vec<String>,
}

impl DemoSet {
    /// State dimension `d`.
    pub fn dim(&self) -> usize {
        self.goal.len()
    }
    /// Largest distance of any sample from the goal.
    pub fn radius(&self) -> f64 {
        self.demos.iter().flat_map(|d| d.x.iter()).map(|x| dist(x, &self.goal)).fold(0.0, f64::max)
    }
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt()
}

pub use crate::derivatives::median3;

/// Validate, differentiate and translate raw demos; see the module docs.
pub fn preprocess(raw: Vec<RawDemo>) -> Result<DemoSet> {
    if raw.is_empty() {
        return Err(LearnerError::NoDemos { learner: "demonstration preprocessing" });
    }
    let mut warnings = Vec::new();
    let d = raw[0].x.first().map_or(0, |p| p.len());
    if d == 0 {
        return Err(LearnerError::demo(&raw[0].name, None, DemoProblem::NoSamples));
    }
    if raw.len() == 1 {
        warnings.push(format!(
            "only one demonstration ({}): the model is learned from it alone and may \
             generalise poorly away from it",
            raw[0].name
        ));
    }
    let mut demos = Vec::with_capacity(raw.len());
    for r in raw {
        let n = &r.name;
        if r.t.len() != r.x.len() {
            let problem = DemoProblem::Lengths {
                counted: "times",
                got: r.t.len(),
                per: "positions",
                expected: r.x.len(),
            };
            return Err(LearnerError::demo(n, None, problem));
        }
        if let Some(v) = &r.xd {
            if v.len() != r.x.len() {
                let problem = DemoProblem::Lengths {
                    counted: "velocities",
                    got: v.len(),
                    per: "positions",
                    expected: r.x.len(),
                };
                return Err(LearnerError::demo(n, None, problem));
            }
        }
        for (i, p) in r.x.iter().enumerate() {
            if p.len() != d {
                return Err(LearnerError::demo(
                    n,
                    Some(i),
                    DemoProblem::Dimension { got: p.len(), expected: d },
                ));
            }
            if let Some(c) = p.iter().position(|v| !v.is_finite()) {
                let problem =
                    DemoProblem::NonFinite { quantity: format!("coordinate {c}"), value: p[c].to_string() };
                return Err(LearnerError::demo(n, Some(i), problem));
            }
            if !r.t[i].is_finite() {
                let problem = DemoProblem::NonFinite { quantity: "time".into(), value: r.t[i].to_string() };
                return Err(LearnerError::demo(n, Some(i), problem));
            }
            if let Some(v) = &r.xd {
                if v[i].len() != d || v[i].iter().any(|x| !x.is_finite()) {
                    let problem = if v[i].len() != d {
                        DemoProblem::Dimension { got: v[i].len(), expected: d }
                    } else {
                        DemoProblem::NonFinite { quantity: "velocity".into(), value: format!("{:?}", v[i]) }
                    };
                    return Err(LearnerError::demo(n, Some(i), problem));
                }
            }
        }
        // Drop duplicate consecutive points (they carry no motion and break differencing).
        let mut keep = vec![true; r.x.len()];
        let mut dups = Vec::new();
        for i in 1..r.x.len() {
            if r.t[i] <= r.t[i - 1] {
                let problem = DemoProblem::TimeNotIncreasing { time: r.t[i], previous: r.t[i - 1] };
                return Err(LearnerError::demo(n, Some(i), problem));
            }
            if r.x[i] == r.x[i - 1] && r.xd.is_none() {
                keep[i] = false;
                dups.push(i);
            }
        }
        // A trailing rest (duplicates at the end) is the goal; keep the last sample's time.
        if !dups.is_empty() {
            warnings.push(format!(
                "{n}: {} duplicate consecutive point(s) merged (first at sample {})",
                dups.len(),
                dups[0]
            ));
        }
        let idx: Vec<usize> = (0..r.x.len()).filter(|&i| keep[i]).collect();
        if idx.len() < 3 {
            return Err(LearnerError::demo(n, None, DemoProblem::TooFewSamples { got: idx.len(), need: 3 }));
        }
        let t: Vec<f64> = idx.iter().map(|&i| r.t[i]).collect();
        let x: Vec<Vec<f64>> = idx.iter().map(|&i| r.x[i].clone()).collect();
        let xd = match &r.xd {
            Some(v) => idx.iter().map(|&i| v[i].clone()).collect(),
            None => differentiate(n, &t, &x, &[])?.velocity,
        };
        let xd: Vec<Vec<f64>> = xd;
        if xd.iter().all(|v| v.iter().all(|&c| c == 0.0)) {
            return Err(LearnerError::demo(n, None, DemoProblem::NeverMoves));
        }
        demos.push(Demo { name: r.name, t, x, xd });
    }
    let goal: Vec<f64> = (0..d)
        .map(|c| demos.iter().map(|dm| dm.x[dm.len() - 1][c]).sum::<f64>() / demos.len() as f64)
        .collect();
    let radius = demos.iter().flat_map(|dm| dm.x.iter()).map(|p| dist(p, &goal)).fold(0.0, f64::max);
    for dm in demos.iter_mut() {
        let end = dm.x[dm.len() - 1].clone();
        let off = dist(&end, &goal);
        if off > 0.01 * radius {
            warnings.push(format!(
                "{}: ends at {:?}, {:.3} from the common goal {:?}; translated to end at the goal",
                dm.name, end, off, goal
            ));
        }
        for p in dm.x.iter_mut() {
            for c in 0..d {
                p[c] += goal[c] - end[c];
            }
        }
    }
    Ok(DemoSet { demos, goal, warnings })
}

/// Read a CSV demonstration with columns `t,x,y[,z]` (a header line is optional).
pub fn read_csv(path: &Path) -> Result<RawDemo> {
    let name = path.display().to_string();
    let text =
        std::fs::read_to_string(path).map_err(|e| LearnerError::Io { path: name.clone(), source: e })?;
    parse_csv(&name, &text)
}

/// Parse CSV text with columns `t,x,y[,z]` (see [`read_csv`]).
pub fn parse_csv(name: &str, text: &str) -> Result<RawDemo> {
    let mut t = Vec::new();
    let mut x = Vec::new();
    let mut ncols = None;
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(|s| s.trim()).collect();
        let parsed: std::result::Result<Vec<f64>, _> = fields.iter().map(|f| f.parse::<f64>()).collect();
        let vals = match parsed {
            Ok(v) => v,
            Err(_) if t.is_empty() && ncols.is_none() => {
                // header
                ncols = Some(fields.len());
                continue;
            }
            Err(_) => {
                return Err(LearnerError::file(
                    name,
                    FileProblem::CsvLine { line: ln + 1, problem: format!("not a number in {line:?}") },
                ))
            }
        };
        let nc = *ncols.get_or_insert(vals.len());
        if vals.len() != nc || !(3..=4).contains(&nc) {
            let problem = format!(
                "{} columns; expected t,x,y or t,x,y,z ({nc} columns as in the first line)",
                vals.len()
            );
            return Err(LearnerError::file(name, FileProblem::CsvLine { line: ln + 1, problem }));
        }
        t.push(vals[0]);
        x.push(vals[1..].to_vec());
    }
    if t.is_empty() {
        return Err(LearnerError::file(name, FileProblem::Empty));
    }
    Ok(RawDemo { name: name.into(), t, x, xd: None })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(name: &str, pts: &[[f64; 2]]) -> RawDemo {
        RawDemo {
            name: name.into(),
            t: (0..pts.len()).map(|i| i as f64 * 0.1).collect(),
            x: pts.iter().map(|p| p.to_vec()).collect(),
            xd: None,
        }
    }

    #[test]
    fn bad_inputs_name_demo_and_sample() {
        let ok = [[3.0, 3.0], [2.0, 2.0], [1.0, 1.0], [0.0, 0.0]];
        let mut nan = ok;
        nan[2][1] = f64::NAN;
        let e = preprocess(vec![raw("a", &ok), raw("b", &nan)]).unwrap_err().to_string();
        assert!(e.contains("demo 'b', sample 2") && e.contains("NaN"), "{e}");
        let mut inf = ok;
        inf[1][0] = f64::INFINITY;
        let e = preprocess(vec![raw("c", &inf)]).unwrap_err().to_string();
        assert!(e.contains("demo 'c', sample 1") && e.contains("inf"), "{e}");
        let mut r3 = raw("d3", &ok);
        r3.x[2] = vec![1.0, 1.0, 1.0];
        let e = preprocess(vec![raw("a", &ok), r3]).unwrap_err().to_string();
        assert!(e.contains("demo 'd3', sample 2") && e.contains("dimension 3"), "{e}");
        let still = [[1.0, 1.0]; 5];
        let e = preprocess(vec![raw("still", &still)]).unwrap_err().to_string();
        assert!(e.contains("still"), "{e}");
        let mut zv = raw("zv", &ok);
        zv.xd = Some(vec![vec![0.0, 0.0]; 4]);
        let e = preprocess(vec![zv]).unwrap_err();
        assert!(
            matches!(&e, LearnerError::Demo { demo, sample: None, problem: DemoProblem::NeverMoves } if demo == "zv"),
            "{e}"
        );
        assert!(e.to_string().contains("velocity is zero"), "{e}");
    }

    #[test]
    fn fixes_with_warnings() {
        let a = [[3.0, 3.0], [2.0, 2.0], [2.0, 2.0], [1.0, 1.0], [0.0, 0.0]];
        let b = [[3.0, -3.0], [2.0, -2.0], [1.0, -1.0], [0.5, 0.5]];
        let s = preprocess(vec![raw("a", &a), raw("b", &b)]).unwrap();
        assert!(s.warnings.iter().any(|w| w.contains("a: 1 duplicate") && w.contains("sample 2")));
        assert!(s.warnings.iter().any(|w| w.starts_with("b: ends at") && w.contains("translated")));
        for d in &s.demos {
            assert_eq!(d.x.last().unwrap(), &s.goal);
        }
        assert_eq!(s.demos[0].len(), 4);
        let one = preprocess(vec![raw("a", &a)]).unwrap();
        assert!(one.warnings.iter().any(|w| w.contains("only one demonstration")));
    }

    #[test]
    fn csv_parsing() {
        let r = parse_csv("f.csv", "t,x,y\n0,1,2\n0.1,0.5,1\n0.2,0,0\n").unwrap();
        assert_eq!(r.x[1], vec![0.5, 1.0]);
        let e = parse_csv("f.csv", "t,x,y\n0,1,2\n0.1,0.5\n").unwrap_err().to_string();
        assert!(e.contains("line 3"), "{e}");
        let e = parse_csv("g.csv", "0,1\n").unwrap_err().to_string();
        assert!(e.contains("g.csv") && e.contains("columns"), "{e}");
    }
}
