//! Hostile bytes: truncated at every offset, wrong fingerprints, negative and huge lengths, bad
//! UTF-8, missing or inner NULs, trailing bytes, over 2^28 bytes, random mutations: decoding
//! returns an error naming the type and field, never panics, and never allocates more than the
//! input can justify (measured with a counting allocator). Also encode-side errors and proptest
//! round trips.
//!
//! `CDSP_LCM_STRESS_ITERS=N` sets the number of iterations of the seeded random-mutation stress
//! test (default 20000; CI can raise it, see docs/fuzz.md).

#[path = "lcm_types_support/counting_alloc.rs"]
mod counting_alloc;
#[path = "lcm_types_support/mod.rs"]
mod support;

use counting_alloc::{justified, measured};
use lcmtypes::cdsp::{Gmm, Heartbeat, JointState, PoseModel};
use lcmtypes::wire::Writer;
use lcmtypes::{DecodeError, EncodeError, FieldProblem, LcmMessage};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use support::*;

fn samples() -> Vec<(&'static str, Vec<u8>)> {
    let set = type_set(&compiled_dirs());
    compiled_types()
        .into_iter()
        .map(|(name, _)| (name, encode_json(name, &Sampler::new(&set, 7).value(name))))
        .collect()
}

#[test]
fn truncated_at_every_offset_is_an_error() {
    for (name, bytes) in samples() {
        for cut in 0..bytes.len() {
            let (r, largest) = measured(|| decode_any(&bytes[..cut]));
            let e = r.expect_err(&format!("{name} truncated to {cut} of {} bytes decoded", bytes.len()));
            assert!(largest <= justified(cut), "{name} cut at {cut}: allocated {largest} bytes");
            if cut < 8 {
                assert_eq!(e, DecodeError::TooShort { len: cut });
            } else {
                assert!(e.to_string().starts_with(name), "{name} cut at {cut}: {e}");
            }
        }
        assert!(decode_any(&bytes).is_ok());
    }
}

#[test]
fn wrong_fingerprint_is_refused() {
    let hb = Heartbeat { node: "x".into(), ..Default::default() };
    let mut b = hb.encode().unwrap();
    b[3] ^= 0x10;
    match Heartbeat::decode(&b) {
        Err(DecodeError::WrongFingerprint { type_name: "cdsp.heartbeat_t", expected, found }) => {
            assert_eq!(expected, Heartbeat::FINGERPRINT);
            assert_eq!(found, Heartbeat::FINGERPRINT ^ (0x10 << 32));
        }
        other => panic!("{other:?}"),
    }
    let e = lcmtypes::decode_any(&b).unwrap_err();
    assert!(matches!(e, DecodeError::UnknownFingerprint { .. }), "{e}");
    assert!(e.to_string().contains("none of the"), "{e}");
    // another type's bytes under this type's decoder
    let js = JointState::default().encode().unwrap();
    assert!(matches!(Heartbeat::decode(&js), Err(DecodeError::WrongFingerprint { .. })));
}

/// A joint_state_t body up to and including num_joints.
fn joint_state_prefix(num_joints: i32) -> Writer {
    let mut w = Writer::new();
    w.u64(JointState::FINGERPRINT);
    w.i64(1);
    w.string("left").unwrap();
    w.i32(1);
    w.boolean(false);
    w.i32(num_joints);
    w
}

#[test]
fn negative_and_huge_lengths_are_refused_without_allocating() {
    let b = joint_state_prefix(-1).into_bytes();
    match JointState::decode(&b) {
        Err(DecodeError::Field {
            type_name: "cdsp.joint_state_t",
            field,
            problem: FieldProblem::NegativeLength(-1),
        }) => {
            assert_eq!(field, "name")
        }
        other => panic!("{other:?}"),
    }
    let mut w = joint_state_prefix(i32::MAX);
    w.bytes(&[0u8; 64]);
    let b = w.into_bytes();
    let (r, largest) = measured(|| JointState::decode(&b));
    match r {
        Err(DecodeError::Field {
            problem: FieldProblem::LengthExceedsInput { count, remaining, .. },
            ..
        }) => {
            assert_eq!(count, i32::MAX as usize);
            assert_eq!(remaining, 64);
        }
        other => panic!("{other:?}"),
    }
    assert!(largest <= justified(b.len()), "allocated {largest}");

    // a GMM whose k and dim multiply past any memory: elem_min saturates instead of overflowing
    let mut w = Writer::new();
    w.u64(Gmm::FINGERPRINT);
    w.i32(i32::MAX);
    w.i32(i32::MAX);
    w.bytes(&[0u8; 32]);
    let b = w.into_bytes();
    let (r, largest) = measured(|| Gmm::decode(&b));
    assert!(
        matches!(r, Err(DecodeError::Field { problem: FieldProblem::LengthExceedsInput { .. }, .. })),
        "{r:?}"
    );
    assert!(largest <= justified(b.len()));

    // an int64 length of i64::MAX (kitchen sink's blob) and a huge string length
    let set = type_set(&compiled_dirs());
    let mut v = Sampler::new(&set, 1).value("lcmtest.kitchen_sink_t");
    v["n64"] = serde_json::json!(0);
    v["blob"] = serde_json::json!([]);
    let ok = encode_json("lcmtest.kitchen_sink_t", &v);
    // n64 sits right after n8 (1 byte) and n16 (2 bytes); find it by re-encoding with a marker
    v["n64"] = serde_json::json!(1);
    v["blob"] = serde_json::json!([0xAB]);
    let marked = encode_json("lcmtest.kitchen_sink_t", &v);
    let at = ok.iter().zip(&marked).position(|(a, b)| a != b).unwrap() - 7;
    let mut huge = ok.clone();
    huge[at..at + 8].copy_from_slice(&i64::MAX.to_be_bytes());
    let (r, largest) = measured(|| decode_any(&huge));
    let e = r.unwrap_err();
    assert!(e.to_string().contains("lcmtest.kitchen_sink_t.blob"), "{e}");
    assert!(largest <= justified(huge.len()));
    let mut w = Writer::new();
    w.u64(Heartbeat::FINGERPRINT);
    w.i64(0);
    w.i32(i32::MAX);
    w.bytes(b"abc\0");
    let b = w.into_bytes();
    let (r, largest) = measured(|| Heartbeat::decode(&b));
    assert!(matches!(r, Err(DecodeError::Field { problem: FieldProblem::Truncated { .. }, .. })), "{r:?}");
    assert!(largest <= justified(b.len()));
}

fn heartbeat_with_node(raw: &[u8], len: i32) -> Vec<u8> {
    let mut w = Writer::new();
    w.u64(Heartbeat::FINGERPRINT);
    w.i64(0);
    w.i32(len);
    w.bytes(raw);
    w.bytes(&[0u8; 64]);
    w.into_bytes()
}

fn node_problem(b: &[u8]) -> FieldProblem {
    match Heartbeat::decode(b) {
        Err(DecodeError::Field { type_name: "cdsp.heartbeat_t", field, problem }) if field == "node" => {
            problem
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_strings_are_refused() {
    assert_eq!(
        node_problem(&heartbeat_with_node(&[0xff, 0xfe, 0], 3)),
        FieldProblem::BadUtf8 { valid_up_to: 0 }
    );
    assert_eq!(node_problem(&heartbeat_with_node(b"abc", 3)), FieldProblem::MissingNul { len: 3 });
    assert_eq!(node_problem(&heartbeat_with_node(b"a\0c\0", 4)), FieldProblem::InteriorNul { at: 1 });
    assert_eq!(node_problem(&heartbeat_with_node(b"", 0)), FieldProblem::BadStringLength(0));
    assert_eq!(node_problem(&heartbeat_with_node(b"", -7)), FieldProblem::BadStringLength(-7));
    let e = Heartbeat::decode(&heartbeat_with_node(&[b'o', b'k', 0xc3, 0], 4)).unwrap_err();
    assert_eq!(e.to_string(), "cdsp.heartbeat_t.node: string is not valid UTF-8 (error after 2 valid bytes)");
}

#[test]
fn oversized_and_trailing_bytes_are_refused() {
    let big = vec![0u8; lcmtypes::MAX_MESSAGE_SIZE + 1];
    assert_eq!(decode_any(&big).unwrap_err(), DecodeError::TooLarge { len: big.len() });
    assert!(matches!(JointState::decode(&big), Err(DecodeError::TooLarge { .. })));
    let mut b = Heartbeat::default().encode().unwrap();
    b.push(0);
    assert_eq!(
        Heartbeat::decode(&b).unwrap_err(),
        DecodeError::TrailingBytes { type_name: "cdsp.heartbeat_t", extra: 1 }
    );
    // an encoding over 2^28 bytes is refused too
    let huge = lcmtypes::fixtures::lcmtest::KitchenSink {
        n64: 1 << 28,
        blob: vec![0; 1 << 28],
        ..Default::default()
    };
    assert!(matches!(huge.encode(), Err(EncodeError::TooLarge { .. })));
}

#[test]
fn encode_refuses_inconsistent_values_and_says_which_field() {
    let js = JointState { num_joints: 2, name: vec!["a".into()], ..Default::default() };
    let e = js.encode().unwrap_err();
    assert_eq!(
        e.to_string(),
        "cdsp.joint_state_t.name: has 1 elements but its length member `num_joints` is 2: set `num_joints` to the array's length"
    );
    let js = JointState { num_joints: -1, ..Default::default() };
    assert!(matches!(js.encode(), Err(EncodeError::LengthMismatch { expected: -1, actual: 0, .. })));
    let hb = Heartbeat { node: "a\0b".into(), ..Default::default() };
    assert_eq!(
        hb.encode().unwrap_err().to_string(),
        "cdsp.heartbeat_t.node: string has a NUL byte at byte 1, which LCM strings cannot carry"
    );
    // nested: the path goes through the outer field
    let mut pm = PoseModel::default();
    pm.position_gmm.k = 1;
    let e = pm.encode().unwrap_err().to_string();
    assert!(
        e.starts_with("cdsp.pose_model_t.position_gmm.priors: has 0 elements but its length member `k` is 1"),
        "{e}"
    );
    // inner dimensions are checked too
    let g = Gmm {
        k: 1,
        dim: 2,
        priors: vec![1.0],
        means: vec![vec![0.0; 3]],
        covariances: vec![vec![vec![0.0; 2]; 2]],
    };
    assert!(g
        .encode()
        .unwrap_err()
        .to_string()
        .starts_with("cdsp.gmm_t.means: has 3 elements but its length member `dim` is 2"));
}

#[test]
fn json_errors_name_the_path() {
    let mut v = JointState::default().to_json();
    v["position"] = serde_json::json!([1.0, "x"]);
    let e = lcmtypes::encode_json("cdsp.joint_state_t", &v).unwrap_err().to_string();
    assert_eq!(e, "JSON for cdsp.joint_state_t: at `.position[1]`: expected a number, found \"x\"");
    let mut v = JointState::default().to_json();
    v["positon"] = serde_json::json!([]);
    let e = lcmtypes::encode_json("cdsp.joint_state_t", &v).unwrap_err().to_string();
    assert!(e.contains("unknown field `positon`"), "{e}");
    let e = lcmtypes::encode_json("cdsp.nope_t", &v).unwrap_err().to_string();
    assert!(e.contains("unknown LCM type `cdsp.nope_t`"));
    let mut v = lcmtypes::cdsp::EndpointState::default().to_json();
    v["position"] = serde_json::json!([1.0, 2.0]);
    let e = lcmtypes::encode_json("cdsp.endpoint_state_t", &v).unwrap_err().to_string();
    assert!(e.contains("expected a list of exactly 3 elements, found 2"), "{e}");
}

/// Flips, inserts and deletes random bytes of valid messages; every outcome must be an error or
/// a value that re-encodes to a message that decodes to the same value.
fn mutate_and_check(rng: &mut ChaCha8Rng, base: &[u8]) -> bool {
    let mut b = base.to_vec();
    for _ in 0..rng.gen_range(1..4) {
        match rng.gen_range(0..4) {
            0 if !b.is_empty() => {
                let i = rng.gen_range(0..b.len());
                b[i] = rng.gen();
            }
            1 => {
                let i = rng.gen_range(0..=b.len());
                b.insert(i, rng.gen());
            }
            2 if b.len() > 8 => {
                let i = rng.gen_range(8..b.len());
                b.remove(i);
            }
            _ if b.len() > 12 => {
                // a length-like field: a big or negative int32 somewhere after the fingerprint
                let i = rng.gen_range(8..b.len() - 4);
                let v: i32 =
                    *[i32::MAX, i32::MIN, -1, 0x7fff_0000, 1 << 20].get(rng.gen_range(0..5)).unwrap();
                b[i..i + 4].copy_from_slice(&v.to_be_bytes());
            }
            _ => {}
        }
    }
    let (r, largest) = measured(|| decode_any(&b));
    assert!(largest <= justified(b.len()), "allocated {largest} for {} bytes", b.len());
    if let Ok((name, json)) = r {
        let again = encode_json(name, &json);
        let (name2, json2) =
            decode_any(&again).unwrap_or_else(|e| panic!("{name}: re-encoded value does not decode: {e}"));
        assert_eq!(name2, name);
        assert_eq!(json2, json);
        assert_eq!(encode_json(name, &json2), again);
        return true;
    }
    false
}

#[test]
fn seeded_random_mutations_never_panic() {
    let iters: u64 =
        std::env::var("CDSP_LCM_STRESS_ITERS").ok().and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let bases = samples();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
    let mut decoded = 0u64;
    for i in 0..iters {
        let (_, base) = &bases[(i as usize) % bases.len()];
        decoded += mutate_and_check(&mut rng, base) as u64;
    }
    // the mutations must also reach the success path (e.g. a flipped float or string byte)
    assert!(decoded * 50 > iters, "only {decoded} of {iters} mutated messages decoded");
    eprintln!("{decoded} of {iters} mutated messages still decoded (and round-tripped)");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn round_trip_of_sampled_values(seed in any::<u64>(), which in 0usize..64) {
        let set = type_set(&compiled_dirs());
        let types = compiled_types();
        let (name, _) = types[which % types.len()];
        let v = Sampler::new(&set, seed).value(name);
        let bytes = encode_json(name, &v);
        let (n, back) = decode_any(&bytes).unwrap();
        prop_assert_eq!(n, name);
        prop_assert_eq!(&back, &v);
        prop_assert_eq!(encode_json(name, &back), bytes);
    }

    #[test]
    fn typed_round_trip(utime in any::<i64>(), names in proptest::collection::vec(".*", 0..5), x in any::<f64>().prop_filter("not NaN", |x| !x.is_nan()), clamped in any::<bool>()) {
        let n = names.len();
        let names: Vec<String> = names.into_iter().map(|s| s.replace('\0', "")).collect();
        let js = JointState { utime, arm: "right".into(), mode: JointState::TEACH, clamped, num_joints: n as i32, name: names, position: vec![x; n], velocity: vec![-x; n], effort: vec![0.5; n] };
        let b = js.encode().unwrap();
        prop_assert_eq!(JointState::decode(&b).unwrap(), js);
    }

    #[test]
    fn arbitrary_bytes_after_a_real_fingerprint_never_panic(which in 0usize..64, tail in proptest::collection::vec(any::<u8>(), 0..256)) {
        let types = compiled_types();
        let (_, fp) = types[which % types.len()];
        let mut b = fp.to_be_bytes().to_vec();
        b.extend_from_slice(&tail);
        let (r, largest) = measured(|| decode_any(&b));
        prop_assert!(largest <= justified(b.len()));
        if let Ok((name, json)) = r {
            prop_assert_eq!(decode_any(&encode_json(name, &json)).unwrap().1, json);
        }
    }
}

/// With `CDSP_LCM_WRITE_CORPUS=DIR`, writes one valid message of every type (three seeds each)
/// into DIR: the seed corpus of the cargo-fuzz target (docs/fuzz.md).
#[test]
fn write_fuzz_seed_corpus_when_asked() {
    let Some(dir) = std::env::var_os("CDSP_LCM_WRITE_CORPUS") else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    std::fs::create_dir_all(&dir).unwrap();
    let set = type_set(&compiled_dirs());
    for (name, _) in compiled_types() {
        for seed in 0..3u64 {
            let bytes = encode_json(name, &Sampler::new(&set, seed).value(name));
            std::fs::write(dir.join(format!("{name}-{seed}")), bytes).unwrap();
        }
    }
}
