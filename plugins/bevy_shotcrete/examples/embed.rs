//! Another Bevy app adding the shotcrete simulation: its own entity carries a `Nozzle`, a wall and a
//! ground plane carry `SpraySurface`s, and the simulation follows the app's time.
//!
//! Run with `cargo run -p bevy_shotcrete --example embed`: it sprays for two simulated seconds (as fast as
//! the app updates) and prints what landed where.

use std::time::Duration;

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_shotcrete::prelude::*;

/// The app's own marker for its tool.
#[derive(Component)]
struct SprayTool;

fn setup(mut commands: Commands) {
    commands.spawn((
        Name::new("wall"),
        SpraySurface {
            shape: SurfaceShape::Rectangle { size_m: (3.0, 2.5) },
            material: MaterialPreset::WetMix.material(),
            cell_size_m: 0.02,
        },
        Transform::from_xyz(0.0, 1.25, 0.0),
    ));
    commands.spawn((
        Name::new("ground"),
        SpraySurface {
            shape: SurfaceShape::Rectangle { size_m: (6.0, 4.0) },
            material: MaterialPreset::CatchPlane.material(),
            cell_size_m: 0.05,
        },
        Transform::from_xyz(0.0, 0.0, 2.0).with_rotation(Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2)),
    ));
    // The app's tool entity gets a nozzle: its local -Z is the spray axis.
    commands.spawn((
        SprayTool,
        Nozzle { rate_per_s: 20_000.0, ..Default::default() },
        Transform::from_xyz(0.0, 1.25, 1.5).looking_at(Vec3::new(0.0, 1.25, 0.0), Vec3::Y),
    ));
}

fn report(
    clock: Res<SimulationClock>,
    ledger: Res<MassLedger>,
    surfaces: Query<(&Name, &SurfaceTally, &Heightfield)>,
    mut exit: MessageWriter<AppExit>,
) {
    if clock.time_s < 2.0 {
        return;
    }
    println!(
        "{:.3} s simulated, {:.3} kg emitted, {} rebounds",
        clock.time_s, ledger.emitted_mass_kg, ledger.rebound_events
    );
    for (name, tally, hf) in &surfaces {
        println!("  {name}: {:.3} kg, max {:.2} mm", tally.deposited_mass_kg, hf.max_thickness() * 1e3);
    }
    exit.write(AppExit::Success);
}

fn main() {
    App::new()
        .add_plugins((MinimalPlugins, TransformPlugin, ShotcretePlugins))
        // Each update advances virtual time by 20 ms: 20 simulation steps of 1 ms.
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_millis(20)))
        .add_systems(Startup, setup)
        .add_systems(Update, report)
        .run();
}
