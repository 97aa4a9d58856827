//! The retire stage ([`ShotcreteSystems::Retire`](crate::schedule::ShotcreteSystems::Retire)): the
//! particles whose fate the collide stage (or the flight plan) settled this step leave the pool, the
//! escaped and expired ones counted in the ledger (adhered mass was counted by the deposit stage). The
//! clock then advances ([`crate::schedule::advance_clock`]).

use bevy::ecs::prelude::*;

use crate::particles::{MassLedger, ParticlePool};

/// The retirement system: removes the particles whose fate collision settled this step, counting the
/// escaped and expired ones (adhered mass was counted by deposition).
pub fn retire_particles(mut pool: ResMut<ParticlePool>, mut ledger: ResMut<MassLedger>) {
    let pool = &mut *pool;
    for &i in &pool.retiring {
        let i = i as usize;
        ledger.count_escape(pool.fate[i], pool.mass[i]);
        if pool.fate[i] != crate::particles::Fate::Adhered {
            ledger.count_off_target(pool.history[i], pool.mass[i]);
        }
    }
    pool.remove_retiring();
}
