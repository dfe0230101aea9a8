//! The benchmark protocol on a reduced, deterministic run (fake clock), and the tracking-mode
//! speed requirement on this thread's CPU clock.

use std::cell::Cell;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::bench::{run_ik_benchmark, IkBenchConfig};
use robot::{Arm, Baxter, Clock, IkOptions, IkTarget, JointVector};

/// Advances 1 µs per reading: a 5 ms budget then allows ~5000 attempts, whatever the machine.
struct Fake(Cell<u64>);
impl Clock for Fake {
    fn now_ns(&self) -> u64 {
        let t = self.0.get() + 1000;
        self.0.set(t);
        t
    }
}

#[test]
fn reduced_protocol_meets_the_solve_rate_targets_and_is_reproducible() {
    let b = Baxter::new().unwrap();
    let cfg = IkBenchConfig { n: 500, seed: 3, ..IkBenchConfig::default() };
    let mut calls = 0;
    let r = run_ik_benchmark(&b, &cfg, &Fake(Cell::new(0)), &mut |_, _| calls += 1).unwrap();
    // One call per global and tracking target, one per stream (25 streams of 20 per arm).
    assert_eq!(calls, 2000 + 50);
    assert_eq!(r.global.n, 1000);
    assert!(r.global.solve_rate >= 0.9962, "global solve rate {}", r.global.solve_rate);
    assert!(r.tracking.solve_rate >= 0.999, "tracking solve rate {}", r.tracking.solve_rate);
    // Streams: both followers see the same 1000 commands; the follower never moves a joint
    // faster than the wrist's 4 rad/s and reaches nearly every command to 1e-8. The few it does
    // not reach are held back by a joint speed or limit for a command or two, by less than 1 mm.
    assert_eq!((r.stream_tracking.commands, r.stream_follow.commands), (1000, 1000));
    assert!(r.stream_tracking.reach_rate >= 0.999, "{:?}", r.stream_tracking);
    assert!(r.stream_follow.reach_rate >= 0.99, "{:?}", r.stream_follow);
    assert!(r.stream_follow.max_step_rad <= 0.04 + 1e-12, "{:?}", r.stream_follow);
    assert!(
        r.stream_follow.max_pos_err_m < 1e-3 && r.stream_follow.max_rot_err_rad < 1e-2,
        "{:?}",
        r.stream_follow
    );
    assert_eq!(r.per_arm.len(), 2);
    let again = run_ik_benchmark(&b, &cfg, &Fake(Cell::new(0)), &mut |_, _| {}).unwrap();
    assert_eq!(r, again);
}

fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[test]
fn tracking_median_is_under_50_microseconds() {
    let b = Baxter::new().unwrap();
    let m = b.arm(Arm::Left);
    let (lo, hi) = (m.lower(), m.upper());
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let opts = IkOptions::default();
    let mut times = Vec::new();
    for _ in 0..2000 {
        let q: JointVector = std::array::from_fn(|i| rng.gen_range(lo[i]..=hi[i]));
        let seed = m.clamp(&std::array::from_fn(|i| q[i] + rng.gen_range(-0.1..=0.1)));
        let goal = IkTarget::Pose(m.fk(&q).unwrap());
        let t0 = thread_cpu_ns();
        let r = m.ik_tracking(&goal, &seed, &opts);
        times.push(thread_cpu_ns() - t0);
        assert!(r.is_ok());
    }
    times.sort_unstable();
    let median_us = times[times.len() / 2] as f64 * 1e-3;
    eprintln!("tracking median {median_us:.2} µs (CPU time, test profile)");
    assert!(median_us < 50.0, "tracking median {median_us} µs");
}
