//! Batches shared between the stepping thread and one helper task on the compute task pool.
//!
//! A batch's queue is cut into chunks. The helper works through the batches handed to it, oldest first,
//! claiming one chunk at a time; when a batch is due, the stepping thread claims and forecasts the chunks
//! still unclaimed itself. While the helper finishes the chunk it is in the middle of, the stepping thread
//! forecasts chunks of later batches, and spins once none is left (a chunk takes tens of microseconds;
//! parking and being woken costs about as much). A helper still on its chunk after [`TAKE_OVER_AFTER`] has
//! most likely lost its core: the stepping thread forecasts that chunk as well, and the result stored first
//! is kept. The stepping thread takes the chunks, in chunk order, into the event queue
//! ([`super::event_queue`]), so a step applies the same events in the same order whoever forecast which
//! chunk (tested). Chunk buffers are kept for later chunks rather than freed (allocated on one thread and
//! freed on the other, they cost a few per cent of a run).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use bevy::tasks::{ComputeTaskPool, Task, TaskPool};

use super::{Batch, PlanScene, Queued};

/// Particles in a chunk of a shared batch: small enough that waiting for the helper's chunk is short,
/// large enough that claiming and storing a chunk costs nothing beside its forecast.
pub(super) const SHARED_CHUNK: usize = 64;

/// How long the stepping thread spins on the helper's last chunk before it yields its core each time
/// round (the helper may have lost its own core to another process).
const SPIN_BEFORE_YIELD: std::time::Duration = std::time::Duration::from_micros(200);

/// How long the helper goes on looking for a new batch once it has none: about a step's time in scenes
/// whose new particles have their first steps forecast at once (those near planned obstacles).
const KEEP_LOOKING: std::time::Duration = std::time::Duration::from_micros(100);

/// How long the stepping thread waits for the helper's chunk before it forecasts that chunk as well: a
/// chunk takes about 50 µs, so by then the helper has most likely lost its core (to another process, or on
/// a virtual machine to the hypervisor). Whichever result comes first is kept; both are the same bits.
/// With another process busy on one core this makes a run markedly faster; a shorter wait does less.
const TAKE_OVER_AFTER: std::time::Duration = std::time::Duration::from_micros(200);

pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere leaves the data as consistent as before it (each update is one assignment, push
    // or pop).
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A queue to forecast from step `due` over `times`, in chunks either thread may take.
pub(super) struct SharedBatch {
    scene: PlanScene,
    times: super::StepWindow,
    due: u64,
    queue: Vec<Queued>,
    chunk: usize,
    /// The steps of `times` flown ([`super::PlanContext::with_stop`]).
    stop: usize,
    /// The next chunk to claim (past the last: none left).
    next: AtomicUsize,
    parts: Mutex<Parts>,
    /// Set once every chunk is forecast.
    complete: AtomicBool,
}

#[derive(Default)]
struct Parts {
    /// Each chunk's happenings once forecast (taken out, all of them, by `finish`), and how many are.
    chunks: Vec<Option<Batch>>,
    finished: usize,
}

impl SharedBatch {
    pub(super) fn new(scene: PlanScene, times: super::StepWindow, due: u64, queue: Vec<Queued>, chunk: usize) -> Self {
        let chunk = chunk.max(1);
        let chunks = queue.len().div_ceil(chunk);
        let parts = Parts { chunks: (0..chunks).map(|_| None).collect(), ..Default::default() };
        let stop = times.len().saturating_sub(1);
        Self {
            scene,
            times,
            due,
            queue,
            chunk,
            stop,
            next: AtomicUsize::new(0),
            parts: Mutex::new(parts),
            complete: AtomicBool::new(false),
        }
    }

    /// The same batch flying only the first `stop` steps of its times.
    pub(super) fn with_stop(mut self, stop: usize) -> Self {
        self.stop = stop;
        self
    }

    /// The step the batch must be scheduled in: the step its forecast starts in.
    pub(super) fn due(&self) -> u64 {
        self.due
    }

    /// How many chunks the queue is cut into.
    pub(super) fn chunk_count(&self) -> usize {
        self.queue.len().div_ceil(self.chunk)
    }

    /// Claims and forecasts chunks until none is left to claim.
    pub(super) fn work(&self) {
        while self.work_one() {}
    }

    /// Claims and forecasts one chunk, if one is left to claim.
    fn work_one(&self) -> bool {
        // A load first, so that a batch with nothing left is not claimed from again and again while
        // the stepping thread waits (the claim count stays small).
        if self.next.load(Ordering::Relaxed) >= self.chunk_count() {
            return false;
        }
        let k = self.next.fetch_add(1, Ordering::Relaxed);
        if k >= self.chunk_count() {
            return false;
        }
        self.forecast_chunk(k);
        true
    }

    fn forecast_chunk(&self, k: usize) {
        let end = ((k + 1) * self.chunk).min(self.queue.len());
        let part = self.scene.forecast_first(&self.times, self.stop, self.due, &self.queue[k * self.chunk..end]);
        let mut parts = lock(&self.parts);
        // Stored first, kept (a chunk taken over is forecast twice; gone once the batch is finished).
        if parts.chunks.get(k).is_none_or(Option::is_some) {
            return;
        }
        parts.chunks[k] = Some(part);
        parts.finished += 1;
        if parts.finished == parts.chunks.len() {
            self.complete.store(true, Ordering::Release);
        }
    }

    /// The batch's parts, chunk by chunk in queue order, once every chunk is forecast: the chunks left
    /// forecast here, then a wait for the helper's, spent forecasting chunks of the `later` batches while
    /// they have any left. `helper_gone` tells whether the helper has stopped; should it have stopped in
    /// the middle of a chunk (a panic), or be on it for longer than [`TAKE_OVER_AFTER`], that chunk is
    /// forecast here.
    pub(super) fn finish<'a>(
        &self,
        later: impl Iterator<Item = &'a SharedBatch> + Clone,
        helper_gone: impl Fn() -> bool,
    ) -> Vec<Batch> {
        if self.queue.is_empty() {
            return Vec::new();
        }
        self.work();
        let start = std::time::Instant::now();
        loop {
            if self.complete.load(Ordering::Acquire) {
                let chunks = std::mem::take(&mut lock(&self.parts).chunks);
                return chunks.into_iter().flatten().collect();
            }
            if helper_gone() {
                // Every chunk is claimed; any still missing was dropped.
                if let Some(k) = self.missing_chunk() {
                    self.forecast_chunk(k);
                }
                continue;
            }
            if later.clone().any(SharedBatch::work_one) {
                continue;
            }
            if start.elapsed() >= TAKE_OVER_AFTER
                && let Some(k) = self.missing_chunk()
            {
                self.forecast_chunk(k);
                continue;
            }
            if start.elapsed() < SPIN_BEFORE_YIELD {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }

    /// A chunk claimed but not yet stored.
    fn missing_chunk(&self) -> Option<usize> {
        lock(&self.parts).chunks.iter().position(Option::is_none)
    }

    /// The queue's memory, for the next queue, if no other thread holds the batch any more.
    pub(super) fn into_queue(self: Arc<Self>) -> Option<Vec<Queued>> {
        Arc::try_unwrap(self).ok().map(|batch| batch.queue)
    }
}

impl std::fmt::Debug for SharedBatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SharedBatch")
            .field("due", &self.due)
            .field("particles", &self.queue.len())
            .finish_non_exhaustive()
    }
}

/// Batches handed over, oldest first, and whether a helper task is working through them.
#[derive(Default)]
struct HelperQueue {
    batches: VecDeque<Arc<SharedBatch>>,
    running: bool,
}

/// The helper task on the compute task pool that forecasts handed-over batches.
#[derive(Default)]
pub(super) struct Helper {
    queue: Arc<Mutex<HelperQueue>>,
    task: Option<Task<()>>,
}

impl std::fmt::Debug for Helper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Helper").field("batches", &lock(&self.queue).batches.len()).finish()
    }
}

impl Helper {
    /// Hands `batch` to the helper, starting one if none is at work.
    pub(super) fn hand_over(&mut self, batch: Arc<SharedBatch>) {
        let mut queue = lock(&self.queue);
        queue.batches.push_back(batch);
        // A helper that is running takes the batch before it stops (it stops only with the queue empty,
        // seen under the lock); one that has stopped in a panic is replaced.
        if queue.running && !self.gone() {
            return;
        }
        queue.running = true;
        drop(queue);
        let shared = self.queue.clone();
        let pool = ComputeTaskPool::get_or_init(TaskPool::default);
        self.task = Some(pool.spawn(async move {
            let mut idle_since: Option<std::time::Instant> = None;
            loop {
                let next = {
                    let mut queue = lock(&shared);
                    match queue.batches.pop_front() {
                        Some(batch) => batch,
                        // With nothing to do for a while, it stops (a new one is started for the next
                        // batch); until then it looks again, as batches handed over step after step
                        // would otherwise each pay for waking a thread.
                        None if idle_since.is_some_and(|t| t.elapsed() >= KEEP_LOOKING) => {
                            queue.running = false;
                            return;
                        }
                        None => {
                            drop(queue);
                            idle_since.get_or_insert_with(std::time::Instant::now);
                            std::hint::spin_loop();
                            continue;
                        }
                    }
                };
                idle_since = None;
                next.work();
            }
        }));
    }

    /// Whether no helper task is alive (none started, or it has stopped).
    pub(super) fn gone(&self) -> bool {
        self.task.as_ref().is_none_or(Task::is_finished)
    }

    /// Drops the batches not yet started (their plans are dropped).
    pub(super) fn clear(&mut self) {
        lock(&self.queue).batches.clear();
    }
}

impl Drop for Helper {
    /// A helper task outliving its app (it runs on a shared pool) stops once the batch it is in is done.
    fn drop(&mut self) {
        self.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight_plan::Flyer;
    use crate::flight_plan::joined;
    use crate::settings::{Bounds, SimulationSettings};
    use crate::surfaces::surface::SurfaceIndex;
    use bevy::math::DVec3;

    /// A scene with no surfaces whose particles leave a box within 20 steps, and `n` of them, each
    /// with its own velocity: their happenings (retirement, or a forecast that goes on) differ.
    fn scene_and_queue(n: usize) -> (PlanScene, Vec<f64>, Vec<Queued>) {
        let settings = SimulationSettings {
            bounds: Some(Bounds { min: (-1.0, -1.0, -1.0), max: (1.0, 1.0, 1.0) }),
            ..Default::default()
        };
        let scene = PlanScene::new(
            &settings,
            DVec3::new(0.0, -9.81, 0.0),
            &SurfaceIndex::default(),
            &crate::surfaces::obstacle::ObstacleSet::default(),
        );
        let times: Vec<f64> = (0..200).map(|k| k as f64 * settings.dt_s).collect();
        let queue = (0..n)
            .map(|k| {
                let a = k as f64 * 0.37;
                let flyer = Flyer {
                    position: DVec3::ZERO,
                    velocity: DVec3::new(a.cos(), 0.2 * a.sin(), a.sin()) * (40.0 + k as f64 % 50.0),
                    anchor_s: 0.0,
                    rng: k as u64,
                    birth_s: 0.0,
                    safe_until_s: f64::NEG_INFINITY,
                    first_step_time_s: None,
                    fresh: true,
                    obstacles_clear_s: f64::NEG_INFINITY,
                };
                Queued { id: k as u32, flyer, emitted_in: None }
            })
            .collect();
        (scene, times, queue)
    }

    fn shared(n: usize, chunk: usize) -> (SharedBatch, Batch) {
        let (scene, times, queue) = scene_and_queue(n);
        let alone = scene.forecast(&times, 0, &queue);
        (SharedBatch::new(scene, times.into(), 0, queue, chunk), alone)
    }

    /// Waits up to ten seconds for `done` (a test fails rather than hangs).
    fn within_seconds(done: impl Fn() -> bool) -> bool {
        let start = std::time::Instant::now();
        while !done() {
            if start.elapsed() > std::time::Duration::from_secs(10) {
                return false;
            }
            std::thread::yield_now();
        }
        true
    }

    /// A batch of 300 particles whose first chunk a helper claimed and never stored, finished on another
    /// thread (told whether the helper is gone) within ten seconds; and the batch forecast in one piece.
    fn finished_without_the_first_chunk(helper_gone: bool) -> (Arc<SharedBatch>, Batch, Batch) {
        let (batch, alone) = shared(300, 64);
        assert_eq!(batch.next.fetch_add(1, Ordering::Relaxed), 0);
        let batch = Arc::new(batch);
        let (send, receive) = std::sync::mpsc::channel();
        let stepping = batch.clone();
        std::thread::spawn(move || send.send(stepping.finish(std::iter::empty(), move || helper_gone)));
        let whole = receive.recv_timeout(std::time::Duration::from_secs(10)).expect("the batch is finished");
        (batch, joined(whole), alone)
    }

    #[test]
    fn a_chunk_dropped_by_a_helper_that_stopped_is_forecast_by_the_stepping_thread() {
        // A helper claimed the first chunk and stopped (a panic) before storing it.
        let (_, whole, alone) = finished_without_the_first_chunk(true);
        assert!(alone.planned.len() >= 300, "every particle retires or goes on");
        assert!(whole == alone, "the batch is what one forecast of the whole queue gives");
    }

    #[test]
    fn a_chunk_the_helper_is_stuck_in_is_forecast_by_the_stepping_thread_too() {
        // The helper claimed the first chunk and lost its core before finishing it.
        let (batch, whole, alone) = finished_without_the_first_chunk(false);
        assert!(whole == alone, "the batch is what one forecast of the whole queue gives");
        // The helper's chunk, finished at last, changes nothing.
        batch.forecast_chunk(0);
        let parts = lock(&batch.parts);
        assert!(parts.chunks.is_empty() && parts.finished == 5, "nothing is stored again");
    }

    #[test]
    fn while_the_helper_finishes_its_chunk_the_stepping_thread_forecasts_later_batches() {
        let (batch, alone) = shared(300, 64);
        let (later, later_alone) = shared(500, 64);
        // The helper is in the middle of the first chunk.
        assert_eq!(batch.next.fetch_add(1, Ordering::Relaxed), 0);
        let (whole, claimed) = std::thread::scope(|s| {
            let stepping = s.spawn(|| batch.finish(std::iter::once(&later), || false));
            // The helper finishes its chunk once the stepping thread has claimed every chunk of the later
            // batch (which it does only while it waits), or after ten seconds.
            let claimed = within_seconds(|| later.next.load(Ordering::Relaxed) >= later.chunk_count());
            batch.forecast_chunk(0);
            (stepping.join().expect("the stepping thread finishes"), claimed)
        });
        assert!(claimed, "the waiting thread took the later batch's chunks");
        assert!(joined(whole) == alone, "the batch is what one forecast of the whole queue gives");
        let later_whole = joined(later.finish(std::iter::empty(), || false));
        assert!(later_whole == later_alone, "the later batch too, forecast by the waiting thread");
    }

    #[test]
    fn a_helper_forecasts_what_it_is_handed_and_the_batch_is_the_same_bits() {
        for chunk in [1, 7, SHARED_CHUNK, usize::MAX] {
            let (batch, alone) = shared(400, chunk);
            let batch = Arc::new(batch);
            let mut helper = Helper::default();
            helper.hand_over(batch.clone());
            // Wait for the helper to take every chunk, then finish (nothing left to forecast here).
            assert!(within_seconds(|| batch.next.load(Ordering::Relaxed) >= batch.chunk_count()), "taken");
            let whole = joined(batch.finish(std::iter::empty(), || helper.gone()));
            assert!(whole == alone, "chunks of {chunk}: the same batch");
        }
    }
}
