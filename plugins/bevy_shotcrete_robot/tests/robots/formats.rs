//! URDF as the field writes it, collision exclusion, joints started inside their limits, trajectories
//! out and back in, and toolpaths from CSV files (free nozzles and robots).

use std::path::{Path, PathBuf};

use bevy::prelude::*;
use bevy_shotcrete::export::{RobotReports, RobotTrajectories, RunReport, trajectory_csv, trajectory_json};
use bevy_shotcrete::scene::robots::RobotPath;
use bevy_shotcrete::scene::{Scene, ToolpathFrame, ToolpathSpec};
use bevy_shotcrete_robot::model::RobotModel;
use bevy_shotcrete_robot::spawn::wildcard_match;

use super::{app_for, common, joint, load_urdf};

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shotcrete_formats_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// What xacro leaves in a generated URDF besides links and joints.
const FIELD_URDF: &str = r#"<!-- generated from robot.urdf.xacro: <joint name="commented" type="hinge"/> -->
<link name="base"/><link name="upper"/><link name="finger_a"/><link name="finger_b"/>
<joint name="shoulder" type="revolute">
  <parent link="base"/><child link="upper"/><axis xyz="0 0 1"/>
  <limit lower="-2" upper="2" effort="10" velocity="1"/>
  <safety_controller soft_lower_limit="-1.9" soft_upper_limit="1.9" k_position="15" k_velocity="10"/>
  <calibration rising="0.0"/>
  <dynamics damping="0.5" friction="0.1"/>
</joint>
<joint name="finger_a_joint" type="prismatic">
  <parent link="upper"/><child link="finger_a"/><origin xyz="0.5 0 0"/><axis xyz="0 1 0"/>
  <limit lower="0" upper="0.04" effort="20" velocity="0.2"/>
</joint>
<joint name="finger_b_joint" type="prismatic">
  <parent link="upper"/><child link="finger_b"/><origin xyz="0.5 0 0"/><axis xyz="0 -1 0"/>
  <limit lower="-0.1" upper="0.1" effort="20" velocity="0.2"/>
  <mimic joint="finger_a_joint" multiplier="-2" offset="0.01"/>
</joint>
<transmission name="shoulder_trans">
  <type>transmission_interface/SimpleTransmission</type>
  <joint name="shoulder"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
  <actuator name="shoulder_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
</transmission>
<gazebo reference="upper"><material>Gazebo/Orange</material></gazebo>
<ros2_control name="arm" type="system">
  <hardware><plugin>mock_components/GenericSystem</plugin></hardware>
  <joint name="shoulder"><command_interface name="position"/><state_interface name="position"/></joint>
</ros2_control>"#;

#[test]
fn urdf_as_published_loads_and_mimic_joints_follow_theirs() {
    let model = load_urdf(FIELD_URDF, &[]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(model.joints.len(), 3, "the joints inside <transmission> and <ros2_control> are not joints");
    let b = model.joint("finger_b_joint").unwrap();
    let a = model.joint("finger_a_joint").unwrap();
    assert_eq!(model.joints[b].mimic.map(|m| (m.joint, m.multiplier, m.offset)), Some((a, -2.0, 0.01)));
    assert!(!model.joints[b].is_actuated() && model.joints[a].is_actuated());
    assert!(!model.joint_names().contains("finger_b_joint"), "{}", model.joint_names());
    let mut q = vec![0.3, 0.03, 0.0];
    model.apply_mimics(&mut q);
    assert_eq!(q[b], -2.0 * 0.03 + 0.01);
    let poses = bevy_shotcrete_robot::kinematics::link_poses(&model, &q);
    let finger = poses[model.link("finger_b").unwrap()].translation;
    // The second finger moves along its -Y by the mimicked position, in the shoulder's turned frame.
    let expected = bevy::math::DQuat::from_rotation_z(0.3) * bevy::math::DVec3::new(0.5, 0.05, 0.0);
    assert!((finger - expected).length() < 1e-12, "{finger}");
}

#[test]
fn urdf_mistakes_are_named_with_their_element() {
    let err = |body: &str| load_urdf(body, &[]).map(|_| ()).unwrap_err().to_string();
    let links = r#"<link name="a"/><link name="b"/>"#;
    let no_velocity = format!(
        r#"{links}<joint name="shoulder_pan_joint" type="revolute"><parent link="a"/><child link="b"/><limit lower="-1" upper="1" effort="1"/></joint>"#
    );
    let e = err(&no_velocity);
    assert!(
        e.contains("joint \"shoulder_pan_joint\"") && e.contains("has no velocity") && e.contains("robot.urdf"),
        "{e}"
    );
    let e = err(&format!(r#"{links}<joint name="j" type="revolute"><parent link="a"/><child link="b"/></joint>"#));
    assert!(e.contains("joint \"j\"") && e.contains("needs a <limit>"), "{e}");
    let e = err(&format!(r#"{links}<joint name="j"><parent link="a"/><child link="b"/></joint>"#));
    assert!(e.contains("joint \"j\" (line 3) has no type"), "{e}");
    let e = err(&format!(r#"{links}<joint name="j" type="fixed"><parent link="a"/></joint>"#));
    assert!(e.contains("joint \"j\"") && e.contains("no <child"), "{e}");
    let e = err(&format!(r#"{links}<xacro:include filename="arm.xacro"/>{}"#, joint("j", "revolute", "a", "b")));
    assert!(e.contains("xacro file") && e.contains("expand it first"), "{e}");
    let e = err(&format!(r#"<link name="a"/><link name="${{prefix}}b"/>{}"#, joint("j", "revolute", "a", "b")));
    assert!(e.contains("xacro file"), "{e}");
    let e = err(&format!(
        r#"{links}{}<link name="c"/><joint name="m" type="revolute"><parent link="b"/><child link="c"/><limit lower="-1" upper="1" effort="1" velocity="1"/><mimic joint="ghost"/></joint>"#,
        joint("j", "revolute", "a", "b")
    ));
    assert!(e.contains("joint \"m\"") && e.contains("<mimic joint=\"ghost\">"), "{e}");
    // What only the parser checks is named with its element too.
    let e = err(
        r#"<link name="a"/><link name="arm"><collision><geometry><cylinder radius="0.1"/></geometry></collision></link>"#,
    );
    assert!(e.contains("link \"arm\" (line 3)") && e.contains("urdf-rs") && e.contains("length"), "{e}");
    let e = err("<link name=\"a\"><broken></link>");
    assert!(e.contains("not well-formed XML"), "{e}");
    let lfs = b"version https://git-lfs.github.com/spec/v1\noid sha256:00\nsize 1\n";
    let mesh = r#"<link name="a"><collision><geometry><mesh filename="meshes/a.stl"/></geometry></collision></link>"#;
    let e = load_urdf(mesh, &[("meshes/a.stl", lfs)]).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("link \"a\"") && e.contains("Git LFS pointer"), "{e}");
}

#[test]
fn wildcards_match_whole_names() {
    for (p, t, m) in [
        ("panda_*_sc", "panda_link1_sc", true),
        ("panda_*_sc", "panda_link1", false),
        ("*finger*", "panda_leftfinger", true),
        ("link?", "link7", true),
        ("link?", "link10", false),
        ("wrist_1_link/0", "wrist_1_link/0", true),
        ("*", "", true),
        ("a*b*c", "aXbYbZc", true),
        ("a*b*c", "aXbYbZ", false),
        ("a*", "a*b", true),
        ("*_sc", "link1/elbow_sc", true),
    ] {
        assert_eq!(wildcard_match(p, t), m, "{p} against {t}");
    }
}

#[test]
fn excluded_collision_elements_are_left_out_and_reported() {
    let mut scene = common::scene("robot_wall.ron");
    scene.simulation.duration_s = 0.05;
    scene.robots[0].exclude_collision = vec!["wrist_*".into(), "base_link/0".into()];
    let app = app_for(&scene).unwrap_or_else(|e| panic!("{e}"));
    let r = &app.world().resource::<RobotReports>().0[0];
    assert_eq!(r.excluded_collisions, ["base_link/0", "wrist_1_link/0", "wrist_2_link/0", "wrist_3_link/0"]);
    let world = app.world();
    let names: Vec<String> = world
        .iter_entities()
        .filter_map(|e| e.get::<Name>().map(|n| n.as_str().to_owned()))
        .filter(|n| n.contains("_collision"))
        .collect();
    assert!(names.iter().all(|n| !n.starts_with("wrist_") && !n.starts_with("base_link")), "{names:?}");
    assert!(names.iter().any(|n| n.starts_with("forearm_link")), "{names:?}");
    scene.robots[0].exclude_collision = vec!["*_sc".into()];
    let e = app_for(&scene).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("robots[0].exclude_collision[0]") && e.contains("matches no link"), "{e}");
}

#[test]
fn joints_left_out_of_initial_joints_start_inside_their_limits() {
    let dir = temp_dir("clamp");
    let urdf = format!(
        r#"<?xml version="1.0"?><robot name="r"><link name="a"/><link name="b"/><link name="c"/>
<joint name="free" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
<joint name="bent" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 1 0"/><limit lower="0.2" upper="1.5" effort="1" velocity="1"/></joint>
<link name="d"/><joint name="follower" type="revolute"><parent link="c"/><child link="d"/><axis xyz="1 0 0"/><limit lower="0.6" upper="1.0" effort="1" velocity="1"/><mimic joint="free" offset="0.5"/></joint></robot>"#
    );
    std::fs::write(dir.join("r.urdf"), urdf).unwrap();
    let mut scene = common::scene("robot_wall.ron");
    scene.robots[0].urdf = dir.join("r.urdf").display().to_string();
    scene.robots[0].tool = None;
    scene.robots[0].initial_joints.clear();
    scene.robots[0].path = RobotPath::Hold;
    let app = app_for(&scene).unwrap_or_else(|e| panic!("{e}"));
    let r = &app.world().resource::<RobotReports>().0[0];
    // "free" may be 0 itself, but its follower (free + 0.5, within [0.6, 1.0]) needs it at 0.1 or more.
    let clamped: Vec<(&str, f64)> = r.clamped_initial_joints.iter().map(|c| (c.joint.as_str(), c.position)).collect();
    assert_eq!(clamped.len(), 2, "{clamped:?}");
    assert!(clamped[0].0 == "free" && (clamped[0].1 - 0.1).abs() < 1e-12, "{clamped:?}");
    assert_eq!(clamped[1], ("bent", 0.2));
    let t = &app.world().resource::<RobotTrajectories>().0[0];
    assert_eq!(t.joint_names, ["free", "bent", "follower"]);
    assert!(
        (t.positions[0][0] - 0.1).abs() < 1e-12 && t.positions[0][1] == 0.2 && (t.positions[0][2] - 0.6).abs() < 1e-12
    );
}

fn heightfields(app: &mut App) -> Vec<(String, Vec<u64>)> {
    let world = app.world_mut();
    let mut q = world.query::<(&Name, &bevy_shotcrete::Heightfield)>();
    let mut out: Vec<_> = q
        .iter(world)
        .map(|(n, h)| (n.as_str().to_owned(), h.thickness.iter().map(|x| x.to_bits()).collect()))
        .collect();
    out.sort();
    out
}

/// A short raster of robot_wall.ron.
fn short_raster() -> Scene {
    let mut scene = common::scene("robot_wall.ron");
    let RobotPath::Raster(raster) = &mut scene.robots[0].path else { panic!() };
    raster.u_m = (1.4, 1.6);
    raster.v_m = (0.8, 1.0);
    raster.start_s = 0.0;
    scene.nozzles[0].nozzle.rate_per_s = 10_000.0;
    scene
}

#[test]
fn a_written_trajectory_read_back_as_a_joint_path_gives_the_same_deposit() {
    let scene = short_raster();
    let steps = 900;
    let mut planned = app_for(&scene).unwrap();
    let record = planned.world().resource::<RobotTrajectories>().0[0].clone();
    assert!(record.times_s.len() > 10 && record.joint_names.len() == 6, "{:?}", record.joint_names);
    bevy_shotcrete::steps(planned.world_mut(), steps);
    let dir = temp_dir("trajectory");
    let csv = dir.join("arm_trajectory.csv");
    std::fs::write(&csv, trajectory_csv(&record, &csv).unwrap()).unwrap();
    let json = dir.join("arm_trajectory.json");
    std::fs::write(&json, trajectory_json(&record)).unwrap();
    let mut replay = scene.clone();
    replay.robots[0].path = RobotPath::Trajectory { file: csv.display().to_string() };
    let mut replayed = app_for(&replay).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(replayed.world().resource::<RobotTrajectories>().0[0], record, "the same trajectory, bit for bit");
    bevy_shotcrete::steps(replayed.world_mut(), steps);
    assert_eq!(heightfields(&mut planned), heightfields(&mut replayed), "the same deposit");
    let (a, b) =
        (RunReport::from_world(planned.world_mut(), "x", 1.0), RunReport::from_world(replayed.world_mut(), "x", 1.0));
    assert_eq!(a.robot_exposure, b.robot_exposure);
    // The ROS message: the same joints and positions, times to the nanosecond.
    let message: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(message["joint_names"].as_array().unwrap().len(), 6);
    assert_eq!(message["points"].as_array().unwrap().len(), record.times_s.len());
    replay.robots[0].path = RobotPath::Trajectory { file: json.display().to_string() };
    let from_json = app_for(&replay).unwrap_or_else(|e| panic!("{e}"));
    let t = &from_json.world().resource::<RobotTrajectories>().0[0];
    assert_eq!(t.positions, record.positions);
    assert!(t.times_s.iter().zip(&record.times_s).all(|(a, b)| (a - b).abs() < 1e-9));
    // A joint outside its limits, and an unknown joint, are named.
    std::fs::write(&csv, "time_s,elbow_joint\n0,9.0\n").unwrap();
    replay.robots[0].path = RobotPath::Trajectory { file: csv.display().to_string() };
    let e = app_for(&replay).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("row 1 (line 2), joint \"elbow_joint\": 9 is outside"), "{e}");
    std::fs::write(&csv, "time_s,knee\n0,0\n").unwrap();
    let e = app_for(&replay).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("joint \"knee\" is not a joint"), "{e}");
}

/// A free nozzle 1 m in front of a wall moving 1 m along x in 1 s, spraying at the wall.
const TOOLPATH_ROWS: &str = "time_s,x_m,y_m,z_m,dx,dy,dz\n0,-0.5,1.25,1.0,0,0,-1\n1,0.5,1.25,1.0,0,0,-1\n";

#[test]
fn a_free_nozzle_follows_its_toolpath_file() {
    let dir = temp_dir("toolpath");
    std::fs::write(dir.join("path.csv"), TOOLPATH_ROWS).unwrap();
    let mut scene = common::scene("wall.ron");
    scene.simulation.duration_s = 1.0;
    scene.nozzles.truncate(1);
    scene.nozzles[0].motion = Default::default();
    scene.nozzles[0].toolpath =
        Some(ToolpathSpec { file: "path.csv".into(), frame: ToolpathFrame::World, start_s: 0.0, sample_s: 0.02 });
    scene.targets.clear();
    scene.validate().unwrap();
    let mut app = bevy_shotcrete_robot::headless_app(&scene, &dir).unwrap_or_else(|e| panic!("{e}"));
    let nozzle = {
        let world = app.world_mut();
        world.query_filtered::<Entity, With<bevy_shotcrete_robot::drive::FollowedToolpath>>().single(world).unwrap()
    };
    for (steps, x) in [(250u64, -0.2505), (500, 0.2495)] {
        bevy_shotcrete::steps(app.world_mut(), steps);
        let g = app.world().get::<GlobalTransform>(nozzle).unwrap();
        let p = g.translation();
        // The middle of the step just taken: 0.5 ms before the clock (single precision).
        assert!((p.x as f64 - x).abs() < 1e-6 && (p.z - 1.0).abs() < 1e-5, "{p}");
        assert!((g.forward().as_vec3() - Vec3::NEG_Z).length() < 1e-5, "sprays along the path's direction");
    }
    // Spraying straight up (+Z), opposite to a nozzle's own axis: turned half round, not lost.
    std::fs::write(dir.join("path.csv"), "time_s,x_m,y_m,z_m,dx,dy,dz\n0,0,1,1,0,0,1\n").unwrap();
    let mut app = bevy_shotcrete_robot::headless_app(&scene, &dir).unwrap_or_else(|e| panic!("{e}"));
    bevy_shotcrete::steps(app.world_mut(), 2);
    let world = app.world_mut();
    let g = *world
        .query_filtered::<&GlobalTransform, With<bevy_shotcrete_robot::drive::FollowedToolpath>>()
        .single(world)
        .unwrap();
    assert!((g.forward().as_vec3() - Vec3::Z).length() < 1e-5, "{:?}", g.forward());
    // A bad row is named with its column.
    std::fs::write(dir.join("path.csv"), "time_s,x_m,y_m,z_m,dx,dy,dz\n0,0,1,1,0,0,-1\n1,0,one,1,0,0,-1\n").unwrap();
    let e = bevy_shotcrete_robot::headless_app(&scene, &dir).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("nozzles[0].toolpath.file") && e.contains("row 2 (line 3), column \"y_m\""), "{e}");
}

#[test]
fn a_robot_solves_a_toolpath_on_a_surface_and_its_nozzle_follows_it() {
    let dir = temp_dir("robot_toolpath");
    // Along the wall at v = 0.9 m, 0.6 m off it, over 2 s.
    std::fs::write(dir.join("surface.csv"), "time_s,u_m,v_m,standoff_m\n0,1.3,0.9,0.6\n1,1.5,0.9,0.6\n2,1.7,0.9,0.6\n")
        .unwrap();
    let mut scene = common::scene("robot_wall.ron");
    scene.simulation.duration_s = 2.0;
    scene.robots[0].path = RobotPath::Toolpath(ToolpathSpec {
        file: dir.join("surface.csv").display().to_string(),
        frame: ToolpathFrame::Surface { surface: "wall".into(), side: Default::default() },
        start_s: 0.0,
        sample_s: 0.02,
    });
    let mut app = app_for(&scene).unwrap_or_else(|e| panic!("{e}"));
    let r = app.world().resource::<RobotReports>().0[0].clone();
    // Three rows, solved every 0.02 s along the straight lines between them.
    assert!(r.unreachable.is_empty() && r.waypoints == 101, "{r:?}");
    bevy_shotcrete::steps(app.world_mut(), 500);
    let world = app.world_mut();
    let g = *world.query_filtered::<&GlobalTransform, With<bevy_shotcrete_robot::ToolMount>>().single(world).unwrap();
    // Wall centre x = 0 at u = 1.5; at 0.4995 s, between two rows, the nozzle is 0.0999 m along the
    // straight line, 0.6 m off the wall at z = 0.
    let p = g.translation();
    assert!((p.x as f64 - (-1.5 + 1.3 + 0.2 * 0.4995)).abs() < 1e-3, "{p}");
    assert!((p.y as f64 - 0.9).abs() < 1e-3 && (p.z as f64 - 0.6).abs() < 1e-3, "{p}");
}

#[test]
fn published_robot_parse_errors_name_the_file() {
    let e = RobotModel::load(Path::new("/nonexistent/robot.urdf")).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/robot.urdf") && e.contains("cannot read"), "{e}");
}

#[test]
fn inverse_kinematics_moves_a_mimic_joint_with_the_joint_it_follows() {
    // A planar arm whose elbow mimics its shoulder (elbow = 2 * shoulder - 0.2), then a free wrist.
    let body = r#"<link name="base"/><link name="upper"/><link name="fore"/><link name="tool"/>
<joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
<joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0.5 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/><mimic joint="shoulder" multiplier="2" offset="-0.2"/></joint>
<joint name="wrist" type="revolute"><parent link="fore"/><child link="tool"/><origin xyz="0.4 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>"#;
    let model = load_urdf(body, &[]).unwrap_or_else(|e| panic!("{e}"));
    let (s, e, w) = (model.joint("shoulder").unwrap(), model.joint("elbow").unwrap(), model.joint("wrist").unwrap());
    let tool = model.link("tool").unwrap();
    // The nozzle 0.1 m along the tool link's X, spraying along it.
    let offset =
        bevy_shotcrete_robot::model::Isometry::from_xyz_rpy([0.1, 0.0, 0.0], [0.0, std::f64::consts::FRAC_PI_2, 0.0]);
    let chain = bevy_shotcrete_robot::kinematics::ToolChain::new(&model, tool, offset);
    // A pose of the arm that satisfies the mimic, as the target.
    let mut q_true = vec![0.0; 3];
    q_true[s] = 0.4;
    q_true[w] = -0.7;
    model.apply_mimics(&mut q_true);
    let target = chain.nozzle_pose(&model, &q_true);
    let axis = target.rotation * bevy::math::DVec3::Z;
    let sol = chain.solve(
        &model,
        &[0.0; 3],
        target.translation,
        axis,
        bevy_shotcrete_robot::kinematics::IkTolerance::default(),
    );
    assert!(sol.reached, "{sol:?}");
    assert!((sol.q[e] - (2.0 * sol.q[s] - 0.2)).abs() < 1e-12, "the elbow follows: {:?}", sol.q);
    assert!((sol.q[s] - 0.4).abs() < 1e-3 && (sol.q[w] + 0.7).abs() < 1e-3, "{:?}", sol.q);
    // The elbow's limits [-3, 3] bound the shoulder to [-1.4, 1.6]: a clamp keeps both inside.
    let mut q = vec![0.0; 3];
    q[s] = 1.9;
    model.apply_mimics(&mut q);
    let e = model.mimic_outside_limits(&q).unwrap();
    assert!(e.contains("joint \"elbow\" follows \"shoulder\"") && e.contains("outside its limits [-3, 3]"), "{e}");
    bevy_shotcrete_robot::kinematics::clamp_to_limits(&model, &mut q);
    model.apply_mimics(&mut q);
    assert!((q[s] - 1.6).abs() < 1e-12 && model.mimic_outside_limits(&q).is_none(), "{q:?}");
}

#[test]
fn scene_obstacles_take_obj_and_collada_meshes() {
    use bevy_shotcrete::scene::robots::{ObstacleShape, ObstacleSpec};
    use bevy_shotcrete_robot::spawn::ColliderGeometry;
    let dir = temp_dir("obstacle_meshes");
    // A 0.5 m square plate as OBJ, scaled 2 x along X by the scene.
    std::fs::write(dir.join("plate.obj"), "v 0 0 0\nv 0.5 0 0\nv 0.5 0.5 0\nv 0 0.5 0\nf 1 2 3\nf 1 3 4\n").unwrap();
    let mut meshes = vec![("plate.obj".to_owned(), (2.0, 1.0, 1.0), [1.0, 0.5, 0.0])];
    // A published COLLADA mesh (Kinova's base, in metres), when the robot data is installed.
    if let Some(data) = super::data::robot_data() {
        let dae = data.join("kinova_description/meshes/base.dae");
        let expected = bevy_shotcrete_robot::mesh::read_mesh(&dae).unwrap();
        let (lo, hi) = bevy_shotcrete_robot::model::vertex_bounds(&expected.vertices);
        meshes.push((dae.display().to_string(), (1.0, 1.0, 1.0), (hi - lo).to_array()));
    }
    for (file, scale, extent) in meshes {
        let mut scene = common::scene("robot_wall.ron");
        scene.simulation.duration_s = 0.05;
        scene.robots[0].urdf = super::root().join("assets/robots/arm6/arm6.urdf").display().to_string();
        scene.obstacles = vec![ObstacleSpec {
            name: "plate".into(),
            shape: ObstacleShape::Mesh { file: file.clone(), scale },
            pose: Default::default(),
            material: "steel".into(),
        }];
        let mut app = bevy_shotcrete_robot::headless_app(&scene, &dir).unwrap_or_else(|e| panic!("{file}: {e}"));
        let world = app.world_mut();
        let mut q = world.query::<(&Name, &ColliderGeometry)>();
        let (_, geometry) = q.iter(world).find(|(n, _)| n.as_str() == "plate").expect("the obstacle's collider");
        let ColliderGeometry::Mesh { vertices, .. } = geometry else { panic!("{file}: a mesh") };
        let lo = vertices.iter().copied().fold(Vec3::INFINITY, Vec3::min);
        let hi = vertices.iter().copied().fold(Vec3::NEG_INFINITY, Vec3::max);
        for k in 0..3 {
            assert!(((hi - lo)[k] as f64 - extent[k]).abs() < 1e-6, "{file}: extent {:?} against {extent:?}", hi - lo);
        }
    }
    // A format the reader does not take is refused naming the field.
    let mut scene = common::scene("robot_wall.ron");
    scene.robots[0].urdf = super::root().join("assets/robots/arm6/arm6.urdf").display().to_string();
    scene.obstacles[0].shape = ObstacleShape::Mesh { file: "plate.ply".into(), scale: (1.0, 1.0, 1.0) };
    std::fs::write(dir.join("plate.ply"), "ply\n").unwrap();
    let e = bevy_shotcrete_robot::headless_app(&scene, &dir).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("obstacles[0].shape.file") && e.contains("unknown mesh format \"ply\""), "{e}");
}

#[test]
fn a_twin_without_robots_sprays_the_same_path() {
    let scene = short_raster();
    let mut with = app_for(&scene).unwrap();
    let mut twin = bevy_shotcrete_robot::spawn::twin_without_robots(&scene, &super::root().join("scenes"))
        .unwrap_or_else(|e| panic!("{e}"));
    let world = twin.world_mut();
    assert_eq!(world.query::<&bevy_shotcrete_robot::Robot>().iter(world).count(), 0, "no robot in the twin");
    for _ in 0..3 {
        bevy_shotcrete::steps(with.world_mut(), 250);
        bevy_shotcrete::steps(twin.world_mut(), 250);
        let world = with.world_mut();
        let a =
            *world.query_filtered::<&GlobalTransform, With<bevy_shotcrete_robot::ToolMount>>().single(world).unwrap();
        let world = twin.world_mut();
        let b = *world
            .query_filtered::<&GlobalTransform, With<bevy_shotcrete_robot::drive::FollowedToolpath>>()
            .single(world)
            .unwrap();
        // The robot's joints move linearly between samples, the twin's nozzle in a straight line between
        // the same poses: the two differ by the arc's sag over 0.02 s, far below a millimetre.
        assert!((a.translation() - b.translation()).length() < 1e-4, "{} against {}", a.translation(), b.translation());
        assert!((a.forward().as_vec3() - b.forward().as_vec3()).length() < 1e-4);
    }
    let (a, b) = (RunReport::from_world(with.world_mut(), "x", 1.0), RunReport::from_world(twin.world_mut(), "x", 1.0));
    assert_eq!(a.emitted.particles, b.emitted.particles);
    assert!(b.robot_exposure.is_empty() && !a.robot_exposure.is_empty());
}
