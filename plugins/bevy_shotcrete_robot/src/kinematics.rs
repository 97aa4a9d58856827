//! Forward kinematics over the URDF tree and damped-least-squares inverse kinematics for a nozzle.
//!
//! Joint positions are a slice indexed like [`RobotModel::joints`] (fixed joints' entries are ignored).
//! Poses are in the robot's root frame (the URDF's Z-up frame).
//!
//! The inverse kinematics task is a nozzle tip position and spray axis (5 constraints: the roll about the
//! spray axis is free, as it does not change the spray). Each iteration solves
//! `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ r` for the residual `r = [p* - p, a* - a]` (position in metres, axis as a
//! unit-vector difference), with λ adapted Levenberg-Marquardt style (halved after a step that lowers the
//! error, the step retried with λ × 4 otherwise), and joint limits enforced by clamping after each step.
//! A target counts as reached within [`IkTolerance`]; otherwise the best pose found is returned with its
//! errors, and the caller reports it.

use bevy::math::{DQuat, DVec3};

use crate::model::{Isometry, JointKind, RobotModel};

/// The pose of every link for joint positions `q`.
pub fn link_poses(model: &RobotModel, q: &[f64]) -> Vec<Isometry> {
    let mut poses = vec![Isometry::IDENTITY; model.links.len()];
    for &j in &model.joint_order {
        let joint = &model.joints[j];
        poses[joint.child] = poses[joint.parent].mul(&joint.transform(q[j]));
    }
    poses
}

/// A nozzle carried on a link: the chain that moves it and its offset.
#[derive(Clone, Debug, PartialEq)]
pub struct ToolChain {
    pub link: usize,
    /// Joints from the root to the link, root first (fixed ones included).
    pub joints: Vec<usize>,
    /// The nozzle frame in the link frame; the spray axis is its +Z.
    pub offset: Isometry,
}

/// How close counts as reached.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkTolerance {
    pub position_m: f64,
    pub angle_deg: f64,
}

impl Default for IkTolerance {
    /// 1 mm and 0.5 degrees.
    fn default() -> Self {
        Self { position_m: 1e-3, angle_deg: 0.5 }
    }
}

/// What inverse kinematics found.
#[derive(Clone, Debug, PartialEq)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub position_error_m: f64,
    pub angle_error_deg: f64,
    pub reached: bool,
}

impl ToolChain {
    pub fn new(model: &RobotModel, link: usize, offset: Isometry) -> Self {
        Self { link, joints: model.chain_to(link), offset }
    }

    /// The nozzle frame for joint positions `q`.
    pub fn nozzle_pose(&self, model: &RobotModel, q: &[f64]) -> Isometry {
        let mut t = Isometry::IDENTITY;
        for &j in &self.joints {
            t = t.mul(&model.joints[j].transform(q[j]));
        }
        t.mul(&self.offset)
    }

    /// Nozzle position and spray axis, and the Jacobian columns `(∂p/∂q_j, ∂a/∂q_j)` of the movable joints
    /// of the chain, in chain order.
    fn jacobian(&self, model: &RobotModel, q: &[f64]) -> (DVec3, DVec3, Vec<(usize, DVec3, DVec3)>) {
        let mut frames = Vec::with_capacity(self.joints.len());
        let mut t = Isometry::IDENTITY;
        for &j in &self.joints {
            let joint = &model.joints[j];
            let at_joint = t.mul(&joint.origin);
            frames.push((j, at_joint.translation, at_joint.rotation * joint.axis));
            t = t.mul(&joint.transform(q[j]));
        }
        let nozzle = t.mul(&self.offset);
        let (p, a) = (nozzle.translation, nozzle.rotation * DVec3::Z);
        let mut columns: Vec<(usize, DVec3, DVec3)> = Vec::with_capacity(frames.len());
        for (j, origin, axis) in frames {
            let (dp, da) = match model.joints[j].kind {
                JointKind::Revolute | JointKind::Continuous => (axis.cross(p - origin), axis.cross(a)),
                JointKind::Prismatic => (axis, DVec3::ZERO),
                JointKind::Fixed => continue,
            };
            // A mimic joint moves with the joint it follows: its column adds to that joint's, scaled.
            let (driver, scale) = model.joints[j].mimic.map_or((j, 1.0), |m| (m.joint, m.multiplier));
            match columns.iter_mut().find(|c| c.0 == driver) {
                Some(c) => {
                    c.1 += scale * dp;
                    c.2 += scale * da;
                }
                None => columns.push((driver, scale * dp, scale * da)),
            }
        }
        (p, a, columns)
    }

    fn errors(&self, model: &RobotModel, q: &[f64], target: DVec3, axis: DVec3) -> (f64, f64) {
        let n = self.nozzle_pose(model, q);
        let a = n.rotation * DVec3::Z;
        ((target - n.translation).length(), a.dot(axis).clamp(-1.0, 1.0).acos().to_degrees())
    }

    /// Solves for a nozzle at `target` spraying along `axis` (root frame), starting from `q0`.
    pub fn solve(&self, model: &RobotModel, q0: &[f64], target: DVec3, axis: DVec3, tol: IkTolerance) -> IkSolution {
        let axis = axis.normalize();
        let mut q = q0.to_vec();
        clamp_to_limits(model, &mut q);
        model.apply_mimics(&mut q);
        // Iterate well past the tolerance so that consecutive path samples stay smooth.
        let fine = IkTolerance { position_m: 0.05 * tol.position_m, angle_deg: 0.05 * tol.angle_deg };
        let cost = |e: (f64, f64)| e.0 * e.0 + (e.1.to_radians()).powi(2);
        let mut err = self.errors(model, &q, target, axis);
        let mut lambda = 0.05;
        for _ in 0..300 {
            if err.0 <= fine.position_m && err.1 <= fine.angle_deg {
                break;
            }
            let (p, a, columns) = self.jacobian(model, &q);
            let r = [target - p, axis - a];
            // J Jᵀ (6 x 6) and the residual as one vector.
            let col = |c: &(usize, DVec3, DVec3)| [c.1.x, c.1.y, c.1.z, c.2.x, c.2.y, c.2.z];
            let cols: Vec<[f64; 6]> = columns.iter().map(col).collect();
            let rv = [r[0].x, r[0].y, r[0].z, r[1].x, r[1].y, r[1].z];
            let mut jjt = [[0.0; 6]; 6];
            for c in &cols {
                for i in 0..6 {
                    for k in 0..6 {
                        jjt[i][k] += c[i] * c[k];
                    }
                }
            }
            let mut improved = false;
            for _ in 0..12 {
                let mut m = jjt;
                for (i, row) in m.iter_mut().enumerate() {
                    row[i] += lambda * lambda;
                }
                let Some(y) = solve6(m, rv) else {
                    lambda *= 4.0;
                    continue;
                };
                let mut trial = q.clone();
                for (c, (j, _, _)) in cols.iter().zip(&columns) {
                    let dq: f64 = (0..6).map(|i| c[i] * y[i]).sum();
                    trial[*j] += dq;
                }
                clamp_to_limits(model, &mut trial);
                model.apply_mimics(&mut trial);
                let e = self.errors(model, &trial, target, axis);
                if cost(e) < cost(err) {
                    q = trial;
                    err = e;
                    lambda = (lambda * 0.5).max(1e-6);
                    improved = true;
                    break;
                }
                lambda *= 4.0;
            }
            if !improved {
                break;
            }
        }
        IkSolution {
            reached: err.0 <= tol.position_m && err.1 <= tol.angle_deg,
            q,
            position_error_m: err.0,
            angle_error_deg: err.1,
        }
    }

    /// [`ToolChain::solve`] from `q0`, and if that falls short from the `restarts` too; the best is kept.
    pub fn solve_with_restarts(
        &self,
        model: &RobotModel,
        q0: &[f64],
        restarts: &[Vec<f64>],
        target: DVec3,
        axis: DVec3,
        tol: IkTolerance,
    ) -> IkSolution {
        let mut best = self.solve(model, q0, target, axis, tol);
        for start in restarts {
            if best.reached {
                break;
            }
            let s = self.solve(model, start, target, axis, tol);
            let score = |s: &IkSolution| s.position_error_m + s.angle_error_deg.to_radians();
            if s.reached || score(&s) < score(&best) {
                best = s;
            }
        }
        best
    }
}

/// Clamps every limited joint that moves on its own into its limits, and further into the range that keeps
/// the joints that mimic it inside theirs (the mimic joints are then set by `apply_mimics`).
pub fn clamp_to_limits(model: &RobotModel, q: &mut [f64]) {
    for (j, joint) in model.joints.iter().enumerate() {
        if joint.is_actuated() {
            q[j] = q[j].clamp(joint.lower, joint.upper);
        }
    }
    for joint in &model.joints {
        let Some(m) = joint.mimic else { continue };
        if m.multiplier == 0.0 || joint.kind == JointKind::Continuous {
            continue;
        }
        let (a, b) = ((joint.lower - m.offset) / m.multiplier, (joint.upper - m.offset) / m.multiplier);
        let master = &model.joints[m.joint];
        let (lo, hi) = (a.min(b).max(master.lower), a.max(b).min(master.upper));
        if lo <= hi {
            q[m.joint] = q[m.joint].clamp(lo, hi);
        }
    }
}

/// Deterministic start points spread over the joint ranges (for restarts of inverse kinematics).
pub fn spread_starts(model: &RobotModel, base: &[f64], count: usize) -> Vec<Vec<f64>> {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..count)
        .map(|_| {
            let mut q = base.to_vec();
            for (j, joint) in model.joints.iter().enumerate() {
                let u = next();
                q[j] = match joint.kind {
                    JointKind::Fixed => 0.0,
                    JointKind::Continuous => (u * 2.0 - 1.0) * std::f64::consts::PI,
                    _ => joint.lower + u * (joint.upper - joint.lower),
                };
            }
            model.apply_mimics(&mut q);
            q
        })
        .collect()
}

/// Solves the 6 x 6 system `m x = b` by Gaussian elimination with partial pivoting.
fn solve6(mut m: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    for c in 0..6 {
        let p = (c..6).max_by(|&i, &k| m[i][c].abs().total_cmp(&m[k][c].abs()))?;
        if m[p][c].abs() < 1e-300 {
            return None;
        }
        m.swap(c, p);
        b.swap(c, p);
        let pivot = m[c];
        for r in c + 1..6 {
            let f = m[r][c] / pivot[c];
            for (x, p) in m[r][c..].iter_mut().zip(&pivot[c..]) {
                *x -= f * p;
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; 6];
    for c in (0..6).rev() {
        let s: f64 = (c + 1..6).map(|k| m[c][k] * x[k]).sum();
        x[c] = (b[c] - s) / m[c][c];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The rotation that turns the URDF's Z-up frame into the world's Y-up one: -90 degrees about X, so URDF
/// `(x, y, z)` is world `(x, z, -y)`.
pub fn z_up_to_y_up() -> DQuat {
    DQuat::from_rotation_x(-std::f64::consts::FRAC_PI_2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve6_matches_a_known_system() {
        let mut m = [[0.0; 6]; 6];
        for (i, row) in m.iter_mut().enumerate() {
            for (k, x) in row.iter_mut().enumerate() {
                *x = if i == k { 4.0 } else { 1.0 / (1.0 + i as f64 + k as f64) };
            }
        }
        let x_true = [1.0, -2.0, 0.5, 3.0, 0.0, -1.5];
        let b: [f64; 6] = std::array::from_fn(|i| (0..6).map(|k| m[i][k] * x_true[k]).sum());
        let x = solve6(m, b).unwrap();
        for k in 0..6 {
            assert!((x[k] - x_true[k]).abs() < 1e-12);
        }
    }

    #[test]
    fn z_up_maps_urdf_axes_onto_the_world() {
        let r = z_up_to_y_up();
        assert!((r * DVec3::Z - DVec3::Y).length() < 1e-15, "URDF up is world up");
        assert!((r * DVec3::X - DVec3::X).length() < 1e-15);
        assert!((r * DVec3::Y - DVec3::NEG_Z).length() < 1e-15);
    }
}
