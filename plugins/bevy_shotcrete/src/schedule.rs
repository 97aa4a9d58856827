//! The simulation's own schedule, its system sets, its clock and who drives it.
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

use crate::settings::SimulationSettings;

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

/// The systems that fly particles step by step: the integrate stage's and the collide stage's. The flight
/// plan ([`crate::flight_plan`]), where it is added, gives this set a run condition and stands in for them
/// while it holds; without it they run every step.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct StepwiseFlightSystems;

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

/// The last system of a step: the clock moves on by one step (in [`ShotcreteSystems::Retire`], after the
/// retire stage's own system).
pub fn advance_clock(mut clock: ResMut<SimulationClock>, settings: Res<SimulationSettings>) {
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
            .add_systems(ShotcreteSchedule, advance_clock.in_set(ShotcreteSystems::Retire))
            .add_systems(PostUpdate, drive_simulation.after(TransformSystems::Propagate));
    }
}
