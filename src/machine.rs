//! How fast the machine runs right now: a fixed reference workload timed beside each benchmark run.
//!
//! On a virtual machine the host's load changes the guest's speed from one second to the next. On this
//! project's 2-core machine a fixed workload (a C program of 40 M rounds a thread) timed before and after
//! each of 20 runs of `paper.ron` took 72-81 ms (the mean of the two) beside the runs of 56-61x and
//! 84-105 ms beside those of 38-51x: the real-time factor followed it, correlation -0.93. A benchmark
//! figure alone cannot tell a slower program from a slower machine; timed beside the same reference it can.
//!
//! The reference is [`work`] on every core at once (as the simulation uses them): integer mixing, a chain
//! of dependent floating-point operations and scattered updates of a 1 MiB table (the mix of a
//! simulation step's work), about 45 ms a thread on that machine. [`reference_ms`] is the mean of the
//! threads' times. [`Drift`] relates each run to the quickest reference of a benchmark.

use std::time::Instant;

/// Iterations of the reference kernel per thread.
const ITERATIONS: u64 = 25_000_000;

/// Entries of the table the kernel scatters into (1 MiB of `u64`).
const TABLE: usize = 1 << 17;

/// The reference kernel: `iterations` rounds of a SplitMix64 step, a dependent multiply-add and an update
/// of a pseudo-random entry of a 1 MiB table. Returns a checksum of everything it computed (so that none
/// of it can be left out).
pub fn work(iterations: u64) -> u64 {
    let mut table = vec![0u64; TABLE];
    let (mut state, mut chain) = (0x5EED_u64, 1.0f64);
    for _ in 0..iterations {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let x = bevy_shotcrete::rng::mix64(state);
        table[(x as usize) & (TABLE - 1)] = table[(x as usize) & (TABLE - 1)].wrapping_add(x);
        chain = chain * 1.000_000_1 + (x >> 40) as f64 * 1e-12;
    }
    let sum = table.iter().fold(0u64, |a, &b| a.rotate_left(5) ^ b);
    sum ^ chain.to_bits()
}

/// Runs [`work`] of `iterations` on `threads` threads at once and returns the mean of their wall times, in
/// milliseconds.
pub fn time_work_ms(threads: usize, iterations: u64) -> f64 {
    let times: Vec<f64> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|_| {
                s.spawn(|| {
                    let start = Instant::now();
                    std::hint::black_box(work(std::hint::black_box(iterations)));
                    start.elapsed().as_secs_f64() * 1e3
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or(f64::NAN)).collect()
    });
    times.iter().sum::<f64>() / times.len() as f64
}

/// The reference: [`work`] of a fixed size on every core the process may use.
pub fn reference_ms() -> f64 {
    time_work_ms(std::thread::available_parallelism().map_or(1, |n| n.get()), ITERATIONS)
}

/// A benchmark's runs against the machine's speed: each run's real-time factor and the mean of the
/// references timed just before and just after it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Drift {
    pub runs: Vec<(f64, f64)>,
}

/// References within this share above the quickest count as the machine at its usual speed.
pub const USUAL_SPEED_SLACK: f64 = 0.10;

impl Drift {
    /// Records a run: its real-time factor and its reference time in milliseconds.
    pub fn push(&mut self, realtime_factor: f64, reference_ms: f64) {
        self.runs.push((realtime_factor, reference_ms));
    }

    /// The quickest reference of the benchmark.
    pub fn quickest_ms(&self) -> f64 {
        self.runs.iter().map(|&(_, r)| r).filter(|r| r.is_finite()).fold(f64::INFINITY, f64::min)
    }

    /// How much slower than the quickest reference the machine ran beside run `k`: 0.25 is 25 % slower.
    pub fn slowdown(&self, k: usize) -> f64 {
        self.runs[k].1 / self.quickest_ms() - 1.0
    }

    /// The real-time factors of the runs beside which the machine ran at its usual speed (its reference
    /// within [`USUAL_SPEED_SLACK`] of the quickest), and of the others.
    pub fn split(&self) -> (Vec<f64>, Vec<f64>) {
        let (usual, slow): (Vec<usize>, Vec<usize>) =
            (0..self.runs.len()).partition(|&k| self.slowdown(k) <= USUAL_SPEED_SLACK);
        let factors = |ks: Vec<usize>| ks.into_iter().map(|k| self.runs[k].0).collect();
        (factors(usual), factors(slow))
    }

    /// The Pearson correlation between the runs' real-time factors and their references (`None` for fewer
    /// than three runs or no spread): strongly negative when the machine's speed is what moved the figures.
    pub fn correlation(&self) -> Option<f64> {
        let n = self.runs.len();
        if n < 3 {
            return None;
        }
        let mean = |f: fn(&(f64, f64)) -> f64| self.runs.iter().map(f).sum::<f64>() / n as f64;
        let (mx, my) = (mean(|r| r.1), mean(|r| r.0));
        let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
        for &(y, x) in &self.runs {
            sxy += (x - mx) * (y - my);
            sxx += (x - mx) * (x - mx);
            syy += (y - my) * (y - my);
        }
        let r = sxy / (sxx * syy).sqrt();
        r.is_finite().then_some(r)
    }
}

/// The median of `values` (the upper one of an even count), `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernel_computes_all_it_is_asked_and_the_same_each_time() {
        // The same rounds give the same checksum, and one round more changes it: nothing is skipped.
        assert_eq!(work(10_000), work(10_000));
        assert_ne!(work(10_000), work(10_001));
        assert_ne!(work(0), work(1));
        // Timed on two threads at once, a positive time.
        let t = time_work_ms(2, 100_000);
        assert!(t.is_finite() && t > 0.0, "{t}");
    }

    #[test]
    fn runs_beside_a_slowed_machine_are_told_apart_from_the_others() {
        let mut drift = Drift::default();
        // Four runs at the usual speed (references 72-78 ms), two beside a slow spell (100 and 110 ms).
        for (f, r) in [(60.0, 72.0), (59.0, 75.0), (61.0, 78.0), (42.0, 100.0), (58.5, 74.0), (39.0, 110.0)] {
            drift.push(f, r);
        }
        assert_eq!(drift.quickest_ms(), 72.0);
        assert!((drift.slowdown(3) - (100.0 / 72.0 - 1.0)).abs() < 1e-12);
        let (usual, slow) = drift.split();
        assert_eq!(usual, vec![60.0, 59.0, 61.0, 58.5]);
        assert_eq!(slow, vec![42.0, 39.0]);
        assert_eq!(median(&usual), Some(60.0));
        let r = drift.correlation().expect("spread");
        assert!(r < -0.95, "{r}");
        // With the factors unrelated to the references the correlation is near zero, not strongly negative.
        let mut flat = Drift::default();
        for (f, r) in [(60.0, 72.0), (59.0, 110.0), (60.0, 100.0), (59.0, 74.0)] {
            flat.push(f, r);
        }
        assert!(flat.correlation().expect("spread").abs() < 0.2);
        // Too few runs, or no spread, give no correlation.
        let mut two = Drift::default();
        two.push(60.0, 72.0);
        two.push(50.0, 90.0);
        assert_eq!(two.correlation(), None);
        let mut same = Drift::default();
        for _ in 0..3 {
            same.push(60.0, 72.0);
        }
        assert_eq!(same.correlation(), None);
        assert_eq!(median(&[]), None);
    }
}
