use super::*;
use lcmtypes::cdsp;
use serde_json::json;

fn write(dir: &Path, name: &str, src: &str) {
    let p = dir.join(name);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, src).unwrap();
}

fn be(parts: &[&[u8]]) -> Vec<u8> {
    parts.concat()
}

#[test]
fn a_syntax_error_names_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "ok.lcm", "package a; struct ok_t { int32_t x; }");
    write(dir.path(), "sub/bad.lcm", "package a;\nstruct bad_t {\n    int32_t x\n}\n");
    let e = TypeDb::load_dir(dir.path()).unwrap_err().to_string();
    let file = dir.path().join("sub/bad.lcm").display().to_string();
    assert_eq!(e, format!("{file}:4:1: expected `;` or `,` after member `x`, found `}}`"));
}

#[test]
fn two_definitions_of_one_name_are_refused_naming_both_files() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "one.lcm", "package a; struct dup_t { int32_t x; }");
    write(dir.path(), "two.lcm", "package a;\n\nstruct dup_t { double y; }");
    let e = TypeDb::load_dir(dir.path()).unwrap_err().to_string();
    let (one, two) = (dir.path().join("one.lcm"), dir.path().join("two.lcm"));
    assert!(e.contains(&format!("{}:3:1", two.display())), "{e}");
    assert!(e.contains(&format!("first at {}:1:12", one.display())), "{e}");
    assert!(e.contains("`a.dup_t` is defined twice"), "{e}");
}

#[test]
fn an_empty_directory_and_an_unknown_member_type_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let e = TypeDb::load_dir(dir.path()).unwrap_err().to_string();
    assert!(e.contains("no .lcm files found under"), "{e}");
    write(dir.path(), "u.lcm", "package a; struct u_t { b.missing_t m; }");
    let e = TypeDb::load_dir(dir.path()).unwrap_err().to_string();
    assert!(e.contains("has type `b.missing_t`, which no .lcm file of the set defines"), "{e}");
}

#[test]
fn a_directory_adds_types_and_overrides_compiled_ones_by_fingerprint() {
    let dir = tempfile::tempdir().unwrap();
    // the members of cdsp.sim_ack_t under another name: the same fingerprint
    let ack = lcmgen::TypeSet::from_sources(lcmtypes::catalog::LCM_SOURCES).unwrap();
    let src = ack.get("cdsp.sim_ack_t").unwrap();
    let text = lcmtypes::catalog::LCM_SOURCES.iter().find(|(f, _)| *f == "sim_ack_t.lcm").unwrap().1;
    write(dir.path(), "mine/ack.lcm", &text.replace("package cdsp;", "package mine;"));
    // and a type nesting a compiled type it does not define
    write(dir.path(), "mine/wrap.lcm", "package mine; struct wrap_t { int8_t tag; cdsp.sim_clock_t clock; }");
    let db = TypeDb::load_dir(dir.path()).unwrap();
    let bytes = cdsp::SimAck { utime: 1, tick: 3, node: "n".into(), num_published: 2 }.encode().unwrap();
    let d = db.decode(&bytes).unwrap();
    assert_eq!((d.type_name.as_str(), d.origin), ("mine.sim_ack_t", Origin::Dir));
    assert_eq!(d.value, lcmtypes::decode_any(&bytes).unwrap().1);
    assert_eq!(src.members.len(), d.value.as_object().unwrap().len());

    let fp = db.fingerprint_of("mine.wrap_t").unwrap();
    let clock = cdsp::SimClock::new(9, 1).encode().unwrap();
    let msg = be(&[&fp.to_be_bytes(), &[0xfe], &clock[8..]]);
    let d = db.decode(&msg).unwrap();
    assert_eq!(d.value["tag"], -2);
    assert_eq!(d.value["clock"], cdsp::SimClock::new(9, 1).to_json());
    // the borrowed compiled type is not taken over by the directory
    assert_eq!(db.lookup(cdsp::SimClock::FINGERPRINT).unwrap().origin, Origin::Compiled);
    assert!(db.types().iter().any(|t| t.name == "mine.wrap_t" && t.origin == Origin::Dir));
}

#[test]
fn a_catalog_decodes_what_this_build_lacks() {
    let mut db = TypeDb::compiled_without(&["cdsp.heartbeat_t", "cdsp.gmm_t"]).unwrap();
    let hb = cdsp::Heartbeat { node: "x".into(), sequence: 4, ..Default::default() };
    let bytes = hb.encode().unwrap();
    let e = db.decode(&bytes).unwrap_err();
    assert!(matches!(e, DecodeError::UnknownFingerprint { .. }), "{e}");
    assert!(e.to_string().contains("--types DIR"), "{e}");
    assert!(TypeDb::is_catalog(&lcmtypes::catalog::this_build_bytes(0)));
    let added = db.add_catalog_bytes(&lcmtypes::catalog::this_build_bytes(0), "log, event 0").unwrap();
    assert_eq!(added, lcmtypes::all_types().len());
    let d = db.decode(&bytes).unwrap();
    assert_eq!((d.type_name.as_str(), d.origin), ("cdsp.heartbeat_t", Origin::Catalog));
    assert_eq!(d.value, hb.to_json());
    // a nested type the build lacks comes from the catalog too
    let pm = cdsp::PoseModel::default();
    assert_eq!(db.decode(&pm.encode().unwrap()).unwrap().origin, Origin::Compiled);
    assert!(db.json_schema(cdsp::Gmm::FINGERPRINT).is_some());
    assert!(TypeDb::compiled_without(&["cdsp.nope_t"]).is_err());
}

#[test]
fn inconsistent_or_broken_catalogs_are_refused() {
    let mut db = TypeDb::empty();
    let mut cat = lcmtypes::catalog::this_build(0);
    cat.fingerprints[0] ^= 1;
    let e = db.add_catalog(&cat, "L").unwrap_err().to_string();
    assert!(e.starts_with(&format!("L: the type catalog says {} has fingerprint", cat.type_names[0])), "{e}");
    let mut cat = lcmtypes::catalog::this_build(0);
    cat.sources[2] = "package cdsp; struct broken_t { int32_t }".into();
    let e = db.add_catalog(&cat, "L").unwrap_err().to_string();
    assert!(e.starts_with(&format!("L/{}:1:41: expected a member name", cat.file_names[2])), "{e}");
    let e = db.add_catalog_bytes(&[1, 2, 3], "L").unwrap_err().to_string();
    assert!(e.starts_with("L: not a type catalog"), "{e}");
    let mut cat = lcmtypes::catalog::this_build(0);
    cat.fingerprints.pop();
    assert!(matches!(db.add_catalog(&cat, "L"), Err(LoadError::CatalogShape { .. })));
    assert!(db.types().is_empty());
}

const TREE: &str = "package t; struct node_t { string label; int32_t n; node_t children[n]; }";

fn tree_bytes(fp: u64, depth: usize) -> Vec<u8> {
    let mut b = fp.to_be_bytes().to_vec();
    for i in 0..depth {
        b.extend_from_slice(&[0, 0, 0, 2, b'a', 0]);
        b.extend_from_slice(&(i32::from(i + 1 < depth)).to_be_bytes());
    }
    b
}

#[test]
fn recursive_types_decode_to_their_depth_limit_and_no_further() {
    let mut db = TypeDb::empty();
    db.add_sources(&[("t.lcm", TREE)]).unwrap();
    let fp = db.fingerprint_of("t.node_t").unwrap();
    let d = db.decode(&tree_bytes(fp, 3)).unwrap();
    assert_eq!(
        d.value,
        json!({"label": "a", "n": 1, "children": [{"label": "a", "n": 1, "children": [{"label": "a", "n": 0, "children": []}]}]})
    );
    // run where the stack is a test thread's, not the main thread's
    let deep = std::thread::Builder::new()
        .stack_size(2 << 20)
        .spawn(move || {
            let ok = db.decode(&tree_bytes(fp, MAX_NESTING)).map(|_| ());
            let too = db.decode(&tree_bytes(fp, MAX_NESTING + 1)).unwrap_err();
            (ok, too)
        })
        .unwrap()
        .join()
        .unwrap();
    assert_eq!(deep.0, Ok(()));
    match deep.1 {
        DecodeError::TooDeep { type_name, field, max } => {
            assert_eq!((type_name.as_str(), max), ("t.node_t", MAX_NESTING));
            assert!(field.starts_with("children.children."), "{field}");
        }
        other => panic!("{other}"),
    }
}

#[test]
fn schemas_follow_the_definitions() {
    let mut db = TypeDb::compiled();
    db.add_sources(&[("t.lcm", TREE)]).unwrap();
    let s = db.json_schema(db.fingerprint_of("t.node_t").unwrap()).unwrap();
    assert_eq!(s["title"], "t.node_t");
    assert_eq!(s["properties"]["children"]["items"], json!({"$ref": "#/$defs/t.node_t"}));
    assert_eq!(s["$defs"]["t.node_t"]["properties"]["label"], json!({"type": "string"}));
    let s = db.json_schema(cdsp::EndpointState::FINGERPRINT).unwrap();
    assert_eq!(s["properties"]["position"]["minItems"], 3);
    assert_eq!(s["properties"]["position"]["items"]["type"], json!(["number", "null"]));
    assert!(s["properties"]["position"]["description"].as_str().unwrap().contains("[m]"), "{s}");
    assert_eq!(s["required"].as_array().unwrap().len(), s["properties"].as_object().unwrap().len());
    let s = db.json_schema(cdsp::PoseModel::FINGERPRINT).unwrap();
    assert_eq!(s["properties"]["position_gmm"]["type"], "object");
    assert!(db.json_schema(0).is_none());
}

#[test]
fn truncated_messages_give_the_compiled_decoders_errors() {
    let mut dynamic = TypeDb::empty();
    dynamic.add_sources(lcmtypes::catalog::LCM_SOURCES).unwrap();
    let demo = cdsp::Demonstration {
        num_samples: 2,
        num_joints: 1,
        joint_names: vec!["s0".into()],
        t: vec![0.0, 1.0],
        position: vec![[1.0; 3]; 2],
        orientation: vec![[1.0, 0.0, 0.0, 0.0]; 2],
        joint_angles: vec![vec![0.5]; 2],
        ..Default::default()
    };
    let mut pm = cdsp::PoseModel::default();
    pm.position_gmm.k = 1;
    pm.position_gmm.dim = 1;
    pm.position_gmm.priors = vec![1.0];
    pm.position_gmm.means = vec![vec![0.0]];
    pm.position_gmm.covariances = vec![vec![vec![1.0]]];
    for bytes in [demo.encode().unwrap(), pm.encode().unwrap()] {
        let full = dynamic.decode(&bytes).unwrap();
        assert_eq!(full.value, lcmtypes::decode_any(&bytes).unwrap().1);
        for cut in 0..bytes.len() {
            let ours = dynamic.decode(&bytes[..cut]).unwrap_err().to_string();
            let theirs = lcmtypes::decode_any(&bytes[..cut]).unwrap_err().to_string();
            assert_eq!(ours, theirs, "cut at {cut}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(
            dynamic.decode(&longer).unwrap_err().to_string(),
            lcmtypes::decode_any(&longer).unwrap_err().to_string()
        );
    }
}
