//! The simulation's own schedule, its system sets, its settings and its clock.
//!
//! The per-step chain runs in [`ShotcreteSchedule`], a schedule with a single-threaded executor (Bevy's
//! multi-threaded `FixedUpdate` costs tens of microseconds a run even when idle, which at a 1 ms step would
//! cap the simulation near 30x real time). Work inside the systems is spread over threads instead.
//!
//! One run of the schedule is one step of [`SimulationSettings::dt_s`]. Who runs it is set by
//! [`SimulationDrive`]:
//! - [`SimulationDrive::FollowTime`] (the default): a driver system in `PostUpdate`, after transforms have
//!   propagated, runs as many steps as the frame's virtual time covers, at most `max_steps_per_update`
//!   (the backlog beyond is dropped, so a slow frame slows the simulation instead of stalling the app);
//! - [`SimulationDrive::Manual`]: nothing runs by itself; call [`step`] (headless batches do this to run as
//!   fast as the machine allows).

use bevy::app::{App, Plugin, PostUpdate};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::{ScheduleLabel, SingleThreadedExecutor};
use bevy::time::Time;
use bevy::transform::TransformSystems;
use serde::{Deserialize, Serialize};

use crate::heightfield::Splat;
use crate::integrator::{Drag, Integrator};

/// The schedule that runs one simulation step.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct ShotcreteSchedule;

/// The simulation's system sets, chained in this order within [`ShotcreteSchedule`].
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ShotcreteSystems {
    /// Surfaces and pool are brought up to date with their settings.
    Prepare,
    /// Nozzles emit new particles.
    Emit,
    /// Every particle's flight over the step is integrated.
    Integrate,
    /// Flight segments are tested against surfaces; particles rebound or adhere.
    Collide,
    /// Adhered particles are added to the heightfields.
    Deposit,
    /// Layers that grew too thick fall off (cohesion failure).
    Detach,
    /// Adhered, escaped and expired particles leave the pool; the clock advances.
    Retire,
}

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
    pub collision_test: crate::collision::CollisionTest,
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
    /// Spread the per-particle work over the compute task pool. Results are the same bits either way.
    pub parallel: bool,
    /// Work out each particle's flight ahead, in batches, where the scene allows ([`crate::forecast`]):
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
            collision_test: crate::collision::CollisionTest::Segment,
            max_impacts_per_step: 16,
            rest_speed_m_s: 0.05,
            skip_free_flight: true,
            detachment_interval_s: 0.01,
            detach_speed_m_s: 0.05,
            parallel: true,
            forecast: true,
        }
    }
}

impl SimulationSettings {
    /// The bounds' corners, if there are bounds.
    pub fn bounds_box(&self) -> Option<(bevy::math::DVec3, bevy::math::DVec3)> {
        self.bounds.map(|b| (b.min.into(), b.max.into()))
    }

    /// What ends an impact in adhesion whatever the rebound draw.
    pub fn contact_limits(&self) -> crate::collision::ContactLimits {
        crate::collision::ContactLimits {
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

/// Simulation time.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct SimulationClock {
    /// Simulated time at the start of the next step, in seconds.
    pub time_s: f64,
    /// Steps completed.
    pub steps: u64,
    /// Virtual time not yet simulated (for [`SimulationDrive::FollowTime`]).
    pub backlog_s: f64,
}

/// Who runs the simulation steps.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub enum SimulationDrive {
    /// Follow the app's virtual time, at most this many steps per update.
    FollowTime { max_steps_per_update: u32 },
    /// Steps run only when [`step`] is called.
    Manual,
}

impl Default for SimulationDrive {
    fn default() -> Self {
        SimulationDrive::FollowTime { max_steps_per_update: 200 }
    }
}

/// Runs one simulation step now (nothing if the simulation's plugins were not added).
pub fn step(world: &mut World) {
    steps(world, 1);
}

/// Runs `n` simulation steps now (nothing if the simulation's plugins were not added).
pub fn steps(world: &mut World, n: u64) {
    if n == 0 {
        return;
    }
    // Without the plugins there is no schedule, and nothing to step.
    let _ = world.try_schedule_scope(ShotcreteSchedule, |world, schedule| {
        for _ in 0..n {
            schedule.run(world);
        }
    });
}

fn advance_clock(mut clock: ResMut<SimulationClock>, settings: Res<SimulationSettings>) {
    clock.time_s += settings.dt_s;
    clock.steps += 1;
}

/// Runs the steps the frame's virtual time covers.
pub fn drive_simulation(world: &mut World) {
    let SimulationDrive::FollowTime { max_steps_per_update } = *world.resource::<SimulationDrive>() else {
        return;
    };
    let Some(delta) = world.get_resource::<Time>().map(|t| t.delta_secs_f64()) else {
        return;
    };
    let dt = world.resource::<SimulationSettings>().dt_s;
    if dt.is_nan() || dt <= 0.0 {
        return;
    }
    let n = {
        let mut clock = world.resource_mut::<SimulationClock>();
        clock.backlog_s += delta;
        let mut n = (clock.backlog_s / dt + 1e-9).floor() as u64;
        if n > max_steps_per_update as u64 {
            n = max_steps_per_update as u64;
            clock.backlog_s = 0.0;
        } else {
            clock.backlog_s = (clock.backlog_s - n as f64 * dt).max(0.0);
        }
        n
    };
    steps(world, n);
}

/// Creates [`ShotcreteSchedule`] with its chained sets, the settings, the clock and the driver.
pub struct ShotcreteSchedulePlugin;

impl Plugin for ShotcreteSchedulePlugin {
    fn build(&self, app: &mut App) {
        let mut schedule = Schedule::new(ShotcreteSchedule);
        schedule.set_executor(SingleThreadedExecutor::new());
        app.add_schedule(schedule)
            .configure_sets(
                ShotcreteSchedule,
                (
                    ShotcreteSystems::Prepare,
                    ShotcreteSystems::Emit,
                    ShotcreteSystems::Integrate,
                    ShotcreteSystems::Collide,
                    ShotcreteSystems::Deposit,
                    ShotcreteSystems::Detach,
                    ShotcreteSystems::Retire,
                )
                    .chain(),
            )
            .init_resource::<SimulationSettings>()
            .init_resource::<SimulationClock>()
            .init_resource::<SimulationDrive>()
            .add_systems(
                ShotcreteSchedule,
                advance_clock.in_set(ShotcreteSystems::Retire).after(crate::ledger::retire_particles),
            )
            .add_systems(PostUpdate, drive_simulation.after(TransformSystems::Propagate));
    }
}
