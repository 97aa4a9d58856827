//! The flight plan: each particle's whole flight worked out when it leaves the nozzle, many particles at a
//! time on every core, where particles cannot act on one another's flight.
//!
//! Terms used here and in the code:
//! - *flight plan*: what happens to one particle from the nozzle on (its rebounds, its adhesion or its
//!   retirement, each in a given step); *to forecast* a particle is to work out its flight plan;
//! - [`FlightEvent`]: one such happening, due in one step;
//! - the *event queue* ([`event_queue`]): a bucket of flight events for each coming step;
//! - a *planned particle* ([`crate::particles::PlannedParticle`]; "held" in the pool's method names): a
//!   particle whose flight is planned, kept as a record outside the pool's arrays;
//! - the *helper* ([`helper`]): a task on another thread that forecasts batches while the steps go on.
//!
//! # When it holds
//! In most scenes particles do not act on one another's flight: the surfaces stand still, there are no
//! obstacles, and no material's rebound depends on the layer already there (no cushion) nor any bar's shape
//! (no encasement). A particle's flight is then settled when it leaves the nozzle. It holds when
//! [`SimulationSettings::forecast`] is set, the integrator is analytic without drag, free-flight skipping
//! is on, every obstacle's poses are planned ahead, no surface material has a cushion and no bar is
//! encased. Whenever the surfaces, the settings, gravity or the
//! pool are replaced or changed, the plans are dropped and every particle goes back to the pool's arrays;
//! the step-by-step stages go on from that state, or a new plan is made from it.
//!
//! # The same physics
//! A flight is worked out with the step-by-step stages' own parts and arithmetic: the free-flight bound of
//! [`SurfaceIndex::time_to_reach`], the segment test and rebound of
//! [`crate::surfaces::contact::resolve_step`], the same random draws and the same step times. Each step
//! applies its bucket of events: rebounds counted, the state of a particle that rebounded updated, adhered
//! particles handed to the deposit stage, particles retired. Deposition, cohesion failure and retirement run
//! as before, so after every step the heightfields, tallies, ledger and pool are what the integrate and
//! collide stages leave, up to the order in which one step's deposits are summed (tested). The one
//! difference: a particle that can never reach a surface again can be retired some steps earlier or later.
//!
//! Why: a particle is worked on once, in one piece of code with its state in registers, instead of being
//! visited step after step, and the particles of many steps make parallel jobs large enough to pay for
//! handing them to another thread. Jobs have a fixed size and their results go into the event queue in
//! queue order, so the results are the same bits on any number of threads.
//!
//! # Batches
//! A new particle waits in a queue until the last step before which it cannot reach any surface's box or
//! leave the bounds (per axis, at the fastest velocity component toward it plus gravity:
//! [`SurfaceIndex::clearance_time`]). Once a third of that wait has passed for the first of them, the queue
//! is handed to the helper as a batch, and scheduled in the step its first particle may meet something
//! (several batches may be in flight, scheduled in the order they started). In the step a batch is due, the
//! stepping thread forecasts the chunks the helper has not reached. Particles shed by cohesion failure, and
//! flights that run past the event queue's end ([`MAX_HORIZON_STEPS`]), are forecast at the next step.
//! New particles that the planned obstacles' boxes leave no such lead (they leave a nozzle on a link) have
//! their first steps forecast at once, each with its own bound, and wait in the queue for the rest
//! ([`FlightPlan::start_near_obstacles`]).
//!
//! # Planned particles
//! The particles with a plan leave the pool's arrays for [`crate::particles::PlannedParticle`] records: the
//! step's emission goes straight into records ([`crate::particles::ParticlePool::push_emitted`]), and at
//! each step's start of flight what the arrays gained since the last step (particles shed by failing
//! layers) is moved into records. A record holds what the arrays would (the state at its anchor, updated
//! when the particle rebounds); when the plans are dropped the records go back into the arrays
//! (`ParticlePool::release_held`). In between, an event touches its particle's record alone, and a particle
//! that leaves the air frees its record instead of being swap-removed from every array.

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};

use crate::particles::MassLedger;
use crate::particles::{Fate, ParticleHistory, ParticlePool};
use crate::physics::ballistics::{Drag, Flight, Gravity, Integrator, ballistic};
use crate::physics::geometry::Aabb;
use crate::physics::rng::ParticleRng;
use crate::schedule::SimulationClock;
use crate::settings::ContactLimits;
use crate::settings::SimulationSettings;
use crate::surfaces::broad_phase::{FlightAssumption, lesser};
use crate::surfaces::contact::{Contact, Deposit, PendingDeposits, StepOutcome, resolve_step};
use crate::surfaces::obstacle::{ObstacleCaster, ObstacleHit, ObstacleSet};
use crate::surfaces::planned_obstacles::{NearbyPieces, PlannedStep};
use crate::surfaces::surface::SurfaceIndex;

mod event_queue;
mod helper;

/// The farthest ahead a forecast reaches, in steps (and at most the lifetime): a flight that goes on past
/// it is forecast again from there.
pub const MAX_HORIZON_STEPS: usize = 16_384;

/// Particles forecast per parallel job.
const FORECAST_CHUNK: usize = 256;

/// How many steps past the surfaces' free-flight bound a look for planned obstacles reaches.
const LOOK_PAST_STEPS: f64 = 16.0;

/// Particles in each chunk of a queue due at once that is shared with the helper, when the flights pass
/// planned obstacles (they cost microseconds each, and near a carried nozzle every step's new particles
/// have their first steps forecast at once).
const PLANNED_FORECAST_CHUNK: usize = 32;

/// Something the forecast says happens to a particle in a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FlightEvent {
    /// It rebounds off this surface (one event per rebound; several in a step are possible), on one of
    /// its targets' regions or not.
    Rebound { surface: u32, on_target: bool },
    /// After rebounding it ends the step in this state (anchored at the end of the step).
    Moved { position: DVec3, velocity: DVec3, rng: u64 },
    /// It adheres to the surface here.
    Adhered { surface: u32, uv: DVec2, front: bool },
    /// It strikes an obstacle at this speed, and rebounds or adheres (one event per impact; adhering ends
    /// its flight).
    Obstacle { obstacle: u32, speed_m_s: f64, adhered: bool },
    /// It leaves the air otherwise (out of bounds, expired, unreachable); `non_finite` when its state
    /// stopped being finite.
    Retired { fate: Fate, non_finite: bool },
    /// Its forecast ends here, at the calendar's end or the forecast's last step
    /// ([`PlanContext::with_stop`]): forecast it again from the next step on, with this free-flight bound
    /// (and no planned obstacle near its parabola before `obstacles_clear_s`).
    Continue { safe_until_s: f64, obstacles_clear_s: f64 },
}

/// A happening as a forecast part and the calendar keep it (24 bytes, 32 with its step and particle): a
/// rebounding particle's new state is kept aside, in [`Batch::moved`] (and in the calendar, in its step's
/// bucket).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Entry {
    Rebound {
        surface: u32,
        on_target: bool,
    },
    /// The state at [`Batch::moved`]`[state]`.
    Moved {
        state: u32,
    },
    Adhered {
        surface: u32,
        uv: DVec2,
        front: bool,
    },
    Obstacle {
        obstacle: u32,
        speed_m_s: f64,
        adhered: bool,
    },
    Retired {
        fate: Fate,
        non_finite: bool,
    },
    Continue {
        safe_until_s: f64,
        obstacles_clear_s: f64,
    },
}

/// A happening, to whom, and in which step (counted from the batch's first).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Planned {
    step: u32,
    id: u32,
    entry: Entry,
}

/// What the forecast of some particles produced (a part of a batch): their happenings, particle by
/// particle, and the states particles rebound into.
#[derive(Debug, Default, PartialEq)]
struct Batch {
    /// The step `Planned::step` counts from.
    first_step: u64,
    planned: Vec<Planned>,
    moved: Vec<event_queue::Moved>,
}

impl Batch {
    fn new(first_step: u64, capacity: usize) -> Self {
        Self { first_step, planned: Vec::with_capacity(capacity), moved: Vec::new() }
    }

    fn record(&mut self, step: usize, id: u32, happening: FlightEvent) {
        let entry = match happening {
            FlightEvent::Rebound { surface, on_target } => Entry::Rebound { surface, on_target },
            FlightEvent::Moved { position, velocity, rng } => {
                self.moved.push((position, velocity, rng));
                Entry::Moved { state: (self.moved.len() - 1) as u32 }
            }
            FlightEvent::Adhered { surface, uv, front } => Entry::Adhered { surface, uv, front },
            FlightEvent::Obstacle { obstacle, speed_m_s, adhered } => Entry::Obstacle { obstacle, speed_m_s, adhered },
            FlightEvent::Retired { fate, non_finite } => Entry::Retired { fate, non_finite },
            FlightEvent::Continue { safe_until_s, obstacles_clear_s } => {
                Entry::Continue { safe_until_s, obstacles_clear_s }
            }
        };
        self.planned.push(Planned { step: step as u32, id, entry });
    }
}

/// A particle waiting to be forecast, with its state from the pool (which does not change while it
/// waits: nothing happens to it before its forecast).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Queued {
    id: u32,
    flyer: Flyer,
    /// The step it was emitted in: its first, partial step (`flyer.first_step_time_s`) is flown only if
    /// the forecast starts in that step.
    emitted_in: Option<u64>,
}

/// The start times of a window of steps, built by the clock's own sums (each the one before plus `dt`),
/// so that they are the clock's times to the bit. They are kept in blocks of twice the window, shared with
/// the batches that fly over them ([`StepTimes::shared`]) instead of copied for each.
#[derive(Clone, Debug, Default)]
struct StepTimes {
    block: std::sync::Arc<[f64]>,
    start: usize,
    steps: usize,
}

impl StepTimes {
    fn new(t0: f64, dt: f64, steps: usize) -> Self {
        Self { block: Self::sums(t0, dt, 2 * steps + 2), start: 0, steps }
    }

    /// `count` times from `t0` on, each the one before plus `dt`.
    fn sums(t0: f64, dt: f64, count: usize) -> std::sync::Arc<[f64]> {
        let mut values = Vec::with_capacity(count);
        values.push(t0);
        for k in 1..count {
            values.push(values[k - 1] + dt);
        }
        values.into()
    }

    /// `[t_start(now), t_start(now + 1), ...]`: one more than the steps in the window (none before the
    /// times are made).
    fn window(&self) -> &[f64] {
        self.block.get(self.start..self.start + self.steps + 1).unwrap_or(&[])
    }

    /// The window from its step `from` on, shared.
    fn shared(&self, from: usize) -> StepWindow {
        debug_assert!(from <= self.steps, "step {from} of a window of {}", self.steps);
        let (start, end) = (self.start + from, self.start + self.steps + 1);
        StepWindow { block: self.block.clone(), start: start.min(end), end }
    }

    /// The window a step on (`dt` the step the times were made with).
    fn advance(&mut self, dt: f64) {
        if self.block.is_empty() {
            return;
        }
        self.start += 1;
        if self.start + self.steps + 1 > self.block.len() {
            self.block = Self::sums(self.block[self.start], dt, 2 * self.steps + 2);
            self.start = 0;
        }
    }
}

/// Step times shared by the batches that fly over them: a part of a block of [`StepTimes`].
#[derive(Clone, Debug)]
pub(super) struct StepWindow {
    block: std::sync::Arc<[f64]>,
    start: usize,
    end: usize,
}

impl std::ops::Deref for StepWindow {
    type Target = [f64];

    fn deref(&self) -> &[f64] {
        &self.block[self.start..self.end]
    }
}

#[cfg(test)]
impl From<Vec<f64>> for StepWindow {
    fn from(times: Vec<f64>) -> Self {
        let end = times.len();
        Self { block: times.into(), start: 0, end }
    }
}

/// The forecast's state: the happenings of the coming steps, step by step, the batches being forecast, and
/// the particles not yet forecast.
#[derive(Resource, Debug, Default)]
pub struct FlightPlan {
    /// Whether plans hold this step (the scene qualified, see the module docs).
    pub active: bool,
    /// Particles forecast, and in how many batches (a particle forecast again counts again).
    pub forecasts: u64,
    pub batches: u64,
    /// The coming steps' happenings, each step's in the order they were forecast (which is the order they
    /// are applied in).
    calendar: event_queue::EventQueue,
    /// Start times of the steps from the current one on, one more than the forecast reaches.
    times: StepTimes,
    /// The step the clock is at (that `times` starts with).
    base_step: u64,
    /// Particles waiting (new ones, and new ones near planned obstacles past their first steps), the
    /// earliest step by which one must be forecast, and the step the queue began.
    queue: Vec<Queued>,
    queue_due: u64,
    queue_since: u64,
    /// A queue's memory handed back by a joined batch that no other thread holds any more, for the next
    /// queue: writing into memory the other core had last read, freshly allocated, stalled the queueing
    /// (measured); a fresh queue grew by copying (now it is given room at once, `plan_flights`).
    spare_queue: Vec<Queued>,
    /// Particles to forecast at the next step, on their own.
    urgent: Vec<Queued>,
    /// Scratch: the held identities of the particles taken out of the pool's arrays this step, and of
    /// those emitted straight into held records (with their remaining step times).
    held_ids: Vec<u32>,
    emitted: Vec<(u32, f64)>,
    /// The batches being forecast (at most [`MAX_PENDING`]), oldest first, and the helper task that
    /// forecasts them on another thread while the steps go on (`sharing`).
    pending: std::collections::VecDeque<std::sync::Arc<helper::SharedBatch>>,
    helper: helper::Helper,
    /// What the forecasts read (made when forecasting starts).
    scene: Option<PlanScene>,
    /// The surfaces the plans were made against ([`SurfaceIndex::surfaces_revision`]).
    revision: u64,
    /// Particles in each chunk of a batch the two threads share, instead of 64 (for tests and
    /// benchmarks; at least 1). Results do not depend on it.
    pub chunk_override: Option<usize>,
}

/// Batches being forecast at once: new ones are started while older ones wait to be due, so that the
/// helper goes on to the next instead of waiting for it.
const MAX_PENDING: usize = 4;

/// With parallel work, a queue is forecast once this share of the time its first particle can wait has
/// passed: the batch then has the rest of that wait to be forecast in, and about two are handed over at
/// any time (without, half the wait).
const LAUNCH_SHARE: (u64, u64) = (1, 3);

impl FlightPlan {
    /// Steps ahead a forecast made now reaches.
    pub fn horizon(&self) -> usize {
        self.times.window().len().saturating_sub(1)
    }

    /// Drops every plan; the pool's state stands (the held particles back in its arrays), with no
    /// free-flight bound.
    fn drop_plans(&mut self, pool: &mut ParticlePool) {
        self.active = false;
        self.calendar.clear();
        self.queue.clear();
        self.urgent.clear();
        self.queue_due = u64::MAX;
        self.pending.clear();
        self.helper.clear();
        self.scene = None;
        pool.release_held();
        pool.safe_until_s.fill(f64::NEG_INFINITY);
    }

    /// Starts forecasting at the clock's step: every particle in the pool is held and forecast at once.
    fn start(
        &mut self,
        clock: &SimulationClock,
        settings: &SimulationSettings,
        scene: PlanScene,
        pool: &mut ParticlePool,
    ) {
        let lifetime_steps = (settings.max_lifetime_s / settings.dt_s).ceil();
        let horizon = if lifetime_steps.is_finite() && lifetime_steps >= 0.0 {
            (lifetime_steps as usize).saturating_add(2).clamp(64, MAX_HORIZON_STEPS)
        } else {
            MAX_HORIZON_STEPS
        };
        self.times = StepTimes::new(clock.time_s, settings.dt_s, horizon);
        self.base_step = clock.steps;
        self.revision = scene.index.surfaces_revision;
        self.scene = Some(scene);
        if self.calendar.reach() < horizon as u64 {
            self.calendar = event_queue::EventQueue::new(horizon);
        }
        self.calendar.clear();
        self.pending.clear();
        self.helper.clear();
        self.queue.clear();
        self.queue_due = u64::MAX;
        self.queue_since = clock.steps;
        let mut ids = Vec::with_capacity(pool.len());
        pool.hold_all(&mut ids);
        self.urgent = ids.iter().map(|&id| queued(pool, id, None)).collect();
        pool.set_hold_emission(true);
        self.active = true;
    }

    /// Forecasts `queue` from step `now` at once, spread over the task pool, and schedules it.
    fn forecast_now(&mut self, queue: &mut Vec<Queued>, now: u64, parallel: bool) {
        let scene = self.scene.clone().expect("a scene while flight_plan_holds");
        let times = self.times.window();
        let jobs: Vec<_> = queue.chunks(FORECAST_CHUNK).map(|chunk| || scene.forecast(times, now, chunk)).collect();
        let parts = crate::parallel::run_in_order(jobs, parallel, crate::parallel::MIN_HEAVY_PARALLEL_JOBS);
        self.count(queue.len());
        queue.clear();
        self.schedule(parts);
    }

    fn count(&mut self, particles: usize) {
        self.forecasts += particles as u64;
        self.batches += 1;
    }

    /// Adds a batch's parts (in queue order) to the calendar; their buffers are kept for the parts to
    /// come.
    fn schedule(&mut self, mut parts: Vec<Batch>) {
        for part in &mut parts {
            self.calendar.add(self.base_step, part);
        }
        if let Some(scene) = &self.scene {
            scene.recycle(parts);
        }
    }

    /// Finishes the oldest pending batch, if any (forecasting here what the helper has not taken, then
    /// waiting for the helper's chunk, forecasting chunks of the later batches meanwhile), and adds it to
    /// the calendar.
    fn join_pending(&mut self) {
        if let Some(batch) = self.pending.pop_front() {
            let helper = &self.helper;
            let later = self.pending.iter().map(|b| &**b);
            self.schedule(batch.finish(later, || helper.gone()));
            if let Some(mut queue) = batch.into_queue() {
                queue.clear();
                if queue.capacity() > self.spare_queue.capacity() {
                    self.spare_queue = queue;
                }
            }
        }
    }
}

/// A queue entry for held particle `id`.
#[inline(always)]
fn queued(pool: &ParticlePool, id: u32, emitted: Option<(u64, f64)>) -> Queued {
    let held = pool.held(id);
    Queued {
        id,
        flyer: Flyer {
            position: held.position,
            velocity: held.velocity,
            anchor_s: held.anchor_time_s,
            rng: held.rng,
            birth_s: held.birth_s,
            safe_until_s: held.safe_until_s,
            first_step_time_s: emitted.map(|(_, tau)| tau),
            fresh: emitted.is_some(),
            obstacles_clear_s: f64::NEG_INFINITY,
        },
        emitted_in: emitted.map(|(step, _)| step),
    }
}

/// Run condition: the step-by-step integration and collision systems run (no forecast holds).
pub fn step_by_step(forecast: Option<Res<FlightPlan>>) -> bool {
    forecast.is_none_or(|f| !f.active)
}

/// Run condition: the forecast holds this step.
pub fn flight_plan_holds(forecast: Option<Res<FlightPlan>>) -> bool {
    forecast.is_some_and(|f| f.active)
}

/// Whether a scene can be forecast (see the module docs).
pub fn scene_qualifies(settings: &SimulationSettings, index: &SurfaceIndex, obstacles: &ObstacleSet) -> bool {
    settings.forecast
        && settings.skip_free_flight
        && settings.integrator == Integrator::Analytic
        && settings.drag == Drag::None
        && settings.dt_s.is_finite()
        && settings.dt_s > 0.0
        && obstacles_planned(index, obstacles)
        && index.surfaces.iter().all(|s| s.material.cushion.is_none() && s.coat.is_none())
}

/// No obstacles, or every one with its poses planned ahead.
fn obstacles_planned(index: &SurfaceIndex, obstacles: &ObstacleSet) -> bool {
    match &obstacles.planned {
        Some(planned) => planned.obstacles == obstacles.obstacles.len(),
        None => obstacles.obstacles.is_empty() && index.obstacle_reach.is_empty() && index.obstacle_lifetime.is_none(),
    }
}

/// Decides, each step before emission, whether the forecast holds: starts it, or drops its plans when
/// what they were made against changed.
#[allow(clippy::too_many_arguments)]
pub fn decide_flight_plan(
    settings: Res<SimulationSettings>,
    gravity: Res<Gravity>,
    clock: Res<SimulationClock>,
    index: Res<SurfaceIndex>,
    obstacles: Res<ObstacleSet>,
    mut forecast: ResMut<FlightPlan>,
    mut pool: ResMut<ParticlePool>,
) {
    let qualifies = scene_qualifies(&settings, &index, &obstacles);
    let forecast = &mut *forecast;
    if forecast.active {
        let stale = settings.is_changed()
            || gravity.is_changed()
            || pool.is_added()
            || index.surfaces_revision != forecast.revision
            || !same_plan(
                forecast.scene.as_ref().and_then(|s| s.obstacles.planned.as_ref()),
                obstacles.planned.as_ref(),
            )
            || forecast.base_step != clock.steps;
        if stale || !qualifies {
            forecast.drop_plans(&mut pool);
        }
    }
    if qualifies && !forecast.active {
        let scene = PlanScene::new(&settings, gravity.0, &index, &obstacles);
        forecast.start(&clock, &settings, scene, &mut pool);
    }
}

/// Whether two obstacle plans are the same one.
fn same_plan<T>(a: Option<&std::sync::Arc<T>>, b: Option<&std::sync::Arc<T>>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => std::sync::Arc::ptr_eq(a, b),
        _ => false,
    }
}

/// What a forecast reads: the scene, the settings and the step times ahead ([`PlanContext::new`]).
#[derive(Clone, Copy)]
pub struct PlanContext<'a> {
    pub flight: Flight,
    pub index: &'a SurfaceIndex,
    pub limits: ContactLimits,
    pub bounds: Option<(DVec3, DVec3)>,
    pub max_age_s: f64,
    pub dt_s: f64,
    /// Start times of the steps from the one the forecast starts in: `times[k]` starts step `k` of the
    /// forecast; the forecast covers `times.len() - 1` steps.
    pub times: &'a [f64],
    /// The steps flown (at most `times.len() - 1`): the forecast ends with [`FlightEvent::Continue`] in the
    /// last of them.
    pub stop: usize,
    /// The free-flight bound's gravity terms, worked out once for every flight.
    motion: crate::surfaces::broad_phase::FreeFlight,
    /// The obstacles: none, or every one with its poses planned ([`ObstacleSet::planned`]).
    pub obstacles: &'a ObstacleSet,
}

impl<'a> PlanContext<'a> {
    /// The context of flights forecast with the analytic integrator without drag (the only flight the
    /// forecast runs for) over the step times `times`, without obstacles ([`PlanContext::with_obstacles`]).
    /// `index` must not hold obstacle reach boxes: planned obstacles bound a flight by their own.
    pub fn new(
        flight: Flight,
        index: &'a SurfaceIndex,
        limits: ContactLimits,
        bounds: Option<(DVec3, DVec3)>,
        max_age_s: f64,
        dt_s: f64,
        times: &'a [f64],
    ) -> Self {
        static NO_OBSTACLES: ObstacleSet =
            ObstacleSet { obstacles: Vec::new(), reach: Vec::new(), lifetime_reach: None, planned: None };
        let foresight = FlightAssumption::Parabola { dt_s };
        let motion = crate::surfaces::broad_phase::FreeFlight::new(DVec3::ZERO, DVec3::ZERO, flight.gravity, foresight);
        let stop = times.len().saturating_sub(1);
        Self { flight, index, limits, bounds, max_age_s, dt_s, times, stop, motion, obstacles: &NO_OBSTACLES }
    }

    /// The same context, flying only the first `stop` steps of its times (their bounds still look over all).
    pub fn with_stop(self, stop: usize) -> Self {
        Self { stop: stop.clamp(1, self.times.len().saturating_sub(1).max(1)), ..self }
    }

    /// The same context with obstacles, all of them planned.
    pub fn with_obstacles(self, obstacles: &'a ObstacleSet) -> Self {
        Self { obstacles, ..self }
    }
}

/// The obstacles of one step of a forecast.
enum StepObstacles<'a> {
    None,
    Planned(PlannedStep<'a>),
}

impl ObstacleCaster for StepObstacles<'_> {
    #[inline(always)]
    fn first_hit(&self, p0: DVec3, p1: DVec3) -> Option<ObstacleHit> {
        match self {
            StepObstacles::None => None,
            StepObstacles::Planned(step) => step.first_hit(p0, p1),
        }
    }

    #[inline(always)]
    fn may_hit(&self, index: &SurfaceIndex, p0: DVec3, p1: DVec3) -> bool {
        match self {
            StepObstacles::None => false,
            StepObstacles::Planned(step) => step.may_hit(index, p0, p1),
        }
    }
}

/// A particle's state where its forecast starts (as the pool holds it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Flyer {
    pub position: DVec3,
    pub velocity: DVec3,
    pub anchor_s: f64,
    pub rng: u64,
    pub birth_s: f64,
    pub safe_until_s: f64,
    /// Emitted in the forecast's first step with this much of it left: the first step flies only that.
    pub first_step_time_s: Option<f64>,
    /// Not yet bounded since emission: the bound is taken from its emission state first.
    pub fresh: bool,
    /// A look along its parabola found no planned obstacle near before this time (`-inf`: none made).
    pub obstacles_clear_s: f64,
}

/// The first step from `from + 1` on (offsets into `times`) in which a particle safe until `safe` is
/// tested: the first whose end is not before `safe` (as `!(safe > t_end)`, so a NaN wakes at once).
/// `times.len() - 1` (the window's end) if none.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn wake_step(times: &[f64], from: usize, safe: f64, dt: f64) -> usize {
    let horizon = times.len() - 1;
    let estimate = (safe - times[from + 1]) / dt;
    let mut k = if estimate.is_finite() && estimate < horizon as f64 {
        // (A negative estimate casts to 0.)
        (from + 1 + estimate as usize).min(horizon)
    } else {
        horizon
    };
    // Down while the step before is awake; up while this one sleeps.
    while k > from + 1 && !(safe > times[k]) {
        k -= 1;
    }
    while k < horizon && safe > times[k + 1] {
        k += 1;
    }
    k
}

/// Works out one particle's flight, step by step as the step-by-step systems fly it, from step 0 of
/// `ctx.times` until it adheres or retires or `ctx.stop` steps are flown; `record(step, happening)` is
/// told what happens, in order. `nearby` keeps what the looks for planned obstacles found near, for the
/// flights forecast after this one (with the same context).
pub fn plan_flight(
    ctx: &PlanContext,
    flyer: Flyer,
    nearby: &mut NearbyPieces,
    mut record: impl FnMut(usize, FlightEvent),
) {
    let PlanContext { flight, index, limits, bounds, max_age_s, dt_s: dt, times, stop, motion, obstacles } = *ctx;
    let planned = obstacles.planned.as_deref();
    let g = flight.gravity;
    let (lo, hi) = bounds.unwrap_or((DVec3::NEG_INFINITY, DVec3::INFINITY));
    let Flyer { mut position, mut velocity, mut anchor_s, rng, birth_s, mut safe_until_s, .. } = flyer;
    let mut rng = ParticleRng(rng);
    let mut first_step_time = flyer.first_step_time_s;
    if flyer.fresh {
        // As integration bounds a new particle: from where it leaves the nozzle.
        let reach = index.time_to_reach_from(motion.from(position, velocity), dt, bounds);
        safe_until_s = birth_s + lesser(reach, max_age_s);
    }
    // The surfaces' bound alone (a queued particle's may also hold an obstacle's, which only makes it
    // sooner): steps before it are tested for obstacles alone.
    let mut surfaces_safe_s = safe_until_s;
    let horizon = times.len() - 1;
    // Obstacles bound the flight apart from the surfaces: from the start, and after every step tested
    // (up to where an earlier look along the same parabola found nothing near: `clear_to`).
    // Each look reaches some steps past the surfaces' bound, so that the tests near a surface find the
    // way there looked at already.
    let mut clear_to = flyer.obstacles_clear_s;
    let obstacle_bound = |p: DVec3,
                          v: DVec3,
                          anchor: f64,
                          (from, safe): (f64, f64),
                          clear_to: &mut f64,
                          nearby: &mut NearbyPieces|
     -> f64 {
        let Some(planned) = planned else { return safe };
        if safe.min(times[horizon]) <= *clear_to {
            return safe;
        }
        let limit = (safe + LOOK_PAST_STEPS * dt).min(times[horizon]);
        let t = planned.clear_until(p, v, g, anchor, from, limit, dt, nearby);
        if t >= limit {
            *clear_to = limit;
        }
        safe.min(t)
    };
    if planned.is_some() {
        // A new particle leaves a nozzle that a robot most likely holds, within reach of its links: its
        // first step is tested without looking.
        safe_until_s = if flyer.fresh {
            f64::NEG_INFINITY
        } else {
            obstacle_bound(position, velocity, anchor_s, (times[0], surfaces_safe_s), &mut clear_to, nearby)
        };
    }
    let mut k = 0;
    while k < stop {
        let (t_start, t_end) = (times[k], times[k + 1]);
        if safe_until_s > t_end {
            first_step_time = None;
            k = wake_step(times, k, safe_until_s, dt);
            continue;
        }
        let since = t_start - anchor_s;
        let (p0, v0) = if since > 0.0 { ballistic(g, position, velocity, since) } else { (position, velocity) };
        let (tau, (p1, v1)) = match first_step_time.take() {
            Some(tau) => (tau, flight.advance(position, velocity, tau)),
            None => (dt, ballistic(g, position, velocity, t_end - anchor_s)),
        };
        let mut rebounded = false;
        // No quick `cannot_hit` first: the bound wakes a particle where it may meet something, and mostly
        // does, so the quick test mostly repeats the full one's first part (where nothing is hit,
        // `resolve_step` leaves the step's end, `p1, v1`, as the quick test's answer would).
        let step = {
            let on_rebound = |contact: Contact, speed_m_s: f64| {
                match contact {
                    Contact::Surface { surface, uv, .. } => {
                        record(k, FlightEvent::Rebound { surface, on_target: index.on_target(surface, uv) })
                    }
                    Contact::Obstacle { obstacle } => {
                        record(k, FlightEvent::Obstacle { obstacle, speed_m_s, adhered: false })
                    }
                }
                rebounded = true;
            };
            let no_layer = |_: u32, _: DVec2| 0.0;
            let caster = match planned {
                Some(p) => StepObstacles::Planned(p.at_near(t_start + 0.5 * dt, nearby)),
                None => StepObstacles::None,
            };
            // Tested for an obstacle only, when no surface can be met in the step along this parabola: in
            // full (the surfaces too, after a rebound off the obstacle) only where one is struck. With
            // nothing struck, the full test leaves the step's end as it is.
            let surfaces_clear = surfaces_safe_s > t_end;
            if surfaces_clear && caster.first_hit(p0, p1).is_none() {
                StepOutcome { position: p1, velocity: v1, adhered: None }
            } else {
                resolve_step(
                    &flight,
                    index,
                    (&caster, obstacles),
                    p0,
                    v0,
                    p1,
                    v1,
                    tau,
                    &mut rng,
                    limits,
                    no_layer,
                    on_rebound,
                )
            }
        };
        if step.adhered.is_some() || rebounded {
            (position, velocity, anchor_s) = (step.position, step.velocity, t_end);
            clear_to = f64::NEG_INFINITY;
        }
        let age = t_end - birth_s;
        if step.adhered.is_none() {
            // The surfaces' bound holds along the same parabola until it is reached.
            #[allow(clippy::neg_cmp_op_on_partial_ord)]
            if rebounded || !(surfaces_safe_s > t_end) {
                let reach = index.time_to_reach_from(motion.from(step.position, step.velocity), dt, bounds);
                surfaces_safe_s = t_end + lesser(reach, max_age_s - age);
            }
            safe_until_s =
                obstacle_bound(position, velocity, anchor_s, (t_end, surfaces_safe_s), &mut clear_to, nearby);
        }
        let retired = |fate, non_finite| FlightEvent::Retired { fate, non_finite };
        let end = match step.adhered {
            Some(Contact::Surface { surface, uv, front }) => Some(FlightEvent::Adhered { surface, uv, front }),
            Some(Contact::Obstacle { obstacle }) => {
                Some(FlightEvent::Obstacle { obstacle, speed_m_s: step.velocity.length(), adhered: true })
            }
            None if !(step.position.is_finite() && step.velocity.is_finite()) => Some(retired(Fate::OutOfBounds, true)),
            None if !(step.position.cmpge(lo).all() && step.position.cmple(hi).all()) => {
                Some(retired(Fate::OutOfBounds, false))
            }
            None if age > max_age_s => Some(retired(Fate::Expired, false)),
            None if index.unreachable(step.position, step.velocity, g) => Some(retired(Fate::Unreachable, false)),
            None => None,
        };
        if let Some(end) = end {
            record(k, end);
            return;
        }
        if rebounded {
            record(k, FlightEvent::Moved { position, velocity, rng: rng.0 });
        }
        k += 1;
    }
    record(stop - 1, FlightEvent::Continue { safe_until_s, obstacles_clear_s: clear_to });
}

/// Forecasts each of `queue` into `out` (see [`PlanScene::forecast`]). Out of line, with the index
/// as an argument of its own: the compiler may then take it that nothing the loop writes changes the
/// index, and keeps what it reads of it across the steps instead of loading it again in every step.
#[inline(never)]
fn fly_all(index: &SurfaceIndex, ctx: &PlanContext, from: u64, queue: &[Queued], out: &mut Batch) {
    let ctx = PlanContext { index, ..*ctx };
    let mut nearby = NearbyPieces::default();
    for q in queue {
        let mut flyer = q.flyer;
        if q.emitted_in != Some(from) {
            flyer.first_step_time_s = None;
        }
        let id = q.id;
        plan_flight(&ctx, flyer, &mut nearby, |k, happening| out.record(k, id, happening));
    }
}

/// What a batch's forecast reads, owned, so that it can run on another thread while the steps go on.
#[derive(Clone, Debug)]
struct PlanScene {
    flight: Flight,
    index: std::sync::Arc<SurfaceIndex>,
    limits: ContactLimits,
    bounds: Option<(DVec3, DVec3)>,
    max_age_s: f64,
    dt_s: f64,
    /// The obstacles, each with its poses planned (their materials read, their tallies not).
    obstacles: std::sync::Arc<ObstacleSet>,
    /// Buffers of parts whose happenings are in the calendar, for the parts to come (shared by
    /// the clones of a scene: the threads forecasting its batches).
    spare_parts: std::sync::Arc<SpareParts>,
}

/// Parts' buffers kept for reuse. Each chunk's part was allocated on one thread and freed, once applied,
/// often on the other, and its moved states' vectors grew from nothing in every chunk: 3.7 % of the
/// samples of a `paper.ron` run were in the allocator, 1.4 % with the buffers kept.
#[derive(Debug, Default)]
struct SpareParts(std::sync::Mutex<Vec<Batch>>);

/// The most part buffers kept (beyond the chunks of a few batches in flight, a part is freed).
const MAX_SPARE_PARTS: usize = 256;

impl SpareParts {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Batch>> {
        helper::lock(&self.0)
    }
}

impl PlanScene {
    fn new(settings: &SimulationSettings, gravity: DVec3, index: &SurfaceIndex, obstacles: &ObstacleSet) -> Self {
        // The surfaces bound a flight through the index, the planned obstacles by their own poses: not
        // through the reach boxes of the step-by-step stages, which hold for a while only.
        let mut index = index.clone();
        index.obstacle_reach.clear();
        index.obstacle_all = None;
        let obstacles = ObstacleSet {
            obstacles: obstacles.obstacles.clone(),
            reach: Vec::new(),
            lifetime_reach: obstacles.lifetime_reach,
            planned: obstacles.planned.clone(),
        };
        Self {
            flight: Flight { integrator: settings.integrator, gravity, drag: settings.drag },
            index: std::sync::Arc::new(index),
            obstacles: std::sync::Arc::new(obstacles),
            limits: settings.contact_limits(),
            bounds: settings.bounds_box(),
            max_age_s: settings.max_lifetime_s,
            dt_s: settings.dt_s,
            spare_parts: Default::default(),
        }
    }

    /// Forecasts `queue` over the steps `times` starts, the first being step `from`: the happenings, by
    /// step, in queue order.
    fn forecast(&self, times: &[f64], from: u64, queue: &[Queued]) -> Batch {
        self.forecast_first(times, times.len().saturating_sub(1), from, queue)
    }

    /// [`PlanScene::forecast`] of only the first `stop` steps of `times` (see [`PlanContext::with_stop`]).
    fn forecast_first(&self, times: &[f64], stop: usize, from: u64, queue: &[Queued]) -> Batch {
        let ctx =
            PlanContext::new(self.flight, &self.index, self.limits, self.bounds, self.max_age_s, self.dt_s, times)
                .with_obstacles(&self.obstacles)
                .with_stop(stop);
        let mut out = self.part(from, queue.len() * 2);
        fly_all(&self.index, &ctx, from, queue, &mut out);
        out
    }

    /// An empty part starting at step `first_step` with room for `capacity` happenings: a kept buffer if
    /// there is one.
    fn part(&self, first_step: u64, capacity: usize) -> Batch {
        let spare = self.spare_parts.lock().pop();
        match spare {
            Some(mut part) => {
                part.first_step = first_step;
                part.planned.reserve(capacity);
                part
            }
            None => Batch::new(first_step, capacity),
        }
    }

    /// Keeps the buffers of `parts` (their happenings added to the calendar) for the parts to come.
    fn recycle(&self, parts: Vec<Batch>) {
        let mut spare = self.spare_parts.lock();
        let room = MAX_SPARE_PARTS.saturating_sub(spare.len());
        for mut part in parts.into_iter().take(room) {
            part.planned.clear();
            part.moved.clear();
            spare.push(part);
        }
    }
}

/// Queues the particles that arrived in the pool since the last step and forecasts them in batches. New
/// particles wait until a third of the time the first of them can wait has passed; then the queue is
/// forecast on another thread while the steps go on (the stepping thread forecasting what is left of it
/// when it is due, `sharing`), from the step the first may meet something, and scheduled in that step.
/// Particles shed by cohesion failure or at the end of a forecast, and a queue that is due, are forecast
/// at once, in parallel jobs. Runs in [`crate::ShotcreteSystems::Integrate`] instead of
/// integration.
pub fn plan_flights(
    settings: Res<SimulationSettings>,
    clock: Res<SimulationClock>,
    gravity: Res<Gravity>,
    index: Res<SurfaceIndex>,
    mut forecast: ResMut<FlightPlan>,
    mut pool: ResMut<ParticlePool>,
) {
    let forecast = &mut *forecast;
    let now = clock.steps;
    let dt = settings.dt_s;
    if forecast.queue.is_empty() {
        forecast.queue_since = now;
    }
    // Everything in the pool's arrays came since the last step (particles shed by failing layers, and the
    // step's emission unless it went straight into held records): it is held from now on, and queued or
    // forecast at once. The step's emission is queued in emission order.
    let first_new = pool.first_new.min(pool.len());
    let step_times = std::mem::take(&mut pool.new_step_time);
    let mut ids = std::mem::take(&mut forecast.held_ids);
    ids.clear();
    pool.hold_all(&mut ids);
    let first_queued = forecast.queue.len();
    for (i, &id) in ids.iter().enumerate() {
        if i >= first_new {
            forecast.queue.push(queued(&pool, id, Some((now, step_times[i - first_new]))));
        } else {
            forecast.urgent.push(queued(&pool, id, None));
        }
    }
    forecast.held_ids = ids;
    pool.new_step_time = step_times;
    pool.new_step_time.clear();
    let mut emitted = std::mem::take(&mut forecast.emitted);
    pool.take_emitted_held(&mut emitted);
    // Pushed one by one, each built in place (an `extend` over a mapped drain copied each through the stack).
    for &(id, step_time) in &emitted {
        forecast.queue.push(queued(&pool, id, Some((now, step_time))));
    }
    emitted.clear();
    forecast.emitted = emitted;
    // This step's new particles: due at the last step before which none can reach anything, from the
    // boxes around their positions and velocities (with a step to spare on each side for rounding).
    let mut at = Aabb { min: DVec3::INFINITY, max: DVec3::NEG_INFINITY };
    let mut velocity = at;
    let new_ones = forecast.queue.len() - first_queued;
    for q in &forecast.queue[first_queued..] {
        let (p, v) = (q.flyer.position, q.flyer.velocity);
        (at.min, at.max) = (at.min.min(p), at.max.max(p));
        (velocity.min, velocity.max) = (velocity.min.min(v), velocity.max.max(v));
    }
    if new_ones > 0 {
        let bounds = settings.bounds_box();
        let lead = index.clearance_time(at, velocity, gravity.0, bounds);
        let planned = forecast.scene.as_ref().and_then(|s| s.obstacles.planned.clone());
        // And before any can come near a planned obstacle, wherever it is along its path.
        let lead = planned
            .iter()
            .flat_map(|p| p.lifetime_boxes())
            .fold(lead, |lead, b| lead.min(crate::surfaces::surface::box_clearance_time(at, velocity, gravity.0, &b)));
        let mut wait = wait_steps(lead.min(settings.max_lifetime_s), dt, forecast.horizon());
        if planned.is_some() && wait < MIN_WAIT_STEPS {
            // Near planned obstacles (a carried nozzle sits on its link), each new particle's first steps
            // are forecast now, and the rest later, as each one's own bound allows.
            wait = forecast.start_near_obstacles(&mut pool, now, first_queued, settings.parallel);
        }
        forecast.queue_due = forecast.queue_due.min(now + wait);
    }
    let mut urgent = std::mem::take(&mut forecast.urgent);
    if !urgent.is_empty() {
        forecast.forecast_now(&mut urgent, now, settings.parallel);
    }
    forecast.urgent = urgent;
    // Batches are joined in the order they were started, so that the calendar keeps the queue's order: a
    // batch due now brings in those before it too.
    if let Some(last_due) = forecast.pending.iter().rposition(|b| b.due() <= now) {
        for _ in 0..=last_due {
            forecast.join_pending();
        }
    }
    if forecast.queue.is_empty() {
        return;
    }
    let mut queue = std::mem::take(&mut forecast.queue);
    // Without parallel work no helper needs the next batch early: fewer, larger batches cost less.
    let launch = if settings.parallel { LAUNCH_SHARE } else { (1, 2) };
    if forecast.queue_due <= now {
        // Due now: after the batches before it, so that the calendar keeps the order of the queue.
        while !forecast.pending.is_empty() {
            forecast.join_pending();
        }
        let planned = forecast.scene.as_ref().is_some_and(|s| s.obstacles.planned.is_some());
        if planned && settings.parallel && queue.len() >= 2 * PLANNED_FORECAST_CHUNK {
            // Shared with the helper, which is most likely still looking for work (the last step's new
            // particles had their first steps forecast at once): cheaper than waking a thread of the pool.
            let scene = forecast.scene.clone().expect("a scene while flight_plan_holds");
            let times = forecast.times.shared(0);
            let batch = std::mem::take(&mut queue);
            forecast.count(batch.len());
            let chunk = forecast.chunk_override.unwrap_or(PLANNED_FORECAST_CHUNK);
            let batch = std::sync::Arc::new(helper::SharedBatch::new(scene, times, now, batch, chunk));
            forecast.helper.hand_over(batch.clone());
            forecast.pending.push_back(batch);
            forecast.join_pending();
            queue = std::mem::take(&mut forecast.spare_queue);
        } else {
            forecast.forecast_now(&mut queue, now, settings.parallel);
        }
        forecast.queue_due = u64::MAX;
    } else if forecast.pending.len() < MAX_PENDING
        && now >= forecast.queue_since + (forecast.queue_due - forecast.queue_since) * launch.0 / launch.1
    {
        let due = forecast.queue_due;
        let scene = forecast.scene.clone().expect("a scene while flight_plan_holds");
        let times = forecast.times.shared((due - now) as usize);
        let batch = std::mem::take(&mut queue);
        let launched = batch.len();
        forecast.count(launched);
        // Without parallel work nothing is shared: the batch is one chunk.
        let chunk =
            forecast.chunk_override.unwrap_or(if settings.parallel { helper::SHARED_CHUNK } else { usize::MAX });
        let batch = std::sync::Arc::new(helper::SharedBatch::new(scene, times, due, batch, chunk));
        if settings.parallel {
            forecast.helper.hand_over(batch.clone());
        } else {
            batch.work();
        }
        forecast.pending.push_back(batch);
        forecast.queue_due = u64::MAX;
        queue = std::mem::take(&mut forecast.spare_queue);
        // Room for a queue like this one at once: the memory of a batch still held by the helper does not
        // come back, and a queue grown by doubling copied every entry again and again (4 % of all the
        // instructions of `paper.ron` on two threads, measured).
        queue.reserve(launched + launched / 4);
    }
    forecast.queue = queue;
}

/// The steps a queue may wait, from now, when none of it can reach anything before `lead` seconds: a step
/// to spare on each side for rounding.
fn wait_steps(lead: f64, dt: f64, horizon: usize) -> u64 {
    let lead_steps = (lead / dt).floor();
    if lead_steps >= 2.0 { (lead_steps as u64 - 2).min(horizon as u64 - 1) } else { 0 }
}

/// How many steps of a new particle near planned obstacles are forecast at once (see
/// [`FlightPlan::start_near_obstacles`]).
const FIRST_STEPS: usize = 2;

/// A new particle near planned obstacles waits in the queue only if its bound lies this many steps past
/// its first ones: otherwise its forecast goes on, as at a calendar's end, at the step after them.
const MIN_WAIT_STEPS: u64 = 8;

impl FlightPlan {
    /// The new particles, `queue[first..]`, leave a nozzle on a planned obstacle (most likely): the box
    /// around them overlaps the nozzle's link, so no lead for them all could be had from it. Their first
    /// [`FIRST_STEPS`] steps are forecast now (shared with the helper), each with its own free-flight bound
    /// looking over the whole window. Those with nothing happening in those steps and a bound at least
    /// [`MIN_WAIT_STEPS`] ahead wait in the queue (no longer new, with that bound and how far the look
    /// found no obstacle) for the rest of their forecast, which the helper then works on while the steps
    /// go on; the others' happenings, ending as at a calendar's end, go to the calendar now. Returns the
    /// steps the queue may wait for them.
    fn start_near_obstacles(&mut self, pool: &mut ParticlePool, now: u64, first: usize, parallel: bool) -> u64 {
        let Some(scene) = self.scene.clone() else { return 0 };
        let dt = scene.dt_s;
        // A queue due before the steps after the first ones would forecast those steps again: then none
        // waits.
        let may_wait = self.queue_due >= now + FIRST_STEPS as u64;
        let times = self.times.shared(0);
        let horizon = times.len() - 1;
        if horizon < 2 * FIRST_STEPS + MIN_WAIT_STEPS as usize {
            return 0;
        }
        let new: Vec<Queued> = self.queue.drain(first..).collect();
        let new_ones = new.len();
        let chunk = self.chunk_override.unwrap_or(PLANNED_FORECAST_CHUNK);
        let batch = helper::SharedBatch::new(scene, times, now, new, if parallel { chunk } else { usize::MAX })
            .with_stop(FIRST_STEPS);
        let batch = std::sync::Arc::new(batch);
        if parallel && batch.chunk_count() >= 2 {
            self.helper.hand_over(batch.clone());
        }
        // While the helper finishes its chunk, chunks of the batches handed to it earlier are forecast here.
        let helper = &self.helper;
        let parts = batch.finish(self.pending.iter().map(|b| &**b), || helper.gone());
        let t0 = self.times.window()[0];
        let mut soonest = f64::INFINITY;
        let mut resumed = 0;
        let mut kept: Vec<Batch> = Vec::with_capacity(parts.len());
        for mut part in parts {
            // Each particle's happenings in turn, in queue order.
            let mut k = 0;
            let mut out = Vec::with_capacity(part.planned.len());
            while k < part.planned.len() {
                let id = part.planned[k].id;
                let start = k;
                while k < part.planned.len() && part.planned[k].id == id {
                    k += 1;
                }
                let goes_on = match part.planned[start..k] {
                    [Planned { step, entry: Entry::Continue { safe_until_s, obstacles_clear_s }, .. }]
                        if may_wait
                            && step as usize == FIRST_STEPS - 1
                            && safe_until_s >= t0 + (MIN_WAIT_STEPS + 2) as f64 * dt =>
                    {
                        Some((safe_until_s, obstacles_clear_s))
                    }
                    _ => None,
                };
                match goes_on {
                    Some((safe_until_s, obstacles_clear_s)) => {
                        pool.held_mut(id).safe_until_s = safe_until_s;
                        let mut waiting = queued(pool, id, None);
                        waiting.flyer.obstacles_clear_s = obstacles_clear_s;
                        self.queue.push(waiting);
                        soonest = soonest.min(safe_until_s);
                        resumed += 1;
                    }
                    None => out.extend_from_slice(&part.planned[start..k]),
                }
            }
            part.planned = out;
            kept.push(part);
        }
        self.count(new_ones);
        self.schedule(kept);
        if let Some(queue) = batch.into_queue() {
            self.spare_queue = queue;
            self.spare_queue.clear();
        }
        if resumed == 0 { u64::MAX - now } else { wait_steps(soonest - t0, dt, horizon) }
    }
}

/// Applies what the calendar holds for this step. Runs in [`crate::ShotcreteSystems::Collide`] instead of
/// collision.
#[allow(clippy::too_many_arguments)]
pub fn apply_flight_plan(
    settings: Res<SimulationSettings>,
    clock: Res<SimulationClock>,
    index: Res<SurfaceIndex>,
    mut forecast: ResMut<FlightPlan>,
    mut pool: ResMut<ParticlePool>,
    mut pending: ResMut<PendingDeposits>,
    mut ledger: ResMut<MassLedger>,
    mut obstacles: ResMut<ObstacleSet>,
) {
    let (forecast, pool, pending) = (&mut *forecast, &mut *pool, &mut *pending);
    pending.rebounds.clear();
    pending.rebounds.resize(index.surfaces.len(), 0);
    pending.rebound_mass_kg.clear();
    pending.rebound_mass_kg.resize(index.surfaces.len(), 0.0);
    let now = clock.steps;
    let t_end = clock.time_s + settings.dt_s;
    let step = forecast.calendar.take(now);
    let ahead = crate::particles::PREFETCH_AHEAD;
    for (k, &(id, entry)) in step.happenings.iter().enumerate() {
        // The held particles' records lie anywhere in memory: each is asked for some happenings ahead,
        // so that the misses overlap.
        if let Some(&(next, _)) = step.happenings.get(k + ahead) {
            pool.prefetch_held(next);
        }
        match entry {
            Entry::Rebound { surface, on_target } => {
                pending.rebounds[surface as usize] += 1;
                pending.rebound_mass_kg[surface as usize] += pool.held_mass_kg(id);
                ledger.rebound_events += 1;
                if on_target {
                    pool.mark_held(id, ParticleHistory::STRUCK_TARGET);
                }
            }
            Entry::Moved { state } => {
                let (position, velocity, rng) = step.moved[state as usize];
                let held = pool.held_mut(id);
                (held.position, held.velocity, held.anchor_time_s, held.rng) = (position, velocity, t_end, rng);
            }
            Entry::Adhered { surface, uv, front } => {
                let history = pool.held_history(id);
                let mass_kg = pool.retire_held(id);
                pending.deposits.push(Deposit { surface, uv, mass_kg, front, history });
            }
            Entry::Obstacle { obstacle, speed_m_s, adhered } => {
                // As the collide stage counts an obstacle's impacts (the plan names only listed ones).
                let mass_kg = pool.held_mass_kg(id);
                if let Some(o) = obstacles.obstacles.get_mut(obstacle as usize) {
                    o.tally.record(mass_kg, speed_m_s, adhered);
                }
                if adhered {
                    ledger.obstacle_mass_kg += mass_kg;
                    ledger.obstacle_particles += 1;
                    pool.retire_held(id);
                } else {
                    ledger.rebound_events += 1;
                }
            }
            Entry::Retired { fate, non_finite } => {
                ledger.faults.particles_non_finite += u64::from(non_finite);
                let history = pool.held_history(id);
                let mass_kg = pool.retire_held(id);
                ledger.count_escape(fate, mass_kg);
                ledger.count_off_target(history, mass_kg);
            }
            Entry::Continue { safe_until_s, .. } => {
                pool.held_mut(id).safe_until_s = safe_until_s;
                forecast.urgent.push(queued(pool, id, None));
            }
        }
    }
    forecast.calendar.recycle(step);
    forecast.times.advance(settings.dt_s);
    forecast.base_step += 1;
}

/// The flight plan's systems: it decides in [`ShotcreteSystems::Prepare`] whether it holds, plans the new
/// particles' flights in [`ShotcreteSystems::Integrate`] and applies the step's planned events in
/// [`ShotcreteSystems::Collide`]; while it holds, the step-by-step flight ([`StepwiseFlightSystems`])
/// stands down. Without this plugin every scene runs step by step.
pub struct FlightPlanPlugin;

impl bevy::app::Plugin for FlightPlanPlugin {
    fn build(&self, app: &mut bevy::app::App) {
        use crate::schedule::{ShotcreteSchedule, ShotcreteSystems, StepwiseFlightSystems};
        use bevy::ecs::schedule::IntoScheduleConfigs;
        app.init_resource::<FlightPlan>()
            .configure_sets(ShotcreteSchedule, StepwiseFlightSystems.run_if(step_by_step))
            .add_systems(
                ShotcreteSchedule,
                decide_flight_plan
                    .in_set(ShotcreteSystems::Prepare)
                    .after(crate::stages::prepare::sync_surfaces)
                    .after(crate::targets::sync_targets)
                    .after(crate::stages::prepare::prepare_pool),
            )
            .add_systems(ShotcreteSchedule, plan_flights.in_set(ShotcreteSystems::Integrate).run_if(flight_plan_holds))
            .add_systems(
                ShotcreteSchedule,
                apply_flight_plan.in_set(ShotcreteSystems::Collide).run_if(flight_plan_holds),
            );
    }
}

/// `parts` as one part, their rebound states renumbered (what one forecast of their queues together
/// gives).
#[cfg(test)]
fn joined(parts: Vec<Batch>) -> Batch {
    let mut whole = Batch::new(parts.first().map_or(0, |p| p.first_step), 0);
    for part in parts {
        assert_eq!(part.first_step, whole.first_step);
        let offset = whole.moved.len() as u32;
        whole.planned.extend(part.planned.into_iter().map(|mut p| {
            if let Entry::Moved { state } = &mut p.entry {
                *state += offset;
            }
            p
        }));
        whole.moved.extend(part.moved);
    }
    whole
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_times_are_the_clocks_sums() {
        let dt = 0.001;
        let mut times = StepTimes::new(0.25, dt, 8);
        let mut clock = 0.25;
        for step in 0..100 {
            let w = times.window();
            assert_eq!(w.len(), 9);
            assert_eq!(w[0], clock, "step {step}");
            let mut t = clock;
            for &x in &w[1..] {
                t += dt;
                assert_eq!(x, t);
            }
            let kept = times.shared(1);
            times.advance(dt);
            clock += dt;
            assert_eq!(&*kept, &times.window()[..8], "a shared window keeps its times");
        }
    }

    #[test]
    fn parts_built_in_kept_buffers_add_to_the_calendar_as_fresh_ones_do() {
        let scene = PlanScene::new(
            &SimulationSettings::default(),
            DVec3::new(0.0, -9.81, 0.0),
            &SurfaceIndex::default(),
            &ObstacleSet::default(),
        );
        // Parts of `n` happenings from step `first`, every third a rebound state, made by `new`.
        let parts = |first: u64, n: usize, seed: u64, new: &dyn Fn(u64) -> Batch| -> Vec<Batch> {
            let mut state = seed;
            let mut parts: Vec<Batch> = (0..4).map(|_| new(first)).collect();
            for k in 0..n {
                state = crate::physics::rng::mix64(state);
                let step = (state % 40) as usize;
                let happening = if k % 3 == 0 {
                    FlightEvent::Moved { position: DVec3::splat(k as f64), velocity: DVec3::X, rng: state }
                } else {
                    FlightEvent::Adhered { surface: k as u32, uv: DVec2::splat(0.5), front: k % 2 == 0 }
                };
                parts[k * 4 / n].record(step, k as u32, happening);
            }
            parts
        };
        // Every step's happenings of `parts`, added at step `now`.
        let steps = |now: u64, parts: &mut Vec<Batch>| -> Vec<event_queue::Bucket> {
            let mut calendar = event_queue::EventQueue::new(64);
            for part in parts.iter_mut() {
                calendar.add(now, part);
            }
            (now..now + 41).map(|step| calendar.take(step)).collect()
        };
        // Buffers left full by an earlier batch from another step (not added anywhere), then a batch in
        // them.
        scene.recycle(parts(500, 900, 3, &|first| scene.part(first, 8)));
        assert_eq!(scene.spare_parts.lock().len(), 4, "the parts' buffers are kept");
        let mut kept = parts(7, 300, 11, &|first| scene.part(first, 8));
        assert!(kept.iter().all(|p| p.first_step == 7));
        let mut fresh = parts(7, 300, 11, &|first| Batch::new(first, 8));
        assert_eq!(kept, fresh);
        assert_eq!(steps(7, &mut kept), steps(7, &mut fresh));
        // No more buffers are kept than the limit.
        let many: Vec<Batch> = (0..MAX_SPARE_PARTS + 10).map(|_| Batch::new(0, 1)).collect();
        scene.recycle(many);
        assert_eq!(scene.spare_parts.lock().len(), MAX_SPARE_PARTS);
    }

    #[test]
    fn a_particle_wakes_in_the_first_step_that_ends_at_or_after_its_bound() {
        let times: Vec<f64> = (0..=20).map(|k| k as f64 * 0.5).collect();
        for &(from, safe, expected) in &[
            (0, 0.7, 1), // step 1 ends at 1.0
            (0, 1.0, 1), // ends exactly at the bound: tested
            (0, 1.01, 2),
            (3, 0.2, 4), // already due: the next step
            (0, 9.9, 19),
            (0, 10.0, 19),
            (0, 10.5, 20), // past the window
            (0, f64::INFINITY, 20),
            (0, f64::NAN, 1),
        ] {
            assert_eq!(wake_step(&times, from, safe, 0.5), expected, "from {from}, safe {safe}");
        }
    }
}
