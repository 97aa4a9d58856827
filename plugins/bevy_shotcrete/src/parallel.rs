//! Work split over Bevy's compute task pool, with results that do not depend on the thread count.
//!
//! The simulation's per-particle systems cut their work into chunks of a fixed size (never a size derived
//! from the number of threads), run the chunks on `ComputeTaskPool`, and combine the chunks' results in
//! chunk order. Each particle's outcome depends only on its own state and its own random stream, so a run
//! gives the same bits on one thread or many (tested).

use bevy::tasks::{ComputeTaskPool, TaskPool};

/// Fewer jobs than this run on the calling thread. The systems' chunk sizes set how much work a job must
/// hold to be worth handing over (collision: 256 candidates, each a segment test and often ray casts;
/// integration: 4096 particles). Measured (release, 2 cores, best of 3): with two jobs' worth enough,
/// boom_tunnel.ron ran 1.2x -> 1.6x real time, tunnel.ron 7.0x -> 8.1x, robot_wall.ron 4.6x -> 4.9x; the
/// other scenes no slower. (With chunks of 1024 and eight jobs needed, per-step hand-offs had not paid.)
pub const MIN_PARALLEL_JOBS: usize = 2;

/// Runs `jobs` (on the compute task pool when there are at least [`MIN_PARALLEL_JOBS`] and `parallel` is
/// set) and returns their results in the order of `jobs`.
pub fn run_in_order<'env, T, F>(jobs: Vec<F>, parallel: bool) -> Vec<T>
where
    T: Send + 'static,
    F: FnOnce() -> T + Send + 'env,
{
    if !parallel || jobs.len() < MIN_PARALLEL_JOBS {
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
        assert_eq!(run_in_order(jobs, true), expected);
    }

    #[test]
    fn split_lengths_covers_the_slice() {
        let mut v: Vec<u32> = (0..10).collect();
        let parts = split_lengths(&mut v, &[3, 0, 7]);
        assert_eq!(parts.iter().map(|p| p.len()).collect::<Vec<_>>(), vec![3, 0, 7]);
        assert_eq!(parts[2][0], 3);
    }
}
