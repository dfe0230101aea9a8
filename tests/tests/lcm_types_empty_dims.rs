//! Arrays whose elements encode to no byte (an inner dimension of 0, a struct without members):
//! lcm-gen's Python encodes them, so our decoder must accept them (a `demonstration_t` with
//! `num_samples = 3` and `num_joints = 0` used to be refused as "array of 3 elements needs at
//! least 3 bytes, only 0 left"), while hostile lengths still cannot make it allocate more than
//! the input justifies: such elements draw on a per-message allowance (message length + 1024),
//! summed over every array and nesting level.

#[path = "lcm_types_support/counting_alloc.rs"]
mod counting_alloc;
#[path = "lcm_types_support/mod.rs"]
mod support;

use counting_alloc::{justified, measured};
use lcmtypes::cdsp::Demonstration;
use lcmtypes::fixtures::lcmtest::EmptyRows;
use lcmtypes::wire::{Reader, Writer, ZERO_SIZE_SLACK};
use lcmtypes::{DecodeError, FieldProblem, LcmMessage};
use serde_json::Value;
use support::*;

/// The message of the issue: three samples of an arm with no joints.
fn demonstration_without_joints() -> Demonstration {
    Demonstration {
        utime: 1_700_000_000_000_000,
        task: "wire-insertion".into(),
        demo_id: 4,
        arm: "left".into(),
        num_samples: 3,
        num_joints: 0,
        joint_names: vec![],
        t: vec![0.0, 0.01, 0.02],
        position: vec![[0.5, 0.1, 0.2], [0.51, 0.1, 0.2], [0.52, 0.1, 0.2]],
        orientation: vec![[1.0, 0.0, 0.0, 0.0]; 3],
        joint_angles: vec![vec![]; 3],
    }
}

fn empty_rows(rows_n: i32, a: i32, b: i32, num_nothing: i32) -> EmptyRows {
    use lcmtypes::fixtures::lcmtest::Empty;
    EmptyRows {
        rows_n,
        rows_m: 0,
        rows: vec![vec![]; rows_n as usize],
        a,
        b,
        c: 0,
        cube: vec![vec![vec![]; b as usize]; a as usize],
        num_nothing,
        nothing: vec![Empty {}; num_nothing as usize],
    }
}

#[test]
fn empty_inner_dimensions_encoded_by_lcm_gen_python_decode() {
    let demo = demonstration_without_joints();
    let rows = empty_rows(3, 2, 3, 5);
    let cases = vec![
        ("cdsp.demonstration_t".to_string(), demo.to_json(), demo.encode().unwrap()),
        ("lcmtest.empty_rows_t".to_string(), rows.to_json(), rows.encode().unwrap()),
        // nearly all of a 32-byte message's allowance of 32 + 1024: 1000 + 6 + 6 × 8 elements
        {
            let r = empty_rows(1000, 6, 8, 0);
            ("lcmtest.empty_rows_t".to_string(), r.to_json(), r.encode().unwrap())
        },
    ];
    let ppath = python_types();
    let py = python_round_trip(ppath.path(), &cases);
    for ((name, value, ours), (py_bytes, py_decoded)) in cases.iter().zip(&py) {
        assert_eq!(hex(py_bytes), hex(ours), "{name}: lcm-gen's Python encodes {value} differently");
        assert_eq!(py_decoded, value, "{name}: lcm-gen's Python decodes our bytes differently");
        let (n, decoded) =
            decode_any(py_bytes).unwrap_or_else(|e| panic!("{name}: lcm-gen's bytes refused: {e}"));
        assert_eq!(n, name);
        assert_eq!(&decoded, value);
    }
    assert_eq!(Demonstration::decode(&py[0].0).unwrap(), demo);
    assert_eq!(EmptyRows::decode(&py[1].0).unwrap(), rows);
    assert_eq!(py[2].0.len(), 8 + 6 * 4);
    assert_eq!(EmptyRows::decode(&py[2].0).unwrap().rows.len(), 1000);
}

fn raw_empty_rows(rows_n: i32, a: i32, b: i32, num_nothing: i32) -> Vec<u8> {
    let mut w = Writer::new();
    w.u64(EmptyRows::FINGERPRINT);
    for v in [rows_n, 0, a, b, 0, num_nothing] {
        w.i32(v);
    }
    w.into_bytes()
}

/// The field error of decoding `bytes` with the generated code, and the largest allocation of
/// it or of the run-time decoder (`lcm_typedb`), which must fail with the same message.
fn problem(bytes: &[u8]) -> (String, FieldProblem, usize) {
    let (r, largest) = measured(|| EmptyRows::decode(bytes));
    let dirs = compiled_dirs();
    let mut db = lcm_typedb::TypeDb::empty();
    db.add_dirs(&dirs.iter().map(|d| d.as_path()).collect::<Vec<_>>()).unwrap();
    let (dynamic, largest_dynamic) = measured(|| db.decode(bytes));
    match r {
        Err(DecodeError::Field { field, problem, .. }) => {
            let e = DecodeError::Field {
                type_name: "lcmtest.empty_rows_t",
                field: field.clone(),
                problem: problem.clone(),
            };
            assert_eq!(dynamic.unwrap_err().to_string(), e.to_string());
            (field, problem, largest.max(largest_dynamic))
        }
        other => panic!("expected a field error, got {other:?}"),
    }
}

#[test]
fn hostile_counts_of_empty_elements_are_refused_without_allocating() {
    // i32::MAX empty rows in a 32-byte message
    let b = raw_empty_rows(i32::MAX, 0, 0, 0);
    let (field, p, largest) = problem(&b);
    assert_eq!(field, "rows");
    assert_eq!(
        p,
        FieldProblem::TooManyEmptyElements {
            count: i32::MAX as usize,
            left: 32 + 1024,
            allowance: 32 + 1024
        }
    );
    assert!(largest <= justified(b.len()), "allocated {largest} bytes");
    assert!(p.to_string().contains("allowance of 1056 such elements"), "{p}");

    // exactly the allowance is accepted, one more is not
    let allowance = Reader::zero_size_allowance(32);
    assert_eq!(allowance, 32 + ZERO_SIZE_SLACK);
    let ok = raw_empty_rows(allowance as i32, 0, 0, 0);
    let (r, largest) = measured(|| EmptyRows::decode(&ok));
    assert_eq!(r.unwrap().rows.len(), allowance);
    assert!(largest <= justified(ok.len()), "allocated {largest} bytes");
    let (field, _, _) = problem(&raw_empty_rows(allowance as i32 + 1, 0, 0, 0));
    assert_eq!(field, "rows");

    // the allowance is shared by every array of the message: rows take 1000, cube's outer
    // dimension 50, which leaves 6: two of its 50 elements get their 3 inner rows, the third not
    let b = raw_empty_rows(1000, 50, 3, 0);
    let (field, p, largest) = problem(&b);
    assert_eq!(field, "cube");
    assert_eq!(p, FieldProblem::TooManyEmptyElements { count: 3, left: 0, allowance: 1056 });
    assert!(largest <= justified(b.len()));

    // and summed over nesting levels: 30 × 30 rows of rows are 30 + 900 elements
    let r = EmptyRows::decode(&raw_empty_rows(0, 30, 30, 0)).unwrap();
    assert_eq!((r.cube.len(), r.cube[29].len()), (30, 30));
    let (field, _, largest) = problem(&raw_empty_rows(0, 40, 40, 0));
    assert_eq!(field, "cube");
    assert!(largest <= justified(32));

    // structs without members: the same allowance; negative counts as before
    let (field, p, _) = problem(&raw_empty_rows(0, 0, 0, 1 << 30));
    assert_eq!(field, "nothing");
    assert!(matches!(p, FieldProblem::TooManyEmptyElements { count: 1073741824, .. }), "{p:?}");
    let (field, p, _) = problem(&raw_empty_rows(-3, 0, 0, 0));
    assert_eq!((field.as_str(), p), ("rows", FieldProblem::NegativeLength(-3)));

    // a demonstration whose samples claim more than the message holds is still refused where
    // its samples take bytes
    let mut b = demonstration_without_joints().encode().unwrap();
    let at = 8 + 8 + (4 + 15) + 8 + (4 + 5);
    b[at..at + 4].copy_from_slice(&i32::MAX.to_be_bytes());
    let (r, largest) = measured(|| Demonstration::decode(&b));
    match r {
        Err(DecodeError::Field { field, problem: FieldProblem::LengthExceedsInput { .. }, .. }) => {
            assert_eq!(field, "t")
        }
        other => panic!("{other:?}"),
    }
    assert!(largest <= justified(b.len()));
}

#[test]
fn sampled_values_with_empty_rows_round_trip() {
    // every fixture value where each variable length is 0 or more still round-trips
    for (rows_n, a, b, k) in [(0, 0, 0, 0), (1, 0, 5, 0), (7, 3, 0, 2), (0, 9, 9, 9)] {
        let v = empty_rows(rows_n, a, b, k);
        let bytes = v.encode().unwrap();
        assert_eq!(EmptyRows::decode(&bytes).unwrap(), v);
        let (_, json) = decode_any(&bytes).unwrap();
        let back: Value = json;
        assert_eq!(back, v.to_json());
    }
}
