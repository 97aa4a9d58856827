//! `report.json`: the run's figures, every field described in `docs/outputs.md`.

use bevy::ecs::name::Name;
use bevy::ecs::prelude::*;
use serde::{Deserialize, Serialize};

use crate::particles::MassLedger;
use crate::particles::ParticlePool;
use crate::physics::ballistics::{Drag, Integrator};
use crate::physics::heightfield::{Heightfield, Splat};
use crate::schedule::SimulationClock;
use crate::settings::SimulationSettings;
use crate::surfaces::surface::{SpraySurface, SurfaceIndex, SurfaceTally};
use crate::targets::metrics::TargetReport;
use crate::targets::timeline::declared_targets;
use crate::targets::{SprayTargets, WasteReport};

/// Emission totals.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Emitted {
    pub particles: u64,
    pub mass_kg: f64,
}

/// One surface's results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfaceReport {
    pub name: String,
    /// "rectangle" or "cylinder".
    pub shape: String,
    /// Mass lying on the surface.
    pub deposited_mass_kg: f64,
    pub deposited_particles: u64,
    /// Particles that struck it (adhered or rebounded) and the rebounds among them.
    pub impacts: u64,
    pub rebounds: u64,
    /// Cohesion failures on this surface and the mass they shed.
    pub detachment_events: u64,
    pub detached_mass_kg: f64,
    /// The mass of its impacts (a particle striking twice counts twice) and the share of it that
    /// rebounded.
    pub impact_mass_kg: f64,
    pub rebound_mass_share: f64,
    pub mean_thickness_m: f64,
    pub max_thickness_m: f64,
    /// Cells along u and v.
    pub grid: [usize; 2],
    /// Cell size along u and v, in metres.
    pub cell_size_m: [f64; 2],
    /// The `.npy` file of thickness.
    pub heightfield: String,
    pub heat_map: String,
    pub hit_counts: String,
    /// The surface as a VTK structured grid in world coordinates (ParaView).
    pub vtk: String,
}

/// What struck one obstacle (a robot link or a scene obstacle).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExposureReport {
    /// The robot, for a link.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// The link's or obstacle's name.
    pub name: String,
    #[serde(flatten)]
    pub tally: crate::surfaces::obstacle::ObstacleTally,
}

/// A target of a robot's path that inverse kinematics could not reach within tolerance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnreachableTarget {
    /// Index of the waypoint (a joint waypoint, or a sample of a Cartesian path).
    pub waypoint: usize,
    /// When the path wanted the nozzle there, in seconds of simulated time.
    pub time_s: f64,
    /// The target nozzle position (world frame).
    pub target_m: [f64; 3],
    /// How far from it the best solution left the nozzle, in metres and degrees of spray axis.
    pub position_error_m: f64,
    pub angle_error_deg: f64,
}

/// A robot's path as planned for the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotReport {
    pub name: String,
    pub urdf: String,
    pub tool_link: String,
    /// When the path ends (the robot holds its last pose after).
    pub path_duration_s: f64,
    /// Wall-clock time of planning the path (inverse kinematics, reading path files), seconds: part of
    /// the run's `process_time_s`, not of its `wall_time_s`.
    #[serde(default)]
    pub planning_time_s: f64,
    /// Waypoints solved (joint waypoints, or samples of a Cartesian path).
    pub waypoints: usize,
    /// Worst errors of inverse kinematics over every target of a Cartesian path, reached or not.
    pub max_position_error_m: f64,
    pub max_angle_error_deg: f64,
    pub unreachable: Vec<UnreachableTarget>,
    /// Joints the scene's `initial_joints` left out whose 0 is outside their limits: they start at the
    /// nearer limit instead.
    #[serde(default)]
    pub clamped_initial_joints: Vec<ClampedJoint>,
    /// Collision elements left out of particle collision by `exclude_collision`, as `link/element`
    /// (the element's name, or its place in the link from 0).
    #[serde(default)]
    pub excluded_collisions: Vec<String>,
    /// The joint trajectory as simulated: `<robot>_trajectory.csv` (time and every moving joint) and
    /// `<robot>_trajectory.json` (ROS `trajectory_msgs/JointTrajectory`, the joints that move on their own).
    #[serde(default)]
    pub trajectory_csv: String,
    #[serde(default)]
    pub trajectory_json: String,
}

/// A joint moved into its limits at the start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClampedJoint {
    pub joint: String,
    /// Where it starts, radians or metres.
    pub position: f64,
}

/// A robot's joint trajectory, for the files a controller replays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrajectoryRecord {
    pub robot: String,
    /// The moving joints, in the model's order.
    pub joint_names: Vec<String>,
    /// Which of them move on their own (not URDF mimics): the joints of the JSON file.
    pub actuated: Vec<bool>,
    pub times_s: Vec<f64>,
    /// One position per joint of `joint_names` per time.
    pub positions: Vec<Vec<f64>>,
}

/// The robots' trajectories, filled by whoever spawned robots; written by `write_results`.
#[derive(bevy::ecs::resource::Resource, Clone, Debug, Default, PartialEq)]
pub struct RobotTrajectories(pub Vec<TrajectoryRecord>);

/// Robot sections of the report, filled by whoever spawned robots (`bevy_shotcrete_robot`).
#[derive(bevy::ecs::resource::Resource, Clone, Debug, Default, PartialEq)]
pub struct RobotReports(pub Vec<RobotReport>);

/// The version of `report.json`'s layout: it changes whenever a field is added, renamed or removed.
pub const REPORT_SCHEMA_VERSION: u32 = 3;

/// The run's report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// [`REPORT_SCHEMA_VERSION`] of the program that wrote it.
    pub schema_version: u32,
    /// The version of the program that wrote it (`shotcrete`'s, or this crate's for an embedding app).
    pub tool_version: String,
    /// The fingerprint of the scene as simulated, overrides applied ([`crate::scene::scene_hash`]): two
    /// reports with the same hash, tool version and schema come from the same input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_hash: Option<String>,
    /// The `--set PATH=VALUE` overrides, in order.
    #[serde(default)]
    pub overrides: Vec<String>,
    /// The scene file.
    pub scene: String,
    /// True when the run was interrupted: the figures cover the `steps` simulated before it stopped,
    /// consistently (the ledger closes), but not the scene's whole duration.
    pub partial: bool,
    pub seed: u64,
    pub dt_s: f64,
    pub steps: u64,
    pub sim_time_s: f64,
    /// Wall-clock time of the simulation steps (not of loading or writing).
    pub wall_time_s: f64,
    /// `sim_time_s / wall_time_s`.
    pub realtime_factor: f64,
    /// The whole process's wall time in seconds up to writing the report: loading the scene and robots,
    /// planning paths, simulating and writing the other files. `None` where the caller did not time it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub process_time_s: Option<f64>,
    pub integrator: Integrator,
    pub drag: Drag,
    pub splat: Splat,
    pub emitted: Emitted,
    /// Particles not emitted because the pool was full.
    pub held_back_particles: u64,
    pub held_back_mass_kg: f64,
    pub deposited_mass_kg: f64,
    /// Mass stuck to obstacles and robot links.
    pub obstacle_mass_kg: f64,
    pub airborne_particles: u64,
    pub airborne_mass_kg: f64,
    pub escaped_particles: u64,
    pub escaped_mass_kg: f64,
    pub out_of_bounds_particles: u64,
    /// Retired early because they could never reach a surface again.
    pub unreachable_particles: u64,
    pub expired_particles: u64,
    pub rebound_events: u64,
    /// Mass shed by cohesion failure (counted as airborne while it falls, deposited where it lands).
    pub fallout_mass_kg: f64,
    pub detachment_events: u64,
    /// Non-finite or out-of-range values caught before they entered the simulation (zero for a valid scene).
    pub numeric_faults: crate::particles::NumericFaults,
    /// `emitted - (deposited + on obstacles + airborne + escaped)`, kg: zero to rounding.
    pub mass_balance_residual_kg: f64,
    pub surfaces: Vec<SurfaceReport>,
    /// Robots and their planned paths.
    #[serde(default)]
    pub robots: Vec<RobotReport>,
    /// Per robot link: what struck it (rebound reaching the machine, or the spray itself).
    #[serde(default)]
    pub robot_exposure: Vec<ExposureReport>,
    /// Per scene obstacle (not part of a robot): what struck it.
    #[serde(default)]
    pub obstacles: Vec<ExposureReport>,
    /// Where the emitted mass went: on the targets, rebound, overspray, fall-out, on the machine, airborne.
    pub waste: WasteReport,
    /// The declared targets' figures.
    #[serde(default)]
    pub targets: Vec<TargetReport>,
    /// The timeline's CSV file, when one was recorded (`simulation.timeline_interval_s` > 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeline: Option<String>,
    /// The timeline's chart (`None` without a timeline, or where the DejaVu Sans font is not installed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeline_chart: Option<String>,
    /// The ParaView collection of every surface and nozzle path.
    pub paraview: String,
}

impl RunReport {
    /// Records where the run came from: the scene as simulated (its hash), the overrides and the tool's
    /// version.
    pub fn set_provenance(
        &mut self,
        scene: &crate::scene::Scene,
        overrides: &[crate::scene::Override],
        tool_version: &str,
    ) {
        self.scene_hash = Some(crate::scene::scene_hash(scene));
        self.overrides = overrides.iter().map(|o| o.to_string()).collect();
        self.tool_version = tool_version.to_owned();
    }

    /// Gathers the report from a simulated world.
    pub fn from_world(world: &mut World, scene: &str, wall_time_s: f64) -> RunReport {
        let settings = world.resource::<SimulationSettings>().clone();
        let clock = world.resource::<SimulationClock>().clone();
        let ledger = world.resource::<MassLedger>().clone();
        let (airborne_particles, airborne_mass_kg) = {
            let pool = world.resource::<ParticlePool>();
            (pool.airborne_len() as u64, pool.total_mass())
        };
        let order: Vec<Entity> = world.resource::<SurfaceIndex>().surfaces.iter().map(|s| s.entity).collect();
        let mut q = world.query::<(Option<&Name>, &SpraySurface, &Heightfield, &SurfaceTally)>();
        let surfaces = order
            .iter()
            .enumerate()
            .filter_map(|(k, &e)| q.get(world, e).ok().map(|r| (k, r)))
            .map(|(k, (name, surface, hf, tally))| {
                let name = name.map(|n| n.as_str().to_owned()).unwrap_or_else(|| format!("surface{k}"));
                SurfaceReport {
                    shape: match surface.shape {
                        crate::physics::geometry::SurfaceShape::Rectangle { .. } => "rectangle".into(),
                        crate::physics::geometry::SurfaceShape::Cylinder { .. } => "cylinder".into(),
                    },
                    deposited_mass_kg: tally.deposited_mass_kg,
                    deposited_particles: tally.deposited_particles,
                    impacts: tally.impacts,
                    rebounds: tally.rebounds,
                    detachment_events: tally.detachment_events,
                    detached_mass_kg: tally.detached_mass_kg,
                    impact_mass_kg: tally.impact_mass_kg,
                    rebound_mass_share: if tally.impact_mass_kg > 0.0 {
                        tally.rebound_mass_kg / tally.impact_mass_kg
                    } else {
                        0.0
                    },
                    mean_thickness_m: hf.mean_thickness(),
                    max_thickness_m: hf.max_thickness(),
                    grid: [hf.nu, hf.nv],
                    cell_size_m: [hf.du, hf.dv],
                    heightfield: format!("{name}.npy"),
                    heat_map: format!("{name}.png"),
                    hit_counts: format!("{name}_hits.png"),
                    vtk: format!("{name}.vts"),
                    name,
                }
            })
            .collect();
        let exposure: Vec<ExposureReport> = world
            .get_resource::<crate::surfaces::obstacle::ObstacleSet>()
            .map(|set| {
                set.obstacles
                    .iter()
                    .map(|o| ExposureReport { robot: o.robot.clone(), name: o.name.clone(), tally: o.tally.clone() })
                    .collect()
            })
            .unwrap_or_default();
        let waste = WasteReport::measure(&ledger, world.resource::<ParticlePool>());
        let targets = {
            let mut q = world.query::<(Entity, &SprayTargets, &Heightfield, Option<&Name>)>();
            let index = world.resource::<SurfaceIndex>();
            declared_targets(q.iter(world), index)
                .into_iter()
                .map(|(t, rect, hf, surface)| crate::targets::metrics::measure(hf, &rect, t, &surface))
                .collect()
        };
        let timeline = (settings.timeline_interval_s > 0.0).then(|| "timeline.csv".to_owned());
        RunReport {
            schema_version: REPORT_SCHEMA_VERSION,
            tool_version: env!("CARGO_PKG_VERSION").to_owned(),
            scene_hash: None,
            overrides: Vec::new(),
            waste,
            targets,
            timeline,
            timeline_chart: None,
            paraview: "scene.pvd".to_owned(),
            scene: scene.to_owned(),
            partial: false,
            seed: settings.seed,
            dt_s: settings.dt_s,
            steps: clock.steps,
            sim_time_s: clock.time_s,
            wall_time_s,
            // Finite even for a run too short to time, so the report stays valid JSON numbers.
            realtime_factor: clock.time_s / wall_time_s.max(1e-9),
            process_time_s: None,
            integrator: settings.integrator,
            drag: settings.drag,
            splat: settings.splat,
            emitted: Emitted { particles: ledger.emitted_particles, mass_kg: ledger.emitted_mass_kg },
            held_back_particles: ledger.held_back_particles,
            held_back_mass_kg: ledger.held_back_mass_kg,
            deposited_mass_kg: ledger.deposited_mass_kg,
            obstacle_mass_kg: ledger.obstacle_mass_kg,
            airborne_particles,
            airborne_mass_kg,
            escaped_particles: ledger.escaped_particles,
            escaped_mass_kg: ledger.escaped_mass_kg,
            out_of_bounds_particles: ledger.out_of_bounds_particles,
            unreachable_particles: ledger.unreachable_particles,
            expired_particles: ledger.expired_particles,
            rebound_events: ledger.rebound_events,
            fallout_mass_kg: ledger.fallout_mass_kg,
            detachment_events: ledger.detachment_events,
            numeric_faults: ledger.faults.clone(),
            mass_balance_residual_kg: ledger.residual(airborne_mass_kg),
            surfaces,
            robots: world.get_resource::<RobotReports>().map(|r| r.0.clone()).unwrap_or_default(),
            robot_exposure: exposure.iter().filter(|e| e.robot.is_some()).cloned().collect(),
            obstacles: exposure.into_iter().filter(|e| e.robot.is_none()).collect(),
        }
    }
}
