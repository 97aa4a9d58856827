//! Cohesion failure: a layer that grows too thick falls off under its own weight.
//!
//! # The criterion (the reference paper's, after Austin, Goodier & Robins 2005)
//! A cell `c` *seeds* a failure when it stands more than `h_max(c)` above one of its 4-neighbours within the
//! grid: `h(c) - h(n) > h_max(c)`. (The grid's edge is not a free edge: cells are compared only with cells of
//! the grid.) `h_max` comes from the surface material's [`Cohesion`]: it runs
//! from the overhead value, where the deposit side's normal points along gravity, to the wall value where it
//! is horizontal, and grows without bound toward a floor; on a cylinder it is taken per column of cells, from
//! the normal at the column's angle. With the setting accelerator on, it is multiplied by
//! `1 + hardening_per_s * (time since the cell's last deposit)`.
//!
//! # The failing region and its volume
//! From a seed with lowest neighbour thickness `h_low` the region grows by an iterative seed fill (an
//! explicit stack, no recursion: a 4000 x 4000 grid is safe) over every 4-connected cell thicker than
//! `θ = h_low + h_max(seed)`. The *surrounding level* `h_s` is the lowest thickness among the cells
//! bordering the region (its 4-neighbours outside it): the lump comes away down to the level of the layer
//! it tore from. Every region cell is cut down to `h_s`: the detached volume is
//! `Σ max(h(c) - h_s, 0) · du dv`, the excess over the surrounding cells, and its mass, at the material's
//! density, leaves the surface as
//! particles (at most [`MAX_PARTICLES_PER_FAILURE`], each carrying the volume of a run of region cells from
//! their volume-weighted centre) starting [`CONTACT_OFFSET`] off the layer's side with
//! `detach_speed_m_s` along its normal. They fly under gravity and deposit where they land, normally on the
//! ground. The cut exposes the cells around it, so a failure can spread at the next scan: the hole-like
//! failure the paper describes.
//!
//! # Cost
//! A scan, every `detachment_interval_s` of simulated time, looks for seeds only among the cells marked
//! since the last one ([`Heightfield::is_marked`]): the cells deposits raised, and the cells of each cut
//! and their neighbours. Only those can have come to stand above a neighbour ([`SeedFill::rows_to_scan`]
//! says why), so the scan finds every failure a scan of the whole grid would, in the same order
//! (tested over many scans with their cuts), at a cost that follows the deposits rather than the area
//! they are scattered over.

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};

use crate::particles::MassLedger;
use crate::particles::{NewParticle, ParticleHistory, ParticlePool};
use crate::physics::ballistics::Gravity;
use crate::physics::geometry::{CONTACT_OFFSET, PlacedShape};
use crate::physics::heightfield::Heightfield;
use crate::physics::material::{Cohesion, FailureCriterion};
use crate::physics::rng::mix64;
use crate::schedule::SimulationClock;
use crate::settings::SimulationSettings;
use crate::surfaces::surface::{SpraySurface, SurfaceIndex, SurfaceTally};

/// The most particles one failure re-emits.
pub const MAX_PARTICLES_PER_FAILURE: usize = 256;

/// One failing region found by a scan.
#[derive(Clone, Debug, PartialEq)]
pub struct Failure {
    /// Cell indices (`j * nu + i`) of the region, in the order the fill reached them.
    pub cells: Vec<usize>,
    /// The surrounding level `h_s` the region is cut down to (the lowest bordering cell), metres.
    pub level: f64,
    /// Thickness each region cell loses, metres (same order as `cells`).
    pub removed: Vec<f64>,
}

impl Failure {
    /// The detached volume for cells of `cell_area` square metres.
    pub fn volume(&self, cell_area: f64) -> f64 {
        self.removed.iter().sum::<f64>() * cell_area
    }
}

/// Scratch memory of the seed fill, kept per surface so a scan allocates nothing.
#[derive(Component, Clone, Debug, Default)]
pub struct SeedFill {
    marks: Vec<u32>,
    generation: u32,
    stack: Vec<usize>,
    rows: Vec<(usize, usize, usize)>,
    /// h_max per column as last worked out, and what it was worked out from (the surfaces' revision,
    /// which changes whenever a surface moves, the side the layer is on, gravity and the criterion).
    h_max_col: Vec<f64>,
    h_max_key: Option<(u64, bool, DVec3, Cohesion)>,
    /// The layer-limit scan's patch averages (over its window) and the thickness its cuts work on.
    averaged: Vec<f64>,
    work: Vec<f64>,
}

/// Gaussian weights of standard deviation `sigma` cells at whole-cell offsets `-r..=r`, `r = ceil(3 sigma)`
/// (one weight of 1 for no spread).
fn gaussian_taps(sigma: f64) -> Vec<f64> {
    if !(sigma > 1e-3) {
        return vec![1.0];
    }
    let r = (3.0 * sigma).ceil() as i64;
    (-r..=r).map(|k| (-0.5 * (k as f64 / sigma).powi(2)).exp()).collect()
}

/// The mean of `value` over cells `i - r ..= i + r` of `0..n` weighted by `taps` (`2r + 1` of them, centred on
/// `i`); cells off the grid carry no weight.
#[inline]
fn weighted_mean(taps: &[f64], r: usize, n: usize, i: usize, value: impl Fn(usize) -> f64) -> f64 {
    let (mut sum, mut weight) = (0.0, 0.0);
    for x in i.saturating_sub(r)..=(i + r).min(n - 1) {
        let tap = taps[x + r - i];
        sum += tap * value(x);
        weight += tap;
    }
    sum / weight
}

/// How many times a layer-limit scan brings the patches over their limit down before it stops: each
/// round leaves at most the share of the excess that the weights outside the failing cells carry.
const LAYER_LIMIT_ROUNDS: usize = 16;

impl SeedFill {
    /// The failing patches of a layer limit ([`FailureCriterion::LayerLimit`]) among the cells whose
    /// patch average the deposits since the last scan (the marked box `dirty`, or the whole grid with
    /// `everywhere`) can have changed.
    ///
    /// The patch average `a(c)` weighs the cells around `c` with a Gaussian of standard deviation
    /// `sqrt(patch^2 - s^2)` along each axis, `s^2` being the variance the splat already spread each deposit
    /// over (`du^2 / 6` for the bilinear tent, `du^2 / 12` for the nearest cell): the deposit is averaged
    /// over the same patch at any cell size. Cells off the grid carry no weight. Where `a(c) > h_max(c)`
    /// the cell keeps the share `h_max / a` of its thickness; the averages are taken again and the cut
    /// repeated ([`LAYER_LIMIT_ROUNDS`] at most) until no patch is over its limit. Each 4-connected run of
    /// cut cells is one failure. Nothing is cut below the limit's share and no cell below zero. A cut never
    /// raises an average, so the cuts mark nothing for the next scan: what the last round may leave over
    /// the limit waits for the next deposit near it.
    pub fn layer_limit_failures(
        &mut self,
        hf: &Heightfield,
        patch_m: f64,
        splat: crate::physics::heightfield::Splat,
        everywhere: bool,
        h_max: impl Fn(usize, usize) -> f64,
    ) -> Vec<Failure> {
        let (nu, nv, h) = (hf.nu, hf.nv, &hf.thickness[..]);
        let spread = match splat {
            crate::physics::heightfield::Splat::Bilinear => 1.0 / 6.0,
            crate::physics::heightfield::Splat::Nearest => 1.0 / 12.0,
        };
        let sigma = |d: f64| ((patch_m * patch_m - spread * d * d).max(0.0)).sqrt() / d;
        let (wu, wv) = (gaussian_taps(sigma(hf.du)), gaussian_taps(sigma(hf.dv)));
        let (ru, rv) = (wu.len() / 2, wv.len() / 2);
        let window = if everywhere { Some((0, 0, nu - 1, nv - 1)) } else { hf.dirty };
        let Some((i0, j0, i1, j1)) = window else { return Vec::new() };
        // The cells whose average the marked box reaches, and the cells those averages read.
        let (i0, j0, i1, j1) = (
            i0.min(nu - 1).saturating_sub(ru),
            j0.min(nv - 1).saturating_sub(rv),
            (i1 + ru).min(nu - 1),
            (j1 + rv).min(nv - 1),
        );
        let (ia, ib, ja, jb) =
            (i0.saturating_sub(ru), (i1 + ru).min(nu - 1), j0.saturating_sub(rv), (j1 + rv).min(nv - 1));
        let (w, rows, wide) = (i1 - i0 + 1, j1 - j0 + 1, ib - ia + 1);
        let limits: Vec<f64> = (0..w * rows).map(|x| h_max((j0 + x / w) * nu + i0 + x % w, i0 + x % w)).collect();
        // An average is never above the thickest cell it reads: where no cell of the read area is thicker
        // than the least limit, nothing can fail (most scans of a layer thinner than its limit end here).
        let least = limits.iter().copied().fold(f64::INFINITY, f64::min);
        let thickest =
            (ja..=jb).flat_map(|j| h[j * nu + ia..=j * nu + ib].iter().copied()).fold(f64::NEG_INFINITY, f64::max);
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(thickest > least) {
            return Vec::new();
        }
        // The thickness the cuts work on: the read area, copied.
        let mut work = std::mem::take(&mut self.work);
        work.clear();
        for j in ja..=jb {
            work.extend_from_slice(&h[j * nu + ia..=j * nu + ib]);
        }
        let at = |work: &[f64], i: usize, j: usize| work[(j - ja) * wide + (i - ia)];
        let mut averaged = std::mem::take(&mut self.averaged);
        let mut row_avg = vec![0.0; (jb - ja + 1) * w];
        let mut cut_any = false;
        for _ in 0..LAYER_LIMIT_ROUNDS {
            // Along u for the rows the averages along v read, then along v.
            for j in ja..=jb {
                for i in i0..=i1 {
                    row_avg[(j - ja) * w + (i - i0)] = weighted_mean(&wu, ru, nu, i, |x| at(&work, x, j));
                }
            }
            averaged.clear();
            for j in j0..=j1 {
                averaged.extend((0..w).map(|i| weighted_mean(&wv, rv, nv, j, |y| row_avg[(y - ja) * w + i])));
            }
            // Written so that a NaN average never cuts.
            #[allow(clippy::neg_cmp_op_on_partial_ord)]
            let over: Vec<usize> = (0..w * rows).filter(|&x| averaged[x] > limits[x]).collect();
            if over.is_empty() {
                break;
            }
            cut_any = true;
            for x in over {
                let k = (j0 + x / w - ja) * wide + (i0 + x % w - ia);
                work[k] *= limits[x] / averaged[x];
            }
        }
        let mut failures = Vec::new();
        if cut_any {
            // The cut cells (all in the window), grouped into 4-connected runs.
            let removed_at = |x: usize| {
                let (i, j) = (i0 + x % w, j0 + x / w);
                (h[j * nu + i] - at(&work, i, j)).max(0.0)
            };
            self.marks.clear();
            self.marks.resize(w * rows, 0);
            for x in 0..w * rows {
                if self.marks[x] != 0 || !(removed_at(x) > 0.0) {
                    continue;
                }
                self.marks[x] = 1;
                self.stack.clear();
                self.stack.push(x);
                let mut local = vec![x];
                while let Some(y) = self.stack.pop() {
                    let (i, j) = (y % w, y / w);
                    let next = [
                        (i > 0).then(|| y - 1),
                        (i + 1 < w).then(|| y + 1),
                        (j > 0).then(|| y - w),
                        (j + 1 < rows).then(|| y + w),
                    ];
                    for n in next.into_iter().flatten() {
                        if self.marks[n] == 0 && removed_at(n) > 0.0 {
                            self.marks[n] = 1;
                            self.stack.push(n);
                            local.push(n);
                        }
                    }
                }
                let cells: Vec<usize> = local.iter().map(|&y| (j0 + y / w) * nu + i0 + y % w).collect();
                let removed: Vec<f64> = local.iter().map(|&y| removed_at(y)).collect();
                let level = local.iter().map(|&y| limits[y]).fold(f64::INFINITY, f64::min);
                failures.push(Failure { cells, level, removed });
            }
            // (The seed fill's marks are sized to the grid; it sizes them again.)
            self.marks.clear();
        }
        (self.averaged, self.work) = (averaged, work);
        failures
    }
}

impl SeedFill {
    /// The row pieces (`(j, i0, i1)`, row-major, for [`SeedFill::find_in_rows`]) a scan of `hf` must look
    /// for seeds in. With `everywhere`, the whole grid. Otherwise the cells marked since the last scan
    /// ([`Heightfield::is_marked`]) that stand more than their column's `h_max_col` above one of their
    /// 4-neighbours. That is every cell that can seed, as long as no cell's criterion has shrunk since the
    /// last scan (it is at least `h_max_col`, and grows with hardening):
    /// - a cell seeds when it stands more than its criterion above a neighbour;
    /// - a scan leaves no seed behind (each is cut down to its region's level, which no neighbour lies
    ///   below, or left marked when its mass cannot be re-emitted);
    /// - a cell can only come to stand above a neighbour by rising (a deposit, which marks it) or by the
    ///   neighbour being cut down (a cut marks its cells' neighbours).
    ///
    /// Empty when nothing need be scanned.
    pub fn rows_to_scan(
        &mut self,
        hf: &Heightfield,
        h_max_col: &[f64],
        everywhere: bool,
    ) -> Vec<(usize, usize, usize)> {
        let mut rows = std::mem::take(&mut self.rows);
        rows.clear();
        let (nu, nv, h, stride) = (hf.nu, hf.nv, &hf.thickness[..], hf.marked_stride());
        // (A box set by hand, without its marks, is looked at whole.)
        if everywhere || (hf.dirty.is_some() && hf.marked_cells.len() != stride * nv) {
            rows.extend((0..nv).map(|j| (j, 0, nu - 1)));
            return rows;
        }
        let Some((i0, j0, i1, j1)) = hf.dirty else { return rows };
        for j in j0..=j1.min(nv - 1) {
            let row = &h[j * nu..(j + 1) * nu];
            let up = (j > 0).then(|| &h[(j - 1) * nu..j * nu]);
            let down = (j + 1 < nv).then(|| &h[(j + 1) * nu..(j + 2) * nu]);
            let stands_above = |i: usize| {
                let (x, limit) = (row[i], h_max_col[i]);
                (i > 0 && x - row[i - 1] > limit)
                    || (i + 1 < nu && x - row[i + 1] > limit)
                    || up.is_some_and(|u| x - u[i] > limit)
                    || down.is_some_and(|d| x - d[i] > limit)
            };
            let mut run: Option<(usize, usize)> = None;
            let words = &hf.marked_cells[j * stride..(j + 1) * stride];
            for (w, &word) in words.iter().enumerate().take(i1 / 64 + 1).skip(i0 / 64) {
                let mut bits = word;
                while bits != 0 {
                    let i = w * 64 + bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    if i >= nu || !stands_above(i) {
                        continue;
                    }
                    run = match run {
                        Some((a, b)) if b + 1 == i => Some((a, i)),
                        other => {
                            if let Some((a, b)) = other {
                                rows.push((j, a, b));
                            }
                            Some((i, i))
                        }
                    };
                }
            }
            if let Some((a, b)) = run {
                rows.push((j, a, b));
            }
        }
        rows
    }

    /// Finds the failing regions whose seeds lie in `window` = `(i0, j0, i1, j1)` (inclusive) of the
    /// `nu x nv` grid `h`. `h_max(c)` gives the criterion at cell `c`. `h` is not changed.
    pub fn find(
        &mut self,
        h: &[f64],
        nu: usize,
        nv: usize,
        window: (usize, usize, usize, usize),
        h_max: impl Fn(usize) -> f64,
    ) -> Vec<Failure> {
        let (i0, j0, i1, j1) = window;
        let rows = (j0..=j1.min(nv.saturating_sub(1))).map(|j| (j, i0, i1));
        self.find_in_rows(h, nu, nv, rows, |c, _| h_max(c))
    }

    /// As [`SeedFill::find`], with the seeds looked for in row pieces `(j, i0, i1)` (cells `i0..=i1` of
    /// row `j`), given in row-major order without overlap: the same regions, in the same order, as one
    /// window over them all where no seed lies outside the pieces. `h_max(c, i)` is told the cell's
    /// column `i` too (`c % nu`, which it need not divide for).
    pub fn find_in_rows(
        &mut self,
        h: &[f64],
        nu: usize,
        nv: usize,
        rows: impl IntoIterator<Item = (usize, usize, usize)>,
        h_max: impl Fn(usize, usize) -> f64,
    ) -> Vec<Failure> {
        assert_eq!(h.len(), nu * nv, "grid size");
        if self.marks.len() != h.len() || self.generation > u32::MAX / 2 - (h.len() as u32).min(u32::MAX / 4) {
            self.marks.clear();
            self.marks.resize(h.len(), 0);
            self.generation = 0;
        }
        let first_region_stamp = 2 * (self.generation + 1);
        let in_region_this_scan = |m: u32| m >= first_region_stamp && m.is_multiple_of(2);
        let neighbours = |c: usize| {
            let (i, j) = (c % nu, c / nu);
            [(i > 0).then(|| c - 1), (i + 1 < nu).then(|| c + 1), (j > 0).then(|| c - nu), (j + 1 < nv).then(|| c + nu)]
                .into_iter()
                .flatten()
        };
        let mut failures = Vec::new();
        for (j, i0, i1) in rows {
            for i in i0..=i1.min(nu - 1) {
                let c = j * nu + i;
                if in_region_this_scan(self.marks[c]) {
                    continue;
                }
                let limit = h_max(c, i);
                if !limit.is_finite() {
                    continue;
                }
                let low = if i > 0 && j > 0 && i + 1 < nu && j + 1 < nv {
                    h[c - 1].min(h[c + 1]).min(h[c - nu]).min(h[c + nu])
                } else {
                    neighbours(c).map(|n| h[n]).fold(f64::INFINITY, f64::min)
                };
                // Written so that a NaN thickness never seeds a failure.
                #[allow(clippy::neg_cmp_op_on_partial_ord)]
                if !(h[c] - low > limit) {
                    continue;
                }
                self.generation += 1;
                let region = 2 * self.generation;
                let border = region + 1;
                let theta = low + limit;
                let mut cells = vec![c];
                self.marks[c] = region;
                self.stack.clear();
                self.stack.push(c);
                while let Some(x) = self.stack.pop() {
                    for n in neighbours(x) {
                        if self.marks[n] != region && !in_region_this_scan(self.marks[n]) && h[n] > theta {
                            self.marks[n] = region;
                            self.stack.push(n);
                            cells.push(n);
                        }
                    }
                }
                let mut level = f64::INFINITY;
                for &x in &cells {
                    for n in neighbours(x) {
                        // Cells of regions found earlier in this scan are theirs alone: they neither
                        // join this region nor set its level.
                        if self.marks[n] != region && self.marks[n] != border && !in_region_this_scan(self.marks[n]) {
                            self.marks[n] = border;
                            level = level.min(h[n]);
                        }
                    }
                }
                // The seed's lowest neighbour is at most θ, so it borders the region (unless it belongs to an
                // earlier region of this scan, in which case that region's level is the floor).
                if !level.is_finite() {
                    level = low;
                }
                let removed = cells.iter().map(|&x| (h[x] - level).max(0.0)).collect();
                failures.push(Failure { cells, level, removed });
            }
        }
        failures
    }
}

/// The angle in degrees between the layer's outward normal and the direction of gravity.
fn angle_to_gravity(normal: DVec3, gravity: DVec3) -> f64 {
    let g = gravity.normalize_or_zero();
    if g == DVec3::ZERO {
        return 90.0;
    }
    normal.dot(g).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The detachment system: scans each surface with cohesion for failures, cuts them out of the heightfield
/// and re-emits their mass as falling particles.
#[allow(clippy::too_many_arguments)]
pub fn detach_layers(
    settings: Res<SimulationSettings>,
    clock: Res<SimulationClock>,
    gravity: Res<Gravity>,
    index: Res<SurfaceIndex>,
    mut pool: ResMut<ParticlePool>,
    mut ledger: ResMut<MassLedger>,
    mut surfaces: Query<(&SpraySurface, &mut Heightfield, &mut SurfaceTally, &mut SeedFill)>,
) {
    let every = ((settings.detachment_interval_s / settings.dt_s).round() as u64).max(1);
    if !(clock.steps + 1).is_multiple_of(every) {
        return;
    }
    let now = clock.time_s + settings.dt_s;
    for (k, indexed) in index.surfaces.iter().enumerate() {
        let Ok((surface, mut hf, mut tally, mut fill)) = surfaces.get_mut(indexed.entity) else { continue };
        let Some(cohesion) = surface.material.cohesion else {
            hf.clear_dirty();
            continue;
        };
        hf.track_deposit_time = cohesion.hardening_per_s > 0.0;
        let (nu, nv) = (hf.nu, hf.nv);
        let side = if tally.layer_on_front() { 1.0 } else { -1.0 };
        // h_max per column: constant on a plane, by angle on a cylinder; worked out again only when what
        // it depends on changed. Where it shrank (the surface turned, gravity changed), cells nothing
        // marked may now seed: that scan looks at the whole grid, as it does every time under negative
        // hardening (a criterion that shrinks as the layer ages; scenes do not allow it).
        let key = Some((index.surfaces_revision, side > 0.0, gravity.0, cohesion));
        let mut everywhere = cohesion.hardening_per_s < 0.0;
        if fill.h_max_key != key || fill.h_max_col.len() != nu {
            let h_max_col: Vec<f64> = match &indexed.shape {
                PlacedShape::Rectangle { frame, .. } => {
                    vec![cohesion.h_max(angle_to_gravity(frame.z * side, gravity.0)); nu]
                }
                PlacedShape::Cylinder { .. } => (0..nu)
                    .map(|i| {
                        let (_, n) = indexed.shape.point_at(DVec2::new((i as f64 + 0.5) * hf.du, 0.0));
                        cohesion.h_max(angle_to_gravity(n * side, gravity.0))
                    })
                    .collect(),
            };
            #[allow(clippy::neg_cmp_op_on_partial_ord)]
            let shrank =
                fill.h_max_col.len() == nu && h_max_col.iter().zip(&fill.h_max_col).any(|(new, old)| !(new >= old));
            everywhere |= shrank;
            fill.h_max_col = h_max_col;
            fill.h_max_key = key;
        }
        if hf.dirty.is_none() && !everywhere {
            continue;
        }
        let h_max_col = std::mem::take(&mut fill.h_max_col);
        let limit_at = |hf: &Heightfield, c: usize, i: usize| {
            let base = h_max_col[i];
            if hf.track_deposit_time && !hf.deposit_time.is_empty() {
                base * (1.0 + cohesion.hardening_per_s * (now - hf.deposit_time[c] as f64).max(0.0))
            } else {
                base
            }
        };
        let failures = if let FailureCriterion::LayerLimit { patch_m } = cohesion.criterion {
            let hf_ref = &*hf;
            let failures =
                fill.layer_limit_failures(hf_ref, patch_m, settings.splat, everywhere, |c, i| limit_at(hf_ref, c, i));
            hf.clear_dirty();
            fill.h_max_col = h_max_col;
            failures
        } else {
            let rows = fill.rows_to_scan(&hf, &h_max_col, everywhere);
            hf.clear_dirty();
            if rows.is_empty() {
                (fill.rows, fill.h_max_col) = (rows, h_max_col);
                continue;
            }
            let hf_ref = &*hf;
            let failures =
                fill.find_in_rows(&hf_ref.thickness, nu, nv, rows.iter().copied(), |c, i| limit_at(hf_ref, c, i));
            (fill.rows, fill.h_max_col) = (rows, h_max_col);
            failures
        };
        let area = hf.cell_area();
        let density = surface.material.density_kg_m3;
        for failure in failures {
            let per_particle = failure.cells.len().div_ceil(MAX_PARTICLES_PER_FAILURE);
            let groups = failure.cells.len().div_ceil(per_particle);
            let (fi0, fj0, fi1, fj1) = failure
                .cells
                .iter()
                .fold((nu, nv, 0, 0), |(a, b, c, d), &x| (a.min(x % nu), b.min(x / nu), c.max(x % nu), d.max(x / nu)));
            if pool.free() < groups {
                // No room to re-emit the mass: leave the layer as it is and look again next scan (its seed
                // marked again).
                hf.mark_dirty(fi0, fj0, fi1, fj1);
                continue;
            }
            let mut mass_total = 0.0;
            for (g, (cells, removed)) in
                failure.cells.chunks(per_particle).zip(failure.removed.chunks(per_particle)).enumerate()
            {
                let volume: f64 = removed.iter().sum::<f64>() * area;
                if volume <= 0.0 {
                    continue;
                }
                let mut centre = DVec2::ZERO;
                let mut on_target = 0.0;
                for (&x, &r) in cells.iter().zip(removed) {
                    hf.thickness[x] -= r;
                    let cell = DVec2::new((x % nu) as f64 + 0.5, (x / nu) as f64 + 0.5);
                    centre += cell * (r * area);
                    if index.on_target(k as u32, cell * DVec2::new(hf.du, hf.dv)) {
                        on_target += r * area;
                    }
                }
                let uv = centre / volume * DVec2::new(hf.du, hf.dv);
                let (point, normal) = indexed.point_at(uv);
                let outward = normal * side;
                let mass = volume * density;
                // Shed from a target (most of its mass from cells whose centres lie on one): fall-out.
                ledger.on_target_mass_kg -= on_target * density;
                let history =
                    if 2.0 * on_target > volume { ParticleHistory::SHED_FROM_TARGET } else { ParticleHistory::NONE };
                let seed =
                    mix64(settings.seed ^ mix64(0xFA11_0000 + k as u64) ^ mix64(tally.detachment_events) ^ g as u64);
                pool.push(NewParticle {
                    position: point + outward * CONTACT_OFFSET,
                    velocity: outward * settings.detach_speed_m_s,
                    mass_kg: mass,
                    rng: seed,
                    step_time_s: 0.0,
                    birth_s: now,
                    history,
                });
                mass_total += mass;
                ledger.fallout_particles += 1;
            }
            // The cut cells and their neighbours, which may now stand above them (a layer limit's cuts only
            // lower the averages: nothing to look at again).
            if !matches!(cohesion.criterion, FailureCriterion::LayerLimit { .. }) {
                hf.mark_dirty(fi0, fj0, fi1, fj1);
            }
            tally.detachment_events += 1;
            tally.detached_mass_kg += mass_total;
            tally.deposited_mass_kg -= mass_total;
            ledger.detachment_events += 1;
            ledger.fallout_mass_kg += mass_total;
            ledger.deposited_mass_kg -= mass_total;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(nu: usize, nv: usize, f: impl Fn(usize, usize) -> f64) -> Vec<f64> {
        (0..nu * nv).map(|c| f(c % nu, c / nu)).collect()
    }

    /// Uniform numbers in [0, 1) from a seed.
    fn uniform(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state = mix64(state);
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn all(nu: usize, nv: usize) -> (usize, usize, usize, usize) {
        (0, 0, nu - 1, nv - 1)
    }

    #[test]
    fn a_single_spike_fails_alone_down_to_its_surroundings() {
        let h = grid(5, 5, |i, j| if (i, j) == (2, 2) { 0.05 } else { 0.01 });
        let f = SeedFill::default().find(&h, 5, 5, all(5, 5), |_| 0.02);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].cells, vec![12]);
        assert!((f[0].level - 0.01).abs() < 1e-15);
        assert!((f[0].removed[0] - 0.04).abs() < 1e-15);
        // Below the criterion nothing fails.
        assert!(SeedFill::default().find(&h, 5, 5, all(5, 5), |_| 0.04).is_empty());
    }

    #[test]
    fn a_plateau_fails_as_one_region() {
        // A 3 x 3 plateau of 30 mm on a 2 mm layer: only its rim cells are seeds, the fill takes all nine.
        let h = grid(7, 7, |i, j| if (2..=4).contains(&i) && (2..=4).contains(&j) { 0.03 } else { 0.002 });
        let f = SeedFill::default().find(&h, 7, 7, all(7, 7), |_| 0.01);
        assert_eq!(f.len(), 1);
        let mut cells = f[0].cells.clone();
        cells.sort();
        assert_eq!(cells, vec![16, 17, 18, 23, 24, 25, 30, 31, 32]);
        assert!((f[0].volume(1.0) - 9.0 * 0.028).abs() < 1e-12);
    }

    #[test]
    fn two_separate_regions_are_found_separately() {
        let h = grid(9, 3, |i, j| if j == 1 && (i == 1 || i == 2 || i == 6) { 0.05 } else { 0.0 });
        let f = SeedFill::default().find(&h, 9, 3, all(9, 3), |_| 0.01);
        assert_eq!(f.len(), 2);
        let sizes: Vec<usize> = f.iter().map(|r| r.cells.len()).collect();
        assert_eq!(sizes, vec![2, 1]);
    }

    #[test]
    fn a_region_touching_the_border_stays_inside_the_grid() {
        // The left column is thick: its only lower neighbours are to the right.
        let h = grid(4, 4, |i, _| if i == 0 { 0.05 } else { 0.0 });
        let f = SeedFill::default().find(&h, 4, 4, all(4, 4), |_| 0.01);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].cells.len(), 4);
        assert!(f[0].cells.iter().all(|&c| c % 4 == 0));
        assert_eq!(f[0].level, 0.0);
        // A uniform layer reaching the border does not fail: the edge is not a free edge.
        let flat = grid(4, 4, |_, _| 0.05);
        assert!(SeedFill::default().find(&flat, 4, 4, all(4, 4), |_| 0.01).is_empty());
    }

    #[test]
    fn cells_touching_only_diagonally_are_separate_regions() {
        let h = grid(4, 4, |i, j| if (i, j) == (1, 1) || (i, j) == (2, 2) { 0.05 } else { 0.0 });
        let f = SeedFill::default().find(&h, 4, 4, all(4, 4), |_| 0.01);
        assert_eq!(f.len(), 2);
        assert!(f.iter().all(|r| r.cells.len() == 1));
    }

    #[test]
    fn the_window_limits_the_seeds_but_not_the_region() {
        let h = grid(10, 1, |i, _| if (3..=8).contains(&i) { 0.05 } else { 0.0 });
        // Seeds only in cells 2..=3: cell 3 seeds against cell 2, and the fill runs on to cell 8.
        let f = SeedFill::default().find(&h, 10, 1, (2, 0, 3, 0), |_| 0.01);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].cells.len(), 6);
        assert!(SeedFill::default().find(&h, 10, 1, (5, 0, 6, 0), |_| 0.01).is_empty());
    }

    #[test]
    fn a_4000_by_4000_plateau_fills_without_recursion() {
        let n = 4000;
        let h = grid(n, n, |i, j| if i > 0 && j > 0 && i < n - 1 && j < n - 1 { 0.1 } else { 0.0 });
        let f = SeedFill::default().find(&h, n, n, (0, 0, 1, 1), |_| 0.01);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].cells.len(), (n - 2) * (n - 2));
    }

    #[test]
    fn regions_of_one_scan_never_share_cells() {
        // Two plateaus of different heights side by side, each failing against a different low neighbour:
        // no cell may be cut twice.
        let h = grid(12, 3, |i, j| match (i, j) {
            (_, 1) if (1..=5).contains(&i) => 0.06,
            (_, 1) if (6..=10).contains(&i) => 0.03,
            _ => 0.0,
        });
        let f = SeedFill::default().find(&h, 12, 3, all(12, 3), |_| 0.01);
        let mut seen = std::collections::HashSet::new();
        for r in &f {
            for &c in &r.cells {
                assert!(seen.insert(c), "cell {c} in two regions");
            }
            for (&c, &cut) in r.cells.iter().zip(&r.removed) {
                assert!(cut <= h[c] + 1e-15 && cut >= 0.0);
            }
        }
    }

    /// Cuts each failure out of `hf` and marks it, as [`detach_layers`] does.
    fn cut(hf: &mut Heightfield, failures: &[Failure]) {
        let nu = hf.nu;
        for f in failures {
            for (&x, &r) in f.cells.iter().zip(&f.removed) {
                hf.thickness[x] -= r;
            }
            let (i0, j0, i1, j1) = f.cells.iter().fold((nu, hf.nv, 0, 0), |(a, b, c, d), &x| {
                (a.min(x % nu), b.min(x / nu), c.max(x % nu), d.max(x / nu))
            });
            hf.mark_dirty(i0, j0, i1, j1);
        }
    }

    #[test]
    fn scan_after_scan_the_marked_cells_hold_every_failure_a_scan_of_the_whole_grid_finds() {
        use crate::physics::heightfield::Splat;
        let mut next = uniform(11u64);
        let (mut failures, mut spread, mut looked_at, mut scans) = (0, 0, 0, 0);
        for round in 0..8 {
            // A 100 x 70 layer with gentle waves (no seeds, set without marks), then scans: lumps deposited
            // here and there before most of them, nothing before every fourth (failures there can only
            // come from cuts exposing their neighbours), each scan's failures cut out.
            let mut hf = Heightfield::new(DVec2::new(1.0, 0.7), 0.01);
            for (c, h) in hf.thickness.iter_mut().enumerate() {
                *h = 0.02 + 0.002 * ((c % 100) as f64 / 7.0).sin() * ((c / 100) as f64 / 5.0).cos();
            }
            let h_max_col: Vec<f64> = (0..hf.nu).map(|i| 0.004 + 0.002 * (i as f64 / 9.0).sin().abs()).collect();
            let limit = |c: usize| h_max_col[c % 100];
            let mut fill = SeedFill::default();
            for scan in 0..24 {
                if scan % 4 != 3 {
                    for _ in 0..1 + (round + scan) % 4 {
                        let uv = DVec2::new(next(), next() * 0.7);
                        let size = 1e-6 * (0.5 + 3.0 * next());
                        for _ in 0..12 {
                            let jitter = DVec2::new(next() - 0.5, next() - 0.5) * 0.03;
                            hf.deposit(uv + jitter, size, Splat::Bilinear, 0.0);
                        }
                    }
                }
                let expected = SeedFill::default().find(&hf.thickness, hf.nu, hf.nv, all(hf.nu, hf.nv), limit);
                let rows = fill.rows_to_scan(&hf, &h_max_col, false);
                let found = fill.find_in_rows(&hf.thickness, hf.nu, hf.nv, rows.iter().copied(), |c, _| limit(c));
                assert_eq!(found, expected, "round {round}, scan {scan}");
                looked_at += rows.iter().map(|&(_, a, b)| b - a + 1).sum::<usize>();
                scans += 1;
                failures += found.len();
                if scan % 4 == 3 {
                    spread += found.len();
                }
                hf.clear_dirty();
                cut(&mut hf, &found);
            }
        }
        assert!(failures > 50, "the test has failures to find: {failures}");
        assert!(spread > 5, "and failures that spread from earlier cuts alone: {spread}");
        assert!(looked_at < scans * 100 * 70 / 50, "the scans look at few cells: {looked_at} over {scans} scans");
    }

    #[test]
    fn of_the_marked_cells_only_those_standing_above_a_neighbour_are_scanned() {
        use crate::physics::heightfield::Splat;
        let mut next = uniform(5u64);
        let mut kept_total = 0;
        for round in 0..30 {
            // 161 x 43 cells (rows not a multiple of a word), lumps anywhere, edges included.
            let mut hf = Heightfield::new(DVec2::new(1.61, 0.43), 0.01);
            for _ in 0..1 + round % 5 {
                let uv = DVec2::new(next() * 1.61, next() * 0.43);
                for _ in 0..30 {
                    let jitter = DVec2::new(next() - 0.5, next() - 0.5) * 0.04;
                    hf.deposit(uv + jitter, 1e-6 * next(), Splat::Bilinear, 0.0);
                }
            }
            if round % 3 == 0 {
                hf.mark_dirty(150, 0, 170, 2);
            }
            // Criteria by column, some never failing.
            let h_max_col: Vec<f64> =
                (0..hf.nu).map(|i| if i % 7 == 3 { f64::INFINITY } else { 0.002 + 0.004 * next() }).collect();
            let (nu, nv, h) = (hf.nu, hf.nv, hf.thickness.clone());
            let stands_above = |c: usize| {
                let (i, j) = (c % nu, c / nu);
                let mut low = f64::INFINITY;
                for (ok, n) in
                    [(i > 0, c.wrapping_sub(1)), (i + 1 < nu, c + 1), (j > 0, c.wrapping_sub(nu)), (j + 1 < nv, c + nu)]
                {
                    if ok {
                        low = low.min(h[n]);
                    }
                }
                h[c] - low > h_max_col[i]
            };
            let cells_of = |rows: &[(usize, usize, usize)]| -> Vec<usize> {
                rows.iter().flat_map(|&(j, a, b)| (a..=b).map(move |i| j * nu + i)).collect()
            };
            let rows = SeedFill::default().rows_to_scan(&hf, &h_max_col, false);
            let kept = cells_of(&rows);
            let marked = (0..nu * nv).filter(|&c| hf.is_marked(c % nu, c / nu)).count();
            let expected: Vec<usize> =
                (0..nu * nv).filter(|&c| hf.is_marked(c % nu, c / nu) && stands_above(c)).collect();
            assert_eq!(kept, expected, "round {round}");
            // Pieces in row-major order, apart from one another.
            for w in rows.windows(2) {
                assert!(w[0].0 < w[1].0 || (w[0].0 == w[1].0 && w[0].2 + 1 < w[1].1), "round {round}: {w:?}");
            }
            kept_total += kept.len();
            assert!(kept.len() < marked, "round {round}: most marked cells stand above none");
            // Everywhere is every cell.
            assert_eq!(
                cells_of(&SeedFill::default().rows_to_scan(&hf, &h_max_col, true)),
                (0..nu * nv).collect::<Vec<_>>()
            );
        }
        assert!(kept_total > 0, "the test has cells that stand above a neighbour");
        // Nothing marked, nothing to scan; a box set by hand without its marks is scanned whole.
        let mut hf = Heightfield::new(DVec2::new(0.2, 0.1), 0.01);
        let h_max_col = vec![0.001; hf.nu];
        assert!(SeedFill::default().rows_to_scan(&hf, &h_max_col, false).is_empty());
        hf.dirty = Some((0, 0, 3, 30));
        assert_eq!(SeedFill::default().rows_to_scan(&hf, &h_max_col, false).len(), hf.nv);
        hf.clear_dirty();
        assert!(hf.dirty.is_none());
        // With marks too, a box past the grid is cleared within it.
        hf.mark_dirty(5, 5, 5, 5);
        hf.dirty = Some((0, 0, 99, 99));
        hf.clear_dirty();
        assert!(!(0..hf.nv).any(|j| (0..hf.nu).any(|i| hf.is_marked(i, j))));
    }

    #[test]
    fn repeated_scans_reuse_the_marks() {
        let h = grid(5, 5, |i, j| if (i, j) == (2, 2) { 0.05 } else { 0.0 });
        let mut fill = SeedFill::default();
        for _ in 0..1000 {
            assert_eq!(fill.find(&h, 5, 5, all(5, 5), |_| 0.01).len(), 1);
        }
    }
}
