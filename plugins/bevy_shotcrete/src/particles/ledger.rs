//! The mass ledger, and retirement of particles that leave the air.
//!
//! Every kilogram emitted is in exactly one place: deposited on a surface, stuck to an obstacle, airborne in the pool, or
//! escaped (left the scene's bounds, or outlived `max_lifetime_s`). After each step
//! `emitted = Σ deposited + airborne + escaped` holds to floating-point rounding; [`MassLedger::residual`]
//! gives the difference given the pool's airborne mass. Particles held back because the pool was full were
//! never emitted and are counted apart.

use crate::particles::{Fate, ParticleHistory};
use bevy::ecs::prelude::*;

/// Non-finite or out-of-range values caught at the boundaries where they could enter the simulation
/// (scene files are validated on load; these guard values an embedding app sets directly). None of them
/// reaches a heightfield or the report's masses.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NumericFaults {
    /// Steps a nozzle did not spray because a setting of it was non-finite or out of range.
    pub nozzle_steps_skipped: u64,
    /// Particles not emitted because their sampled state was not finite (a bad pose or motion).
    pub particles_rejected_at_emission: u64,
    /// Particles retired because their state stopped being finite in flight (gravity, drag or an overflow).
    pub particles_non_finite: u64,
    /// Surfaces currently left out of the simulation for non-finite or out-of-range geometry or material.
    pub surfaces_rejected: u64,
    /// Adhesions not deposited because their coordinates or mass were not finite.
    pub deposits_rejected: u64,
}

/// Running totals of the run.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct MassLedger {
    pub emitted_particles: u64,
    pub emitted_mass_kg: f64,
    pub held_back_particles: u64,
    pub held_back_mass_kg: f64,
    /// Mass on all surfaces together.
    pub deposited_mass_kg: f64,
    /// Mass stuck to obstacles (robot links, machines), and how many particles.
    pub obstacle_mass_kg: f64,
    pub obstacle_particles: u64,
    /// Escaped: out of bounds plus expired.
    pub escaped_particles: u64,
    pub escaped_mass_kg: f64,
    pub out_of_bounds_particles: u64,
    /// Retired early: falling or flying away from every surface, they could never reach one.
    pub unreachable_particles: u64,
    pub expired_particles: u64,
    pub rebound_events: u64,
    /// Cohesion failures, and the mass they shed from surfaces (airborne while it falls, deposited where
    /// it lands: fall-out is a flow between entries, not an entry of the balance).
    pub detachment_events: u64,
    pub fallout_particles: u64,
    pub fallout_mass_kg: f64,
    pub faults: NumericFaults,
    /// The waste split ([`crate::targets`]): mass lying on target regions (by where each particle came to
    /// rest, less what cohesion failure shed from them), and of the mass that came to rest off the
    /// targets or left the scene, what had struck a target and rebounded, and what was shed from one.
    /// The rest of the mass off the targets, the machines' aside, never struck a target: overspray.
    pub on_target_mass_kg: f64,
    pub rebound_waste_kg: f64,
    pub fallout_waste_kg: f64,
}

impl MassLedger {
    /// Counts a particle of mass `mass_kg` leaving the air with `fate`: escaped, by its reason (adhered
    /// mass is counted by deposition, so an adhered or flying fate counts nothing).
    #[inline]
    pub fn count_escape(&mut self, fate: Fate, mass_kg: f64) {
        let counter = match fate {
            Fate::OutOfBounds => &mut self.out_of_bounds_particles,
            Fate::Expired => &mut self.expired_particles,
            Fate::Unreachable => &mut self.unreachable_particles,
            Fate::Flying | Fate::Adhered => return,
        };
        *counter += 1;
        self.escaped_particles += 1;
        self.escaped_mass_kg += mass_kg;
    }

    /// Counts mass `mass_kg` of a particle with `history` that came to rest off the targets or left the
    /// scene, in the waste split (see [`MassLedger::on_target_mass_kg`]).
    #[inline]
    pub fn count_off_target(&mut self, history: ParticleHistory, mass_kg: f64) {
        if history.has(ParticleHistory::SHED_FROM_TARGET) {
            self.fallout_waste_kg += mass_kg;
        } else if history.has(ParticleHistory::STRUCK_TARGET) {
            self.rebound_waste_kg += mass_kg;
        }
    }

    /// `emitted - (deposited + on obstacles + airborne + escaped)`, in kg.
    pub fn residual(&self, airborne_mass_kg: f64) -> f64 {
        self.emitted_mass_kg
            - (self.deposited_mass_kg + self.obstacle_mass_kg + airborne_mass_kg + self.escaped_mass_kg)
    }
}
