//! Helpers shared by the integration tests: headless apps with `MinimalPlugins`.

#![allow(dead_code)]

use bevy::prelude::*;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::Scene;

/// A headless app with the simulation in manual drive, gravity `g` and the given settings.
pub fn app(settings: SimulationSettings, g: bevy::math::DVec3) -> App {
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin, ShotcretePlugins))
        .insert_resource(SimulationDrive::Manual)
        .insert_resource(settings)
        .insert_resource(Gravity(g));
    app.finish();
    app.cleanup();
    app
}

/// Spawns a root entity with its global transform already set.
pub fn spawn_at(app: &mut App, transform: Transform, bundle: impl Bundle) -> Entity {
    app.world_mut().spawn((bundle, transform, GlobalTransform::from(transform))).id()
}

/// A catch-plane rectangle of `size_m` at `transform`, cells `cell_m` wide (everything that lands stays).
pub fn catch_plane(app: &mut App, transform: Transform, size_m: (f64, f64), cell_m: f64) -> Entity {
    spawn_at(
        app,
        transform,
        SpraySurface {
            shape: SurfaceShape::Rectangle { size_m },
            material: MaterialPreset::CatchPlane.material(),
            cell_size_m: cell_m,
        },
    )
}

/// A material whose rebound probability follows `curve`, with the given restitution.
pub fn material(curve: Vec<(f64, f64)>, normal: f64, tangential: f64) -> SurfaceMaterial {
    SurfaceMaterial {
        density_kg_m3: 2300.0,
        rebound: Rebound::Curve(ReboundCurve(curve)),
        restitution: Restitution { normal, tangential },
        cohesion: None,
        cushion: None,
        orientation: None,
    }
}

/// A pencil-thin nozzle: every particle leaves the tip exactly along the axis at `speed`.
pub fn pencil(speed: f64, rate_per_s: f64) -> Nozzle {
    Nozzle {
        aperture_diameter_m: 0.0,
        spread_deg: 0.0,
        speed_m_s: SpeedRange { min: speed, max: speed },
        rate_per_s,
        flow: Flow::MassPerSecond { kg_per_s: rate_per_s * 1e-4 },
        ..Default::default()
    }
}

/// Loads a bundled scene.
pub fn scene(name: &str) -> Scene {
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join("scenes").join(name);
    Scene::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// The scene with its rate scaled down and duration shortened, for quick tests.
pub fn quick(mut scene: Scene, duration_s: f64, rate_scale: f64) -> Scene {
    scene.simulation.duration_s = duration_s;
    for n in &mut scene.nozzles {
        n.nozzle.rate_per_s *= rate_scale;
    }
    scene
}

/// A headless app that has simulated the whole scene.
pub fn simulated(scene: &Scene) -> App {
    let mut app = bevy_shotcrete::scene::headless_app(scene);
    bevy_shotcrete::steps(app.world_mut(), scene.simulation.step_count());
    app
}

/// Every heightfield's thickness and hit counts, bit for bit, by surface name.
pub fn heightfield_bits(world: &mut World) -> Vec<(String, Vec<u64>, Vec<u32>)> {
    let mut q = world.query::<(&Name, &Heightfield)>();
    let mut fields: Vec<_> = q
        .iter(world)
        .map(|(n, hf)| (n.to_string(), hf.thickness.iter().map(|t| t.to_bits()).collect(), hf.hits.clone()))
        .collect();
    fields.sort();
    fields
}
