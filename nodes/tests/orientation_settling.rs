//! Orientation that settles (issue 17, item 2): for every task and seeds 1–10, the lab's own
//! demonstrations (recorded in-process, exactly as `cdsp lab --seed S` records them) and the
//! lab's trainer give an orientation model that, from 5° off the goal at rest, gets within 1° of
//! it — and stays there — within the bound the trainer requires
//! ([`trainer::ORIENTATION_SETTLING`]), measured by rollouts, not only by the certificate.

use learner::pose::PoseModel;
use learner::quat::{self, Quat};
use nalgebra::Vector3;
use nodes::lab::demonstrator::SessionConfig;
use nodes::lab::{inproc, tasks, trainer};
use rand::{Rng, SeedableRng};

/// Starts 5° off `goal`, at rest: about ± each axis and about six random axes.
fn starts(goal: &Quat, rng: &mut impl Rng) -> Vec<Quat> {
    let mut axes: Vec<Vector3<f64>> = (0..6)
        .map(|i| {
            let mut a = Vector3::zeros();
            a[i / 2] = if i % 2 == 0 { 1.0 } else { -1.0 };
            a
        })
        .collect();
    while axes.len() < 12 {
        let a = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
        if a.norm() > 0.1 && a.norm() <= 1.0 {
            axes.push(a.normalize());
        }
    }
    let half = 0.5 * trainer::ORIENTATION_SETTLING.from_deg.to_radians();
    axes.iter().map(|a| quat::exp(&(a * half)) * *goal).collect()
}

/// The slowest rollout of `model` from the starts to within 1° for good (s).
fn slowest_settling(model: &PoseModel, seed: u64) -> f64 {
    let o = &model.orientation;
    let st = trainer::ORIENTATION_SETTLING;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    starts(&o.q_g, &mut rng)
        .iter()
        .map(|q0| o.time_within(q0, &Vector3::zeros(), &o.q_g, st.to_deg.to_radians(), 3.0 * st.within_s))
        .fold(0.0, f64::max)
}

/// One task of a session: its name, the trainer's message and the model (if it was published).
type Trained = (String, String, Option<PoseModel>);

/// Records the demonstrations of every task for `seed` and trains on them, in-process.
fn session(seed: u64) -> Vec<Trained> {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SessionConfig { trials: 0, seed, ..SessionConfig::default() };
    let reports = inproc::run(cfg, seed, 2_000_000, Some(dir.path().into())).unwrap().reports;
    reports
        .iter()
        .map(|r| {
            let path = dir.path().join("models").join(format!("{}.json", r.name));
            let model = std::fs::read_to_string(&path)
                .ok()
                .map(|t| PoseModel::from_json(&r.name, &t, &r.name).unwrap());
            (r.name.clone(), r.training_message.clone(), model)
        })
        .collect()
}

#[test]
fn orientation_models_of_every_task_and_seed_settle_within_the_bound() {
    let t0 = std::time::Instant::now();
    let seeds: Vec<u64> = (1..=10).collect();
    // two sessions at a time (the machine has two cores)
    let results: Vec<(u64, Vec<Trained>)> = std::thread::scope(|s| {
        let handles: Vec<_> = seeds
            .chunks(seeds.len().div_ceil(2))
            .map(|chunk| s.spawn(move || chunk.iter().map(|&seed| (seed, session(seed))).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    let bound = trainer::ORIENTATION_SETTLING.within_s;
    let mut failures = Vec::new();
    for (seed, per_task) in &results {
        assert_eq!(per_task.len(), tasks::all().len());
        for (task, message, model) in per_task {
            let Some(model) = model else {
                failures.push(format!("{task} seed {seed}: no model ({message})"));
                continue;
            };
            let cert = &model.orientation.certificate;
            let slowest = slowest_settling(model, *seed);
            eprintln!(
                "{task:>14} seed {seed:>2}: rollouts {slowest:.2} s, certified {:.2} s (rate {:.3}/s)",
                cert.settling_bound_s.unwrap_or(f64::INFINITY),
                cert.decay_rate
            );
            assert!(message.contains("certified"), "{task} seed {seed}: {message}");
            if slowest.is_nan() || slowest > bound {
                failures
                    .push(format!("{task} seed {seed}: a 5° start took {slowest:.2} s to stay within 1°"));
            }
            if !cert.settling_bound_s.is_some_and(|b| b <= bound) {
                failures.push(format!("{task} seed {seed}: certified bound {:?} s", cert.settling_bound_s));
            }
        }
    }
    eprintln!("{} sessions in {:.1} s", results.len(), t0.elapsed().as_secs_f64());
    assert!(failures.is_empty(), "bound {bound} s:\n{}", failures.join("\n"));
}
