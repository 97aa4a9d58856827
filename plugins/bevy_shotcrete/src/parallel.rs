//! Work split over Bevy's compute task pool, with results that do not depend on the thread count.
//!
//! The simulation's per-particle systems cut their work into chunks of a fixed size (never a size derived
//! from the number of threads), run the chunks on `ComputeTaskPool`, and combine the chunks' results in
//! chunk order. Each particle's outcome depends only on its own state and its own random stream, so a run
//! gives the same bits on one thread or many (tested).

use bevy::tasks::{ComputeTaskPool, TaskPool};

/// Fewer jobs than this run on the calling thread where each is a step's share of cheap per-particle
/// work (integration, segment tests against the analytic surfaces): handing a job over costs more than
/// the job here, the pool's arrays then moving between the cores' caches every step (measured: at
/// 100 000 particles/s, about 10 000 airborne, two cores ran 25 % slower than one; and `wall.ron` with
/// the semi-implicit integrator at dt 0.1 ms ran 25 % slower with collision in two jobs of 4096).
pub const MIN_PARALLEL_JOBS: usize = 8;

/// Fewer jobs than this run on the calling thread where each is heavy (a forecast of 256 whole flights,
/// 256 segment tests that may ray cast obstacles): two are worth handing over. Measured (release, 2
/// cores, best of 3 against eight needed; README, "Measured speed"): `boom_tunnel.ron` 1.3x -> 1.7x real
/// time, `robot_wall.ron` 5.4x -> 5.8x, `tunnel.ron` (forecast, with many particles shed by failures
/// forecast at once) 9.1x -> 13.2x together with the shared batches.
pub const MIN_HEAVY_PARALLEL_JOBS: usize = 2;

/// Runs `jobs` (on the compute task pool when there are at least `min_jobs` and `parallel` is set) and
/// returns their results in the order of `jobs`.
pub fn run_in_order<'env, T, F>(jobs: Vec<F>, parallel: bool, min_jobs: usize) -> Vec<T>
where
    T: Send + 'static,
    F: FnOnce() -> T + Send + 'env,
{
    if !parallel || jobs.len() < min_jobs.max(2) {
        return jobs.into_iter().map(|job| job()).collect();
    }
    let pool = ComputeTaskPool::get_or_init(TaskPool::default);
    pool.scope(|scope| {
        for job in jobs {
            scope.spawn(async move { job() });
        }
    })
}

/// Splits `slice` into consecutive pieces of the given lengths.
pub fn split_lengths<'a, T>(mut slice: &'a mut [T], lengths: &[usize]) -> Vec<&'a mut [T]> {
    let mut pieces = Vec::with_capacity(lengths.len());
    for &n in lengths {
        let (head, tail) = std::mem::take(&mut slice).split_at_mut(n);
        pieces.push(head);
        slice = tail;
    }
    pieces
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_job_order() {
        let jobs: Vec<_> =
            (0..64u64).map(|k| move || (0..1000u64).fold(k, |a, b| a.wrapping_mul(31).wrapping_add(b))).collect();
        let expected: Vec<u64> =
            (0..64u64).map(|k| (0..1000u64).fold(k, |a, b| a.wrapping_mul(31).wrapping_add(b))).collect();
        assert_eq!(run_in_order(jobs, true, MIN_PARALLEL_JOBS), expected);
    }

    #[test]
    fn split_lengths_covers_the_slice() {
        let mut v: Vec<u32> = (0..10).collect();
        let parts = split_lengths(&mut v, &[3, 0, 7]);
        assert_eq!(parts.iter().map(|p| p.len()).collect::<Vec<_>>(), vec![3, 0, 7]);
        assert_eq!(parts[2][0], 3);
    }
}
