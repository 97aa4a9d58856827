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
use bevy_shotcrete::physics::geometry::Aabb;
use bevy_shotcrete::physics::material::SurfaceMaterial;
use bevy_shotcrete::stages::emit::NozzleVelocity;
use bevy_shotcrete::surfaces::obstacle::{Obstacle, ObstacleSet};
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
    /// The `collider_sync_s` interval the colliders were last put in ([`crate::plan::sync_interval`]).
    pub synced_interval: Option<u32>,
    /// Until when the links' reach boxes hold (see [`REACH_WINDOW_S`]).
    pub reach_until_s: f64,
    /// A box the links stay inside along the whole trajectory.
    pub lifetime_reach: Option<Aabb>,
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

/// A free nozzle following a toolpath file (scene `nozzles[..].toolpath`): put at the path's pose for
/// the middle of every step, as a carried nozzle is.
#[derive(Component, Clone, Debug, PartialEq)]
#[require(NozzleVelocity)]
pub struct FollowedToolpath(pub Arc<bevy_shotcrete::scene::toolpath::Toolpath>);

/// Moves every [`FollowedToolpath`] nozzle to its pose for the middle of this step, and sets its
/// [`NozzleVelocity`].
pub fn follow_toolpaths(
    clock: Res<SimulationClock>,
    settings: Res<SimulationSettings>,
    mut nozzles: Query<(&FollowedToolpath, &mut Transform, &mut GlobalTransform, &mut NozzleVelocity)>,
) {
    let t = clock.time_s + 0.5 * settings.dt_s;
    let dt = settings.dt_s;
    for (path, mut transform, mut global, mut velocity) in &mut nozzles {
        let (position, direction) = path.0.pose_at(t);
        // The tip's velocity over the step, from the path's poses at its ends.
        velocity.0 = (path.0.pose_at(t + 0.5 * dt).0 - path.0.pose_at(t - 0.5 * dt).0) / dt;
        // A `Nozzle` sprays along its local -Z.
        let rotation = DQuat::from_rotation_arc(DVec3::NEG_Z, direction);
        *transform = Transform { translation: position.as_vec3(), rotation: rotation.as_quat(), scale: Vec3::ONE };
        *global = GlobalTransform::from(*transform);
    }
}

/// Sets a nozzle's [`NozzleVelocity`], adding the component the first time.
fn set_nozzle_velocity(world: &mut World, entity: Entity, velocity: DVec3) {
    match world.get_mut::<NozzleVelocity>(entity) {
        Some(mut v) => v.0 = velocity,
        None => {
            if let Ok(mut e) = world.get_entity_mut(entity) {
                e.insert(NozzleVelocity(velocity));
            }
        }
    }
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
    /// Each obstacle's reach boxes (pieces of its colliders, swept), by index; their concatenation is
    /// [`ObstacleSet::reach`].
    pub reach: Vec<Vec<Aabb>>,
}

impl ColliderLookup {
    /// Writes the concatenated reach boxes into the set.
    pub fn publish_reach(&self, set: &mut ObstacleSet) {
        set.reach = self.reach.iter().flatten().copied().collect();
    }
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

/// A moving robot's links get reach boxes swept over this much simulated time ahead, renewed when it has
/// passed. Renewal sends every airborne particle back to testing once; a box swept over the whole path
/// instead would cover most of a boom's workspace and have particles there tested every step.
pub const REACH_WINDOW_S: f64 = 0.1;

/// Longest side of the pieces a collision shape's box is cut into for reach boxes: a long diagonal link
/// (a boom) is covered by several small boxes instead of one that holds much of the workspace.
pub const REACH_PIECE_M: f64 = 0.4;

/// A local box cut into pieces of at most [`REACH_PIECE_M`] (at most 16) along its longest side.
pub(crate) fn pieces((min, max): (DVec3, DVec3)) -> Vec<(DVec3, DVec3)> {
    let size = max - min;
    let axis = if size.x >= size.y && size.x >= size.z {
        0
    } else if size.y >= size.z {
        1
    } else {
        2
    };
    let n = ((size[axis] / REACH_PIECE_M).ceil() as usize).clamp(1, 16);
    (0..n)
        .map(|k| {
            let (mut lo, mut hi) = (min, max);
            lo[axis] = min[axis] + size[axis] * k as f64 / n as f64;
            hi[axis] = min[axis] + size[axis] * (k + 1) as f64 / n as f64;
            (lo, hi)
        })
        .collect()
}

/// Reach boxes of each link (by link index; empty without collision geometry) over the joint positions
/// the trajectory passes through between `from` and `to`, sampled every `every` seconds: each piece of each
/// collision shape swept over the samples and grown by `pad`.
pub fn swept_link_boxes(robot: &Robot, from: f64, to: f64, every: f64, pad: f64) -> Vec<Vec<Aabb>> {
    let model = &robot.model;
    let samples = (((to - from) / every).ceil() as usize).clamp(1, 200_000);
    let cut: Vec<Vec<Vec<(DVec3, DVec3)>>> =
        model.links.iter().map(|l| l.collisions.iter().map(|c| pieces(c.shape.local_bounds())).collect()).collect();
    let mut reach: Vec<Vec<Option<Aabb>>> = cut.iter().map(|l| vec![None; l.iter().map(Vec::len).sum()]).collect();
    let mut q = Vec::new();
    for s in 0..=samples {
        robot.trajectory.sample_into(from + (to - from) * s as f64 / samples as f64, &mut q);
        let poses = crate::kinematics::link_poses(model, &q);
        for (k, link) in model.links.iter().enumerate() {
            let mut slot = 0;
            for (c, parts) in link.collisions.iter().zip(&cut[k]) {
                let pose = robot.root.mul(&poses[k]).mul(&c.origin);
                for part in parts {
                    let (min, max) = crate::model::placed_bounds(&pose, *part);
                    let b = Aabb { min, max };
                    reach[k][slot] = Some(reach[k][slot].map_or(b, |r| union(r, b)));
                    slot += 1;
                }
            }
        }
    }
    reach.into_iter().map(|l| l.into_iter().flatten().map(|b| padded(b, pad)).collect()).collect()
}

/// Lists the obstacles when [`SprayObstacle`]s or colliders come or go, keeping the tallies of those that
/// stay.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
pub fn register_obstacles(
    mut set: ResMut<ObstacleSet>,
    mut lookup: ResMut<ColliderLookup>,
    added: Query<(), Or<(Added<SprayObstacle>, Added<Collider>)>>,
    mut removed: RemovedComponents<SprayObstacle>,
    mut removed_colliders: RemovedComponents<Collider>,
    obstacles: Query<(Entity, &SprayObstacle, Option<&Name>, Option<&RobotLink>)>,
    colliders: Query<(Entity, Option<&ChildOf>, &Collider)>,
    fixed: Query<(Entity, &GlobalTransform), (With<crate::plan::FixedObstacle>, With<Collider>)>,
    robots: Query<&Robot>,
) {
    let any_removed = removed.read().count() + removed_colliders.read().count() > 0;
    if added.is_empty() && !any_removed {
        return;
    }
    let mut old: HashMap<Entity, Obstacle> = set.obstacles.drain(..).map(|o| (o.entity, o)).collect();
    let lookup = &mut *lookup;
    let mut old_reach: HashMap<Entity, Vec<Aabb>> = lookup.owners.drain(..).zip(lookup.reach.drain(..)).collect();
    let mut list: Vec<_> = obstacles.iter().collect();
    // Scene obstacles first, then each robot's links in URDF order.
    list.sort_by_key(|(e, _, _, link)| (link.map(|l| (l.robot, l.link)), *e));
    lookup.by_collider.clear();
    // Known only if every obstacle's is.
    let mut lifetime: Option<Option<Aabb>> = None;
    for (entity, obstacle, name, link) in &list {
        let own = match link.and_then(|l| robots.get(l.robot).ok()) {
            Some(r) => r.lifetime_reach,
            None => obstacle.reach,
        };
        lifetime = Some(match (lifetime, own) {
            (None, b) => b,
            (Some(Some(a)), Some(b)) => Some(union(a, b)),
            _ => None,
        });
        let (robot, name) = match link.and_then(|l| robots.get(l.robot).ok().map(|r| (r, l.link))) {
            Some((r, k)) => (Some(r.name.clone()), r.model.links[k].name.clone()),
            None => {
                (None, name.map(|n| n.as_str().to_owned()).unwrap_or_else(|| format!("obstacle{}", entity.index())))
            }
        };
        let tally = old.remove(entity).map(|o| o.tally).unwrap_or_default();
        lookup.owners.push(*entity);
        // Reach not known yet starts empty, to be set as a robot moves or grown from Rapier's collider boxes.
        let reach = old_reach.remove(entity).unwrap_or_else(|| obstacle.reach.into_iter().collect());
        lookup.reach.push(reach);
        set.obstacles.push(Obstacle { entity: *entity, name, robot, material: obstacle.material.clone(), tally });
    }
    let index: HashMap<Entity, u32> = lookup.owners.iter().enumerate().map(|(k, &e)| (e, k as u32)).collect();
    let mut shapes = HashMap::new();
    for (collider, parent, shape) in &colliders {
        let owner = index.get(&collider).or_else(|| parent.and_then(|p| index.get(&p.parent())));
        if let Some(&k) = owner {
            lookup.by_collider.insert(collider, k);
            shapes.insert(collider, shape.raw.clone());
        }
    }
    lookup.publish_reach(&mut set);
    set.lifetime_reach = lifetime.flatten();
    let fixed: Vec<(Entity, GlobalTransform)> = fixed.iter().map(|(e, g)| (e, *g)).collect();
    set.planned = crate::plan::plan_obstacles(&set, lookup, robots.iter(), &fixed, &shapes).map(Arc::new);
}

/// Moves every robot to its trajectory's pose for this step (see the module docs).
pub fn drive_robots(world: &mut World, robots: &mut QueryState<&mut Robot>) {
    let t = world.resource::<SimulationClock>().time_s;
    let dt = world.resource::<SimulationSettings>().dt_s;
    let mut writes: Vec<(Entity, Transform, Option<GlobalTransform>)> = Vec::new();
    let mut velocities: Vec<(Entity, DVec3)> = Vec::new();
    let mut joint_states: Vec<(Entity, f64)> = Vec::new();
    let mut synced = false;
    let mut reach_updates: Vec<(Entity, Vec<Aabb>)> = Vec::new();
    let mut q = Vec::new();
    let planned = world.resource::<ObstacleSet>().planned.clone();
    let owners: HashMap<Entity, usize> = if planned.is_some() {
        world.resource::<ColliderLookup>().owners.iter().enumerate().map(|(k, &e)| (e, k)).collect()
    } else {
        HashMap::new()
    };
    // The query's state is kept between steps (building it costs more than a step without robots).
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
            // The tip's velocity over the step, from its poses at the step's ends (the emission adds it).
            robot.trajectory.sample_into(t, &mut q);
            let from = robot.root.mul(&tool.nozzle_pose(&robot.model, &q)).translation;
            robot.trajectory.sample_into(t + dt, &mut q);
            let to = robot.root.mul(&tool.nozzle_pose(&robot.model, &q)).translation;
            velocities.push((*nozzle, (to - from) / dt));
        }
        // Half a step of slack: the clock accumulates rounding.
        let interval = robot.collider_sync_s;
        if t + 0.5 * dt >= robot.reach_until_s {
            match &planned {
                // The steps until the renewal (a step after the window's end at the latest), exactly.
                Some(plan) => {
                    let boxes = plan.boxes_during(t, t + REACH_WINDOW_S + 2.0 * dt);
                    for &entity in &robot.links {
                        let Some(k) = owners.get(&entity) else { continue };
                        reach_updates.push((entity, boxes[*k].clone()));
                    }
                }
                None => {
                    // The colliders of the coming window are synced for the middle of their interval:
                    // sample a little beyond it, finer than the syncs.
                    let to = t + REACH_WINDOW_S + 1.5 * interval;
                    let boxes = swept_link_boxes(robot, t, to, 0.5 * interval.min(REACH_WINDOW_S), 0.02);
                    for (k, b) in boxes.into_iter().enumerate() {
                        if !b.is_empty() {
                            reach_updates.push((robot.links[k], b));
                        }
                    }
                }
            }
            let done = t > robot.trajectory.end_time() + interval;
            robot.reach_until_s = if done { f64::INFINITY } else { t + REACH_WINDOW_S };
        }
        // The colliders stand, through each interval, where the path puts them at its middle (as the plan
        // has them); a robot that has finished its path holds still in the last.
        let n = crate::plan::sync_interval(robot, t + 0.5 * dt);
        if robot.synced_interval == Some(n) {
            continue;
        }
        robot.trajectory.sample_into(crate::plan::interval_sample_s(robot, n), &mut q);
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
        robot.synced_interval = Some(n);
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
    for (entity, velocity) in velocities {
        set_nozzle_velocity(world, entity, velocity);
    }
    for (entity, position) in joint_states {
        if let Some(mut js) = world.get_mut::<JointState>(entity) {
            js.position = position;
        }
    }
    if !reach_updates.is_empty() {
        world.resource_scope(|world, mut lookup: Mut<ColliderLookup>| {
            for (e, boxes) in reach_updates {
                if let Some(k) = lookup.owners.iter().position(|&o| o == e) {
                    lookup.reach[k] = boxes;
                }
            }
            lookup.publish_reach(&mut world.resource_mut::<ObstacleSet>());
        });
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

/// Adds a reach box for a collider (as Rapier has it now) that is not inside its obstacle's reach boxes,
/// a safety net: the boxes are swept from the same trajectory the colliders follow.
fn grow_reach(
    rapier: ReadRapierContext,
    mut lookup: ResMut<ColliderLookup>,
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
        let Some(boxes) = lookup.reach.get(k as usize) else { continue };
        // Inside the box around the obstacle's pieces (pieces cut one collider, so not inside any one).
        let around = boxes.iter().copied().reduce(union);
        if !around.is_some_and(|a| a.contains(b.min) && a.contains(b.max)) {
            grown.push((k as usize, padded(b, REACH_PAD_M)));
        }
    }
    if grown.is_empty() {
        return;
    }
    for (k, b) in grown {
        lookup.reach[k].push(b);
        if let Some(life) = set.lifetime_reach
            && !(life.contains(b.min) && life.contains(b.max))
        {
            set.lifetime_reach = Some(union(life, b));
        }
    }
    lookup.publish_reach(&mut set);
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
                .edit_schedule(RapierSyncSchedule, |s| {
                    s.set_executor(bevy::ecs::schedule::SingleThreadedExecutor::new());
                })
                // Only kinematic and fixed colliders: a fixed step keeps Rapier's velocity estimates finite
                // when the app's clock does not advance between runs.
                .insert_resource(TimestepMode::Fixed { dt: 1.0 / 60.0, substeps: 1 });
        }
        app.init_resource::<ColliderLookup>().init_resource::<RapierSynced>().add_systems(
            ShotcreteSchedule,
            (register_obstacles, drive_robots, follow_toolpaths)
                .chain()
                .in_set(ShotcreteSystems::Prepare)
                .before(bevy_shotcrete::stages::prepare::sync_surfaces),
        );
    }
}
