//! Robots: URDF loading and its errors, forward and inverse kinematics against hand-computed answers,
//! Rapier colliders against the analytic surfaces, particles counted on the link they strike, and raster
//! coverage. Headless, with MinimalPlugins and Rapier.

#[path = "../../bevy_shotcrete/tests/integration/common/mod.rs"]
mod common;
#[path = "robots/data.rs"]
mod data;
#[path = "robots/formats.rs"]
mod formats;
#[path = "robots/planned.rs"]
mod planned;
#[path = "robots/published.rs"]
mod published;

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::PathBuf;

use bevy::math::{DVec2, DVec3};
use bevy::prelude::*;
use bevy_rapier3d::prelude::ReadRapierContext;
use bevy_shotcrete::export::{RobotReports, RunReport};
use bevy_shotcrete::physics::geometry::{Frame, PlacedShape, SurfaceShape};
use bevy_shotcrete::scene::Scene;
use bevy_shotcrete::surfaces::obstacle::{ObstacleCaster, ObstacleSet};
use bevy_shotcrete_robot::cast::RapierCaster;
use bevy_shotcrete_robot::drive::ColliderLookup;
use bevy_shotcrete_robot::kinematics::{IkTolerance, ToolChain, link_poses};
use bevy_shotcrete_robot::model::{Isometry, RobotModel};
use bevy_shotcrete_robot::{JointState, RobotError, RobotLink};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn arm() -> RobotModel {
    RobotModel::load(&root().join("assets/robots/arm6/arm6.urdf")).unwrap_or_else(|e| panic!("{e}"))
}

fn boom() -> RobotModel {
    RobotModel::load(&root().join("assets/robots/spray_boom/spray_boom.urdf")).unwrap_or_else(|e| panic!("{e}"))
}

/// Joint vector of the arm from its six movable joints in chain order.
fn arm_q(model: &RobotModel, six: [f64; 6]) -> Vec<f64> {
    let names =
        ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"];
    let mut q = vec![0.0; model.joints.len()];
    for (name, v) in names.iter().zip(six) {
        q[model.joint(name).unwrap()] = v;
    }
    q
}

/// The arm's tool0 position and flange normal (tool0 +Z), worked out by hand from the URDF's joint
/// origins: three pitch joints about Y in a plane turned by the pan joint, then the wrist offsets.
fn arm_tool0_by_hand(q: [f64; 6]) -> (DVec3, DVec3) {
    let (p2, p23, p234) = (q[1], q[1] + q[2], q[1] + q[2] + q[3]);
    let (s5, c5) = q[4].sin_cos();
    // tool0's origin from wrist_1's frame: (0, 0.093, 0) + Rz(q5) [(0, 0, -0.09465) + Ry(q6) (0, 0.0823, 0)].
    let u = DVec3::new(-0.0823 * s5, 0.093 + 0.0823 * c5, -0.09465);
    let ry =
        |phi: f64, v: DVec3| DVec3::new(v.x * phi.cos() + v.z * phi.sin(), v.y, -v.x * phi.sin() + v.z * phi.cos());
    let w = ry(p234, u);
    let x = 0.425 * p2.cos() + 0.39225 * p23.cos() + w.x;
    let y = 0.13585 - 0.1197 + w.y;
    let z = 0.089159 - 0.425 * p2.sin() - 0.39225 * p23.sin() + w.z;
    let rz = |v: DVec3| DVec3::new(v.x * q[0].cos() - v.y * q[0].sin(), v.x * q[0].sin() + v.y * q[0].cos(), v.z);
    // The flange normal is wrist_3's +Y: Rz(q1) Ry(φ234) Rz(q5) Y.
    let normal = rz(ry(p234, DVec3::new(-s5, c5, 0.0)));
    (rz(DVec3::new(x, y, z)), normal)
}

const ARM_POSES: [[f64; 6]; 6] = [
    [0.0; 6],
    [0.0, -FRAC_PI_2, 0.0, 0.0, 0.0, 0.0],
    [0.3, -0.8, 1.6, -0.8, -FRAC_PI_2, 0.0],
    [-1.1, 0.4, -2.0, 1.3, 0.7, -2.5],
    [2.5, -2.2, 2.9, -4.0, 3.0, 1.0],
    [PI, 1.0, -1.0, 0.5, -0.3, 6.0],
];

#[test]
fn arm_forward_kinematics_matches_the_hand_computed_poses() {
    let model = arm();
    let tool0 = model.link("tool0").unwrap();
    for six in ARM_POSES {
        let poses = link_poses(&model, &arm_q(&model, six));
        let (p, n) = arm_tool0_by_hand(six);
        let got = poses[tool0];
        assert!((got.translation - p).length() < 1e-6, "{six:?}: tool0 at {} instead of {p}", got.translation);
        assert!(
            (got.rotation * DVec3::Z - n).length() < 1e-6,
            "{six:?}: flange normal {} instead of {n}",
            got.rotation * DVec3::Z
        );
    }
    // At zero the arm lies stretched along +X: the UR5 figures 0.81725 m out, 0.19145 m aside, 0.005491 m down.
    let p0 = link_poses(&model, &vec![0.0; model.joints.len()])[tool0].translation;
    assert!((p0 - DVec3::new(0.81725, 0.19145, -0.005491)).length() < 1e-6, "{p0}");
}

/// The boom's nozzle tool frame, by hand: slew about Z, lift about Y, the telescope along the boom, the
/// wrist's rotation about the boom and tilt about Y, then the 1.0 m head.
fn boom_tool_by_hand(slew: f64, lift: f64, ext: f64, rot: f64, tilt: f64) -> (DVec3, DVec3) {
    let rz = DQuat::from_rotation_z(slew);
    let ry = DQuat::from_rotation_y(lift);
    let frame = rz * ry;
    let wrist = DVec3::new(0.5, 0.0, 2.0) + frame * DVec3::new(0.5 + ext + 3.5 + 0.2, 0.0, 0.0);
    let head = frame * DQuat::from_rotation_x(rot) * DQuat::from_rotation_y(tilt);
    (wrist + head * DVec3::new(0.8, 0.0, 0.0), head * DVec3::X)
}

use bevy::math::DQuat;

#[test]
fn boom_forward_kinematics_matches_the_hand_computed_poses() {
    let model = boom();
    let tool = model.link("nozzle_tool").unwrap();
    let names = ["slew_joint", "lift_joint", "telescope_joint", "wrist_rotate_joint", "wrist_tilt_joint"];
    for v in [[0.0; 5], [0.5, -1.0, 2.5, 1.0, -1.2], [-0.8, 0.3, 4.0, -3.0, 2.0]] {
        let mut q = vec![0.0; model.joints.len()];
        for (n, x) in names.iter().zip(v) {
            q[model.joint(n).unwrap()] = x;
        }
        let pose = link_poses(&model, &q)[tool];
        let (p, axis) = boom_tool_by_hand(v[0], v[1], v[2], v[3], v[4]);
        assert!((pose.translation - p).length() < 1e-6, "{v:?}: {} vs {p}", pose.translation);
        assert!((pose.rotation * DVec3::Z - axis).length() < 1e-6, "{v:?}: the tool sprays along the head");
    }
    // Reach: 9.0 m from the pivot fully extended.
    let mut q = vec![0.0; model.joints.len()];
    q[model.joint("telescope_joint").unwrap()] = 4.0;
    let p = link_poses(&model, &q)[tool].translation;
    assert!((p - DVec3::new(0.5 + 9.0, 0.0, 2.0)).length() < 1e-9, "{p}");
}

/// Targets made by forward kinematics of random joint positions within the limits are reachable by
/// construction; inverse kinematics from a fixed start must reach every one.
fn check_ik(model: &RobotModel, tool_link: &str, offset: Isometry, start: Vec<f64>, trials: usize, seed: u64) {
    let chain = ToolChain::new(model, model.link(tool_link).unwrap(), offset);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let restarts = bevy_shotcrete_robot::kinematics::spread_starts(model, &start, 24);
    let mut worst = (0.0f64, 0.0f64);
    for trial in 0..trials {
        let mut q = start.clone();
        for (j, joint) in model.joints.iter().enumerate() {
            if joint.kind.is_movable() {
                let (lo, hi) = (joint.lower.max(-PI), joint.upper.min(PI));
                q[j] = rng.random_range(lo..=hi);
            }
        }
        let pose = chain.nozzle_pose(model, &q);
        let (target, axis) = (pose.translation, pose.rotation * DVec3::Z);
        let sol = chain.solve_with_restarts(model, &start, &restarts, target, axis, IkTolerance::default());
        // Check independently by forward kinematics, and the limits.
        let got = chain.nozzle_pose(model, &sol.q);
        let dp = (got.translation - target).length();
        let da = (got.rotation * DVec3::Z).angle_between(axis).to_degrees();
        assert!(sol.reached && dp <= 1e-3 && da <= 0.5, "trial {trial}: {dp} m, {da} deg off");
        for (j, joint) in model.joints.iter().enumerate() {
            assert!(
                joint.within_limits(sol.q[j]),
                "trial {trial}: joint {} at {} outside its limits",
                joint.name,
                sol.q[j]
            );
        }
        worst = (worst.0.max(dp), worst.1.max(da));
    }
    eprintln!("{}: worst of {trials} targets {:.2e} m, {:.2e} deg", model.name, worst.0, worst.1);
}

#[test]
fn inverse_kinematics_reaches_reachable_targets_within_1_mm_and_half_a_degree() {
    let a = arm();
    let start = arm_q(&a, [0.0, -0.8, 1.6, -0.8, -FRAC_PI_2, 0.0]);
    check_ik(&a, "tool0", Isometry::from_xyz_rpy([0.0, 0.0, 0.31], [0.0; 3]), start, 60, 1);
    let b = boom();
    let mut start = vec![0.0; b.joints.len()];
    start[b.joint("telescope_joint").unwrap()] = 1.5;
    check_ik(&b, "nozzle_tool", Isometry::IDENTITY, start, 60, 2);
}

#[test]
fn inverse_kinematics_flags_unreachable_targets_with_how_far_off() {
    let model = arm();
    let chain = ToolChain::new(&model, model.link("tool0").unwrap(), Isometry::IDENTITY);
    let start = arm_q(&model, [0.0, -0.8, 1.6, -0.8, -FRAC_PI_2, 0.0]);
    // 2.5 m from the shoulder: 1.6 m beyond the arm's reach.
    let sol = chain.solve(&model, &start, DVec3::new(2.5, 0.0, 0.1), DVec3::X, IkTolerance::default());
    assert!(!sol.reached);
    assert!(sol.position_error_m > 1.5 && sol.position_error_m < 1.8, "{}", sol.position_error_m);
    for (j, joint) in model.joints.iter().enumerate() {
        assert!(joint.within_limits(sol.q[j]));
    }
}

/// A scene text with the bundled assets reachable as `../assets/...` from `scenes/`.
fn load_scene(text: &str) -> Scene {
    Scene::parse(text, &root().join("scenes/test.ron")).unwrap_or_else(|e| panic!("{e}"))
}

fn app_for(scene: &Scene) -> Result<App, RobotError> {
    bevy_shotcrete_robot::headless_app(scene, &root().join("scenes"))
}

#[test]
fn an_unreachable_raster_is_reported_per_waypoint_not_clamped() {
    let mut scene = common::scene("robot_wall.ron");
    // Move the arm 2 m back from its place: the patch is out of its reach.
    scene.robots[0].base.translation.2 += 2.0;
    scene.simulation.duration_s = 0.05;
    let app = app_for(&scene).unwrap();
    let reports = app.world().resource::<RobotReports>();
    let r = &reports.0[0];
    assert_eq!(r.unreachable.len(), r.waypoints, "every target of the path is out of reach");
    assert!(r.unreachable.iter().all(|u| u.position_error_m > 1.0), "{:?}", r.unreachable.first());
    // The waypoints are numbered in path order with their times.
    assert!(r.unreachable.windows(2).all(|w| w[0].waypoint < w[1].waypoint && w[0].time_s <= w[1].time_s));
}

const PENCIL_AT_ARM: &str = r#"
Scene(
    simulation: (dt_s: 0.001, duration_s: 0.2, seed: 3, bounds: Some((min: (-3.0, -3.0, -3.0), max: (3.0, 3.0, 3.0)))),
    gravity: (0.0, 0.0, 0.0),
    materials: { "sticky": Custom(density_kg_m3: 2300.0, rebound: AlwaysAdhere, restitution: (normal: 0.0, tangential: 0.0)) },
    nozzles: [(
        name: "gun",
        // 1 m above the arm's upper arm (which lies along world +X at 0.225 m across), aiming straight down.
        pose: (translation: (0.3, 1.0, -0.0), look_at: Some((0.3, 0.0, -0.0))),
        nozzle: (aperture_diameter_m: 0.02, spread_deg: 0.0, speed_m_s: (min: 20.0, max: 20.0), rate_per_s: 10000.0,
                 flow: MassPerSecond(kg_per_s: 1.0)),
    )],
    robots: [(
        name: "arm",
        urdf: "../assets/robots/arm6/arm6.urdf",
        material: "sticky",
    )],
)"#;

#[test]
fn particles_fired_at_a_link_are_counted_on_that_link() {
    let mut scene = load_scene(PENCIL_AT_ARM);
    // The upper arm's axis at zero joints: URDF y = 0.13585, z = 0.089159, i.e. world z = -0.13585.
    scene.nozzles[0].pose.translation = (0.3, 1.0, -0.13585);
    scene.nozzles[0].pose.look_at = Some((0.3, 0.0, -0.13585));
    let mut app = app_for(&scene).unwrap();
    bevy_shotcrete::steps(app.world_mut(), 200);
    let report = RunReport::from_world(app.world_mut(), "pencil", 1.0);
    let upper = report.robot_exposure.iter().find(|e| e.name == "upper_arm_link").unwrap();
    // Every particle emitted more than the flight time (0.9 m at 20 m/s) before the end has struck.
    let flown = report.emitted.particles - report.airborne_particles;
    assert!(flown > 1500, "{flown}");
    assert_eq!(upper.tally.impacts, flown, "{:?}", report.robot_exposure);
    assert_eq!(upper.tally.adhered_particles, flown);
    assert!((upper.tally.impact_energy_j - flown as f64 * 0.5 * 1e-4 * 400.0).abs() < 1e-6 * flown as f64);
    for other in report.robot_exposure.iter().filter(|e| e.name != "upper_arm_link") {
        assert_eq!(other.tally.impacts, 0, "{} was struck", other.name);
    }
    // The ledger closes with the mass on the link.
    assert!((report.obstacle_mass_kg - upper.tally.adhered_mass_kg).abs() < 1e-12);
    assert!(report.mass_balance_residual_kg.abs() < 1e-9, "{}", report.mass_balance_residual_kg);
}

#[test]
fn rapier_colliders_and_analytic_surfaces_agree_on_hit_points() {
    // A box whose +Z face is the plane z = 0.5, and a cylinder of radius 0.4 along Y, as Rapier colliders;
    // the same plane and cylinder as the plugin's analytic shapes.
    let text = r#"
Scene(
    simulation: (dt_s: 0.001, duration_s: 0.0),
    materials: { "steel": Preset(MachineSteel) },
    obstacles: [
        (name: "slab", shape: Box(size_m: (2.0, 2.0, 1.0)), pose: (translation: (0.0, 0.0, 0.0)), material: "steel"),
        (name: "post", shape: Cylinder(radius_m: 0.4, length_m: 2.0), pose: (translation: (5.0, 0.0, 0.0)), material: "steel"),
    ],
)"#;
    let scene = load_scene(text);
    let mut app = app_for(&scene).unwrap();
    bevy_shotcrete::steps(app.world_mut(), 1);
    let plane = PlacedShape::new(
        &SurfaceShape::Rectangle { size_m: (2.0, 2.0) },
        Frame::new(DVec3::new(0.0, 0.0, 0.5), DQuat::IDENTITY),
    );
    let cylinder = PlacedShape::new(
        &SurfaceShape::Cylinder { radius_m: 0.4, length_m: 2.0, arc_deg: (0.0, 360.0) },
        Frame::new(DVec3::new(5.0, 0.0, 0.0), DQuat::IDENTITY),
    );
    let world = app.world_mut();
    let mut system =
        bevy::ecs::system::SystemState::<(ReadRapierContext, Res<ColliderLookup>, Res<ObstacleSet>)>::new(world);
    let (rapier, lookup, set) = system.get(world).unwrap();
    let context = rapier.single().unwrap();
    let caster = RapierCaster { context: &context, lookup: &lookup };
    let index_of = |name: &str| set.obstacles.iter().position(|o| o.name == name).unwrap() as u32;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut plane_hits, mut cylinder_hits, mut worst) = (0, 0, 0.0f64);
    for _ in 0..2000 {
        // Segments from above the slab's face down through it, inside the face away from its edges.
        let a = DVec3::new(rng.random_range(-0.9..0.9), rng.random_range(-0.9..0.9), rng.random_range(0.6..1.5));
        let b = DVec3::new(
            a.x + rng.random_range(-0.05..0.05),
            a.y + rng.random_range(-0.05..0.05),
            rng.random_range(-0.4..0.45),
        );
        let analytic = plane.intersect(a, b).expect("crosses the plane");
        let rapier = caster.first_hit(a, b).expect("Rapier sees the slab");
        assert_eq!(rapier.obstacle, index_of("slab"));
        worst = worst.max((rapier.point - analytic.point).length());
        assert!((rapier.normal - analytic.normal).length() < 1e-5);
        plane_hits += 1;
        // Segments from outside the post toward its axis, away from its end caps.
        let dir = DVec2::from_angle(rng.random_range(0.0..std::f64::consts::TAU));
        let y = rng.random_range(-0.8..0.8);
        let a = DVec3::new(5.0 + 1.5 * dir.x, y, 1.5 * dir.y);
        let b = DVec3::new(5.0 + 0.1 * dir.x, y + rng.random_range(-0.1..0.1), 0.1 * dir.y);
        let analytic = cylinder.intersect(a, b).expect("reaches the post");
        let rapier = caster.first_hit(a, b).expect("Rapier sees the post");
        assert_eq!(rapier.obstacle, index_of("post"));
        assert!(analytic.front, "struck from outside");
        worst = worst.max((rapier.point - analytic.point).length());
        assert!((rapier.normal - analytic.normal).length() < 1e-5);
        cylinder_hits += 1;
        // And segments that miss both agree too.
        let a = DVec3::new(rng.random_range(-0.9..0.9), rng.random_range(-0.9..0.9), rng.random_range(0.6..1.5));
        let b = a + DVec3::new(0.0, 0.0, 0.05);
        assert!(plane.intersect(a, b).is_none() && caster.first_hit(a, b).is_none());
    }
    eprintln!("{plane_hits} plane and {cylinder_hits} cylinder hits: worst disagreement {worst:.2e} m");
    // Rapier is single precision: agreement to a few micrometres at metres from the origin.
    assert!(worst < 5e-6, "{worst}");
}

#[test]
fn moved_links_are_where_forward_kinematics_puts_them_in_bevy_and_in_rapier() {
    let text = r#"
Scene(
    simulation: (dt_s: 0.001, duration_s: 1.0),
    materials: { "steel": Preset(MachineSteel) },
    robots: [(
        name: "arm",
        urdf: "../assets/robots/arm6/arm6.urdf",
        base: (translation: (1.0, 0.5, -2.0), rotation_deg: (0.0, 30.0, 0.0)),
        material: "steel",
        collider_sync_s: 0.01,
        path: Joints(waypoints: [
            (time_s: 0.5, positions: { "shoulder_pan_joint": 1.0, "shoulder_lift_joint": -1.0, "elbow_joint": 1.5, "wrist_2_joint": 0.7 }),
        ]),
    )],
)"#;
    let scene = load_scene(text);
    let mut app = app_for(&scene).unwrap();
    // 0.3 s in: the colliders were last synced at 0.30 s for the middle of the interval, 0.305 s.
    bevy_shotcrete::steps(app.world_mut(), 301);
    let model = arm();
    let w = 0.305 / 0.5;
    let q = arm_q(&model, [w, -w, 1.5 * w, 0.0, 0.7 * w, 0.0]);
    let base = Isometry::new(
        DVec3::new(1.0, 0.5, -2.0),
        DQuat::from_rotation_y(30f64.to_radians()) * bevy_shotcrete_robot::kinematics::z_up_to_y_up(),
    );
    let poses = link_poses(&model, &q);
    let world = app.world_mut();
    // Joint states carry the positions.
    let mut states = world.query::<&JointState>();
    let lift = states.iter(world).find(|s| s.name == "shoulder_lift_joint").unwrap();
    assert!((lift.position - (-w)).abs() < 1e-12);
    // Rapier's colliders were synced from Bevy's propagated transforms.
    let mut system = bevy::ecs::system::SystemState::<(
        ReadRapierContext,
        Query<(&bevy_rapier3d::prelude::RapierColliderHandle, &ChildOf, &GlobalTransform)>,
        Query<&RobotLink>,
    )>::new(world);
    let (rapier, colliders, links) = system.get(world).unwrap();
    let context = rapier.single().unwrap();
    let mut checked = 0;
    for (handle, parent, global) in &colliders {
        let Ok(link) = links.get(parent.parent()) else { continue };
        let expected = base.mul(&poses[link.link]).mul(&model.links[link.link].collisions[0].origin).translation;
        let in_rapier = context.colliders.colliders.get(handle.0).unwrap().position().translation;
        let in_rapier = DVec3::new(in_rapier.x as f64, in_rapier.y as f64, in_rapier.z as f64);
        assert!((global.translation().as_dvec3() - expected).length() < 2e-5, "{}: Bevy", model.links[link.link].name);
        assert!(
            (in_rapier - expected).length() < 2e-5,
            "{}: Rapier {in_rapier} vs {expected}",
            model.links[link.link].name
        );
        checked += 1;
    }
    assert_eq!(checked, 8, "every link with collision geometry");
}

#[test]
fn a_raster_path_covers_its_target() {
    let mut scene = common::scene("robot_wall.ron");
    // A 0.3 m x 0.3 m patch, so the test stays short.
    let bevy_shotcrete::scene::robots::RobotPath::Raster(raster) = &mut scene.robots[0].path else { panic!() };
    raster.u_m = (1.35, 1.65);
    raster.v_m = (0.75, 1.05);
    raster.start_s = 0.0;
    scene.simulation.duration_s = 3.0;
    scene.nozzles[0].nozzle.rate_per_s = 20_000.0;
    let mut app = app_for(&scene).unwrap();
    let path_end = app.world().resource::<RobotReports>().0[0].path_duration_s;
    assert!(app.world().resource::<RobotReports>().0[0].unreachable.is_empty());
    let steps = ((path_end + 0.2) / 0.001) as u64;
    assert!(steps <= 3000, "path of {path_end} s");
    bevy_shotcrete::steps(app.world_mut(), steps);
    let world = app.world_mut();
    let mut q = world.query::<(&Name, &bevy_shotcrete::Heightfield)>();
    let (_, hf) = q.iter(world).find(|(n, _)| n.as_str() == "wall").unwrap();
    let (mut inside, mut covered) = (0, 0);
    for j in 0..hf.nv {
        for i in 0..hf.nu {
            let (u, v) = ((i as f64 + 0.5) * hf.du, (j as f64 + 0.5) * hf.dv);
            if (1.35..=1.65).contains(&u) && (0.75..=1.05).contains(&v) {
                inside += 1;
                covered += (hf.thickness[j * hf.nu + i] > 0.0) as usize;
            }
        }
    }
    let share = covered as f64 / inside as f64;
    eprintln!("{covered} of {inside} target cells received material ({:.1} %)", 100.0 * share);
    assert!(share >= 0.95, "{share}");
}

#[test]
fn robot_runs_are_deterministic_and_close_the_ledger() {
    let mut scene = common::scene("robot_wall.ron");
    scene.nozzles[0].nozzle.rate_per_s = 20_000.0;
    let run = |scene: &Scene| {
        let mut app = app_for(scene).unwrap();
        bevy_shotcrete::steps(app.world_mut(), 800);
        RunReport::from_world(app.world_mut(), "x", 1.0)
    };
    let (a, b) = (run(&scene), run(&scene));
    assert_eq!(a.robot_exposure, b.robot_exposure);
    assert_eq!(a.obstacles, b.obstacles);
    assert_eq!(a.deposited_mass_kg.to_bits(), b.deposited_mass_kg.to_bits());
    assert!(a.robot_exposure.iter().map(|e| e.tally.impacts).sum::<u64>() > 0, "rebound reaches the arm");
    assert!(a.mass_balance_residual_kg.abs() < 1e-9);
}

/// Writes a URDF into a fresh folder and loads it.
fn load_urdf(body: &str, files: &[(&str, &[u8])]) -> Result<RobotModel, RobotError> {
    let dir = std::env::temp_dir().join(format!("shotcrete_urdf_{}_{}", std::process::id(), body.len()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, bytes) in files {
        let p = dir.join(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    let path = dir.join("robot.urdf");
    std::fs::write(&path, format!("<?xml version=\"1.0\"?>\n<robot name=\"r\">\n{body}\n</robot>\n")).unwrap();
    RobotModel::load(&path)
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

#[test]
fn bad_urdfs_are_refused_naming_the_element() {
    let links = r#"<link name="a"/><link name="b"/><link name="c"/>"#;
    let err = |body: String| load_urdf(&body, &[]).map(|_| ()).unwrap_err().to_string();
    let e = err(format!("{links}{}{}", joint("j1", "revolute", "a", "b"), joint("j2", "revolute", "ghost", "c")));
    assert!(e.contains("joint \"j2\"") && e.contains("parent link \"ghost\" is not defined"), "{e}");
    let e = err(format!(
        "{links}{}{}{}",
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "b", "c"),
        joint("j3", "revolute", "c", "a")
    ));
    assert!(e.contains("cycle"), "{e}");
    let e = err(format!("{links}{}{}", joint("j1", "revolute", "a", "b"), joint("j2", "hinge", "b", "c")));
    assert!(e.contains("joint \"j2\"") && e.contains("unknown type \"hinge\""), "{e}");
    let e = err(format!("{links}{}{}", joint("j1", "revolute", "a", "b"), joint("j2", "floating", "b", "c")));
    assert!(e.contains("joint \"j2\"") && e.contains("not supported"), "{e}");
    let mesh = r#"<link name="a"><collision><geometry><mesh filename="package://r/meshes/a.stl"/></geometry></collision></link>"#;
    let e = err(mesh.to_owned());
    assert!(e.contains("link \"a\"") && e.contains("mesh file \"package://r/meshes/a.stl\" not found"), "{e}");
    let e = err(format!("{links}{}{}", joint("j1", "revolute", "a", "b"), joint("j2", "revolute", "a", "b")));
    assert!(e.contains("link \"b\" is the child of two joints"), "{e}");
    let e = err("<link name=\"a\"/><link name=\"b\"/>".to_owned());
    assert!(e.contains("\"a\", \"b\" have no parent joint"), "{e}");
    let bad_limits = r#"<link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="1" upper="-1" effort="1" velocity="1"/></joint>"#;
    assert!(err(bad_limits.to_owned()).contains("joint \"j\": limits"));
}

#[test]
fn meshes_resolve_relative_and_package_paths_and_become_colliders() {
    // A binary STL of one 1 m square (two triangles) in the plane z = 0.
    let mut stl = vec![0u8; 80];
    stl.extend(2u32.to_le_bytes());
    for tri in
        [[[0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]]
    {
        stl.extend([0u8; 12]);
        for c in tri {
            for x in c {
                stl.extend(x.to_le_bytes());
            }
        }
        stl.extend([0u8; 2]);
    }
    let body = r#"<link name="base"><collision><geometry><mesh filename="meshes/plate.stl" scale="2 2 1"/></geometry></collision></link>
<link name="tip"><collision><geometry><mesh filename="package://shotcrete_test_pkg/plate.stl"/></geometry></collision></link>
<joint name="j" type="fixed"><parent link="base"/><child link="tip"/><origin xyz="0 0 1"/></joint>"#;
    let model = load_urdf(body, &[("meshes/plate.stl", &stl), ("shotcrete_test_pkg/plate.stl", &stl)])
        .unwrap_or_else(|e| panic!("{e}"));
    let bevy_shotcrete_robot::model::CollisionShape::Mesh { vertices, triangles, .. } =
        &model.links[0].collisions[0].shape
    else {
        panic!("a mesh")
    };
    assert_eq!((vertices.len(), triangles.len()), (4, 2));
    assert!(vertices.iter().any(|v| (*v - DVec3::new(2.0, 2.0, 0.0)).length() < 1e-12), "scaled by 2 in x and y");
    // As a Rapier collider, a segment through the plate hits it where the plane does.
    let (collider, _) = bevy_shotcrete_robot::spawn::collider_for(&model.links[0].collisions[0].shape).unwrap();
    let hit =
        collider.cast_ray(Vec3::ZERO, Quat::IDENTITY, Vec3::new(1.5, 0.5, 1.0), Vec3::new(0.0, 0.0, -1.0), 2.0, false);
    assert!(hit.is_some_and(|t| (t - 1.0).abs() < 1e-6), "{hit:?}");
}

#[test]
fn scene_references_to_robot_parts_are_checked() {
    let base = common::scene("robot_wall.ron");
    let mut s = base.clone();
    s.robots[0].tool.as_mut().unwrap().link = "flange".into();
    let e = app_for(&s).map(|_| ()).unwrap_err().to_string();
    assert!(
        e.contains("robots[0].tool.link") && e.contains("\"flange\" is not a link") && e.contains("\"tool0\""),
        "{e}"
    );
    let mut s = base.clone();
    s.robots[0].initial_joints.insert("elbow_joint".into(), 4.0);
    let e = app_for(&s).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("robots[0].initial_joints[\"elbow_joint\"]") && e.contains("outside the joint's limits"), "{e}");
    let mut s = base.clone();
    s.robots[0].initial_joints.insert("knee".into(), 0.0);
    let e = app_for(&s).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("\"knee\"") && e.contains("no such joint"), "{e}");
    let mut s = base.clone();
    s.robots[0].urdf = "../assets/robots/none.urdf".into();
    let e = app_for(&s).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("none.urdf") && e.contains("cannot read"), "{e}");
    // What the scene validator catches without the URDF.
    let mut s = base;
    s.robots[0].tool.as_mut().unwrap().nozzle = "hose".into();
    let errors = s.validate().unwrap_err();
    assert!(errors.iter().any(|e| e.field == "robots[0].tool.nozzle" && e.message.contains("\"hose\"")), "{errors:?}");
}

/// Skipping provably collision-free steps must not change a single bit, also with moving robot links whose
/// reach boxes are renewed as they go, and with tallies changing every step (step by step; the flight
/// plan against the step-by-step stages: `planned.rs`).
#[test]
fn skipping_free_flight_is_exact_with_moving_robots() {
    for name in ["boom_tunnel.ron", "robot_wall.ron"] {
        let mut scene = common::scene(name);
        scene.nozzles[0].nozzle.rate_per_s = 10_000.0;
        scene.simulation.duration_s = 1.2;
        scene.simulation.forecast = false;
        let run = |skip: bool| {
            let mut s = scene.clone();
            s.simulation.skip_free_flight = skip;
            let mut app = app_for(&s).unwrap();
            bevy_shotcrete::steps(app.world_mut(), s.simulation.step_count());
            let report = RunReport::from_world(app.world_mut(), "x", 1.0);
            (report.robot_exposure, report.obstacles, common::heightfield_bits(app.world_mut()))
        };
        let (skipped, tested) = (run(true), run(false));
        assert!(skipped.0.iter().map(|e| e.tally.impacts).sum::<u64>() > 0, "{name}: the robot is struck");
        assert_eq!(skipped.0, tested.0, "{name}: exposure");
        assert_eq!(skipped.1, tested.1, "{name}: obstacles");
        assert!(skipped.2 == tested.2, "{name}: heightfields differ");
    }
}

#[test]
fn a_carried_nozzle_is_given_the_velocity_of_its_path() {
    // robot_wall.ron's raster runs its passes along the wall's u axis (world x) at 0.6 m/s: along a pass
    // the velocity the drive gives the nozzle (which the emission adds to every particle, as
    // `footprint.rs` tests) is 0.6 m/s along x, and summed over the steps it is how far the nozzle went.
    let mut scene = common::scene("robot_wall.ron");
    scene.nozzles[0].nozzle.rate_per_s = 1_000.0;
    let mut app = app_for(&scene).unwrap();
    let dt = scene.simulation.dt_s;
    let (mut on_pass, mut run) = (0, None::<(DVec3, DVec3)>);
    for _ in 0..1500 {
        bevy_shotcrete::steps(app.world_mut(), 1);
        let world = app.world_mut();
        let mut q = world.query::<(&bevy_shotcrete::Nozzle, &GlobalTransform, &bevy_shotcrete::NozzleVelocity)>();
        let (_, global, velocity) = q.single(world).unwrap();
        let (at, v) = (global.translation().as_dvec3(), velocity.0);
        // Along a pass (moving in x, not stepping up in y). The joints move linearly between the path's IK
        // samples, which bends the tip's path off the straight pass a little: up to 2 % of the speed.
        if v.x.abs() > 0.3 && v.y.abs() < 1e-3 {
            on_pass += 1;
            assert!((v.length() - 0.6).abs() < 0.012 && v.z.abs() < 0.012, "{v:?}");
            // From the step the run began, the velocities summed are the displacement (the poses are for
            // the steps' middles, the velocities over the steps: half a step apart, and single precision).
            let (start, moved) = run.get_or_insert((at, DVec3::ZERO));
            assert!((at - *start - *moved).length() < 2e-5, "went {}, velocities sum to {moved}", at - *start);
            *moved += v * dt;
        } else {
            run = None;
        }
    }
    assert!(on_pass > 500, "{on_pass} steps on a pass");
}
