//! Spray surfaces as entities, and the index the collision system tests particles against.
//!
//! Put a [`SpraySurface`] on any entity with a transform: a wall, a ground plane, a tunnel lining, a bar.
//! Its [`Heightfield`] and [`SurfaceTally`] come with it (required components) and are sized in
//! [`ShotcreteSystems::Prepare`](crate::schedule::ShotcreteSystems::Prepare). The [`SurfaceIndex`] is rebuilt
//! there whenever a surface is added, removed, moved or edited, and is sorted by entity so the order of
//! the tests (and with it every tie between equal hits) does not depend on query order.

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};
use bevy::transform::components::{GlobalTransform, Transform};

use crate::physics::geometry::{Aabb, Frame, PlacedShape, SurfaceShape, UvRect};
use crate::physics::heightfield::Heightfield;
use crate::physics::material::SurfaceMaterial;
use crate::surfaces::bar_layer::{BarGrid, BarLayer};
use crate::surfaces::broad_phase::{CylinderEntry, CylinderTree};

/// Within this distance of the box around all obstacles, the free-flight bound looks at each obstacle box.
const OBSTACLE_NEAR_M: f64 = 0.5;

/// A surface that particles strike and deposit on.
#[derive(Component, Clone, Debug, PartialEq)]
#[require(Heightfield, SurfaceTally, Transform)]
pub struct SpraySurface {
    pub shape: SurfaceShape,
    pub material: SurfaceMaterial,
    /// Requested heightfield cell size in metres.
    pub cell_size_m: f64,
}

impl SpraySurface {
    /// Whether the shape, cell size and material are finite and in range and the grid fits the memory
    /// limit (what the scene validator checks, for surfaces an app builds itself).
    pub fn is_usable(&self) -> bool {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        let shape_ok = match self.shape {
            SurfaceShape::Rectangle { size_m } => positive(size_m.0) && positive(size_m.1),
            SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => {
                let span = arc_deg.1 - arc_deg.0;
                positive(radius_m) && positive(length_m) && arc_deg.0.is_finite() && span > 0.0 && span <= 360.0
            }
        };
        let m = &self.material;
        let material_ok = positive(m.density_kg_m3)
            && (0.0..=1.0).contains(&m.restitution.normal)
            && (0.0..=1.0).contains(&m.restitution.tangential)
            && match &m.rebound {
                crate::physics::material::Rebound::Curve(c) => c.check().is_ok(),
                crate::physics::material::Rebound::AlwaysAdhere => true,
            }
            && m.orientation
                .is_none_or(|o| (0.0..=10.0).contains(&o.floor_factor) && (0.0..=10.0).contains(&o.overhead_factor));
        if !(shape_ok && material_ok && positive(self.cell_size_m)) {
            return false;
        }
        let e = self.shape.extent();
        let cells = (e.x / self.cell_size_m).round().max(1.0) * (e.y / self.cell_size_m).round().max(1.0);
        cells <= crate::physics::heightfield::MAX_CELLS_PER_SURFACE
    }

    /// An empty heightfield of this surface's grid (spawned with it, so that the first step does not
    /// build it; [`sync_surfaces`] builds it again if the shape or cell size change). Only for a usable
    /// surface ([`SpraySurface::is_usable`]).
    pub fn empty_heightfield(&self) -> Heightfield {
        Heightfield::new(self.shape.extent(), self.cell_size_m)
    }
}

/// What has happened on one surface.
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct SurfaceTally {
    /// Particles that struck the surface (adhered or rebounded).
    pub impacts: u64,
    pub rebounds: u64,
    /// Adhered particles and their mass.
    pub deposited_particles: u64,
    /// Mass lying on the surface: adhered minus detached.
    pub deposited_mass_kg: f64,
    /// Adhesions on the front (a rectangle's +Z side, a cylinder's outside) and on the back.
    pub front_deposits: u64,
    pub back_deposits: u64,
    /// Cohesion failures and the mass they shed.
    pub detachment_events: u64,
    pub detached_mass_kg: f64,
    /// The mass of every impact (adhered or rebounded; a particle striking twice counts twice), and of
    /// the rebounding ones.
    pub impact_mass_kg: f64,
    pub rebound_mass_kg: f64,
}

impl SurfaceTally {
    /// Whether the layer is on the front: the side that has received most of the deposits.
    pub fn layer_on_front(&self) -> bool {
        self.front_deposits >= self.back_deposits
    }
}

/// One surface ready for segment tests.
#[derive(Clone, Debug, PartialEq)]
pub struct IndexedSurface {
    pub entity: Entity,
    pub shape: PlacedShape,
    pub aabb: Aabb,
    pub material: SurfaceMaterial,
    /// Deposited volume per kilogram, 1 / density.
    pub volume_per_kg: f64,
    /// The rebound curve's probability bounds by the cosine of the impact angle
    /// ([`crate::physics::material::ReboundBins`]; empty without a curve).
    pub rebound_bins: crate::physics::material::ReboundBins,
    /// The coat of a bar that its own layer encases ([`crate::surfaces::encasement`]); `None` for the rest.
    pub coat: Option<crate::surfaces::encasement::Coat>,
}

impl IndexedSurface {
    /// The first place the segment `p0 -> p1` meets the surface (its coat, for an encased bar).
    #[inline]
    pub fn intersect(&self, p0: DVec3, p1: DVec3) -> Option<crate::physics::geometry::Hit> {
        match &self.coat {
            None => self.shape.intersect(p0, p1),
            Some(coat) => coat.intersect(&self.shape, p0, p1),
        }
    }

    /// The point of the layer's base at heightfield coordinates `uv` and the front's normal
    /// ([`PlacedShape::point_at`]), on the coat for an encased bar.
    pub fn point_at(&self, uv: bevy::math::DVec2) -> (DVec3, DVec3) {
        let (point, normal) = self.shape.point_at(uv);
        match &self.coat {
            None => (point, normal),
            Some(coat) => (point + normal * coat.growth_at(&self.shape, uv.y), normal),
        }
    }
}

/// Every surface, in entity order, with a compact copy of what the per-particle rejection test reads.
#[derive(Resource, Clone, Debug, Default)]
pub struct SurfaceIndex {
    pub surfaces: Vec<IndexedSurface>,
    /// (origin, normal) of every rectangle, and its index in `surfaces`.
    pub planes: Vec<(DVec3, DVec3)>,
    pub plane_surfaces: Vec<u32>,
    /// The cylinders, in a bounding-volume hierarchy.
    pub cylinder_tree: CylinderTree,
    /// The cylinders that lie in layers of parallel bars ([`BarLayer`]), for the exact free-flight bound,
    /// and a tree of the others.
    pub bar_layers: Vec<BarLayer>,
    pub unlayered_tree: CylinderTree,
    /// The layers paired into grids ([`BarGrid`]: one look-up for both layers of a mesh crossed between
    /// its bars), and those bounded alone, as indices into `bar_layers`.
    pub(crate) bar_grids: Vec<BarGrid>,
    pub(crate) lone_layers: Vec<usize>,
    /// Boxes the obstacles stay inside ([`crate::surfaces::obstacle::ObstacleSet::reach`]).
    pub obstacle_reach: Vec<Aabb>,
    /// One box around all of them: the cheap test before the per-box ones, and the free-flight bound.
    pub obstacle_all: Option<Aabb>,
    /// A box the obstacles stay inside for the whole run ([`crate::surfaces::obstacle::ObstacleSet::lifetime_reach`]).
    pub obstacle_lifetime: Option<Aabb>,
    /// There are obstacles but no such box: early retirement of unreachable particles is off.
    pub obstacles_unbounded: bool,
    /// A box around every surface and the obstacles' lifetime box.
    pub all: Option<Aabb>,
    /// Whether the surfaces have changed since they were first indexed (moved, edited, added or removed).
    /// Early retirement of unreachable particles assumes surfaces at rest and is off once this is set.
    pub changed_since_start: bool,
    /// What [`SurfaceIndex::clearance_time`] measures the distance to: the rectangles' boxes and, for more
    /// than a few cylinders, the box around them all; for a few, each one's box and wall.
    pub clearance_boxes: Vec<Aabb>,
    pub clearance_shells: Vec<(Aabb, DVec3, DVec3, f64)>,
    /// Changes with every rebuild of the index, and is never the same for two rebuilds (of any index) in
    /// one process: what the forecast's plans were made against.
    pub revision: u64,
    /// The [`SurfaceIndex::revision`] of the last rebuild for anything but new obstacle reach boxes (the
    /// surfaces, their targets, the obstacles' lifetime box): what a plan that does not read the reach
    /// boxes was made against.
    pub surfaces_revision: u64,
    /// Per surface (in the order of `surfaces`), the regions of its spray targets in its heightfield
    /// coordinates, kept by [`crate::targets::sync_targets`]: where an impact or a deposit counts as on
    /// target ([`SurfaceIndex::on_target`]).
    pub target_rects: Vec<Vec<UvRect>>,
    /// The free-flight bound's view of `planes`, in their order (made with them).
    bound_planes: Vec<BoundPlane>,
    /// Per axis, whether the low and the high face of `all` lie on a plane square to that axis: that
    /// plane's bound is the face's to the bit wherever the face's counts (the particle between the faces),
    /// so the face is not worked out again.
    all_faces_on_planes: [[bool; 2]; 3],
}

/// A plane as the free-flight bound reads it.
#[derive(Clone, Copy, Debug, PartialEq)]
enum BoundPlane {
    /// Its normal is `sign` times world axis `axis` exactly, and it passes through `offset` on that axis:
    /// its signed distance and closing speed are read off the particle's components (the dot products'
    /// other terms are zeros).
    Square {
        axis: usize,
        offset: f64,
        sign: f64,
    },
    Tilted {
        origin: DVec3,
        normal: DVec3,
    },
}

impl BoundPlane {
    fn new(origin: DVec3, normal: DVec3) -> Self {
        let axes = [DVec3::X, DVec3::Y, DVec3::Z];
        for (axis, e) in axes.into_iter().enumerate() {
            for sign in [1.0, -1.0] {
                if normal == e * sign {
                    return BoundPlane::Square { axis, offset: origin[axis], sign };
                }
            }
        }
        BoundPlane::Tilted { origin, normal }
    }
}

/// Covering `gap` from speed `toward` (moving away counts as at rest) with acceleration at most `a`.
#[inline]
fn cover(gap: f64, toward: f64, a: f64) -> f64 {
    let s = toward.max(0.0);
    2.0 * gap / (s + (s * s + 2.0 * a * gap).sqrt())
}

/// A lower bound on the time before any particle starting in the box `at` with velocity in the box
/// `velocity` can enter the box `c` under gravity `g`: every axis on which the boxes are apart must close,
/// each at most at the fastest velocity component toward `c` plus its component of gravity.
pub fn box_clearance_time(at: Aabb, velocity: Aabb, g: DVec3, c: &Aabb) -> f64 {
    let mut t: f64 = 0.0;
    for k in 0..3 {
        let ga = g[k].abs();
        if c.min[k] > at.max[k] {
            t = t.max(cover(c.min[k] - at.max[k], velocity.max[k], ga));
        } else if at.min[k] > c.max[k] {
            t = t.max(cover(at.min[k] - c.max[k], -velocity.min[k], ga));
        }
    }
    t
}

/// A fresh [`SurfaceIndex::revision`].
pub(crate) fn next_revision() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

impl SurfaceIndex {
    /// Whether the point `uv` of surface `k` (an index into `surfaces`) lies in one of its targets.
    #[inline]
    pub fn on_target(&self, k: u32, uv: DVec2) -> bool {
        self.target_rects.get(k as usize).is_some_and(|rects| rects.iter().any(|r| r.contains(uv)))
    }

    /// True when the segment `p0 -> p1` cannot hit any surface: it crosses no rectangle's plane (signed
    /// distances computed exactly as the full test computes them) and overlaps no cylinder's box.
    #[inline]
    pub fn cannot_hit(&self, p0: DVec3, p1: DVec3) -> bool {
        for &(origin, normal) in &self.planes {
            let d0 = (p0 - origin).dot(normal);
            let d1 = (p1 - origin).dot(normal);
            if (d0 > 0.0 && d1 <= 0.0) || (d0 < 0.0 && d1 >= 0.0) {
                return false;
            }
        }
        if self.cylinder_tree.is_empty() && self.obstacle_reach.is_empty() {
            return true;
        }
        let b = Aabb::of_segment(p0, p1);
        !self.overlaps_obstacle(&b) && (self.cylinder_tree.is_empty() || !self.cylinder_tree.any_overlap(&b))
    }

    /// Calls `f` with every cylinder whose box overlaps `seg`: the bars of each layer by its sorted
    /// boxes ([`BarLayer::for_each_overlap`]), the others by their tree (the cylinders, and the order
    /// aside, that [`CylinderTree::for_each_overlap`] of them all names).
    #[inline]
    pub fn for_each_cylinder_overlap(&self, seg: &Aabb, mut f: impl FnMut(&CylinderEntry)) {
        // Most segments are nowhere near a cylinder: the box around them all settles that first.
        if self.cylinder_tree.bounds().is_none_or(|all| !all.overlaps(seg)) {
            return;
        }
        for layer in &self.bar_layers {
            layer.for_each_overlap(seg, &mut f);
        }
        self.unlayered_tree.for_each_overlap(seg, &mut f);
    }

    #[inline]
    fn overlaps_obstacle(&self, b: &Aabb) -> bool {
        self.obstacle_all.is_some_and(|all| all.overlaps(b)) && self.obstacle_reach.iter().any(|r| r.overlaps(b))
    }

    /// Whether the segment `p0 -> p1` comes near any obstacle (overlaps one of the obstacle boxes).
    #[inline]
    pub fn may_hit_obstacle(&self, p0: DVec3, p1: DVec3) -> bool {
        self.obstacle_all.is_some() && self.overlaps_obstacle(&Aabb::of_segment(p0, p1))
    }

    /// A lower bound on the time a particle at `p` with velocity `v` needs to reach any surface, assuming
    /// each velocity component changes by at most the matching component of `|g| t` in time `t` (true of
    /// the exact flight under gravity and any drag, and of explicit Euler without drag); `foresight` says
    /// what more is known (the velocity exactly `v + g t`, so that moving away from a surface counts as
    /// moving away; or the position exactly the parabola, so that box entries are solved exactly). The
    /// bound is the soonest of:
    /// - each plane: its signed distance closed by the normal components;
    /// - `bounds`, when given (from inside the box, per face, like planes), and likewise the box of all
    ///   surfaces while early retirement is on (leaving it is when a particle may become unreachable);
    /// - each cylinder: the later of entering its box and covering the distance to its wall at full speed
    ///   ([`crate::surfaces::broad_phase::CylinderTree::time_to_enter`]); with the exact parabola, bars in layers
    ///   (a rebar grid's two) by the layer's look-up instead ([`BarLayer::time_to_enter`]), and an upright
    ///   mesh's two layers first by one look-up for both ([`BarGrid`]);
    /// - obstacles: entering the box around them all, or near it (within 0.5 m and with at most 64 boxes)
    ///   the soonest of entering each box.
    ///
    /// Box bounds hold for chords of the flight too (per axis: a chord's box overlaps a box only once every
    /// axis has closed; exact entries are solved for boxes widened by the chord's sag), so no step's
    /// segment can touch a surface before the bound. Shrunk by a relative
    /// 1e-6 so that a step is skipped only when it ends strictly before any contact.
    pub fn time_to_reach(
        &self,
        p: DVec3,
        v: DVec3,
        g: DVec3,
        dt: f64,
        bounds: Option<(DVec3, DVec3)>,
        foresight: crate::surfaces::broad_phase::FlightAssumption,
    ) -> f64 {
        self.time_to_reach_from(crate::surfaces::broad_phase::FreeFlight::new(p, v, g, foresight), dt, bounds)
    }

    /// [`SurfaceIndex::time_to_reach`] for a flight whose gravity terms are worked out already (one
    /// [`crate::surfaces::broad_phase::FreeFlight`] made for a scene, [`crate::surfaces::broad_phase::FreeFlight::from`] for
    /// each state).
    #[inline]
    pub fn time_to_reach_from(
        &self,
        motion: crate::surfaces::broad_phase::FreeFlight,
        dt: f64,
        bounds: Option<(DVec3, DVec3)>,
    ) -> f64 {
        let (p, v, g) = (motion.p, motion.v, motion.g);
        if !(p.is_finite() && v.is_finite() && g.is_finite() && dt.is_finite()) {
            // No bound for a broken state: tested every step (and retired as non-finite).
            return 0.0;
        }
        let mut t = f64::INFINITY;
        // Planes first: usually the nearest, so that the tests after them mostly end without a root.
        for plane in &self.bound_planes {
            let (d, vn, gn) = match *plane {
                BoundPlane::Square { axis, offset, sign } => {
                    ((p[axis] - offset) * sign, v[axis] * sign, motion.g_abs[axis])
                }
                BoundPlane::Tilted { origin, normal } => ((p - origin).dot(normal), v.dot(normal), g.dot(normal).abs()),
            };
            // Closing speed: toward the plane from whichever side the particle is on.
            t = if d > 0.0 { motion.gap_time_below(d, -vn, gn, t) } else { motion.gap_time_below(-d, vn, gn, t) };
        }
        // Leaving the box of everything is when a particle may become unreachable (and be retired early,
        // [`SurfaceIndex::unreachable`]): a test then, or it would fly on untested to the bounds. Only
        // faces that gravity does not pull back toward count (over the top, a particle comes back).
        // Each face bounded here, or lying on a plane bounded above, is one the particle (between the
        // faces) must cross before any face of the bounds beyond it (its own gap is the smaller, closed at
        // the same speed and acceleration), so that face of the bounds needs no bound of its own.
        let all = self.all.filter(|_| !self.changed_since_start && !self.obstacles_unbounded);
        t = self.faces_bound::<0>(&motion, all.as_ref(), bounds, t);
        t = self.faces_bound::<1>(&motion, all.as_ref(), bounds, t);
        t = self.faces_bound::<2>(&motion, all.as_ref(), bounds, t);
        if let Some(all) = self.obstacle_all {
            let gap = all.gap(p).length();
            if gap < OBSTACLE_NEAR_M && self.obstacle_reach.len() <= 64 {
                // Per-axis bounds: obstacles move, and the exact entry buys too little here for its cost.
                for r in &self.obstacle_reach {
                    t = t.min(motion.box_time_within(r, t));
                }
            } else {
                t = t.min(motion.box_time_within(&all, t));
            }
        }
        // A bound under one step means a test next step, however small: the search stops there.
        if motion.chord_margin.is_some() {
            for grid in &self.bar_grids {
                let reach = grid.in_reach(&motion, t);
                for (bit, &k) in grid.layers.iter().enumerate() {
                    if reach & (1 << bit) != 0 {
                        t = self.bar_layers[k].time_to_enter_finite(&motion, t);
                    }
                }
            }
            for &k in &self.lone_layers {
                t = self.bar_layers[k].time_to_enter_finite(&motion, t);
            }
            if !self.unlayered_tree.is_empty() {
                t = self.unlayered_tree.time_to_enter(&motion, dt, t, dt);
            }
        } else {
            t = self.cylinder_tree.time_to_enter(&motion, dt, t, dt);
        }
        // (Not below zero; never NaN, as `f64::max` has it, in one comparison.)
        let t = t * (1.0 - 1e-6);
        if t > 0.0 { t } else { 0.0 }
    }

    /// The bounds' faces and the faces of the box of everything `all` square to axis `A`, for
    /// [`SurfaceIndex::time_to_reach_from`] (see there; the axis a constant, so that no component is looked
    /// up by a variable index).
    #[inline(always)]
    fn faces_bound<const A: usize>(
        &self,
        motion: &crate::surfaces::broad_phase::FreeFlight,
        all: Option<&Aabb>,
        bounds: Option<(DVec3, DVec3)>,
        mut t: f64,
    ) -> f64 {
        let (p, v, g, ga) = (motion.p[A], motion.v[A], motion.g[A], motion.g_abs[A]);
        let (mut covered_low, mut covered_high) = (f64::NEG_INFINITY, f64::INFINITY);
        if let Some(all) = all {
            let (low, high) = (all.min[A], all.max[A]);
            if (low..=high).contains(&p) {
                let [low_on_plane, high_on_plane] = self.all_faces_on_planes[A];
                if g <= 0.0 && !low_on_plane {
                    t = motion.gap_time_below(p - low, -v, ga, t);
                }
                if g <= 0.0 || low_on_plane {
                    covered_low = low;
                }
                if g >= 0.0 && !high_on_plane {
                    t = motion.gap_time_below(high - p, v, ga, t);
                }
                if g >= 0.0 || high_on_plane {
                    covered_high = high;
                }
            }
        }
        if let Some((lo, hi)) = bounds {
            // A face left to a covering face only where it surely lies beyond it (a NaN face is bounded).
            let (low_left, high_left) = (lo[A] <= covered_low, hi[A] >= covered_high);
            if !low_left {
                t = motion.gap_time_below(p - lo[A], -v, ga, t);
            }
            if !high_left {
                t = motion.gap_time_below(hi[A] - p, v, ga, t);
            }
        }
        t
    }

    /// A lower bound on the time before any particle starting in the box `at` with velocity in the box
    /// `velocity` can touch a surface or leave `bounds` under gravity `g`. A box of surfaces (each
    /// rectangle's; each cylinder's, or for more than eight the one around them all) is entered only once
    /// every axis on which the two boxes are apart has closed, each at most at the fastest velocity
    /// component toward it plus its component of gravity; a few cylinders also count the distance to
    /// their wall, at the top speed plus `|g|`; a face of the bounds likewise by its own axis. Far cruder
    /// than [`SurfaceIndex::time_to_reach`] (boxes, not shapes; one bound for many particles), and far
    /// cheaper.
    pub fn clearance_time(&self, at: Aabb, velocity: Aabb, g: DVec3, bounds: Option<(DVec3, DVec3)>) -> f64 {
        let entry = |c: &Aabb| box_clearance_time(at, velocity, g, c);
        let mut soonest = f64::INFINITY;
        for c in &self.clearance_boxes {
            soonest = soonest.min(entry(c));
        }
        let speed = velocity.min.abs().max(velocity.max.abs()).length();
        let centre = (at.min + at.max) * 0.5;
        let half_diagonal = ((at.max - at.min) * 0.5).length();
        for &(c, origin, axis, radius) in &self.clearance_shells {
            let r = centre - origin;
            let off_axis = (r - axis * r.dot(axis)).length();
            let wall = ((off_axis - radius).abs() - half_diagonal).max(0.0);
            soonest = soonest.min(entry(&c).max(cover(wall, speed, g.length())));
        }
        if let Some((lo, hi)) = bounds {
            for k in 0..3 {
                let ga = g[k].abs();
                soonest = soonest.min(cover((at.min[k] - lo[k]).max(0.0), -velocity.min[k], ga));
                soonest = soonest.min(cover((hi[k] - at.max[k]).max(0.0), velocity.max[k], ga));
            }
        }
        // A NaN anywhere gives no bound.
        if soonest >= 0.0 { soonest } else { 0.0 }
    }

    /// Whether a particle at `p` with velocity `v` can never reach any surface again: on some axis it is
    /// outside the box of all surfaces and moving away (or still), with gravity along that axis zero or
    /// pulling it farther away. Gravity and drag act on each axis separately and drag never reverses a
    /// velocity component, so in the exact flight (and explicit Euler without drag) that axis only ever
    /// widens the gap.
    /// Surfaces that move would invalidate this, so it answers false once any surface has changed.
    pub fn unreachable(&self, p: DVec3, v: DVec3, g: DVec3) -> bool {
        if self.changed_since_start || self.obstacles_unbounded {
            return false;
        }
        let Some(b) = self.all else { return false };
        (0..3).any(|a| {
            let (x, vx, gx) = (p[a], v[a], g[a]);
            (x < b.min[a] && vx <= 0.0 && gx <= 0.0) || (x > b.max[a] && vx >= 0.0 && gx >= 0.0)
        })
    }

    /// Rebuilds the plane list and the cylinder tree from `surfaces`.
    pub fn refresh_broad_phase(&mut self) {
        self.planes.clear();
        self.plane_surfaces.clear();
        let mut cylinders = Vec::new();
        for (k, s) in self.surfaces.iter().enumerate() {
            match &s.shape {
                PlacedShape::Rectangle { frame, .. } => {
                    self.planes.push((frame.origin, frame.z));
                    self.plane_surfaces.push(k as u32);
                }
                // An encased bar at its largest coat (its box is widened by as much).
                PlacedShape::Cylinder { frame, radius, half_length, .. } => cylinders.push(CylinderEntry {
                    surface: k as u32,
                    aabb: s.aabb,
                    origin: frame.origin,
                    axis: frame.y,
                    radius: *radius + s.coat.as_ref().map_or(0.0, |c| c.max_growth_m),
                    half_length: *half_length,
                    solid: s.coat.is_some(),
                }),
            }
        }
        const FEW_CYLINDERS: usize = 8;
        self.clearance_boxes =
            self.surfaces.iter().filter(|s| matches!(s.shape, PlacedShape::Rectangle { .. })).map(|s| s.aabb).collect();
        self.clearance_shells.clear();
        // (A shell is the tube's wall alone: not for a coat that grows off it.)
        if cylinders.len() <= FEW_CYLINDERS && self.surfaces.iter().all(|s| s.coat.is_none()) {
            self.clearance_shells.extend(cylinders.iter().map(|c| (c.aabb, c.origin, c.axis, c.radius)));
        }
        let (layers, rest) = BarLayer::group(cylinders.clone());
        (self.bar_grids, self.lone_layers) = BarGrid::pair(&layers);
        self.bar_layers = layers;
        self.unlayered_tree = CylinderTree::new(rest);
        self.cylinder_tree = CylinderTree::new(cylinders);
        if let Some(all) = self.cylinder_tree.bounds().filter(|_| self.clearance_shells.is_empty()) {
            self.clearance_boxes.push(all);
        }
        self.all = self
            .surfaces
            .iter()
            .map(|s| s.aabb)
            .chain(self.obstacle_lifetime)
            .reduce(|a, b| Aabb { min: a.min.min(b.min), max: a.max.max(b.max) });
        self.bound_planes = self.planes.iter().map(|&(origin, normal)| BoundPlane::new(origin, normal)).collect();
        self.all_faces_on_planes = [[false; 2]; 3];
        if let Some(all) = self.all {
            for plane in &self.bound_planes {
                if let BoundPlane::Square { axis, offset, .. } = *plane {
                    let faces = &mut self.all_faces_on_planes[axis];
                    faces[0] |= offset == all.min[axis];
                    faces[1] |= offset == all.max[axis];
                }
            }
        }
    }

    /// Builds the entry of one surface.
    pub fn entry(entity: Entity, surface: &SpraySurface, global: &GlobalTransform) -> IndexedSurface {
        let (_, rotation, translation) = global.to_scale_rotation_translation();
        let frame = Frame::new(translation.as_dvec3(), rotation.as_dquat());
        let shape = PlacedShape::new(&surface.shape, frame);
        IndexedSurface {
            entity,
            aabb: shape.aabb(),
            shape,
            material: surface.material.clone(),
            volume_per_kg: 1.0 / surface.material.density_kg_m3,
            rebound_bins: crate::physics::material::ReboundBins::of(&surface.material.rebound),
            coat: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::material::MaterialPreset;
    use crate::surfaces::broad_phase::FlightAssumption;
    use bevy::math::{Quat, Vec3};
    use bevy::transform::components::{GlobalTransform, Transform};

    /// The index of rectangles posed as a scene spawns them (`f32` transforms).
    fn rectangles(poses: &[(Vec3, Quat, (f64, f64))]) -> SurfaceIndex {
        let mut index = SurfaceIndex::default();
        for (k, &(at, rotation, size_m)) in poses.iter().enumerate() {
            let surface = SpraySurface {
                shape: SurfaceShape::Rectangle { size_m },
                material: MaterialPreset::WetMix.material(),
                cell_size_m: 0.05,
            };
            let global = GlobalTransform::from(Transform::from_translation(at).with_rotation(rotation));
            index.surfaces.push(SurfaceIndex::entry(Entity::from_raw_u32(k as u32 + 1).unwrap(), &surface, &global));
        }
        index.refresh_broad_phase();
        index
    }

    #[test]
    fn planes_square_to_the_world_are_read_off_and_bound_as_their_dot_products_do() {
        // A wall facing +Z, the ground (turned by -90 degrees about X: off the axes by rounding) whose box
        // reaches down to the wall's plane, and a plane facing -X added by hand (one of each sign).
        let mut index = rectangles(&[
            (Vec3::new(0.0, 1.0, 0.0), Quat::IDENTITY, (2.0, 2.0)),
            (Vec3::new(0.0, 0.0, 2.0), Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2), (6.0, 4.0)),
        ]);
        index.bound_planes.push(BoundPlane::new(DVec3::new(0.7, 0.0, 0.0), DVec3::NEG_X));
        assert_eq!(index.bound_planes[0], BoundPlane::Square { axis: 2, offset: 0.0, sign: 1.0 });
        assert!(matches!(index.bound_planes[1], BoundPlane::Tilted { .. }));
        assert_eq!(index.bound_planes[2], BoundPlane::Square { axis: 0, offset: 0.7, sign: -1.0 });
        // The wall lies on the low Z face of the box of everything: that face is left to it.
        assert_eq!(index.all_faces_on_planes, [[false; 2], [false; 2], [true, false]]);
        let mut general = index.clone();
        general.bound_planes = [(DVec3::ZERO, DVec3::Z), index.planes[1], (DVec3::new(0.7, 0.0, 0.0), DVec3::NEG_X)]
            .iter()
            .map(|&(origin, normal)| BoundPlane::Tilted { origin, normal })
            .collect();
        general.all_faces_on_planes = [[false; 2]; 3];
        let mut state = 21u64;
        let mut draw = |lo: f64, hi: f64| {
            state = crate::physics::rng::mix64(state);
            lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
        };
        let bounds = Some((DVec3::new(-6.0, -1.0, -1.0), DVec3::new(6.0, 6.0, 6.0)));
        let (mut finite, mut zero) = (0, 0);
        for k in 0..20_000 {
            // Near and across the planes (some exactly on them), moving any way; gravity down or slanted.
            let mut p = DVec3::new(draw(-1.0, 1.5), draw(-0.5, 2.5), draw(-0.5, 4.5));
            if k % 10 == 0 {
                p.z = 0.0;
            }
            let v = DVec3::new(draw(-30.0, 30.0), draw(-30.0, 30.0), draw(-30.0, 30.0));
            let g = if k % 2 == 0 { DVec3::new(0.0, -9.81, 0.0) } else { DVec3::new(0.0, -9.0, draw(-4.0, 4.0)) };
            let foresight = match k % 3 {
                0 => FlightAssumption::Parabola { dt_s: 0.001 },
                1 => FlightAssumption::DragFree,
                _ => FlightAssumption::Dragged,
            };
            let b = if k % 4 == 3 { None } else { bounds };
            let (read_off, dotted) = (
                index.time_to_reach(p, v, g, 0.001, b, foresight),
                general.time_to_reach(p, v, g, 0.001, b, foresight),
            );
            assert!(read_off == dotted, "state {k}: p {p} v {v} g {g}: {read_off} against {dotted}");
            finite += usize::from(read_off.is_finite() && read_off > 0.0);
            zero += usize::from(read_off == 0.0);
        }
        assert!(finite > 15_000 && zero > 500, "{finite} finite bounds, {zero} zero");
    }

    #[test]
    fn no_bound_passes_the_time_a_flight_leaves_the_bounds() {
        // The paper's wall and ground, the bounds around them: faces of the bounds beyond a face of the box
        // of everything are left to that face, so a flight must still be bounded by the time it leaves.
        let index = rectangles(&[
            (Vec3::new(0.0, 1.0, 0.0), Quat::IDENTITY, (2.0, 2.0)),
            (Vec3::new(0.0, 0.0, 2.0), Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2), (6.0, 4.0)),
        ]);
        let (lo, hi) = (DVec3::new(-6.0, -1.0, -1.0), DVec3::new(6.0, 6.0, 6.0));
        // The first time after 0 that `x0 + v t + g t^2 / 2` reaches `x`, or infinity.
        let crossing = |x0: f64, v: f64, g: f64, x: f64| {
            let (a, b, c) = (0.5 * g, v, x0 - x);
            let roots = if a == 0.0 {
                vec![-c / b]
            } else {
                let disc = b * b - 4.0 * a * c;
                if disc < 0.0 { vec![] } else { vec![(-b - disc.sqrt()) / (2.0 * a), (-b + disc.sqrt()) / (2.0 * a)] }
            };
            roots.into_iter().filter(|&t| t > 0.0).fold(f64::INFINITY, f64::min)
        };
        let mut state = 8u64;
        let mut draw = |lo: f64, hi: f64| {
            state = crate::physics::rng::mix64(state);
            lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
        };
        let mut leaving_first = 0;
        for k in 0..20_000 {
            // Anywhere in the bounds, inside the box of everything or not, moving any way.
            let p = DVec3::new(draw(-5.9, 5.9), draw(-0.9, 5.9), draw(-0.9, 5.9));
            let v = DVec3::new(draw(-30.0, 30.0), draw(-30.0, 30.0), draw(-30.0, 30.0));
            let g = if k % 2 == 0 {
                DVec3::new(0.0, -9.81, 0.0)
            } else {
                DVec3::new(draw(-3.0, 3.0), -9.0, draw(-3.0, 3.0))
            };
            let foresight = match k % 3 {
                0 => FlightAssumption::Parabola { dt_s: 0.001 },
                1 => FlightAssumption::DragFree,
                _ => FlightAssumption::Dragged,
            };
            let leaves = (0..3)
                .map(|a| crossing(p[a], v[a], g[a], lo[a]).min(crossing(p[a], v[a], g[a], hi[a])))
                .fold(f64::INFINITY, f64::min);
            let bound = index.time_to_reach(p, v, g, 0.001, Some((lo, hi)), foresight);
            assert!(bound <= leaves, "state {k}: p {p} v {v} g {g}: bound {bound} after leaving at {leaves}");
            // Flights that leave before they could reach any surface: the bounds' faces give their bound.
            let unbounded = index.time_to_reach(p, v, g, 0.001, None, foresight);
            leaving_first += usize::from(unbounded > leaves);
        }
        assert!(leaving_first > 2_000, "{leaving_first} flights leave the bounds before any other bound");
    }
}
