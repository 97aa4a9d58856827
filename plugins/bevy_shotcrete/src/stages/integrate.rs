//! The integrate stage ([`ShotcreteSystems::Integrate`](crate::schedule::ShotcreteSystems::Integrate)):
//! every airborne particle's collision-free flight over the step, by the scene's integrator
//! ([`crate::physics::ballistics`]), and the list of particles the collide stage must test.

use bevy::ecs::system::{Res, ResMut};
use bevy::math::DVec3;

use crate::parallel::{MIN_PARALLEL_JOBS, run_in_order, split_lengths};
use crate::particles::ParticlePool;
use crate::physics::ballistics::{Drag, Flight, Gravity, Integrator, ballistic};
use crate::schedule::SimulationClock;
use crate::settings::SimulationSettings;
use crate::surfaces::SurfaceIndex;
use crate::surfaces::broad_phase::FlightAssumption;

/// The integration system: every particle's flight over this step. A particle whose `safe_until_s` lies
/// beyond the step (it provably reaches no surface, no bound and not its lifetime: see
/// [`crate::surfaces::SurfaceIndex::time_to_reach`]) is not tested; every other particle's collision-free
/// end state goes to `end_position` / `end_velocity` and its index to `candidates` for the collision
/// system. Newly emitted particles fly only the part of the step after their emission.
///
/// With the analytic integrator and no drag, a particle keeps its state from its emission or last impact
/// and its end state is the exact parabola from there, so an untested particle costs nothing at all and
/// no rounding accumulates step by step. Other integrators advance every particle every step.
pub fn integrate_particles(
    settings: Res<SimulationSettings>,
    clock: Res<SimulationClock>,
    gravity: Res<Gravity>,
    index: Res<SurfaceIndex>,
    mut pool: ResMut<ParticlePool>,
) {
    let flight = Flight { integrator: settings.integrator, gravity: gravity.0, drag: settings.drag };
    let dt = settings.dt_s;
    let t_end = clock.time_s + dt;
    let pool = &mut *pool;
    pool.candidates.clear();
    let can_skip = settings.skip_free_flight && flight.velocity_change_is_bounded_by_gravity();
    let parallel = settings.parallel;
    let g = flight.gravity;
    // Particles from earlier steps. The loop is specialised so that a scene without drag does no drag work.
    match (flight.integrator, flight.drag) {
        (Integrator::Analytic, Drag::None) => advance_anchored(pool, t_end, can_skip, g),
        (Integrator::ExplicitEuler, Drag::None) => {
            let step = Step { dt, t_end, can_skip };
            let dv = g * dt;
            advance_old(pool, step, parallel, |p, v, _| (p + v * dt, v + dv));
        }
        _ => {
            let step = Step { dt, t_end, can_skip };
            advance_old(pool, step, parallel, |p, v, _| flight.advance(p, v, dt))
        }
    }
    let first_new = pool.first_new.min(pool.len());
    let anchored = (flight.integrator, flight.drag) == (Integrator::Analytic, Drag::None);
    let bounds = settings.bounds_box();
    for i in first_new..pool.len() {
        if can_skip && anchored {
            // A new particle's flight is bounded from where it leaves the nozzle: one that provably
            // reaches nothing this step is not tested in it (it stays anchored at its birth).
            let birth = pool.birth_s[i];
            let foresight = FlightAssumption::Parabola { dt_s: dt };
            let reach = index.time_to_reach(pool.position[i], pool.velocity[i], g, dt, bounds, foresight);
            let safe = birth + reach.min(settings.max_lifetime_s);
            pool.safe_until_s[i] = safe;
            if safe > t_end {
                continue;
            }
        }
        let tau = pool.new_step_time[i - first_new];
        let (p, v) = flight.advance(pool.position[i], pool.velocity[i], tau);
        pool.end_position[i] = p;
        pool.end_velocity[i] = v;
        pool.candidates.push(i as u32);
    }
}

/// The constants of one integration pass.
#[derive(Clone, Copy)]
struct Step {
    dt: f64,
    t_end: f64,
    can_skip: bool,
}

/// Anchored flight (analytic, no drag): a particle asleep over this step needs nothing at all, so the
/// awake ones are found by a pass over `safe_until_s` alone (vectorised: blocks of eight with none awake
/// cost one comparison each), and only they get an end state.
fn advance_anchored(pool: &mut ParticlePool, t_end: f64, can_skip: bool, g: DVec3) {
    let n = pool.first_new.min(pool.len());
    let safe = &pool.safe_until_s[..n];
    let candidates = &mut pool.candidates;
    if can_skip {
        const BLOCK: usize = 8;
        let mut blocks = safe.chunks_exact(BLOCK);
        for (b, block) in blocks.by_ref().enumerate() {
            // No short cut inside the block, so that the comparison vectorises.
            if block.iter().fold(false, |any, &s| any | awake(s, t_end)) {
                for (k, &s) in block.iter().enumerate() {
                    if awake(s, t_end) {
                        candidates.push((b * BLOCK + k) as u32);
                    }
                }
            }
        }
        let base = n - blocks.remainder().len();
        for (k, &s) in blocks.remainder().iter().enumerate() {
            if awake(s, t_end) {
                candidates.push((base + k) as u32);
            }
        }
    } else {
        candidates.extend(0..n as u32);
    }
    for &i in candidates.iter() {
        let i = i as usize;
        (pool.end_position[i], pool.end_velocity[i]) =
            ballistic(g, pool.position[i], pool.velocity[i], t_end - pool.anchor_time_s[i]);
    }
}

/// Whether a particle safe until `safe` must be tested in the step ending at `t_end`. Written so that a
/// NaN (which no bound should give) counts as awake.
#[inline(always)]
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn awake(safe: f64, t_end: f64) -> bool {
    !(safe > t_end)
}

/// Particles integrated per parallel job (at least [`MIN_PARALLEL_JOBS`] of them to
/// run in parallel).
const INTEGRATE_CHUNK: usize = 4096;

/// Flies every particle from earlier steps one step, in chunks; collects the collision candidates in index
/// order. `f(p, v, dt)` advances a state by one step; a particle asleep takes the new state at once.
fn advance_old(
    pool: &mut ParticlePool,
    step: Step,
    parallel: bool,
    f: impl Fn(DVec3, DVec3, f64) -> (DVec3, DVec3) + Sync,
) {
    let n = pool.first_new.min(pool.len());
    let lengths: Vec<usize> = (0..n).step_by(INTEGRATE_CHUNK).map(|s| INTEGRATE_CHUNK.min(n - s)).collect();
    let f = &f;
    let Step { dt, t_end, can_skip } = step;
    let jobs: Vec<_> = split_lengths(&mut pool.position[..n], &lengths)
        .into_iter()
        .zip(split_lengths(&mut pool.velocity[..n], &lengths))
        .zip(split_lengths(&mut pool.end_position[..n], &lengths))
        .zip(split_lengths(&mut pool.end_velocity[..n], &lengths))
        .zip(split_lengths(&mut pool.safe_until_s[..n], &lengths))
        .zip(split_lengths(&mut pool.anchor_time_s[..n], &lengths))
        .enumerate()
        .map(|(k, (((((pos, vel), end_p), end_v), safe), anchor))| {
            move || {
                let base = k * INTEGRATE_CHUNK;
                let mut candidates = Vec::new();
                let rows = pos
                    .iter_mut()
                    .zip(vel.iter_mut())
                    .zip(end_p.iter_mut())
                    .zip(end_v.iter_mut())
                    .zip(safe.iter())
                    .zip(anchor.iter_mut());
                for (j, (((((pos, vel), end_p), end_v), safe), anchor)) in rows.enumerate() {
                    let (p, v) = f(*pos, *vel, dt);
                    if can_skip && *safe > t_end {
                        (*pos, *vel, *anchor) = (p, v, t_end);
                    } else {
                        (*end_p, *end_v) = (p, v);
                        candidates.push((base + j) as u32);
                    }
                }
                candidates
            }
        })
        .collect();
    for chunk in run_in_order(jobs, parallel, MIN_PARALLEL_JOBS) {
        pool.candidates.extend(chunk);
    }
}
