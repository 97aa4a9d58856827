//! Collision, rebound and adhesion: each particle's flight segment against every surface.
//!
//! For each particle the segment from its position to its integrated end point is tested against all
//! surfaces ([`crate::geometry`]); the earliest hit wins. At the hit the particle's velocity is that of its
//! flight at the hit time; the impact angle gives the rebound probability ([`crate::material`]), and one draw
//! from the particle's own random stream decides:
//! - adhere (probability `1 - p`): the particle stops at the hit point and is queued for deposition;
//! - rebound (probability `p`): the velocity is reflected and scaled by restitution, the particle is moved
//!   [`CONTACT_OFFSET`] off the surface, and the rest of the step is flown and tested again, so several
//!   impacts in one step are possible. An impact slower than `rest_speed_m_s` along the normal adheres:
//!   the particle comes to rest instead of bouncing ever lower, a micro-bounce each step (jitter). At the
//!   `max_impacts_per_step`-th impact in one step the particle
//!   adheres whatever the draw (so a particle trapped between surfaces cannot loop forever).
//!
//! Obstacles ([`crate::obstacle`]) take part through an [`ObstacleCaster`]: the part of the segment before
//! the earliest surface hit is cast against them, and an obstacle hit rebounds or adheres by the obstacle's
//! material like a surface hit, but adhered material stays on the obstacle and is only counted.

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};

use crate::geometry::{Aabb, CONTACT_OFFSET, Hit, impact_angle_deg, reflect};
use crate::heightfield::Heightfield;
use crate::integrator::{Flight, Gravity};
use crate::ledger::MassLedger;
use crate::obstacle::{OBSTACLE_CONTACT_OFFSET, ObstacleCaster, ObstacleImpact, ObstacleSet};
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
    /// Scratch of deposition: the step's deposits surface by surface.
    by_surface: Vec<Deposit>,
    starts: Vec<usize>,
    next: Vec<usize>,
    alive: Vec<bool>,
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
        index.for_each_cylinder_overlap(&Aabb::of_segment(p0, p1), |e| {
            if let Some(hit) = index.surfaces[e.surface as usize].shape.intersect(p0, p1) {
                consider(e.surface, hit);
            }
        });
    }
    best
}

/// The first contact of segment `p0 -> p1` by the end-point test ([`crate::geometry::PlacedShape::end_point_hit`]),
/// for [`CollisionTest::EndPoint`]; among several, the lowest index.
#[inline]
pub fn end_point_hit(index: &SurfaceIndex, p0: DVec3, p1: DVec3) -> Option<(u32, Hit)> {
    let mut best: Option<(u32, Hit)> = None;
    let mut consider = |k: u32| {
        if best.is_none_or(|(bk, _)| k < bk)
            && let Some(hit) = index.surfaces[k as usize].shape.end_point_hit(p0, p1)
        {
            best = Some((k, hit));
        }
    };
    for &k in &index.plane_surfaces {
        consider(k);
    }
    if !index.cylinder_tree.is_empty() {
        index.for_each_cylinder_overlap(&Aabb::of_segment(p0, p1), |e| consider(e.surface));
    }
    best
}

/// How a step's flight is tested against the surfaces.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum CollisionTest {
    /// The whole segment (chord) of the step: nothing it crosses is missed at any step length.
    #[default]
    Segment,
    /// Only where the step ends: a contact when the end point has crossed a surface, placed at its
    /// projection. Cheaper per test in principle, but a step longer than a bar is thick tunnels through
    /// it, and contacts land up to a step's travel off. For comparison on the speed/accuracy chart.
    EndPoint,
}

/// When an impact ends in adhesion whatever the rebound draw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactLimits {
    /// The impact that makes this many in one step adheres.
    pub max_impacts: u32,
    /// An impact slower than this along the normal adheres: the particle comes to rest.
    pub rest_speed_m_s: f64,
    /// How segments are tested against the surfaces.
    pub test: CollisionTest,
}

/// What a particle struck.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Contact {
    /// A surface: index into [`SurfaceIndex::surfaces`], heightfield coordinates, front or back.
    Surface { surface: u32, uv: DVec2, front: bool },
    /// An obstacle: index into [`ObstacleSet::obstacles`].
    Obstacle { obstacle: u32 },
}

/// The result of one particle's step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub position: DVec3,
    /// At the end of the step, or for an adhered particle at the moment of impact.
    pub velocity: DVec3,
    /// Where it adhered, if it did.
    pub adhered: Option<Contact>,
}

/// Flies one particle through one step of `tau` seconds starting at (`p`, `v`), whose collision-free end
/// is (`end_p`, `end_v`), resolving every impact on surfaces and on `obstacles`. `thickness_at(k, uv)` gives
/// the local layer thickness for a material with a cushion; `on_rebound` is told what each rebound struck
/// and the speed of the impact.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn resolve_step<O: ObstacleCaster + ?Sized>(
    flight: &Flight,
    index: &SurfaceIndex,
    obstacles: (&O, &ObstacleSet),
    mut p: DVec3,
    mut v: DVec3,
    mut end_p: DVec3,
    mut end_v: DVec3,
    mut tau: f64,
    rng: &mut ParticleRng,
    limits: ContactLimits,
    thickness_at: impl Fn(u32, DVec2) -> f64,
    mut on_rebound: impl FnMut(Contact, f64),
) -> StepOutcome {
    let (caster, set) = obstacles;
    let mut impacts = 0;
    loop {
        let surface_hit = match limits.test {
            CollisionTest::Segment => earliest_hit(index, p, end_p),
            CollisionTest::EndPoint => end_point_hit(index, p, end_p),
        };
        // Obstacles are cast only up to the surface hit, and only where they can be.
        let reach_end = surface_hit.map_or(end_p, |(_, h)| h.point);
        let obstacle_hit = if index.may_hit_obstacle(p, reach_end) { caster.first_hit(p, reach_end) } else { None };
        let (contact, t, point, normal, offset, material) = match (surface_hit, obstacle_hit) {
            (None, None) => return StepOutcome { position: end_p, velocity: end_v, adhered: None },
            (Some((k, hit)), None) => (
                Contact::Surface { surface: k, uv: hit.uv, front: hit.front },
                hit.t,
                hit.point,
                hit.normal,
                CONTACT_OFFSET,
                &index.surfaces[k as usize].material,
            ),
            (surface, Some(o)) => {
                // The cast ran over the part before the surface hit: its fraction is of that part.
                let t = surface.map_or(o.t, |(_, h)| o.t * h.t);
                let material = &set.obstacles[o.obstacle as usize].material;
                (Contact::Obstacle { obstacle: o.obstacle }, t, o.point, o.normal, OBSTACLE_CONTACT_OFFSET, material)
            }
        };
        impacts += 1;
        let t_hit = t * tau;
        let (_, v_hit) = flight.advance(p, v, t_hit);
        let draw = rng.next_f64();
        let resting = v_hit.dot(normal).abs() < limits.rest_speed_m_s;
        let rebounds = || {
            let angle = impact_angle_deg(v_hit, normal);
            let p_rebound = match (material.cushion, contact) {
                (Some(_), Contact::Surface { surface, uv, .. }) => {
                    material.rebound_probability_on(angle, thickness_at(surface, uv))
                }
                _ => material.rebound_probability(angle),
            };
            // Written as the complement of adhering (`draw >= p`), as the test has always been.
            #[allow(clippy::neg_cmp_op_on_partial_ord)]
            let rebounds = !(draw >= p_rebound);
            rebounds
        };
        // On a surface the cosine of the angle nearly always settles it (the same answer, without the angle).
        let settled = match contact {
            Contact::Surface { surface, .. } => {
                let speed = v_hit.length();
                let cos_angle = if speed == 0.0 { 1.0 } else { (v_hit.dot(normal).abs() / speed).clamp(0.0, 1.0) };
                material.rebound_settled(&index.surfaces[surface as usize].rebound_bins, cos_angle, draw)
            }
            Contact::Obstacle { .. } => None,
        };
        if impacts >= limits.max_impacts || resting || !settled.unwrap_or_else(rebounds) {
            return StepOutcome { position: point, velocity: v_hit, adhered: Some(contact) };
        }
        on_rebound(contact, v_hit.length());
        v = reflect(v_hit, normal, material.restitution.normal, material.restitution.tangential);
        p = point + normal * offset;
        tau -= t_hit;
        (end_p, end_v) = flight.advance(p, v, tau);
    }
}

/// Candidates resolved per parallel job: against the analytic surfaces alone most cost tens of
/// nanoseconds (rejected by the planes' signed distances), so chunks of 1024 and at least
/// [`crate::parallel::MIN_PARALLEL_JOBS`] of them; where obstacles may be ray cast a candidate can cost
/// microseconds, so chunks of 256 and [`crate::parallel::MIN_HEAVY_PARALLEL_JOBS`].
const COLLIDE_CHUNK: usize = 1024;
const COLLIDE_CHUNK_CAST: usize = 256;

/// What one chunk of candidates produced, combined in chunk order.
#[derive(Default)]
struct ChunkOutcome {
    deposits: Vec<Deposit>,
    /// The surface of each rebound on a surface.
    rebounds: Vec<u32>,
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
    pub clock: Res<'w, crate::schedule::SimulationClock>,
    pub obstacles: ResMut<'w, ObstacleSet>,
    pub heightfields: Query<'w, 's, &'static Heightfield>,
}

/// The core's collision system: surfaces only. It stands down when [`crate::obstacle::ObstacleBackend`]
/// is present (another plugin then runs [`collide_particles_with`] with its obstacles).
pub fn collide_particles(world: CollisionWorld) {
    collide_particles_with(world, &crate::obstacle::NoObstacles);
}

/// Collision over the particles integration left as candidates. It also settles every
/// other fate of the step: a particle that ends the step outside the bounds (or with a non-finite state)
/// or older than its lifetime is marked for retirement, and the others get a new `safe_until_s`. The
/// candidates are resolved in chunks on the compute task pool; results do not depend on the thread count.
pub fn collide_particles_with<O: ObstacleCaster + ?Sized>(world: CollisionWorld, caster: &O) {
    use crate::parallel::{run_in_order, split_lengths};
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
    let (chunk, min_jobs) = if casts {
        (COLLIDE_CHUNK_CAST, crate::parallel::MIN_HEAVY_PARALLEL_JOBS)
    } else {
        (COLLIDE_CHUNK, crate::parallel::MIN_PARALLEL_JOBS)
    };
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
    let anchored = settings.integrator == crate::integrator::Integrator::Analytic
        && settings.drag == crate::integrator::Drag::None;
    let foresight = match (anchored, settings.drag) {
        (true, _) => crate::broad_phase::Foresight::Parabola { dt_s: dt },
        (false, crate::integrator::Drag::None) => crate::broad_phase::Foresight::DragFree,
        (false, _) => crate::broad_phase::Foresight::Dragged,
    };
    let jobs: Vec<_> = split_lengths(&mut pool.position, &lengths)
        .into_iter()
        .zip(split_lengths(&mut pool.velocity, &lengths))
        .zip(split_lengths(&mut pool.rng, &lengths))
        .zip(split_lengths(&mut pool.fate, &lengths))
        .zip(split_lengths(&mut pool.safe_until_s, &lengths))
        .zip(split_lengths(&mut pool.anchor_time_s, &lengths))
        .zip(chunks.iter().zip(&starts))
        .map(|((((((position, velocity), rngs), fates), safe), anchor), (&chunk, &start))| {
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
                        crate::integrator::ballistic(g, position[j], velocity[j], since)
                    } else {
                        (position[j], velocity[j])
                    };
                    let p1 = end_position[i];
                    let rebounds_before = out.rebounds.len() + out.obstacle_impacts.len();
                    let step = if index.cannot_hit(p0, p1) {
                        StepOutcome { position: p1, velocity: end_velocity[i], adhered: None }
                    } else {
                        let mut rng = ParticleRng(rngs[j]);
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
                                Contact::Surface { surface, .. } => out.rebounds.push(surface),
                                Contact::Obstacle { obstacle } => out.obstacle_impacts.push(ObstacleImpact {
                                    obstacle,
                                    mass_kg: mass[i],
                                    speed_m_s: speed,
                                    adhered: false,
                                }),
                            },
                        );
                        rngs[j] = rng.0;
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
                            Contact::Surface { surface, uv, front } => {
                                out.deposits.push(Deposit { surface, uv, mass_kg: mass[i], front })
                            }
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
        for k in &out.rebounds {
            pending.rebounds[*k as usize] += 1;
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
        }
    }
    for k in 0..n {
        starts[k + 1] += starts[k];
    }
    let mut by_surface = std::mem::take(&mut pending.by_surface);
    by_surface.clear();
    by_surface.resize(starts[n], Deposit { surface: 0, uv: DVec2::ZERO, mass_kg: 0.0, front: true });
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
        }
    }
    pending.by_surface = by_surface;
    pending.starts = starts;
    pending.next = next;
}
