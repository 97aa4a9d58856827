//! Encasement: the layer sprayed onto a bar becomes part of the bar that later particles strike.
//!
//! A bar (a closed cylinder surface) with an [`Encasement`] is cut along its length into sections of
//! about `section_m`. After every step each section's radius is that of a round bar holding the bar and
//! the layer deposited on the section, `r' = sqrt(r^2 + V / (π L))` (`V` the section's deposited volume,
//! `L` its length), at most `max_growth_m` more than the bar's own. The segment test meets each section at
//! its radius ([`Coat::intersect`]); the hit's heightfield coordinates are those of the bar's own
//! surface under it (the same angle and axial place), so deposits keep building the same grid.
//!
//! As the coat grows, the bar's shadow on the wall behind it (the gap no particle reaches) narrows: the
//! void between the bar's back and the wall's layer closes once the coat meets that layer.
//!
//! The bounds that let particles skip free flight take every coated bar at its largest radius
//! (`r + max_growth_m`), so they hold whatever the coat does; the flight plan is off while a coat grows
//! (its flights would be worked out against a bar that changes under them).
//!
//! Limits: the sections' ends are not faces (a particle travelling along the bar into a thicker section
//! through its end is not stopped there), the coat is round (it grows on every side at once, whichever
//! side the material landed on), and the end-point test ([`crate::settings::CollisionTest::EndPoint`])
//! sees the bar alone.

use bevy::ecs::prelude::*;
use bevy::math::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::physics::geometry::{Frame, Hit, PlacedShape};
use crate::physics::heightfield::Heightfield;
use crate::surfaces::surface::SurfaceIndex;

/// Encasement of a bar by its own layer (a component on a closed cylinder's surface entity; scenes set it
/// per rebar grid). Settings only: the coat's state lives in the [`SurfaceIndex`].
#[derive(Component, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Encasement {
    /// Length of the sections along the bar whose radius grows as one, metres.
    pub section_m: f64,
    /// The most the radius may grow, metres (the free-flight bounds reserve this much around the bar).
    pub max_growth_m: f64,
}

impl Encasement {
    /// Whether both lengths are finite and in range: a section of at least 0.1 mm, a growth in [0, 10] m.
    pub fn is_usable(&self) -> bool {
        self.section_m.is_finite() && self.section_m >= 1e-4 && (0.0..=10.0).contains(&self.max_growth_m)
    }
}

/// The coat of one bar as the segment tests see it.
#[derive(Clone, Debug, PartialEq)]
pub struct Coat {
    /// The most any section grows, metres.
    pub max_growth_m: f64,
    /// Growth of the radius of each section, metres, from the bar's lower end up; the sections split the
    /// bar's length evenly.
    pub growth_m: Vec<f64>,
}

impl Coat {
    /// The coat of `shape` (a closed cylinder: a tube open along an arc has no round coat) under
    /// `encasement`, grown as its heightfield `hf` says; `None` for another shape or unusable settings.
    pub fn new(encasement: &Encasement, shape: &PlacedShape, hf: &Heightfield) -> Option<Self> {
        let PlacedShape::Cylinder { half_length, theta_span, .. } = *shape else { return None };
        if !encasement.is_usable() || theta_span < std::f64::consts::TAU - 1e-9 {
            return None;
        }
        let sections = ((2.0 * half_length / encasement.section_m).round() as usize).clamp(1, hf.nv.max(1));
        let mut coat = Self { max_growth_m: encasement.max_growth_m, growth_m: vec![0.0; sections] };
        coat.grow(shape, hf);
        Some(coat)
    }

    /// Works each section's growth out again from the heightfield: the volume of the rows whose middles
    /// lie in the section, as a round coat (`sqrt(r^2 + V / (π L)) - r`), at most the largest growth.
    pub fn grow(&mut self, shape: &PlacedShape, hf: &Heightfield) {
        let PlacedShape::Cylinder { radius, half_length, .. } = *shape else { return };
        let n = self.growth_m.len();
        let length = 2.0 * half_length / n as f64;
        let mut volume = vec![0.0; n];
        let area = hf.cell_area();
        for j in 0..hf.nv {
            let k = ((((j as f64 + 0.5) * hf.dv) / length) as usize).min(n - 1);
            volume[k] += hf.thickness[j * hf.nu..(j + 1) * hf.nu].iter().sum::<f64>() * area;
        }
        for (g, v) in self.growth_m.iter_mut().zip(volume) {
            let grown = (radius * radius + v.max(0.0) / (std::f64::consts::PI * length)).sqrt() - radius;
            *g = if grown.is_finite() { grown.clamp(0.0, self.max_growth_m) } else { 0.0 };
        }
    }

    /// The first place the segment `p0 -> p1` meets the coated bar `shape`: each section it can reach
    /// tested as a tube of its own radius. The hit's `uv` is on the bar's own grid (arc length at the
    /// bar's radius, axial place from its lower end).
    pub fn intersect(&self, shape: &PlacedShape, p0: DVec3, p1: DVec3) -> Option<Hit> {
        let PlacedShape::Cylinder { frame, radius, half_length, theta_start, theta_span } = *shape else {
            return shape.intersect(p0, p1);
        };
        let n = self.growth_m.len();
        let length = 2.0 * half_length / n as f64;
        let (a0, a1) = ((p0 - frame.origin).dot(frame.y), (p1 - frame.origin).dot(frame.y));
        let (lo, hi) = (a0.min(a1) + half_length, a0.max(a1) + half_length);
        if !(hi >= 0.0 && lo <= 2.0 * half_length) {
            return None;
        }
        let first = ((lo / length).floor().max(0.0) as usize).min(n - 1);
        let last = ((hi / length).floor().max(0.0) as usize).min(n - 1);
        let mut best: Option<Hit> = None;
        for k in first..=last {
            let r = radius + self.growth_m[k];
            let centre = (k as f64 + 0.5) * length - half_length;
            let section = PlacedShape::Cylinder {
                frame: Frame { origin: frame.origin + frame.y * centre, ..frame },
                radius: r,
                half_length: 0.5 * length,
                theta_start,
                theta_span,
            };
            if let Some(mut hit) = section.intersect(p0, p1)
                && best.is_none_or(|b| hit.t < b.t)
            {
                hit.uv = DVec2::new(hit.uv.x * radius / r, hit.uv.y + k as f64 * length);
                best = Some(hit);
            }
        }
        best
    }

    /// How far the coat stands off the bar at axial place `v` (metres from its lower end).
    pub fn growth_at(&self, shape: &PlacedShape, v: f64) -> f64 {
        let PlacedShape::Cylinder { half_length, .. } = *shape else { return 0.0 };
        let n = self.growth_m.len();
        let k = ((v / (2.0 * half_length / n as f64)).max(0.0) as usize).min(n - 1);
        self.growth_m[k]
    }
}

/// Grows every coat from its bar's heightfield after the step's deposits (in the deposit stage).
pub fn grow_coats(mut index: ResMut<SurfaceIndex>, heightfields: Query<&Heightfield>) {
    if index.surfaces.iter().all(|s| s.coat.is_none()) {
        return;
    }
    for s in index.surfaces.iter_mut() {
        if let (Some(coat), Ok(hf)) = (s.coat.as_mut(), heightfields.get(s.entity)) {
            coat.grow(&s.shape, hf);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy::math::DQuat;

    fn uniform(mut state: u64) -> impl FnMut(f64, f64) -> f64 {
        move |lo, hi| {
            state = crate::physics::rng::mix64(state);
            lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    #[test]
    fn a_coat_is_met_where_a_bar_of_its_radius_would_be() {
        let frame = Frame::new(DVec3::new(0.1, 0.2, 0.3), DQuat::from_rotation_z(1.0) * DQuat::from_rotation_x(0.4));
        let bar = PlacedShape::Cylinder {
            frame,
            radius: 0.006,
            half_length: 0.5,
            theta_start: 0.0,
            theta_span: std::f64::consts::TAU,
        };
        for growth in [0.0, 1e-4, 0.01] {
            let coat = Coat { max_growth_m: 0.05, growth_m: vec![growth; 50] };
            let thick = PlacedShape::Cylinder {
                frame,
                radius: 0.006 + growth,
                half_length: 0.5,
                theta_start: 0.0,
                theta_span: std::f64::consts::TAU,
            };
            let mut draw = uniform(4);
            let (mut hits, mut agree) = (0, 0);
            for _ in 0..20_000 {
                let p0 = frame.origin + DVec3::new(draw(-0.6, 0.6), draw(-0.6, 0.6), draw(-0.6, 0.6)) * 0.1;
                let p1 = p0 + DVec3::new(draw(-1.0, 1.0), draw(-1.0, 1.0), draw(-1.0, 1.0)) * 0.05;
                let (a, b) = (thick.intersect(p0, p1), coat.intersect(&bar, p0, p1));
                let a = a.map(|mut h| {
                    h.uv.x *= 0.006 / (0.006 + growth);
                    h
                });
                hits += usize::from(a.is_some());
                if let (Some(a), Some(b)) = (a, b) {
                    assert!((a.t - b.t).abs() < 1e-9 && (a.uv - b.uv).length() < 1e-9, "{a:?} {b:?}");
                    agree += 1;
                } else {
                    assert_eq!(a.is_some(), b.is_some(), "{p0} -> {p1}: {a:?} against {b:?}");
                }
            }
            assert!(hits > 500 && agree == hits, "{hits} hits");
        }
    }
}
