//! What happens at an impact: the rebound curve, restitution, and the deposited layer's density.
//!
//! A [`SurfaceMaterial`] belongs to a surface. When a particle strikes it, the impact angle `α` (between the
//! particle's velocity and the surface normal: 0° perpendicular, 90° grazing) gives the rebound probability
//! `p(α)` from the material's [`ReboundCurve`], a Melbye-style table interpolated linearly in angle. The
//! particle adheres with probability `1 - p(α)` (the reference paper's Table 1 has this branch inverted) and
//! otherwise rebounds: its velocity is reflected about the normal, the normal part scaled by
//! `restitution.normal` and the tangential part by `restitution.tangential`. [`Rebound::AlwaysAdhere`]
//! catches everything, like the paper's ground plane.
//!
//! Presets ([`MaterialPreset`]) are read from the RON files in `assets/materials/`, whose comments give
//! their sources. The rebound numbers are editable defaults consistent with the published ranges, not
//! calibrated measurements: Melbye's own curve is not public.

use bevy::math::DVec3;
use serde::{Deserialize, Serialize};

/// Rebound probability against impact angle: `(angle_deg, fraction)` points, angles strictly increasing
/// within [0, 90], fractions within [0, 1]. Between points the probability is linear in angle; outside the
/// table it holds the end values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ReboundCurve(pub Vec<(f64, f64)>);

impl ReboundCurve {
    /// The rebound probability at `angle_deg`.
    pub fn probability(&self, angle_deg: f64) -> f64 {
        let pts = &self.0;
        let Some(first) = pts.first() else { return 0.0 };
        if angle_deg <= first.0 {
            return first.1;
        }
        for w in pts.windows(2) {
            let ((a0, p0), (a1, p1)) = (w[0], w[1]);
            if angle_deg <= a1 {
                return p0 + (p1 - p0) * (angle_deg - a0) / (a1 - a0);
            }
        }
        pts[pts.len() - 1].1
    }

    /// Bounds on the probability over narrow ranges of the impact angle's cosine ([`ReboundBins`]); none
    /// for a table that does not pass [`ReboundCurve::check`], whose every rebound is then worked out from
    /// the angle.
    pub fn bins(&self) -> ReboundBins {
        if self.check().is_err() {
            return ReboundBins::default();
        }
        let n = ReboundBins::BINS as f64;
        let bins = (0..ReboundBins::BINS)
            .map(|b| {
                // The angles whose cosine lies in the bin (the larger angle for the smaller cosine), widened by
                // far more than the rounding of the arc cosine and the conversion to degrees.
                let (c0, c1) = (b as f64 / n, (b + 1) as f64 / n);
                let (a_lo, a_hi) = (
                    c1.acos().to_degrees() - ReboundBins::ANGLE_MARGIN_DEG,
                    c0.acos().to_degrees() + ReboundBins::ANGLE_MARGIN_DEG,
                );
                // Linear between points and constant beyond the ends: the extremes over the range are at its
                // ends or at points inside it.
                let ends = [self.probability(a_lo), self.probability(a_hi)];
                let inside = self.0.iter().filter(|&&(a, _)| a > a_lo && a < a_hi).map(|&(_, p)| p);
                ends.into_iter()
                    .chain(inside)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p), hi.max(p)))
            })
            .collect();
        ReboundBins(bins)
    }

    /// Why this table is not usable, if it is not.
    pub fn check(&self) -> Result<(), String> {
        if self.0.is_empty() {
            return Err("needs at least one (angle_deg, fraction) point".into());
        }
        let mut last = f64::NEG_INFINITY;
        for (i, &(a, p)) in self.0.iter().enumerate() {
            if !(0.0..=90.0).contains(&a) {
                return Err(format!("point {i}: angle {a} deg is outside [0, 90]"));
            }
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("point {i}: fraction {p} is outside [0, 1]"));
            }
            if a <= last {
                return Err(format!("point {i}: angles must increase strictly ({a} after {last})"));
            }
            last = a;
        }
        Ok(())
    }
}

/// Bounds on a rebound curve's probability over narrow ranges of the cosine of the impact angle, so that
/// the random draw settles most impacts without the angle (its arc cosine is the costliest part of an
/// impact): bin `b` of [`ReboundBins::BINS`] holds the least and the greatest probability at the angles
/// whose cosine lies in `[b / BINS, (b + 1) / BINS]` (widened by [`ReboundBins::ANGLE_MARGIN_DEG`]). A draw
/// clear of them (by 1e-12, beyond the rounding of the interpolation) gives the answer the probability at
/// the angle would; the others are left to it. Empty (nothing settled) without a usable curve.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReboundBins(Vec<(f64, f64)>);

impl ReboundBins {
    /// Bins over cosines from 0 to 1 (a power of two: the bin of a cosine is found without rounding).
    pub const BINS: usize = 256;
    /// How far each bin's angles are widened: many orders of magnitude beyond the rounding of
    /// `acos(cos).to_degrees()`.
    pub const ANGLE_MARGIN_DEG: f64 = 1e-6;

    /// The bins of `rebound`'s curve (none for [`Rebound::AlwaysAdhere`], which needs none).
    pub fn of(rebound: &Rebound) -> Self {
        match rebound {
            Rebound::Curve(curve) => curve.bins(),
            Rebound::AlwaysAdhere => Self::default(),
        }
    }

    /// Whether a particle rebounds for a uniform draw `draw` (it does when the draw is below the
    /// probability) at an impact whose angle has cosine `cos_angle`, where the bins settle that; `None`
    /// where the angle is needed (and for a cosine outside [0, 1] or not a number).
    #[inline]
    pub fn settles(&self, cos_angle: f64, draw: f64) -> Option<bool> {
        if self.0.is_empty() || !(0.0..=1.0).contains(&cos_angle) {
            return None;
        }
        // Scaling by a power of two is exact, so the truncation is the bin the cosine lies in.
        let (lo, hi) = self.0[((cos_angle * Self::BINS as f64) as usize).min(Self::BINS - 1)];
        if draw >= hi + 1e-12 {
            Some(false)
        } else if draw < lo - 1e-12 {
            Some(true)
        } else {
            None
        }
    }
}

/// Whether and how particles rebound from a surface.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Rebound {
    /// Rebound probability from the impact angle.
    Curve(ReboundCurve),
    /// Every particle that strikes the surface stays there (a catch plane).
    AlwaysAdhere,
}

/// Velocity scaling of a rebound, each factor within [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Restitution {
    /// Factor on the velocity component along the normal.
    pub normal: f64,
    /// Factor on the component in the surface's tangent plane.
    pub tangential: f64,
}

/// What the layer's `h_max` limits (see [`crate::stages::detach`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum FailureCriterion {
    /// The reference paper's: the thickness difference between neighbouring cells. A difference over one
    /// cell, so the layer a surface holds changes with the cell size.
    #[default]
    NeighbourDifference,
    /// The layer's thickness itself, averaged over a patch: where the layer, averaged with Gaussian weights
    /// of standard deviation `patch_m` (the size of a lump that tears away as one), grows thicker than
    /// `h_max` (the thickest layer the orientation holds under its own weight), the patch sheds what lies
    /// above it. The average counts the deposit's own spread over the cells, so the criterion is the same
    /// at any cell size finer than the patch.
    LayerLimit { patch_m: f64 },
}

/// Cohesion failure of the fresh layer (see [`crate::stages::detach`]): what the layer holds on a wall and
/// overhead, as a difference between neighbouring cells or as a thickness ([`FailureCriterion`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cohesion {
    /// h_max on a vertical surface, metres.
    pub h_max_wall_m: f64,
    /// h_max under a ceiling (deposit-side normal pointing straight down), metres.
    pub h_max_overhead_m: f64,
    /// What h_max limits; the paper's neighbour difference by default.
    #[serde(default)]
    pub criterion: FailureCriterion,
    /// Setting accelerator: h_max grows by this fraction per second since the cell's last deposit
    /// (`h_max (1 + rate t)`). 0 (the default) turns it off.
    #[serde(default)]
    pub hardening_per_s: f64,
}

impl Cohesion {
    /// h_max for a deposit-side normal at `phi_deg` from the direction of gravity: 0 overhead, 90 a wall,
    /// linear in between; above 90 (a surface facing upward) `h_wall / cos(phi - 90)`, infinite on a floor.
    pub fn h_max(&self, phi_deg: f64) -> f64 {
        if phi_deg <= 90.0 {
            self.h_max_overhead_m + (self.h_max_wall_m - self.h_max_overhead_m) * phi_deg.max(0.0) / 90.0
        } else {
            let c = (phi_deg - 90.0).to_radians().cos();
            if c <= 1e-9 { f64::INFINITY } else { self.h_max_wall_m / c }
        }
    }
}

/// The "cushion" effect: rebound is higher on bare substrate than on fresh shotcrete. The rebound
/// probability is multiplied by a factor that moves linearly from `substrate_factor` at zero local
/// thickness to `layer_factor` at `thickness_m` and beyond (the result is capped at 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cushion {
    pub thickness_m: f64,
    pub substrate_factor: f64,
    pub layer_factor: f64,
}

impl Cushion {
    /// The factor at local layer thickness `h` metres.
    #[inline]
    pub fn factor(&self, h: f64) -> f64 {
        let x = (h / self.thickness_m).clamp(0.0, 1.0);
        self.substrate_factor + (self.layer_factor - self.substrate_factor) * x
    }
}

/// Rebound by the struck face's orientation to gravity: the rebound probability of the curve (and
/// cushion) is multiplied by a factor that runs from 1 on a wall (a face whose normal is horizontal) to
/// `floor_factor` on a floor (normal straight up) and to `overhead_factor` under a ceiling (normal straight
/// down), linear in the vertical component of the normal on either side; the product is capped at 1.
/// On a floor gravity presses a particle into the layer during its impact, overhead it pulls it off
/// (ACI 506R: floors 5-15 %, walls 15-30 %, overhead 25-50 %).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrientationRebound {
    /// The factor on a floor, within [0, 10].
    pub floor_factor: f64,
    /// The factor under a ceiling, within [0, 10].
    pub overhead_factor: f64,
}

impl OrientationRebound {
    /// The factor for a struck face of unit normal `normal` (pointing to the side the particle came from)
    /// under `gravity`; 1 without gravity.
    #[inline]
    pub fn factor(&self, normal: DVec3, gravity: DVec3) -> f64 {
        let g = gravity.length();
        if !(g > 0.0) {
            return 1.0;
        }
        // +1 on a floor, 0 on a wall, -1 overhead.
        let up = (-normal.dot(gravity) / g).clamp(-1.0, 1.0);
        if up >= 0.0 { 1.0 + (self.floor_factor - 1.0) * up } else { 1.0 + (self.overhead_factor - 1.0) * -up }
    }
}

/// The material of a spray surface.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceMaterial {
    /// Density of the deposited layer in kg/m^3: turns deposited mass into thickness.
    pub density_kg_m3: f64,
    pub rebound: Rebound,
    pub restitution: Restitution,
    /// Cohesion failure; `None`: the layer never falls off.
    #[serde(default)]
    pub cohesion: Option<Cohesion>,
    /// Layer-dependent rebound; `None`: the rebound curve alone (the reference paper's model).
    #[serde(default)]
    pub cushion: Option<Cushion>,
    /// Rebound by the struck face's orientation to gravity; `None`: the impact angle alone (the reference
    /// paper's model).
    #[serde(default)]
    pub orientation: Option<OrientationRebound>,
}

impl SurfaceMaterial {
    /// The probability that a particle striking at `angle_deg` rebounds (on bare substrate if the
    /// material has a cushion: see [`SurfaceMaterial::rebound_probability_on`]).
    #[inline]
    pub fn rebound_probability(&self, angle_deg: f64) -> f64 {
        match &self.rebound {
            Rebound::Curve(curve) => curve.probability(angle_deg),
            Rebound::AlwaysAdhere => 0.0,
        }
    }

    /// [`ReboundBins::settles`] for this material on bare substrate, `bins` being its curve's
    /// ([`ReboundBins::of`]). `None` when the angle is needed (and always with a cushion).
    #[inline]
    pub fn rebound_settled(&self, bins: &ReboundBins, cos_angle: f64, draw: f64) -> Option<bool> {
        match (&self.rebound, &self.cushion) {
            (_, Some(_)) => None,
            (Rebound::Curve(_), None) => bins.settles(cos_angle, draw),
            // The probability is 0: every draw adheres.
            (Rebound::AlwaysAdhere, None) => Some(false),
        }
    }

    /// The rebound probability at `angle_deg` where the layer is `thickness_m` thick.
    #[inline]
    pub fn rebound_probability_on(&self, angle_deg: f64, thickness_m: f64) -> f64 {
        let p = self.rebound_probability(angle_deg);
        match &self.cushion {
            Some(c) => (p * c.factor(thickness_m)).min(1.0),
            None => p,
        }
    }
}

/// Materials shipped with the project, read from `assets/materials/*.ron`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MaterialPreset {
    /// Wet-mix shotcrete on rock or concrete.
    WetMix,
    /// Dry-mix shotcrete: 2-4 times the rebound of wet-mix.
    DryMix,
    /// A catch plane: everything that lands stays (the paper's ground plane).
    CatchPlane,
    /// The painted steel of a machine: robot links, spraying booms.
    MachineSteel,
}

impl MaterialPreset {
    pub const ALL: [MaterialPreset; 4] =
        [MaterialPreset::WetMix, MaterialPreset::DryMix, MaterialPreset::CatchPlane, MaterialPreset::MachineSteel];

    /// The preset's RON source.
    pub fn source(self) -> &'static str {
        match self {
            MaterialPreset::WetMix => include_str!("../../../../assets/materials/wet_mix.ron"),
            MaterialPreset::DryMix => include_str!("../../../../assets/materials/dry_mix.ron"),
            MaterialPreset::CatchPlane => include_str!("../../../../assets/materials/catch_plane.ron"),
            MaterialPreset::MachineSteel => include_str!("../../../../assets/materials/machine_steel.ron"),
        }
    }

    /// The preset's material.
    pub fn material(self) -> SurfaceMaterial {
        // The files are part of the crate and covered by a test; a parse failure is a build defect.
        ron::from_str(self.source()).expect("bundled material preset parses")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_draw_settled_by_the_cosine_gives_what_the_probability_at_the_angle_gives() {
        let mut state = 5u64;
        let mut next = || {
            state = crate::physics::rng::mix64(state);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let odd = ReboundCurve(vec![(10.0, 0.5), (30.0, 0.1), (30.5, 0.9), (89.0, 0.2)]);
        let preset_curve = |preset: MaterialPreset| match preset.material().rebound {
            Rebound::Curve(curve) => curve,
            Rebound::AlwaysAdhere => unreachable!("shotcrete rebounds"),
        };
        for (curve, preset) in
            [(preset_curve(MaterialPreset::WetMix), true), (preset_curve(MaterialPreset::DryMix), true), (odd, false)]
        {
            let bins = curve.bins();
            let (mut settled, mut cases) = (0, 0);
            for k in 0..200_000 {
                // Angles anywhere, and right at the curve's points (where the cosine comparison is closest).
                let angle = if k % 4 == 0 {
                    let (a, _) = curve.0[(k / 4) % curve.0.len()];
                    (a + (next() - 0.5) * 1e-6).clamp(0.0, 90.0)
                } else {
                    90.0 * next()
                };
                let velocity = bevy::math::DVec3::new(angle.to_radians().sin(), 0.0, -angle.to_radians().cos()) * 30.0;
                let normal = bevy::math::DVec3::Z;
                let cos_angle = (velocity.dot(normal).abs() / velocity.length()).clamp(0.0, 1.0);
                let exact_angle = crate::physics::geometry::impact_angle_deg(velocity, normal);
                let draw = next();
                cases += 1;
                if let Some(rebounds) = bins.settles(cos_angle, draw) {
                    settled += 1;
                    assert_eq!(rebounds, draw < curve.probability(exact_angle), "{draw} at {exact_angle} deg");
                }
            }
            if preset {
                assert!(settled * 100 > cases * 98, "nearly all draws are settled: {settled} of {cases}");
            }
            // A cosine that is not a number, or out of range, is left to the angle.
            assert_eq!(bins.settles(f64::NAN, 0.999), None);
            assert_eq!(bins.settles(1.0 + 1e-15, 0.999), None);
        }
        // A table built in code that would fail validation (angles not increasing) is never settled.
        let unsorted = ReboundCurve(vec![(60.0, 0.3), (10.0, 0.05), (80.0, 0.6)]);
        assert_eq!(unsorted.bins(), ReboundBins::default());
        assert_eq!(unsorted.bins().settles(0.9, 0.99), None);
    }

    #[test]
    fn presets_parse_and_are_valid() {
        for preset in MaterialPreset::ALL {
            let m: SurfaceMaterial = ron::from_str(preset.source()).unwrap_or_else(|e| panic!("{preset:?}: {e}"));
            if let Rebound::Curve(c) = &m.rebound {
                c.check().unwrap();
            }
            assert!(m.density_kg_m3 > 0.0);
        }
    }

    #[test]
    fn dry_mix_rebounds_two_to_four_times_wet_mix_near_perpendicular() {
        let wet = MaterialPreset::WetMix.material();
        let dry = MaterialPreset::DryMix.material();
        for a in [0.0, 10.0, 20.0] {
            let ratio = dry.rebound_probability(a) / wet.rebound_probability(a);
            assert!((2.0..=4.0).contains(&ratio), "ratio {ratio} at {a} deg");
        }
    }

    #[test]
    fn h_max_runs_from_overhead_to_wall_and_grows_toward_a_floor() {
        let c = Cohesion {
            h_max_wall_m: 0.02,
            h_max_overhead_m: 0.01,
            hardening_per_s: 0.0,
            criterion: FailureCriterion::NeighbourDifference,
        };
        assert_eq!(c.h_max(0.0), 0.01);
        assert!((c.h_max(45.0) - 0.015).abs() < 1e-15);
        assert_eq!(c.h_max(90.0), 0.02);
        assert!((c.h_max(150.0) - 0.04).abs() < 1e-12);
        assert_eq!(c.h_max(180.0), f64::INFINITY);
    }

    #[test]
    fn cushion_moves_rebound_from_substrate_to_layer_value() {
        let mut m = MaterialPreset::WetMix.material();
        m.cushion = Some(Cushion { thickness_m: 0.01, substrate_factor: 1.5, layer_factor: 0.5 });
        let p = m.rebound_probability(30.0);
        assert!((m.rebound_probability_on(30.0, 0.0) - 1.5 * p).abs() < 1e-15);
        assert!((m.rebound_probability_on(30.0, 0.005) - p).abs() < 1e-15);
        assert!((m.rebound_probability_on(30.0, 0.5) - 0.5 * p).abs() < 1e-15);
        m.cushion = None;
        assert_eq!(m.rebound_probability_on(30.0, 0.5), p);
    }

    #[test]
    fn curve_interpolates_linearly_and_clamps() {
        let c = ReboundCurve(vec![(10.0, 0.1), (50.0, 0.5), (90.0, 0.9)]);
        assert_eq!(c.probability(0.0), 0.1);
        assert!((c.probability(30.0) - 0.3).abs() < 1e-15);
        assert!((c.probability(70.0) - 0.7).abs() < 1e-15);
        assert_eq!(c.probability(90.0), 0.9);
        assert!(ReboundCurve(vec![(10.0, 0.1), (10.0, 0.2)]).check().is_err());
        assert!(ReboundCurve(vec![(95.0, 0.1)]).check().is_err());
        assert!(ReboundCurve(vec![(5.0, 1.5)]).check().is_err());
        assert!(ReboundCurve(vec![]).check().is_err());
    }
}
