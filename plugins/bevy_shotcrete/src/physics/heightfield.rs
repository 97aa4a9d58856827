//! Heightfields: the deposited layer on each surface, and how an adhered particle is added to it.
//!
//! A [`Heightfield`] is a regular grid over a surface's (u, v) coordinates (see [`crate::physics::geometry`]):
//! `nu x nv` cells of `du x dv` metres, where `nu = max(1, round(extent_u / cell_size))` and likewise for v,
//! so the cells tile the surface exactly and stay within rounding of the requested size. Cell `(i, j)` covers
//! `u` in `[i du, (i+1) du)` and `v` in `[j dv, (j+1) dv)`; arrays are row-major with `v` rows:
//! index `j * nu + i`.
//!
//! An adhered particle of volume `V = m / ρ` (ρ the surface material's density) adds `V / (du dv)` metres
//! of thickness:
//! - [`Splat::Nearest`]: all of it to the cell containing the hit;
//! - [`Splat::Bilinear`] (default): shared between the four cells whose centres surround the hit, with
//!   bilinear weights; a share that would fall outside the grid goes to the nearest edge cell instead, so
//!   the volume added is exactly `V` either way.
//!
//! Each adhesion also adds one to the hit-count grid at the nearest cell (the paper's integer heightfield).

use bevy::ecs::prelude::*;
use bevy::math::DVec2;
use serde::{Deserialize, Serialize};

/// The most cells one heightfield may have (4096 x 4096).
pub const MAX_CELLS_PER_SURFACE: f64 = 16_777_216.0;

/// How an adhered particle's volume is spread over heightfield cells.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Splat {
    Nearest,
    #[default]
    Bilinear,
}

/// Where one deposit goes ([`Heightfield::deposit_all`]).
#[derive(Clone, Copy, Debug, Default)]
struct Placement {
    /// The cell its hit is counted in.
    nearest: usize,
    /// The cells its volume is shared between, `(i0, j0, i1, j1)`, and the bilinear weights along u and
    /// v (of the `i1` and `j1` sides).
    cells: (usize, usize, usize, usize),
    fx: f64,
    fy: f64,
}

/// `x.floor()` to the bit, without a call into the maths library where the target has no rounding
/// instruction (x86-64 before SSE4.1): truncation toward zero is exact below 2^52 (every `f64` beyond is
/// an integer), one less for a negative fraction, and the sign kept for a zero.
#[inline]
fn floor(x: f64) -> f64 {
    if x.abs() < 4_503_599_627_370_496.0 {
        let t = x as i64 as f64;
        if t > x { t - 1.0 } else { t.copysign(x) }
    } else {
        x.floor()
    }
}

/// Where a deposit lies along one axis of the grid, from `a`, its coordinate in cells (`u / du`), for a
/// grid whose last cell is `last`: the cell it is in, and the two cells whose centres surround it (each
/// clamped to the grid, as `(k as usize).min(last)` clamps a cell coordinate `k`) with its share
/// toward the second (`x - floor(x)` for `x = a - 0.5`).
#[derive(Clone, Copy, Debug, PartialEq)]
struct AxisShare {
    nearest: usize,
    low: usize,
    high: usize,
    frac: f64,
}

/// The clamped cell of a cell coordinate: `(k as usize).min(last)` (below zero and NaN to zero), through a
/// signed conversion, which takes fewer instructions than an unsigned one.
#[inline(always)]
fn clamped_cell(k: f64, last: usize) -> usize {
    (k as i64).clamp(0, last as i64) as usize
}

/// [`AxisShare`] of coordinate `a`: below 2^52 with the floor taken in integers (the truncation, one less
/// for a negative fraction), which the clamps then take as they are; beyond, as [`floor`] has it.
#[inline(always)]
fn axis_share(a: f64, last: usize) -> AxisShare {
    let nearest = clamped_cell(a, last);
    let x = a - 0.5;
    if x.abs() < 4_503_599_627_370_496.0 {
        let t = x as i64;
        let low = if t as f64 > x { t - 1 } else { t };
        // `x - low` is `x - floor(x)` to the bit (but for the sign of a zero share, which no product or
        // sum of a layer's thickness shows).
        let frac = x - low as f64;
        AxisShare {
            nearest,
            low: low.clamp(0, last as i64) as usize,
            high: (low + 1).clamp(0, last as i64) as usize,
            frac,
        }
    } else {
        let x0 = floor(x);
        AxisShare { nearest, low: clamped_cell(x0, last), high: clamped_cell(x0 + 1.0, last), frac: x - x0 }
    }
}

/// The deposited layer on one surface.
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct Heightfield {
    pub nu: usize,
    pub nv: usize,
    /// Cell size along u and v, in metres.
    pub du: f64,
    pub dv: f64,
    /// Layer thickness per cell, in metres.
    pub thickness: Vec<f64>,
    /// Adhered particles per cell.
    pub hits: Vec<u32>,
    /// The box of the cells marked since the last cohesion scan ([`Heightfield::is_marked`]):
    /// `(i0, j0, i1, j1)` inclusive, `None` when none.
    pub dirty: Option<(usize, usize, usize, usize)>,
    /// The cells a cohesion scan must look at, one bit each (see [`Heightfield::is_marked`]): each row
    /// of cells starts a new word, so that a row's bits are found without dividing by the row's length.
    /// Sized on first use. Rebound scatters deposits over the whole surface, so the box soon covers most
    /// of it while the marked cells stay few.
    pub marked_cells: Vec<u64>,
    /// Simulation time of each cell's last deposit, kept only when `track_deposit_time` is set (for
    /// the setting accelerator); otherwise empty.
    pub deposit_time: Vec<f32>,
    pub track_deposit_time: bool,
}

/// The grid dimensions for an extent and a requested cell size.
pub fn grid_size(extent: DVec2, cell_size_m: f64) -> (usize, usize) {
    let n = |e: f64| ((e / cell_size_m).round() as usize).max(1);
    (n(extent.x), n(extent.y))
}

impl Heightfield {
    /// An empty heightfield over `extent` (u, v) metres with cells close to `cell_size_m`.
    pub fn new(extent: DVec2, cell_size_m: f64) -> Self {
        let (nu, nv) = grid_size(extent, cell_size_m);
        Self {
            nu,
            nv,
            du: extent.x / nu as f64,
            dv: extent.y / nv as f64,
            thickness: vec![0.0; nu * nv],
            hits: vec![0; nu * nv],
            dirty: None,
            marked_cells: Vec::new(),
            deposit_time: Vec::new(),
            track_deposit_time: false,
        }
    }

    /// Marks the cells `i0..=i1` x `j0..=j1` (clamped to the grid) as changed since the last cohesion
    /// scan, either way: they and their 4-neighbours are marked for the scan to look at (a cell cut down
    /// may leave a neighbour standing above it).
    pub fn mark_dirty(&mut self, i0: usize, j0: usize, i1: usize, j1: usize) {
        let (last_i, last_j) = (self.nu - 1, self.nv - 1);
        let (i0, j0) = (i0.min(last_i).saturating_sub(1), j0.min(last_j).saturating_sub(1));
        let (i1, j1) = ((i1 + 1).min(last_i), (j1 + 1).min(last_j));
        let stride = self.marks_ready();
        self.dirty =
            Some(self.dirty.map_or((i0, j0, i1, j1), |d| (d.0.min(i0), d.1.min(j0), d.2.max(i1), d.3.max(j1))));
        for j in j0..=j1 {
            let row = &mut self.marked_cells[j * stride..(j + 1) * stride];
            for i in i0..=i1 {
                row[i / 64] |= 1 << (i % 64);
            }
        }
    }

    /// [`Heightfield::marked_cells`] sized for the grid; returns its words per row.
    #[inline]
    fn marks_ready(&mut self) -> usize {
        let stride = self.marked_stride();
        if self.marked_cells.len() != stride * self.nv {
            self.marked_cells = vec![0; stride * self.nv];
        }
        stride
    }

    /// Marks the cells of splats `(i0, j0, i1, j1)` (within the grid, at most two cells a side:
    /// `i1 <= i0 + 1`, `j1 <= j0 + 1`) for the next cohesion scan: their four corners, in straight-line code.
    #[inline]
    fn mark_splats(&mut self, boxes: impl Iterator<Item = (usize, usize, usize, usize)> + Clone) {
        let Some(first) = boxes.clone().next() else { return };
        let stride = self.marks_ready();
        let marks = &mut self.marked_cells[..];
        let mut dirty = self.dirty.unwrap_or(first);
        for (i0, j0, i1, j1) in boxes {
            debug_assert!(i1 <= i0 + 1 && j1 <= j0 + 1, "a splat's box");
            dirty = (dirty.0.min(i0), dirty.1.min(j0), dirty.2.max(i1), dirty.3.max(j1));
            let (r0, r1) = (j0 * stride, j1 * stride);
            let (w0, w1, b0, b1) = (i0 / 64, i1 / 64, 1u64 << (i0 % 64), 1u64 << (i1 % 64));
            marks[r0 + w0] |= b0;
            marks[r0 + w1] |= b1;
            marks[r1 + w0] |= b0;
            marks[r1 + w1] |= b1;
        }
        self.dirty = Some(dirty);
    }

    /// Words of [`Heightfield::marked_cells`] per row of cells.
    #[inline]
    pub fn marked_stride(&self) -> usize {
        self.nu.div_ceil(64)
    }

    /// Whether cell `(i, j)` is marked for the next cohesion scan: a deposit raised it, or it is in or next
    /// to a box given to [`Heightfield::mark_dirty`]. Only such a cell can have come to stand more than
    /// its criterion above a neighbour since the last scan (a cell that rose; a cell beside one cut down),
    /// as long as the criterion does not shrink.
    #[inline]
    pub fn is_marked(&self, i: usize, j: usize) -> bool {
        let stride = self.marked_stride();
        i < self.nu && self.marked_cells.get(j * stride + i / 64).is_some_and(|w| w & (1 << (i % 64)) != 0)
    }

    /// Forgets the changes (a cohesion scan has looked at them).
    pub fn clear_dirty(&mut self) {
        let stride = self.marked_stride();
        // (A box set by hand may have no marks, or reach past the grid.)
        if let Some((i0, j0, i1, j1)) = self.dirty.take()
            && self.marked_cells.len() == stride * self.nv
        {
            let (w0, w1) = (i0.min(self.nu - 1) / 64, i1.min(self.nu - 1) / 64);
            for j in j0..=j1.min(self.nv - 1) {
                self.marked_cells[j * stride + w0..=j * stride + w1].fill(0);
            }
        }
    }

    pub fn cell_area(&self) -> f64 {
        self.du * self.dv
    }

    /// The deposited volume in cubic metres.
    pub fn volume(&self) -> f64 {
        self.thickness.iter().sum::<f64>() * self.cell_area()
    }

    pub fn max_thickness(&self) -> f64 {
        self.thickness.iter().copied().fold(0.0, f64::max)
    }

    pub fn mean_thickness(&self) -> f64 {
        if self.thickness.is_empty() { 0.0 } else { self.thickness.iter().sum::<f64>() / self.thickness.len() as f64 }
    }

    /// The cell containing `uv`, clamped to the grid.
    #[inline]
    pub fn cell_of(&self, uv: DVec2) -> (usize, usize) {
        // The float-to-integer cast truncates, which is the floor from 0 up; clamped, anything below (and
        // NaN) goes to 0 and anything above to the last cell: the floor's cell, without the floor.
        (clamped_cell(uv.x / self.du, self.nu - 1), clamped_cell(uv.y / self.dv, self.nv - 1))
    }

    /// Where a deposit at `uv` goes: its nearest cell, and the cells `(i0, j0, i1, j1)` and weights of
    /// its share.
    #[inline]
    fn splat_of(&self, uv: DVec2, splat: Splat) -> Placement {
        let (a, b) = (uv.x / self.du, uv.y / self.dv);
        match splat {
            Splat::Nearest => {
                let (ci, cj) = (clamped_cell(a, self.nu - 1), clamped_cell(b, self.nv - 1));
                Placement { nearest: cj * self.nu + ci, cells: (ci, cj, ci, cj), fx: 0.0, fy: 0.0 }
            }
            Splat::Bilinear => {
                // In cell-centre coordinates.
                let (x, y) = (axis_share(a, self.nu - 1), axis_share(b, self.nv - 1));
                Placement {
                    nearest: y.nearest * self.nu + x.nearest,
                    cells: (x.low, y.low, x.high, y.high),
                    fx: x.frac,
                    fy: y.frac,
                }
            }
        }
    }

    /// Adds `volume` cubic metres at `uv`, at simulation time `time_s`.
    pub fn deposit(&mut self, uv: DVec2, volume: f64, splat: Splat, time_s: f64) {
        self.deposit_all([(uv, volume)], splat, time_s);
    }

    /// Adds each `(uv, volume)` in turn, as [`Heightfield::deposit`] one after another would (the same
    /// sums in the same order), a few dozen at a time: where they go is worked out first, then the cells
    /// are added to, so that the memory the deposits touch is fetched for many at once.
    pub fn deposit_all(&mut self, deposits: impl IntoIterator<Item = (DVec2, f64)>, splat: Splat, time_s: f64) {
        const BATCH: usize = 32;
        let area = self.cell_area();
        let mut deposits = deposits.into_iter().peekable();
        let mut placed = [(Placement::default(), 0.0); BATCH];
        while deposits.peek().is_some() {
            let mut n = 0;
            for (uv, volume) in deposits.by_ref().take(BATCH) {
                placed[n] = (self.splat_of(uv, splat), volume / area);
                n += 1;
            }
            let nu = self.nu;
            for &(at, h) in &placed[..n] {
                self.hits[at.nearest] = self.hits[at.nearest].saturating_add(1);
                let (i0, j0, i1, j1) = at.cells;
                match splat {
                    Splat::Nearest => self.thickness[at.nearest] += h,
                    Splat::Bilinear => {
                        let (fx, fy) = (at.fx, at.fy);
                        self.thickness[j0 * nu + i0] += h * (1.0 - fx) * (1.0 - fy);
                        self.thickness[j0 * nu + i1] += h * fx * (1.0 - fy);
                        self.thickness[j1 * nu + i0] += h * (1.0 - fx) * fy;
                        self.thickness[j1 * nu + i1] += h * fx * fy;
                    }
                }
            }
            self.mark_splats(placed[..n].iter().map(|(at, _)| at.cells));
            if self.track_deposit_time {
                for &(at, _) in &placed[..n] {
                    let (i0, j0, i1, j1) = at.cells;
                    self.stamp(i0, j0, i1, j1, time_s);
                }
            }
        }
    }

    fn stamp(&mut self, i0: usize, j0: usize, i1: usize, j1: usize, time_s: f64) {
        if !self.track_deposit_time {
            return;
        }
        if self.deposit_time.len() != self.thickness.len() {
            self.deposit_time = vec![0.0; self.thickness.len()];
        }
        for j in j0..=j1 {
            for i in i0..=i1 {
                self.deposit_time[j * self.nu + i] = time_s as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_tiles_the_extent() {
        let hf = Heightfield::new(DVec2::new(3.0, 2.5), 0.02);
        assert_eq!((hf.nu, hf.nv), (150, 125));
        assert!((hf.du * hf.nu as f64 - 3.0).abs() < 1e-12);
        let odd = Heightfield::new(DVec2::new(1.0, 0.001), 0.3);
        assert_eq!((odd.nu, odd.nv), (3, 1));
        assert!((odd.du - 1.0 / 3.0).abs() < 1e-15);
    }

    #[test]
    fn both_splats_conserve_volume_everywhere_including_edges() {
        for splat in [Splat::Nearest, Splat::Bilinear] {
            let mut hf = Heightfield::new(DVec2::new(1.0, 0.5), 0.1);
            let points = [(0.0, 0.0), (1.0, 0.5), (0.55, 0.25), (0.999, 0.001), (0.03, 0.47)];
            for &(u, v) in &points {
                hf.deposit(DVec2::new(u, v), 1e-4, splat, 0.0);
            }
            assert!((hf.volume() - 5e-4).abs() < 1e-18, "{splat:?}: {}", hf.volume());
            assert_eq!(hf.hits.iter().sum::<u32>(), 5);
        }
    }

    #[test]
    fn the_floor_without_the_maths_library_is_the_floor() {
        let mut state = 9u64;
        let special = [0.0, -0.0, 0.5, -0.5, -1.0, 1.0, f64::INFINITY, f64::NEG_INFINITY, 4.5e15, -4.5e15, 9e15, -9e15];
        for k in 0..100_000 {
            state = crate::physics::rng::mix64(state);
            let x = match k % 5 {
                0 => (state as i64 as f64) * 1e-12,
                1 => (state as i64 % 1000) as f64,
                2 => f64::from_bits(state),
                3 => ((state % 2001) as f64 - 1000.0) / 8.0,
                _ => special[k / 5 % special.len()],
            };
            let (ours, std) = (floor(x), x.floor());
            assert!(ours.to_bits() == std.to_bits() || (x.is_nan() && ours.is_nan()), "{x}: {ours} vs {std}");
        }
    }

    #[test]
    fn an_axis_share_is_the_floor_and_its_fraction_clamped_to_the_grid() {
        // The reference: the unsigned casts of the floor, and the fraction of the floor.
        let reference = |a: f64, last: usize| {
            let x = a - 0.5;
            let x0 = x.floor();
            ((a as usize).min(last), (x0 as usize).min(last), ((x0 + 1.0) as usize).min(last), x - x0)
        };
        let mut state = 21u64;
        let special = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            0.49999999999999994,
            1e-300,
            -1e-300,
            399.5,
            399.99,
            400.0,
            4.5e15,
            9e18,
            1e300,
        ];
        for k in 0..200_000 {
            state = crate::physics::rng::mix64(state);
            let a = match k % 6 {
                0 => (state % 1_000_000) as f64 / 1000.0 - 100.0,
                1 => f64::from_bits(state),
                2 => special[k / 6 % special.len()],
                3 => -special[k / 6 % special.len()],
                4 => ((state % 2003) as f64 - 800.0) / 4.0,
                _ => [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][k / 6 % 3],
            };
            let last = [0, 1, 399, 4095][k % 4];
            let got = axis_share(a, last);
            let (nearest, low, high, frac) = reference(a, last);
            assert_eq!((got.nearest, got.low, got.high), (nearest, low, high), "case {k}: {a} in 0..={last}");
            assert!(got.frac == frac || (got.frac.is_nan() && frac.is_nan()), "case {k}: {a}: {} vs {frac}", got.frac);
        }
    }

    #[test]
    fn the_cell_of_a_place_is_the_floor_of_its_cell_coordinates_clamped() {
        let hf = Heightfield::new(DVec2::new(1.0, 0.5), 0.1);
        let cell = |x: f64, n: usize| (x.floor().max(0.0) as usize).min(n - 1);
        let mut state = 4u64;
        let special = [0.0, -0.0, 1e-300, -1e-300, 0.1, 0.3, 0.5, 0.99999999, 1.0, 1.5, -0.05, -3.0, 1e300, -1e300];
        for k in 0..20_000 {
            state = crate::physics::rng::mix64(state);
            let pick = |s: u64| match s % 4 {
                0 => special[(s / 4 % special.len() as u64) as usize],
                1 => f64::from_bits(s),
                2 => (s % 3000) as f64 / 1000.0 - 1.0,
                _ => [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][(s / 4 % 3) as usize],
            };
            let uv = DVec2::new(pick(state), pick(state.rotate_left(17)));
            let floor_cell = (cell(uv.x / hf.du, hf.nu), cell(uv.y / hf.dv, hf.nv));
            assert_eq!(hf.cell_of(uv), floor_cell, "case {k}: {uv}");
        }
    }

    /// The splats as the module docs state them, one deposit at a time.
    fn reference_deposit(hf: &mut Heightfield, uv: DVec2, volume: f64, splat: Splat) {
        let cell = |x: f64, n: usize| (x.max(0.0) as usize).min(n - 1);
        let (ci, cj) = (cell((uv.x / hf.du).floor(), hf.nu), cell((uv.y / hf.dv).floor(), hf.nv));
        let nu = hf.nu;
        hf.hits[cj * nu + ci] += 1;
        let h = volume / hf.cell_area();
        match splat {
            Splat::Nearest => hf.thickness[cj * nu + ci] += h,
            Splat::Bilinear => {
                let (x, y) = (uv.x / hf.du - 0.5, uv.y / hf.dv - 0.5);
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let (i0, i1, j0, j1) = (cell(x0, hf.nu), cell(x0 + 1.0, hf.nu), cell(y0, hf.nv), cell(y0 + 1.0, hf.nv));
                hf.thickness[j0 * nu + i0] += h * (1.0 - fx) * (1.0 - fy);
                hf.thickness[j0 * nu + i1] += h * fx * (1.0 - fy);
                hf.thickness[j1 * nu + i0] += h * (1.0 - fx) * fy;
                hf.thickness[j1 * nu + i1] += h * fx * fy;
            }
        }
    }

    #[test]
    fn many_deposits_at_once_are_the_same_bits_as_one_after_another() {
        for splat in [Splat::Nearest, Splat::Bilinear] {
            let mut state = 1u64;
            let mut next = || {
                state = crate::physics::rng::mix64(state);
                (state >> 11) as f64 / (1u64 << 53) as f64
            };
            // Some off the grid (they go to its edge), many more than one batch, repeated cells.
            let deposits: Vec<(DVec2, f64)> =
                (0..1000).map(|_| (DVec2::new(1.2 * next() - 0.1, 0.9 * next() - 0.05), 1e-6 * next())).collect();
            let mut reference = Heightfield::new(DVec2::new(1.0, 0.75), 0.05);
            let mut at_once = reference.clone();
            for &(uv, v) in &deposits {
                reference_deposit(&mut reference, uv, v, splat);
            }
            at_once.deposit_all(deposits.iter().copied(), splat, 0.5);
            assert_eq!(at_once.thickness, reference.thickness, "{splat:?}");
            assert_eq!(at_once.hits, reference.hits, "{splat:?}");
        }
    }

    #[test]
    fn deposits_mark_the_cells_they_raise_and_cuts_their_neighbours_too() {
        // 130 x 40 cells: rows of three words, the last one short.
        let mut hf = Heightfield::new(DVec2::new(13.0, 4.0), 0.1);
        assert_eq!(hf.marked_stride(), 3);
        let marked = |hf: &Heightfield| -> Vec<(usize, usize)> {
            (0..hf.nv).flat_map(|j| (0..hf.nu).map(move |i| (i, j))).filter(|&(i, j)| hf.is_marked(i, j)).collect()
        };
        hf.deposit(DVec2::new(0.05, 0.05), 1e-4, Splat::Nearest, 0.0);
        // A bilinear splat across a word's edge (cells 63/64 along u) and between rows 15/16.
        hf.deposit(DVec2::new(6.4, 1.6), 1e-4, Splat::Bilinear, 0.0);
        // The far corner, clamped to the grid.
        hf.deposit(DVec2::new(12.99, 3.99), 1e-4, Splat::Bilinear, 0.0);
        assert_eq!(marked(&hf), vec![(0, 0), (63, 15), (64, 15), (63, 16), (64, 16), (129, 39)]);
        assert_eq!(hf.dirty, Some((0, 0, 129, 39)));
        hf.clear_dirty();
        assert!(hf.dirty.is_none() && marked(&hf).is_empty());
        // A change either way marks the cells and their neighbours, clamped to the grid.
        hf.mark_dirty(0, 5, 1, 5);
        hf.mark_dirty(200, 39, 300, 50);
        // (Listed row by row, as `marked` lists them.)
        let expected: Vec<(usize, usize)> = (4..=6)
            .flat_map(|j| (0..=2).map(move |i| (i, j)))
            .chain((38..=39).flat_map(|j| (128..=129).map(move |i| (i, j))))
            .collect();
        assert_eq!(marked(&hf), expected);
        assert_eq!(hf.dirty, Some((0, 4, 129, 39)));
    }

    #[test]
    fn bilinear_at_a_cell_centre_is_nearest_and_between_centres_splits_evenly() {
        let mut hf = Heightfield::new(DVec2::new(1.0, 1.0), 0.1);
        hf.deposit(DVec2::new(0.35, 0.45), 0.01, Splat::Bilinear, 0.0);
        assert!((hf.thickness[4 * 10 + 3] - 1.0).abs() < 1e-12);
        let mut hf = Heightfield::new(DVec2::new(1.0, 1.0), 0.1);
        hf.deposit(DVec2::new(0.4, 0.45), 0.01, Splat::Bilinear, 0.0);
        assert!((hf.thickness[4 * 10 + 3] - 0.5).abs() < 1e-12);
        assert!((hf.thickness[4 * 10 + 4] - 0.5).abs() < 1e-12);
    }
}
