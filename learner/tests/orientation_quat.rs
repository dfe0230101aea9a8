//! Property tests of the quaternion toolkit (`learner::quat`): the identities the orientation
//! learner and its certificate rely on.

use learner::quat::{self, Quat};
use nalgebra::Vector3;
use proptest::prelude::*;

fn unit_quat() -> impl Strategy<Value = Quat> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
        .prop_filter("not too small", |(w, x, y, z)| w * w + x * x + y * y + z * z > 1e-2)
        .prop_map(|(w, x, y, z)| Quat::new(w, x, y, z).normalized().unwrap())
}

fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn product_is_associative_and_norm_multiplicative(a in unit_quat(), b in unit_quat(), c in unit_quat()) {
        let l = (a * b) * c;
        let r = a * (b * c);
        for (x, y) in l.to_array().iter().zip(r.to_array()) {
            prop_assert!((x - y).abs() < 1e-14);
        }
        prop_assert!(((a * b).norm() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn conjugate_reverses_products(a in unit_quat(), b in unit_quat()) {
        let l = (a * b).conj();
        let r = b.conj() * a.conj();
        for (x, y) in l.to_array().iter().zip(r.to_array()) {
            prop_assert!((x - y).abs() < 1e-15);
        }
        let id = a * a.conj();
        prop_assert!((id.w - 1.0).abs() < 1e-15 && id.vec().norm() < 1e-15);
    }

    #[test]
    fn exp_of_log_is_identity(q in unit_quat()) {
        // everywhere except q = -1 (the filter above keeps us well away from exactly -1)
        prop_assume!(q.w > -1.0 + 1e-9);
        let back = quat::exp(&q.log());
        for (x, y) in q.to_array().iter().zip(back.to_array()) {
            prop_assert!((x - y).abs() < 1e-13, "{q:?} -> {back:?}");
        }
    }

    #[test]
    fn log_of_exp_is_identity_below_pi(v in vec3(1.8)) {
        prop_assume!(v.norm() < std::f64::consts::PI - 1e-6);
        let back = quat::exp(&v).log();
        prop_assert!((back - v).norm() < 1e-12);
    }

    #[test]
    fn log_norm_is_half_angle(q in unit_quat()) {
        // ‖log q‖ = arccos(w) ∈ [0, π]
        prop_assert!((q.log().norm() - q.w.clamp(-1.0, 1.0).acos()).abs() < 1e-7);
    }

    #[test]
    fn exp_is_unit_and_error_vanishes_at_goal(v in vec3(10.0), q in unit_quat()) {
        prop_assert!((quat::exp(&v).norm() - 1.0).abs() < 1e-15);
        prop_assert!(quat::error(&q, &q).norm() < 1e-15);
    }

    #[test]
    fn long_integration_stays_on_the_sphere(q0 in unit_quat(), w in vec3(5.0), dw in vec3(1.0)) {
        // 20 000 exact steps with a time-varying ω and no renormalisation
        let mut q = q0;
        let dt = 1e-3;
        let mut worst: f64 = 0.0;
        for i in 0..20_000 {
            let s = (i as f64 * 1e-3).sin();
            q = quat::step(&q, &(w + dw * s), dt);
            worst = worst.max((q.norm() - 1.0).abs());
        }
        prop_assert!(worst < 1e-12, "norm drift {worst:e}");
    }

    #[test]
    fn angular_velocity_inverts_the_integrator(q0 in unit_quat(), ws in proptest::collection::vec(vec3(3.0), 2..20)) {
        let dt = 0.01;
        let mut qs = vec![q0];
        for w in &ws {
            let q = quat::step(qs.last().unwrap(), w, dt);
            qs.push(q);
        }
        let times: Vec<f64> = (0..qs.len()).map(|i| i as f64 * dt).collect();
        let est = quat::angular_velocity(&times, &qs);
        for (w, e) in ws.iter().zip(&est) {
            prop_assert!((w - e).norm() < 1e-9, "{w} vs {e}");
        }
        prop_assert_eq!(est.last().unwrap().norm(), 0.0);
    }

    #[test]
    fn error_rate_matches_finite_differences(qg in unit_quat(), q in unit_quat(), w in vec3(2.0)) {
        let e = quat::error(&qg, &q);
        prop_assume!(e.norm() < std::f64::consts::PI - 0.05 && e.norm() > 1e-3);
        let h = 1e-6;
        let ep = quat::error(&qg, &quat::step(&q, &w, h));
        let em = quat::error(&qg, &quat::step(&q, &w, -h));
        let fd = (ep - em) / (2.0 * h);
        let an = quat::error_rate(&e, &w);
        prop_assert!((fd - an).norm() < 1e-5 * (1.0 + w.norm()), "fd {fd} analytic {an}");
        // the two facts the Lyapunov certificate of `orientation` uses
        prop_assert!((e.dot(&an) + 0.5 * e.dot(&w)).abs() < 1e-12);
        prop_assert!(-w.dot(&an) <= 0.5 * w.norm_squared() + 1e-12);
    }

    #[test]
    fn hemisphere_alignment_removes_flips(q0 in unit_quat(), w in vec3(2.0), flips in proptest::collection::vec(any::<bool>(), 30)) {
        let mut qs = vec![q0];
        for _ in 1..30 {
            let q = quat::step(qs.last().unwrap(), &w, 0.05);
            qs.push(q);
        }
        let clean = qs.clone();
        for (q, f) in qs.iter_mut().zip(&flips).skip(1) {
            if *f { *q = -*q; }
        }
        quat::align_hemisphere(&mut qs);
        for (a, b) in qs.iter().zip(&clean) {
            prop_assert!((a.dot(b) - 1.0).abs() < 1e-12);
        }
    }
}
