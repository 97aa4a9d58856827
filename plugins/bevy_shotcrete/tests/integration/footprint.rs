//! The spray's footprint: the flux profile of a Gaussian cone on a plane, and the nozzle's own velocity
//! carried by its particles.

use crate::common::*;
use bevy::math::DVec3;
use bevy::prelude::*;
use bevy_shotcrete::prelude::*;

/// A catch plane of 2 m x 2 m at z = 0 facing +z, cells `cell_m`, and a nozzle 1 m in front of it
/// spraying toward -z, with a scripted motion or the velocity a robot's drive would give it; returns the
/// app after `steps` steps and the plane's entity.
fn spray_on_plane(
    nozzle: Nozzle,
    moved: Option<(NozzleMotion, NozzleVelocity)>,
    g: DVec3,
    cell_m: f64,
    n: u64,
) -> (App, Entity) {
    let settings = SimulationSettings { dt_s: 0.001, seed: 7, ..Default::default() };
    let mut app = app(settings, g);
    let plane = catch_plane(&mut app, Transform::IDENTITY, (2.0, 2.0), cell_m);
    let tip = Transform::from_xyz(0.0, 0.0, 1.0).looking_to(Vec3::NEG_Z, Vec3::Y);
    let e = spawn_at(&mut app, tip, nozzle);
    if let Some(moved) = moved {
        app.world_mut().entity_mut(e).insert(moved);
    }
    bevy_shotcrete::steps(app.world_mut(), n);
    (app, plane)
}

/// The heightfield's cells as (x, y) of their centres in the plane's frame (centred on the plane) and the
/// volume in each.
fn cells(app: &App, plane: Entity) -> Vec<(f64, f64, f64)> {
    let hf = app.world().get::<Heightfield>(plane).unwrap();
    let area = hf.cell_area();
    (0..hf.nu * hf.nv)
        .map(|c| {
            let (i, j) = (c % hf.nu, c / hf.nu);
            ((i as f64 + 0.5) * hf.du - 1.0, (j as f64 + 0.5) * hf.dv - 1.0, hf.thickness[c] * area)
        })
        .collect()
}

#[test]
fn a_gaussian_cone_lays_a_rayleigh_profile_on_a_plane() {
    // No gravity and no aperture: a particle at angle θ off the axis lands at r = d tan θ, and θ is a
    // 2D normal deflection of σ = 4° truncated at the cone's 10° half-angle. The share of the mass
    // within r is (1 - exp(-θ_r^2 / 2σ^2)) / (1 - exp(-θ_max^2 / 2σ^2)), θ_r = atan(r / d).
    let nozzle = Nozzle {
        aperture_diameter_m: 0.0,
        spread_deg: 20.0,
        cone: ConeDistribution::Gaussian { sigma_deg: 4.0 },
        speed_profile: SpeedProfile::EdgeFalloff { edge_fraction: 0.65 },
        rate_per_s: 100_000.0,
        ..Default::default()
    };
    let (app, plane) = spray_on_plane(nozzle, None, DVec3::ZERO, 0.005, 400);
    let cells = cells(&app, plane);
    let total: f64 = cells.iter().map(|c| c.2).sum();
    let (sigma, max) = (4f64.to_radians(), 10f64.to_radians());
    let rayleigh = |theta: f64| 1.0 - (-theta * theta / (2.0 * sigma * sigma)).exp();
    for r in [0.02, 0.04, 0.07, 0.10, 0.14] {
        let inside: f64 = cells.iter().filter(|c| (c.0 * c.0 + c.1 * c.1).sqrt() <= r).map(|c| c.2).sum();
        let expected = rayleigh((r / 1.0f64).atan()) / rayleigh(max);
        // 40 000 particles: the binomial sigma is under 0.0025. The cells (5 mm, bilinear) blur the edge
        // of the disc by up to a cell: the share changes by at most a cell's width times the profile's
        // slope there, d(share)/dr = (r / σ_r^2) exp(-r^2 / 2σ_r^2) / (share within the cone), σ_r = d tan σ.
        let share = inside / total;
        let sigma_r = sigma.tan();
        let slope = r / (sigma_r * sigma_r) * (-(r * r) / (2.0 * sigma_r * sigma_r)).exp() / rayleigh(max);
        assert!((share - expected).abs() < 0.01 + 0.005 * slope, "within {r} m: {share:.4}, expected {expected:.4}");
    }
    // Densest on the axis: the flux falls with the radius.
    let density = |r0: f64, r1: f64| {
        let m: f64 = cells.iter().filter(|c| (r0..r1).contains(&(c.0 * c.0 + c.1 * c.1).sqrt())).map(|c| c.2).sum();
        m / (std::f64::consts::PI * (r1 * r1 - r0 * r0))
    };
    assert!(density(0.0, 0.03) > density(0.05, 0.08) && density(0.05, 0.08) > density(0.10, 0.14));
}

#[test]
fn the_speed_falls_toward_the_edge_of_the_cone_as_measured() {
    // The bundled scenes' nozzle: 27-36 m/s on the axis (shotcrete.org: 27-36 m/s in the centre of the
    // stream), 0.65 of it at the cone's edge (about 20 m/s at the edges).
    let nozzle = Nozzle {
        spread_deg: 12.0,
        cone: ConeDistribution::Gaussian { sigma_deg: 3.0 },
        speed_m_s: SpeedRange { min: 27.0, max: 36.0 },
        speed_profile: SpeedProfile::EdgeFalloff { edge_fraction: 0.65 },
        ..Default::default()
    };
    let sampler = bevy_shotcrete::stages::emit::EmissionSampler::new(&nozzle);
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(9);
    let half = 6f64.to_radians();
    // Mean speed in bins of θ / θ_edge against 31.5 m/s (1 - 0.35 x^2) at each particle's own x.
    let bins = 6;
    let mut sum = vec![(0.0, 0.0, 0usize); bins];
    for _ in 0..200_000 {
        let (_, v, _) = sampler.particle(DVec3::ZERO, bevy::math::DQuat::IDENTITY, &mut rng);
        let x = ((-v.z / v.length()).acos() / half).min(1.0);
        let b = ((x * bins as f64) as usize).min(bins - 1);
        sum[b].0 += v.length();
        sum[b].1 += 31.5 * (1.0 - 0.35 * x * x);
        sum[b].2 += 1;
    }
    for (b, &(measured, expected, n)) in sum.iter().enumerate() {
        assert!(n > 100, "bin {b} holds {n}");
        // The axis speed is uniform over 9 m/s (sigma 2.6 m/s): 5 sigma of the mean of n.
        let tolerance = 5.0 * 2.6 / (n as f64).sqrt();
        let (m, e) = (measured / n as f64, expected / n as f64);
        assert!((m - e).abs() < tolerance, "bin {b}: {m:.3} m/s against {e:.3}");
    }
    let centre = sum[0].0 / sum[0].2 as f64;
    let edge = sum[bins - 1].0 / sum[bins - 1].2 as f64;
    assert!((27.0..=36.0).contains(&centre), "centre {centre}");
    assert!((19.0..=22.5).contains(&edge), "edge {edge}");
}

/// The centroid (x) of the deposit of a pencil nozzle at 30 m/s moving along +x at 1 m/s, 1 m from the
/// plane, with gravity along -y: moved by its scripted motion, or standing still with the velocity a robot
/// carrying it would set (`carried`).
fn centroid_of_a_moving_nozzle(inherit_velocity: bool, carried: bool) -> f64 {
    let nozzle = Nozzle { inherit_velocity, ..pencil(30.0, 20_000.0) };
    // A scripted motion at 1 m/s, or none with the velocity the drive of a robot carrying it would set.
    let moved = if carried {
        (NozzleMotion::Fixed, NozzleVelocity(DVec3::X))
    } else {
        (NozzleMotion::Linear { velocity_m_s: (1.0, 0.0, 0.0) }, NozzleVelocity(DVec3::ZERO))
    };
    let (mut app, plane) = spray_on_plane(nozzle, Some(moved), DVec3::new(0.0, -9.81, 0.0), 0.01, 300);
    // Stop spraying and let the last particles land.
    let world = app.world_mut();
    let mut q = world.query::<&mut Nozzle>();
    q.single_mut(world).unwrap().enabled = false;
    bevy_shotcrete::steps(app.world_mut(), 100);
    let cells = cells(&app, plane);
    let total: f64 = cells.iter().map(|c| c.2).sum();
    cells.iter().map(|c| c.0 * c.2).sum::<f64>() / total
}

#[test]
fn a_moving_nozzle_shifts_its_deposit_by_its_speed_times_the_flight_time() {
    // Along the spray axis nothing accelerates, so each particle flies 1 m in 1/30 s and the nozzle's
    // 1 m/s carries it 1/30 m further along x; the bilinear splat keeps the centroid exactly.
    let shift = centroid_of_a_moving_nozzle(true, false) - centroid_of_a_moving_nozzle(false, false);
    assert!((shift - 1.0 / 30.0).abs() < 1e-6, "shift {shift} m, expected {}", 1.0 / 30.0);
    // The same for a nozzle that something else moves and says so (a robot's drive sets its
    // `NozzleVelocity`): here it stands still, so its deposit lies 1/30 m along x from the tip.
    let carried = centroid_of_a_moving_nozzle(true, true);
    let still = centroid_of_a_moving_nozzle(false, true);
    assert!(still.abs() < 1e-9 && (carried - 1.0 / 30.0).abs() < 1e-6, "{still} m still, {carried} m carried");
}
