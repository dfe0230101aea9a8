//! Criterion benches: evaluating f(x) of a CDSP position model (K = 10, d = 2 and d = 3) and a
//! 1,000-step RK4 rollout; also f(x) with the trainer's default warp. Run: `cargo bench -p cdsp-bench --bench position`.
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use learner::metrics::rollout;
use learner::position::VelocityField;

mod common;
use common::{model, warped};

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
