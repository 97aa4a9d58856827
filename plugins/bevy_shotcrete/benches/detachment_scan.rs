//! Cost of one cohesion scan on a 2000 x 2000 heightfield.
//!
//! `cargo bench -p bevy_shotcrete --bench detachment_scan` prints the median time per scan for dirty
//! windows of several sizes on a smooth layer that does not fail (the common case: the search for seeds),
//! for a window holding a 100 x 100 lump that does (search, fill and level), and for a scan as the
//! detachment system runs it: the cells 1000 deposits scattered over the grid marked, against the whole
//! grid.

use std::hint::black_box;
use std::time::Instant;

use bevy::math::DVec2;
use bevy_shotcrete::physics::heightfield::{Heightfield, Splat};
use bevy_shotcrete::stages::detach::SeedFill;

const N: usize = 2000;

fn median_us(mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..15)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    // A 50 mm layer with gentle waves: neighbouring cells differ by well under h_max.
    let smooth: Vec<f64> =
        (0..N * N).map(|c| 0.05 + 0.01 * ((c % N) as f64 / 50.0).sin() * ((c / N) as f64 / 70.0).cos()).collect();
    let mut lump = smooth.clone();
    for j in 950..1050 {
        for i in 950..1050 {
            lump[j * N + i] += 0.05;
        }
    }
    let h_max = |_: usize| 0.015;
    let mut fill = SeedFill::default();
    // First call sizes the marks (4 bytes per cell), as the first scan of a run does.
    black_box(fill.find(&smooth, N, N, (0, 0, 1, 1), h_max));
    println!("cohesion scan on a {N} x {N} heightfield (median of 15):");
    for w in [50usize, 200, 500, 2000] {
        let (i0, j0) = ((N - w) / 2, (N - w) / 2);
        let window = (i0, j0, i0 + w - 1, j0 + w - 1);
        let us = median_us(|| {
            black_box(fill.find(black_box(&smooth), N, N, window, h_max));
        });
        println!(
            "  dirty window {w:>4} x {w:<4} no failure: {us:>10.1} us  ({:.2} ns per cell)",
            us * 1e3 / (w * w) as f64
        );
    }
    let window = (900, 900, 1099, 1099);
    let us = median_us(|| {
        let f = fill.find(black_box(&lump), N, N, window, h_max);
        assert_eq!(f.len(), 1);
        black_box(f);
    });
    println!("  dirty window  200 x 200  one 100 x 100 failure: {us:>10.1} us");
    // The smooth layer on a 10 m x 10 m surface of 5 mm cells, 1000 small deposits anywhere on it.
    let mut hf = Heightfield::new(DVec2::new(10.0, 10.0), 0.005);
    hf.thickness.copy_from_slice(&smooth);
    let mut state = 7u64;
    let mut next = || {
        state = bevy_shotcrete::physics::rng::mix64(state);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..1000 {
        hf.deposit(DVec2::new(10.0 * next(), 10.0 * next()), 1e-9, Splat::Bilinear, 0.0);
    }
    let h_max_col = vec![0.015; N];
    for (name, everywhere) in [("the cells 1000 deposits marked", false), ("the whole grid", true)] {
        let us = median_us(|| {
            let rows = fill.rows_to_scan(black_box(&hf), &h_max_col, everywhere);
            black_box(fill.find_in_rows(&hf.thickness, N, N, rows.iter().copied(), |_, i| h_max_col[i]));
        });
        println!("  a scan of {name}: {us:>10.1} us");
    }
}
