//! The particle pool: every airborne particle of the simulation, in structure-of-arrays form.
//!
//! Particles are not entities. The pool holds one array per attribute, all the same length, for at most a
//! fixed capacity of particles (the arrays grow by doubling as they fill, never past it). A particle's
//! index is its slot for the current step only: retirement compacts the arrays in order, so the
//! arrangement (and with it every result) depends on nothing but the seed.
//!
//! While [`crate::flight_plan`] holds (a scene whose flights are worked out ahead), the particles it has
//! forecast leave the arrays for [`PlannedParticle`] records, one per particle, named by a held identity:
//! nothing steps them, and what the forecast does to one of them (a rebound, its end) touches that one
//! record instead of a slot in every array. They are still airborne particles of the pool: counted by
//! [`ParticlePool::airborne_len`], [`ParticlePool::total_mass`] and [`ParticlePool::free`], listed by
//! [`ParticlePool::airborne_states`], and put back into the arrays when the forecast stops
//! (`release_held`).

use bevy::ecs::resource::Resource;
use bevy::math::DVec3;

/// A particle's fate within the current step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Fate {
    Flying = 0,
    /// Stuck to a surface this step.
    Adhered = 1,
    /// Left the scene's bounds (or its state stopped being finite) this step.
    OutOfBounds = 2,
    /// Outlived the maximum lifetime this step.
    Expired = 3,
    /// Provably can never reach any surface again (retired early, as escaped).
    Unreachable = 4,
}

/// What a particle has been through, as far as the waste split asks ([`crate::targets`]): flags, set
/// once and never cleared for the particle's flight.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct ParticleHistory(pub u8);

impl ParticleHistory {
    pub const NONE: Self = Self(0);
    /// It struck a target's region and rebounded.
    pub const STRUCK_TARGET: Self = Self(1);
    /// It was shed from a target's region by cohesion failure.
    pub const SHED_FROM_TARGET: Self = Self(2);

    /// This history with `other`'s flags added.
    #[inline]
    pub fn with(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }

    /// Whether every flag of `other` is set.
    #[inline]
    pub fn has(self, other: Self) -> bool {
        self.0 & other.0 == other.0 && other.0 != 0
    }
}

/// The state of one new particle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewParticle {
    pub position: DVec3,
    pub velocity: DVec3,
    pub mass_kg: f64,
    pub rng: u64,
    /// How much of the current step the particle still has to fly (it was emitted part-way through).
    pub step_time_s: f64,
    /// Simulation time of emission.
    pub birth_s: f64,
    pub history: ParticleHistory,
}

/// A particle the forecast holds out of the arrays: its state as the arrays would hold it (at its anchor
/// time, [`ParticlePool::position_at`]). Its mass, and whether the record holds a particle at all, are
/// kept apart ([`ParticlePool::held_mass_kg`], [`ParticlePool::is_held`]): a particle's adhesion reads
/// only those, from dense arrays, instead of a record last touched when it left the nozzle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedParticle {
    pub position: DVec3,
    pub velocity: DVec3,
    pub anchor_time_s: f64,
    pub birth_s: f64,
    pub safe_until_s: f64,
    pub rng: u64,
}

impl PlannedParticle {
    const EMPTY: Self = Self {
        position: DVec3::ZERO,
        velocity: DVec3::ZERO,
        anchor_time_s: 0.0,
        birth_s: 0.0,
        safe_until_s: f64::NEG_INFINITY,
        rng: 0,
    };
}

/// All airborne particles.
#[derive(Resource, Debug, Default)]
pub struct ParticlePool {
    capacity: usize,
    pub position: Vec<DVec3>,
    pub velocity: Vec<DVec3>,
    pub mass: Vec<f64>,
    /// Simulation time of emission (its age is the current time minus this).
    pub birth_s: Vec<f64>,
    /// Per-particle random stream ([`crate::physics::rng::ParticleRng`] state).
    pub rng: Vec<u64>,
    pub fate: Vec<Fate>,
    pub history: Vec<ParticleHistory>,
    /// Simulation time until which the particle provably cannot reach any surface, bound or the end of
    /// its lifetime (see [`crate::surfaces::surface::SurfaceIndex::time_to_reach`]); it is not tested before.
    pub safe_until_s: Vec<f64>,
    /// The time at which `position` and `velocity` hold. With the analytic integrator and no drag a
    /// particle's state is kept as it was at its emission or last impact, and its position at any time is
    /// the exact parabola from there ([`ParticlePool::position_at`]); other integrators advance it every
    /// step and this is the end of the last step.
    pub anchor_time_s: Vec<f64>,
    /// Integration result for this step: where the particle would be with no collision. Scratch: written
    /// for the particles tested in a step, meaningless for the others (retirement does not move it).
    pub end_position: Vec<DVec3>,
    pub end_velocity: Vec<DVec3>,
    /// Particles from this index on were emitted during the current step.
    pub first_new: usize,
    /// Their remaining flight time in the current step, indexed from `first_new`.
    pub new_step_time: Vec<f64>,
    /// Indices of the particles whose fate was settled this step, in increasing order.
    pub retiring: Vec<u32>,
    /// Indices of the particles the collision system must test this step, in increasing order.
    pub candidates: Vec<u32>,
    /// Each particle's identity: unlike its index it stays the same for the particle's whole flight
    /// (identities of retired particles are given out again).
    pub id: Vec<u32>,
    /// The index of the particle with each identity (meaningless for identities not in use).
    slot_of: Vec<u32>,
    free_ids: Vec<u32>,
    /// Particles held out of the arrays by the forecast, by held identity (an index into a ring of
    /// records at most half full), how many, and where the search for a free record goes on from.
    held: Vec<PlannedParticle>,
    /// Each record's particle's mass, and whether the record holds one (a record let go of waits for the
    /// next), by held identity.
    held_mass: Vec<f64>,
    held_live: Vec<bool>,
    /// Each record's particle's history, by held identity.
    held_history: Vec<ParticleHistory>,
    held_len: usize,
    held_cursor: usize,
    /// While the forecast holds, a step's emission goes straight into held records
    /// ([`ParticlePool::push_emitted`]) instead of through the arrays; the held identities and remaining
    /// flight times in the step of those not yet taken by the forecast, in emission order.
    hold_emission: bool,
    emitted_held: Vec<(u32, f64)>,
    /// Scratch of [`ParticlePool::remove_retiring`].
    moves: Vec<(u32, u32)>,
    /// Scratch of [`ParticlePool::sort_retiring`].
    retiring_bits: Vec<u64>,
}

impl ParticlePool {
    /// An empty pool for at most `capacity` particles (its arrays grow as they fill).
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            capacity,
            position: Vec::new(),
            velocity: Vec::new(),
            mass: Vec::new(),
            birth_s: Vec::new(),
            rng: Vec::new(),
            fate: Vec::new(),
            history: Vec::new(),
            safe_until_s: Vec::new(),
            anchor_time_s: Vec::new(),
            end_position: Vec::new(),
            end_velocity: Vec::new(),
            first_new: 0,
            new_step_time: Vec::new(),
            retiring: Vec::new(),
            candidates: Vec::new(),
            id: Vec::new(),
            slot_of: Vec::new(),
            free_ids: Vec::new(),
            held: Vec::new(),
            held_mass: Vec::new(),
            held_live: Vec::new(),
            held_history: Vec::new(),
            held_len: 0,
            held_cursor: 0,
            hold_emission: false,
            emitted_held: Vec::new(),
            moves: Vec::new(),
            retiring_bits: Vec::new(),
        }
    }

    /// The index of the particle with identity `id` (which must be in use).
    #[inline]
    pub fn slot(&self, id: u32) -> usize {
        self.slot_of[id as usize] as usize
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Changes the capacity; it never drops below the particles already airborne. The arrays grow as
    /// they fill ([`ParticlePool::push_all`]), never past it.
    pub fn set_capacity(&mut self, capacity: usize) {
        self.capacity = capacity.max(self.airborne_len());
    }

    /// Room in the arrays for `n` more particles: twice what they held, or what they need, up to the
    /// capacity. (Reserving the whole capacity up front touched tens of megabytes in the first step, the
    /// allocator backing them with huge pages, that a forecast scene, which holds its particles out of the
    /// arrays, never uses.)
    fn make_room(&mut self, n: usize) {
        let need = self.len() + n;
        let room = self.position.capacity();
        if need <= room {
            return;
        }
        let extra = need.max((2 * room).min(self.capacity)) - self.len();
        for v in [&mut self.position, &mut self.velocity, &mut self.end_position, &mut self.end_velocity] {
            v.reserve_exact(extra);
        }
        for v in [&mut self.mass, &mut self.birth_s, &mut self.safe_until_s, &mut self.anchor_time_s] {
            v.reserve_exact(extra);
        }
        self.rng.reserve_exact(extra);
        self.fate.reserve_exact(extra);
        self.history.reserve_exact(extra);
        self.id.reserve_exact(extra);
    }

    /// Particles in the arrays (the ones stepped; see [`ParticlePool::airborne_len`] for all).
    pub fn len(&self) -> usize {
        self.position.len()
    }

    /// Whether the arrays hold no particle (held ones aside).
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// Every airborne particle: the arrays' and the held.
    pub fn airborne_len(&self) -> usize {
        self.len() + self.held_len
    }

    /// Particles the forecast holds out of the arrays.
    pub fn held_len(&self) -> usize {
        self.held_len
    }

    /// Held records there is room for (at most twice the capacity: the ring is kept at most half full).
    pub fn held_records_capacity(&self) -> usize {
        self.held.capacity()
    }

    /// Room for more particles, held ones counted.
    pub fn free(&self) -> usize {
        self.capacity.saturating_sub(self.airborne_len())
    }

    /// Marks the start of a step: particles pushed from now on are this step's new ones.
    pub fn begin_step(&mut self) {
        self.first_new = self.len();
        self.new_step_time.clear();
    }

    /// Adds a particle; returns false (and adds nothing) when the pool is full.
    pub fn push(&mut self, p: NewParticle) -> bool {
        self.push_all(std::slice::from_ref(&p)) == 1
    }

    /// Adds particles in order, as many as there is room for; returns how many. Each attribute's array
    /// is filled in one pass.
    pub fn push_all(&mut self, particles: &[NewParticle]) -> usize {
        let particles = &particles[..particles.len().min(self.free())];
        self.make_room(particles.len());
        let first = self.len();
        self.position.extend(particles.iter().map(|p| p.position));
        self.velocity.extend(particles.iter().map(|p| p.velocity));
        self.mass.extend(particles.iter().map(|p| p.mass_kg));
        self.birth_s.extend(particles.iter().map(|p| p.birth_s));
        self.rng.extend(particles.iter().map(|p| p.rng));
        self.fate.extend(particles.iter().map(|_| Fate::Flying));
        self.history.extend(particles.iter().map(|p| p.history));
        self.safe_until_s.extend(particles.iter().map(|_| f64::NEG_INFINITY));
        self.anchor_time_s.extend(particles.iter().map(|p| p.birth_s));
        self.end_position.extend(particles.iter().map(|p| p.position));
        self.end_velocity.extend(particles.iter().map(|p| p.velocity));
        self.new_step_time.extend(particles.iter().map(|p| p.step_time_s));
        for slot in first..first + particles.len() {
            let id = self.free_ids.pop().unwrap_or_else(|| {
                self.slot_of.push(0);
                (self.slot_of.len() - 1) as u32
            });
            self.slot_of[id as usize] = slot as u32;
            self.id.push(id);
        }
        particles.len()
    }

    /// Adds a step's emission, as many as there is room for; returns how many. Into the arrays as
    /// [`ParticlePool::push_all`] does, or, while the forecast holds (it takes every new particle into
    /// a held record at its next planning), straight into held records: the same state, without the
    /// round trip through the arrays.
    pub fn push_emitted(&mut self, particles: &[NewParticle]) -> usize {
        if !self.hold_emission {
            return self.push_all(particles);
        }
        let particles = &particles[..particles.len().min(self.free())];
        for p in particles {
            let id = self.free_held_record();
            // As `push_all` then `hold_all` would leave it: anchored at its birth, no free-flight bound.
            let h = &mut self.held[id as usize];
            h.position = p.position;
            h.velocity = p.velocity;
            h.anchor_time_s = p.birth_s;
            h.birth_s = p.birth_s;
            h.safe_until_s = f64::NEG_INFINITY;
            h.rng = p.rng;
            self.held_mass[id as usize] = p.mass_kg;
            self.held_history[id as usize] = p.history;
            self.emitted_held.push((id, p.step_time_s));
        }
        particles.len()
    }

    /// Whether the step's emission goes straight into held records (see [`ParticlePool::push_emitted`]).
    pub(crate) fn set_hold_emission(&mut self, on: bool) {
        self.hold_emission = on;
    }

    /// The held identities and remaining step times of the particles emitted straight into held records
    /// since the last call, in emission order, appended to `out`.
    pub(crate) fn take_emitted_held(&mut self, out: &mut Vec<(u32, f64)>) {
        out.append(&mut self.emitted_held);
    }

    /// Moves every particle of the arrays into held records, in their order, appending each one's held
    /// identity to `ids`; the arrays are left empty (and their identities all free again).
    pub(crate) fn hold_all(&mut self, ids: &mut Vec<u32>) {
        for i in 0..self.len() {
            let id = self.free_held_record();
            // Field by field into the record (not a whole record built aside and copied in).
            let h = &mut self.held[id as usize];
            h.position = self.position[i];
            h.velocity = self.velocity[i];
            h.anchor_time_s = self.anchor_time_s[i];
            h.birth_s = self.birth_s[i];
            h.safe_until_s = self.safe_until_s[i];
            h.rng = self.rng[i];
            self.held_mass[id as usize] = self.mass[i];
            self.held_history[id as usize] = self.history[i];
            ids.push(id);
        }
        for v in [&mut self.position, &mut self.velocity, &mut self.end_position, &mut self.end_velocity] {
            v.clear();
        }
        for v in [&mut self.mass, &mut self.birth_s, &mut self.safe_until_s, &mut self.anchor_time_s] {
            v.clear();
        }
        self.rng.clear();
        self.fate.clear();
        self.history.clear();
        self.id.clear();
        self.slot_of.clear();
        self.free_ids.clear();
        self.retiring.clear();
        self.candidates.clear();
        self.first_new = 0;
        self.new_step_time.clear();
    }

    /// A free held record, taken: the next free one round the ring from the last taken, so that records
    /// are filled one after another, as particles leave the nozzle, and mostly let go of in the same
    /// order (flights take similar times). The ring grows while more than half of it is taken, so
    /// that a free record is never far.
    #[inline(always)]
    fn free_held_record(&mut self) -> u32 {
        self.held_len += 1;
        if 2 * self.held_len > self.held.len() {
            if self.held.len() == self.held.capacity() {
                // Grown by hand, so that the records never take room for more than twice the capacity.
                let (most, len) = (2 * self.capacity.max(1), self.held.len());
                let more = len.max(64).min(most.saturating_sub(len)).max(1);
                self.held.reserve_exact(more);
                self.held_mass.reserve_exact(more);
                self.held_live.reserve_exact(more);
                self.held_history.reserve_exact(more);
            }
            self.held.push(PlannedParticle::EMPTY);
            self.held_mass.push(0.0);
            self.held_live.push(true);
            self.held_history.push(ParticleHistory::NONE);
            return (self.held.len() - 1) as u32;
        }
        loop {
            let c = self.held_cursor;
            self.held_cursor = if c + 1 == self.held.len() { 0 } else { c + 1 };
            if !self.held_live[c] {
                self.held_live[c] = true;
                return c as u32;
            }
        }
    }

    /// The held particle with identity `id` (which must be held).
    #[inline]
    pub fn held(&self, id: u32) -> &PlannedParticle {
        &self.held[id as usize]
    }

    #[inline]
    pub(crate) fn held_mut(&mut self, id: u32) -> &mut PlannedParticle {
        &mut self.held[id as usize]
    }

    /// The mass of held particle `id` (which must be held).
    #[inline]
    pub fn held_mass_kg(&self, id: u32) -> f64 {
        self.held_mass[id as usize]
    }

    /// The history of held particle `id` (which must be held).
    #[inline]
    pub fn held_history(&self, id: u32) -> ParticleHistory {
        self.held_history[id as usize]
    }

    /// Adds `flags` to held particle `id`'s history.
    #[inline]
    pub(crate) fn mark_held(&mut self, id: u32, flags: ParticleHistory) {
        let h = &mut self.held_history[id as usize];
        *h = h.with(flags);
    }

    /// The airborne mass (held particles included) struck on a target and not shed from one, and shed
    /// from a target, in kg.
    pub fn airborne_waste_mass(&self) -> (f64, f64) {
        let mut split = (0.0, 0.0);
        let mut add = |h: ParticleHistory, m: f64| {
            if h.has(ParticleHistory::SHED_FROM_TARGET) {
                split.1 += m;
            } else if h.has(ParticleHistory::STRUCK_TARGET) {
                split.0 += m;
            }
        };
        for (&h, &m) in self.history.iter().zip(&self.mass) {
            add(h, m);
        }
        for ((&h, &m), &live) in self.held_history.iter().zip(&self.held_mass).zip(&self.held_live) {
            if live {
                add(h, m);
            }
        }
        split
    }

    /// Whether held identity `id` names a held particle now.
    #[inline]
    pub fn is_held(&self, id: u32) -> bool {
        self.held_live.get(id as usize).copied().unwrap_or(false)
    }

    /// Asks for the cache line of held particle `id`'s mass ([`prefetch`]).
    #[inline]
    pub(crate) fn prefetch_held(&self, id: u32) {
        if let Some(m) = self.held_mass.get(id as usize) {
            prefetch(m);
        }
    }

    /// Lets go of held particle `id` (it has left the air); returns its mass.
    #[inline]
    pub(crate) fn retire_held(&mut self, id: u32) -> f64 {
        let live = &mut self.held_live[id as usize];
        debug_assert!(*live, "held particle {id} retires twice");
        *live = false;
        self.held_len -= 1;
        self.held_mass[id as usize]
    }

    /// The held records in use, with their masses, in the order of their held identities.
    fn live_held(&self) -> impl Iterator<Item = (&PlannedParticle, f64)> + Clone + '_ {
        self.held.iter().zip(&self.held_mass).zip(&self.held_live).filter(|(_, live)| **live).map(|((h, &m), _)| (h, m))
    }

    /// Puts every held particle back at the end of the arrays, in the order of their held identities,
    /// with no free-flight bound (as new particles of no step: they fly whole steps).
    pub(crate) fn release_held(&mut self) {
        // Emission held straight away is taken by the forecast in the same step; should some be left,
        // they go back with the rest (as whole-step particles).
        self.hold_emission = false;
        self.emitted_held.clear();
        let back: Vec<NewParticle> = self
            .held
            .iter()
            .zip(&self.held_mass)
            .zip(&self.held_history)
            .zip(&self.held_live)
            .filter(|(_, live)| **live)
            .map(|(((h, &mass_kg), &history), _)| NewParticle {
                position: h.position,
                velocity: h.velocity,
                mass_kg,
                rng: h.rng,
                step_time_s: 0.0,
                birth_s: h.birth_s,
                history,
            })
            .collect();
        // Pushed as anchored at their birth; their anchor is that of their last rebound.
        let anchors: Vec<f64> = self.live_held().map(|(h, _)| h.anchor_time_s).collect();
        (self.held_len, self.held_cursor) = (0, 0);
        self.held.clear();
        self.held_mass.clear();
        self.held_live.clear();
        self.held_history.clear();
        // They took room already: the arrays have it for all of them.
        let first = self.len();
        let pushed = self.push_all(&back);
        debug_assert_eq!(pushed, back.len(), "held particles fit the capacity");
        self.anchor_time_s[first..].copy_from_slice(&anchors);
        self.begin_step();
    }

    /// Every airborne particle's position and velocity at simulation time `t` under gravity `g`: the
    /// arrays' in their order, then the held ones.
    pub fn airborne_states(&self, t: f64, g: DVec3) -> impl Iterator<Item = (DVec3, DVec3)> + '_ {
        self.airborne_anchors()
            .map(move |(p, v, anchor)| crate::physics::ballistics::ballistic(g, p, v, (t - anchor).max(0.0)))
    }

    /// Every airborne particle's state as kept (at its anchor time): position, velocity, anchor time.
    pub fn airborne_anchors(&self) -> impl Iterator<Item = (DVec3, DVec3, f64)> + '_ {
        let arrays = (0..self.len()).map(move |i| (self.position[i], self.velocity[i], self.anchor_time_s[i]));
        let held = self.live_held().map(|(h, _)| (h.position, h.velocity, h.anchor_time_s));
        arrays.chain(held)
    }

    /// Particle `i`'s position at simulation time `t` (not before its anchor time) under gravity `g`.
    pub fn position_at(&self, i: usize, t: f64, g: DVec3) -> DVec3 {
        self.state_at(i, t, g).0
    }

    /// Particle `i`'s velocity at simulation time `t` under gravity `g`.
    pub fn velocity_at(&self, i: usize, t: f64, g: DVec3) -> DVec3 {
        self.state_at(i, t, g).1
    }

    fn state_at(&self, i: usize, t: f64, g: DVec3) -> (DVec3, DVec3) {
        let tau = (t - self.anchor_time_s[i]).max(0.0);
        crate::physics::ballistics::ballistic(g, self.position[i], self.velocity[i], tau)
    }

    /// Total mass of the airborne particles (held ones included).
    pub fn total_mass(&self) -> f64 {
        self.mass.iter().sum::<f64>() + self.live_held().map(|(_, m)| m).sum::<f64>()
    }

    /// Puts `retiring` (distinct indices into the pool, in any order) in increasing order: where they are
    /// many, by setting one bit per index and reading the bits back (a pass over `len / 64` words instead
    /// of a comparison sort).
    pub fn sort_retiring(&mut self) {
        let words = self.len().div_ceil(64);
        // The comparison sort is the quicker below a few hundred (measured on `paper.ron`'s hundred a step).
        if self.retiring.len() * 8 < words || self.retiring.len() < 512 {
            self.retiring.sort_unstable();
            return;
        }
        let bits = &mut self.retiring_bits;
        bits.clear();
        bits.resize(words, 0);
        for &i in &self.retiring {
            bits[i as usize / 64] |= 1 << (i % 64);
        }
        debug_assert_eq!(
            bits.iter().map(|w| w.count_ones() as usize).sum::<usize>(),
            self.retiring.len(),
            "an index retires twice"
        );
        self.retiring.clear();
        for (w, &word) in bits.iter().enumerate() {
            let mut word = word;
            while word != 0 {
                self.retiring.push((w * 64) as u32 + word.trailing_zeros());
                word &= word - 1;
            }
        }
    }

    /// Removes the particles listed in `retiring` (increasing indices), each by moving the last particle
    /// into its slot: the work is proportional to the number removed, and the arrangement afterwards
    /// depends only on which particles went, so it is deterministic.
    pub fn remove_retiring(&mut self) {
        let retiring = std::mem::take(&mut self.retiring);
        // The moves one swap-remove after another would make, highest index first (the particle moved in
        // is never one that retires: every retiring index above has gone already), then applied array by
        // array.
        let mut moves = std::mem::take(&mut self.moves);
        moves.clear();
        let mut len = self.len();
        for &i in retiring.iter().rev() {
            len -= 1;
            self.free_ids.push(self.id[i as usize]);
            if (i as usize) < len {
                moves.push((i, len as u32));
            }
        }
        fn apply<T: Copy>(v: &mut Vec<T>, moves: &[(u32, u32)], len: usize) {
            // The slots written to lie anywhere in the pool: each is asked for some moves ahead, so that
            // many are on their way from memory at once.
            for (k, &(to, from)) in moves.iter().enumerate() {
                if let Some(&(ahead, _)) = moves.get(k + PREFETCH_AHEAD) {
                    prefetch(&v[ahead as usize]);
                }
                v[to as usize] = v[from as usize];
            }
            v.truncate(len);
        }
        apply(&mut self.position, &moves, len);
        apply(&mut self.velocity, &moves, len);
        apply(&mut self.mass, &moves, len);
        apply(&mut self.birth_s, &moves, len);
        apply(&mut self.rng, &moves, len);
        apply(&mut self.fate, &moves, len);
        apply(&mut self.history, &moves, len);
        apply(&mut self.safe_until_s, &moves, len);
        apply(&mut self.anchor_time_s, &moves, len);
        apply(&mut self.id, &moves, len);
        // A slot filled and emptied again (beyond the new length) has no particle to point to.
        for (k, &(to, _)) in moves.iter().enumerate() {
            if let Some(&id) = moves.get(k + PREFETCH_AHEAD).and_then(|&(ahead, _)| self.id.get(ahead as usize)) {
                prefetch(&self.slot_of[id as usize]);
            }
            if let Some(&id) = self.id.get(to as usize) {
                self.slot_of[id as usize] = to;
            }
        }
        self.moves = moves;
        // The end states are scratch of one step (written for every particle tested before they are read):
        // only their length follows the pool.
        self.end_position.truncate(self.position.len());
        self.end_velocity.truncate(self.position.len());
        self.retiring = retiring;
        self.retiring.clear();
        self.first_new = self.len();
        self.new_step_time.clear();
    }
}

/// How many scattered accesses ahead [`prefetch`] asks for a cache line.
pub(crate) const PREFETCH_AHEAD: usize = 16;

/// Asks the processor to start fetching the cache line that holds `x` (a hint: nothing else changes).
/// For loops that write to scattered places in arrays too large for the caches, where the misses
/// otherwise come one after another.
#[inline(always)]
pub(crate) fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: a prefetch only hints the cache; it reads nothing and cannot fault (and the address
        // comes from a reference).
        unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((x as *const T).cast()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn particle(x: f64) -> NewParticle {
        NewParticle {
            position: DVec3::splat(x),
            velocity: DVec3::ZERO,
            mass_kg: x,
            rng: 0,
            step_time_s: 0.0,
            birth_s: 0.0,
            history: ParticleHistory::NONE,
        }
    }

    #[test]
    fn held_particles_stay_airborne_and_come_back_in_order() {
        let capacity = 40;
        let mut pool = ParticlePool::with_capacity(capacity);
        let mut expected: Vec<(u32, PlannedParticle, f64)> = Vec::new();
        let mut state = 11u64;
        let mut next_mass = 1.0;
        let mut peak = 0;
        for round in 0..200 {
            // A few new particles (integer masses: every sum is exact), all held.
            let room = pool.free();
            state = crate::physics::rng::mix64(state);
            let n = (state % 6) as usize;
            assert_eq!(room, capacity - expected.len(), "round {round}: held particles take room");
            pool.begin_step();
            for _ in 0..n.min(room) {
                let p = NewParticle {
                    velocity: DVec3::new(next_mass, -1.0, 2.0),
                    rng: next_mass as u64,
                    birth_s: round as f64,
                    ..particle(next_mass)
                };
                assert!(pool.push(p));
                next_mass += 1.0;
            }
            let mut ids = Vec::new();
            let arrays: Vec<_> = (0..pool.len()).map(|i| (pool.position[i], pool.mass[i], pool.rng[i])).collect();
            pool.hold_all(&mut ids);
            assert!(pool.is_empty() && pool.id.is_empty() && pool.first_new == 0);
            for (&id, &(position, mass_kg, rng)) in ids.iter().zip(&arrays) {
                let (h, m) = (*pool.held(id), pool.held_mass_kg(id));
                assert!(pool.is_held(id) && !expected.iter().any(|e| e.0 == id), "identity {id} given twice");
                assert_eq!((h.position, m, h.rng, h.anchor_time_s), (position, mass_kg, rng, h.birth_s));
                expected.push((id, h, m));
            }
            peak = peak.max(expected.len());
            // Some leave the air, about as many as arrive.
            state = crate::physics::rng::mix64(state);
            let leaving = (state % 6) as usize;
            for _ in 0..leaving.min(expected.len()) {
                state = crate::physics::rng::mix64(state);
                let (id, _, m) = expected.swap_remove((state % expected.len() as u64) as usize);
                assert_eq!(pool.retire_held(id), m);
                assert!(!pool.is_held(id));
            }
            assert_eq!(pool.held_len(), expected.len());
            assert_eq!(pool.airborne_len(), expected.len());
            assert_eq!(pool.total_mass(), expected.iter().map(|e| e.2).sum::<f64>());
            assert_eq!(pool.airborne_anchors().count(), expected.len());
        }
        // The ring stays at most half full, with room for at most twice the capacity.
        assert!(pool.held.len() <= 2 * peak, "{} records for at most {peak} particles", pool.held.len());
        assert!(pool.held_records_capacity() <= 2 * capacity);
        // Back into the arrays in the order of their held identities, whole-step particles with no bound.
        expected.sort_by_key(|e| e.0);
        pool.begin_step();
        pool.release_held();
        assert_eq!((pool.held_len(), pool.len(), pool.first_new), (0, expected.len(), expected.len()));
        for (k, (_, h, m)) in expected.iter().enumerate() {
            assert_eq!((pool.position[k], pool.velocity[k], pool.mass[k]), (h.position, h.velocity, *m));
            assert_eq!((pool.rng[k], pool.birth_s[k], pool.anchor_time_s[k]), (h.rng, h.birth_s, h.anchor_time_s));
            assert_eq!((pool.safe_until_s[k], pool.fate[k]), (f64::NEG_INFINITY, Fate::Flying));
            assert_eq!(pool.slot(pool.id[k]), k);
        }
        assert_eq!(pool.airborne_anchors().count(), expected.len());
    }

    #[test]
    fn emission_held_straight_away_is_what_the_round_trip_through_the_arrays_left() {
        let capacity = 7;
        let (mut via_arrays, mut direct) =
            (ParticlePool::with_capacity(capacity), ParticlePool::with_capacity(capacity));
        direct.set_hold_emission(true);
        let batch: Vec<_> = (0..5)
            .map(|k| NewParticle {
                velocity: DVec3::new(k as f64, -1.0, 2.5),
                rng: 40 + k,
                step_time_s: 1e-4 * k as f64,
                birth_s: 0.25 + k as f64,
                ..particle(1.0 + k as f64)
            })
            .collect();
        let mut from_arrays = Vec::new();
        for round in 0..2 {
            // The second round overflows the capacity: both stop at the same particle.
            via_arrays.begin_step();
            direct.begin_step();
            let pushed = via_arrays.push_all(&batch);
            assert_eq!(direct.push_emitted(&batch), pushed, "round {round}");
            assert!(direct.is_empty(), "nothing goes through the arrays");
            let times = via_arrays.new_step_time.clone();
            let mut ids = Vec::new();
            via_arrays.hold_all(&mut ids);
            from_arrays.extend(ids.into_iter().zip(times));
        }
        let mut emitted = Vec::new();
        direct.take_emitted_held(&mut emitted);
        assert_eq!(emitted.len(), capacity);
        assert_eq!(
            emitted.iter().map(|e| e.1).collect::<Vec<_>>(),
            from_arrays.iter().map(|e| e.1).collect::<Vec<_>>()
        );
        for (&(a, _), &(b, _)) in from_arrays.iter().zip(&emitted) {
            assert_eq!(via_arrays.held(a), direct.held(b));
            assert_eq!((via_arrays.held_mass_kg(a), direct.is_held(b)), (direct.held_mass_kg(b), true));
        }
        assert_eq!((direct.held_len(), direct.free(), direct.total_mass()), (7, 0, via_arrays.total_mass()));
        // Taken once: the next planning finds none left.
        direct.take_emitted_held(&mut emitted);
        assert_eq!(emitted.len(), capacity);
        // Released, emission goes through the arrays again.
        direct.release_held();
        assert_eq!((direct.len(), direct.held_len(), direct.hold_emission), (capacity, 0, false));
    }

    #[test]
    fn removal_matches_one_swap_remove_after_another() {
        let mut state = 3u64;
        for round in 0..200 {
            let n = 1 + round % 37;
            let mut pool = ParticlePool::with_capacity(64);
            for i in 0..n {
                pool.push(particle(i as f64));
            }
            let mut reference: Vec<f64> = pool.mass.clone();
            let mut retiring = Vec::new();
            for i in 0..n {
                state = crate::physics::rng::mix64(state);
                if state % 3 == 0 || (round % 5 == 0 && i + 3 > n) {
                    retiring.push(i as u32);
                }
            }
            for &i in retiring.iter().rev() {
                reference.swap_remove(i as usize);
            }
            pool.retiring = retiring;
            pool.remove_retiring();
            assert_eq!(pool.mass, reference, "round {round}");
            for (k, &m) in pool.mass.iter().enumerate() {
                assert_eq!(pool.position[k], DVec3::splat(m));
                assert_eq!(pool.slot(pool.id[k]), k, "round {round}: identities follow the particles");
            }
        }
    }

    #[test]
    fn retiring_indices_come_out_in_increasing_order_whichever_way_they_are_sorted() {
        let mut state = 11u64;
        for (n, share) in [(10usize, 2u64), (500, 3), (5000, 2), (5000, 50), (20_000, 7), (130, 1), (600, 1)] {
            let mut pool = ParticlePool::with_capacity(n);
            for i in 0..n {
                pool.push(particle(i as f64));
            }
            let mut expected = Vec::new();
            for i in 0..n as u32 {
                state = crate::physics::rng::mix64(state);
                if state % share == 0 {
                    expected.push(i);
                }
            }
            // Shuffled, as the forecast's calendar hands them over.
            let mut shuffled = expected.clone();
            for k in (1..shuffled.len()).rev() {
                state = crate::physics::rng::mix64(state);
                shuffled.swap(k, (state % (k as u64 + 1)) as usize);
            }
            pool.retiring = shuffled;
            pool.sort_retiring();
            assert_eq!(pool.retiring, expected, "{n} particles, one in {share}");
        }
    }

    #[test]
    fn pushing_many_at_once_is_pushing_them_one_by_one() {
        for (capacity, already, more) in [(10usize, 0usize, 4usize), (10, 7, 5), (6, 6, 3), (64, 20, 44)] {
            let (mut one_by_one, mut at_once) =
                (ParticlePool::with_capacity(capacity), ParticlePool::with_capacity(capacity));
            for pool in [&mut one_by_one, &mut at_once] {
                for i in 0..already {
                    pool.push(particle(i as f64));
                }
                // Identities given back are given out again, in the same order either way.
                pool.retiring.extend((0..already as u32).step_by(3));
                pool.remove_retiring();
                pool.begin_step();
            }
            let new: Vec<NewParticle> = (0..more)
                .map(|i| NewParticle {
                    step_time_s: i as f64 * 1e-4,
                    birth_s: 1.0 + i as f64 * 1e-4,
                    ..particle(100.0 + i as f64)
                })
                .collect();
            let pushed = new.iter().filter(|&&p| one_by_one.push(p)).count();
            assert_eq!(at_once.push_all(&new), pushed, "as many as there is room for");
            assert_eq!(one_by_one.position, at_once.position);
            assert_eq!(one_by_one.mass, at_once.mass);
            assert_eq!(one_by_one.new_step_time, at_once.new_step_time);
            assert_eq!(one_by_one.id, at_once.id);
            for (k, &id) in at_once.id.iter().enumerate() {
                assert_eq!(at_once.slot(id), k);
            }
            // What a new particle starts with, independently of `push` (which is a one-element `push_all`).
            for (k, p) in (at_once.first_new..at_once.len()).zip(&new) {
                assert_eq!(
                    (at_once.position[k], at_once.velocity[k], at_once.mass[k]),
                    (p.position, p.velocity, p.mass_kg)
                );
                assert_eq!((at_once.birth_s[k], at_once.anchor_time_s[k]), (p.birth_s, p.birth_s));
                assert_eq!(at_once.safe_until_s[k], f64::NEG_INFINITY);
                assert_eq!(at_once.fate[k], Fate::Flying);
                assert_eq!((at_once.end_position[k], at_once.end_velocity[k]), (p.position, p.velocity));
            }
        }
    }

    #[test]
    fn the_arrays_grow_as_they_fill_and_never_past_the_capacity() {
        let capacity = 1000;
        let mut pool = ParticlePool::with_capacity(capacity);
        assert_eq!(pool.position.capacity(), 0, "nothing is taken before a particle comes");
        let (mut grown, mut last) = (0, 0);
        for step in 0..40 {
            let batch: Vec<NewParticle> = (0..37).map(|i| particle((step * 37 + i) as f64)).collect();
            let before = pool.len();
            assert_eq!(pool.push_all(&batch), batch.len().min(capacity - before));
            let room = pool.position.capacity();
            assert!(pool.len() <= room && room <= capacity, "step {step}: {} in room for {room}", pool.len());
            assert!(room <= (2 * pool.len()).max(37), "step {step}: room for {room}, {} held", pool.len());
            for other in [pool.velocity.capacity(), pool.mass.capacity(), pool.fate.capacity(), pool.id.capacity()] {
                assert!(other >= pool.len() && other <= capacity);
            }
            grown += usize::from(room != last);
            last = room;
        }
        assert_eq!(pool.len(), capacity);
        assert!(grown <= 7, "the arrays grew {grown} times");
    }

    #[test]
    fn push_stops_at_capacity_and_removal_keeps_the_others() {
        let mut pool = ParticlePool::with_capacity(5);
        for i in 0..7 {
            assert_eq!(pool.push(particle(i as f64)), i < 5);
        }
        assert_eq!(pool.len(), 5);
        pool.retiring.extend([0, 2, 4]);
        pool.remove_retiring();
        let mut left = pool.mass.clone();
        left.sort_by(f64::total_cmp);
        assert_eq!(left, vec![1.0, 3.0]);
        for (k, &m) in pool.mass.iter().enumerate() {
            assert_eq!(pool.position[k], DVec3::splat(m), "attributes move together");
        }
        assert_eq!(pool.free(), 3);
        assert!(pool.retiring.is_empty());
        for (k, &id) in pool.id.iter().enumerate() {
            assert_eq!(pool.slot(id), k, "identities follow the particles");
        }
        // Identities of retired particles are given out again, and never two at once.
        for i in 0..3 {
            assert!(pool.push(particle(10.0 + i as f64)));
        }
        let mut ids = pool.id.clone();
        ids.sort();
        assert_eq!(ids, vec![0, 1, 2, 3, 4]);
        for (k, &id) in pool.id.iter().enumerate() {
            assert_eq!(pool.slot(id), k);
        }
    }
}
