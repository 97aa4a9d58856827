//! The simulation's settings: serialisable data, apart from the runtime state (the clock in
//! [`crate::schedule`], the pool, the index). The enums they name that belong to no stage live here too;
//! the physics' own choices (integrator, drag, splat) come from [`crate::physics`].

use bevy::ecs::resource::Resource;
use bevy::math::DVec3;
use serde::{Deserialize, Serialize};

use crate::physics::ballistics::{Drag, Integrator};
use crate::physics::heightfield::Splat;

/// An axis-aligned box of the world in metres: particles leaving it are retired as escaped.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    pub min: (f64, f64, f64),
    pub max: (f64, f64, f64),
}

/// Settings of the simulation (serialisable data; runtime state lives in [`SimulationClock`] and the pool).
#[derive(Resource, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSettings {
    /// Time step in seconds.
    pub dt_s: f64,
    /// How long a headless run simulates (the CLI's runs, [`SimulationSettings::step_count`]); the
    /// [`SimulationDrive::FollowTime`] drive runs for as long as the app does.
    pub duration_s: f64,
    pub integrator: Integrator,
    pub drag: Drag,
    /// Particles leaving these bounds are retired as escaped. `None`: no bounds.
    pub bounds: Option<Bounds>,
    /// Particles older than this are retired as expired.
    pub max_lifetime_s: f64,
    /// The most particles airborne at once.
    pub pool_capacity: usize,
    /// Seed of every random stream of the run.
    pub seed: u64,
    /// How an adhered particle's volume is spread onto the heightfield.
    pub splat: Splat,
    /// How a step's flight is tested against the surfaces: the whole segment (the default) or, for
    /// comparison, only its end point (which tunnels through thin bars at long steps).
    pub collision_test: CollisionTest,
    /// Impacts one particle may have in one step; at the last one it adheres.
    pub max_impacts_per_step: u32,
    /// An impact slower than this along the surface normal adheres (the particle comes to rest).
    pub rest_speed_m_s: f64,
    /// Skip the collision test of steps a particle provably cannot end near any surface, bound or its
    /// lifetime in (a conservative time-to-contact bound; results are identical either way, only faster).
    pub skip_free_flight: bool,
    /// Simulated time between cohesion scans (rounded to whole steps).
    pub detachment_interval_s: f64,
    /// Speed at which detached material leaves the layer, along its normal.
    pub detach_speed_m_s: f64,
    /// Simulated time between rows of the timeline (targets' coverage and the waste, [`crate::targets::timeline`]);
    /// 0 records none.
    pub timeline_interval_s: f64,
    /// Spread the per-particle work over the compute task pool. Results are the same bits either way.
    pub parallel: bool,
    /// Work out each particle's flight ahead, in batches, where the scene allows ([`crate::flight_plan`]):
    /// the same physics as step by step, faster.
    pub forecast: bool,
}

impl Default for SimulationSettings {
    fn default() -> Self {
        Self {
            dt_s: 0.001,
            duration_s: 10.0,
            integrator: Integrator::Analytic,
            drag: Drag::None,
            bounds: None,
            max_lifetime_s: 10.0,
            pool_capacity: 1_000_000,
            seed: 0,
            splat: Splat::Bilinear,
            collision_test: CollisionTest::Segment,
            max_impacts_per_step: 16,
            rest_speed_m_s: 0.05,
            skip_free_flight: true,
            detachment_interval_s: 0.01,
            detach_speed_m_s: 0.05,
            timeline_interval_s: 1.0,
            parallel: true,
            forecast: true,
        }
    }
}

impl SimulationSettings {
    /// The bounds' corners, if there are bounds.
    pub fn bounds_box(&self) -> Option<(DVec3, DVec3)> {
        self.bounds.map(|b| (b.min.into(), b.max.into()))
    }

    /// What ends an impact in adhesion whatever the rebound draw.
    pub fn contact_limits(&self) -> ContactLimits {
        ContactLimits {
            max_impacts: self.max_impacts_per_step.max(1),
            rest_speed_m_s: self.rest_speed_m_s,
            test: self.collision_test,
        }
    }

    /// Whole steps in the duration.
    pub fn step_count(&self) -> u64 {
        (self.duration_s / self.dt_s).round().max(0.0) as u64
    }
}

/// How a step's flight is tested against the surfaces.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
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
