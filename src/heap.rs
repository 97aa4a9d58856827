//! The heap made resident before the timed steps, as real-time programs prefault theirs before their loop.
//!
//! A run's first steps allocate its working set: the heightfields (built at the first step), the held
//! particle records, the forecast's queues, batches and calendar. Memory the process has never touched
//! costs a page fault at its first write, and with transparent huge pages (which mimalloc asks for, see
//! `main.rs`) each fault zeroes 2 MiB. On a virtual machine whose host backs guest memory only when it is
//! first touched, one such fault was measured at about 6 ms: `paper.ron`'s steps took 11-16 of them
//! (its resident memory rising from 21 to 44 MB) and, timed under `perf`, ran at 41-44x instead of 53-56x
//! whenever the pages came fresh from the host.
//!
//! [`warm_up`] writes to blocks of heap and frees them before the clock starts. mimalloc keeps freed
//! blocks of this size in its arena, still resident, for its purge delay (1 s by default), and hands them
//! out again to the steps' allocations, so most of these fault no more (`paper.ron`'s steps: 1-7 faults,
//! median 3, in 10 runs, against 12-16 without).
//! Memory the steps do not take is returned to the system after that delay, or sooner when a thread
//! ends (none does during a run: the task pools' threads last as long as the app). With another
//! allocator the warm-up may be returned at once and do nothing; it never changes a result.

use bevy_shotcrete::scene::Scene;

/// Size of the blocks written and freed: large enough to be few, small enough that mimalloc serves them
/// from its arena (larger ones go back to the system when freed) rather than straight from the system.
const BLOCK_BYTES: usize = 1 << 20;

/// Heap made resident for `scene`: what the steps of our scenes were measured to take as they start
/// (13-25 MB at 100 000 particles/s, 70 MB at 1 000 000), with room: 24 MiB and 64 bytes per particle/s
/// of emission, at most 128 MiB.
pub fn warm_up_bytes(scene: &Scene) -> usize {
    let rate: f64 = scene.nozzles.iter().map(|n| n.nozzle.rate_per_s).filter(|r| r.is_finite() && *r > 0.0).sum();
    let estimate = (24 << 20) as f64 + 64.0 * rate;
    (estimate as usize).min(128 << 20)
}

/// Warms up the heap for `scene`'s steps ([`warm_up_bytes`], [`warm_up`]).
pub fn warm_up_for(scene: &Scene) {
    warm_up(warm_up_bytes(scene));
}

/// Writes to `bytes` of heap in [`BLOCK_BYTES`] blocks, then frees them (see the module docs).
pub fn warm_up(bytes: usize) {
    let blocks: Vec<Vec<u8>> = (0..bytes.div_ceil(BLOCK_BYTES)).map(|_| vec![0xA5; BLOCK_BYTES]).collect();
    std::hint::black_box(&blocks);
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy_shotcrete::emission::Nozzle;
    use bevy_shotcrete::scene::{NozzleSpec, Scene};

    fn scene_at(rates: &[f64]) -> Scene {
        let nozzle = |rate_per_s| NozzleSpec {
            name: "nozzle".into(),
            pose: Default::default(),
            nozzle: Nozzle { rate_per_s, ..Default::default() },
            motion: Default::default(),
        };
        let mut scene: Scene = ron::from_str("()").expect("a scene of defaults");
        scene.nozzles = rates.iter().map(|&r| nozzle(r)).collect();
        scene
    }

    /// The warm-up grows with the emission rate between its floor and its cap.
    fn check_sizes() {
        assert_eq!(warm_up_bytes(&scene_at(&[])), 24 << 20);
        assert_eq!(warm_up_bytes(&scene_at(&[60_000.0, 40_000.0])), (24 << 20) + 6_400_000);
        // A rate that is not a number adds nothing; no rate takes more than the cap.
        assert_eq!(warm_up_bytes(&scene_at(&[f64::NAN, 100_000.0])), (24 << 20) + 6_400_000);
        assert_eq!(warm_up_bytes(&scene_at(&[1e8])), 128 << 20);
    }

    /// After the warm-up, the steps' allocations take memory already resident: writing 20 MiB in vectors
    /// of 64 KiB to 4 MiB (the sizes of a run's records, queues and heightfields) faults four pages at
    /// most; with no warm-up it faulted 22 (2 MiB pages; with 4 KiB pages it would be thousands), and 12
    /// with the blocks left unwritten or warmed as one block of the whole size, which goes back to the
    /// system when freed. The sizes are checked
    /// in the same test: the heap is the process's, and a test ending on another thread meanwhile lets
    /// mimalloc purge what was freed (seen: 6 runs in 30 faulted all 12 pages).
    #[test]
    fn the_warm_up_is_sized_by_the_emission_rate_and_spares_later_allocations_fresh_pages() {
        check_sizes();
        if !cfg!(target_os = "linux") {
            return;
        }
        let minor_faults = || -> u64 {
            let stat = std::fs::read_to_string("/proc/self/stat").expect("/proc/self/stat");
            // The fields after the command's closing parenthesis: state is the first, minflt the eighth.
            let after = stat.rsplit(')').next().expect("a stat line");
            after.split_whitespace().nth(7).and_then(|f| f.parse().ok()).expect("the minor fault count")
        };
        warm_up(32 << 20);
        let before = minor_faults();
        let mut taken = Vec::new();
        let mut total = 0;
        for k in 0.. {
            let len = (64 << 10) << (k % 7);
            if total + len > 20 << 20 {
                break;
            }
            taken.push(vec![k as u8 | 1; len]);
            total += len;
        }
        let faults = minor_faults() - before;
        std::hint::black_box(&taken);
        assert!(faults <= 4, "{faults} page faults writing {total} bytes after the warm-up");
    }
}
