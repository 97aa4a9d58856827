//! Spray-surface shapes and the segment tests that find where a particle strikes them.
//!
//! Each simulation step a particle moves along a straight segment (the chord of its flight over the step).
//! The segment is tested against every surface; the earliest hit wins. All arithmetic is in `f64`,
//! relative to each surface's own origin, so a tunnel kilometres from the world origin loses no precision.
//!
//! # Shapes and their coordinates
//! A shape is posed by its entity's `GlobalTransform` (rotation and translation; scale is ignored, sizes
//! come from the shape itself).
//! - [`SurfaceShape::Rectangle`]: a finite plane in the local XY plane, centred on the origin; its front
//!   normal is local +Z. Heightfield coordinates: `u` along local +X from the left edge, `v` along local +Y
//!   from the bottom edge, both in metres.
//! - [`SurfaceShape::Cylinder`]: an open tube (no end caps) about the local +Y axis, centred on the origin.
//!   The angle `θ = atan2(-z, x)` in the local frame is measured right-handed about +Y, zero at local +X, and
//!   the tube exists only for `θ` in its arc. Heightfield coordinates: `u` is the arc length `r (θ - θ_start)`,
//!   `v` the axial position from the lower end, both in metres. The same shape serves a tunnel lining seen
//!   from inside and a bar or pipe seen from outside.
//!
//! # What counts as a hit
//! Every surface is two-sided: a segment hits it when it starts strictly on one side and ends on the surface
//! or beyond it, within the shape's bounds. The hit normal points back toward the side the particle came
//! from. A segment that *starts* exactly on a surface is taken to be leaving it (a rebounding particle is
//! also moved [`CONTACT_OFFSET`] off the surface), so it does not hit that spot again; for a cylinder, a
//! segment starting on the wall and heading into the tube can still hit the far wall. A segment is never
//! reported as passing through a surface it crosses, whatever its length: there is no tunnelling at any
//! time step.

use bevy::math::{DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// How far a rebounding particle is placed off the surface it struck, in metres, so that its next segment
/// starts strictly on the side it came from.
pub const CONTACT_OFFSET: f64 = 1e-6;

/// An axis-aligned rectangle in a surface's heightfield coordinates `(u, v)`, in metres: a region of the
/// surface (a spray target's, say). Lower bounds inclusive, upper exclusive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvRect {
    pub min: DVec2,
    pub max: DVec2,
}

impl UvRect {
    /// Whether `uv` lies in the rectangle.
    #[inline]
    pub fn contains(&self, uv: DVec2) -> bool {
        uv.x >= self.min.x && uv.x < self.max.x && uv.y >= self.min.y && uv.y < self.max.y
    }

    /// The share of the cell `[i du, (i+1) du) x [j dv, (j+1) dv)` that lies in the rectangle, in [0, 1].
    #[inline]
    pub fn cell_share(&self, i: usize, j: usize, du: f64, dv: f64) -> f64 {
        let overlap = |lo: f64, hi: f64, k: usize, d: f64| {
            let (a, b) = (k as f64 * d, (k + 1) as f64 * d);
            ((hi.min(b) - lo.max(a)) / d).clamp(0.0, 1.0)
        };
        overlap(self.min.x, self.max.x, i, du) * overlap(self.min.y, self.max.y, j, dv)
    }

    /// The cell index ranges `(i0..i1, j0..j1)` of an `nu` x `nv` grid that the rectangle touches.
    pub fn cell_ranges(
        &self,
        nu: usize,
        nv: usize,
        du: f64,
        dv: f64,
    ) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let range = |lo: f64, hi: f64, d: f64, n: usize| {
            let a = ((lo / d).floor().max(0.0) as usize).min(n);
            let b = ((hi / d).ceil().max(0.0) as usize).min(n);
            a..b.max(a)
        };
        (range(self.min.x, self.max.x, du, nu), range(self.min.y, self.max.y, dv, nv))
    }
}

/// The geometry of a spray surface, in its local frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum SurfaceShape {
    /// A finite plane, `size_m` = (width along local X, height along local Y).
    Rectangle { size_m: (f64, f64) },
    /// An open tube about local +Y: `radius_m`, axial `length_m`, and the angular range `arc_deg`
    /// = (start, end) in degrees with `end - start` in (0, 360]; (0, 360) is a full tube.
    Cylinder {
        radius_m: f64,
        length_m: f64,
        #[serde(default = "full_arc")]
        arc_deg: (f64, f64),
    },
}

fn full_arc() -> (f64, f64) {
    (0.0, 360.0)
}

impl SurfaceShape {
    /// The heightfield's extent (u, v) in metres.
    pub fn extent(&self) -> DVec2 {
        match *self {
            SurfaceShape::Rectangle { size_m } => DVec2::new(size_m.0, size_m.1),
            SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => {
                DVec2::new(radius_m * (arc_deg.1 - arc_deg.0).to_radians(), length_m)
            }
        }
    }

    /// The shape's area in square metres.
    pub fn area(&self) -> f64 {
        let e = self.extent();
        e.x * e.y
    }
}

/// A rigid pose in double precision: the surface's local frame in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub origin: DVec3,
    pub x: DVec3,
    pub y: DVec3,
    pub z: DVec3,
}

impl Frame {
    pub fn new(origin: DVec3, rotation: DQuat) -> Self {
        let rotation = rotation.normalize();
        Self { origin, x: rotation * DVec3::X, y: rotation * DVec3::Y, z: rotation * DVec3::Z }
    }

    /// World point of local coordinates.
    pub fn point(&self, local: DVec3) -> DVec3 {
        self.origin + self.x * local.x + self.y * local.y + self.z * local.z
    }
}

/// Where a segment strikes a surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Fraction along the segment, in (0, 1].
    pub t: f64,
    /// The hit point, on the surface.
    pub point: DVec3,
    /// Unit normal pointing back toward the side the segment came from.
    pub normal: DVec3,
    /// Heightfield coordinates of the hit, in metres (see the module docs).
    pub uv: DVec2,
    /// Whether the particle struck the front (a rectangle's +Z side, a cylinder's outside).
    pub front: bool,
}

/// An axis-aligned box, for cheap rejection before the exact test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: DVec3,
    pub max: DVec3,
}

impl Aabb {
    pub fn of_segment(p0: DVec3, p1: DVec3) -> Self {
        Self { min: p0.min(p1), max: p0.max(p1) }
    }

    /// Both boxes' six comparisons at once (no branch between them: which box a tree walk meets overlaps
    /// is hard to predict).
    #[inline]
    pub fn overlaps(&self, other: &Aabb) -> bool {
        (self.min.cmple(other.max) & other.min.cmple(self.max)).all()
    }

    pub fn contains(&self, p: DVec3) -> bool {
        self.min.cmple(p).all() && p.cmple(self.max).all()
    }

    /// How far `p` lies outside the box along each axis (zero where it is within the box's range).
    #[inline]
    pub fn gap(&self, p: DVec3) -> DVec3 {
        (self.min - p).max(p - self.max).max(DVec3::ZERO)
    }
}

/// A shape placed in the world, ready for segment tests.
#[derive(Clone, Debug, PartialEq)]
pub enum PlacedShape {
    Rectangle { frame: Frame, half: DVec2 },
    Cylinder { frame: Frame, radius: f64, half_length: f64, theta_start: f64, theta_span: f64 },
}

impl PlacedShape {
    pub fn new(shape: &SurfaceShape, frame: Frame) -> Self {
        match *shape {
            SurfaceShape::Rectangle { size_m } => {
                PlacedShape::Rectangle { frame, half: DVec2::new(size_m.0, size_m.1) * 0.5 }
            }
            SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => PlacedShape::Cylinder {
                frame,
                radius: radius_m,
                half_length: length_m * 0.5,
                theta_start: arc_deg.0.to_radians(),
                theta_span: (arc_deg.1 - arc_deg.0).to_radians(),
            },
        }
    }

    /// A box that contains the whole shape.
    pub fn aabb(&self) -> Aabb {
        match self {
            PlacedShape::Rectangle { frame, half } => {
                let ext = (frame.x * half.x).abs() + (frame.y * half.y).abs();
                Aabb { min: frame.origin - ext, max: frame.origin + ext }
            }
            PlacedShape::Cylinder { frame, radius, half_length, .. } => {
                let a = frame.y;
                let ends = (a * *half_length).abs();
                // The extent of a circle of radius r with normal a along world axis i is r sqrt(1 - a_i^2).
                let disc = (DVec3::ONE - a * a).max(DVec3::ZERO).to_array().map(f64::sqrt);
                let ext = ends + DVec3::from_array(disc) * *radius;
                Aabb { min: frame.origin - ext, max: frame.origin + ext }
            }
        }
    }

    /// The earliest hit of the segment `p0 -> p1` on this shape, if any.
    #[inline]
    pub fn intersect(&self, p0: DVec3, p1: DVec3) -> Option<Hit> {
        match self {
            PlacedShape::Rectangle { frame, half } => intersect_rectangle(frame, *half, p0, p1),
            PlacedShape::Cylinder { frame, radius, half_length, theta_start, theta_span } => {
                intersect_cylinder(frame, *radius, *half_length, *theta_start, *theta_span, p0, p1)
            }
        }
    }

    /// The end-point test (the discrete method of simple particle systems, kept for comparison): a
    /// contact only when the end point `p1` lies on the far side of the surface from `p0` (behind a
    /// rectangle's plane, or across a cylinder's wall) and its projection falls on the shape; the contact
    /// is that projection, at `t = 1`. What the segment crosses in between goes unseen, so a step longer
    /// than a bar is thick passes through it.
    #[inline]
    pub fn end_point_hit(&self, p0: DVec3, p1: DVec3) -> Option<Hit> {
        match self {
            PlacedShape::Rectangle { frame, half } => {
                let (r0, r1) = (p0 - frame.origin, p1 - frame.origin);
                let (d0, d1) = (r0.dot(frame.z), r1.dot(frame.z));
                if !((d0 > 0.0 && d1 <= 0.0) || (d0 < 0.0 && d1 >= 0.0)) {
                    return None;
                }
                let (lx, ly) = (r1.dot(frame.x), r1.dot(frame.y));
                if lx.abs() > half.x || ly.abs() > half.y {
                    return None;
                }
                Some(Hit {
                    t: 1.0,
                    point: frame.origin + frame.x * lx + frame.y * ly,
                    normal: if d0 > 0.0 { frame.z } else { -frame.z },
                    uv: DVec2::new(lx + half.x, ly + half.y),
                    front: d0 > 0.0,
                })
            }
            PlacedShape::Cylinder { frame, radius, half_length, theta_start, theta_span } => {
                let radial_of = |p: DVec3| {
                    let r = p - frame.origin;
                    (DVec2::new(r.dot(frame.x), r.dot(frame.z)), r.dot(frame.y))
                };
                let ((w0, _), (w1, axial)) = (radial_of(p0), radial_of(p1));
                let (outside0, outside1) = (w0.length() > *radius, w1.length() >= *radius);
                let len = w1.length();
                if outside0 == outside1 || axial.abs() > *half_length || len == 0.0 {
                    return None;
                }
                let along = ((-w1.y).atan2(w1.x) - theta_start).rem_euclid(std::f64::consts::TAU);
                if along > *theta_span {
                    return None;
                }
                let radial = (frame.x * w1.x + frame.z * w1.y) / len;
                let side = if outside0 { 1.0 } else { -1.0 };
                Some(Hit {
                    t: 1.0,
                    point: frame.origin + frame.y * axial + radial * *radius,
                    normal: radial * side,
                    uv: DVec2::new(radius * along, axial + half_length),
                    front: outside0,
                })
            }
        }
    }

    /// The surface point at heightfield coordinates `uv` and the unit normal of its front (a rectangle's +Z,
    /// a cylinder's outward radial direction).
    pub fn point_at(&self, uv: DVec2) -> (DVec3, DVec3) {
        match self {
            PlacedShape::Rectangle { frame, half } => {
                (frame.origin + frame.x * (uv.x - half.x) + frame.y * (uv.y - half.y), frame.z)
            }
            PlacedShape::Cylinder { frame, radius, half_length, theta_start, .. } => {
                let theta = theta_start + uv.x / radius;
                let radial = frame.x * theta.cos() - frame.z * theta.sin();
                (frame.origin + frame.y * (uv.y - half_length) + radial * *radius, radial)
            }
        }
    }

    pub fn frame(&self) -> &Frame {
        match self {
            PlacedShape::Rectangle { frame, .. } | PlacedShape::Cylinder { frame, .. } => frame,
        }
    }
}

/// Segment against a finite rectangle of half extents `half` in the frame's XY plane.
#[inline]
pub fn intersect_rectangle(frame: &Frame, half: DVec2, p0: DVec3, p1: DVec3) -> Option<Hit> {
    let r0 = p0 - frame.origin;
    let r1 = p1 - frame.origin;
    let d0 = r0.dot(frame.z);
    let d1 = r1.dot(frame.z);
    let crosses = (d0 > 0.0 && d1 <= 0.0) || (d0 < 0.0 && d1 >= 0.0);
    if !crosses {
        return None;
    }
    let t = d0 / (d0 - d1);
    let x0 = r0.dot(frame.x);
    let y0 = r0.dot(frame.y);
    let lx = x0 + (r1.dot(frame.x) - x0) * t;
    let ly = y0 + (r1.dot(frame.y) - y0) * t;
    if lx.abs() > half.x || ly.abs() > half.y {
        return None;
    }
    Some(Hit {
        t,
        point: frame.origin + frame.x * lx + frame.y * ly,
        normal: if d0 > 0.0 { frame.z } else { -frame.z },
        uv: DVec2::new(lx + half.x, ly + half.y),
        front: d0 > 0.0,
    })
}

/// Segment against an open tube of `radius` about the frame's Y axis, axial range `[-half_length,
/// half_length]`, angular range `[theta_start, theta_start + theta_span]`.
#[inline]
pub fn intersect_cylinder(
    frame: &Frame,
    radius: f64,
    half_length: f64,
    theta_start: f64,
    theta_span: f64,
    p0: DVec3,
    p1: DVec3,
) -> Option<Hit> {
    let r0 = p0 - frame.origin;
    let d = p1 - p0;
    let a0 = r0.dot(frame.y);
    let ad = d.dot(frame.y);
    // Radial parts, in the frame's X/Z coordinates.
    let w0 = DVec2::new(r0.dot(frame.x), r0.dot(frame.z));
    let wd = DVec2::new(d.dot(frame.x), d.dot(frame.z));
    let a = wd.length_squared();
    if a == 0.0 {
        return None; // no radial motion: the distance to the axis never changes
    }
    let b = w0.dot(wd);
    let c = w0.length_squared() - radius * radius;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    // Numerically stable roots of a t^2 + 2 b t + c = 0.
    let q = -(b + b.signum() * disc.sqrt());
    let (mut t1, mut t2) = if q == 0.0 { (0.0, 0.0) } else { (q / a, c / q) };
    if t1 > t2 {
        std::mem::swap(&mut t1, &mut t2);
    }
    // Entering the tube (from outside) at t1, leaving it (from inside) at t2.
    let candidates: [(f64, f64); 2] = if c > 0.0 { [(t1, 1.0), (t2, -1.0)] } else { [(t2, -1.0), (f64::NAN, 0.0)] };
    for (t, side) in candidates {
        if !(t > 0.0 && t <= 1.0) {
            continue;
        }
        let axial = a0 + ad * t;
        if axial.abs() > half_length {
            continue;
        }
        let w = w0 + wd * t;
        let theta = (-w.y).atan2(w.x);
        let along = (theta - theta_start).rem_euclid(std::f64::consts::TAU);
        if along > theta_span {
            continue;
        }
        let len = w.length();
        if len == 0.0 {
            continue;
        }
        let radial = (frame.x * w.x + frame.z * w.y) / len;
        return Some(Hit {
            t,
            point: frame.origin + frame.y * axial + radial * radius,
            normal: radial * side,
            uv: DVec2::new(radius * along, axial + half_length),
            front: side > 0.0,
        });
    }
    None
}

/// Reflects `velocity` about the unit `normal`, scaling the normal part by `normal_restitution` and the
/// tangential part by `tangential_restitution`.
#[inline]
pub fn reflect(velocity: DVec3, normal: DVec3, normal_restitution: f64, tangential_restitution: f64) -> DVec3 {
    let vn = normal * velocity.dot(normal);
    let vt = velocity - vn;
    vt * tangential_restitution - vn * normal_restitution
}

/// The impact angle in degrees between a velocity and a surface normal: 0 for a perpendicular impact, 90
/// for a grazing one.
#[inline]
pub fn impact_angle_deg(velocity: DVec3, normal: DVec3) -> f64 {
    let speed = velocity.length();
    if speed == 0.0 {
        return 0.0;
    }
    (velocity.dot(normal).abs() / speed).clamp(0.0, 1.0).acos().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall() -> PlacedShape {
        // 2 m x 1 m wall in the XY plane, facing +Z.
        PlacedShape::new(&SurfaceShape::Rectangle { size_m: (2.0, 1.0) }, Frame::new(DVec3::ZERO, DQuat::IDENTITY))
    }

    fn bar(radius: f64) -> PlacedShape {
        // Vertical bar (axis +Y), 2 m long, centred on the origin.
        PlacedShape::new(
            &SurfaceShape::Cylinder { radius_m: radius, length_m: 2.0, arc_deg: (0.0, 360.0) },
            Frame::new(DVec3::ZERO, DQuat::IDENTITY),
        )
    }

    #[test]
    fn rectangle_head_on_hit() {
        let hit = wall().intersect(DVec3::new(0.3, 0.2, 1.0), DVec3::new(0.3, 0.2, -1.0)).unwrap();
        assert!((hit.t - 0.5).abs() < 1e-15);
        assert!((hit.point - DVec3::new(0.3, 0.2, 0.0)).length() < 1e-15);
        assert_eq!(hit.normal, DVec3::Z);
        assert!((hit.uv - DVec2::new(1.3, 0.7)).length() < 1e-15);
    }

    #[test]
    fn rectangle_from_behind_gets_back_normal() {
        let hit = wall().intersect(DVec3::new(0.0, 0.0, -0.5), DVec3::new(0.0, 0.0, 0.5)).unwrap();
        assert_eq!(hit.normal, -DVec3::Z);
    }

    #[test]
    fn rectangle_misses_outside_bounds_and_short_of_the_plane() {
        let w = wall();
        assert!(w.intersect(DVec3::new(1.01, 0.0, 1.0), DVec3::new(1.01, 0.0, -1.0)).is_none());
        assert!(w.intersect(DVec3::new(0.0, 0.51, 1.0), DVec3::new(0.0, 0.51, -1.0)).is_none());
        assert!(w.intersect(DVec3::new(0.0, 0.0, 1.0), DVec3::new(0.0, 0.0, 0.001)).is_none());
    }

    #[test]
    fn rectangle_parallel_segments_never_hit() {
        let w = wall();
        // Parallel above the plane, and parallel lying in it.
        assert!(w.intersect(DVec3::new(-0.5, 0.0, 0.1), DVec3::new(0.5, 0.0, 0.1)).is_none());
        assert!(w.intersect(DVec3::new(-0.5, 0.0, 0.0), DVec3::new(0.5, 0.0, 0.0)).is_none());
    }

    #[test]
    fn rectangle_segment_ending_on_the_plane_hits_and_starting_on_it_does_not() {
        let w = wall();
        let hit = w.intersect(DVec3::new(0.0, 0.0, 1.0), DVec3::new(0.0, 0.0, 0.0)).unwrap();
        assert_eq!(hit.t, 1.0);
        assert!(w.intersect(DVec3::new(0.0, 0.0, 0.0), DVec3::new(0.0, 0.0, 1.0)).is_none());
        assert!(w.intersect(DVec3::new(0.0, 0.0, 0.0), DVec3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn rectangle_grazing_at_a_shallow_angle_is_found_exactly() {
        // 0.001 degrees above the plane: still crosses it within the segment.
        let slope = 0.001f64.to_radians().tan();
        let p0 = DVec3::new(-0.9, 0.0, 1.8 * slope * 0.5);
        let p1 = DVec3::new(0.9, 0.0, -1.8 * slope * 0.5);
        let hit = wall().intersect(p0, p1).unwrap();
        assert!((hit.t - 0.5).abs() < 1e-9);
        assert!(hit.point.x.abs() < 1e-9);
    }

    #[test]
    fn cylinder_from_outside_hits_the_near_side() {
        let hit = bar(0.004).intersect(DVec3::new(0.0, 0.1, 1.0), DVec3::new(0.0, 0.1, -1.0)).unwrap();
        assert!((hit.point - DVec3::new(0.0, 0.1, 0.004)).length() < 1e-12);
        assert!((hit.normal - DVec3::Z).length() < 1e-12);
        assert!((hit.t - (1.0 - 0.004) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn cylinder_from_inside_hits_the_wall_ahead() {
        let tunnel = bar(3.0);
        let hit = tunnel.intersect(DVec3::new(0.0, 0.0, 0.0), DVec3::new(4.0, 0.0, 0.0)).unwrap();
        assert!((hit.point - DVec3::new(3.0, 0.0, 0.0)).length() < 1e-12);
        assert!((hit.normal + DVec3::X).length() < 1e-12, "normal faces the inside");
        assert!((hit.t - 0.75).abs() < 1e-12);
        // theta = atan2(-z, x) = 0 at +X.
        assert!(hit.uv.x.abs() < 1e-12);
        assert!((hit.uv.y - 1.0).abs() < 1e-12);
    }

    #[test]
    fn cylinder_angle_coordinate_runs_right_handed_about_the_axis() {
        // Local -Z is theta = +90 degrees: u = r * pi/2.
        let hit = bar(2.0).intersect(DVec3::ZERO, DVec3::new(0.0, 0.0, -3.0)).unwrap();
        assert!((hit.uv.x - 2.0 * std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn cylinder_arc_limits_the_surface() {
        let arch = PlacedShape::new(
            &SurfaceShape::Cylinder { radius_m: 3.0, length_m: 2.0, arc_deg: (0.0, 180.0) },
            Frame::new(DVec3::ZERO, DQuat::IDENTITY),
        );
        // theta = +90 deg (local -Z) is in the arc, theta = -90 deg (local +Z) is not.
        assert!(arch.intersect(DVec3::ZERO, DVec3::new(0.0, 0.0, -4.0)).is_some());
        assert!(arch.intersect(DVec3::ZERO, DVec3::new(0.0, 0.0, 4.0)).is_none());
    }

    #[test]
    fn cylinder_parallel_to_axis_never_hits() {
        let b = bar(0.5);
        assert!(b.intersect(DVec3::new(0.2, -0.5, 0.0), DVec3::new(0.2, 0.5, 0.0)).is_none());
        assert!(b.intersect(DVec3::new(0.8, -0.5, 0.0), DVec3::new(0.8, 0.5, 0.0)).is_none());
    }

    #[test]
    fn cylinder_grazing_tangent_lines() {
        let b = bar(0.5);
        assert!(b.intersect(DVec3::new(0.5 + 1e-9, 0.0, 1.0), DVec3::new(0.5 + 1e-9, 0.0, -1.0)).is_none());
        let hit = b.intersect(DVec3::new(0.5 - 1e-9, 0.0, 1.0), DVec3::new(0.5 - 1e-9, 0.0, -1.0)).unwrap();
        assert!(hit.point.is_finite() && hit.normal.is_finite());
        assert!((hit.point.length() - 0.5).abs() < 1e-9);
    }

    #[test]
    fn cylinder_open_end_lets_a_particle_in_to_hit_the_inner_wall() {
        // A pipe along Y from -1 to 1; a segment that enters the infinite tube beyond the end (y > 1) and
        // leaves it inside the finite length strikes the inner wall.
        let b = bar(0.5);
        let hit = b.intersect(DVec3::new(0.0, 1.5, 1.0), DVec3::new(0.0, 0.5, -1.0)).unwrap();
        assert!(hit.normal.z > 0.0 && hit.point.z < 0.0, "inner wall on the far side: {hit:?}");
    }

    #[test]
    fn cylinder_starting_on_the_wall() {
        let b = bar(0.5);
        // Leaving outward: no hit. Heading inward: the far wall.
        assert!(b.intersect(DVec3::new(0.5, 0.0, 0.0), DVec3::new(1.5, 0.0, 0.0)).is_none());
        let hit = b.intersect(DVec3::new(0.5, 0.0, 0.0), DVec3::new(-1.5, 0.0, 0.0)).unwrap();
        assert!((hit.point.x + 0.5).abs() < 1e-12);
    }

    #[test]
    fn thin_bar_is_found_by_a_long_segment() {
        // 8 mm bar, 40 m/s for 10 ms: a 0.4 m segment passing through it.
        let b = bar(0.004);
        let hit = b.intersect(DVec3::new(0.001, 0.0, 0.2), DVec3::new(0.001, 0.0, -0.2)).unwrap();
        assert!(hit.point.z > 0.0 && (hit.point.length() - 0.004).abs() < 1e-12);
    }

    #[test]
    fn point_at_inverts_the_hit_coordinates() {
        let frame = Frame::new(DVec3::new(3.0, -1.0, 2.0), DQuat::from_rotation_x(1.1) * DQuat::from_rotation_z(0.4));
        let shapes = [
            PlacedShape::new(&SurfaceShape::Rectangle { size_m: (2.0, 1.0) }, frame),
            PlacedShape::new(&SurfaceShape::Cylinder { radius_m: 1.5, length_m: 2.0, arc_deg: (-30.0, 210.0) }, frame),
        ];
        for shape in &shapes {
            for uv in [DVec2::new(0.3, 0.2), DVec2::new(1.7, 0.9)] {
                let (p, n) = shape.point_at(uv);
                let hit = shape.intersect(p + n * 0.1, p - n * 0.1).expect("a segment through the point hits");
                assert!((hit.uv - uv).length() < 1e-9, "{:?} vs {uv}", hit.uv);
                assert!(hit.front && (hit.normal - n).length() < 1e-9);
            }
        }
    }

    #[test]
    fn reflection_scales_parts() {
        let v = DVec3::new(3.0, 0.0, -4.0);
        let r = reflect(v, DVec3::Z, 0.5, 0.25);
        assert!((r - DVec3::new(0.75, 0.0, 2.0)).length() < 1e-15);
        assert!((impact_angle_deg(DVec3::new(0.0, 0.0, -1.0), DVec3::Z)).abs() < 1e-12);
        assert!((impact_angle_deg(DVec3::new(1.0, 0.0, -1.0), DVec3::Z) - 45.0).abs() < 1e-12);
    }

    #[test]
    fn aabbs_contain_their_shapes() {
        let tilted = Frame::new(DVec3::new(1.0, 2.0, 3.0), DQuat::from_rotation_x(0.7) * DQuat::from_rotation_y(0.3));
        let cyl =
            PlacedShape::new(&SurfaceShape::Cylinder { radius_m: 0.5, length_m: 2.0, arc_deg: (0.0, 360.0) }, tilted);
        let bb = cyl.aabb();
        for k in 0..64 {
            let th = k as f64 / 64.0 * std::f64::consts::TAU;
            for y in [-1.0, 1.0] {
                let p = tilted.point(DVec3::new(0.5 * th.cos(), y, -0.5 * th.sin()));
                assert!(p.cmpge(bb.min - 1e-12).all() && p.cmple(bb.max + 1e-12).all(), "{p} outside {bb:?}");
            }
        }
    }

    #[test]
    fn the_end_point_test_sees_only_where_a_step_ends() {
        let w = wall();
        // Crossing the wall, ending 10 cm behind it: the contact is the end point's projection.
        let hit = w.end_point_hit(DVec3::new(0.2, 0.1, 0.5), DVec3::new(0.3, 0.1, -0.1)).unwrap();
        assert_eq!((hit.t, hit.point, hit.normal, hit.front), (1.0, DVec3::new(0.3, 0.1, 0.0), DVec3::Z, true));
        assert!((hit.uv - DVec2::new(1.3, 0.6)).length() < 1e-12);
        // Crossing inside the wall but ending beyond its edge: missed (the segment test finds it).
        let (p0, p1) = (DVec3::new(0.9, 0.0, 0.1), DVec3::new(1.1, 0.0, -0.1));
        assert!(w.end_point_hit(p0, p1).is_none() && w.intersect(p0, p1).is_some());
        // A bar crossed in one step: missed; a step ending inside it: struck from outside.
        let b = bar(0.004);
        let (p0, p1) = (DVec3::new(0.0, 0.0, 0.2), DVec3::new(0.0, 0.0, -0.2));
        assert!(b.end_point_hit(p0, p1).is_none() && b.intersect(p0, p1).is_some());
        let hit = b.end_point_hit(p0, DVec3::new(0.0, 0.0, 0.001)).unwrap();
        assert!((hit.point - DVec3::new(0.0, 0.0, 0.004)).length() < 1e-12 && hit.front);
        assert!((hit.normal - DVec3::Z).length() < 1e-12);
        // From inside a tube (a tunnel), ending beyond its wall: struck on the inside.
        let hit = bar(1.0).end_point_hit(DVec3::ZERO, DVec3::new(1.2, 0.0, 0.0)).unwrap();
        assert!(!hit.front && (hit.normal + DVec3::X).length() < 1e-12 && (hit.point - DVec3::X).length() < 1e-12);
    }
}
