//! Criterion benches: evaluating f(x) of a CDSP position model (K = 10, d = 2 and d = 3) and a
//! 1,000-step RK4 rollout; also f(x) with the trainer's default warp. Run: `cargo bench -p learner --bench position`.
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use learner::gmm::Gmm;
use learner::metrics::rollout;
use learner::position::{PositionModel, VelocityField};
use nalgebra::{DMatrix, DVector};

fn model(d: usize, k: usize) -> PositionModel {
    let mut means = Vec::new();
    let mut covs = Vec::new();
    let mut a = Vec::new();
    for i in 0..k {
        let mut m = DVector::zeros(2 * d);
        for j in 0..d {
            m[j] = ((i * 7 + j * 3) % 11) as f64 - 5.0;
        }
        means.push(m);
        covs.push(DMatrix::identity(2 * d, 2 * d) * (1.0 + 0.1 * i as f64));
        let mut ak = -DMatrix::identity(d, d);
        ak[(0, d - 1)] = 0.3 * i as f64 / k as f64;
        a.push(ak);
    }
    let g = Gmm { priors: vec![1.0 / k as f64; k], means, covs };
    PositionModel::from_parts(vec![0.0; d], 0.5, &DMatrix::identity(d, d), &g, &a).unwrap()
}

/// The default warp of the trainer: 4 coupling layers, 8 bumps per other axis for d = 2 and
/// 5 per axis (25) for d = 3, with non-zero weights.
fn warped(d: usize, k: usize) -> PositionModel {
    let mut m = model(d, k);
    let per_axis = if d == 2 { 8 } else { 5 };
    let mut w = learner::warp::Warp::identity(d, vec![0.0; d], 3.0, 4, per_axis, &vec![(-1.2, 1.2); d]);
    let n = w.n_weights();
    w.set_weights(&(0..n).map(|i| 0.2 * (i as f64 * 0.7).sin()).collect::<Vec<_>>());
    m.warp = Some(w);
    m.rebuild().unwrap();
    m
}

fn bench(c: &mut Criterion) {
    for d in [2usize, 3] {
        let m = warped(d, 10);
        let x = vec![1.5; d];
        let mut out = vec![0.0; d];
        c.bench_function(&format!("f(x) K=10 d={d} warped"), |b| {
            b.iter(|| {
                m.velocity_into(black_box(&x), &mut out);
                black_box(out[0])
            })
        });
    }
    for d in [2usize, 3] {
        let m = model(d, 10);
        let x = vec![1.5; d];
        let mut out = vec![0.0; d];
        c.bench_function(&format!("f(x) K=10 d={d}"), |b| {
            b.iter(|| {
                m.velocity_into(black_box(&x), &mut out);
                black_box(out[0])
            })
        });
    }
    let m = model(2, 10);
    let f = |x: &[f64], o: &mut [f64]| m.velocity_into(x, o);
    c.bench_function("rollout 1000 steps K=10 d=2", |b| {
        b.iter(|| rollout(&f, black_box(&[4.0, -3.0]), &[0.0, 0.0], 0.001, 1000, 0.0).path.len())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
