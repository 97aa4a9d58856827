//! Spawning: a validated scene becomes entities and resources of a world (surfaces with their empty
//! heightfields, rebar bars, nozzles, settings, gravity), or a whole headless app.

use std::collections::BTreeMap;

use bevy::ecs::name::Name;
use bevy::ecs::prelude::*;
use bevy::math::DVec3;
use bevy::transform::components::GlobalTransform;

use crate::physics::ballistics::Gravity;
use crate::physics::heightfield::Heightfield;
use crate::physics::material::SurfaceMaterial;
use crate::stages::emit::Nozzle;
use crate::surfaces::surface::SpraySurface;
use crate::targets::SprayTargets;

use super::format::*;

/// The entities a scene spawned.
#[derive(Clone, Debug, Default)]
pub struct SpawnedScene {
    pub surfaces: Vec<Entity>,
    pub nozzles: Vec<Entity>,
}

/// Inserts the scene's settings and gravity and spawns its surfaces and nozzles (root entities whose
/// `GlobalTransform` is set at once, so a step can run before the next transform propagation).
/// The scene must have passed [`Scene::validate`].
pub fn spawn_scene(world: &mut World, scene: &Scene) -> SpawnedScene {
    world.insert_resource(scene.simulation.clone());
    world.insert_resource(Gravity(DVec3::from(scene.gravity)));
    let materials: BTreeMap<&str, SurfaceMaterial> =
        scene.materials.iter().map(|(k, m)| (k.as_str(), m.material())).collect();
    let mut spawned = SpawnedScene::default();
    for s in scene.all_surfaces() {
        let transform = s.pose.transform();
        let surface = SpraySurface {
            shape: s.shape.clone(),
            material: materials[s.material.as_str()].clone(),
            cell_size_m: s.cell_size_m,
        };
        // Its grid built now rather than in the first step (validated scenes have usable surfaces).
        let heightfield = if surface.is_usable() { surface.empty_heightfield() } else { Heightfield::default() };
        let mut entity =
            world.spawn((Name::new(s.name.clone()), surface, heightfield, transform, GlobalTransform::from(transform)));
        let targets: Vec<_> = scene.targets.iter().filter(|t| t.surface == s.name).map(|t| t.target()).collect();
        if !targets.is_empty() {
            entity.insert(SprayTargets(targets));
        }
        if let Some(e) = s.encasement {
            entity.insert(e);
        }
        spawned.surfaces.push(entity.id());
    }
    for (i, n) in scene.nozzles.iter().enumerate() {
        let transform = n.pose.transform();
        let nozzle = Nozzle { stream: i as u64, ..n.nozzle.clone() };
        let entity = world
            .spawn((Name::new(n.name.clone()), nozzle, n.motion.clone(), transform, GlobalTransform::from(transform)))
            .id();
        spawned.nozzles.push(entity);
    }
    spawned
}

/// Removes every surface and nozzle and resets the simulation's runtime state (pool, clock, ledger,
/// index, obstacle table), so that [`spawn_scene`] can start a scene afresh in the same app (an editor
/// does this after each accepted edit). Settings and gravity stay until the next [`spawn_scene`].
pub fn clear_scene(world: &mut World) {
    let doomed: Vec<Entity> =
        world.query_filtered::<Entity, Or<(With<SpraySurface>, With<Nozzle>)>>().iter(world).collect();
    for e in doomed {
        if let Ok(entity) = world.get_entity_mut(e) {
            entity.despawn();
        }
    }
    world.insert_resource(crate::particles::ParticlePool::default());
    world.insert_resource(crate::schedule::SimulationClock::default());
    world.insert_resource(crate::particles::MassLedger::default());
    world.insert_resource(crate::surfaces::surface::SurfaceIndex::default());
    world.insert_resource(crate::surfaces::contact::PendingDeposits::default());
    world.insert_resource(crate::surfaces::obstacle::ObstacleSet::default());
    world.insert_resource(crate::flight_plan::FlightPlan::default());
    world.insert_resource(crate::targets::timeline::Timeline::default());
    world.insert_resource(crate::targets::timeline::NozzlePaths::default());
}

/// A headless app (`MinimalPlugins`, `TransformPlugin`, [`ShotcretePlugins`](crate::ShotcretePlugins))
/// with the scene spawned and [`SimulationDrive::Manual`](crate::SimulationDrive::Manual): run it with
/// [`steps`](crate::steps) on `app.world_mut()`.
pub fn headless_app(scene: &Scene) -> bevy::app::App {
    use bevy::prelude::{MinimalPlugins, TransformPlugin};
    let mut app = bevy::app::App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin, crate::ShotcretePlugins))
        .insert_resource(crate::SimulationDrive::Manual);
    spawn_scene(app.world_mut(), scene);
    app.finish();
    app.cleanup();
    app.update();
    app
}
