//! Robot descriptions as their makers publish them, from the `example-robot-data` package (PyPI; BSD
//! licensed, its licence files installed beside the robots): a Universal Robots UR10 (`<transmission>`
//! and `<gazebo>` blocks, comments, STL collision meshes), a Kinova Jaco j2s6s200 (COLLADA collision
//! meshes) and a Franka Panda (a `<mimic>` finger, `<safety_controller>`s). Each loads unmodified; its
//! forward kinematics matches a computation straight from the file's joint origins (matrices from the
//! XML, not through the crate's model); a raster in front of it is reachable and deposits.
//!
//! The package is found through `SHOTCRETE_ROBOT_DATA` (its `robots` folder) or Python's site-packages;
//! without it these tests say so and pass, unless `SHOTCRETE_REAL_ROBOTS=required` (as CI sets).

use std::collections::HashMap;
use std::path::Path;

use bevy::math::{DMat3, DVec3};
use bevy_shotcrete::export::RobotReports;
use bevy_shotcrete::scene::Scene;
use bevy_shotcrete_robot::kinematics::link_poses;
use bevy_shotcrete_robot::model::{JointKind, RobotModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::data::robot_data;

/// The published robots: URDF (relative to the data folder), the link that carries the nozzle, the
/// nozzle's offset along that link's Z, the links left out of collision (a gripper the lance replaces),
/// and how far from the wall the robot stands (within its reach: the Panda's is 0.86 m).
pub const PUBLISHED: [(&str, &str, f64, &[&str], f64); 3] = [
    ("ur_description/urdf/ur10_robot.urdf", "tool0", 0.1, &[], 1.2),
    ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", 0.1, &[], 1.1),
    ("panda_description/urdf/panda.urdf", "panda_link8", 0.1, &["panda_hand", "panda_*finger*"], 0.9),
];

/// A rotation matrix from URDF roll-pitch-yaw, written out entry by entry (Rz(yaw) Ry(pitch) Rx(roll)).
fn rpy_matrix(r: f64, p: f64, y: f64) -> DMat3 {
    let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
    DMat3::from_cols_array(&[
        cy * cp,
        sy * cp,
        -sp,
        cy * sp * sr - sy * cr,
        sy * sp * sr + cy * cr,
        cp * sr,
        cy * sp * cr + sy * sr,
        sy * sp * cr - cy * sr,
        cp * cr,
    ])
}

/// Rodrigues' rotation about a unit axis.
fn axis_angle(k: DVec3, a: f64) -> DMat3 {
    let kx = DMat3::from_cols(DVec3::new(0.0, k.z, -k.y), DVec3::new(-k.z, 0.0, k.x), DVec3::new(k.y, -k.x, 0.0));
    DMat3::IDENTITY + a.sin() * kx + (1.0 - a.cos()) * (kx * kx)
}

fn numbers(s: Option<&str>, default: [f64; 3]) -> [f64; 3] {
    let Some(s) = s else { return default };
    let v: Vec<f64> = s.split_whitespace().map(|x| x.parse().unwrap()).collect();
    [v[0], v[1], v[2]]
}

/// A joint as the file writes it.
struct FileJoint {
    kind: String,
    parent: String,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    mimic: Option<(String, f64, f64)>,
}

/// The pose (rotation, translation) of `link` in the root frame for joint positions by name, from the
/// URDF's XML alone.
fn pose_from_file(text: &str, link: &str, q: &HashMap<String, f64>) -> (DMat3, DVec3) {
    let doc = roxmltree::Document::parse(text).unwrap();
    let mut by_child = HashMap::new();
    for j in doc.root_element().children().filter(|n| n.has_tag_name("joint")) {
        let el = |name: &str| j.children().find(|c| c.has_tag_name(name));
        let origin = el("origin");
        by_child.insert(
            el("child").unwrap().attribute("link").unwrap().to_owned(),
            (
                j.attribute("name").unwrap().to_owned(),
                FileJoint {
                    kind: j.attribute("type").unwrap().to_owned(),
                    parent: el("parent").unwrap().attribute("link").unwrap().to_owned(),
                    xyz: numbers(origin.and_then(|o| o.attribute("xyz")), [0.0; 3]),
                    rpy: numbers(origin.and_then(|o| o.attribute("rpy")), [0.0; 3]),
                    axis: numbers(el("axis").and_then(|a| a.attribute("xyz")), [1.0, 0.0, 0.0]),
                    mimic: el("mimic").map(|m| {
                        let f = |a: &str, d: f64| m.attribute(a).map_or(d, |v| v.parse().unwrap());
                        (m.attribute("joint").unwrap().to_owned(), f("multiplier", 1.0), f("offset", 0.0))
                    }),
                },
            ),
        );
    }
    let (mut r, mut t) = (DMat3::IDENTITY, DVec3::ZERO);
    let mut current = link.to_owned();
    // From the link back to the root: pose = T(j1) T(j2) ... T(jn), built from the right.
    while let Some((name, j)) = by_child.get(&current) {
        let position = match &j.mimic {
            Some((master, m, o)) => m * q[master] + o,
            None => q.get(name).copied().unwrap_or(0.0),
        };
        let (jr, jt) = (rpy_matrix(j.rpy[0], j.rpy[1], j.rpy[2]), DVec3::from(j.xyz));
        let axis = DVec3::from(j.axis).normalize();
        let (mr, mt) = match j.kind.as_str() {
            "revolute" | "continuous" => (axis_angle(axis, position), DVec3::ZERO),
            "prismatic" => (DMat3::IDENTITY, axis * position),
            _ => (DMat3::IDENTITY, DVec3::ZERO),
        };
        // This joint's transform: origin then motion; the chain so far comes after it.
        let (lr, lt) = (jr * mr, jr * mt + jt);
        t = lr * t + lt;
        r = lr * r;
        current = j.parent.clone();
    }
    (r, t)
}

#[test]
fn published_urdfs_load_and_their_kinematics_match_the_files_joint_origins() {
    let Some(data) = robot_data() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(27);
    for (file, tool, ..) in PUBLISHED {
        let path = data.join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        let model = RobotModel::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let tool_link = model.link(tool).unwrap_or_else(|| panic!("{file}: no link {tool}"));
        let meshes: Vec<&Path> = model
            .links
            .iter()
            .flat_map(|l| &l.collisions)
            .filter_map(|c| match &c.shape {
                bevy_shotcrete_robot::model::CollisionShape::Mesh { file, .. } => Some(file.as_path()),
                _ => None,
            })
            .collect();
        assert!(!meshes.is_empty(), "{file}: collision meshes");
        match file {
            f if f.contains("ur10") => {
                assert!(text.contains("<transmission") && text.contains("<gazebo") && text.contains("<!--"));
                assert_eq!(model.joints.iter().filter(|j| j.is_actuated()).count(), 6);
            }
            f if f.contains("kinova") => {
                assert!(meshes.iter().all(|m| m.extension().unwrap() == "dae"), "COLLADA collision meshes");
            }
            _ => {
                let mimic = model.joints.iter().find(|j| j.mimic.is_some()).expect("the Panda's second finger");
                assert_eq!(mimic.name, "panda_finger_joint2");
            }
        }
        for _ in 0..20 {
            let mut q = vec![0.0; model.joints.len()];
            let mut by_name = HashMap::new();
            for (k, j) in model.joints.iter().enumerate() {
                if j.is_actuated() {
                    q[k] = match j.kind {
                        JointKind::Continuous => rng.random_range(-3.0..3.0),
                        _ => rng.random_range(j.lower..=j.upper),
                    };
                    by_name.insert(j.name.clone(), q[k]);
                }
            }
            model.apply_mimics(&mut q);
            let pose = link_poses(&model, &q)[tool_link];
            let (r, t) = pose_from_file(&text, tool, &by_name);
            assert!((pose.translation - t).length() < 1e-9, "{file}: {} against {t}", pose.translation);
            let m = DMat3::from_quat(pose.rotation);
            for c in 0..3 {
                assert!((m.col(c) - r.col(c)).length() < 1e-9, "{file}: rotation column {c}");
            }
        }
    }
}

/// A wall `distance` in front of the robot and a raster over a 0.4 m square of it at 1 m^3/h (a layer of
/// about 8 mm, well short of falling off), as a scene.
pub fn raster_scene(urdf: &Path, tool: &str, offset: f64, exclude: &[&str], distance: f64) -> String {
    let exclude: Vec<String> = exclude.iter().map(|e| format!("\"{e}\"")).collect();
    format!(
        r#"Scene(
    simulation: (dt_s: 0.001, duration_s: 6.0, seed: 1, pool_capacity: 200000, integrator: Analytic, drag: None,
        bounds: Some((min: (-4.0, -1.0, -1.0), max: (4.0, 4.0, 5.0))), max_lifetime_s: 3.0),
    gravity: (0.0, -9.81, 0.0),
    materials: {{"wet_mix": Preset(WetMix), "steel": Preset(MachineSteel)}},
    surfaces: [(name: "wall", shape: Rectangle(size_m: (3.0, 2.5)), pose: (translation: (0.0, 1.25, 0.0)),
        material: "wet_mix", cell_size_m: 0.02)],
    nozzles: [(name: "nozzle", nozzle: (aperture_diameter_m: 0.03, spread_deg: 12.0, speed_m_s: (min: 20.0, max: 30.0),
        rate_per_s: 10000.0, flow: VolumePerHour(m3_per_h: 1.0, density_kg_m3: 2300.0)))],
    robots: [(
        name: "arm",
        urdf: "{}",
        base: (translation: (0.0, 0.6, {distance}), rotation_deg: (0.0, 90.0, 0.0)),
        material: "steel",
        tool: Some((nozzle: "nozzle", link: "{tool}", xyz: (0.0, 0.0, {offset}))),
        exclude_collision: [{}],
        path: Raster((surface: "wall", u_m: (1.3, 1.7), v_m: (0.5, 0.9), standoff_m: 0.5, spacing: Overlap(0.5),
            speed_m_s: 0.5)),
    )],
)"#,
        urdf.display(),
        exclude.join(", ")
    )
}

#[test]
fn a_raster_in_front_of_each_published_robot_is_reachable_and_deposits() {
    let Some(data) = robot_data() else { return };
    for (file, tool, offset, exclude, distance) in PUBLISHED {
        let text = raster_scene(&data.join(file), tool, offset, exclude, distance);
        let scene = Scene::parse(&text, Path::new("published.ron")).unwrap_or_else(|e| panic!("{e}"));
        let mut app = bevy_shotcrete_robot::headless_app(&scene, Path::new(".")).unwrap_or_else(|e| panic!("{e}"));
        let r = app.world().resource::<RobotReports>().0[0].clone();
        assert!(r.unreachable.is_empty(), "{file}: {} targets out of reach", r.unreachable.len());
        assert!(r.max_position_error_m <= 1e-3 && r.max_angle_error_deg <= 0.5, "{file}: {r:?}");
        assert_eq!(r.excluded_collisions.is_empty(), exclude.is_empty(), "{file}: {:?}", r.excluded_collisions);
        let steps = ((r.path_duration_s + 0.3) / 0.001) as u64;
        bevy_shotcrete::steps(app.world_mut(), steps);
        let report = bevy_shotcrete::export::RunReport::from_world(app.world_mut(), "x", 1.0);
        let wall = &report.surfaces[0];
        let share = wall.deposited_mass_kg / report.emitted.mass_kg;
        eprintln!(
            "{file}: {:.2} kg of {:.2} kg on the wall, {:.3} kg on the machine",
            wall.deposited_mass_kg, report.emitted.mass_kg, report.waste.on_machine_kg
        );
        assert!(report.waste.on_machine_kg < 0.05 * report.emitted.mass_kg, "{file}: {:?}", report.waste);
        assert!(share > 0.8, "{file}: {share} of the emitted mass on the wall");
    }
}
