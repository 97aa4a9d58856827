//! Spray targets: where the lining must be, how thick, and how well a run met it.
//!
//! A [`SprayTarget`] names a region of a surface (the whole of it, a `(u, v)` rectangle, or on a cylinder
//! an arc and an axial range), a design thickness and a tolerance. Put a [`SprayTargets`] component with
//! them on the surface's entity. [`sync_targets`] turns them into rectangles in the surface's heightfield
//! coordinates on the [`SurfaceIndex`] ([`SurfaceIndex::target_rects`]), which the stages read to tell
//! material placed on a target from waste: a particle that rebounds off a target's region is marked as
//! having struck it ([`ParticleHistory`](crate::particles::ParticleHistory)), mass shed from a target by
//! cohesion failure is marked as fall-out, and the [`MassLedger`](crate::particles::MassLedger) sorts each
//! kilogram that comes to rest or leaves the scene by those marks.
//!
//! Where no surface carries targets, every surface of a shotcrete material (one with a cohesion model, as
//! the wet-mix and dry-mix presets have) counts as a whole-surface target for that split; its thickness
//! metrics need a design thickness and are reported for declared targets only.
//!
//! - [`metrics`]: thickness statistics, coverage and volumes of a target's region of a heightfield;
//! - [`timeline`]: those figures and the waste recorded every so many seconds of simulated time.

pub mod metrics;
pub mod timeline;

use bevy::ecs::prelude::*;
use bevy::math::DVec2;
use serde::{Deserialize, Serialize};

use crate::physics::geometry::{SurfaceShape, UvRect};
use crate::surfaces::{SpraySurface, SurfaceIndex};

/// The part of a surface a target covers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum TargetRegion {
    /// The whole surface.
    Whole,
    /// A rectangle in the surface's heightfield coordinates, in metres: `u_m = (from, to)` and
    /// `v_m = (from, to)` (for a rectangle, u from its left edge and v from its bottom edge; for a
    /// cylinder, u the arc length from the start of its arc and v the axial position from its lower end).
    Rectangle { u_m: (f64, f64), v_m: (f64, f64) },
    /// On a cylinder: the angles `arc_deg = (from, to)` in degrees (the cylinder's own angle, within its
    /// arc) and the axial range `axial_m = (from, to)` in metres from its lower end.
    Arc { arc_deg: (f64, f64), axial_m: (f64, f64) },
}

impl TargetRegion {
    /// The region as a rectangle in the heightfield coordinates of a surface of `shape`, or why it does
    /// not fit the shape (the allowed range named).
    pub fn uv_rect(&self, shape: &SurfaceShape) -> Result<UvRect, String> {
        let extent = shape.extent();
        let range = |what: &str, (a, b): (f64, f64), lo: f64, hi: f64, unit: &str| -> Result<(f64, f64), String> {
            // A thousandth of a millimetre of slack for ends written from rounded figures.
            let slack = 1e-6 * (hi - lo).abs().max(1.0);
            if !(a.is_finite() && b.is_finite()) || a >= b || a < lo - slack || b > hi + slack {
                return Err(format!(
                    "{what} = ({a}, {b}) must be an increasing pair within [{lo}, {hi}] {unit} (the surface's extent)"
                ));
            }
            Ok((a.max(lo), b.min(hi)))
        };
        let rect = |u: (f64, f64), v: (f64, f64)| UvRect { min: DVec2::new(u.0, v.0), max: DVec2::new(u.1, v.1) };
        match (self, shape) {
            (TargetRegion::Whole, _) => Ok(rect((0.0, extent.x), (0.0, extent.y))),
            (TargetRegion::Rectangle { u_m, v_m }, _) => {
                Ok(rect(range("u_m", *u_m, 0.0, extent.x, "m")?, range("v_m", *v_m, 0.0, extent.y, "m")?))
            }
            (TargetRegion::Arc { arc_deg, axial_m }, SurfaceShape::Cylinder { radius_m, arc_deg: span, .. }) => {
                let (a, b) = range("arc_deg", *arc_deg, span.0, span.1, "degrees")?;
                let u = (radius_m * (a - span.0).to_radians(), radius_m * (b - span.0).to_radians());
                Ok(rect((u.0.max(0.0), u.1.min(extent.x)), range("axial_m", *axial_m, 0.0, extent.y, "m")?))
            }
            (TargetRegion::Arc { .. }, SurfaceShape::Rectangle { .. }) => {
                Err("an Arc region needs a cylinder surface; on a rectangle give Rectangle(u_m: .., v_m: ..)".into())
            }
        }
    }
}

/// What the lining must be on one region of a surface (a scene file's [`crate::scene::TargetSpec`]).
#[derive(Clone, Debug, PartialEq)]
pub struct SprayTarget {
    /// Unique among the scene's targets; also the base of its output file names.
    pub name: String,
    pub region: TargetRegion,
    /// The design thickness of the lining, in metres.
    pub design_thickness_m: f64,
    /// How far below and above the design thickness a cell still counts as covered, in metres:
    /// `(minus, plus)`.
    pub tolerance_m: (f64, f64),
}

impl SprayTarget {
    /// The thinnest and thickest layer within tolerance.
    pub fn band_m(&self) -> (f64, f64) {
        (self.design_thickness_m - self.tolerance_m.0, self.design_thickness_m + self.tolerance_m.1)
    }
}

/// The targets on a surface (put on the entity of its [`SpraySurface`]).
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct SprayTargets(pub Vec<SprayTarget>);

/// Where the emitted mass went, by mass (`report.json`'s `waste`): on the targets, or wasted as rebound
/// (struck a target and left it), overspray (never struck a target), fall-out (shed from a target by
/// cohesion failure) or on the machine (stuck to a robot link or an obstacle), or still airborne.
/// `on_target_kg + rebound_kg + overspray_kg + fallout_kg + on_machine_kg + airborne_kg` is the emitted mass.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WasteReport {
    pub on_target_kg: f64,
    pub rebound_kg: f64,
    pub overspray_kg: f64,
    pub fallout_kg: f64,
    pub on_machine_kg: f64,
    pub airborne_kg: f64,
    /// Rebound, overspray, fall-out and on the machine together, and that as a share of the emitted mass.
    pub total_kg: f64,
    pub share_of_emitted: f64,
}

impl WasteReport {
    /// The split as the ledger and the pool have it now.
    pub fn measure(ledger: &crate::particles::MassLedger, pool: &crate::particles::ParticlePool) -> WasteReport {
        let airborne_kg = pool.total_mass();
        let on_machine_kg = ledger.obstacle_mass_kg;
        let (rebound_kg, fallout_kg, on_target_kg) =
            (ledger.rebound_waste_kg, ledger.fallout_waste_kg, ledger.on_target_mass_kg);
        // What is left once everything else is accounted for never struck a target.
        let overspray_kg =
            ledger.emitted_mass_kg - on_target_kg - on_machine_kg - airborne_kg - rebound_kg - fallout_kg;
        let total_kg = rebound_kg + overspray_kg + fallout_kg + on_machine_kg;
        let emitted = ledger.emitted_mass_kg;
        WasteReport {
            on_target_kg,
            rebound_kg,
            overspray_kg,
            fallout_kg,
            on_machine_kg,
            airborne_kg,
            total_kg,
            share_of_emitted: if emitted > 0.0 { total_kg / emitted } else { 0.0 },
        }
    }
}

/// Keeps [`SurfaceIndex::target_rects`] in step with the surfaces and their targets (in
/// [`crate::ShotcreteSystems::Prepare`], after the index is rebuilt). A change of the targets alone gives
/// the index a new revision, so that flights planned against the old regions are planned again.
pub fn sync_targets(
    mut index: ResMut<SurfaceIndex>,
    mut seen_revision: Local<u64>,
    changed: Query<(), Changed<SprayTargets>>,
    mut removed: RemovedComponents<SprayTargets>,
    targets: Query<(&SpraySurface, Option<&SprayTargets>)>,
    any_declared: Query<(), With<SprayTargets>>,
) {
    let targets_changed = !changed.is_empty() || removed.read().count() > 0;
    if !targets_changed && *seen_revision == index.revision {
        return;
    }
    let declared = !any_declared.is_empty();
    let rects: Vec<Vec<UvRect>> = index
        .surfaces
        .iter()
        .map(|s| match targets.get(s.entity) {
            // One rectangle per target, in order (a region that does not fit its surface, which only an app
            // can set, covers nothing), so that the rectangles pair with the targets by position.
            Ok((surface, Some(t))) => {
                t.0.iter()
                    .map(|t| t.region.uv_rect(&surface.shape).unwrap_or(UvRect { min: DVec2::ZERO, max: DVec2::ZERO }))
                    .collect()
            }
            Ok((surface, None)) if !declared && surface.material.cohesion.is_some() => {
                TargetRegion::Whole.uv_rect(&surface.shape).into_iter().collect()
            }
            _ => Vec::new(),
        })
        .collect();
    if rects != index.target_rects || *seen_revision != index.revision {
        let replan = targets_changed && *seen_revision == index.revision && rects != index.target_rects;
        index.target_rects = rects;
        if replan {
            index.revision = crate::surfaces::surface::next_revision();
            index.surfaces_revision = index.revision;
        }
    }
    *seen_revision = index.revision;
}

/// Registers target bookkeeping: [`sync_targets`] and the [`timeline`].
pub struct TargetsPlugin;

impl bevy::app::Plugin for TargetsPlugin {
    fn build(&self, app: &mut bevy::app::App) {
        use crate::schedule::{ShotcreteSchedule, ShotcreteSystems};
        app.init_resource::<timeline::Timeline>()
            .init_resource::<timeline::NozzlePaths>()
            .add_systems(
                ShotcreteSchedule,
                sync_targets.in_set(ShotcreteSystems::Prepare).after(crate::stages::prepare::sync_surfaces),
            )
            .add_systems(
                ShotcreteSchedule,
                (timeline::record_timeline, timeline::record_nozzle_paths)
                    .in_set(ShotcreteSystems::Retire)
                    .after(crate::schedule::advance_clock),
            );
    }
}
