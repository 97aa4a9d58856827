//! Loading and validation: a syntax error is reported with the file, line and column; [`Scene::validate`]
//! reports every out-of-range value with the field's path and the allowed range.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use bevy::ecs::prelude::*;
use bevy::math::DVec3;

use super::robots::{ObstacleShape, PassSpacing, RobotPath};
use crate::physics::ballistics::Drag;
use crate::physics::geometry::SurfaceShape;
use crate::physics::heightfield::grid_size;
use crate::physics::material::{Rebound, ReboundCurve};
use crate::stages::emit::{ConeDistribution, Flow, Nozzle, NozzleMotion};

use super::format::*;
use super::pose::Pose;

pub use crate::physics::heightfield::MAX_CELLS_PER_SURFACE;
/// The most cells all heightfields of a scene may have together (about 800 MB).
pub const MAX_CELLS_TOTAL: f64 = 67_108_864.0;
/// The largest particle pool a scene may ask for (about 1.5 GB).
pub const MAX_POOL_CAPACITY: usize = 20_000_000;

/// A value out of its allowed range, by the path of its field.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// Why a scene could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("cannot read scene file {}: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{}:{line}:{col}: {message}", path.display())]
    Syntax { path: PathBuf, line: usize, col: usize, message: String },
    #[error("{}: invalid scene ({} problem{}):\n{}", path.display(), errors.len(), if errors.len() == 1 { "" } else { "s" },
        errors.iter().map(|e| format!("  - {e}")).collect::<Vec<_>>().join("\n"))]
    Invalid { path: PathBuf, errors: Vec<FieldError> },
}

impl Scene {
    /// Parses and validates RON text; `path` names the source in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Scene, SceneError> {
        let scene = Self::parse_unvalidated(text, path)?;
        scene.validate().map_err(|errors| SceneError::Invalid { path: path.to_owned(), errors })?;
        Ok(scene)
    }

    /// Parses RON text without range checks (call [`Scene::validate`] before use).
    pub fn parse_unvalidated(text: &str, path: &Path) -> Result<Scene, SceneError> {
        ron::Options::default().from_str(text).map_err(|e| SceneError::Syntax {
            path: path.to_owned(),
            line: e.span.start.line,
            col: e.span.start.col,
            message: e.code.to_string(),
        })
    }

    /// Reads a scene file's text.
    pub fn read(path: &Path) -> Result<String, SceneError> {
        std::fs::read_to_string(path).map_err(|source| SceneError::Read { path: path.to_owned(), source })
    }

    /// Reads, parses and validates a scene file.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        Self::parse(&Self::read(path)?, path)
    }

    /// The scene as RON text.
    pub fn to_ron(&self) -> String {
        ron::ser::to_string_pretty(self, ron::ser::PrettyConfig::default().struct_names(true))
            .expect("scene serialises")
    }

    /// Every surface, rebar grids expanded into bars. A grid that would make more than
    /// [`MAX_BARS_PER_GRID`] bars (which validation refuses) is left out: expanding it alone could take all
    /// the memory there is.
    pub fn all_surfaces(&self) -> Vec<SurfaceSpec> {
        let mut all = self.surfaces.clone();
        for grid in self.rebar_grids.iter().filter(|g| g.is_expandable()) {
            all.extend(grid.bars());
        }
        all
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), Vec<FieldError>> {
        let mut v = Validator::default();
        self.validate_simulation(&mut v);
        for (name, m) in &self.materials {
            let f = format!("materials[\"{name}\"]");
            if let MaterialSpec::Custom { density_kg_m3, rebound, restitution, cohesion, cushion, orientation } = m {
                if let Some(o) = orientation {
                    v.range(&format!("{f}.orientation.floor_factor"), o.floor_factor, 0.0, 10.0, "");
                    v.range(&format!("{f}.orientation.overhead_factor"), o.overhead_factor, 0.0, 10.0, "");
                }
                if let Some(c) = cohesion {
                    // Infinite h_max is allowed: it switches failure off.
                    for (k, h) in [("h_max_wall_m", c.h_max_wall_m), ("h_max_overhead_m", c.h_max_overhead_m)] {
                        #[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN fails too
                        if !(h > 0.0) {
                            v.push(
                                &format!("{f}.cohesion.{k}"),
                                format!("{h} must be > 0 m (inf switches failure off)"),
                            );
                        }
                    }
                    v.range(&format!("{f}.cohesion.hardening_per_s"), c.hardening_per_s, 0.0, 1e3, "1/s");
                    if let crate::physics::material::FailureCriterion::LayerLimit { patch_m } = c.criterion {
                        v.range(&format!("{f}.cohesion.criterion.patch_m"), patch_m, 1e-4, 10.0, "m");
                    }
                }
                if let Some(c) = cushion {
                    v.range(&format!("{f}.cushion.thickness_m"), c.thickness_m, 1e-6, 10.0, "m");
                    v.range(&format!("{f}.cushion.substrate_factor"), c.substrate_factor, 0.0, 10.0, "");
                    v.range(&format!("{f}.cushion.layer_factor"), c.layer_factor, 0.0, 10.0, "");
                }
                v.range(&format!("{f}.density_kg_m3"), *density_kg_m3, 1.0, 100_000.0, "kg/m^3");
                if let Rebound::Curve(curve) = rebound {
                    v.curve(&format!("{f}.rebound"), curve);
                }
                v.range(&format!("{f}.restitution.normal"), restitution.normal, 0.0, 1.0, "");
                v.range(&format!("{f}.restitution.tangential"), restitution.tangential, 0.0, 1.0, "");
            }
        }
        let mut names = BTreeSet::new();
        let mut total_cells = 0.0;
        for (i, s) in self.surfaces.iter().enumerate() {
            total_cells += self.validate_surface(&mut v, &format!("surfaces[{i}]"), s, &mut names);
        }
        for (i, g) in self.rebar_grids.iter().enumerate() {
            let f = format!("rebar_grids[{i}]");
            v.name(&format!("{f}.name"), &g.name);
            v.pose(&format!("{f}.pose"), &g.pose);
            v.range(&format!("{f}.size_m.0"), g.size_m.0, 1e-3, 1e4, "m");
            v.range(&format!("{f}.size_m.1"), g.size_m.1, 1e-3, 1e4, "m");
            v.range(&format!("{f}.spacing_m.0"), g.spacing_m.0, 1e-3, 1e4, "m");
            v.range(&format!("{f}.spacing_m.1"), g.spacing_m.1, 1e-3, 1e4, "m");
            v.range(&format!("{f}.bar_diameter_m"), g.bar_diameter_m, 1e-4, 1.0, "m");
            if v.errors.is_empty() {
                if !g.is_expandable() {
                    let bars = g.bar_count();
                    v.push(&format!("{f}.spacing_m"), format!("makes {bars} bars; at most 10000 are allowed"));
                } else {
                    for bar in g.bars() {
                        total_cells += self.validate_surface(&mut v, &f, &bar, &mut names);
                    }
                }
            }
        }
        if total_cells > MAX_CELLS_TOTAL {
            v.push("surfaces", format!("heightfields need {total_cells:.0} cells in all; at most {MAX_CELLS_TOTAL:.0} fit in memory (use larger cell_size_m)"));
        }
        let mut nozzle_names = BTreeSet::new();
        for (i, n) in self.nozzles.iter().enumerate() {
            let f = format!("nozzles[{i}]");
            v.name(&format!("{f}.name"), &n.name);
            if !nozzle_names.insert(n.name.clone()) {
                v.push(&format!("{f}.name"), format!("\"{}\" is used by another nozzle", n.name));
            }
            v.pose(&format!("{f}.pose"), &n.pose);
            validate_nozzle(&mut v, &format!("{f}.nozzle"), &n.nozzle);
            validate_motion(&mut v, &format!("{f}.motion"), &n.motion);
            if let Some(t) = &n.toolpath {
                if n.motion != NozzleMotion::Fixed {
                    v.push(&format!("{f}.toolpath"), "a nozzle following a toolpath needs motion Fixed".into());
                }
                if self.robots.iter().any(|r| r.tool.as_ref().is_some_and(|tool| tool.nozzle == n.name)) {
                    v.push(
                        &format!("{f}.toolpath"),
                        format!("\"{}\" is carried by a robot: give the toolpath to the robot's path", n.name),
                    );
                }
                self.validate_toolpath(&mut v, &format!("{f}.toolpath"), t);
            }
        }
        self.validate_rigs(&mut v);
        self.validate_targets(&mut v);
        if v.errors.is_empty() { Ok(()) } else { Err(v.errors) }
    }

    fn validate_targets(&self, v: &mut Validator) {
        let surfaces = self.all_surfaces();
        let mut names = BTreeSet::new();
        for (i, t) in self.targets.iter().enumerate() {
            let f = format!("targets[{i}]");
            v.name(&format!("{f}.name"), &t.name);
            if !names.insert(t.name.clone()) {
                v.push(&format!("{f}.name"), format!("\"{}\" is used by another target", t.name));
            }
            v.range(&format!("{f}.design_thickness_m"), t.design_thickness_m, 1e-4, 10.0, "m");
            v.range(&format!("{f}.tolerance_m.0"), t.tolerance_m.0, 0.0, t.design_thickness_m.max(0.0), "m");
            v.range(&format!("{f}.tolerance_m.1"), t.tolerance_m.1, 0.0, 10.0, "m");
            match surfaces.iter().find(|s| s.name == t.surface) {
                None => {
                    let mut known: Vec<_> = surfaces.iter().map(|s| format!("\"{}\"", s.name)).collect();
                    known.truncate(12);
                    v.push(
                        &format!("{f}.surface"),
                        format!("no surface is named \"{}\" (surfaces: {})", t.surface, known.join(", ")),
                    );
                }
                Some(s) => {
                    if let Err(e) = t.region.uv_rect(&s.shape) {
                        v.push(&format!("{f}.region"), e);
                    }
                }
            }
        }
    }

    /// The checks of a toolpath that need no file (the robot plugins read it, and name its rows).
    fn validate_toolpath(&self, v: &mut Validator, field: &str, t: &super::toolpath::ToolpathSpec) {
        if t.file.trim().is_empty() {
            v.push(&format!("{field}.file"), "must name a CSV file".into());
        }
        v.range(&format!("{field}.start_s"), t.start_s, 0.0, 1e6, "s");
        v.range(&format!("{field}.sample_s"), t.sample_s, 1e-4, 1.0, "s");
        if let super::toolpath::ToolpathFrame::Surface { surface, .. } = &t.frame
            && !self.all_surfaces().iter().any(|s| &s.name == surface)
        {
            v.push(&format!("{field}.frame.Surface.surface"), format!("\"{surface}\" is not a surface of the scene"));
        }
    }

    fn material_known(&self, v: &mut Validator, field: &str, key: &str) {
        if !self.materials.contains_key(key) {
            let known: Vec<_> = self.materials.keys().map(|k| format!("\"{k}\"")).collect();
            v.push(field, format!("\"{key}\" is not in materials (known: {})", known.join(", ")));
        }
    }

    /// Robots and obstacles: what can be checked without their URDFs and meshes.
    fn validate_rigs(&self, v: &mut Validator) {
        let mut names = BTreeSet::new();
        let surfaces = self.all_surfaces();
        let mut mounted = BTreeSet::new();
        for (i, r) in self.robots.iter().enumerate() {
            let f = format!("robots[{i}]");
            v.name(&format!("{f}.name"), &r.name);
            if !names.insert(r.name.clone()) {
                v.push(&format!("{f}.name"), format!("\"{}\" is used by another robot or obstacle", r.name));
            }
            if r.urdf.trim().is_empty() {
                v.push(&format!("{f}.urdf"), "must name a URDF file".into());
            }
            v.pose(&format!("{f}.base"), &r.base);
            self.material_known(v, &format!("{f}.material"), &r.material);
            for (joint, &q) in &r.initial_joints {
                v.range(&format!("{f}.initial_joints[\"{joint}\"]"), q, -1e3, 1e3, "rad or m");
            }
            v.range(&format!("{f}.collider_sync_s"), r.collider_sync_s, 1e-6, 10.0, "s");
            for (k, pattern) in r.exclude_collision.iter().enumerate() {
                if pattern.trim().is_empty() {
                    v.push(&format!("{f}.exclude_collision[{k}]"), "must be a link name or pattern".into());
                }
            }
            if let Some(tool) = &r.tool {
                let tf = format!("{f}.tool");
                match self.nozzles.iter().find(|n| n.name == tool.nozzle) {
                    None => {
                        let known: Vec<_> = self.nozzles.iter().map(|n| format!("\"{}\"", n.name)).collect();
                        v.push(
                            &format!("{tf}.nozzle"),
                            format!("\"{}\" is not a nozzle of the scene (known: {})", tool.nozzle, known.join(", ")),
                        );
                    }
                    Some(n) if n.motion != NozzleMotion::Fixed => v.push(
                        &format!("{tf}.nozzle"),
                        format!(
                            "\"{}\" has a scripted motion; a nozzle on a robot moves with the robot (use Fixed)",
                            n.name
                        ),
                    ),
                    Some(_) => {}
                }
                if !mounted.insert(tool.nozzle.clone()) {
                    v.push(&format!("{tf}.nozzle"), format!("\"{}\" is already carried by another robot", tool.nozzle));
                }
                v.vec3(&format!("{tf}.xyz"), tool.xyz, 1e3);
                v.vec3(&format!("{tf}.rpy"), tool.rpy, 1e3);
            }
            match &r.path {
                RobotPath::Hold => {}
                RobotPath::Joints { waypoints } => {
                    if waypoints.is_empty() {
                        v.push(&format!("{f}.path.waypoints"), "needs at least one waypoint".into());
                    }
                    let mut last = f64::NEG_INFINITY;
                    for (k, w) in waypoints.iter().enumerate() {
                        let wf = format!("{f}.path.waypoints[{k}]");
                        v.range(&format!("{wf}.time_s"), w.time_s, 0.0, 1e6, "s");
                        #[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN fails too
                        if !(w.time_s > last) && k > 0 {
                            v.push(
                                &format!("{wf}.time_s"),
                                format!("{} must be after the previous waypoint's {last}", w.time_s),
                            );
                        }
                        last = w.time_s;
                        for (joint, &q) in &w.positions {
                            v.range(&format!("{wf}.positions[\"{joint}\"]"), q, -1e3, 1e3, "rad or m");
                        }
                    }
                }
                RobotPath::Toolpath(t) => {
                    if r.tool.is_none() {
                        v.push(&format!("{f}.path"), "a Toolpath moves the nozzle: the robot needs a tool".into());
                    }
                    self.validate_toolpath(v, &format!("{f}.path"), t);
                }
                RobotPath::Trajectory { file } => {
                    if file.trim().is_empty() {
                        v.push(&format!("{f}.path.file"), "must name a trajectory file (.csv or .json)".into());
                    }
                }
                RobotPath::Raster(p) => {
                    let pf = format!("{f}.path");
                    if r.tool.is_none() {
                        v.push(&pf, "a Raster path moves the nozzle: the robot needs a tool".into());
                    }
                    match surfaces.iter().find(|s| s.name == p.surface) {
                        None => {
                            v.push(&format!("{pf}.surface"), format!("\"{}\" is not a surface of the scene", p.surface))
                        }
                        Some(s) => {
                            let e = s.shape.extent();
                            for (axis, (lo, hi), size) in [("u_m", p.u_m, e.x), ("v_m", p.v_m, e.y)] {
                                let ok = lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= size + 1e-9;
                                if !ok {
                                    v.push(
                                        &format!("{pf}.{axis}"),
                                        format!(
                                            "({lo}, {hi}) must be an interval within [0, {size}] m of surface \"{}\"",
                                            s.name
                                        ),
                                    );
                                }
                            }
                        }
                    }
                    v.range(&format!("{pf}.standoff_m"), p.standoff_m, 0.0, 100.0, "m");
                    v.range(&format!("{pf}.speed_m_s"), p.speed_m_s, 1e-3, 100.0, "m/s");
                    v.range(&format!("{pf}.start_s"), p.start_s, 0.0, 1e6, "s");
                    v.range(&format!("{pf}.sample_s"), p.sample_s, 1e-4, 1.0, "s");
                    match p.spacing {
                        PassSpacing::Distance(d) => v.range(&format!("{pf}.spacing.Distance"), d, 1e-3, 100.0, "m"),
                        PassSpacing::Overlap(o) => v.range(&format!("{pf}.spacing.Overlap"), o, 0.0, 0.95, ""),
                    }
                    if let Some(e) = p.ellipse {
                        v.range(&format!("{pf}.ellipse.length_m"), e.length_m, 0.0, 10.0, "m");
                        v.range(&format!("{pf}.ellipse.height_m"), e.height_m, 0.0, 10.0, "m");
                        v.range(&format!("{pf}.ellipse.advance_per_loop_m"), e.advance_per_loop_m, 1e-3, 10.0, "m");
                    }
                }
            }
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            let f = format!("obstacles[{i}]");
            v.name(&format!("{f}.name"), &o.name);
            if !names.insert(o.name.clone()) {
                v.push(&format!("{f}.name"), format!("\"{}\" is used by another robot or obstacle", o.name));
            }
            v.pose(&format!("{f}.pose"), &o.pose);
            self.material_known(v, &format!("{f}.material"), &o.material);
            match &o.shape {
                ObstacleShape::Box { size_m } => {
                    for (c, x) in [("0", size_m.0), ("1", size_m.1), ("2", size_m.2)] {
                        v.range(&format!("{f}.shape.size_m.{c}"), x, 1e-4, 1e4, "m");
                    }
                }
                ObstacleShape::Cylinder { radius_m, length_m } => {
                    v.range(&format!("{f}.shape.radius_m"), *radius_m, 1e-4, 1e4, "m");
                    v.range(&format!("{f}.shape.length_m"), *length_m, 1e-4, 1e4, "m");
                }
                ObstacleShape::Sphere { radius_m } => {
                    v.range(&format!("{f}.shape.radius_m"), *radius_m, 1e-4, 1e4, "m")
                }
                ObstacleShape::Mesh { file, scale } => {
                    if file.trim().is_empty() {
                        v.push(&format!("{f}.shape.file"), "must name an STL file".into());
                    }
                    for (c, x) in [("0", scale.0), ("1", scale.1), ("2", scale.2)] {
                        v.range(&format!("{f}.shape.scale.{c}"), x, 1e-6, 1e6, "");
                    }
                }
            }
        }
    }

    fn validate_simulation(&self, v: &mut Validator) {
        let s = &self.simulation;
        v.range("simulation.dt_s", s.dt_s, 1e-6, 0.05, "s");
        v.range("simulation.duration_s", s.duration_s, 0.0, 1e6, "s");
        v.range("simulation.max_lifetime_s", s.max_lifetime_s, 1e-3, 1e6, "s");
        v.range("simulation.detachment_interval_s", s.detachment_interval_s, 0.0, 1e3, "s");
        v.range("simulation.timeline_interval_s", s.timeline_interval_s, 0.0, 1e6, "s");
        v.range("simulation.detach_speed_m_s", s.detach_speed_m_s, 0.0, 100.0, "m/s");
        v.range("simulation.rest_speed_m_s", s.rest_speed_m_s, 0.0, 100.0, "m/s");
        if s.pool_capacity < 1 || s.pool_capacity > MAX_POOL_CAPACITY {
            v.push("simulation.pool_capacity", format!("{} is outside [1, {MAX_POOL_CAPACITY}]", s.pool_capacity));
        }
        if s.max_impacts_per_step < 1 || s.max_impacts_per_step > 1000 {
            v.push("simulation.max_impacts_per_step", format!("{} is outside [1, 1000]", s.max_impacts_per_step));
        }
        v.vec3("gravity", self.gravity, 1000.0);
        match s.drag {
            Drag::None => {}
            Drag::Linear { rate_per_s } => v.range("simulation.drag.rate_per_s", rate_per_s, 0.0, 1e6, "1/s"),
            Drag::Quadratic { coefficient_per_m } => {
                v.range("simulation.drag.coefficient_per_m", coefficient_per_m, 0.0, 1e3, "1/m")
            }
        }
        if let Some(b) = s.bounds {
            v.vec3("simulation.bounds.min", b.min, 1e7);
            v.vec3("simulation.bounds.max", b.max, 1e7);
            if !(b.min.0 < b.max.0 && b.min.1 < b.max.1 && b.min.2 < b.max.2) {
                v.push("simulation.bounds", "min must be below max on every axis".into());
            }
        }
    }

    /// Validates one surface; returns its cell count (0 when it is invalid).
    fn validate_surface(&self, v: &mut Validator, f: &str, s: &SurfaceSpec, names: &mut BTreeSet<String>) -> f64 {
        let before = v.errors.len();
        v.name(&format!("{f}.name"), &s.name);
        if !names.insert(s.name.clone()) {
            v.push(&format!("{f}.name"), format!("\"{}\" is used by another surface", s.name));
        }
        if !self.materials.contains_key(&s.material) {
            let known: Vec<_> = self.materials.keys().map(|k| format!("\"{k}\"")).collect();
            v.push(
                &format!("{f}.material"),
                format!("\"{}\" is not in materials (known: {})", s.material, known.join(", ")),
            );
        }
        v.pose(&format!("{f}.pose"), &s.pose);
        if let Some(e) = s.encasement {
            v.range(&format!("{f}.encasement.section_m"), e.section_m, 1e-4, 1e5, "m");
            v.range(&format!("{f}.encasement.max_growth_m"), e.max_growth_m, 0.0, 10.0, "m");
            let closed = matches!(s.shape, SurfaceShape::Cylinder { arc_deg, .. } if arc_deg.1 - arc_deg.0 >= 360.0);
            if !closed {
                v.push(
                    &format!("{f}.encasement"),
                    "only a closed cylinder (a bar, arc_deg spanning 360) is encased".into(),
                );
            }
        }
        match s.shape {
            SurfaceShape::Rectangle { size_m } => {
                v.range(&format!("{f}.shape.size_m.0"), size_m.0, 1e-4, 1e5, "m");
                v.range(&format!("{f}.shape.size_m.1"), size_m.1, 1e-4, 1e5, "m");
            }
            SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => {
                v.range(&format!("{f}.shape.radius_m"), radius_m, 1e-5, 1e4, "m");
                v.range(&format!("{f}.shape.length_m"), length_m, 1e-4, 1e5, "m");
                v.range(&format!("{f}.shape.arc_deg.0"), arc_deg.0, -360.0, 360.0, "deg");
                let span = arc_deg.1 - arc_deg.0;
                if !(span > 0.0 && span <= 360.0) {
                    v.push(&format!("{f}.shape.arc_deg"), format!("end - start = {span} deg is outside (0, 360]"));
                }
            }
        }
        v.range(&format!("{f}.cell_size_m"), s.cell_size_m, 1e-5, 1e3, "m");
        if v.errors.len() > before {
            return 0.0;
        }
        let e = s.shape.extent();
        let cells = (e.x / s.cell_size_m).round().max(1.0) * (e.y / s.cell_size_m).round().max(1.0);
        if cells > MAX_CELLS_PER_SURFACE {
            v.push(
                &format!("{f}.cell_size_m"),
                format!(
                    "{} m gives {cells:.0} cells; at most {MAX_CELLS_PER_SURFACE:.0} are allowed per surface",
                    s.cell_size_m
                ),
            );
            return 0.0;
        }
        let (nu, nv) = grid_size(e, s.cell_size_m);
        (nu * nv) as f64
    }
}

fn validate_nozzle(v: &mut Validator, f: &str, n: &Nozzle) {
    v.range(&format!("{f}.aperture_diameter_m"), n.aperture_diameter_m, 0.0, 1.0, "m");
    if !(n.spread_deg.is_finite() && n.spread_deg >= 0.0 && n.spread_deg < 180.0) {
        v.push(&format!("{f}.spread_deg"), format!("{} is outside [0, 180) deg", n.spread_deg));
    }
    if let crate::stages::emit::SpeedProfile::EdgeFalloff { edge_fraction } = n.speed_profile {
        v.range(&format!("{f}.speed_profile.edge_fraction"), edge_fraction, 1e-3, 1.0, "");
    }
    if let ConeDistribution::Gaussian { sigma_deg } = n.cone {
        v.range(&format!("{f}.cone.sigma_deg"), sigma_deg, 1e-3, 90.0, "deg");
    }
    v.range(&format!("{f}.speed_m_s.min"), n.speed_m_s.min, 0.0, 1000.0, "m/s");
    v.range(&format!("{f}.speed_m_s.max"), n.speed_m_s.max, 0.0, 1000.0, "m/s");
    if n.speed_m_s.min > n.speed_m_s.max {
        v.push(&format!("{f}.speed_m_s"), format!("min {} exceeds max {}", n.speed_m_s.min, n.speed_m_s.max));
    }
    v.range(&format!("{f}.rate_per_s"), n.rate_per_s, 0.0, 1e8, "particles/s");
    if let Some((on, off)) = n.active_s {
        v.range(&format!("{f}.active_s.0"), on, 0.0, 1e6, "s");
        v.range(&format!("{f}.active_s.1"), off, 0.0, 1e6, "s");
        if on > off {
            v.push(&format!("{f}.active_s"), format!("starts at {on} s after it ends at {off} s"));
        }
    }
    match n.flow {
        Flow::MassPerSecond { kg_per_s } => v.range(&format!("{f}.flow.kg_per_s"), kg_per_s, 0.0, 1e3, "kg/s"),
        Flow::VolumePerHour { m3_per_h, density_kg_m3 } => {
            v.range(&format!("{f}.flow.m3_per_h"), m3_per_h, 0.0, 1e3, "m^3/h");
            v.range(&format!("{f}.flow.density_kg_m3"), density_kg_m3, 1.0, 1e5, "kg/m^3");
        }
    }
}

fn validate_motion(v: &mut Validator, f: &str, m: &NozzleMotion) {
    match *m {
        NozzleMotion::Fixed => {}
        NozzleMotion::Linear { velocity_m_s } => v.vec3(&format!("{f}.velocity_m_s"), velocity_m_s, 1e3),
        NozzleMotion::Raster { width_m, height_m, pass_spacing_m, speed_m_s, u_axis, v_axis } => {
            v.range(&format!("{f}.width_m"), width_m, 0.0, 1e4, "m");
            v.range(&format!("{f}.height_m"), height_m, 0.0, 1e4, "m");
            v.range(&format!("{f}.pass_spacing_m"), pass_spacing_m, 1e-3, 1e4, "m");
            v.range(&format!("{f}.speed_m_s"), speed_m_s, 0.0, 1e3, "m/s");
            v.axis(&format!("{f}.u_axis"), u_axis);
            v.axis(&format!("{f}.v_axis"), v_axis);
            if height_m.is_finite() && pass_spacing_m > 0.0 && height_m / pass_spacing_m > 1e6 {
                v.push(&format!("{f}.pass_spacing_m"), "gives more than 10^6 passes".into());
            }
        }
        NozzleMotion::Sweep { axis, from_deg, to_deg, rate_deg_s, advance_m_s } => {
            v.axis(&format!("{f}.axis"), axis);
            v.range(&format!("{f}.from_deg"), from_deg, -3600.0, 3600.0, "deg");
            v.range(&format!("{f}.to_deg"), to_deg, -3600.0, 3600.0, "deg");
            v.range(&format!("{f}.rate_deg_s"), rate_deg_s, 0.0, 1e5, "deg/s");
            v.vec3(&format!("{f}.advance_m_s"), advance_m_s, 1e3);
        }
    }
}

#[derive(Default)]
struct Validator {
    errors: Vec<FieldError>,
}

impl Validator {
    fn push(&mut self, field: &str, message: String) {
        self.errors.push(FieldError { field: field.to_owned(), message });
    }

    fn range(&mut self, field: &str, value: f64, lo: f64, hi: f64, unit: &str) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            let unit = if unit.is_empty() { String::new() } else { format!(" {unit}") };
            self.push(field, format!("{value} is outside [{lo}, {hi}]{unit}"));
        }
    }

    fn vec3(&mut self, field: &str, value: (f64, f64, f64), limit: f64) {
        for (c, x) in [("x", value.0), ("y", value.1), ("z", value.2)] {
            if !(x.is_finite() && x.abs() <= limit) {
                self.push(&format!("{field}.{c}"), format!("{x} is outside [-{limit}, {limit}]"));
            }
        }
    }

    fn axis(&mut self, field: &str, value: (f64, f64, f64)) {
        let before = self.errors.len();
        self.vec3(field, value, 1e6);
        if self.errors.len() == before && DVec3::from(value).length() < 1e-9 {
            self.push(field, "must be a non-zero direction".into());
        }
    }

    fn name(&mut self, field: &str, name: &str) {
        let ok = !name.is_empty()
            && name.len() <= 100
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            && !name.starts_with('-');
        if !ok {
            self.push(field, format!("\"{name}\" must be 1-100 letters, digits, '_' or '-' (it names output files)"));
        }
    }

    fn pose(&mut self, field: &str, pose: &Pose) {
        self.vec3(&format!("{field}.translation"), pose.translation, 1e7);
        self.vec3(&format!("{field}.rotation_deg"), pose.rotation_deg, 1e5);
        if let Some(target) = pose.look_at {
            let before = self.errors.len();
            self.vec3(&format!("{field}.look_at"), target, 1e7);
            if self.errors.len() == before && (DVec3::from(target) - DVec3::from(pose.translation)).length() < 1e-9 {
                self.push(&format!("{field}.look_at"), "must differ from translation".into());
            }
        }
    }

    fn curve(&mut self, field: &str, curve: &ReboundCurve) {
        if let Err(e) = curve.check() {
            self.push(field, e);
        }
    }
}
