//! Paths: joint-space waypoints, and Cartesian rasters over a surface solved into joint trajectories.
//!
//! A Cartesian raster ([`RasterPath`]) lays serpentine passes over a region of a surface in its
//! heightfield coordinates (u along a rectangle's width or a cylinder's arc, v along its height or axis),
//! from the bottom up as shotcrete is sprayed, optionally with the nozzleman's small ellipses laid over
//! it. Passes are evenly spaced between the region's edges, at most the requested spacing apart. Each
//! sample of the path (every `sample_s`) puts the nozzle tip at the stand-off along the surface normal,
//! spraying along the normal onto the chosen side, and is solved by inverse kinematics warm-started
//! from the sample before. The robot's joint positions are interpolated linearly between samples.
//! Targets inverse kinematics cannot reach within tolerance are kept in the plan as
//! [`UnreachableTarget`]s (the robot goes to the best pose found there), never dropped.

use bevy::math::{DVec2, DVec3};
use bevy_shotcrete::export::UnreachableTarget;
use bevy_shotcrete::physics::geometry::PlacedShape;
use bevy_shotcrete::scene::robots::{PassSpacing, RasterPath, Side};
use bevy_shotcrete::stages::emit::Nozzle;

use crate::kinematics::{IkTolerance, ToolChain, spread_starts};
use crate::model::{Isometry, RobotModel};

/// Joint positions over time, linearly interpolated, held before the first and after the last.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JointTrajectory {
    pub times: Vec<f64>,
    /// One full joint vector (indexed like the model's joints) per time.
    pub positions: Vec<Vec<f64>>,
}

impl JointTrajectory {
    /// A trajectory that holds `q`.
    pub fn hold(q: Vec<f64>) -> Self {
        Self { times: vec![0.0], positions: vec![q] }
    }

    pub fn end_time(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0)
    }

    /// Joint positions at time `t`, written into `out`.
    pub fn sample_into(&self, t: f64, out: &mut Vec<f64>) {
        out.clear();
        let n = self.times.len();
        if n == 0 {
            return;
        }
        if n == 1 || t <= self.times[0] {
            out.extend_from_slice(&self.positions[0]);
            return;
        }
        if t >= self.times[n - 1] {
            out.extend_from_slice(&self.positions[n - 1]);
            return;
        }
        let k = self.times.partition_point(|&x| x <= t) - 1;
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let w = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
        out.extend(self.positions[k].iter().zip(&self.positions[k + 1]).map(|(a, b)| a + w * (b - a)));
    }

    pub fn sample(&self, t: f64) -> Vec<f64> {
        let mut q = Vec::new();
        self.sample_into(t, &mut q);
        q
    }
}

/// A nozzle target along a Cartesian path, in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NozzleTarget {
    pub time_s: f64,
    pub position: DVec3,
    /// Unit spray direction.
    pub axis: DVec3,
}

/// The plan of a path: the trajectory and what could not be reached.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlannedPath {
    pub trajectory: JointTrajectory,
    pub waypoints: usize,
    pub unreachable: Vec<UnreachableTarget>,
    pub max_position_error_m: f64,
    pub max_angle_error_deg: f64,
}

/// The spray footprint's diameter at a stand-off: the aperture plus the cone's spread.
pub fn footprint_diameter(nozzle: &Nozzle, standoff_m: f64) -> f64 {
    nozzle.aperture_diameter_m + 2.0 * standoff_m * (0.5 * nozzle.spread_deg).to_radians().tan()
}

/// The raster's waypoints in heightfield coordinates: the corners of the serpentine, bottom pass first.
pub fn raster_corners(path: &RasterPath, spacing_m: f64) -> Vec<DVec2> {
    let (u0, u1) = path.u_m;
    let (v0, v1) = path.v_m;
    let height = v1 - v0;
    let passes = ((height / spacing_m - 1e-9).ceil() as usize).max(1);
    // Passes at the centres of `passes` equal bands of the region, so the edges get half a band of spray.
    let step = height / passes as f64;
    let mut corners = Vec::with_capacity(2 * passes);
    for k in 0..passes {
        let v = v0 + (k as f64 + 0.5) * step;
        let (a, b) = if k % 2 == 0 { (u0, u1) } else { (u1, u0) };
        corners.push(DVec2::new(a, v));
        corners.push(DVec2::new(b, v));
    }
    corners
}

/// Samples a raster into nozzle targets (world frame) every `sample_s` of path time.
pub fn raster_targets(path: &RasterPath, shape: &PlacedShape, nozzle: &Nozzle) -> Vec<NozzleTarget> {
    let spacing = match path.spacing {
        PassSpacing::Distance(d) => d,
        PassSpacing::Overlap(o) => footprint_diameter(nozzle, path.standoff_m) * (1.0 - o),
    };
    let corners = raster_corners(path, spacing.max(1e-3));
    let lengths: Vec<f64> = corners.windows(2).map(|w| (w[1] - w[0]).length()).collect();
    let total: f64 = lengths.iter().sum();
    let duration = total / path.speed_m_s;
    let samples = ((duration / path.sample_s).ceil() as usize).max(1);
    let side = match path.side {
        Side::Front => 1.0,
        Side::Back => -1.0,
    };
    let mut targets = Vec::with_capacity(samples + 1);
    for k in 0..=samples {
        let t = (k as f64 * path.sample_s).min(duration);
        let mut s = t * path.speed_m_s;
        // The segment of the serpentine at arc length s.
        let mut seg = 0;
        while seg + 1 < lengths.len() && s > lengths[seg] {
            s -= lengths[seg];
            seg += 1;
        }
        let (a, b) = (corners[seg], corners.get(seg + 1).copied().unwrap_or(corners[seg]));
        let along = if lengths.is_empty() || lengths[seg] <= 0.0 { 0.0 } else { (s / lengths[seg]).min(1.0) };
        let mut uv = a + (b - a) * along;
        if let Some(e) = path.ellipse {
            let tangent = (b - a).try_normalize().unwrap_or(DVec2::X);
            let normal = tangent.perp();
            let phase = std::f64::consts::TAU * t * path.speed_m_s / e.advance_per_loop_m;
            uv += tangent * (0.5 * e.length_m * phase.sin()) - normal * (0.5 * e.height_m * phase.cos());
        }
        let (point, front) = shape.point_at(uv);
        let out = front * side;
        targets.push(NozzleTarget { time_s: path.start_s + t, position: point + out * path.standoff_m, axis: -out });
    }
    targets
}

/// Solves nozzle targets (world frame) into a joint trajectory for a robot whose root sits at `root`.
pub fn solve_targets(
    model: &RobotModel,
    tool: &ToolChain,
    root: &Isometry,
    q_initial: &[f64],
    targets: &[NozzleTarget],
    tol: IkTolerance,
) -> PlannedPath {
    let to_root = root.inverse();
    // Where inverse kinematics starts again when the warm start falls short (the first target may be far
    // from the initial pose): the initial pose, then poses spread over the joint ranges.
    let mut starts = vec![q_initial.to_vec()];
    starts.extend(spread_starts(model, q_initial, 24));
    let mut plan = PlannedPath { waypoints: targets.len(), ..Default::default() };
    let mut q = q_initial.to_vec();
    for (k, target) in targets.iter().enumerate() {
        let p = to_root.transform_point(target.position);
        let a = to_root.rotation * target.axis;
        let sol = tool.solve_with_restarts(model, &q, &starts, p, a, tol);
        plan.max_position_error_m = plan.max_position_error_m.max(sol.position_error_m);
        plan.max_angle_error_deg = plan.max_angle_error_deg.max(sol.angle_error_deg);
        if !sol.reached {
            plan.unreachable.push(UnreachableTarget {
                waypoint: k,
                time_s: target.time_s,
                target_m: target.position.to_array(),
                position_error_m: sol.position_error_m,
                angle_error_deg: sol.angle_error_deg,
            });
        }
        q = sol.q;
        plan.trajectory.times.push(target.time_s);
        plan.trajectory.positions.push(q.clone());
    }
    plan
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy::math::DQuat;
    use bevy_shotcrete::physics::geometry::Frame;
    use bevy_shotcrete::physics::geometry::SurfaceShape;
    use bevy_shotcrete::scene::robots::Ellipse;

    fn wall() -> PlacedShape {
        PlacedShape::new(&SurfaceShape::Rectangle { size_m: (3.0, 2.0) }, Frame::new(DVec3::ZERO, DQuat::IDENTITY))
    }

    fn raster(spacing: PassSpacing, ellipse: Option<Ellipse>) -> RasterPath {
        RasterPath {
            surface: "wall".into(),
            u_m: (0.5, 2.5),
            v_m: (0.4, 1.2),
            side: Side::Front,
            standoff_m: 1.0,
            spacing,
            speed_m_s: 0.5,
            start_s: 1.0,
            ellipse,
            sample_s: 0.01,
        }
    }

    #[test]
    fn passes_are_evenly_spaced_within_the_region_at_most_the_spacing_apart() {
        let corners = raster_corners(&raster(PassSpacing::Distance(0.3), None), 0.3);
        // 0.8 m at most 0.3 apart: 3 passes at the centres of 3 bands, v = 0.533, 0.8, 1.067.
        assert_eq!(corners.len(), 6);
        for (k, v) in [0.4 + 0.8 / 6.0, 0.8, 1.2 - 0.8 / 6.0].into_iter().enumerate() {
            assert!((corners[2 * k].y - v).abs() < 1e-12 && (corners[2 * k + 1].y - v).abs() < 1e-12);
        }
        assert_eq!((corners[0].x, corners[1].x, corners[2].x), (0.5, 2.5, 2.5), "serpentine");
    }

    #[test]
    fn the_nozzle_stays_at_the_standoff_on_the_normal_at_the_path_speed() {
        let nozzle = Nozzle::default();
        let targets = raster_targets(&raster(PassSpacing::Overlap(0.5), None), &wall(), &nozzle);
        // Footprint at 1 m: 0.05 + 2 tan(5 deg) = 0.225 m; half overlap: passes at most 0.1125 m apart.
        let spacing = 0.5 * footprint_diameter(&nozzle, 1.0);
        assert!((spacing - 0.5 * (0.05 + 2.0 * 5f64.to_radians().tan())).abs() < 1e-12);
        for t in &targets {
            assert!((t.position.z - 1.0).abs() < 1e-12 && (t.axis - DVec3::NEG_Z).length() < 1e-12);
        }
        let passes = (0.8f64 / spacing).ceil();
        let length = passes * 2.0 + (passes - 1.0) * 0.8 / passes;
        let end = targets.last().unwrap().time_s;
        assert!((end - (1.0 + length / 0.5)).abs() < 1e-9, "{end}");
        for w in targets.windows(2) {
            let speed = (w[1].position - w[0].position).length() / (w[1].time_s - w[0].time_s);
            assert!(speed <= 0.5 + 1e-9, "{speed}");
        }
    }

    #[test]
    fn ellipses_loop_about_the_pass_and_advance_per_loop() {
        let e = Ellipse { length_m: 0.5, height_m: 0.2, advance_per_loop_m: 0.1 };
        let plain = raster_targets(&raster(PassSpacing::Distance(0.8), None), &wall(), &Nozzle::default());
        let looped = raster_targets(&raster(PassSpacing::Distance(0.8), Some(e)), &wall(), &Nozzle::default());
        assert_eq!(plain.len(), looped.len());
        // One pass (0.8 m region, 0.8 m spacing) along u at v = 0.8 (surface y = -0.2 from the centre).
        let (mut crossings, mut last_side) = (0, 0.0f64);
        for (p, l) in plain.iter().zip(&looped) {
            let d = l.position - p.position;
            assert!(d.x.abs() <= 0.25 + 1e-12, "along the pass within half the length");
            assert!(d.y.abs() <= 0.1 + 1e-12, "across it within half the height, centred: {}", d.y);
            let side = d.y.signum();
            if side != last_side && last_side != 0.0 {
                crossings += 1;
            }
            last_side = side;
        }
        // 2 m of pass at 0.1 m per loop: 20 loops, two crossings of the ellipse's centre line each.
        assert!((38..=41).contains(&crossings), "{crossings}");
    }
}
