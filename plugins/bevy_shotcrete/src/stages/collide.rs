//! The collide stage ([`ShotcreteSystems::Collide`](crate::schedule::ShotcreteSystems::Collide)): the
//! particles the integrate stage left as candidates are flown through their step against the surfaces
//! (and obstacles, through an [`ObstacleCaster`]) by the shared kernel
//! [`resolve_step`](crate::surfaces::contact::resolve_step); adhesions are queued in
//! [`PendingDeposits`] for the deposit stage, and every other fate of the step is settled here.

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};

use crate::parallel::{MIN_HEAVY_PARALLEL_JOBS, MIN_PARALLEL_JOBS, run_in_order, split_lengths};
use crate::particles::{Fate, MassLedger, ParticleHistory, ParticlePool};
use crate::physics::ballistics::{Drag, Flight, Gravity, Integrator, ballistic};
use crate::physics::heightfield::Heightfield;
use crate::physics::rng::ParticleRng;
use crate::schedule::SimulationClock;
use crate::settings::SimulationSettings;
use crate::surfaces::SurfaceIndex;
use crate::surfaces::broad_phase::FlightAssumption;
use crate::surfaces::contact::{Contact, Deposit, PendingDeposits, StepOutcome, resolve_step};
use crate::surfaces::obstacle::{NoObstacles, ObstacleCaster, ObstacleImpact, ObstacleSet};

/// Candidates resolved per parallel job: against the analytic surfaces alone most cost tens of
/// nanoseconds (rejected by the planes' signed distances), so chunks of 1024 and at least
/// [`MIN_PARALLEL_JOBS`] of them; where obstacles may be ray cast a candidate can cost
/// microseconds, so chunks of 256 and [`MIN_HEAVY_PARALLEL_JOBS`].
const COLLIDE_CHUNK: usize = 1024;
const COLLIDE_CHUNK_CAST: usize = 256;

/// What one chunk of candidates produced, combined in chunk order.
#[derive(Default)]
struct ChunkOutcome {
    deposits: Vec<Deposit>,
    /// The surface of each rebound on a surface, and the particle's mass.
    rebounds: Vec<(u32, f64)>,
    /// Every impact on an obstacle.
    obstacle_impacts: Vec<ObstacleImpact>,
    retiring: Vec<u32>,
    non_finite: u64,
}

/// Everything collision reads and writes, for [`collide_particles`] and for other backends' systems.
#[derive(bevy::ecs::system::SystemParam)]
pub struct CollisionWorld<'w, 's> {
    pub settings: Res<'w, SimulationSettings>,
    pub gravity: Res<'w, Gravity>,
    pub index: Res<'w, SurfaceIndex>,
    pub pool: ResMut<'w, ParticlePool>,
    pub pending: ResMut<'w, PendingDeposits>,
    pub ledger: ResMut<'w, MassLedger>,
    pub clock: Res<'w, SimulationClock>,
    pub obstacles: ResMut<'w, ObstacleSet>,
    pub heightfields: Query<'w, 's, &'static Heightfield>,
}

/// The core's collision system: surfaces only. It stands down when [`ObstacleBackend`]
/// is present (another plugin then runs [`collide_particles_with`] with its obstacles).
pub fn collide_particles(world: CollisionWorld) {
    collide_particles_with(world, &NoObstacles);
}

/// Collision over the particles integration left as candidates. It also settles every
/// other fate of the step: a particle that ends the step outside the bounds (or with a non-finite state)
/// or older than its lifetime is marked for retirement, and the others get a new `safe_until_s`. The
/// candidates are resolved in chunks on the compute task pool; results do not depend on the thread count.
pub fn collide_particles_with<O: ObstacleCaster + ?Sized>(world: CollisionWorld, caster: &O) {
    let CollisionWorld {
        settings,
        gravity,
        index,
        mut pool,
        mut pending,
        mut ledger,
        clock,
        mut obstacles,
        heightfields,
    } = world;
    let obstacle_set = &*obstacles;
    let flight = Flight { integrator: settings.integrator, gravity: gravity.0, drag: settings.drag };
    let index = &*index;
    let pending = &mut *pending;
    pending.rebounds.clear();
    pending.rebounds.resize(index.surfaces.len(), 0);
    pending.rebound_mass_kg.clear();
    pending.rebound_mass_kg.resize(index.surfaces.len(), 0.0);
    let dt = settings.dt_s;
    let limits = settings.contact_limits();
    let (lo, hi) = settings.bounds_box().unwrap_or((DVec3::NEG_INFINITY, DVec3::INFINITY));
    let max_age = settings.max_lifetime_s;
    let t_end = clock.time_s + settings.dt_s;
    let can_skip = settings.skip_free_flight && flight.velocity_change_is_bounded_by_gravity();
    let bounds = settings.bounds.map(|_| (lo, hi));
    let g = gravity.0;
    // Layers, by surface index, for materials whose rebound depends on the local thickness.
    let layers: Vec<Option<&Heightfield>> = if index.surfaces.iter().any(|s| s.material.cushion.is_some()) {
        index.surfaces.iter().map(|s| heightfields.get(s.entity).ok()).collect()
    } else {
        Vec::new()
    };
    let layers = &layers;
    let thickness_at = move |k: u32, uv: DVec2| {
        layers.get(k as usize).copied().flatten().map_or(0.0, |hf| {
            let (ci, cj) = hf.cell_of(uv);
            hf.thickness[cj * hf.nu + ci]
        })
    };

    let pool = &mut *pool;
    pool.retiring.clear();
    let candidates = std::mem::take(&mut pool.candidates);
    // Chunks of candidates and the ranges of pool indices they cover (candidates are in index order).
    let casts = index.obstacle_all.is_some();
    let (chunk, min_jobs) =
        if casts { (COLLIDE_CHUNK_CAST, MIN_HEAVY_PARALLEL_JOBS) } else { (COLLIDE_CHUNK, MIN_PARALLEL_JOBS) };
    let chunks: Vec<&[u32]> = candidates.chunks(chunk).collect();
    let mut starts: Vec<usize> = chunks.iter().map(|c| c[0] as usize).collect();
    if let Some(first) = starts.first_mut() {
        *first = 0;
    }
    let n = pool.len();
    let lengths: Vec<usize> =
        starts.iter().enumerate().map(|(k, &s)| starts.get(k + 1).copied().unwrap_or(n) - s).collect();
    let (end_position, end_velocity, mass, birth) = (&pool.end_position, &pool.end_velocity, &pool.mass, &pool.birth_s);
    let (first_new, new_step_time) = (pool.first_new, &pool.new_step_time);
    let step_time = move |i: usize| if i >= first_new { new_step_time[i - first_new] } else { dt };
    let t_start = clock.time_s;
    let anchored = settings.integrator == Integrator::Analytic && settings.drag == Drag::None;
    let foresight = match (anchored, settings.drag) {
        (true, _) => FlightAssumption::Parabola { dt_s: dt },
        (false, Drag::None) => FlightAssumption::DragFree,
        (false, _) => FlightAssumption::Dragged,
    };
    let jobs: Vec<_> = split_lengths(&mut pool.position, &lengths)
        .into_iter()
        .zip(split_lengths(&mut pool.velocity, &lengths))
        .zip(split_lengths(&mut pool.rng, &lengths))
        .zip(split_lengths(&mut pool.fate, &lengths))
        .zip(split_lengths(&mut pool.safe_until_s, &lengths))
        .zip(split_lengths(&mut pool.anchor_time_s, &lengths))
        .zip(split_lengths(&mut pool.history, &lengths))
        .zip(chunks.iter().zip(&starts))
        .map(|(((((((position, velocity), rngs), fates), safe), anchor), histories), (&chunk, &start))| {
            move || {
                let mut out = ChunkOutcome::default();
                for &i in chunk {
                    let i = i as usize;
                    let j = i - start;
                    let tau = step_time(i);
                    // The state at the start of this step's flight: the anchored state carried forward to
                    // the step's start (or the emission state, for a particle emitted in this step).
                    let since = (t_start - anchor[j]).max(0.0);
                    let (p0, v0) = if since > 0.0 {
                        ballistic(g, position[j], velocity[j], since)
                    } else {
                        (position[j], velocity[j])
                    };
                    let p1 = end_position[i];
                    let rebounds_before = out.rebounds.len() + out.obstacle_impacts.len();
                    let step = if index.cannot_hit(p0, p1) {
                        StepOutcome { position: p1, velocity: end_velocity[i], adhered: None }
                    } else {
                        let mut rng = ParticleRng(rngs[j]);
                        let mut struck_target = false;
                        let step = resolve_step(
                            &flight,
                            index,
                            (caster, obstacle_set),
                            p0,
                            v0,
                            p1,
                            end_velocity[i],
                            tau,
                            &mut rng,
                            limits,
                            thickness_at,
                            |contact, speed| match contact {
                                Contact::Surface { surface, uv, .. } => {
                                    struck_target |= index.on_target(surface, uv);
                                    out.rebounds.push((surface, mass[i]));
                                }
                                Contact::Obstacle { obstacle } => out.obstacle_impacts.push(ObstacleImpact {
                                    obstacle,
                                    mass_kg: mass[i],
                                    speed_m_s: speed,
                                    adhered: false,
                                }),
                            },
                        );
                        rngs[j] = rng.0;
                        if struck_target {
                            histories[j] = histories[j].with(ParticleHistory::STRUCK_TARGET);
                        }
                        step
                    };
                    // An anchored particle that struck nothing keeps its anchor: its flight goes on along
                    // the same parabola. Otherwise its state is now that at the end of the step.
                    let rebounded = out.rebounds.len() + out.obstacle_impacts.len() > rebounds_before;
                    if !anchored || step.adhered.is_some() || rebounded {
                        (position[j], velocity[j], anchor[j]) = (step.position, step.velocity, t_end);
                    }
                    let age = t_end - birth[i];
                    if can_skip && step.adhered.is_none() {
                        let to_expiry = max_age - age;
                        safe[j] = t_end
                            + index
                                .time_to_reach(step.position, step.velocity, g, dt, bounds, foresight)
                                .min(to_expiry);
                    }
                    let fate = if let Some(contact) = step.adhered {
                        match contact {
                            Contact::Surface { surface, uv, front } => out.deposits.push(Deposit {
                                surface,
                                uv,
                                mass_kg: mass[i],
                                front,
                                history: histories[j],
                            }),
                            Contact::Obstacle { obstacle } => out.obstacle_impacts.push(ObstacleImpact {
                                obstacle,
                                mass_kg: mass[i],
                                speed_m_s: step.velocity.length(),
                                adhered: true,
                            }),
                        }
                        Fate::Adhered
                    } else if !(step.position.is_finite() && step.velocity.is_finite()) {
                        out.non_finite += 1;
                        Fate::OutOfBounds
                    } else if !(step.position.cmpge(lo).all() && step.position.cmple(hi).all()) {
                        Fate::OutOfBounds
                    } else if age > max_age {
                        Fate::Expired
                    } else if can_skip && index.unreachable(step.position, step.velocity, g) {
                        Fate::Unreachable
                    } else {
                        continue;
                    };
                    fates[j] = fate;
                    out.retiring.push(i as u32);
                }
                out
            }
        })
        .collect();
    for out in run_in_order(jobs, settings.parallel, min_jobs) {
        pending.deposits.extend(out.deposits);
        for &(k, mass_kg) in &out.rebounds {
            pending.rebounds[k as usize] += 1;
            pending.rebound_mass_kg[k as usize] += mass_kg;
        }
        ledger.rebound_events += out.rebounds.len() as u64;
        for hit in &out.obstacle_impacts {
            if let Some(o) = obstacles.obstacles.get_mut(hit.obstacle as usize) {
                o.tally.record(hit.mass_kg, hit.speed_m_s, hit.adhered);
                if hit.adhered {
                    ledger.obstacle_mass_kg += hit.mass_kg;
                    ledger.obstacle_particles += 1;
                } else {
                    ledger.rebound_events += 1;
                }
            } else {
                // A caster naming an obstacle that is not listed: the mass is not lost, it is escaped.
                if hit.adhered {
                    ledger.escaped_mass_kg += hit.mass_kg;
                    ledger.escaped_particles += 1;
                }
            }
        }
        ledger.faults.particles_non_finite += out.non_finite;
        pool.retiring.extend(out.retiring);
    }
    pool.candidates = candidates;
}
