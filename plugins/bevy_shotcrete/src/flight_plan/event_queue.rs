//! The event queue: the flight events of each coming step in a bucket of that step's own.
//!
//! A forecast chunk lists its particles' events particle by particle; each step must apply its own in the
//! order the chunks were forecast and, within a chunk, in the order they were recorded. The queue is a ring
//! of buckets, one per step from the current one on, as far as a plan reaches: adding a chunk appends each
//! of its events to its step's bucket (chunks are added in forecast order, so each bucket is in the order
//! required), and a step takes its bucket whole, with nothing to sort or to wait for.
//!
//! The buckets' memory: a step's bucket, once applied, hands its buffers to the buckets filled next (the
//! ones within [`NEAR_STEPS`] of the current step, which take most events); a bucket further out starts
//! empty and grows, so that the few events of far steps (landings of rebounds, flights forecast again at
//! the queue's end) do not each hold a large buffer.

use bevy::math::DVec3;

use super::{Batch, Entry};

/// A rebounding particle's state at the end of its step: position, velocity and random state.
pub(super) type Moved = (DVec3, DVec3, u64);

/// Steps ahead whose empty buckets take the buffers of applied ones; also the most buffers kept.
const NEAR_STEPS: u64 = 64;

/// One step's happenings, in the order they are applied: the particle and what happens to it (a
/// rebound state is at `moved[state]`).
#[derive(Clone, Debug, Default, PartialEq)]
pub(super) struct Bucket {
    pub(super) happenings: Vec<(u32, Entry)>,
    pub(super) moved: Vec<Moved>,
}

impl Bucket {
    fn clear(&mut self) {
        self.happenings.clear();
        self.moved.clear();
    }
}

/// The ring of buckets (see the module docs).
#[derive(Debug, Default)]
pub(super) struct EventQueue {
    /// The bucket of step `s` is `buckets[s & mask]`.
    buckets: Vec<Bucket>,
    mask: u64,
    /// Emptied buffers of applied steps, for the near buckets.
    spare: Vec<Bucket>,
}

impl EventQueue {
    /// An empty calendar for happenings at most `reach` steps from the current step on (steps `now` to
    /// `now + reach`).
    pub(super) fn new(reach: usize) -> Self {
        let ring = (reach + 1).next_power_of_two();
        Self { buckets: vec![Bucket::default(); ring], mask: ring as u64 - 1, spare: Vec::new() }
    }

    /// How far ahead of the current step happenings may be added.
    pub(super) fn reach(&self) -> u64 {
        self.mask
    }

    /// Flight events held.
    #[cfg(test)]
    fn len(&self) -> usize {
        self.buckets.iter().map(|b| b.happenings.len()).sum()
    }

    /// Drops every happening (their buffers are kept for the near buckets).
    pub(super) fn clear(&mut self) {
        for k in 0..self.buckets.len() {
            let bucket = std::mem::take(&mut self.buckets[k]);
            self.recycle(bucket);
        }
    }

    /// Adds a part's happenings, at the clock's step `now`, after those already in their steps; the
    /// part is left empty. A happening before `now` (none should be) is applied at `now` rather than
    /// lost; one past the reach, at the reach.
    pub(super) fn add(&mut self, now: u64, part: &mut Batch) {
        let last = now + self.mask;
        for planned in part.planned.drain(..) {
            let step = part.first_step + u64::from(planned.step);
            debug_assert!((now..=last).contains(&step), "step {step} outside {now}..={last}");
            let step = step.clamp(now, last);
            let bucket = &mut self.buckets[(step & self.mask) as usize];
            if bucket.happenings.capacity() == 0
                && step - now < NEAR_STEPS
                && let Some(spare) = self.spare.pop()
            {
                *bucket = spare;
            }
            let entry = match planned.entry {
                Entry::Moved { state } => {
                    bucket.moved.push(part.moved[state as usize]);
                    Entry::Moved { state: (bucket.moved.len() - 1) as u32 }
                }
                other => other,
            };
            bucket.happenings.push((planned.id, entry));
        }
        part.moved.clear();
    }

    /// Takes step `step`'s happenings out of the calendar (hand the bucket back with
    /// [`EventQueue::recycle`] once applied).
    pub(super) fn take(&mut self, step: u64) -> Bucket {
        self.buckets.get_mut((step & self.mask) as usize).map(std::mem::take).unwrap_or_default()
    }

    /// Keeps an applied bucket's buffers for the near buckets (up to [`NEAR_STEPS`] of them).
    pub(super) fn recycle(&mut self, mut bucket: Bucket) {
        if bucket.happenings.capacity() > 0 && self.spare.len() < NEAR_STEPS as usize {
            bucket.clear();
            self.spare.push(bucket);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight_plan::{FlightEvent, Planned};
    use bevy::math::DVec2;

    /// The happening an entry of `moved` stands for.
    fn happening(entry: Entry, moved: &[Moved]) -> FlightEvent {
        match entry {
            Entry::Rebound { surface, on_target } => FlightEvent::Rebound { surface, on_target },
            Entry::Moved { state } => {
                let (position, velocity, rng) = moved[state as usize];
                FlightEvent::Moved { position, velocity, rng }
            }
            Entry::Adhered { surface, uv, front } => FlightEvent::Adhered { surface, uv, front },
            Entry::Obstacle { obstacle, speed_m_s, adhered } => FlightEvent::Obstacle { obstacle, speed_m_s, adhered },
            Entry::Retired { fate, non_finite } => FlightEvent::Retired { fate, non_finite },
            Entry::Continue { safe_until_s, obstacles_clear_s } => {
                FlightEvent::Continue { safe_until_s, obstacles_clear_s }
            }
        }
    }

    /// `n` happenings over `parts` parts from step `first`, spread over `spread` steps; every third a
    /// rebound state. Also as `(step, id, happening)` in the order the steps must apply them: by step,
    /// stable.
    fn parts(first: u64, n: usize, spread: u64, parts: usize, seed: u64) -> (Vec<Batch>, Vec<(u64, u32, FlightEvent)>) {
        let mut state = seed;
        let mut batches: Vec<Batch> = (0..parts).map(|_| Batch::new(first, 0)).collect();
        let mut expected = Vec::new();
        for k in 0..n {
            state = crate::physics::rng::mix64(state);
            let step = state % spread;
            let happening = match k % 3 {
                0 => FlightEvent::Moved { position: DVec3::splat(k as f64), velocity: DVec3::X, rng: state },
                1 => FlightEvent::Adhered { surface: k as u32, uv: DVec2::splat(0.25), front: k % 2 == 0 },
                _ => FlightEvent::Rebound { surface: k as u32, on_target: false },
            };
            batches[k * parts / n.max(1)].record(step as usize, k as u32, happening);
            expected.push((first + step, k as u32, happening));
        }
        expected.sort_by_key(|e| e.0);
        (batches, expected)
    }

    /// Every step's happenings from `from` to `to`, taken out in turn.
    fn applied(calendar: &mut EventQueue, from: u64, to: u64) -> Vec<(u64, u32, FlightEvent)> {
        let mut out = Vec::new();
        for step in from..to {
            let bucket = calendar.take(step);
            out.extend(bucket.happenings.iter().map(|&(id, e)| (step, id, happening(e, &bucket.moved))));
            calendar.recycle(bucket);
        }
        out
    }

    #[test]
    fn each_step_takes_its_happenings_in_part_then_record_order() {
        for (n, spread, count) in [(0, 1, 1), (1, 1, 1), (500, 40, 1), (500, 40, 3), (3000, 1000, 5), (2000, 4000, 7)] {
            let mut calendar = EventQueue::new(4096);
            // From far along the clock, so that the ring wraps round.
            let now = 1_000_003;
            let (mut batches, expected) = parts(now, n, spread, count, 7 + n as u64);
            for part in &mut batches {
                calendar.add(now, part);
                assert!(part.planned.is_empty() && part.moved.is_empty(), "the part is left empty");
            }
            assert_eq!(calendar.len(), n);
            let got = applied(&mut calendar, now, now + spread);
            assert_eq!(got, expected, "{n} happenings over {spread} steps in {count} parts");
            assert_eq!(calendar.len(), 0);
        }
    }

    #[test]
    fn parts_added_at_different_steps_keep_the_order_they_were_added_in() {
        // The clock moves on between parts, and a later part's steps overlap an earlier part's.
        let mut calendar = EventQueue::new(100);
        let mut expected = Vec::new();
        let mut got = Vec::new();
        let mut now = 0;
        for round in 0..50u64 {
            let (mut batches, mut want) = parts(now + round % 3, 40, 90, 2, round);
            for part in &mut batches {
                calendar.add(now, part);
            }
            expected.append(&mut want);
            got.extend(applied(&mut calendar, now, now + 7));
            now += 7;
        }
        got.extend(applied(&mut calendar, now, now + 101));
        // Stable by step over everything added, in the order it was added.
        expected.sort_by_key(|e| e.0);
        assert_eq!(got, expected);
        assert!(calendar.spare.len() <= NEAR_STEPS as usize, "at most {NEAR_STEPS} buffers kept");
    }

    #[test]
    fn a_happening_keeps_32_bytes_and_a_rebound_state_is_kept_aside() {
        assert!(std::mem::size_of::<(u32, Entry)>() <= 32, "{} bytes", std::mem::size_of::<(u32, Entry)>());
        assert!(std::mem::size_of::<Planned>() <= 32, "{} bytes", std::mem::size_of::<Planned>());
        let state = (DVec3::new(1.0, 2.0, 3.0), DVec3::new(-4.0, 5.0, -6.0), 77);
        let mut a = Batch::new(9, 4);
        a.record(0, 1, FlightEvent::Rebound { surface: 2, on_target: true });
        a.record(1, 1, FlightEvent::Moved { position: state.0, velocity: state.1, rng: state.2 });
        let mut b = Batch::new(9, 4);
        b.record(1, 5, FlightEvent::Moved { position: state.1, velocity: state.0, rng: 3 });
        b.record(4, 5, FlightEvent::Continue { safe_until_s: 0.25, obstacles_clear_s: 0.5 });
        let mut calendar = EventQueue::new(16);
        calendar.add(9, &mut a);
        calendar.add(9, &mut b);
        let step = calendar.take(10);
        assert_eq!(step.happenings, vec![(1, Entry::Moved { state: 0 }), (5, Entry::Moved { state: 1 })]);
        assert_eq!(step.moved, vec![state, (state.1, state.0, 3)], "a later part's states are renumbered");
        assert_eq!(
            calendar.take(13).happenings,
            vec![(5, Entry::Continue { safe_until_s: 0.25, obstacles_clear_s: 0.5 })]
        );
    }

    #[test]
    fn applied_steps_hand_their_buffers_to_near_steps_not_far_ones() {
        let mut calendar = EventQueue::new(1024);
        // A step with many happenings, applied: its buffers are kept.
        let (mut batches, _) = parts(10, 1000, 1, 1, 3);
        calendar.add(10, &mut batches[0]);
        let _ = applied(&mut calendar, 10, 11);
        assert_eq!(calendar.spare.len(), 1);
        // A happening far ahead gets a buffer of its own size; one in a near step, the large one.
        let (mut far, _) = parts(11 + NEAR_STEPS, 1, 1, 1, 4);
        calendar.add(11, &mut far[0]);
        let far_step = &calendar.buckets[((11 + NEAR_STEPS) & calendar.mask) as usize];
        assert!(far_step.happenings.capacity() < 100, "{}", far_step.happenings.capacity());
        let (mut near, _) = parts(12, 1, 1, 1, 5);
        calendar.add(11, &mut near[0]);
        assert!(calendar.buckets[12].happenings.capacity() >= 1000, "the kept buffer");
        assert!(calendar.spare.is_empty());
    }

    #[test]
    fn cleared_it_holds_nothing_and_takes_happenings_again() {
        let mut calendar = EventQueue::new(64);
        let (mut batches, _) = parts(5, 300, 60, 2, 1);
        for part in &mut batches {
            calendar.add(5, part);
        }
        calendar.clear();
        assert_eq!(calendar.len(), 0);
        assert!(applied(&mut calendar, 5, 70).is_empty());
        let (mut batches, expected) = parts(70, 300, 60, 2, 2);
        for part in &mut batches {
            calendar.add(70, part);
        }
        assert_eq!(applied(&mut calendar, 70, 130), expected);
    }
}
