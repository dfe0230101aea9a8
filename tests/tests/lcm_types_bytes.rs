//! Our bytes equal lcm-gen's: for every type of `lcmtypes` and of the fixtures, seeded populated
//! values (multi-element arrays, negative and extreme numbers, unicode strings, nested and
//! recursive types) are encoded by our Rust code and by the Python code lcm-gen 1.5.3 emits,
//! and the bytes must be identical; each side also decodes the other's bytes to equal values.

#[path = "lcm_types_support/mod.rs"]
mod support;

use serde_json::{json, Value};
use support::*;

const SEEDS_PER_TYPE: u64 = 3;

#[test]
fn bytes_equal_lcm_gen_python_both_ways() {
    let set = type_set(&compiled_dirs());
    let types = compiled_types();
    let mut cases = Vec::new();
    let mut expected: Vec<(String, Value, Vec<u8>)> = Vec::new();
    for (name, _) in &types {
        for seed in 0..SEEDS_PER_TYPE {
            let value = Sampler::new(&set, seed * 1000 + name.len() as u64).value(name);
            let bytes = encode_json(name, &value);
            // our own round trip first
            let (decoded_name, decoded) = decode_any(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(decoded_name, *name);
            assert_eq!(decoded, value, "{name}: Rust decode(encode(v)) != v");
            cases.push(json!({"type": name, "value": value, "hex": hex(&bytes)}));
            expected.push((name.to_string(), value, bytes));
        }
    }
    let ppath = python_types();
    let dir = tempfile::tempdir().unwrap();
    let cases_path = dir.path().join("cases.json");
    let out_path = dir.path().join("out.json");
    std::fs::write(&cases_path, serde_json::to_string(&cases).unwrap()).unwrap();
    crosscheck(&[
        "bytes",
        ppath.path().to_str().unwrap(),
        cases_path.to_str().unwrap(),
        out_path.to_str().unwrap(),
    ]);
    let out: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(out.len(), expected.len());
    let mut total_bytes = 0;
    for ((name, value, bytes), o) in expected.iter().zip(&out) {
        assert_eq!(o["type"], json!(name));
        let py_hex = o["py_hex"].as_str().unwrap();
        assert_eq!(py_hex, hex(bytes), "{name}: lcm-gen's Python encodes {value} differently");
        // Python decoded our bytes to the same values
        assert_eq!(&o["decoded"], value, "{name}: lcm-gen's Python decodes our bytes differently");
        // we decode Python's bytes to the same values
        let py_bytes = unhex(py_hex);
        let (_, ours) =
            decode_any(&py_bytes).unwrap_or_else(|e| panic!("{name}: decoding lcm-gen's bytes: {e}"));
        assert_eq!(&ours, value, "{name}: our decoding of lcm-gen's bytes");
        total_bytes += bytes.len();
    }
    eprintln!("{} cases over {} types, {total_bytes} bytes compared", expected.len(), types.len());
}

#[test]
fn typed_values_decode_lcm_gen_python_bytes() {
    // A hand-written value through the typed API, to show the Rust side as users see it.
    use lcmtypes::cdsp::JointCommand;
    use lcmtypes::LcmMessage;
    let cmd = JointCommand {
        utime: -5,
        arm: "left".into(),
        mode: JointCommand::VELOCITY,
        num_joints: 2,
        names: vec!["left_s0".into(), "left_é1".into()],
        command: vec![0.5, -1.25],
        speed_ratio: 0.3,
    };
    let bytes = cmd.encode().unwrap();
    let ppath = python_types();
    let dir = tempfile::tempdir().unwrap();
    let cases_path = dir.path().join("cases.json");
    let out_path = dir.path().join("out.json");
    let cases = json!([{"type": "cdsp.joint_command_t", "value": cmd.to_json(), "hex": hex(&bytes)}]);
    std::fs::write(&cases_path, cases.to_string()).unwrap();
    crosscheck(&[
        "bytes",
        ppath.path().to_str().unwrap(),
        cases_path.to_str().unwrap(),
        out_path.to_str().unwrap(),
    ]);
    let out: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(JointCommand::decode(&unhex(out[0]["py_hex"].as_str().unwrap())).unwrap(), cmd);
    assert_eq!(out[0]["decoded"]["names"], json!(["left_s0", "left_é1"]));
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}
