//! Collision, rebound and adhesion: each particle's flight segment against every surface.
//!
//! For each particle the segment from its position to its integrated end point is tested against all
//! surfaces ([`crate::geometry`]); the earliest hit wins. At the hit the particle's velocity is that of its
//! flight at the hit time; the impact angle gives the rebound probability ([`crate::material`]), and one draw
//! from the particle's own random stream decides:
//! - adhere (probability `1 - p`): the particle stops at the hit point and is queued for deposition;
//! - rebound (probability `p`): the velocity is reflected and scaled by restitution, the particle is moved
//!   [`CONTACT_OFFSET`] off the surface, and the rest of the step is flown and tested again, so several
//!   impacts in one step are possible. At the `max_impacts_per_step`-th impact in one step the particle
//!   adheres whatever the draw (so a particle trapped between surfaces cannot loop forever).

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};

use crate::geometry::{Aabb, CONTACT_OFFSET, Hit, impact_angle_deg, reflect};
use crate::heightfield::Heightfield;
use crate::integrator::{Flight, Gravity};
use crate::ledger::MassLedger;
use crate::particles::{Fate, ParticlePool};
use crate::rng::ParticleRng;
use crate::schedule::SimulationSettings;
use crate::surface::{SurfaceIndex, SurfaceTally};

/// A particle that adhered this step, waiting to be added to its surface's heightfield.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deposit {
    /// Index into [`SurfaceIndex::surfaces`].
    pub surface: u32,
    pub uv: DVec2,
    pub mass_kg: f64,
    /// Struck the surface's front.
    pub front: bool,
}

/// This step's adhesions and per-surface impact counts, filled by collision and drained by deposition.
#[derive(Resource, Clone, Debug, Default)]
pub struct PendingDeposits {
    pub deposits: Vec<Deposit>,
    /// Rebounds per indexed surface this step.
    pub rebounds: Vec<u64>,
}

/// The earliest hit of segment `p0 -> p1` among the index's surfaces, with the surface's index. Ties go
/// to the lower index, so the result does not depend on the order the broad phase visits surfaces in.
#[inline]
pub fn earliest_hit(index: &SurfaceIndex, p0: DVec3, p1: DVec3) -> Option<(u32, Hit)> {
    let mut best: Option<(u32, Hit)> = None;
    let mut consider = |k: u32, hit: Hit| {
        if best.is_none_or(|(bk, b)| hit.t < b.t || (hit.t == b.t && k < bk)) {
            best = Some((k, hit));
        }
    };
    for (&(origin, normal), &k) in index.planes.iter().zip(&index.plane_surfaces) {
        // Most segments are nowhere near a plane: the two signed distances (computed exactly as the full
        // test computes them) settle that before anything else.
        let d0 = (p0 - origin).dot(normal);
        let d1 = (p1 - origin).dot(normal);
        if !((d0 > 0.0 && d1 <= 0.0) || (d0 < 0.0 && d1 >= 0.0)) {
            continue;
        }
        if let Some(hit) = index.surfaces[k as usize].shape.intersect(p0, p1) {
            consider(k, hit);
        }
    }
    if !index.cylinder_tree.is_empty() {
        index.cylinder_tree.for_each_overlap(&Aabb::of_segment(p0, p1), |e| {
            if let Some(hit) = index.surfaces[e.surface as usize].shape.intersect(p0, p1) {
                consider(e.surface, hit);
            }
        });
    }
    best
}

/// The result of one particle's step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub position: DVec3,
    pub velocity: DVec3,
    /// Where it adhered, if it did: surface index, heightfield coordinates, front or back.
    pub adhered: Option<(u32, DVec2, bool)>,
}

/// Flies one particle through one step of `tau` seconds starting at (`p`, `v`), whose collision-free end
/// is (`end_p`, `end_v`), resolving every impact. `thickness_at(k, uv)` gives the local layer thickness
/// for a material with a cushion; `on_rebound` is told the surface of each rebound.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn resolve_step(
    flight: &Flight,
    index: &SurfaceIndex,
    mut p: DVec3,
    mut v: DVec3,
    mut end_p: DVec3,
    mut end_v: DVec3,
    mut tau: f64,
    rng: &mut ParticleRng,
    max_impacts: u32,
    thickness_at: impl Fn(u32, DVec2) -> f64,
    mut on_rebound: impl FnMut(u32),
) -> StepOutcome {
    let mut impacts = 0;
    loop {
        let Some((k, hit)) = earliest_hit(index, p, end_p) else {
            return StepOutcome { position: end_p, velocity: end_v, adhered: None };
        };
        impacts += 1;
        let t_hit = hit.t * tau;
        let (_, v_hit) = flight.advance(p, v, t_hit);
        let material = &index.surfaces[k as usize].material;
        let angle = impact_angle_deg(v_hit, hit.normal);
        let p_rebound = match material.cushion {
            None => material.rebound_probability(angle),
            Some(_) => material.rebound_probability_on(angle, thickness_at(k, hit.uv)),
        };
        let draw = rng.next_f64();
        if impacts >= max_impacts || draw >= p_rebound {
            return StepOutcome { position: hit.point, velocity: v_hit, adhered: Some((k, hit.uv, hit.front)) };
        }
        on_rebound(k);
        v = reflect(v_hit, hit.normal, material.restitution.normal, material.restitution.tangential);
        p = hit.point + hit.normal * CONTACT_OFFSET;
        tau -= t_hit;
        (end_p, end_v) = flight.advance(p, v, tau);
    }
}

/// The collision system, over the particles integration left as candidates. It also settles every
/// other fate of the step: a particle that ends the step outside the bounds (or with a non-finite state)
/// or older than its lifetime is marked for retirement, and the others get a new `safe_time`.
pub fn collide_particles(
    settings: Res<SimulationSettings>,
    gravity: Res<Gravity>,
    index: Res<SurfaceIndex>,
    mut pool: ResMut<ParticlePool>,
    mut pending: ResMut<PendingDeposits>,
    mut ledger: ResMut<MassLedger>,
    clock: Res<crate::schedule::SimulationClock>,
    heightfields: Query<&Heightfield>,
) {
    let flight = Flight { integrator: settings.integrator, gravity: gravity.0, drag: settings.drag };
    let surfaces = &index.surfaces[..];
    let pending = &mut *pending;
    pending.rebounds.clear();
    pending.rebounds.resize(surfaces.len(), 0);
    let dt = settings.dt_s;
    let max_impacts = settings.max_impacts_per_step.max(1);
    let (lo, hi) = match settings.bounds {
        Some(b) => (DVec3::from(b.min), DVec3::from(b.max)),
        None => (DVec3::NEG_INFINITY, DVec3::INFINITY),
    };
    let max_age = settings.max_lifetime_s;
    let t_end = clock.time_s + settings.dt_s;
    let can_skip = settings.skip_free_flight && flight.velocity_change_is_bounded_by_gravity();
    let bounds = settings.bounds.map(|_| (lo, hi));
    let g = gravity.0;
    let pool = &mut *pool;
    pool.retiring.clear();
    let mut rebound_events = 0u64;
    let candidates = std::mem::take(&mut pool.candidates);
    for &i in &candidates {
        let i = i as usize;
        let tau = pool.step_time(i, dt);
        let (p0, p1) = (pool.position[i], pool.end_position[i]);
        let out = if index.cannot_hit(p0, p1) {
            StepOutcome { position: p1, velocity: pool.end_velocity[i], adhered: None }
        } else {
            let mut rng = ParticleRng(pool.rng[i]);
            let out = resolve_step(
                &flight,
                &index,
                p0,
                pool.velocity[i],
                p1,
                pool.end_velocity[i],
                tau,
                &mut rng,
                max_impacts,
                |k, uv| {
                    heightfields.get(surfaces[k as usize].entity).map_or(0.0, |hf| {
                        let (ci, cj) = hf.cell_of(uv);
                        hf.thickness[cj * hf.nu + ci]
                    })
                },
                |k| {
                    pending.rebounds[k as usize] += 1;
                    rebound_events += 1;
                },
            );
            pool.rng[i] = rng.0;
            out
        };
        pool.position[i] = out.position;
        pool.velocity[i] = out.velocity;
        let age = t_end - pool.birth_s[i];
        if can_skip && out.adhered.is_none() {
            let to_expiry = max_age - age;
            pool.safe_time[i] = index.time_to_reach(out.position, out.velocity, g, dt, bounds).min(to_expiry);
        }
        let fate = if let Some((surface, uv, front)) = out.adhered {
            pending.deposits.push(Deposit { surface, uv, mass_kg: pool.mass[i], front });
            Fate::Adhered
        } else if !(out.position.is_finite() && out.velocity.is_finite()) {
            ledger.faults.particles_non_finite += 1;
            Fate::OutOfBounds
        } else if !(out.position.cmpge(lo).all() && out.position.cmple(hi).all()) {
            Fate::OutOfBounds
        } else if age > max_age {
            Fate::Expired
        } else {
            continue;
        };
        pool.fate[i] = fate;
        pool.retiring.push(i as u32);
    }
    pool.candidates = candidates;
    ledger.rebound_events += rebound_events;
}

/// The deposition system: adds this step's adhered particles to their heightfields.
pub fn deposit_particles(
    settings: Res<SimulationSettings>,
    clock: Res<crate::schedule::SimulationClock>,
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
            tally.rebounds += rebounds;
            tally.impacts += rebounds;
        }
    }
    for d in pending.deposits.drain(..) {
        let s = &index.surfaces[d.surface as usize];
        if !(d.uv.is_finite() && d.mass_kg.is_finite() && d.mass_kg >= 0.0) {
            ledger.faults.deposits_rejected += 1;
            continue;
        }
        if let Ok((mut heightfield, mut tally)) = surfaces.get_mut(s.entity) {
            heightfield.deposit(d.uv, d.mass_kg * s.volume_per_kg, settings.splat, clock.time_s);
            if d.front {
                tally.front_deposits += 1;
            } else {
                tally.back_deposits += 1;
            }
            tally.impacts += 1;
            tally.deposited_particles += 1;
            tally.deposited_mass_kg += d.mass_kg;
            ledger.deposited_mass_kg += d.mass_kg;
        } else {
            // The surface went away between collision and deposition: the mass is not lost, it is escaped.
            ledger.escaped_mass_kg += d.mass_kg;
            ledger.escaped_particles += 1;
        }
    }
}
