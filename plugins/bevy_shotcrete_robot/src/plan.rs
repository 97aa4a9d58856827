//! The obstacles' poses planned ahead: every robot's links along its path, interval by interval, and the
//! scene's obstacles where they stand ([`bevy_shotcrete::surfaces::planned_obstacles`]).
//!
//! A robot's path is planned before the run, so the pose of each link is known for every
//! `collider_sync_s` interval: its colliders stand, through interval `n`, where the path puts them at the
//! interval's middle ([`interval_sample_s`]), and [`crate::drive::drive_robots`] moves Rapier's colliders
//! there too. The exact test is Rapier's shape cast of each collider at its planned pose
//! ([`PlannedShapes`]), asked only where a segment comes within the collider's pieces' boxes (those of
//! the reach boxes, cut from the collision shape's own box). When every obstacle is a robot's link or a
//! [`FixedObstacle`], [`plan_obstacles`] gives the plan, and the collision stage and the flight plan both
//! cast through it; otherwise (an app's own colliders, which may move in ways not known ahead) there is no
//! plan, and segments are ray cast through Rapier's query pipeline step by step.
//!
//! The plan is made when the obstacles are registered (robots and colliders spawned or removed): an app
//! that gives a spawned [`Robot`] another trajectory must respawn it for the plan to follow.

use std::collections::HashMap;
use std::sync::Arc;

use bevy::ecs::prelude::*;
use bevy::math::{DVec3, Vec3};
use bevy::transform::components::GlobalTransform;
use bevy_rapier3d::parry::math::Pose;
use bevy_rapier3d::parry::query::Ray;
use bevy_rapier3d::parry::shape::SharedShape;
use bevy_shotcrete::surfaces::obstacle::ObstacleSet;
use bevy_shotcrete::surfaces::planned_obstacles::{MoverPlan, PlacedPiece, PlannedCaster, PlannedObstacles};

use crate::drive::{ColliderLookup, Robot};
use crate::model::Isometry;

/// Marks a [`crate::SprayObstacle`] that never moves (the scene's obstacles): its pose can be planned.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FixedObstacle;

/// The most pieces a plan keeps (intervals times collider pieces, about 200 bytes each with the poses): a
/// longer path, or a finer `collider_sync_s`, is cast step by step instead.
pub const MAX_PLANNED_BOXES: usize = 1_000_000;

/// How many `collider_sync_s` intervals a robot's path spans: the last one, from just after the path's
/// end, holds the pose the robot stops in.
pub fn sync_intervals(robot: &Robot) -> u32 {
    let n = (robot.trajectory.end_time() / robot.collider_sync_s).floor();
    if n.is_finite() && n >= 0.0 { (n as u64 + 2).min(u32::MAX as u64) as u32 } else { 1 }
}

/// The interval of a robot's colliders for the step whose middle is at `t_mid_s`.
pub fn sync_interval(robot: &Robot, t_mid_s: f64) -> u32 {
    MoverPlan::interval_at(0.0, robot.collider_sync_s, sync_intervals(robot), t_mid_s)
}

/// The time along a robot's path its colliders stand at through interval `n`: the interval's middle.
pub fn interval_sample_s(robot: &Robot, n: u32) -> f64 {
    (n as f64 + 0.5) * robot.collider_sync_s
}

/// How a planned collider is cast.
enum CastShape {
    /// A cylinder along its local Y (Rapier's), solved in closed form: Rapier casts cylinders by GJK
    /// iterations, which cost ten times as much.
    Cylinder { half_height: f64, radius: f64 },
    /// Any other shape, by Rapier's own ray cast.
    Rapier(SharedShape),
}

/// The planned colliders' shapes and their poses, interval by interval.
struct PlannedShapes {
    /// By collider (over the movers in order): its shape, its mover and its place among the mover's.
    shapes: Vec<(CastShape, u32, u32)>,
    /// By mover: its colliders' poses, interval by interval.
    poses: Vec<(usize, Vec<Isometry>)>,
}

impl PlannedCaster for PlannedShapes {
    fn cast(&self, collider: u32, interval: u32, p0: DVec3, p1: DVec3) -> Option<(f64, DVec3)> {
        let (shape, mover, place) = self.shapes.get(collider as usize)?;
        let (count, poses) = &self.poses[*mover as usize];
        let pose = poses.get(interval as usize * count + *place as usize)?;
        let d = p1 - p0;
        if d.length_squared() == 0.0 {
            return None;
        }
        let (t, normal) = match shape {
            CastShape::Cylinder { half_height, radius } => {
                let inverse = pose.rotation.inverse();
                let (o, dl) = (inverse * (p0 - pose.translation), inverse * d);
                let (t, n) = cylinder_entry(o, dl, *half_height, *radius)?;
                (t, pose.rotation * n)
            }
            CastShape::Rapier(shape) => {
                let hit =
                    shape.cast_ray_and_get_normal(&pose_of(pose), &Ray::new(p0.as_vec3(), d.as_vec3()), 1.0, false)?;
                (hit.time_of_impact as f64, hit.normal.as_dvec3().try_normalize()?)
            }
        };
        // Leaving a collider the segment started inside: not an impact.
        if normal.dot(d) >= 0.0 {
            return None;
        }
        Some((t.clamp(0.0, 1.0), normal))
    }
}

/// Where the segment `o -> o + d` (fractions 0 to 1) enters the solid cylinder of half height `h` along
/// Y and radius `r`, with the outward normal there; `None` if it does not, or starts inside.
pub fn cylinder_entry(o: DVec3, d: DVec3, h: f64, r: f64) -> Option<(f64, DVec3)> {
    let (mut enter, mut leave, mut normal) = (f64::NEG_INFINITY, f64::INFINITY, DVec3::ZERO);
    // Between the caps.
    if d.y != 0.0 {
        let (a, b) = ((-h - o.y) / d.y, (h - o.y) / d.y);
        (enter, leave, normal) = if a < b { (a, b, DVec3::NEG_Y) } else { (b, a, DVec3::Y) };
    } else if o.y.abs() > h {
        return None;
    }
    // Inside the round wall.
    let a = d.x * d.x + d.z * d.z;
    let b = o.x * d.x + o.z * d.z;
    let c = o.x * o.x + o.z * o.z - r * r;
    if a == 0.0 {
        if c > 0.0 {
            return None;
        }
    } else {
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let root = disc.sqrt();
        let (t0, t1) = ((-b - root) / a, (-b + root) / a);
        if t0 > enter {
            enter = t0;
            let at = o + d * t0;
            normal = DVec3::new(at.x, 0.0, at.z) / r;
        }
        leave = leave.min(t1);
    }
    (enter <= leave && (0.0..=1.0).contains(&enter)).then_some((enter, normal))
}

/// The local box `lo..hi` at pose `at`.
fn piece_at(at: &Isometry, lo: DVec3, hi: DVec3) -> PlacedPiece {
    PlacedPiece { centre: at.transform_point(0.5 * (lo + hi)), rotation: at.rotation, half: 0.5 * (hi - lo) }
}

fn cast_shape(shape: &SharedShape) -> CastShape {
    match shape.as_cylinder() {
        Some(c) => CastShape::Cylinder { half_height: c.half_height as f64, radius: c.radius as f64 },
        None => CastShape::Rapier(shape.clone()),
    }
}

fn pose_of(iso: &Isometry) -> Pose {
    Pose::from_parts(iso.translation.as_vec3(), iso.rotation.as_quat())
}

/// A mover's plan under construction.
struct Mover {
    interval_s: f64,
    colliders: Vec<(u32, u32)>,
    pieces: Vec<PlacedPiece>,
    poses: Vec<Isometry>,
    shapes: Vec<CastShape>,
}

/// The plan of every obstacle, if every one is a robot's link or a [`FixedObstacle`] standing at an
/// unscaled pose (see the module docs); `None` otherwise, or when the plan would keep more than
/// [`MAX_PLANNED_BOXES`] boxes.
pub fn plan_obstacles<'a>(
    set: &ObstacleSet,
    lookup: &ColliderLookup,
    robots: impl Iterator<Item = &'a Robot>,
    fixed: &[(Entity, GlobalTransform)],
    shapes: &HashMap<Entity, SharedShape>,
) -> Option<PlannedObstacles> {
    let mut covered = 0usize;
    let mut movers: Vec<Mover> = Vec::new();
    let mut total = 0usize;
    let mut q = Vec::new();
    for robot in robots {
        let model = &robot.model;
        let intervals = sync_intervals(robot) as usize;
        // Each collider with its obstacle, its place in its link and its pieces in the URDF's shape frame.
        let mut place_in_link: HashMap<usize, usize> = HashMap::new();
        let mut colliders = Vec::new();
        for &(entity, link, local) in &robot.colliders {
            let c_index = {
                let next = place_in_link.entry(link).or_insert(0);
                *next += 1;
                *next - 1
            };
            let collision = model.links.get(link)?.collisions.get(c_index)?;
            let obstacle = *lookup.by_collider.get(&entity)?;
            let pieces = crate::drive::pieces(collision.shape.local_bounds());
            colliders.push((entity, link, local, collision.origin, pieces, obstacle));
        }
        if colliders.is_empty() {
            continue;
        }
        let per_interval: usize = colliders.iter().map(|c| c.4.len()).sum();
        total = total.saturating_add(per_interval.saturating_mul(intervals));
        if total > MAX_PLANNED_BOXES {
            return None;
        }
        let mut mover = Mover {
            interval_s: robot.collider_sync_s,
            colliders: colliders.iter().map(|c| (c.5, c.4.len() as u32)).collect(),
            pieces: Vec::with_capacity(per_interval * intervals),
            poses: Vec::with_capacity(colliders.len() * intervals),
            shapes: colliders.iter().map(|c| shapes.get(&c.0).map(cast_shape)).collect::<Option<_>>()?,
        };
        for n in 0..intervals {
            robot.trajectory.sample_into(interval_sample_s(robot, n as u32), &mut q);
            let links = crate::kinematics::link_poses(model, &q);
            for (_, link, local, origin, pieces, _) in &colliders {
                let at = robot.root.mul(&links[*link]);
                let placed = at.mul(origin);
                for &(lo, hi) in pieces {
                    mover.pieces.push(piece_at(&placed, lo, hi));
                }
                mover.poses.push(at.mul(local));
            }
        }
        covered += colliders.len();
        movers.push(mover);
    }
    // The obstacles that stand still: one mover, one interval, their boxes as Rapier has their shapes.
    let mut still = Mover {
        interval_s: f64::INFINITY,
        colliders: Vec::new(),
        pieces: Vec::new(),
        poses: Vec::new(),
        shapes: Vec::new(),
    };
    for (entity, global) in fixed {
        let (scale, rotation, translation) = global.to_scale_rotation_translation();
        if scale != Vec3::ONE {
            return None;
        }
        let Some(&obstacle) = lookup.by_collider.get(entity) else { continue };
        let shape = shapes.get(entity)?.clone();
        let local = shape.compute_local_aabb();
        let at = Isometry::new(translation.as_dvec3(), rotation.as_dquat());
        still.pieces.push(piece_at(&at, local.mins.as_dvec3(), local.maxs.as_dvec3()));
        still.colliders.push((obstacle, 1));
        still.poses.push(at);
        still.shapes.push(cast_shape(&shape));
        covered += 1;
    }
    if !still.colliders.is_empty() {
        movers.push(still);
    }
    // Every collider of every obstacle planned, or none.
    if covered != lookup.by_collider.len() || movers.is_empty() {
        return None;
    }
    let mut plans = Vec::new();
    let mut caster = PlannedShapes { shapes: Vec::new(), poses: Vec::new() };
    for (m, mover) in movers.into_iter().enumerate() {
        plans.push(MoverPlan::new(0.0, mover.interval_s, &mover.colliders, &mover.pieces).ok()?);
        let count = mover.shapes.len();
        caster.shapes.extend(mover.shapes.into_iter().enumerate().map(|(k, s)| (s, m as u32, k as u32)));
        caster.poses.push((count, mover.poses));
    }
    Some(PlannedObstacles::new(plans, Arc::new(caster), set.obstacles.len()))
}
