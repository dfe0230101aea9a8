//! CDSP position learning on synthetic data: constraints, certificate, files, bad input, and
//! the non-monotone-distance claim. Fast (no LASA data needed).

use learner::demo::{preprocess, RawDemo};
use learner::position::{self, certify, Refine, TrainOptions, VelocityField};
use learner::sdp::{max_eig, min_eig};
use learner::LearnerError;

/// Demos of a curved motion whose Euclidean distance to the goal first *grows*: start at
/// (1, 0) + offset, swing out to about (1.3, 1.2), then come into the origin.
fn swing_demos(n_demos: usize, d3: bool) -> Vec<RawDemo> {
    (0..n_demos)
        .map(|j| {
            let off = 0.08 * j as f64;
            let n = 300;
            let t: Vec<f64> = (0..n).map(|i| i as f64 * 0.01).collect();
            let x = (0..n)
                .map(|i| {
                    let s = i as f64 / (n - 1) as f64; // 0 → 1
                    let u = 1.0 - s;
                    // a smooth arc: angle sweeps from 0 to ~π/2 while the radius first grows
                    let ang = 1.6 * s;
                    let rad = (1.0 + off) * u * (1.0 + 2.5 * s);
                    let mut p = vec![rad * ang.cos(), rad * ang.sin()];
                    if d3 {
                        p.push(0.3 * rad * (1.0 + off));
                    }
                    p
                })
                .collect();
            RawDemo { name: format!("swing {j}"), t, x, xd: None }
        })
        .collect()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn non_monotone_distance_motion_is_reproduced_with_a_certificate() {
    let set = preprocess(swing_demos(4, false)).unwrap();
    // the demos really move away from the goal first
    let d0 = &set.demos[0];
    assert!(dist(&d0.x[60], &set.goal) > dist(&d0.x[0], &set.goal) + 0.2);
    let rep = position::train(&set, &TrainOptions::default()).unwrap();
    let c = &rep.certificate;
    assert!(c.ok);
    assert!(c.lmi_max_eig.iter().all(|&e| e <= 1e-9), "{:?}", c.lmi_max_eig);
    assert!(c.m_p_min_eig > 0.0);
    assert_eq!(c.far_starts_converged, c.far_starts_total);
    // independent check of the LMIs from the exposed parameters
    let m = rep.model.m_p();
    for a in rep.model.a_mats() {
        assert!(max_eig(&(a.transpose() * &m + &m * &a + &m * rep.model.gamma)) <= 1e-9);
    }
    assert!(min_eig(&m) > 0.0);
    // the reproduction also swings out (distance grows first) and ends at the goal
    let f = |x: &[f64], o: &mut [f64]| rep.model.velocity_into(x, o);
    let (r, sea) = learner::metrics::sea_for_demo(&f, &d0.x, &set.goal, d0.dt());
    assert!(r.converged);
    let peak = r.path.iter().map(|p| dist(p, &set.goal)).fold(0.0, f64::max);
    assert!(peak > dist(&d0.x[0], &set.goal) + 0.15, "reproduction distance is monotone: peak {peak}");
    // the area enclosed by the demo with the goal is ~1; the error area must be a small part
    assert!(sea < 0.1, "SEA {sea}");
    // Eq. 23 refinement never makes the cost worse than the joint SDP
    let paper =
        position::train(&set, &TrainOptions { refine: Refine::Paper, k: 6, ..TrainOptions::default() })
            .unwrap();
    assert!(paper.cost_final <= paper.cost_sdp * (1.0 + 1e-9));
}

#[test]
fn three_dimensional_model_trains_and_certifies() {
    let set = preprocess(swing_demos(3, true)).unwrap();
    let rep = position::train(&set, &TrainOptions { k: 6, ..TrainOptions::default() }).unwrap();
    assert!(rep.certificate.ok);
    assert!(rep.certificate.far_starts_total >= 14);
    assert_eq!(rep.model.dim(), 3);
    let c2 = certify(&rep.model, set.radius(), 3.0, 16);
    assert_eq!(c2, rep.certificate);
    // The demos' extents differ per axis (z spans a third of x and y), so the warp's bumps have
    // per-axis widths: a version 3 file, which an older version number cannot carry.
    // (The trainer keeps its warp only where it follows the demos better; this one is set.)
    let mut model = rep.model.clone();
    let range = [(-1.0, 1.2), (-0.9, 1.1), (-0.3, 0.4)];
    let mut w = learner::warp::Warp::identity(3, model.goal.clone(), set.radius(), 4, 5, &range);
    let n = w.n_weights();
    w.set_weights(&(0..n).map(|i| 0.1 * (i as f64 * 0.7).sin()).collect::<Vec<_>>());
    assert!(w.has_axis_widths());
    model.warp = Some(w);
    model.rebuild().unwrap();
    let cert = certify(&model, set.radius(), 3.0, 16);
    assert!(cert.ok, "{cert:?}");
    let text = position::to_json(&model, &cert);
    assert!(text.contains("\"version\": 3") && text.contains("axis_sigma"), "{}", &text[..200]);
    let (m2, _) = position::from_json("m3.json", &text).unwrap();
    for x in [[0.3, 0.2, 0.1], [-1.0, 2.0, 0.5], [5.0, -4.0, 3.0]] {
        assert_eq!(m2.velocity(&x), model.velocity(&x));
    }
    let e = position::from_json("m2.json", &text.replacen("\"version\": 3", "\"version\": 2", 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("m2.json") && e.contains("per-axis warp widths"), "{e}");
}

#[test]
fn model_file_round_trip_and_tamper_detection() {
    let set = preprocess(swing_demos(3, false)).unwrap();
    let rep = position::train(&set, &TrainOptions { k: 6, ..TrainOptions::default() }).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.json");
    position::save(&p, &rep.model, &rep.certificate).unwrap();
    let (m2, c2) = position::load(&p).unwrap();
    assert_eq!(c2, rep.certificate);
    for x in [[0.3, 0.2], [-1.0, 2.0], [5.0, -4.0]] {
        assert_eq!(m2.velocity(&x), rep.model.velocity(&x));
    }
    // the exposed GMM is consistent with A_k, b_k (paper Sect. 3.1 parametrisation)
    let g = m2.gmm();
    let gmr = g.gmr(0..2, 2..4).unwrap();
    for (k, a) in m2.a_mats().iter().enumerate() {
        assert!((&gmr.a[k] - a).amax() < 1e-6 * (1.0 + a.amax()));
        assert!((gmr.b[k][0] - m2.b[k][0]).abs() < 1e-6 * (1.0 + m2.b[k][0].abs()));
    }
    let text = std::fs::read_to_string(&p).unwrap();
    let tampered = text.replacen("\"gamma\": ", "\"gamma\": 1", 1);
    let e = position::from_json("t.json", &tampered).unwrap_err().to_string();
    assert!(e.contains("hash mismatch"), "{e}");
    let e = position::from_json("v.json", &text.replacen("\"version\": ", "\"version\": 7", 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("is not supported"), "{e}");
    let e = position::from_json("x.json", "{}").unwrap_err().to_string();
    assert!(e.contains("x.json"), "{e}");
}

#[test]
fn bad_input_gives_clear_errors() {
    // K larger than the data supports
    let mut one = swing_demos(1, false);
    let set = preprocess(one.clone()).unwrap();
    assert!(set.warnings.iter().any(|w| w.contains("only one demonstration")));
    let e = position::train(&set, &TrainOptions { k: 40, samples_per_demo: 20, ..TrainOptions::default() })
        .unwrap_err()
        .to_string();
    assert!(e.contains("K = 40") || e.contains("fewer than"), "{e}");
    // a single demo still trains (with the warning above)
    let rep = position::train(&set, &TrainOptions { k: 3, ..TrainOptions::default() }).unwrap();
    assert!(rep.certificate.ok);
    // a demo that does not end at the goal: translated, with a warning naming it
    let mut two = swing_demos(2, false);
    for p in two[1].x.iter_mut() {
        p[0] += 0.3;
    }
    let s2 = preprocess(two).unwrap();
    assert!(s2.warnings.iter().any(|w| w.starts_with("swing 1: ends at")), "{:?}", s2.warnings);
    // NaN sample
    one[0].x[17][1] = f64::NAN;
    let e = preprocess(one).unwrap_err().to_string();
    assert!(e.contains("demo 'swing 0', sample 17"), "{e}");
    // mismatched dimensions
    let mut mix = swing_demos(2, false);
    mix[1] = swing_demos(1, true).remove(0);
    mix[1].name = "three-d".into();
    let e = preprocess(mix).unwrap_err().to_string();
    assert!(e.contains("demo 'three-d', sample 0") && e.contains("dimension 3"), "{e}");
    // bad settings
    let e = position::train(&s2, &TrainOptions { gamma: -1.0, ..TrainOptions::default() }).unwrap_err();
    assert!(
        matches!(&e, LearnerError::Setting { setting: "position gamma", value, .. } if value == "-1"),
        "{e}"
    );
}
