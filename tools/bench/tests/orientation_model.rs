//! End-to-end tests of the CDSP orientation learner, its certificate and the ODMP baseline on
//! the synthetic data set of Sect. 5.2.

use cdsp_bench::odmp::{Odmp, OdmpParams};
use cdsp_bench::orientation_bench::{angular_jerk, log_errors};
use cdsp_bench::synthetic::{generate, SyntheticConfig};
use cdsp_bench::BenchError;
use learner::error::{DataProblem, FileProblem};
use learner::orientation::{train, OrientationModel, OrientationOptions};
use learner::quat::{self, Quat};
use learner::LearnerError;
use nalgebra::Vector3;

fn demos(n: usize) -> Vec<learner::orientation_demo::OrientationDemo> {
    generate(&SyntheticConfig { n, ..SyntheticConfig::default() }).unwrap()
}

#[test]
fn cdsp_learns_certifies_and_reproduces_on_the_sphere() {
    let d = &demos(2)[1];
    let model = train(std::slice::from_ref(d), &OrientationOptions::default()).unwrap();
    let c = &model.certificate;
    assert!(c.ok, "{}", model.certificate_summary());
    assert_eq!(c.lmi_max_eig.len(), 9);
    assert!(c.lmi_max_eig.iter().all(|&v| v < 0.0));
    assert!(c.paper_lmi_max_eig.iter().all(|&v| v < 0.0));
    assert!(c.gamma_o > 0.0 && c.m_o_min_eig > 0.0);
    assert!(c.a_q_sym_min_eig.iter().all(|&v| v > 0.0));
    assert!(c.a_q_det.iter().all(|&v| v.abs() > 0.0));
    assert_eq!(c.starts_converged, c.starts_total);
    assert!(c.max_start_angle_deg > 170.0, "far starts must include errors near 180°");

    let rep = model.rollout(&d.q[0], &d.omega[0], &d.goal(), &d.times);
    assert!(rep.max_norm_deviation() < 1e-12, "{:e}", rep.max_norm_deviation());
    let (mean, _max, fin) = log_errors(d, &rep);
    assert!(mean < 3e-3, "mean log error {mean:e}");
    assert!(fin < 1e-2, "final error {fin:e}");

    // the ODMP baseline on the same demo
    let dmp = Odmp::train(d, &OdmpParams::default()).unwrap();
    let orep = dmp.rollout(&d.q[0], &d.omega[0], &d.times);
    let (omean, _, _) = log_errors(d, &orep);
    assert!(omean < 5e-3, "ODMP mean log error {omean:e}");
    assert!(angular_jerk(&rep).is_finite() && angular_jerk(&orep).is_finite());

    // a new goal: the model is goal-relative and still converges there at rest
    let q_g2 = quat::exp(&Vector3::new(0.3, -0.2, 0.5)) * d.goal();
    let run = model.run_to_convergence(&d.q[0], &Vector3::zeros(), &q_g2, 30.0, 1e-3);
    assert!(run.converged, "final angle {}", run.final_angle);
    assert!(run.max_v_increase <= 1e-9, "V increased by {:e}", run.max_v_increase);

    // save / load
    let json = model.to_json().unwrap();
    let back = OrientationModel::from_json(&json, "mem").unwrap();
    let (w, e) = (Vector3::new(0.1, -0.3, 0.2), Vector3::new(0.4, 0.1, -0.2));
    assert_eq!(model.omega_dot(&w, &e), back.omega_dot(&w, &e));
    let bad = json.replace("\"version\": 1", "\"version\": 99");
    assert!(matches!(
        OrientationModel::from_json(&bad, "mem"),
        Err(LearnerError::BadFile {
            problem: FileProblem::UnsupportedVersion { version: 99, newest: 1 },
            ..
        })
    ));

    // the certificate notices a model that pushes away from the goal
    let mut broken = back.clone();
    for a in &mut broken.a {
        for i in 0..3 {
            for j in 3..6 {
                a[(i, j)] = -a[(i, j)];
            }
        }
    }
    let cert = broken.check(&Default::default(), 1);
    assert!(!cert.ok);
}

#[test]
fn trained_models_are_deterministic() {
    let d = &demos(1)[0];
    let opts = OrientationOptions { refine_iterations: 1, ..OrientationOptions::default() };
    let a = train(std::slice::from_ref(d), &opts).unwrap();
    let b = train(std::slice::from_ref(d), &opts).unwrap();
    assert_eq!(a.to_json().unwrap(), b.to_json().unwrap());
}

#[test]
fn bad_settings_are_refused() {
    let d = &demos(1)[0];
    let too_many = OrientationOptions { k: 400, ..OrientationOptions::default() };
    match train(std::slice::from_ref(d), &too_many) {
        Err(LearnerError::Data { fit, problem }) => {
            assert!(fit.contains("orientation GMM"), "{fit}");
            assert!(matches!(problem, DataProblem::FewerSamplesThanParameters { k: 400, .. }), "{problem}");
        }
        other => panic!("expected InvalidData, got {:?}", other.map(|_| ())),
    }
    let kappa = OrientationOptions { kappa: 0.9, ..OrientationOptions::default() };
    assert!(matches!(
        train(std::slice::from_ref(d), &kappa),
        Err(LearnerError::Setting { setting: "orientation kappa", .. })
    ));
    assert!(matches!(train(&[], &OrientationOptions::default()), Err(LearnerError::NoDemos { .. })));
    let e = Odmp::train(d, &OdmpParams { n_kernels: 1, ..OdmpParams::default() }).unwrap_err();
    assert!(matches!(e, BenchError::Setting { setting: "ODMP n_kernels", .. }), "{e}");
}

#[test]
fn synthetic_data_set_is_seeded_and_exports_csv() {
    let cfg = SyntheticConfig { n: 3, ..SyntheticConfig::default() };
    let a = generate(&cfg).unwrap();
    assert_eq!(a, generate(&cfg).unwrap());
    assert_ne!(a, generate(&SyntheticConfig { seed: 99, ..cfg.clone() }).unwrap());
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("traj_0.csv");
    a[0].write_csv(&p).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.starts_with("t,qw,qx,qy,qz,wx,wy,wz\n"));
    assert_eq!(text.lines().count(), cfg.samples + 1);
    let (back, warnings) = learner::orientation_demo::OrientationDemo::read_csv(&p).unwrap();
    assert!(warnings.is_empty());
    assert_eq!(back.q, a[0].q);
    assert!(a.iter().all(|d| d.q[0].dot(&d.goal()) >= 0.0));
    let _ = Quat::identity();
}
