//! Flight between impacts: gravity, optional air drag, and the integrators that advance a particle.
//!
//! A particle's acceleration is `g + a_drag(v)` with
//! - [`Drag::None`]: no drag (the paper's default);
//! - [`Drag::Linear`]: `a_drag = -k v`, `k` in 1/s;
//! - [`Drag::Quadratic`]: `a_drag = -c |v| v`, `c` in 1/m. For a sphere of diameter `d` and density `ρ_p` in
//!   air of density `ρ_a` with drag coefficient `C_d`, `c = 3 ρ_a C_d / (4 ρ_p d)`: an 8 mm aggregate grain
//!   (2300 kg/m^3, `C_d` 0.47, air 1.2 kg/m^3) has `c` ≈ 0.023 1/m.
//!
//! The [`Integrator`]s:
//! - [`Integrator::ExplicitEuler`] (the paper's): `x += v dt; v += a(v) dt`. First order; with strong drag it
//!   diverges once `k dt > 2`.
//! - [`Integrator::SemiImplicitEuler`]: `v += a(v) dt; x += v dt`. First order, same stability limit.
//! - [`Integrator::Analytic`]: the closed-form solution. Exact for gravity alone and for gravity with
//!   linear drag; for quadratic drag the drag rate `c |v|` is frozen at its value at the start of the step
//!   and the linear-drag solution applied, which is first order but never overshoots (unconditionally
//!   stable). The default.

use bevy::ecs::resource::Resource;
use bevy::math::DVec3;
use serde::{Deserialize, Serialize};

/// The acceleration of gravity in m/s^2, world frame (Y up).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gravity(pub DVec3);

impl Default for Gravity {
    fn default() -> Self {
        Gravity(DVec3::new(0.0, -9.81, 0.0))
    }
}

/// Air drag on a particle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Drag {
    #[default]
    None,
    /// `a = -rate_per_s * v`.
    Linear { rate_per_s: f64 },
    /// `a = -coefficient_per_m * |v| * v`.
    Quadratic { coefficient_per_m: f64 },
}

/// How a particle's state is advanced over one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Integrator {
    ExplicitEuler,
    SemiImplicitEuler,
    #[default]
    Analytic,
}

/// The constant part of a flight: integrator, gravity and drag.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Flight {
    pub integrator: Integrator,
    pub gravity: DVec3,
    pub drag: Drag,
}

impl Flight {
    /// The acceleration at velocity `v`.
    #[inline]
    pub fn acceleration(&self, v: DVec3) -> DVec3 {
        match self.drag {
            Drag::None => self.gravity,
            Drag::Linear { rate_per_s } => self.gravity - v * rate_per_s,
            Drag::Quadratic { coefficient_per_m } => self.gravity - v * (coefficient_per_m * v.length()),
        }
    }

    /// Position and velocity after `tau` seconds from (`p`, `v`).
    #[inline]
    pub fn advance(&self, p: DVec3, v: DVec3, tau: f64) -> (DVec3, DVec3) {
        // The parabola, where most flights are worked out, without a call (the other flights' code kept
        // out of line made the whole too large for the compiler to inline into the segment tests).
        if let (Integrator::Analytic, Drag::None) = (self.integrator, self.drag) {
            return ballistic(self.gravity, p, v, tau);
        }
        self.advance_otherwise(p, v, tau)
    }

    #[inline(never)]
    fn advance_otherwise(&self, p: DVec3, v: DVec3, tau: f64) -> (DVec3, DVec3) {
        match self.integrator {
            Integrator::ExplicitEuler => {
                let a = self.acceleration(v);
                (p + v * tau, v + a * tau)
            }
            Integrator::SemiImplicitEuler => {
                let v1 = v + self.acceleration(v) * tau;
                (p + v1 * tau, v1)
            }
            Integrator::Analytic => match self.drag {
                Drag::None => ballistic(self.gravity, p, v, tau),
                Drag::Linear { rate_per_s } => linear_drag_exact(self.gravity, rate_per_s, p, v, tau),
                Drag::Quadratic { coefficient_per_m } => {
                    linear_drag_exact(self.gravity, coefficient_per_m * v.length(), p, v, tau)
                }
            },
        }
    }
}

/// Exact motion under gravity `g` alone for `tau` seconds: the parabola. Every place that flies a particle
/// ballistically (the analytic integrator, anchored flight, [`crate::particles::ParticlePool::position_at`])
/// uses this one expression, so they agree to the bit.
#[inline]
pub fn ballistic(g: DVec3, p: DVec3, v: DVec3, tau: f64) -> (DVec3, DVec3) {
    (p + v * tau + g * (0.5 * tau * tau), v + g * tau)
}

/// Exact motion under gravity `g` and linear drag `k` (1/s) for `tau` seconds.
#[inline]
pub fn linear_drag_exact(g: DVec3, k: f64, p: DVec3, v: DVec3, tau: f64) -> (DVec3, DVec3) {
    let kt = k * tau;
    if kt < 1e-8 {
        // Series to second order: indistinguishable from the exact value at this size, and free of 0/0.
        let v1 = v + (g - v * k) * tau;
        let p1 = p + v * tau + (g - v * k) * (0.5 * tau * tau);
        return (p1, v1);
    }
    // v(t) = v_inf + (v0 - v_inf) e^{-kt},  x(t) = x0 + v_inf t + (v0 - v_inf)(1 - e^{-kt}) / k
    let decay = (-kt).exp();
    let one_minus = -(-kt).exp_m1(); // 1 - e^{-kt} without cancellation
    let v_inf = g / k;
    let dv = v - v_inf;
    (p + v_inf * tau + dv * (one_minus / k), v_inf + dv * decay)
}

impl Flight {
    /// Whether the velocity provably changes by at most `|g| t` over a flight of `t` (true of the exact
    /// flight with any drag, and of explicit Euler without drag): what skipping collision tests relies on.
    pub fn velocity_change_is_bounded_by_gravity(&self) -> bool {
        matches!((self.integrator, self.drag), (Integrator::Analytic, _) | (Integrator::ExplicitEuler, Drag::None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight(integrator: Integrator, drag: Drag) -> Flight {
        Flight { integrator, gravity: DVec3::new(0.0, -9.81, 0.0), drag }
    }

    #[test]
    fn analytic_matches_the_parabola_over_many_steps() {
        let f = flight(Integrator::Analytic, Drag::None);
        let (v0, g) = (DVec3::new(20.0, 10.0, -3.0), f.gravity);
        let (mut p, mut v) = (DVec3::new(1.0, 2.0, 3.0), v0);
        let dt = 0.001;
        for _ in 0..2000 {
            (p, v) = f.advance(p, v, dt);
        }
        let t = 2.0;
        let exact = DVec3::new(1.0, 2.0, 3.0) + v0 * t + g * (0.5 * t * t);
        assert!((p - exact).length() < 1e-9, "{p} vs {exact}");
        assert!((v - (v0 + g * t)).length() < 1e-9);
    }

    #[test]
    fn euler_error_is_first_order_in_dt() {
        // Explicit Euler's position error on a parabola is g t dt / 2 exactly.
        let f = flight(Integrator::ExplicitEuler, Drag::None);
        let (mut p, mut v) = (DVec3::ZERO, DVec3::new(10.0, 0.0, 0.0));
        let dt = 0.01;
        for _ in 0..100 {
            (p, v) = f.advance(p, v, dt);
        }
        let expected_error = 0.5 * 9.81 * 1.0 * dt;
        assert!(((p.y - (-0.5 * 9.81)) - expected_error).abs() < 1e-9, "{}", p.y);
    }

    #[test]
    fn linear_drag_analytic_matches_closed_form_and_terminal_velocity() {
        let k = 2.0;
        let f = flight(Integrator::Analytic, Drag::Linear { rate_per_s: k });
        let (mut p, mut v) = (DVec3::ZERO, DVec3::new(30.0, 0.0, 0.0));
        for _ in 0..1000 {
            (p, v) = f.advance(p, v, 0.005);
        }
        let t: f64 = 5.0;
        // x(t) = v0 (1 - e^{-kt}) / k
        assert!((p.x - 30.0 * (1.0 - (-k * t).exp()) / k).abs() < 1e-9);
        assert!((v.y - (-9.81 / k) * (1.0 - (-k * t).exp())).abs() < 1e-9);
    }

    #[test]
    fn tiny_drag_rate_takes_the_series_branch_without_loss() {
        let g = DVec3::new(0.0, -9.81, 0.0);
        let (p, v) = linear_drag_exact(g, 1e-12, DVec3::ZERO, DVec3::X, 0.001);
        assert!((p - (DVec3::X * 0.001 + g * 0.5e-6)).length() < 1e-12);
        assert!(v.is_finite());
    }

    #[test]
    fn strong_drag_euler_diverges_where_analytic_stays_bounded() {
        // k dt = 3 > 2: explicit Euler's velocity factor |1 - k dt| = 2 grows each step.
        let k = 300.0;
        let dt = 0.01;
        let e = flight(Integrator::ExplicitEuler, Drag::Linear { rate_per_s: k });
        let a = flight(Integrator::Analytic, Drag::Linear { rate_per_s: k });
        let (mut pe, mut ve) = (DVec3::ZERO, DVec3::new(30.0, 0.0, 0.0));
        let (mut pa, mut va) = (pe, ve);
        for _ in 0..50 {
            (pe, ve) = e.advance(pe, ve, dt);
            (pa, va) = a.advance(pa, va, dt);
        }
        assert!(ve.length() > 1e6, "Euler should blow up: {ve}");
        assert!(va.length() < 30.0 && (va.y + 9.81 / k).abs() < 1e-6, "analytic reaches terminal: {va}");
        assert!(pa.is_finite() && pe.is_finite());
    }

    #[test]
    fn quadratic_drag_slows_a_particle_monotonically() {
        let f = flight(Integrator::Analytic, Drag::Quadratic { coefficient_per_m: 0.023 });
        let mut v = DVec3::new(30.0, 0.0, 0.0);
        let mut p = DVec3::ZERO;
        let mut last = v.x;
        for _ in 0..100 {
            (p, v) = f.advance(p, v, 0.001);
            assert!(v.x < last && v.x > 0.0);
            last = v.x;
        }
        // Horizontal motion alone: v(t) = v0 / (1 + c v0 t); 0.1 s gives 30 / 1.069 = 28.06 m/s.
        assert!((v.x - 30.0 / (1.0 + 0.023 * 30.0 * 0.1)).abs() < 0.01, "{}", v.x);
        assert!(p.x > 0.0);
    }
}
