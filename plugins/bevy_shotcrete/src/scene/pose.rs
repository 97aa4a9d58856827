//! Poses: `translation` in metres; `rotation_deg` = (x, y, z) angles in degrees, composed as Bevy's
//! `Quat::from_euler(EulerRot::XYZ, x, y, z)` (rotate about X, then about the new Y, then the new Z): a ground
//! plane facing up is `rotation_deg: (-90, 0, 0)`, a tunnel along +Z with its crown at θ = 90° is
//! `(90, 0, 0)`. Or `look_at`, which turns the local -Z axis toward a point (with +Y up, or +Z up when
//! looking straight up or down) and overrides `rotation_deg`.

use bevy::math::{DQuat, DVec3, EulerRot, Vec3};
use bevy::transform::components::Transform;
use serde::{Deserialize, Serialize};

/// A placement in the world.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Pose {
    pub translation: (f64, f64, f64),
    pub rotation_deg: (f64, f64, f64),
    pub look_at: Option<(f64, f64, f64)>,
}

impl Pose {
    pub fn rotation(&self) -> DQuat {
        if let Some(target) = self.look_at {
            let dir = (DVec3::from(target) - DVec3::from(self.translation)).normalize();
            let up = if dir.cross(DVec3::Y).length_squared() < 1e-12 { DVec3::Z } else { DVec3::Y };
            // Local -Z toward dir, local +Y as close to `up` as possible.
            let back = -dir;
            let right = up.cross(back).normalize();
            let true_up = back.cross(right);
            return DQuat::from_mat3(&bevy::math::DMat3::from_cols(right, true_up, back));
        }
        let (x, y, z) = self.rotation_deg;
        DQuat::from_euler(EulerRot::XYZ, x.to_radians(), y.to_radians(), z.to_radians())
    }

    pub fn transform(&self) -> Transform {
        let (x, y, z) = self.translation;
        Transform {
            translation: Vec3::new(x as f32, y as f32, z as f32),
            rotation: self.rotation().as_quat(),
            scale: Vec3::ONE,
        }
    }
}
