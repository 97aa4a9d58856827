//! Robot motion within the simulation step, and the obstacle table Rapier collision reads.
//!
//! In [`ShotcreteSystems::Prepare`] of every step:
//! 1. [`register_obstacles`] lists every [`SprayObstacle`] in [`ObstacleSet`] (a robot link with all its
//!    collision elements is one obstacle) and maps collider entities to them ([`ColliderLookup`]).
//! 2. [`drive_robots`] samples each robot's trajectory: the carried nozzle is put at its pose for the
//!    middle of this step (every step, so the spray follows the path exactly to within half a step), and
//!    every `collider_sync_s` the links' and colliders' transforms (local ones for the hierarchy, global
//!    ones straight from forward kinematics) and [`JointState`]s are set for the middle of the coming sync
//!    interval. With [`RapierSetup::Own`] it then runs [`RapierSyncSchedule`]: Rapier syncs the moved
//!    colliders and refreshes its query pipeline. Each
//!    collider's box is checked against its obstacle's reach box, which grows (and sends every particle
//!    back to testing) if a collider left it.

use std::collections::HashMap;
use std::sync::Arc;

use bevy::ecs::prelude::*;
use bevy::math::{DQuat, DVec3, Vec3};
use bevy::prelude::{ChildOf, Name};
use bevy::transform::components::{GlobalTransform, Transform};
use bevy_rapier3d::prelude::{Collider, RapierColliderHandle, ReadRapierContext};
use bevy_shotcrete::geometry::Aabb;
use bevy_shotcrete::material::SurfaceMaterial;
use bevy_shotcrete::obstacle::{Obstacle, ObstacleSet};
use bevy_shotcrete::{ShotcreteSchedule, ShotcreteSystems, SimulationClock, SimulationSettings};

use crate::kinematics::ToolChain;
use crate::model::{Isometry, JointKind, RobotModel};
use crate::path::JointTrajectory;
use crate::{RapierSetup, RapierSyncSchedule};

/// A robot: its model, where its root stands, and the trajectory it follows.
#[derive(Component, Clone, Debug)]
pub struct Robot {
    pub name: String,
    pub model: Arc<RobotModel>,
    /// World pose of the URDF root frame (the Z-up to Y-up turn included).
    pub root: Isometry,
    pub trajectory: JointTrajectory,
    /// The carried nozzle's chain and offset, and the nozzle entity.
    pub tool: Option<(ToolChain, Entity)>,
    /// Link entities, by link index.
    pub links: Vec<Entity>,
    /// Collider entities: the entity, its link and its pose in the link's frame.
    pub colliders: Vec<(Entity, usize, Isometry)>,
    pub collider_sync_s: f64,
    /// Simulated time of the next collider sync.
    pub next_sync_s: f64,
}

/// A link of a robot.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
pub struct RobotLink {
    pub robot: Entity,
    pub link: usize,
}

/// The state of the joint that moves a link (on the link's entity).
#[derive(Component, Clone, Debug, PartialEq)]
pub struct JointState {
    pub joint: usize,
    pub name: String,
    pub kind: JointKind,
    /// Radians or metres.
    pub position: f64,
    pub lower: f64,
    pub upper: f64,
}

/// A nozzle carried by a robot.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
pub struct ToolMount {
    pub robot: Entity,
}

/// Marks an entity whose Rapier colliders (on it, or on its children) particles strike. All of them
/// together are one obstacle in the report.
#[derive(Component, Clone, Debug, PartialEq)]
pub struct SprayObstacle {
    /// How particles rebound off it (density is not used).
    pub material: SurfaceMaterial,
    /// A box it stays inside for the whole run, if known (a robot link's swept volume). Otherwise it is
    /// found from Rapier's collider boxes.
    pub reach: Option<Aabb>,
}

/// Collider entity to obstacle index, rebuilt when obstacles come or go.
#[derive(Resource, Clone, Debug, Default)]
pub struct ColliderLookup {
    pub by_collider: HashMap<Entity, u32>,
    /// The obstacle entities, by index.
    pub owners: Vec<Entity>,
}

/// A box grown by `pad` on every side.
pub fn padded(b: Aabb, pad: f64) -> Aabb {
    Aabb { min: b.min - DVec3::splat(pad), max: b.max + DVec3::splat(pad) }
}

pub fn union(a: Aabb, b: Aabb) -> Aabb {
    Aabb { min: a.min.min(b.min), max: a.max.max(b.max) }
}

/// How much a reach box grows beyond a collider box that left it.
const REACH_PAD_M: f64 = 0.05;

/// Lists the obstacles when [`SprayObstacle`]s or colliders come or go, keeping the tallies of those that
/// stay.
#[allow(clippy::type_complexity)]
pub fn register_obstacles(
    mut set: ResMut<ObstacleSet>,
    mut lookup: ResMut<ColliderLookup>,
    added: Query<(), Or<(Added<SprayObstacle>, Added<Collider>)>>,
    mut removed: RemovedComponents<SprayObstacle>,
    mut removed_colliders: RemovedComponents<Collider>,
    obstacles: Query<(Entity, &SprayObstacle, Option<&Name>, Option<&RobotLink>)>,
    colliders: Query<(Entity, Option<&ChildOf>), With<Collider>>,
    robots: Query<&Robot>,
) {
    let any_removed = removed.read().count() + removed_colliders.read().count() > 0;
    if added.is_empty() && !any_removed {
        return;
    }
    let mut old: HashMap<Entity, Obstacle> = set.obstacles.drain(..).map(|o| (o.entity, o)).collect();
    let old_reach: HashMap<Entity, Aabb> = lookup.owners.iter().copied().zip(set.reach.iter().copied()).collect();
    let mut list: Vec<_> = obstacles.iter().collect();
    // Scene obstacles first, then each robot's links in URDF order.
    list.sort_by_key(|(e, _, _, link)| (link.map(|l| (l.robot, l.link)), *e));
    lookup.owners.clear();
    lookup.by_collider.clear();
    let mut reach = Vec::new();
    for (entity, obstacle, name, link) in &list {
        let (robot, name) = match link.and_then(|l| robots.get(l.robot).ok().map(|r| (r, l.link))) {
            Some((r, k)) => (Some(r.name.clone()), r.model.links[k].name.clone()),
            None => {
                (None, name.map(|n| n.as_str().to_owned()).unwrap_or_else(|| format!("obstacle{}", entity.index())))
            }
        };
        let tally = old.remove(entity).map(|o| o.tally).unwrap_or_default();
        lookup.owners.push(*entity);
        // A reach box not known yet starts empty (inverted) and is grown from Rapier's collider boxes.
        let empty = Aabb { min: DVec3::INFINITY, max: DVec3::NEG_INFINITY };
        reach.push(old_reach.get(entity).copied().or(obstacle.reach).unwrap_or(empty));
        set.obstacles.push(Obstacle { entity: *entity, name, robot, material: obstacle.material.clone(), tally });
    }
    let index: HashMap<Entity, u32> = lookup.owners.iter().enumerate().map(|(k, &e)| (e, k as u32)).collect();
    for (collider, parent) in &colliders {
        let owner = index.get(&collider).or_else(|| parent.and_then(|p| index.get(&p.parent())));
        if let Some(&k) = owner {
            lookup.by_collider.insert(collider, k);
        }
    }
    set.reach = reach;
}

/// Moves every robot to its trajectory's pose for this step (see the module docs).
pub fn drive_robots(world: &mut World) {
    let t = world.resource::<SimulationClock>().time_s;
    let dt = world.resource::<SimulationSettings>().dt_s;
    let mut writes: Vec<(Entity, Transform, Option<GlobalTransform>)> = Vec::new();
    let mut joint_states: Vec<(Entity, f64)> = Vec::new();
    let mut synced = false;
    let mut q = Vec::new();
    let mut robots = world.query::<&mut Robot>();
    for mut robot in robots.iter_mut(world) {
        let robot = &mut *robot;
        if let Some((tool, nozzle)) = &robot.tool {
            robot.trajectory.sample_into(t + 0.5 * dt, &mut q);
            let pose = robot.root.mul(&tool.nozzle_pose(&robot.model, &q));
            // The tool frame sprays along its +Z, a `Nozzle` along its local -Z: turn half about X.
            let rotation = pose.rotation * DQuat::from_rotation_x(std::f64::consts::PI);
            let transform =
                Transform { translation: pose.translation.as_vec3(), rotation: rotation.as_quat(), scale: Vec3::ONE };
            writes.push((*nozzle, transform, Some(GlobalTransform::from(transform))));
        }
        // Half a step of slack: the clock accumulates rounding.
        if t + 0.5 * dt < robot.next_sync_s {
            continue;
        }
        let interval = robot.collider_sync_s;
        robot.trajectory.sample_into(t + 0.5 * interval, &mut q);
        // Local transforms for the hierarchy, and global ones straight from forward kinematics (so they
        // are right whether or not transform propagation runs before Rapier reads them).
        let poses = crate::kinematics::link_poses(&robot.model, &q);
        let to_transform = |iso: &Isometry| Transform {
            translation: iso.translation.as_vec3(),
            rotation: iso.rotation.as_quat(),
            scale: Vec3::ONE,
        };
        for (k, joint) in robot.model.joints.iter().enumerate() {
            let world_pose = robot.root.mul(&poses[joint.child]);
            writes.push((
                robot.links[joint.child],
                to_transform(&joint.transform(q[k])),
                Some(GlobalTransform::from(to_transform(&world_pose))),
            ));
            if joint.kind.is_movable() {
                joint_states.push((robot.links[joint.child], q[k]));
            }
        }
        for &(entity, link, local) in &robot.colliders {
            let world_pose = robot.root.mul(&poses[link]).mul(&local);
            writes.push((entity, to_transform(&local), Some(GlobalTransform::from(to_transform(&world_pose)))));
        }
        // A robot that has finished its path holds still: no more syncs.
        robot.next_sync_s = if t > robot.trajectory.end_time() + interval { f64::INFINITY } else { t + interval };
        synced = true;
    }
    for (entity, transform, global) in writes {
        if let Some(mut tr) = world.get_mut::<Transform>(entity) {
            *tr = transform;
        }
        if let Some(g) = global
            && let Some(mut gt) = world.get_mut::<GlobalTransform>(entity)
        {
            *gt = g;
        }
    }
    for (entity, position) in joint_states {
        if let Some(mut js) = world.get_mut::<JointState>(entity) {
            js.position = position;
        }
    }
    let own = world.get_resource::<RapierSetup>().copied().unwrap_or_default() == RapierSetup::Own;
    let first = !world.resource::<RapierSynced>().0;
    if own && (synced || first) {
        // Twice the first time: colliders spawned since the last run are created in the first pass.
        for _ in 0..if first { 2 } else { 1 } {
            let _ = world.try_run_schedule(RapierSyncSchedule);
        }
        world.resource_mut::<RapierSynced>().0 = true;
    }
    if synced || first || !own {
        let _ = world.run_system_cached(grow_reach);
    }
}

/// Whether Rapier has run once since the robot plugins started.
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct RapierSynced(pub bool);

/// Grows an obstacle's reach box when one of its colliders (as Rapier has it now) is not inside.
fn grow_reach(
    rapier: ReadRapierContext,
    lookup: Res<ColliderLookup>,
    mut set: ResMut<ObstacleSet>,
    handles: Query<(Entity, &RapierColliderHandle)>,
) {
    let Ok(ctx) = rapier.single() else { return };
    let mut grown: Vec<(usize, Aabb)> = Vec::new();
    for (entity, handle) in &handles {
        let Some(&k) = lookup.by_collider.get(&entity) else { continue };
        let Some(collider) = ctx.colliders.colliders.get(handle.0) else { continue };
        let b = collider.compute_aabb();
        let b = Aabb {
            min: DVec3::new(b.mins.x as f64, b.mins.y as f64, b.mins.z as f64),
            max: DVec3::new(b.maxs.x as f64, b.maxs.y as f64, b.maxs.z as f64),
        };
        let Some(current) = set.reach.get(k as usize) else { continue };
        if !(current.contains(b.min) && current.contains(b.max)) {
            let base = grown.iter().rev().find(|(g, _)| *g == k as usize).map_or(*current, |(_, b)| *b);
            let next =
                if base.min.x > base.max.x { padded(b, REACH_PAD_M) } else { union(base, padded(b, REACH_PAD_M)) };
            grown.push((k as usize, next));
        }
    }
    if !grown.is_empty() {
        for (k, b) in grown {
            set.reach[k] = b;
        }
    }
}

/// Robot motion and the obstacle table, in [`ShotcreteSystems::Prepare`]; Rapier itself under
/// [`RapierSetup::Own`].
pub struct RobotMotionPlugin {
    pub rapier: RapierSetup,
}

impl bevy::app::Plugin for RobotMotionPlugin {
    fn build(&self, app: &mut bevy::app::App) {
        crate::insert_setup(app, self.rapier);
        if self.rapier == RapierSetup::Own {
            use bevy_rapier3d::prelude::{NoUserData, RapierPhysicsPlugin, TimestepMode};
            app.add_plugins(RapierPhysicsPlugin::<NoUserData>::default().in_schedule(RapierSyncSchedule))
                // Only kinematic and fixed colliders: a fixed step keeps Rapier's velocity estimates finite
                // when the app's clock does not advance between runs.
                .insert_resource(TimestepMode::Fixed { dt: 1.0 / 60.0, substeps: 1 });
        }
        app.init_resource::<ColliderLookup>().init_resource::<RapierSynced>().add_systems(
            ShotcreteSchedule,
            (register_obstacles, drive_robots)
                .chain()
                .in_set(ShotcreteSystems::Prepare)
                .before(bevy_shotcrete::surface::sync_surfaces),
        );
    }
}
