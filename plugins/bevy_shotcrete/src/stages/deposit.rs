//! The deposit stage ([`ShotcreteSystems::Deposit`](crate::schedule::ShotcreteSystems::Deposit)): this
//! step's adhered particles ([`PendingDeposits`]) are added to their surfaces' heightfields, split by the
//! scene's [`Splat`](crate::physics::heightfield::Splat), and counted in the surfaces' tallies and the
//! mass ledger.

use bevy::ecs::prelude::*;
use bevy::math::DVec2;

use crate::particles::{MassLedger, ParticleHistory};
use crate::physics::heightfield::Heightfield;
use crate::schedule::SimulationClock;
use crate::settings::SimulationSettings;
use crate::surfaces::contact::{Deposit, PendingDeposits};
use crate::surfaces::{SurfaceIndex, SurfaceTally};

/// The deposition system: adds this step's adhered particles to their heightfields.
pub fn deposit_particles(
    settings: Res<SimulationSettings>,
    clock: Res<SimulationClock>,
    index: Res<SurfaceIndex>,
    mut pending: ResMut<PendingDeposits>,
    mut ledger: ResMut<MassLedger>,
    mut surfaces: Query<(&mut Heightfield, &mut SurfaceTally)>,
) {
    let pending = &mut *pending;
    for (k, &rebounds) in pending.rebounds.iter().enumerate() {
        if rebounds > 0
            && let Ok((_, mut tally)) = surfaces.get_mut(index.surfaces[k].entity)
        {
            let mass_kg = pending.rebound_mass_kg.get(k).copied().unwrap_or(0.0);
            tally.rebounds += rebounds;
            tally.impacts += rebounds;
            tally.rebound_mass_kg += mass_kg;
            tally.impact_mass_kg += mass_kg;
        }
    }
    if pending.deposits.is_empty() {
        return;
    }
    // The ledger first, in the order of the deposits; then each surface's deposits, in their order, in
    // one go (one look-up of its components, and its cells fetched for many deposits at once).
    let n = index.surfaces.len();
    let mut starts = std::mem::take(&mut pending.starts);
    starts.clear();
    starts.resize(n + 1, 0);
    pending.alive.clear();
    pending.alive.extend(index.surfaces.iter().map(|s| surfaces.contains(s.entity)));
    // A deposit whose place or mass is not a usable number is counted as a fault and dropped.
    // (Marked with no surface, so that the sorting below passes it over.)
    let usable = |d: &Deposit| d.uv.is_finite() && d.mass_kg.is_finite() && d.mass_kg >= 0.0;
    for d in &mut pending.deposits {
        if !usable(d) {
            ledger.faults.deposits_rejected += 1;
            d.surface = u32::MAX;
        } else if pending.alive[d.surface as usize] {
            ledger.deposited_mass_kg += d.mass_kg;
            starts[d.surface as usize + 1] += 1;
        } else {
            // The surface went away between collision and deposition: the mass is not lost, it is escaped.
            ledger.escaped_mass_kg += d.mass_kg;
            ledger.escaped_particles += 1;
            ledger.count_off_target(d.history, d.mass_kg);
        }
    }
    for k in 0..n {
        starts[k + 1] += starts[k];
    }
    let mut by_surface = std::mem::take(&mut pending.by_surface);
    by_surface.clear();
    let blank = Deposit { surface: 0, uv: DVec2::ZERO, mass_kg: 0.0, front: true, history: Default::default() };
    by_surface.resize(starts[n], blank);
    let mut next = std::mem::take(&mut pending.next);
    next.clear();
    next.extend_from_slice(&starts);
    for d in pending.deposits.drain(..) {
        let k = d.surface as usize;
        // Usable deposits on surfaces still there (none are counted for the others).
        if k < n && next[k] < starts[k + 1] {
            by_surface[next[k]] = d;
            next[k] += 1;
        }
    }
    for (k, s) in index.surfaces.iter().enumerate() {
        let mine = &by_surface[starts[k]..starts[k + 1]];
        if mine.is_empty() {
            continue;
        }
        let Ok((mut heightfield, mut tally)) = surfaces.get_mut(s.entity) else { continue };
        // The waste split: on one of the surface's targets, or off them by the particle's history (summed
        // here, in the deposits' order, and counted once per surface).
        let rects = index.target_rects.get(k).map_or(&[][..], Vec::as_slice);
        let (mut on_target, mut struck, mut shed) = (0.0, 0.0, 0.0);
        for d in mine {
            if rects.iter().any(|r| r.contains(d.uv)) {
                on_target += d.mass_kg;
            } else if d.history.has(ParticleHistory::SHED_FROM_TARGET) {
                shed += d.mass_kg;
            } else if d.history.has(ParticleHistory::STRUCK_TARGET) {
                struck += d.mass_kg;
            }
        }
        ledger.on_target_mass_kg += on_target;
        ledger.count_off_target(ParticleHistory::SHED_FROM_TARGET, shed);
        ledger.count_off_target(ParticleHistory::STRUCK_TARGET, struck);
        heightfield.deposit_all(mine.iter().map(|d| (d.uv, d.mass_kg * s.volume_per_kg)), settings.splat, clock.time_s);
        for d in mine {
            if d.front {
                tally.front_deposits += 1;
            } else {
                tally.back_deposits += 1;
            }
            tally.impacts += 1;
            tally.deposited_particles += 1;
            tally.deposited_mass_kg += d.mass_kg;
            tally.impact_mass_kg += d.mass_kg;
        }
    }
    pending.by_surface = by_surface;
    pending.starts = starts;
    pending.next = next;
}
