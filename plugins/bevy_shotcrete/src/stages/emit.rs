//! Emission: nozzles put new particles into the pool.
//!
//! A [`Nozzle`] sits on any entity; its `GlobalTransform` is the nozzle tip and its **local -Z axis is the
//! spray axis** (Bevy's `Transform::forward()`), so `Transform::looking_at(target, up)` aims it. An optional
//! [`NozzleMotion`] moves the spray relative to that pose as a function of simulation time (the entity's own
//! `Transform` is left alone).
//!
//! Each particle
//! - starts at a point drawn uniformly over the aperture disc (diameter `aperture_diameter_m`, in the
//!   nozzle's local XY plane), by rejection from the enclosing square;
//! - flies off in a direction inside the spray cone of full angle `spread_deg` about the axis, drawn
//!   independently of its start point, by [`ConeDistribution`]: `Uniform` spreads directions evenly over
//!   the cone's solid angle (`cos θ` uniform in `[cos(spread/2), 1]`, azimuth uniform); `Gaussian` draws the
//!   two small-angle deflections from a normal distribution of standard deviation `sigma_deg`, truncated at
//!   the cone (drawn from the truncated distribution in one draw; denser on the axis, as measured by
//!   Ginouse & Jolin);
//! - has a speed drawn uniformly in `[speed_m_s.min, speed_m_s.max]`, the speed on the axis; with the
//!   [`SpeedProfile::EdgeFalloff`] profile it is scaled by `1 - (1 - edge_fraction) (θ / θ_edge)^2` at
//!   `θ` off the axis, `θ_edge` being half the spread (measured sprays: 27-36 m/s in the centre, about
//!   20 m/s at the edges);
//! - with `inherit_velocity` (the default), has the nozzle tip's own velocity added: its [`NozzleMotion`]'s
//!   and the [`NozzleVelocity`] that whatever carries the nozzle (a robot, a toolpath) sets;
//! - has the mass `flow / rate_per_s`, with flow given in kg/s or in m^3/h with a density.
//!
//! Emission times are spaced exactly `1 / rate_per_s` apart across steps (the fraction left over from one
//! step carries to the next), and a particle emitted part-way through a step flies only the rest of that
//! step, so the spray has no step-sized gaps at any `dt`. When the pool is full a particle is not emitted:
//! it is counted as held back (`NozzleEmitter::held_back`), and its mass never enters the ledger.

use bevy::ecs::prelude::*;
use bevy::math::{DMat3, DQuat, DVec3};
use bevy::transform::components::{GlobalTransform, Transform};
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::particles::MassLedger;
use crate::particles::{NewParticle, ParticlePool};
use crate::physics::rng::{ParticleRng, stream_rng};
use crate::schedule::SimulationClock;
use crate::settings::SimulationSettings;

/// How spray directions are distributed inside the cone.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum ConeDistribution {
    /// Evenly over the cone's solid angle.
    #[default]
    Uniform,
    /// Small-angle deflections normal with standard deviation `sigma_deg`, truncated at the cone.
    Gaussian { sigma_deg: f64 },
}

/// How the speed of a particle depends on its direction in the cone.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum SpeedProfile {
    /// The same speed range in every direction (the reference paper's model).
    #[default]
    Uniform,
    /// The speed drawn from the range holds on the axis and falls quadratically in the angle off the
    /// axis, to `edge_fraction` of it at the cone's edge (half the spread), within (0, 1].
    EdgeFalloff { edge_fraction: f64 },
}

impl SpeedProfile {
    /// The factor on the axis speed at `theta` radians off the axis, the cone's edge at `edge` radians.
    #[inline]
    pub fn factor(&self, theta: f64, edge: f64) -> f64 {
        match *self {
            SpeedProfile::Uniform => 1.0,
            SpeedProfile::EdgeFalloff { edge_fraction } => {
                if edge <= 0.0 {
                    return 1.0;
                }
                let x = (theta / edge).min(1.0);
                1.0 - (1.0 - edge_fraction) * x * x
            }
        }
    }
}

/// The velocity of a nozzle's tip in the world frame, m/s, set by whatever moves the nozzle entity (a
/// robot, a toolpath follower) for the current step. A nozzle's [`NozzleMotion`] adds its own.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct NozzleVelocity(pub DVec3);

/// A speed interval in m/s.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedRange {
    pub min: f64,
    pub max: f64,
}

/// The material flow through a nozzle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Flow {
    /// Kilograms per second.
    MassPerSecond { kg_per_s: f64 },
    /// Cubic metres per hour of material of the given density.
    VolumePerHour { m3_per_h: f64, density_kg_m3: f64 },
}

impl Flow {
    pub fn kg_per_s(&self) -> f64 {
        match *self {
            Flow::MassPerSecond { kg_per_s } => kg_per_s,
            Flow::VolumePerHour { m3_per_h, density_kg_m3 } => m3_per_h * density_kg_m3 / 3600.0,
        }
    }
}

/// A spray nozzle's settings. Runtime state lives in [`NozzleEmitter`].
#[derive(Component, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[require(NozzleEmitter, Transform)]
#[serde(deny_unknown_fields)]
pub struct Nozzle {
    /// Diameter of the disc particles start from, in metres.
    pub aperture_diameter_m: f64,
    /// Full angle of the spray cone, in degrees, within [0, 180).
    pub spread_deg: f64,
    #[serde(default)]
    pub cone: ConeDistribution,
    pub speed_m_s: SpeedRange,
    /// How the speed falls toward the edge of the cone; `Uniform` (the default) keeps one range throughout.
    #[serde(default)]
    pub speed_profile: SpeedProfile,
    /// Add the nozzle tip's own velocity to its particles' (the default). `false`: particles leave at the
    /// drawn velocity whatever the nozzle does, as in the reference paper.
    #[serde(default = "yes")]
    pub inherit_velocity: bool,
    /// Particles emitted per second.
    pub rate_per_s: f64,
    pub flow: Flow,
    #[serde(default = "yes")]
    pub enabled: bool,
    /// If set, the nozzle sprays only in steps that start within `[on, off)` seconds of simulated time.
    #[serde(default)]
    pub active_s: Option<(f64, f64)>,
    /// Random stream number: nozzles of one run must have distinct streams to spray independently.
    /// Scene files do not carry it: the loader numbers nozzles in order.
    #[serde(skip)]
    pub stream: u64,
}

fn yes() -> bool {
    true
}

impl Default for Nozzle {
    /// A wet-mix nozzle: 50 mm aperture, 10 degree cone, 25-35 m/s, 10 m^3/h at 2300 kg/m^3, 100 000
    /// particles/s.
    fn default() -> Self {
        Self {
            aperture_diameter_m: 0.05,
            spread_deg: 10.0,
            cone: ConeDistribution::Uniform,
            speed_m_s: SpeedRange { min: 25.0, max: 35.0 },
            speed_profile: SpeedProfile::Uniform,
            inherit_velocity: true,
            rate_per_s: 100_000.0,
            flow: Flow::VolumePerHour { m3_per_h: 10.0, density_kg_m3: 2300.0 },
            enabled: true,
            active_s: None,
            stream: 0,
        }
    }
}

impl Nozzle {
    /// Whether every setting is finite and in range (what the scene validator checks, for nozzles an
    /// app builds itself).
    pub fn is_usable(&self) -> bool {
        let finite = [
            self.aperture_diameter_m,
            self.spread_deg,
            self.speed_m_s.min,
            self.speed_m_s.max,
            self.rate_per_s,
            self.flow.kg_per_s(),
        ]
        .iter()
        .all(|x| x.is_finite());
        let cone_ok = match self.cone {
            ConeDistribution::Uniform => true,
            ConeDistribution::Gaussian { sigma_deg } => sigma_deg.is_finite() && sigma_deg > 0.0,
        };
        let profile_ok = match self.speed_profile {
            SpeedProfile::Uniform => true,
            SpeedProfile::EdgeFalloff { edge_fraction } => edge_fraction > 0.0 && edge_fraction <= 1.0,
        };
        finite
            && cone_ok
            && profile_ok
            && self.aperture_diameter_m >= 0.0
            && (0.0..180.0).contains(&self.spread_deg)
            && self.speed_m_s.min >= 0.0
            && self.speed_m_s.min <= self.speed_m_s.max
            && self.rate_per_s >= 0.0
            && self.flow.kg_per_s() >= 0.0
    }

    /// Mass of each particle in kg.
    pub fn particle_mass_kg(&self) -> f64 {
        if self.rate_per_s > 0.0 { self.flow.kg_per_s() / self.rate_per_s } else { 0.0 }
    }
}

/// Runtime state of a nozzle.
#[derive(Component, Clone, Debug, Default)]
pub struct NozzleEmitter {
    /// Fraction of a particle owed from earlier steps, in [0, 1).
    pub carry: f64,
    /// The nozzle's generator, seeded on first use from the run's seed and the nozzle's stream.
    pub rng: Option<ChaCha8Rng>,
    pub emitted: u64,
    pub held_back: u64,
    pub held_back_mass_kg: f64,
}

/// A scripted motion of the spray relative to the nozzle entity's pose, over simulation time.
#[derive(Component, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum NozzleMotion {
    /// No motion.
    #[default]
    Fixed,
    /// Constant translation velocity in the world frame.
    Linear { velocity_m_s: (f64, f64, f64) },
    /// A serpentine raster centred on the pose: passes of `width_m` along `u_axis`, stepping
    /// `pass_spacing_m` along `v_axis` from `-height_m/2` to `+height_m/2` (bottom up), at `speed_m_s`
    /// along the path; at the end it runs the path back, and so on. Axes are world directions.
    Raster {
        width_m: f64,
        height_m: f64,
        pass_spacing_m: f64,
        speed_m_s: f64,
        #[serde(default = "x_axis")]
        u_axis: (f64, f64, f64),
        #[serde(default = "y_axis")]
        v_axis: (f64, f64, f64),
    },
    /// Swings the spray direction about a world `axis` through the nozzle tip, between `from_deg` and
    /// `to_deg` and back at `rate_deg_s`, while the tip moves at `advance_m_s` (world frame).
    Sweep {
        axis: (f64, f64, f64),
        from_deg: f64,
        to_deg: f64,
        rate_deg_s: f64,
        #[serde(default)]
        advance_m_s: (f64, f64, f64),
    },
}

fn x_axis() -> (f64, f64, f64) {
    (1.0, 0.0, 0.0)
}
fn y_axis() -> (f64, f64, f64) {
    (0.0, 1.0, 0.0)
}

fn v3(t: (f64, f64, f64)) -> DVec3 {
    DVec3::new(t.0, t.1, t.2)
}

/// Position along a back-and-forth path of one-way length `length` after travelling `s`.
fn ping_pong(s: f64, length: f64) -> f64 {
    if length <= 0.0 {
        return 0.0;
    }
    let m = s.rem_euclid(2.0 * length);
    if m <= length { m } else { 2.0 * length - m }
}

/// Where a raster is at a time: in which one-way run (even forward, odd back), on which leg `k` (a pass
/// and the step up after it), and how far along that leg.
struct RasterPlace {
    run: f64,
    k: f64,
    within: f64,
}

impl RasterPlace {
    fn at(width_m: f64, height_m: f64, pass_spacing_m: f64, speed_m_s: f64, t: f64) -> Self {
        let passes = (height_m / pass_spacing_m + 1e-9).floor() + 1.0;
        let one_way = passes * width_m + (passes - 1.0) * pass_spacing_m;
        let travelled = speed_m_s * t;
        let run = if one_way > 0.0 { (travelled / one_way).floor() } else { 0.0 };
        let s = ping_pong(travelled, one_way);
        let leg = width_m + pass_spacing_m;
        let k = (s / leg).floor().min(passes - 1.0);
        Self { run, k, within: s - k * leg }
    }
}

impl NozzleMotion {
    /// The offset at time `t`: a world translation of the tip and a world rotation about the tip.
    pub fn offset(&self, t: f64) -> (DVec3, DQuat) {
        match *self {
            NozzleMotion::Fixed => (DVec3::ZERO, DQuat::IDENTITY),
            NozzleMotion::Linear { velocity_m_s } => (v3(velocity_m_s) * t, DQuat::IDENTITY),
            NozzleMotion::Raster { width_m, height_m, pass_spacing_m, speed_m_s, u_axis, v_axis } => {
                let RasterPlace { k, within, .. } = RasterPlace::at(width_m, height_m, pass_spacing_m, speed_m_s, t);
                let forward = (k as i64) % 2 == 0;
                let (u, v) = if within <= width_m {
                    let u = if forward { within } else { width_m - within };
                    (u, k * pass_spacing_m)
                } else {
                    let u = if forward { width_m } else { 0.0 };
                    (u, k * pass_spacing_m + (within - width_m))
                };
                let offset =
                    v3(u_axis).normalize() * (u - 0.5 * width_m) + v3(v_axis).normalize() * (v - 0.5 * height_m);
                (offset, DQuat::IDENTITY)
            }
            NozzleMotion::Sweep { axis, from_deg, to_deg, rate_deg_s, advance_m_s } => {
                let span = to_deg - from_deg;
                let angle = from_deg + span.signum() * ping_pong(rate_deg_s * t, span.abs());
                (v3(advance_m_s) * t, DQuat::from_axis_angle(v3(axis).normalize(), angle.to_radians()))
            }
        }
    }

    /// Which straight piece of its path the motion is on at time `t`, for motions that are affine in
    /// time piece by piece and do not turn the spray (`None` for a sweep). Two times on the same piece
    /// have every time between them on it too (each piece is one pass or one step up of a raster, in one
    /// direction of travel), so the offset between them is the straight line between theirs.
    pub fn piece(&self, t: f64) -> Option<(i64, i64)> {
        match *self {
            NozzleMotion::Fixed | NozzleMotion::Linear { .. } => Some((0, 0)),
            NozzleMotion::Raster { width_m, height_m, pass_spacing_m, speed_m_s, .. } => {
                let RasterPlace { run, k, within } = RasterPlace::at(width_m, height_m, pass_spacing_m, speed_m_s, t);
                Some((run as i64, 2 * k as i64 + i64::from(within > width_m)))
            }
            NozzleMotion::Sweep { .. } => None,
        }
    }

    /// The velocity of the tip at time `t`, m/s (world frame): the derivative of the offset's translation
    /// (a central difference over a tenth of a millisecond, exact on the straight pieces of a path; at a
    /// raster's corner the mean of the two pieces').
    pub fn tip_velocity(&self, t: f64) -> DVec3 {
        match *self {
            NozzleMotion::Fixed => DVec3::ZERO,
            NozzleMotion::Linear { velocity_m_s } => v3(velocity_m_s),
            NozzleMotion::Sweep { advance_m_s, .. } => v3(advance_m_s),
            NozzleMotion::Raster { .. } => {
                const H: f64 = 5e-5;
                (self.offset(t + H).0 - self.offset((t - H).max(0.0)).0) / (t + H - (t - H).max(0.0))
            }
        }
    }

    /// The pose of the spray at time `t` given the entity's pose.
    pub fn pose_at(&self, base_position: DVec3, base_rotation: DQuat, t: f64) -> (DVec3, DQuat) {
        let (dp, dq) = self.offset(t);
        (base_position + dp, dq * base_rotation)
    }
}

/// The matrix that rotates a vector exactly as `q * v` does: its columns are `q` applied to the axes.
/// (`DMat3::from_quat` assumes a unit quaternion; one that came through `f32` is unit only to about
/// 1e-7, and the two would disagree by that much.)
fn rotation_matrix(q: DQuat) -> DMat3 {
    DMat3::from_cols(q * DVec3::X, q * DVec3::Y, q * DVec3::Z)
}

/// A point drawn uniformly in the unit disc, by rejection from the square (no trigonometry).
#[inline]
fn unit_disc(rng: &mut impl RngCore) -> (f64, f64) {
    loop {
        let x = 2.0 * rng.random::<f64>() - 1.0;
        let y = 2.0 * rng.random::<f64>() - 1.0;
        if x * x + y * y <= 1.0 {
            return (x, y);
        }
    }
}

/// A uniformly distributed direction in the plane, as (cos, sin).
#[inline]
fn unit_circle(rng: &mut impl RngCore) -> (f64, f64) {
    loop {
        let (x, y) = unit_disc(rng);
        let r2 = x * x + y * y;
        if r2 > 1e-12 {
            let r = r2.sqrt();
            return (x / r, y / r);
        }
    }
}

/// A nozzle's sampling constants, worked out once per step rather than once per particle.
#[derive(Clone, Copy, Debug)]
pub struct EmissionSampler<'a> {
    nozzle: &'a Nozzle,
    /// Half the spread angle, in radians, and `1 - cos` of it.
    half: f64,
    one_minus_cos_half: f64,
    radius: f64,
    /// For a Gaussian cone, the share of the untruncated deflections that lie inside it,
    /// `1 - exp(-half^2 / 2 sigma^2)`.
    inside_share: f64,
}

impl<'a> EmissionSampler<'a> {
    pub fn new(nozzle: &'a Nozzle) -> Self {
        let half = (nozzle.spread_deg * 0.5).to_radians();
        let inside_share = match nozzle.cone {
            ConeDistribution::Uniform => 1.0,
            ConeDistribution::Gaussian { sigma_deg } => -(-0.5 * (half / sigma_deg.to_radians()).powi(2)).exp_m1(),
        };
        Self {
            nozzle,
            half,
            one_minus_cos_half: 1.0 - half.cos(),
            radius: 0.5 * nozzle.aperture_diameter_m,
            inside_share,
        }
    }

    /// Draws a spray direction in the nozzle's local frame (axis -Z). Always inline: out of line (as the
    /// compiler left it with `#[inline]` alone in some builds) the random state goes through memory.
    #[inline(always)]
    pub fn direction(&self, rng: &mut impl RngCore) -> DVec3 {
        self.direction_and_speed_factor(rng).0
    }

    /// [`EmissionSampler::direction`] and the factor the nozzle's [`SpeedProfile`] puts on the speed in
    /// that direction.
    #[inline(always)]
    fn direction_and_speed_factor(&self, rng: &mut impl RngCore) -> (DVec3, f64) {
        let profile = self.nozzle.speed_profile;
        let (cos_theta, sin_theta, factor) = match self.nozzle.cone {
            ConeDistribution::Uniform => {
                let c = (1.0 - rng.random::<f64>() * self.one_minus_cos_half).clamp(-1.0, 1.0);
                let factor = match profile {
                    SpeedProfile::Uniform => 1.0,
                    SpeedProfile::EdgeFalloff { .. } => profile.factor(c.acos(), self.half),
                };
                (c, (1.0 - c * c).max(0.0).sqrt(), factor)
            }
            ConeDistribution::Gaussian { sigma_deg } => {
                // The length of a 2D normal deflection (Rayleigh) truncated at the cone's edge, by inverting
                // its distribution over the share of it inside the cone: one draw, at any spread (a cone
                // of no spread leaves along the axis).
                let sigma = sigma_deg.to_radians();
                let u = rng.random::<f64>() * self.inside_share;
                let r = ((-2.0 * (-u).ln_1p()).sqrt() * sigma).min(self.half);
                let (s, c) = r.sin_cos();
                (c, s, profile.factor(r, self.half))
            }
        };
        let (ca, sa) = unit_circle(rng);
        (DVec3::new(sin_theta * ca, sin_theta * sa, -cos_theta), factor)
    }

    /// Draws a start point on the aperture disc, in the nozzle's local frame.
    pub fn origin(&self, rng: &mut impl RngCore) -> DVec3 {
        let (x, y) = unit_disc(rng);
        DVec3::new(self.radius * x, self.radius * y, 0.0)
    }

    /// Draws one particle leaving the nozzle at `pose`: its world position and velocity, and its own
    /// random seed.
    pub fn particle(&self, position: DVec3, rotation: DQuat, rng: &mut impl RngCore) -> (DVec3, DVec3, u64) {
        self.particle_rotated(position, |v| rotation * v, rng)
    }

    /// [`EmissionSampler::particle`] with the nozzle's orientation as a rotation matrix (worked out once
    /// per step where the spray does not turn).
    #[inline]
    pub fn particle_in(&self, position: DVec3, rotation: &DMat3, rng: &mut impl RngCore) -> (DVec3, DVec3, u64) {
        self.particle_rotated(position, |v| *rotation * v, rng)
    }

    #[inline(always)]
    fn particle_rotated(
        &self,
        position: DVec3,
        rotate: impl Fn(DVec3) -> DVec3,
        rng: &mut impl RngCore,
    ) -> (DVec3, DVec3, u64) {
        let origin = position + rotate(self.origin(rng));
        let (local, factor) = self.direction_and_speed_factor(rng);
        let direction = rotate(local);
        let speed = self.nozzle.speed_m_s;
        let axis_speed = speed.min + rng.random::<f64>() * (speed.max - speed.min);
        (origin, direction * (axis_speed * factor), rng.next_u64())
    }
}

/// Draws a spray direction in the nozzle's local frame (axis -Z).
pub fn sample_direction(nozzle: &Nozzle, rng: &mut impl RngCore) -> DVec3 {
    EmissionSampler::new(nozzle).direction(rng)
}

/// Draws a start point on the aperture disc, in the nozzle's local frame.
pub fn sample_origin(nozzle: &Nozzle, rng: &mut impl RngCore) -> DVec3 {
    EmissionSampler::new(nozzle).origin(rng)
}

/// Draws one particle leaving a nozzle at `pose`: its world position and velocity, and its own random seed.
pub fn sample_particle(
    nozzle: &Nozzle,
    position: DVec3,
    rotation: DQuat,
    rng: &mut impl RngCore,
) -> (DVec3, DVec3, u64) {
    EmissionSampler::new(nozzle).particle(position, rotation, rng)
}

/// How many particles a nozzle emits in a step of `dt` seconds, and how long before the end of the step
/// the first of them leaves: returns `(count, remaining_time_of_first)`; particle `j` has
/// `remaining_time_of_first - j / rate` left to fly. Updates the carried fraction.
pub fn emission_count(carry: &mut f64, rate_per_s: f64, dt: f64) -> (u64, f64) {
    if rate_per_s <= 0.0 {
        return (0, 0.0);
    }
    *carry += rate_per_s * dt;
    let n = carry.floor();
    *carry -= n;
    if n < 1.0 {
        return (0, 0.0);
    }
    (n as u64, (*carry + n - 1.0) / rate_per_s)
}

/// The emission system: every enabled nozzle emits its particles for this step.
pub fn emit_particles(
    clock: Res<SimulationClock>,
    settings: Res<SimulationSettings>,
    mut pool: ResMut<ParticlePool>,
    mut ledger: ResMut<MassLedger>,
    mut nozzles: Query<(&Nozzle, &mut NozzleEmitter, &GlobalTransform, Option<&NozzleMotion>, Option<&NozzleVelocity>)>,
    mut scratch: Local<Vec<NewParticle>>,
) {
    let (pool, ledger) = (&mut *pool, &mut *ledger);
    let dt = settings.dt_s;
    let t_end = clock.time_s + dt;
    for (nozzle, mut emitter, global, motion, carried) in &mut nozzles {
        if !nozzle.enabled || nozzle.active_s.is_some_and(|(on, off)| clock.time_s < on || clock.time_s >= off) {
            continue;
        }
        if !nozzle.is_usable() {
            ledger.faults.nozzle_steps_skipped += 1;
            continue;
        }
        let emitter = &mut *emitter;
        let (count, first_remaining) = emission_count(&mut emitter.carry, nozzle.rate_per_s, dt);
        if count == 0 {
            continue;
        }
        let rng = emitter.rng.get_or_insert_with(|| stream_rng(settings.seed, nozzle.stream));
        let (_, rot, pos) = global.to_scale_rotation_translation();
        let base_position = pos.as_dvec3();
        let base_rotation = rot.as_dquat();
        let mass = nozzle.particle_mass_kg();
        let interval = 1.0 / nozzle.rate_per_s;
        let sampler = EmissionSampler::new(nozzle);
        // Where the motion stays on one straight piece of its path over the step and does not turn the
        // spray (always, but for a sweep or a raster's corner), the pose is the straight line between the
        // step's ends: two path evaluations a step instead of one a particle.
        let t_start = clock.time_s;
        let straight = match motion {
            None => Some((base_position, DVec3::ZERO)),
            Some(m) if m.piece(t_start).is_some() && m.piece(t_start) == m.piece(t_end) => {
                let (p0, _) = m.pose_at(base_position, base_rotation, t_start);
                let (p1, _) = m.pose_at(base_position, base_rotation, t_end);
                Some((p0, (p1 - p0) / dt))
            }
            Some(_) => None,
        };
        let fixed_rotation = rotation_matrix(base_rotation);
        // The tip's velocity added to every particle's (none added when it is zero, so a still nozzle's
        // particles keep their drawn velocity to the bit).
        let carried = carried.filter(|_| nozzle.inherit_velocity).map_or(DVec3::ZERO, |v| v.0);
        let straight_tip_velocity = match straight {
            Some((_, rate)) if nozzle.inherit_velocity => carried + rate,
            _ => carried,
        };
        // The step's particles are drawn first and put into the pool in one go; the counts and the mass
        // are summed one particle after another, as the ledger always has.
        let mut room = pool.free();
        let mut batch = std::mem::take(&mut *scratch);
        batch.clear();
        let mut emitted_mass = ledger.emitted_mass_kg;
        let mut rejected = 0;
        for j in 0..count {
            if room == 0 {
                let skipped = count - j;
                emitter.held_back += skipped;
                emitter.held_back_mass_kg += skipped as f64 * mass;
                ledger.held_back_particles += skipped;
                ledger.held_back_mass_kg += skipped as f64 * mass;
                break;
            }
            let remaining = (first_remaining - j as f64 * interval).max(0.0);
            // One draw of the nozzle's portable stream seeds the particle's own fast stream, which draws
            // its emission and then its impacts.
            let mut particle_rng = ParticleRng(rng.next_u64());
            let (position, mut velocity, seed, tip_velocity) = match straight {
                Some((p0, rate)) => {
                    let at = p0 + rate * (t_end - remaining - t_start);
                    let (p, v, seed) = sampler.particle_in(at, &fixed_rotation, &mut particle_rng);
                    (p, v, seed, straight_tip_velocity)
                }
                None => {
                    let t = t_end - remaining;
                    let pose = motion.map(|m| m.pose_at(base_position, base_rotation, t));
                    let (at, rotation) = pose.unwrap_or((base_position, base_rotation));
                    let (p, v, seed) = sampler.particle(at, rotation, &mut particle_rng);
                    let own = motion.filter(|_| nozzle.inherit_velocity).map_or(DVec3::ZERO, |m| m.tip_velocity(t));
                    (p, v, seed, carried + own)
                }
            };
            if tip_velocity != DVec3::ZERO {
                velocity += tip_velocity;
            }
            if !(position.is_finite() && velocity.is_finite()) {
                rejected += 1;
                continue;
            }
            batch.push(NewParticle {
                position,
                velocity,
                mass_kg: mass,
                rng: seed,
                step_time_s: remaining,
                birth_s: t_end - remaining,
                history: crate::particles::ParticleHistory::NONE,
            });
            room -= 1;
            emitted_mass += mass;
        }
        let pushed = pool.push_emitted(&batch);
        debug_assert_eq!(pushed, batch.len(), "room was counted");
        emitter.emitted += batch.len() as u64;
        ledger.emitted_particles += batch.len() as u64;
        ledger.emitted_mass_kg = emitted_mass;
        ledger.faults.particles_rejected_at_emission += rejected;
        *scratch = batch;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(3)
    }

    #[test]
    fn directions_stay_in_the_cone_and_fill_its_solid_angle_evenly() {
        let nozzle = Nozzle { spread_deg: 30.0, ..Default::default() };
        let half = 15f64.to_radians();
        let mut r = rng();
        let n = 100_000;
        let bins = 10;
        let mut counts = vec![0usize; bins];
        let mut azimuth_sum = bevy::math::DVec2::ZERO;
        for _ in 0..n {
            let d = sample_direction(&nozzle, &mut r);
            assert!((d.length() - 1.0).abs() < 1e-12);
            let theta = (-d.z).acos();
            assert!(theta <= half + 1e-12, "outside the cone: {theta}");
            // Uniform over solid angle: (1 - cos θ) / (1 - cos half) is uniform on [0, 1].
            let x = (1.0 + d.z) / (1.0 - half.cos());
            counts[((x * bins as f64) as usize).min(bins - 1)] += 1;
            azimuth_sum += bevy::math::DVec2::new(d.x, d.y);
        }
        // Chi-square with 9 degrees of freedom: the 99.9 % point is 27.9.
        let expected = n as f64 / bins as f64;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - expected).powi(2) / expected).sum();
        assert!(chi2 < 27.9, "cone not filled evenly: chi2 = {chi2}, {counts:?}");
        // No azimuthal bias: the mean transverse component is within 5 sigma of zero.
        let sigma = (half.sin() / (n as f64).sqrt()).max(1e-9);
        assert!(azimuth_sum.length() / (n as f64) < 5.0 * sigma);
    }

    #[test]
    fn gaussian_cone_is_denser_on_the_axis_and_truncated() {
        let nozzle =
            Nozzle { spread_deg: 20.0, cone: ConeDistribution::Gaussian { sigma_deg: 3.0 }, ..Default::default() };
        let mut r = rng();
        let mut inner = 0;
        for _ in 0..20_000 {
            let theta = (-sample_direction(&nozzle, &mut r).z).acos().to_degrees();
            assert!(theta <= 10.0 + 1e-9);
            if theta <= 3.0 {
                inner += 1;
            }
        }
        // P(r <= sigma) for a 2D normal is 1 - e^{-1/2} = 0.393 (truncation at 3.3 sigma changes it by < 0.5 %).
        let f = inner as f64 / 20_000.0;
        assert!((f - 0.3935).abs() < 0.015, "{f}");
    }

    #[test]
    fn a_gaussian_cone_of_no_spread_leaves_along_its_axis_and_a_narrow_one_fills_it_as_the_normal_does() {
        let axis =
            Nozzle { spread_deg: 0.0, cone: ConeDistribution::Gaussian { sigma_deg: 3.0 }, ..Default::default() };
        let mut r = rng();
        for _ in 0..100 {
            assert_eq!(sample_direction(&axis, &mut r), DVec3::NEG_Z);
        }
        // A cone far narrower than the deflection (1° against 30°): nearly flat inside, so the share within
        // half the cone's angle is close to the area share, 1/4 (exactly (1 - e^-a/4) / (1 - e^-a) with
        // a = (1° / 30°)^2 / 2, the cone's half-angle against the deflection's deviation).
        let narrow =
            Nozzle { spread_deg: 2.0, cone: ConeDistribution::Gaussian { sigma_deg: 30.0 }, ..Default::default() };
        let n = 40_000;
        let inner = (0..n)
            .filter(|_| {
                let theta = (-sample_direction(&narrow, &mut r).z).acos().to_degrees();
                assert!(theta <= 1.0 + 1e-9);
                theta <= 0.5
            })
            .count();
        let a: f64 = 0.5 * (1.0f64 / 30.0).powi(2);
        let expected = (1.0 - (-a / 4.0).exp()) / (1.0 - (-a).exp());
        let sigma = (expected * (1.0 - expected) / n as f64).sqrt();
        assert!((inner as f64 / n as f64 - expected).abs() < 5.0 * sigma, "{inner} of {n}, expected {expected}");
    }

    #[test]
    fn origins_lie_on_the_disc_with_uniform_area_density() {
        let nozzle = Nozzle { aperture_diameter_m: 0.06, ..Default::default() };
        let mut r = rng();
        let n = 50_000;
        let mut inside_half_radius = 0;
        for _ in 0..n {
            let o = sample_origin(&nozzle, &mut r);
            assert_eq!(o.z, 0.0);
            assert!(o.length() <= 0.03 + 1e-15);
            if o.length() <= 0.015 {
                inside_half_radius += 1;
            }
        }
        // A quarter of the area lies within half the radius; binomial sigma = sqrt(n p q).
        let sigma = (n as f64 * 0.25 * 0.75).sqrt();
        assert!(((inside_half_radius as f64) - 0.25 * n as f64).abs() < 5.0 * sigma);
    }

    #[test]
    fn speeds_stay_in_range_and_cover_it() {
        let nozzle = Nozzle { speed_m_s: SpeedRange { min: 20.0, max: 40.0 }, ..Default::default() };
        let mut r = rng();
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for _ in 0..10_000 {
            let (_, v, _) = sample_particle(&nozzle, DVec3::ZERO, DQuat::IDENTITY, &mut r);
            let s = v.length();
            assert!((20.0 - 1e-9..=40.0 + 1e-9).contains(&s));
            lo = lo.min(s);
            hi = hi.max(s);
        }
        assert!(lo < 20.1 && hi > 39.9);
    }

    #[test]
    fn emission_carries_fractions_and_spaces_particles_evenly() {
        let mut carry = 0.0;
        let mut total = 0;
        for _ in 0..1000 {
            let (n, first) = emission_count(&mut carry, 2_500.0, 0.0013);
            assert!(first < 0.0013 + 1e-12 && first >= 0.0);
            total += n;
        }
        // 2500/s for 1.3 s = 3250 particles, give or take the carried fraction.
        assert!((3249..=3250).contains(&total), "{total}");
    }

    /// Three passes of 2 m, 0.5 m apart, at 1 m/s: one way is 3 * 2 + 2 * 0.5 = 7 m.
    fn three_pass_raster() -> NozzleMotion {
        NozzleMotion::Raster {
            width_m: 2.0,
            height_m: 1.0,
            pass_spacing_m: 0.5,
            speed_m_s: 1.0,
            u_axis: (1.0, 0.0, 0.0),
            v_axis: (0.0, 1.0, 0.0),
        }
    }

    #[test]
    fn raster_motion_covers_its_rectangle_and_returns() {
        let m = three_pass_raster();
        // Three passes: one way is 3 * 2 + 2 * 0.5 = 7 m.
        let at = |t: f64| m.offset(t).0;
        assert!((at(0.0) - DVec3::new(-1.0, -0.5, 0.0)).length() < 1e-12);
        assert!((at(2.0) - DVec3::new(1.0, -0.5, 0.0)).length() < 1e-12);
        assert!((at(2.5) - DVec3::new(1.0, 0.0, 0.0)).length() < 1e-12);
        assert!((at(3.5) - DVec3::new(0.0, 0.0, 0.0)).length() < 1e-12);
        assert!((at(7.0) - DVec3::new(1.0, 0.5, 0.0)).length() < 1e-12);
        assert!((at(14.0) - at(0.0)).length() < 1e-12);
        for k in 0..1000 {
            let p = at(k as f64 * 0.0137);
            assert!(p.x.abs() <= 1.0 + 1e-12 && p.y.abs() <= 0.5 + 1e-12);
        }
    }

    #[test]
    fn a_raster_is_straight_between_two_times_on_one_piece_and_every_corner_changes_the_piece() {
        let m = three_pass_raster();
        let at = |t: f64| m.offset(t).0;
        let dt = 0.0137;
        let (mut straight, mut bent) = (0, 0);
        for k in 0..3000 {
            let (t0, t1) = (k as f64 * dt, (k + 1) as f64 * dt);
            let (a, b) = (at(t0), at(t1));
            // The largest distance of the path between the ends from the straight line between them.
            let off = (1..10)
                .map(|j| {
                    let f = j as f64 / 10.0;
                    (at(t0 + f * dt) - (a + (b - a) * f)).length()
                })
                .fold(0.0, f64::max);
            if m.piece(t0) == m.piece(t1) {
                straight += 1;
                assert!(off < 1e-12, "steps {t0}..{t1} on one piece but {off} m off the line");
            } else {
                bent += 1;
            }
            // A corner inside the step (the path bends by more than rounding) always changes the piece.
            assert!(off < 1e-12 || m.piece(t0) != m.piece(t1));
        }
        // Corners: 4 per one-way run of 7 m plus the turn at each end, about 6 per 7 s of 41 s.
        assert!(straight > 2900 && (25..=45).contains(&bent), "{straight} straight, {bent} bent");
        let sweep = NozzleMotion::Sweep {
            axis: (0.0, 1.0, 0.0),
            from_deg: 0.0,
            to_deg: 10.0,
            rate_deg_s: 5.0,
            advance_m_s: (0.0, 0.0, 0.0),
        };
        assert_eq!(sweep.piece(1.0), None);
    }

    #[test]
    fn sweep_swings_between_its_angles() {
        let m = NozzleMotion::Sweep {
            axis: (0.0, 0.0, 1.0),
            from_deg: -30.0,
            to_deg: 90.0,
            rate_deg_s: 60.0,
            advance_m_s: (0.0, 0.0, 0.1),
        };
        let dir = |t: f64| m.offset(t).1 * DVec3::X;
        assert!((dir(0.0) - DQuat::from_rotation_z(-30f64.to_radians()) * DVec3::X).length() < 1e-12);
        assert!((dir(2.0) - DVec3::Y).length() < 1e-12);
        assert!((dir(4.0) - dir(0.0)).length() < 1e-12);
        assert!((m.offset(3.0).0 - DVec3::new(0.0, 0.0, 0.3)).length() < 1e-12);
    }
}
