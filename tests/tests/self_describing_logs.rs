//! Session logs describe their own types: the lockstep session recorder writes this build's type
//! catalog (`lcmtypes::catalog`, channel `CDSP_TYPE_CATALOG`) as its first event, and a reader
//! that lacks some of the types (here a `TypeDb` of the compiled types without `pose_model_t`
//! and `gmm_t`, as an older build would be) decodes every event from those definitions, to the
//! same JSON as the compiled decoders. Without the catalog the same reader cannot.

use lcm_typedb::{DecodeError, Origin, TypeDb};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::recorder::Recorder;
use nodes::lcm::eventlog::{EventLog, LogEvent};

fn pose_model() -> cdsp::PoseModel {
    let mut pm = cdsp::PoseModel { task: "pouring".into(), gamma_p: 0.5, ..Default::default() };
    pm.position_gmm.k = 2;
    pm.position_gmm.dim = 3;
    pm.position_gmm.priors = vec![0.25, 0.75];
    pm.position_gmm.means = vec![vec![0.1, 0.2, 0.3], vec![-1.0, 0.0, 1e-9]];
    pm.position_gmm.covariances =
        vec![vec![vec![1.0, 0.0, 0.0], vec![0.0, 2.0, 0.0], vec![0.0, 0.0, 3.0]]; 2];
    pm
}

/// A log as this build writes it: the recorder's own first event, then the session.
fn session_log(path: &std::path::Path) -> Vec<Vec<u8>> {
    drop(Recorder::create(path).unwrap());
    let msgs = vec![
        cdsp::Heartbeat { node: "trainer".into(), sequence: 1, ..Default::default() }.encode().unwrap(),
        pose_model().encode().unwrap(),
        cdsp::SimClock::new(10_000, 1).encode().unwrap(),
    ];
    let mut w = EventLog::append(path).unwrap();
    for (i, (ch, m)) in ["HEARTBEAT_TRAINER", "POSE_MODEL", "SIM_CLOCK"].iter().zip(&msgs).enumerate() {
        w.write(&LogEvent {
            eventnum: 0,
            timestamp: 10_000 * i as i64,
            channel: ch.to_string(),
            data: m.clone(),
        })
        .unwrap();
    }
    msgs
}

#[test]
fn a_recorded_log_decodes_from_its_own_catalog_in_a_build_that_lacks_its_types() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("session.recorded.lcmlog");
    let msgs = session_log(&path);
    let events = EventLog::open(&path).unwrap().read_all().unwrap();
    assert_eq!(events.len(), 4);
    assert_eq!(events[0].channel, lcm_typedb::CATALOG_CHANNEL);
    assert_eq!(events[0].timestamp, 0);
    assert!(TypeDb::is_catalog(&events[0].data));

    // The older build without the catalog: the pose model is unknown to it.
    let old = TypeDb::compiled_without(&["cdsp.pose_model_t", "cdsp.gmm_t"]).unwrap();
    match old.decode(&msgs[1]) {
        Err(DecodeError::UnknownFingerprint { found, .. }) => assert_eq!(found, cdsp::PoseModel::FINGERPRINT),
        other => panic!("{other:?}"),
    }
    assert_eq!(old.decode(&msgs[0]).unwrap().origin, Origin::Compiled);

    // The same build reading the log event by event, learning the catalog first.
    let mut db = old.clone();
    let mut decoded = Vec::new();
    for ev in &events {
        if TypeDb::is_catalog(&ev.data) {
            db.add_catalog_bytes(&ev.data, &format!("{} event {}", path.display(), ev.eventnum)).unwrap();
        }
        decoded.push(db.decode(&ev.data).unwrap());
    }
    assert_eq!(decoded[0].type_name, "cdsp.type_catalog_t");
    assert_eq!(decoded[2].type_name, "cdsp.pose_model_t");
    assert_eq!(decoded[2].origin, Origin::Catalog);
    assert_eq!(decoded[2].value, pose_model().to_json());
    assert_eq!(decoded[2].value["position_gmm"]["means"][1][2], 1e-9);
    for (d, m) in decoded[1..].iter().zip(&msgs) {
        assert_eq!(d.value, lcmtypes::decode_any(m).unwrap().1);
    }
    // and the catalog's definition gives the MCAP schema the build could not
    let schema = db.json_schema(cdsp::PoseModel::FINGERPRINT).unwrap();
    assert_eq!(schema["title"], "cdsp.pose_model_t");
    assert!(old.json_schema(cdsp::PoseModel::FINGERPRINT).is_none());
}

#[test]
fn a_type_whose_definition_changed_decodes_from_the_catalog_of_the_build_that_wrote_it() {
    // A newer build whose heartbeat_t gained a member: its fingerprint is not this build's.
    let mut cat = lcmtypes::catalog::this_build(0);
    let i = cat.file_names.iter().position(|f| f == "heartbeat_t.lcm").unwrap();
    cat.sources[i] = cat.sources[i].replace("int64_t errors;", "int64_t errors;\n    float   load;");
    let set = lcmgen::TypeSet::from_sources(&[("h.lcm", cat.sources[i].as_str())]).unwrap();
    let newer = set.fingerprint("cdsp.heartbeat_t").unwrap();
    assert_ne!(newer, cdsp::Heartbeat::FINGERPRINT);
    let j = cat.type_names.iter().position(|n| n == "cdsp.heartbeat_t").unwrap();
    cat.fingerprints[j] = newer as i64;

    let mut hb = cdsp::Heartbeat { node: "driver".into(), errors: 3, ..Default::default() }.encode().unwrap();
    hb[..8].copy_from_slice(&newer.to_be_bytes());
    hb.extend_from_slice(&0.75f32.to_be_bytes());

    let mut db = TypeDb::compiled();
    assert!(db.decode(&hb).is_err());
    db.add_catalog(&cat, "newer build").unwrap();
    let d = db.decode(&hb).unwrap();
    assert_eq!((d.type_name.as_str(), d.origin), ("cdsp.heartbeat_t", Origin::Catalog));
    assert_eq!(d.value["load"], 0.75);
    assert_eq!(d.value["errors"], 3);
    // this build's own heartbeat_t is still decoded by the compiled code
    let own = cdsp::Heartbeat::default().encode().unwrap();
    assert_eq!(db.decode(&own).unwrap().origin, Origin::Compiled);
}
