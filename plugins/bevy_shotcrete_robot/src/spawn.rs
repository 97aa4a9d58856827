//! A scene's robots and obstacles as entities.
//!
//! For each robot: a root entity at the robot's base (the URDF's Z-up turned to Y-up there), one entity per
//! link in a `ChildOf` hierarchy under it whose `Transform` is the parent joint's transform at the current
//! joint position (so forward kinematics flows through Bevy's transform propagation), a [`JointState`] on
//! each link moved by a joint, and one child entity per collision element carrying its Rapier `Collider`.
//! A link with collision geometry is one [`SprayObstacle`] with the robot's material and its swept reach.
//! The scene's obstacles are single entities with a collider. The carried nozzle gets a [`ToolMount`].

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use bevy::ecs::prelude::*;
use bevy::math::{DQuat, DVec3, Vec3};
use bevy::prelude::{ChildOf, Name};
use bevy::transform::components::{GlobalTransform, Transform};
use bevy_rapier3d::prelude::Collider;
use bevy_shotcrete::export::{ClampedJoint, RobotReport, RobotReports, RobotTrajectories, TrajectoryRecord};
use bevy_shotcrete::physics::geometry::Aabb;
use bevy_shotcrete::scene::robots::{ObstacleShape, RobotPath, RobotSpec};
use bevy_shotcrete::scene::toolpath::read_toolpath;
use bevy_shotcrete::scene::{Scene, SpawnedScene};

use crate::RobotError;
use crate::drive::{FollowedToolpath, JointState, Robot, RobotLink, SprayObstacle, ToolMount, padded};
use crate::kinematics::{IkTolerance, ToolChain, link_poses, z_up_to_y_up};
use crate::model::{CollisionShape, Isometry, JointKind, RobotModel, placed_bounds};
use crate::path::{JointTrajectory, NozzleTarget, PlannedPath, raster_targets, solve_targets};

/// The most poses inverse kinematics solves along one toolpath.
const MAX_TOOLPATH_POSES: f64 = 5e6;

/// Margin around a link's swept volume.
const REACH_MARGIN_M: f64 = 0.05;

fn transform_of(iso: &Isometry) -> Transform {
    Transform { translation: iso.translation.as_vec3(), rotation: iso.rotation.as_quat(), scale: Vec3::ONE }
}

/// The shape of a collider this crate spawned, in the collider entity's frame (cylinders along Y, as
/// Rapier's): what the render feature draws.
#[derive(Component, Clone, Debug, PartialEq)]
pub enum ColliderGeometry {
    Box {
        half: Vec3,
    },
    Cylinder {
        radius: f32,
        half_height: f32,
    },
    /// Along Z.
    Capsule {
        radius: f32,
        half_height: f32,
    },
    Sphere {
        radius: f32,
    },
    Mesh {
        vertices: Vec<Vec3>,
        triangles: Vec<[u32; 3]>,
    },
}

impl ColliderGeometry {
    pub fn of(shape: &CollisionShape) -> Self {
        let f = |x: f64| x as f32;
        match shape {
            CollisionShape::Box { size } => ColliderGeometry::Box { half: (0.5 * *size).as_vec3() },
            CollisionShape::Cylinder { radius, length } => {
                ColliderGeometry::Cylinder { radius: f(*radius), half_height: f(0.5 * length) }
            }
            CollisionShape::Capsule { radius, length } => {
                ColliderGeometry::Capsule { radius: f(*radius), half_height: f(0.5 * length) }
            }
            CollisionShape::Sphere { radius } => ColliderGeometry::Sphere { radius: f(*radius) },
            CollisionShape::Mesh { vertices, triangles, .. } => ColliderGeometry::Mesh {
                vertices: vertices.iter().map(|v| v.as_vec3()).collect(),
                triangles: triangles.clone(),
            },
        }
    }
}

/// A Rapier collider for a URDF collision shape, and the rotation to apply after the element's origin
/// (Rapier's cylinders run along Y, URDF's along Z).
pub fn collider_for(shape: &CollisionShape) -> Result<(Collider, DQuat), String> {
    let f = |x: f64| x as f32;
    Ok(match shape {
        CollisionShape::Box { size } => {
            (Collider::cuboid(f(size.x / 2.0), f(size.y / 2.0), f(size.z / 2.0)), DQuat::IDENTITY)
        }
        CollisionShape::Cylinder { radius, length } => {
            (Collider::cylinder(f(length / 2.0), f(*radius)), DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2))
        }
        CollisionShape::Capsule { radius, length } => {
            (Collider::capsule_z(f(length / 2.0), f(*radius)), DQuat::IDENTITY)
        }
        CollisionShape::Sphere { radius } => (Collider::ball(f(*radius)), DQuat::IDENTITY),
        CollisionShape::Mesh { vertices, triangles, .. } => {
            let v = vertices.iter().map(|p| p.as_vec3()).collect();
            (Collider::trimesh(v, triangles.clone()).map_err(|e| format!("{e:?}"))?, DQuat::IDENTITY)
        }
    })
}

/// Joint positions from a name map, checked against the model: unknown, fixed and mimic joints and
/// positions outside the limits are errors naming `field[joint]`. Mimic joints are then set from theirs.
fn joint_vector(
    model: &RobotModel,
    base: &[f64],
    named: &BTreeMap<String, f64>,
    field: &str,
) -> Result<Vec<f64>, RobotError> {
    let mut q = base.to_vec();
    for (name, &value) in named {
        let f = format!("{field}[\"{name}\"]");
        let Some(j) = model.joint(name) else {
            return Err(RobotError::scene(f, format!("no such joint (movable joints: {})", model.joint_names())));
        };
        let joint = &model.joints[j];
        if joint.kind == JointKind::Fixed {
            return Err(RobotError::scene(f, "is a fixed joint".to_owned()));
        }
        if let Some(m) = joint.mimic {
            return Err(RobotError::scene(
                f,
                format!("follows joint \"{}\" (URDF <mimic>): set that one", model.joints[m.joint].name),
            ));
        }
        if !joint.within_limits(value) {
            return Err(RobotError::scene(
                f,
                format!("{value} is outside the joint's limits [{}, {}]", joint.lower, joint.upper),
            ));
        }
        q[j] = value;
    }
    model.apply_mimics(&mut q);
    if let Some(message) = model.mimic_outside_limits(&q) {
        return Err(RobotError::scene(field, message));
    }
    Ok(q)
}

/// The start of joints the scene does not name: 0 moved into the joint's limits. Returns the positions
/// and the joints that had to move.
fn default_joints(model: &RobotModel, named: &BTreeMap<String, f64>) -> (Vec<f64>, Vec<ClampedJoint>) {
    // 0 moved into each joint's limits, and into the range that keeps the joints mimicking it in theirs.
    let mut q = vec![0.0; model.joints.len()];
    crate::kinematics::clamp_to_limits(model, &mut q);
    let mut moved = Vec::new();
    for (k, joint) in model.joints.iter().enumerate() {
        if !joint.is_actuated() || named.contains_key(&joint.name) {
            q[k] = 0.0;
        } else if q[k] != 0.0 {
            moved.push(ClampedJoint { joint: joint.name.clone(), position: q[k] });
        }
    }
    (q, moved)
}

/// Whether `text` matches `pattern`, where `*` stands for any run of characters and `?` for one.
pub fn wildcard_match(pattern: &str, text: &str) -> bool {
    let (p, t): (Vec<char>, Vec<char>) = (pattern.chars().collect(), text.chars().collect());
    let (mut i, mut k) = (0, 0);
    // Where the last `*` was, and the text position it stood for up to.
    let mut star: Option<(usize, usize)> = None;
    while k < t.len() {
        if i < p.len() && p[i] == '*' {
            star = Some((i, k));
            i += 1;
        } else if i < p.len() && (p[i] == '?' || p[i] == t[k]) {
            i += 1;
            k += 1;
        } else if let Some((si, sk)) = star {
            i = si + 1;
            k = sk + 1;
            star = Some((si, sk + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

/// Removes the collision elements the scene's patterns name (see `RobotSpec::exclude_collision`) and
/// returns them as `link/element`. A pattern that matches nothing is an error.
fn exclude_collisions(model: &mut RobotModel, patterns: &[String], field: &str) -> Result<Vec<String>, RobotError> {
    let mut used = vec![false; patterns.len()];
    let mut excluded = Vec::new();
    for link in &mut model.links {
        let name = link.name.clone();
        let mut k = 0;
        link.collisions.retain(|c| {
            let element = c.name.clone().unwrap_or_else(|| k.to_string());
            let (by_name, by_index) = (format!("{name}/{element}"), format!("{name}/{k}"));
            k += 1;
            let mut hit = false;
            for (p, used) in patterns.iter().zip(&mut used) {
                if wildcard_match(p, &name) || wildcard_match(p, &by_name) || wildcard_match(p, &by_index) {
                    *used = true;
                    hit = true;
                }
            }
            if hit {
                excluded.push(by_name);
            }
            !hit
        });
    }
    if let Some(k) = used.iter().position(|u| !u) {
        return Err(RobotError::scene(
            format!("{field}[{k}]"),
            format!(
                "\"{}\" matches no link or collision element with geometry (links: {})",
                patterns[k],
                model.link_names()
            ),
        ));
    }
    Ok(excluded)
}

/// The world pose of a robot's URDF root.
pub fn root_pose(spec: &RobotSpec) -> Isometry {
    Isometry::new(DVec3::from(spec.base.translation), spec.base.rotation() * z_up_to_y_up())
}

/// A robot loaded and planned, before it is spawned.
pub struct PlannedRobot {
    /// The model as spawned: collision elements the scene excludes are gone.
    pub model: Arc<RobotModel>,
    pub root: Isometry,
    pub initial: Vec<f64>,
    pub tool: Option<ToolChain>,
    pub plan: PlannedPath,
    /// Joints not named in `initial_joints` that start at a limit rather than at 0.
    pub clamped: Vec<ClampedJoint>,
    /// The excluded collision elements, as `link/element`.
    pub excluded: Vec<String>,
    /// Wall-clock time of planning the path (inverse kinematics, reading path files), seconds; loading
    /// the URDF and its meshes is not counted.
    pub planning_time_s: f64,
}

/// Loads a robot's URDF (relative to `scene_dir`) and plans its path.
pub fn plan_robot(scene: &Scene, index: usize, scene_dir: &Path) -> Result<PlannedRobot, RobotError> {
    let spec = &scene.robots[index];
    let field = format!("robots[{index}]");
    let urdf = Path::new(&spec.urdf);
    let urdf = if urdf.is_absolute() { urdf.to_owned() } else { scene_dir.join(urdf) };
    let mut model = RobotModel::load(&urdf)?;
    let excluded = exclude_collisions(&mut model, &spec.exclude_collision, &format!("{field}.exclude_collision"))?;
    let model = Arc::new(model);
    let planning = std::time::Instant::now();
    let (defaults, clamped) = default_joints(&model, &spec.initial_joints);
    let initial = joint_vector(&model, &defaults, &spec.initial_joints, &format!("{field}.initial_joints"))?;
    let root = root_pose(spec);
    let tool = match &spec.tool {
        None => None,
        Some(t) => {
            let Some(link) = model.link(&t.link) else {
                return Err(RobotError::scene(
                    format!("{field}.tool.link"),
                    format!("\"{}\" is not a link of {} (links: {})", t.link, urdf.display(), model.link_names()),
                ));
            };
            let offset = Isometry::from_xyz_rpy([t.xyz.0, t.xyz.1, t.xyz.2], [t.rpy.0, t.rpy.1, t.rpy.2]);
            Some(ToolChain::new(&model, link, offset))
        }
    };
    let needs_tool = |what: &str| match (&tool, &spec.tool) {
        (Some(chain), Some(t)) => Ok((chain, t)),
        _ => Err(RobotError::scene(format!("{field}.path"), format!("a {what} path needs a tool"))),
    };
    let plan = match &spec.path {
        RobotPath::Hold => PlannedPath { trajectory: JointTrajectory::hold(initial.clone()), ..Default::default() },
        RobotPath::Joints { waypoints } => {
            let mut trajectory = JointTrajectory::default();
            let mut q = initial.clone();
            if waypoints.first().is_some_and(|w| w.time_s > 0.0) {
                trajectory.times.push(0.0);
                trajectory.positions.push(q.clone());
            }
            for (k, w) in waypoints.iter().enumerate() {
                q = joint_vector(&model, &q, &w.positions, &format!("{field}.path.waypoints[{k}].positions"))?;
                trajectory.times.push(w.time_s);
                trajectory.positions.push(q.clone());
            }
            PlannedPath { trajectory, waypoints: waypoints.len(), ..Default::default() }
        }
        RobotPath::Raster(raster) => {
            let (chain, tool_spec) = needs_tool("Raster")?;
            let surfaces = scene.all_surfaces();
            let surface = surfaces.iter().find(|s| s.name == raster.surface).ok_or_else(|| {
                RobotError::scene(format!("{field}.path.surface"), format!("\"{}\" is not a surface", raster.surface))
            })?;
            let nozzle = scene.nozzles.iter().find(|n| n.name == tool_spec.nozzle).ok_or_else(|| {
                RobotError::scene(format!("{field}.tool.nozzle"), format!("\"{}\" is not a nozzle", tool_spec.nozzle))
            })?;
            let targets = raster_targets(raster, &surface.placed(), &nozzle.nozzle);
            solve_targets(&model, chain, &root, &initial, &targets, IkTolerance::default())
        }
        RobotPath::Toolpath(toolpath) => {
            let (chain, _) = needs_tool("Toolpath")?;
            let path = read_toolpath(toolpath, &scene.all_surfaces(), scene_dir)
                .map_err(|message| RobotError::scene(format!("{field}.path.file"), message))?;
            let poses = (path.end_time() - path.points[0].time_s) / toolpath.sample_s + path.points.len() as f64;
            if poses > MAX_TOOLPATH_POSES {
                return Err(RobotError::scene(
                    format!("{field}.path.sample_s"),
                    format!(
                        "{poses:.0} poses to solve along the toolpath; at most {MAX_TOOLPATH_POSES:.0} (a longer sample_s)"
                    ),
                ));
            }
            let targets: Vec<NozzleTarget> = path
                .samples(toolpath.sample_s)
                .iter()
                .map(|p| NozzleTarget { time_s: p.time_s, position: p.position, axis: p.direction })
                .collect();
            solve_targets(&model, chain, &root, &initial, &targets, IkTolerance::default())
        }
        RobotPath::Trajectory { file } => {
            let path = Path::new(file);
            let path = if path.is_absolute() { path.to_owned() } else { scene_dir.join(path) };
            let trajectory = crate::trajectory::read_trajectory(&path, &model, &initial)
                .map_err(|message| RobotError::scene(format!("{field}.path.file"), message))?;
            let waypoints = trajectory.times.len();
            PlannedPath { trajectory, waypoints, ..Default::default() }
        }
    };
    let planning_time_s = planning.elapsed().as_secs_f64();
    Ok(PlannedRobot { model, root, initial, tool, plan, clamped, excluded, planning_time_s })
}

/// Spawns the scene's robots and obstacles; `spawned` is what `bevy_shotcrete::scene::spawn_scene`
/// returned (the nozzles robots carry are found there). Paths relative to `scene_dir`.
pub fn spawn_rigs(
    world: &mut World,
    scene: &Scene,
    scene_dir: &Path,
    spawned: &SpawnedScene,
) -> Result<(), RobotError> {
    let materials: BTreeMap<&str, _> = scene.materials.iter().map(|(k, m)| (k.as_str(), m.material())).collect();
    let material = |field: String, key: &str| {
        materials.get(key).cloned().ok_or_else(|| RobotError::scene(field, format!("\"{key}\" is not in materials")))
    };
    let mut reports = Vec::new();
    let mut trajectories = Vec::new();
    for (i, spec) in scene.robots.iter().enumerate() {
        let planned = plan_robot(scene, i, scene_dir)?;
        let link_material = material(format!("robots[{i}].material"), &spec.material)?;
        let model = planned.model.clone();
        let robot_entity = world
            .spawn((
                Name::new(spec.name.clone()),
                transform_of(&planned.root),
                GlobalTransform::from(transform_of(&planned.root)),
            ))
            .id();
        // Links in parent-before-child order.
        let mut links = vec![Entity::PLACEHOLDER; model.links.len()];
        let mut colliders = Vec::new();
        let mut order = vec![model.root];
        order.extend(model.joint_order.iter().map(|&j| model.joints[j].child));
        let poses = link_poses(&model, &planned.initial);
        for &k in &order {
            let link = &model.links[k];
            let (parent, local) = match link.parent_joint {
                None => (robot_entity, Isometry::IDENTITY),
                Some(j) => (links[model.joints[j].parent], model.joints[j].transform(planned.initial[j])),
            };
            let world_pose = planned.root.mul(&poses[k]);
            let mut entity = world.spawn((
                Name::new(link.name.clone()),
                RobotLink { robot: robot_entity, link: k },
                transform_of(&local),
                GlobalTransform::from(transform_of(&world_pose)),
                ChildOf(parent),
            ));
            if let Some(j) = link.parent_joint {
                let joint = &model.joints[j];
                if joint.kind.is_movable() {
                    entity.insert(JointState {
                        joint: j,
                        name: joint.name.clone(),
                        kind: joint.kind,
                        position: planned.initial[j],
                        lower: joint.lower,
                        upper: joint.upper,
                    });
                }
            }
            if !link.collisions.is_empty() {
                // The reach boxes follow the robot along its path (set as it moves).
                entity.insert(SprayObstacle { material: link_material.clone(), reach: None });
            }
            let id = entity.id();
            links[k] = id;
            for (c_index, c) in link.collisions.iter().enumerate() {
                let (collider, turn) = collider_for(&c.shape).map_err(|e| {
                    RobotError::urdf(&model.source, format!("link \"{}\": collision {c_index}: {e}", link.name))
                })?;
                let local = Isometry::new(c.origin.translation, c.origin.rotation * turn);
                let world_c = world_pose.mul(&local);
                let c_entity = world
                    .spawn((
                        Name::new(format!("{}_collision{c_index}", link.name)),
                        collider,
                        ColliderGeometry::of(&c.shape),
                        transform_of(&local),
                        GlobalTransform::from(transform_of(&world_c)),
                        ChildOf(id),
                    ))
                    .id();
                colliders.push((c_entity, k, local));
            }
        }
        let tool = match (&planned.tool, &spec.tool) {
            (Some(chain), Some(t)) => {
                let k = scene.nozzles.iter().position(|n| n.name == t.nozzle).ok_or_else(|| {
                    RobotError::scene(format!("robots[{i}].tool.nozzle"), format!("\"{}\" is not a nozzle", t.nozzle))
                })?;
                let nozzle = spawned.nozzles[k];
                world.entity_mut(nozzle).insert(ToolMount { robot: robot_entity });
                Some((chain.clone(), nozzle))
            }
            _ => None,
        };
        reports.push(RobotReport {
            name: spec.name.clone(),
            urdf: spec.urdf.clone(),
            tool_link: spec.tool.as_ref().map(|t| t.link.clone()).unwrap_or_default(),
            path_duration_s: planned.plan.trajectory.end_time(),
            planning_time_s: planned.planning_time_s,
            waypoints: planned.plan.waypoints,
            max_position_error_m: planned.plan.max_position_error_m,
            max_angle_error_deg: planned.plan.max_angle_error_deg,
            unreachable: planned.plan.unreachable.clone(),
            clamped_initial_joints: planned.clamped.clone(),
            excluded_collisions: planned.excluded.clone(),
            trajectory_csv: format!("{}_trajectory.csv", spec.name),
            trajectory_json: format!("{}_trajectory.json", spec.name),
        });
        trajectories.push(trajectory_record(&spec.name, &model, &planned.plan.trajectory));
        let mut robot = Robot {
            name: spec.name.clone(),
            model,
            root: planned.root,
            trajectory: planned.plan.trajectory,
            tool,
            links,
            colliders,
            collider_sync_s: spec.collider_sync_s,
            synced_interval: None,
            reach_until_s: f64::NEG_INFINITY,
            lifetime_reach: None,
        };
        let end = robot.trajectory.end_time() + 2.0 * robot.collider_sync_s;
        robot.lifetime_reach = crate::drive::swept_link_boxes(&robot, 0.0, end, 0.005, REACH_MARGIN_M)
            .into_iter()
            .flatten()
            .reduce(crate::drive::union);
        world.entity_mut(robot_entity).insert(robot);
    }
    for (i, o) in scene.obstacles.iter().enumerate() {
        let field = format!("obstacles[{i}]");
        let obstacle_material = material(format!("{field}.material"), &o.material)?;
        // Each shape with a box around it in its own frame.
        let (collider, local, geometry) = match &o.shape {
            ObstacleShape::Box { size_m } => {
                let half = 0.5 * DVec3::from(*size_m);
                let geometry = ColliderGeometry::Box { half: half.as_vec3() };
                (Collider::cuboid(half.x as f32, half.y as f32, half.z as f32), (-half, half), geometry)
            }
            ObstacleShape::Cylinder { radius_m, length_m } => {
                // Along local Y, as Rapier's cylinders are.
                let half = DVec3::new(*radius_m, 0.5 * length_m, *radius_m);
                let geometry =
                    ColliderGeometry::Cylinder { radius: *radius_m as f32, half_height: (length_m / 2.0) as f32 };
                (Collider::cylinder((length_m / 2.0) as f32, *radius_m as f32), (-half, half), geometry)
            }
            ObstacleShape::Sphere { radius_m } => {
                let geometry = ColliderGeometry::Sphere { radius: *radius_m as f32 };
                (Collider::ball(*radius_m as f32), (-DVec3::splat(*radius_m), DVec3::splat(*radius_m)), geometry)
            }
            ObstacleShape::Mesh { file, scale } => {
                let path = Path::new(file);
                let path = if path.is_absolute() { path.to_owned() } else { scene_dir.join(path) };
                let mesh = crate::mesh::read_mesh(&path).map_err(|e| {
                    RobotError::scene(format!("{field}.shape.file"), format!("{}: {e}", path.display()))
                })?;
                let mesh = mesh.scaled(DVec3::from(*scale));
                let (vertices, triangles) = (mesh.vertices, mesh.triangles);
                let (lo, hi) = crate::model::vertex_bounds(&vertices);
                let geometry = ColliderGeometry::Mesh {
                    vertices: vertices.iter().map(|v| v.as_vec3()).collect(),
                    triangles: triangles.clone(),
                };
                let collider =
                    Collider::trimesh(vertices.iter().map(|v| v.as_vec3()).collect(), triangles).map_err(|e| {
                        RobotError::scene(format!("{field}.shape.file"), format!("{}: {e:?}", path.display()))
                    })?;
                (collider, (lo, hi), geometry)
            }
        };
        let transform = o.pose.transform();
        let (min, max) = placed_bounds(&Isometry::new(DVec3::from(o.pose.translation), o.pose.rotation()), local);
        world.spawn((
            Name::new(o.name.clone()),
            crate::plan::FixedObstacle,
            SprayObstacle { material: obstacle_material, reach: Some(padded(Aabb { min, max }, REACH_MARGIN_M)) },
            collider,
            geometry,
            transform,
            GlobalTransform::from(transform),
        ));
    }
    spawn_toolpath_nozzles(world, scene, scene_dir, spawned)?;
    world.insert_resource(RobotReports(reports));
    world.insert_resource(RobotTrajectories(trajectories));
    Ok(())
}

/// A trajectory as the files a controller replays hold it: the moving joints by name.
fn trajectory_record(robot: &str, model: &RobotModel, trajectory: &JointTrajectory) -> TrajectoryRecord {
    let moving: Vec<usize> = (0..model.joints.len()).filter(|&k| model.joints[k].kind.is_movable()).collect();
    TrajectoryRecord {
        robot: robot.to_owned(),
        joint_names: moving.iter().map(|&k| model.joints[k].name.clone()).collect(),
        actuated: moving.iter().map(|&k| model.joints[k].is_actuated()).collect(),
        times_s: trajectory.times.clone(),
        positions: trajectory.positions.iter().map(|q| moving.iter().map(|&k| q[k]).collect()).collect(),
    }
}

/// Free nozzles with a `toolpath`: the file read and placed, the nozzle given a [`FollowedToolpath`].
fn spawn_toolpath_nozzles(
    world: &mut World,
    scene: &Scene,
    scene_dir: &Path,
    spawned: &SpawnedScene,
) -> Result<(), RobotError> {
    let surfaces = scene.all_surfaces();
    for (k, n) in scene.nozzles.iter().enumerate() {
        let Some(spec) = &n.toolpath else { continue };
        let path = read_toolpath(spec, &surfaces, scene_dir)
            .map_err(|message| RobotError::scene(format!("nozzles[{k}].toolpath.file"), message))?;
        world.entity_mut(spawned.nozzles[k]).insert(FollowedToolpath(Arc::new(path)));
    }
    Ok(())
}

/// Removes every robot and scene obstacle and resets the robot plugins' runtime state (call with
/// `bevy_shotcrete::scene::clear_scene` before spawning a scene afresh).
pub fn clear_rigs(world: &mut World) {
    let doomed: Vec<Entity> = world
        .query_filtered::<Entity, Or<(With<Robot>, (With<SprayObstacle>, Without<RobotLink>))>>()
        .iter(world)
        .collect();
    for e in doomed {
        if let Ok(entity) = world.get_entity_mut(e) {
            entity.despawn();
        }
    }
    world.insert_resource(crate::drive::ColliderLookup::default());
    world.insert_resource(crate::drive::RapierSynced::default());
    world.insert_resource(RobotReports::default());
    world.insert_resource(RobotTrajectories::default());
}

/// A twin of a scene without its robots, for measuring what they cost: each nozzle a robot carries
/// follows, as a free nozzle, the path the robot's plan gives it (its pose at every planned sample and
/// every step between); the obstacles stay. Without robots and scene obstacles the twin's particles may
/// be planned ahead whole (the flight plan), which a scene with robots does not do: the ratio of the two
/// runs is then the robots' cost with that of flying step by step. A headless app like [`headless_app`].
pub fn twin_without_robots(scene: &Scene, scene_dir: &Path) -> Result<bevy::app::App, RobotError> {
    use bevy_shotcrete::scene::toolpath::{Toolpath, ToolpathPoint};
    let mut paths = Vec::new();
    for i in 0..scene.robots.len() {
        let planned = plan_robot(scene, i, scene_dir)?;
        let (Some(chain), Some(tool)) = (&planned.tool, &scene.robots[i].tool) else { continue };
        let Some(k) = scene.nozzles.iter().position(|n| n.name == tool.nozzle) else { continue };
        // Joints move linearly between the plan's samples, so the nozzle follows an arc between them: the
        // twin's path takes the nozzle's pose at every sample and every step between (as the carried
        // nozzle is put at a pose each step).
        let t = &planned.plan.trajectory;
        let dt = scene.simulation.dt_s;
        let mut times = Vec::new();
        for w in t.times.windows(2) {
            let n = ((w[1] - w[0]) / dt).ceil().max(1.0) as usize;
            times.extend((0..n).map(|k| w[0] + (w[1] - w[0]) * k as f64 / n as f64));
        }
        times.extend(t.times.last().copied());
        let mut q = Vec::new();
        let points = times
            .into_iter()
            .map(|time_s| {
                t.sample_into(time_s, &mut q);
                let pose = planned.root.mul(&chain.nozzle_pose(&planned.model, &q));
                ToolpathPoint { time_s, position: pose.translation, direction: pose.rotation * DVec3::Z }
            })
            .collect();
        paths.push((k, Toolpath { points }));
    }
    let mut twin = scene.clone();
    twin.robots.clear();
    let mut app = headless_app(&twin, scene_dir)?;
    let nozzles: Vec<(Entity, usize)> = {
        let world = app.world_mut();
        let mut q = world.query::<(Entity, &bevy_shotcrete::stages::emit::Nozzle, &Name)>();
        q.iter(world)
            .filter_map(|(e, _, name)| scene.nozzles.iter().position(|n| n.name == name.as_str()).map(|k| (e, k)))
            .collect()
    };
    for (k, path) in paths {
        if let Some(&(entity, _)) = nozzles.iter().find(|(_, i)| *i == k) {
            app.world_mut().entity_mut(entity).insert(FollowedToolpath(Arc::new(path)));
        }
    }
    Ok(app)
}

/// A headless app for a scene with robots and obstacles: `bevy_shotcrete::scene::headless_app` plus
/// [`RobotPlugins`](crate::RobotPlugins) (Rapier in its own schedule), the rigs spawned. Paths in the
/// scene resolve against `scene_dir`. Run it with `bevy_shotcrete::steps`.
pub fn headless_app(scene: &Scene, scene_dir: &Path) -> Result<bevy::app::App, RobotError> {
    use bevy::prelude::{MinimalPlugins, TransformPlugin};
    let mut app = bevy::app::App::new();
    app.add_plugins((
        MinimalPlugins,
        TransformPlugin,
        bevy_shotcrete::ShotcretePlugins,
        crate::RobotPlugins::default(),
    ))
    .insert_resource(bevy_shotcrete::SimulationDrive::Manual);
    let spawned = bevy_shotcrete::scene::spawn_scene(app.world_mut(), scene);
    spawn_rigs(app.world_mut(), scene, scene_dir, &spawned)?;
    app.finish();
    app.cleanup();
    app.update();
    Ok(app)
}
