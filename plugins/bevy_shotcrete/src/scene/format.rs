//! The scene format: the typed structs a scene file is read into (every struct rejects unknown fields).
//! Their fields, units, defaults and ranges are listed in `docs/scene-format.md`.

use std::collections::BTreeMap;

use bevy::math::{DQuat, DVec3, EulerRot};
use serde::{Deserialize, Serialize};

use super::robots::{ObstacleSpec, RobotSpec};
use crate::physics::ballistics::Gravity;
use crate::physics::geometry::SurfaceShape;
use crate::physics::material::{
    Cohesion, Cushion, MaterialPreset, OrientationRebound, Rebound, Restitution, SurfaceMaterial,
};
use crate::settings::SimulationSettings;
use crate::stages::emit::{Nozzle, NozzleMotion};
use crate::surfaces::encasement::Encasement;
use crate::targets::{SprayTarget, TargetRegion};

use super::pose::Pose;

/// A whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    #[serde(default)]
    pub simulation: SimulationSettings,
    /// The acceleration of gravity in m/s^2 (world frame, Y up).
    #[serde(default = "default_gravity")]
    pub gravity: (f64, f64, f64),
    #[serde(default)]
    pub materials: BTreeMap<String, MaterialSpec>,
    #[serde(default)]
    pub surfaces: Vec<SurfaceSpec>,
    #[serde(default)]
    pub rebar_grids: Vec<RebarGridSpec>,
    #[serde(default)]
    pub nozzles: Vec<NozzleSpec>,
    /// What the lining must be, where ([`crate::targets`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub targets: Vec<TargetSpec>,
    /// Robots from URDF, spawned by `bevy_shotcrete_robot` ([`crate::scene::robots`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub robots: Vec<RobotSpec>,
    /// Rapier obstacles, spawned by `bevy_shotcrete_robot`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obstacles: Vec<ObstacleSpec>,
}

fn default_gravity() -> (f64, f64, f64) {
    let g = Gravity::default().0;
    (g.x, g.y, g.z)
}

/// A material: a bundled preset or one given in full.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum MaterialSpec {
    Preset(MaterialPreset),
    Custom {
        density_kg_m3: f64,
        rebound: Rebound,
        restitution: Restitution,
        #[serde(default)]
        cohesion: Option<Cohesion>,
        #[serde(default)]
        cushion: Option<Cushion>,
        #[serde(default)]
        orientation: Option<OrientationRebound>,
    },
}

impl MaterialSpec {
    pub fn material(&self) -> SurfaceMaterial {
        match self {
            MaterialSpec::Preset(p) => p.material(),
            MaterialSpec::Custom { density_kg_m3, rebound, restitution, cohesion, cushion, orientation } => {
                SurfaceMaterial {
                    density_kg_m3: *density_kg_m3,
                    rebound: rebound.clone(),
                    restitution: *restitution,
                    cohesion: *cohesion,
                    cushion: *cushion,
                    orientation: *orientation,
                }
            }
        }
    }
}

/// A spray surface.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceSpec {
    /// Unique; also the base of its output file names (letters, digits, `_`, `-`).
    pub name: String,
    pub shape: SurfaceShape,
    #[serde(default)]
    pub pose: Pose,
    /// A key of the scene's `materials`.
    pub material: String,
    pub cell_size_m: f64,
    /// A closed cylinder (a bar) encased by its own layer: the layer grows its radius section by section
    /// ([`crate::surfaces::encasement`]). `None`: the bar keeps its radius (the reference paper's model).
    #[serde(default)]
    pub encasement: Option<Encasement>,
}

impl SurfaceSpec {
    /// The surface's shape placed at its pose, as the scene spawns it.
    pub fn placed(&self) -> crate::physics::geometry::PlacedShape {
        let frame = crate::physics::geometry::Frame::new(DVec3::from(self.pose.translation), self.pose.rotation());
        crate::physics::geometry::PlacedShape::new(&self.shape, frame)
    }
}

/// A grid of reinforcement bars in a plane (the local XY plane of its pose): vertical bars (along local Y)
/// at local z = 0 and horizontal bars (along local X) in front of them at local z = one bar diameter,
/// as two tied layers of a mesh. Each bar becomes a cylinder surface `<name>_v<k>` or `<name>_h<k>`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RebarGridSpec {
    pub name: String,
    #[serde(default)]
    pub pose: Pose,
    /// Width (local X) and height (local Y) of the grid, in metres.
    pub size_m: (f64, f64),
    /// Spacing of the vertical bars (along X) and of the horizontal bars (along Y).
    pub spacing_m: (f64, f64),
    pub bar_diameter_m: f64,
    pub material: String,
    pub cell_size_m: f64,
    /// Every bar encased by its own layer ([`SurfaceSpec::encasement`]).
    #[serde(default)]
    pub encasement: Option<Encasement>,
}

/// The most bars one rebar grid may make.
pub const MAX_BARS_PER_GRID: f64 = 10_000.0;

impl RebarGridSpec {
    /// How many bars the grid makes (NaN when its sizes are not numbers).
    pub fn bar_count(&self) -> f64 {
        (self.size_m.0 / self.spacing_m.0).floor() + (self.size_m.1 / self.spacing_m.1).floor() + 2.0
    }

    /// Whether [`RebarGridSpec::bars`] may be called: a bar count in range.
    pub fn is_expandable(&self) -> bool {
        let n = self.bar_count();
        n.is_finite() && (0.0..=MAX_BARS_PER_GRID).contains(&n)
    }

    /// The bars as surfaces.
    pub fn bars(&self) -> Vec<SurfaceSpec> {
        let (w, h) = self.size_m;
        let (sx, sy) = self.spacing_m;
        let r = 0.5 * self.bar_diameter_m;
        let base = DVec3::from(self.pose.translation);
        let rot = self.pose.rotation();
        let count = |extent: f64, spacing: f64| (extent / spacing + 1e-9).floor() as usize + 1;
        let mut bars = Vec::new();
        let mut push = |name: String, local: DVec3, local_rot: DQuat, length: f64| {
            let translation = base + rot * local;
            let q = rot * local_rot;
            let (ax, ay, az) = q.to_euler(EulerRot::XYZ);
            bars.push(SurfaceSpec {
                name,
                shape: SurfaceShape::Cylinder { radius_m: r, length_m: length, arc_deg: (0.0, 360.0) },
                pose: Pose {
                    translation: (translation.x, translation.y, translation.z),
                    rotation_deg: (ax.to_degrees(), ay.to_degrees(), az.to_degrees()),
                    look_at: None,
                },
                material: self.material.clone(),
                cell_size_m: self.cell_size_m,
                encasement: self.encasement,
            });
        };
        let nx = count(w, sx);
        let x0 = -0.5 * (nx - 1) as f64 * sx;
        for k in 0..nx {
            push(format!("{}_v{k}", self.name), DVec3::new(x0 + k as f64 * sx, 0.0, 0.0), DQuat::IDENTITY, h);
        }
        let ny = count(h, sy);
        let y0 = -0.5 * (ny - 1) as f64 * sy;
        for k in 0..ny {
            let along_x = DQuat::from_rotation_z(std::f64::consts::FRAC_PI_2);
            push(format!("{}_h{k}", self.name), DVec3::new(0.0, y0 + k as f64 * sy, 2.0 * r), along_x, w);
        }
        bars
    }
}

/// A spray target: a region of a surface, the design thickness of the lining there and its tolerance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// Unique among the targets; also the base of its output file names (letters, digits, `_`, `-`).
    pub name: String,
    /// The surface's name (a rebar bar's too: `<grid>_v<k>`, `<grid>_h<k>`).
    pub surface: String,
    #[serde(default = "whole_surface")]
    pub region: TargetRegion,
    /// The design thickness, in metres.
    pub design_thickness_m: f64,
    /// `(minus, plus)`: how far below and above the design thickness still counts as covered, in metres.
    pub tolerance_m: (f64, f64),
}

fn whole_surface() -> TargetRegion {
    TargetRegion::Whole
}

impl TargetSpec {
    /// The target as the component holds it.
    pub fn target(&self) -> SprayTarget {
        SprayTarget {
            name: self.name.clone(),
            region: self.region.clone(),
            design_thickness_m: self.design_thickness_m,
            tolerance_m: self.tolerance_m,
        }
    }
}

/// A nozzle in the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NozzleSpec {
    pub name: String,
    /// The nozzle tip; its local -Z is the spray axis.
    #[serde(default)]
    pub pose: Pose,
    pub nozzle: Nozzle,
    #[serde(default)]
    pub motion: NozzleMotion,
    /// A path from a CSV file that the nozzle follows instead of its pose (motion `Fixed`, not carried by
    /// a robot). Driven by the robot plugins, which read the file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub toolpath: Option<super::toolpath::ToolpathSpec>,
}
