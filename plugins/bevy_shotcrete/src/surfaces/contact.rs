//! Collision, rebound and adhesion: each particle's flight segment against every surface.
//!
//! For each particle the segment from its position to its integrated end point is tested against all
//! surfaces ([`crate::physics::geometry`]); the earliest hit wins. At the hit the particle's velocity is that of its
//! flight at the hit time; the impact angle gives the rebound probability ([`crate::physics::material`]), and one draw
//! from the particle's own random stream decides:
//! - adhere (probability `1 - p`): the particle stops at the hit point and is queued for deposition;
//! - rebound (probability `p`): the velocity is reflected and scaled by restitution, the particle is moved
//!   [`CONTACT_OFFSET`] off the surface, and the rest of the step is flown and tested again, so several
//!   impacts in one step are possible. An impact slower than `rest_speed_m_s` along the normal adheres:
//!   the particle comes to rest instead of bouncing ever lower, a micro-bounce each step (jitter). At the
//!   `max_impacts_per_step`-th impact in one step the particle
//!   adheres whatever the draw (so a particle trapped between surfaces cannot loop forever).
//!
//! Obstacles ([`crate::surfaces::obstacle`]) take part through an [`ObstacleCaster`]: the part of the segment before
//! the earliest surface hit is cast against them, and an obstacle hit rebounds or adheres by the obstacle's
//! material like a surface hit, but adhered material stays on the obstacle and is only counted.

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};

use crate::physics::ballistics::Flight;
use crate::physics::geometry::{Aabb, CONTACT_OFFSET, Hit, impact_angle_deg, reflect};
use crate::physics::rng::ParticleRng;
use crate::settings::{CollisionTest, ContactLimits};
use crate::surfaces::obstacle::{OBSTACLE_CONTACT_OFFSET, ObstacleCaster, ObstacleSet};
use crate::surfaces::surface::SurfaceIndex;

/// A particle that adhered this step, waiting to be added to its surface's heightfield.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deposit {
    /// Index into [`SurfaceIndex::surfaces`].
    pub surface: u32,
    pub uv: DVec2,
    pub mass_kg: f64,
    /// Struck the surface's front.
    pub front: bool,
    /// The particle's history (for the waste split of a deposit off the targets).
    pub history: crate::particles::ParticleHistory,
}

/// This step's adhesions and per-surface impact counts, filled by collision and drained by deposition.
#[derive(Resource, Clone, Debug, Default)]
pub struct PendingDeposits {
    pub deposits: Vec<Deposit>,
    /// Rebounds per indexed surface this step, and the mass that rebounded.
    pub rebounds: Vec<u64>,
    pub rebound_mass_kg: Vec<f64>,
    /// Scratch of the deposit stage: the step's deposits surface by surface.
    pub(crate) by_surface: Vec<Deposit>,
    pub(crate) starts: Vec<usize>,
    pub(crate) next: Vec<usize>,
    pub(crate) alive: Vec<bool>,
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
            if let Some(hit) = index.surfaces[e.surface as usize].intersect(p0, p1) {
                consider(e.surface, hit);
            }
        });
    }
    best
}

/// The first contact of segment `p0 -> p1` by the end-point test ([`crate::physics::geometry::PlacedShape::end_point_hit`]),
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
        let obstacle_hit = if caster.may_hit(index, p, reach_end) { caster.first_hit(p, reach_end) } else { None };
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
        // The struck face's orientation to gravity scales the rebound probability by `k`: the draw
        // rebounds below `k p`, that is where `draw / k` lies below `p` (so the bins still settle it).
        let k = material.orientation.map_or(1.0, |o| o.factor(normal, flight.gravity));
        let rebounds = || {
            let angle = impact_angle_deg(v_hit, normal);
            let p_rebound = match (material.cushion, contact) {
                (Some(_), Contact::Surface { surface, uv, .. }) => {
                    material.rebound_probability_on(angle, thickness_at(surface, uv))
                }
                _ => material.rebound_probability(angle),
            };
            let p_rebound = if material.orientation.is_some() { (p_rebound * k).min(1.0) } else { p_rebound };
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
                // A factor of 0 never rebounds: left to the probability.
                if k > 0.0 {
                    let scaled = if material.orientation.is_some() { draw / k } else { draw };
                    material.rebound_settled(&index.surfaces[surface as usize].rebound_bins, cos_angle, scaled)
                } else {
                    None
                }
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
