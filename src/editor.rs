//! `shotcrete edit [SCENE]`: the interactive editor.
//!
//! A window with the scene in 3D (surfaces carry their live heat maps, robots and obstacles are drawn from
//! their collision geometry, airborne particles as markers), an orbit camera (right mouse button: orbit,
//! middle button or Shift + right: pan, wheel: zoom), and egui panels: playback and statistics, the scene
//! outline, an inspector for the selected item, the simulation settings and the heat-map legend. Edits go
//! through [`EditorState`]: an invalid value is refused with its reason and the world keeps running the
//! last accepted scene; an accepted edit restarts the simulation of the edited scene.
//!
//! Manual spraying: select a nozzle without a scripted motion and tick "aim with the mouse": the left
//! button aims it at the surface point under the cursor, W/A/S/D and R/F move it, Space switches the spray
//! on and off.
//!
//! `--screenshot FILE --after S` sprays S seconds of simulated time, waits for the renderer's pipelines
//! (software renderers compile them over a few hundred frames), saves the window to FILE and exits 0.

use std::path::{Path, PathBuf};

use bevy::app::AppExit;
use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll};
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, save_to_disk};
use bevy::window::{PrimaryWindow, WindowResolution};
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use bevy_shotcrete::physics::geometry::SurfaceShape;
use bevy_shotcrete::physics::material::Rebound;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::render::{HeatMapScale, RenderSettings, ShotcreteRenderPlugin};
use bevy_shotcrete::scene::robots::ObstacleShape;
use bevy_shotcrete::scene::{MaterialSpec, Pose, Scene};
use bevy_shotcrete::stages::emit::{ConeDistribution, Flow};
use shotcrete::editor_state::{EditorState, Selection};

use crate::runner::RunError;

/// The editor as a resource, and the generation the world was last built from.
#[derive(Resource)]
struct Editor {
    state: EditorState,
    built: Option<u64>,
    /// The scene file's folder (robot URDFs and meshes resolve against it).
    dir: PathBuf,
    save_as: String,
    /// Manual aiming of the selected nozzle.
    aim: bool,
    paused: bool,
    speed: f32,
    /// For the real-time factor: (real time, simulated time) a second ago.
    rate_mark: (f64, f64),
    realtime_factor: f64,
}

/// The orbit camera.
#[derive(Resource, Clone, Copy, Debug)]
struct Orbit {
    target: Vec3,
    yaw: f32,
    pitch: f32,
    distance: f32,
}

/// Whether egui has the pointer (then the 3D view ignores the mouse).
#[derive(Resource, Default)]
struct UiHasPointer(bool);

/// The screenshot run: when to capture, and what happened.
#[derive(Resource)]
struct ScreenshotRun {
    path: PathBuf,
    after_s: f64,
    min_frames: u32,
    sprayed_at_frame: Option<u32>,
    requested_at_frame: Option<u32>,
    frame: u32,
}

pub fn edit(scene_path: &Path, screenshot: Option<PathBuf>, after_s: f64) -> Result<(), RunError> {
    let path = crate::runner::resolve(scene_path);
    let state = EditorState::load(&path)?;
    let dir = path.parent().map(Path::to_owned).unwrap_or_default();
    // Robots and meshes must load before a window opens.
    let _ = bevy_shotcrete_robot::headless_app(&state.scene, &dir)
        .map_err(|source| RunError::Robot { scene: path.clone(), source })?;
    if !(after_s.is_finite() && after_s >= 0.0 && after_s <= 1e5) {
        return Err(RunError::Editor(format!("--after {after_s} is outside [0, 100000] s")));
    }
    let orbit = initial_orbit(&state.scene);
    let mut app = App::new();
    app.add_plugins(DefaultPlugins.set(WindowPlugin {
        primary_window: Some(Window {
            title: format!("shotcrete edit: {}", path.display()),
            resolution: WindowResolution::new(1280, 800),
            ..Default::default()
        }),
        ..Default::default()
    }))
    .add_plugins(EguiPlugin::default())
    .add_plugins((
        bevy_shotcrete::ShotcretePlugins,
        bevy_shotcrete_robot::RobotPlugins::default(),
        ShotcreteRenderPlugin,
        bevy_shotcrete_robot::render::RigRenderPlugin,
    ))
    .insert_resource(ClearColor(Color::srgb(0.08, 0.09, 0.11)))
    .insert_resource(orbit)
    .init_resource::<UiHasPointer>()
    .insert_resource(Editor {
        state,
        built: None,
        dir,
        save_as: path.display().to_string(),
        aim: false,
        paused: false,
        speed: 1.0,
        rate_mark: (0.0, 0.0),
        realtime_factor: 0.0,
    })
    .add_systems(Startup, setup_view)
    .add_systems(PreUpdate, rebuild_world)
    .add_systems(Update, (orbit_camera, manual_spray, playback))
    .add_systems(EguiPrimaryContextPass, panels);
    if let Some(path) = screenshot {
        let min_frames =
            std::env::var("SHOTCRETE_SCREENSHOT_MIN_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(400);
        app.insert_resource(SimulationDrive::Manual)
            .insert_resource(ScreenshotRun {
                path,
                after_s,
                min_frames,
                sprayed_at_frame: None,
                requested_at_frame: None,
                frame: 0,
            })
            .add_systems(Update, screenshot_run);
    } else {
        app.insert_resource(SimulationDrive::FollowTime { max_steps_per_update: 100 });
    }
    match app.run() {
        AppExit::Success => Ok(()),
        AppExit::Error(code) => Err(RunError::Editor(format!("the editor stopped with status {code}"))),
    }
}

/// A camera looking at the middle of the scene's surfaces from the front and above.
fn initial_orbit(scene: &Scene) -> Orbit {
    let surfaces = scene.all_surfaces();
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    for s in &surfaces {
        let c = Vec3::new(s.pose.translation.0 as f32, s.pose.translation.1 as f32, s.pose.translation.2 as f32);
        let half = 0.5 * s.shape.extent().as_vec2().max_element();
        lo = lo.min(c - Vec3::splat(half));
        hi = hi.max(c + Vec3::splat(half));
    }
    let (target, extent) =
        if surfaces.is_empty() { (Vec3::ZERO, 5.0) } else { ((lo + hi) / 2.0, (hi - lo).max_element().max(2.0)) };
    Orbit { target, yaw: 0.5, pitch: 0.35, distance: 1.3 * extent }
}

fn orbit_transform(o: &Orbit) -> Transform {
    let dir = Vec3::new(o.yaw.sin() * o.pitch.cos(), o.pitch.sin(), o.yaw.cos() * o.pitch.cos());
    Transform::from_translation(o.target + dir * o.distance).looking_at(o.target, Vec3::Y)
}

fn setup_view(mut commands: Commands, orbit: Res<Orbit>) {
    // No multisampling: software renderers (CI's) draw several times faster without it.
    commands.spawn((Camera3d::default(), Msaa::Off, orbit_transform(&orbit)));
    commands.spawn((
        DirectionalLight { illuminance: 9000.0, ..Default::default() },
        Transform::from_xyz(3.0, 8.0, 6.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight { illuminance: 3000.0, ..Default::default() },
        Transform::from_xyz(-4.0, 3.0, -5.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
}

/// Builds the world from the accepted scene whenever it changed (or a reset was asked for).
fn rebuild_world(world: &mut World) {
    let (generation, built) = {
        let e = world.resource::<Editor>();
        (e.state.generation, e.built)
    };
    if built == Some(generation) {
        return;
    }
    let (scene, dir) = {
        let e = world.resource::<Editor>();
        (e.state.scene.clone(), e.dir.clone())
    };
    bevy_shotcrete_robot::spawn::clear_rigs(world);
    bevy_shotcrete::scene::clear_scene(world);
    let spawned = bevy_shotcrete::scene::spawn_scene(world, &scene);
    let result = bevy_shotcrete_robot::spawn_rigs(world, &scene, &dir, &spawned);
    let mut e = world.resource_mut::<Editor>();
    e.built = Some(generation);
    e.rate_mark = (0.0, 0.0);
    if let Err(err) = result {
        e.state.status = format!("robots not loaded: {err}");
    }
}

fn orbit_camera(
    buttons: Res<ButtonInput<MouseButton>>,
    keys: Res<ButtonInput<KeyCode>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    ui: Res<UiHasPointer>,
    mut orbit: ResMut<Orbit>,
    mut camera: Query<&mut Transform, With<Camera3d>>,
) {
    if !ui.0 {
        let d = motion.delta;
        let shift = keys.pressed(KeyCode::ShiftLeft) || keys.pressed(KeyCode::ShiftRight);
        if buttons.pressed(MouseButton::Middle) || (shift && buttons.pressed(MouseButton::Right)) {
            let t = orbit_transform(&orbit);
            let scale = orbit.distance * 0.0015;
            orbit.target += (-t.right() * d.x + t.up() * d.y) * scale;
        } else if buttons.pressed(MouseButton::Right) {
            orbit.yaw -= d.x * 0.005;
            orbit.pitch = (orbit.pitch + d.y * 0.005).clamp(-1.5, 1.5);
        }
        if scroll.delta.y != 0.0 {
            orbit.distance = (orbit.distance * (1.0 - 0.1 * scroll.delta.y.clamp(-3.0, 3.0))).clamp(0.2, 500.0);
        }
    }
    if let Ok(mut t) = camera.single_mut() {
        *t = orbit_transform(&orbit);
    }
}

/// Pause, speed and the real-time factor.
fn playback(
    mut editor: ResMut<Editor>,
    mut time: ResMut<Time<Virtual>>,
    real: Res<Time<Real>>,
    clock: Res<SimulationClock>,
) {
    if editor.paused != time.is_paused() {
        if editor.paused { time.pause() } else { time.unpause() }
    }
    if (time.relative_speed() - editor.speed).abs() > 1e-6 {
        time.set_relative_speed(editor.speed);
    }
    let now = real.elapsed_secs_f64();
    let (t0, s0) = editor.rate_mark;
    if now - t0 >= 1.0 {
        if t0 > 0.0 {
            editor.realtime_factor = (clock.time_s - s0) / (now - t0);
        }
        editor.rate_mark = (now, clock.time_s);
    }
}

/// Aims and moves the selected nozzle by hand.
#[allow(clippy::too_many_arguments)]
fn manual_spray(
    mut editor: ResMut<Editor>,
    buttons: Res<ButtonInput<MouseButton>>,
    keys: Res<ButtonInput<KeyCode>>,
    real: Res<Time<Real>>,
    ui: Res<UiHasPointer>,
    window: Query<&Window, With<PrimaryWindow>>,
    camera: Query<(&Camera, &GlobalTransform), With<Camera3d>>,
    index: Res<bevy_shotcrete::SurfaceIndex>,
    mut nozzles: Query<(&Name, &mut Nozzle, &mut Transform, &mut GlobalTransform), Without<Camera3d>>,
) {
    let Selection::Nozzle(k) = editor.state.selected else { return };
    if !editor.aim {
        return;
    }
    let Some(spec) = editor.state.scene.nozzles.get(k).cloned() else { return };
    if spec.motion != NozzleMotion::Fixed
        || spec.toolpath.is_some()
        || editor.state.scene.robots.iter().any(|r| r.tool.as_ref().is_some_and(|t| t.nozzle == spec.name))
    {
        return;
    }
    let Some((_, mut nozzle, mut transform, mut global)) = nozzles.iter_mut().find(|(n, ..)| n.as_str() == spec.name)
    else {
        return;
    };
    let mut changed = false;
    if keys.just_pressed(KeyCode::Space) {
        nozzle.enabled = !nozzle.enabled;
    }
    let step = 1.0 * real.delta_secs();
    let (fwd, right) = {
        let f = transform.forward().as_vec3();
        let f = Vec3::new(f.x, 0.0, f.z).normalize_or(Vec3::NEG_Z);
        (f, f.cross(Vec3::Y))
    };
    for (key, d) in [
        (KeyCode::KeyW, fwd),
        (KeyCode::KeyS, -fwd),
        (KeyCode::KeyD, right),
        (KeyCode::KeyA, -right),
        (KeyCode::KeyR, Vec3::Y),
        (KeyCode::KeyF, Vec3::NEG_Y),
    ] {
        if keys.pressed(key) {
            transform.translation += d * step;
            changed = true;
        }
    }
    if !ui.0 && buttons.pressed(MouseButton::Left) {
        let cursor = window.single().ok().and_then(|w| w.cursor_position());
        if let (Some(cursor), Ok((cam, cam_t))) = (cursor, camera.single())
            && let Ok(ray) = cam.viewport_to_world(cam_t, cursor)
        {
            let p0 = ray.origin.as_dvec3();
            let p1 = p0 + ray.direction.as_vec3().as_dvec3() * 200.0;
            if let Some((_, hit)) = bevy_shotcrete::surfaces::contact::earliest_hit(&index, p0, p1) {
                let target = hit.point.as_vec3();
                if target.distance(transform.translation) > 1e-3 {
                    transform.look_at(target, Vec3::Y);
                    changed = true;
                }
            }
        }
    }
    if changed {
        *global = GlobalTransform::from(*transform);
        // Keep the scene in step without restarting: saving writes the pose sprayed from.
        let t = transform.translation;
        let (x, y, z) = transform.rotation.to_euler(EulerRot::XYZ);
        let pose = Pose {
            translation: (t.x as f64, t.y as f64, t.z as f64),
            rotation_deg: ((x as f64).to_degrees(), (y as f64).to_degrees(), (z as f64).to_degrees()),
            look_at: None,
        };
        editor.state.scene.nozzles[k].pose = pose.clone();
        editor.state.draft.nozzles[k].pose = pose;
    }
}

/// Runs the screenshot mode: spray, wait for the pipelines, capture, exit.
fn screenshot_run(world: &mut World) {
    let (after_s, min_frames, frame, sprayed, requested, path) = {
        let mut r = world.resource_mut::<ScreenshotRun>();
        r.frame += 1;
        (r.after_s, r.min_frames, r.frame, r.sprayed_at_frame, r.requested_at_frame, r.path.clone())
    };
    if world.resource::<Editor>().built.is_none() {
        return;
    }
    let t = world.resource::<SimulationClock>().time_s;
    let dt = world.resource::<SimulationSettings>().dt_s;
    if sprayed.is_none() {
        let remaining = ((after_s - t) / dt).round().max(0.0) as u64;
        if remaining > 0 {
            bevy_shotcrete::steps(world, remaining.min(20));
            return;
        }
        world.resource_mut::<ScreenshotRun>().sprayed_at_frame = Some(frame);
        return;
    }
    match requested {
        None if frame >= min_frames.max(sprayed.unwrap_or(0) + 20) => {
            world.spawn(Screenshot::primary_window()).observe(save_to_disk(path));
            world.resource_mut::<ScreenshotRun>().requested_at_frame = Some(frame);
        }
        Some(at) => {
            let written = std::fs::metadata(&path).map(|m| m.len() > 0).unwrap_or(false);
            if written && frame > at + 3 {
                world.write_message(AppExit::Success);
            } else if frame > at + 600 {
                eprintln!("error: the screenshot was not written to {}", path.display());
                world.write_message(AppExit::from_code(1));
            }
        }
        None => {}
    }
}

fn drag(ui: &mut egui::Ui, label: &str, value: &mut f64, speed: f64, unit: &str) {
    ui.horizontal(|ui| {
        ui.label(label);
        ui.add(egui::DragValue::new(value).speed(speed).suffix(unit));
    });
}

fn drag3(ui: &mut egui::Ui, label: &str, v: &mut (f64, f64, f64), speed: f64) {
    ui.horizontal(|ui| {
        ui.label(label);
        ui.add(egui::DragValue::new(&mut v.0).speed(speed).prefix("x "));
        ui.add(egui::DragValue::new(&mut v.1).speed(speed).prefix("y "));
        ui.add(egui::DragValue::new(&mut v.2).speed(speed).prefix("z "));
    });
}

fn pose_ui(ui: &mut egui::Ui, pose: &mut Pose) {
    drag3(ui, "position m", &mut pose.translation, 0.01);
    if let Some(target) = &mut pose.look_at {
        drag3(ui, "look at m", target, 0.01);
        if ui.button("use rotation instead").clicked() {
            pose.look_at = None;
        }
    } else {
        drag3(ui, "rotation deg", &mut pose.rotation_deg, 0.5);
    }
}

fn material_ui(ui: &mut egui::Ui, key: &str, spec: &mut MaterialSpec) {
    ui.label(egui::RichText::new(format!("material \"{key}\"")).strong());
    let current = match spec {
        MaterialSpec::Preset(p) => format!("{p:?}"),
        MaterialSpec::Custom { .. } => "custom".to_owned(),
    };
    egui::ComboBox::from_id_salt(format!("preset-{key}")).selected_text(current).show_ui(ui, |ui| {
        for p in bevy_shotcrete::physics::material::MaterialPreset::ALL {
            if ui.selectable_label(matches!(spec, MaterialSpec::Preset(q) if *q == p), format!("{p:?}")).clicked() {
                *spec = MaterialSpec::Preset(p);
            }
        }
    });
    if let MaterialSpec::Preset(p) = spec {
        if ui.button("customise").clicked() {
            let m = p.material();
            *spec = MaterialSpec::Custom {
                density_kg_m3: m.density_kg_m3,
                rebound: m.rebound,
                restitution: m.restitution,
                cohesion: m.cohesion,
                cushion: m.cushion,
                orientation: m.orientation,
            };
        }
        return;
    }
    let MaterialSpec::Custom { density_kg_m3, rebound, restitution, cohesion, orientation, .. } = spec else { return };
    drag(ui, "density", density_kg_m3, 10.0, " kg/m³");
    drag(ui, "restitution normal", &mut restitution.normal, 0.01, "");
    drag(ui, "restitution tangential", &mut restitution.tangential, 0.01, "");
    if let Some(c) = cohesion {
        drag(ui, "h_max wall", &mut c.h_max_wall_m, 0.001, " m");
        drag(ui, "h_max overhead", &mut c.h_max_overhead_m, 0.001, " m");
    }
    if let Some(o) = orientation {
        drag(ui, "rebound factor floor", &mut o.floor_factor, 0.01, "");
        drag(ui, "rebound factor overhead", &mut o.overhead_factor, 0.01, "");
    }
    match rebound {
        Rebound::AlwaysAdhere => {
            ui.label("rebound: always adheres");
        }
        Rebound::Curve(curve) => {
            ui.label("rebound probability by impact angle");
            let mut remove = None;
            egui::Grid::new(format!("curve-{key}")).show(ui, |ui| {
                for (k, (angle, p)) in curve.0.iter_mut().enumerate() {
                    ui.add(egui::DragValue::new(angle).speed(0.5).suffix("°"));
                    ui.add(egui::DragValue::new(p).speed(0.005));
                    if ui.small_button("x").clicked() {
                        remove = Some(k);
                    }
                    ui.end_row();
                }
            });
            if let Some(k) = remove {
                curve.0.remove(k);
            }
            if ui.small_button("add row").clicked() {
                let last = curve.0.last().copied().unwrap_or((0.0, 0.1));
                curve.0.push(((last.0 + 10.0).min(90.0), last.1));
            }
        }
    }
}

fn inspector(ui: &mut egui::Ui, state: &mut EditorState, aim: &mut bool) {
    let material_keys: Vec<String> = state.draft.materials.keys().cloned().collect();
    let d = &mut state.draft;
    match state.selected {
        Selection::None => {
            ui.label("Select an item in the outline.");
        }
        Selection::Simulation => {
            let s = &mut d.simulation;
            drag(ui, "dt", &mut s.dt_s, 0.0001, " s");
            drag(ui, "duration (run)", &mut s.duration_s, 0.1, " s");
            ui.horizontal(|ui| {
                ui.label("integrator");
                egui::ComboBox::from_id_salt("integrator").selected_text(format!("{:?}", s.integrator)).show_ui(
                    ui,
                    |ui| {
                        for i in [Integrator::Analytic, Integrator::SemiImplicitEuler, Integrator::ExplicitEuler] {
                            ui.selectable_value(&mut s.integrator, i, format!("{i:?}"));
                        }
                    },
                );
            });
            ui.horizontal(|ui| {
                ui.label("collision test");
                egui::ComboBox::from_id_salt("collision_test")
                    .selected_text(format!("{:?}", s.collision_test))
                    .show_ui(ui, |ui| {
                        for t in [CollisionTest::Segment, CollisionTest::EndPoint] {
                            ui.selectable_value(&mut s.collision_test, t, format!("{t:?}"));
                        }
                    });
            });
            ui.horizontal(|ui| {
                ui.label("seed");
                ui.add(egui::DragValue::new(&mut s.seed));
            });
            ui.horizontal(|ui| {
                ui.label("pool capacity");
                ui.add(egui::DragValue::new(&mut s.pool_capacity).speed(1000));
            });
            drag(ui, "max lifetime", &mut s.max_lifetime_s, 0.1, " s");
        }
        Selection::Surface(k) => {
            let Some(s) = d.surfaces.get_mut(k) else { return };
            ui.horizontal(|ui| {
                ui.label("name");
                ui.text_edit_singleline(&mut s.name);
            });
            match &mut s.shape {
                SurfaceShape::Rectangle { size_m } => {
                    drag(ui, "width", &mut size_m.0, 0.01, " m");
                    drag(ui, "height", &mut size_m.1, 0.01, " m");
                }
                SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => {
                    drag(ui, "radius", radius_m, 0.01, " m");
                    drag(ui, "length", length_m, 0.01, " m");
                    drag(ui, "arc from", &mut arc_deg.0, 0.5, "°");
                    drag(ui, "arc to", &mut arc_deg.1, 0.5, "°");
                }
            }
            pose_ui(ui, &mut s.pose);
            drag(ui, "cell size", &mut s.cell_size_m, 0.001, " m");
            ui.horizontal(|ui| {
                ui.label("material");
                egui::ComboBox::from_id_salt("surface-material").selected_text(&s.material).show_ui(ui, |ui| {
                    for m in &material_keys {
                        ui.selectable_value(&mut s.material, m.clone(), m);
                    }
                });
            });
            let key = s.material.clone();
            if let Some(spec) = d.materials.get_mut(&key) {
                ui.separator();
                material_ui(ui, &key, spec);
            }
        }
        Selection::RebarGrid(k) => {
            let Some(g) = d.rebar_grids.get_mut(k) else { return };
            drag(ui, "width", &mut g.size_m.0, 0.01, " m");
            drag(ui, "height", &mut g.size_m.1, 0.01, " m");
            drag(ui, "spacing x", &mut g.spacing_m.0, 0.005, " m");
            drag(ui, "spacing y", &mut g.spacing_m.1, 0.005, " m");
            drag(ui, "bar diameter", &mut g.bar_diameter_m, 0.001, " m");
            pose_ui(ui, &mut g.pose);
        }
        Selection::Obstacle(k) => {
            let Some(o) = d.obstacles.get_mut(k) else { return };
            match &mut o.shape {
                ObstacleShape::Box { size_m } => drag3(ui, "size m", size_m, 0.01),
                ObstacleShape::Cylinder { radius_m, length_m } => {
                    drag(ui, "radius", radius_m, 0.01, " m");
                    drag(ui, "length", length_m, 0.01, " m");
                }
                ObstacleShape::Sphere { radius_m } => drag(ui, "radius", radius_m, 0.01, " m"),
                ObstacleShape::Mesh { file, .. } => {
                    ui.label(format!("mesh {file}"));
                }
            }
            pose_ui(ui, &mut o.pose);
        }
        Selection::Nozzle(k) => {
            let Some(n) = d.nozzles.get_mut(k) else { return };
            let z = &mut n.nozzle;
            drag(ui, "aperture", &mut z.aperture_diameter_m, 0.001, " m");
            drag(ui, "spread", &mut z.spread_deg, 0.5, "°");
            if let ConeDistribution::Gaussian { sigma_deg } = &mut z.cone {
                drag(ui, "sigma", sigma_deg, 0.1, "°");
            }
            drag(ui, "speed min", &mut z.speed_m_s.min, 0.5, " m/s");
            drag(ui, "speed max", &mut z.speed_m_s.max, 0.5, " m/s");
            drag(ui, "rate", &mut z.rate_per_s, 1000.0, " /s");
            match &mut z.flow {
                Flow::MassPerSecond { kg_per_s } => drag(ui, "flow", kg_per_s, 0.01, " kg/s"),
                Flow::VolumePerHour { m3_per_h, density_kg_m3 } => {
                    drag(ui, "flow", m3_per_h, 0.1, " m³/h");
                    drag(ui, "at density", density_kg_m3, 10.0, " kg/m³");
                }
            }
            ui.checkbox(&mut z.enabled, "spraying");
            pose_ui(ui, &mut n.pose);
            if let Some(t) = &n.toolpath {
                ui.label(format!("follows the toolpath {}", t.file));
            } else if n.motion == NozzleMotion::Fixed {
                ui.checkbox(aim, "aim with the mouse (left button), W/A/S/D R/F move, Space sprays");
            } else {
                ui.label(format!("motion: {:?}", n.motion));
            }
        }
        Selection::Robot(k) => {
            let Some(r) = d.robots.get_mut(k) else { return };
            ui.label(format!("URDF {}", r.urdf));
            if let Some(t) = &r.tool {
                ui.label(format!("carries \"{}\" on {}", t.nozzle, t.link));
            }
            ui.label(match &r.path {
                bevy_shotcrete::scene::robots::RobotPath::Hold => "path: hold".to_owned(),
                bevy_shotcrete::scene::robots::RobotPath::Joints { waypoints } => {
                    format!("path: {} joint waypoints", waypoints.len())
                }
                bevy_shotcrete::scene::robots::RobotPath::Raster(p) => format!("path: raster over \"{}\"", p.surface),
                bevy_shotcrete::scene::robots::RobotPath::Toolpath(t) => format!("path: toolpath {}", t.file),
                bevy_shotcrete::scene::robots::RobotPath::Trajectory { file } => format!("path: trajectory {file}"),
            });
            ui.label("base");
            pose_ui(ui, &mut r.base);
        }
    }
}

/// One collapsible list of the outline: a row per name, selecting `make(k)` when clicked.
fn section<'a>(
    ui: &mut egui::Ui,
    title: &str,
    names: impl Iterator<Item = &'a String>,
    selected: Selection,
    make: fn(usize) -> Selection,
    pick: &mut Option<Selection>,
) {
    ui.collapsing(title, |ui| {
        for (k, name) in names.enumerate() {
            if ui.selectable_label(selected == make(k), name).clicked() {
                *pick = Some(make(k));
            }
        }
    });
}

fn outline(ui: &mut egui::Ui, state: &mut EditorState) {
    let sel = state.selected;
    let mut pick = None;
    let d = &state.draft;
    section(ui, "Surfaces", d.surfaces.iter().map(|x| &x.name), sel, Selection::Surface, &mut pick);
    section(ui, "Rebar grids", d.rebar_grids.iter().map(|x| &x.name), sel, Selection::RebarGrid, &mut pick);
    section(ui, "Obstacles", d.obstacles.iter().map(|x| &x.name), sel, Selection::Obstacle, &mut pick);
    section(ui, "Nozzles", d.nozzles.iter().map(|x| &x.name), sel, Selection::Nozzle, &mut pick);
    if !d.robots.is_empty() {
        section(ui, "Robots", d.robots.iter().map(|x| &x.name), sel, Selection::Robot, &mut pick);
    }
    if ui.selectable_label(sel == Selection::Simulation, "Simulation settings").clicked() {
        pick = Some(Selection::Simulation);
    }
    if let Some(p) = pick {
        state.selected = p;
    }
    ui.horizontal_wrapped(|ui| {
        if ui.button("+ surface").clicked() {
            state.add_surface();
        }
        if ui.button("+ rebar grid").clicked() {
            state.add_rebar_grid();
        }
        if ui.button("+ obstacle").clicked() {
            state.add_obstacle();
        }
        if ui.button("+ nozzle").clicked() {
            state.add_nozzle();
        }
        if state.selected != Selection::None && state.selected != Selection::Simulation && ui.button("remove").clicked()
        {
            state.remove_selected();
        }
    });
}

fn legend(ui: &mut egui::Ui, scale: &HeatMapScale) {
    let (rect, _) = ui.allocate_exact_size(egui::vec2(ui.available_width().min(220.0), 14.0), egui::Sense::hover());
    let n = 48;
    for k in 0..n {
        let [r, g, b] = bevy_shotcrete::export::colour(k as f64 / (n - 1) as f64);
        let x0 = rect.left() + rect.width() * k as f32 / n as f32;
        let x1 = rect.left() + rect.width() * (k + 1) as f32 / n as f32;
        let cell = egui::Rect::from_min_max(egui::pos2(x0, rect.top()), egui::pos2(x1 + 0.5, rect.bottom()));
        ui.painter().rect_filled(cell, 0.0, egui::Color32::from_rgb(r, g, b));
    }
    ui.label("from 0 to each surface's thickest cell:");
    for (name, max) in &scale.surfaces {
        ui.label(format!("  {name}: {:.1} mm", max * 1000.0));
    }
}

/// The targets' coverage and the waste split, live (the outlines are drawn on the surfaces).
fn target_progress(
    ui: &mut egui::Ui,
    ledger: &MassLedger,
    pool: &ParticlePool,
    index: &bevy_shotcrete::SurfaceIndex,
    targets: &Query<(Entity, &bevy_shotcrete::targets::SprayTargets, &bevy_shotcrete::Heightfield, Option<&Name>)>,
) {
    use bevy_shotcrete::targets::{WasteReport, metrics::coverage, timeline::declared_targets};
    ui.label(egui::RichText::new("Targets").strong());
    let declared = declared_targets(targets.iter(), index);
    if declared.is_empty() {
        ui.label("none declared: every shotcrete surface counts as target for the waste");
    }
    egui::Grid::new("targets").show(ui, |ui| {
        for (t, rect, hf, surface) in &declared {
            let c = coverage(hf, rect, t);
            ui.label(format!("{} ({surface})", t.name));
            ui.label(format!(
                "{:.1} % covered, {:.1} % thin, mean {:.1} of {:.1} mm",
                100.0 * c.coverage,
                100.0 * c.under_share,
                1000.0 * c.mean_thickness_m,
                1000.0 * t.design_thickness_m
            ));
            ui.end_row();
        }
        let w = WasteReport::measure(ledger, pool);
        ui.label("waste");
        ui.label(format!(
            "{:.1} %: rebound {:.2}, overspray {:.2}, fall-out {:.2}, on machine {:.2} kg",
            100.0 * w.share_of_emitted,
            w.rebound_kg,
            w.overspray_kg,
            w.fallout_kg,
            w.on_machine_kg
        ));
        ui.end_row();
    });
}

#[allow(clippy::too_many_arguments)]
fn panels(
    mut contexts: EguiContexts,
    mut editor: ResMut<Editor>,
    mut ui_pointer: ResMut<UiHasPointer>,
    ledger: Res<MassLedger>,
    pool: Res<ParticlePool>,
    clock: Res<SimulationClock>,
    scale: Res<HeatMapScale>,
    mut render: ResMut<RenderSettings>,
    real: Res<Time<Real>>,
    index: Res<bevy_shotcrete::SurfaceIndex>,
    targets: Query<(Entity, &bevy_shotcrete::targets::SprayTargets, &bevy_shotcrete::Heightfield, Option<&Name>)>,
    mut commands: Commands,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let editor = &mut *editor;
    let mut step_once = false;
    let mut export = false;
    // Panels are laid out in a background Ui spanning the window.
    let mut viewport = egui::Ui::new(
        ctx.clone(),
        "viewport".into(),
        egui::UiBuilder::new().layer_id(egui::LayerId::background()).max_rect(ctx.viewport_rect()),
    );
    egui::Panel::left("scene").default_size(300.0).show(&mut viewport, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| {
            ui.heading("shotcrete");
            ui.label(editor.state.path.display().to_string());
            ui.horizontal(|ui| {
                if ui.button(if editor.paused { "▶ run" } else { "⏸ pause" }).clicked() {
                    editor.paused = !editor.paused;
                }
                if ui.button("step").clicked() {
                    editor.paused = true;
                    step_once = true;
                }
                if ui.button("reset").clicked() {
                    editor.state.reset();
                }
            });
            ui.add(egui::Slider::new(&mut editor.speed, 0.05..=4.0).text("speed").logarithmic(true));
            ui.separator();
            ui.label(egui::RichText::new("Statistics").strong());
            let impacts = ledger.rebound_events
                + ledger.emitted_particles.saturating_sub(pool.airborne_len() as u64 + ledger.escaped_particles);
            let rebound = if impacts > 0 { 100.0 * ledger.rebound_events as f64 / impacts as f64 } else { 0.0 };
            egui::Grid::new("stats").show(ui, |ui| {
                let mut row = |k: &str, v: String| {
                    ui.label(k);
                    ui.label(v);
                    ui.end_row();
                };
                row("simulated", format!("{:.2} s", clock.time_s));
                row("live particles", format!("{}", pool.airborne_len()));
                row("emitted", format!("{} ({:.2} kg)", ledger.emitted_particles, ledger.emitted_mass_kg));
                row("deposited", format!("{:.2} kg", ledger.deposited_mass_kg));
                row("on obstacles", format!("{:.3} kg", ledger.obstacle_mass_kg));
                row("rebounds", format!("{} ({rebound:.1} % of impacts)", ledger.rebound_events));
                row("fall-out", format!("{:.3} kg", ledger.fallout_mass_kg));
                row("escaped", format!("{:.2} kg", ledger.escaped_mass_kg));
                row("real-time factor", format!("{:.2}x", editor.realtime_factor));
                row("frame", format!("{:.1} ms", real.delta_secs_f64() * 1000.0));
            });
            ui.checkbox(&mut render.show_particles, "show particles");
            ui.separator();
            target_progress(ui, &ledger, &pool, &index, &targets);
            ui.separator();
            ui.label(egui::RichText::new("Heat map").strong());
            legend(ui, &scale);
            ui.separator();
            ui.label(egui::RichText::new("Scene").strong());
            outline(ui, &mut editor.state);
            ui.separator();
            ui.horizontal(|ui| {
                if ui.button("save").clicked() {
                    let path = editor.state.path.clone();
                    if let Err(e) = editor.state.save(&path) {
                        editor.state.status = format!("not saved: {e}");
                    }
                }
                if ui.button("save as").clicked() {
                    let path = PathBuf::from(editor.save_as.trim());
                    if let Err(e) = editor.state.save(&path) {
                        editor.state.status = format!("not saved: {e}");
                    }
                }
                ui.text_edit_singleline(&mut editor.save_as);
            });
            if ui.button("export heightfields and report").clicked() {
                export = true;
            }
            if !editor.state.status.is_empty() {
                ui.label(&editor.state.status);
            }
        });
    });
    egui::Panel::right("inspector").default_size(320.0).show(&mut viewport, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| {
            ui.heading("Inspector");
            inspector(ui, &mut editor.state, &mut editor.aim);
            if !editor.state.refused.is_empty() {
                ui.separator();
                ui.colored_label(
                    egui::Color32::from_rgb(255, 110, 90),
                    "Refused (the simulation keeps the last valid scene):",
                );
                for e in &editor.state.refused {
                    ui.colored_label(egui::Color32::from_rgb(255, 160, 140), e.to_string());
                }
                if ui.button("revert").clicked() {
                    editor.state.revert();
                }
            }
        });
    });
    ui_pointer.0 = ctx.is_pointer_over_egui() || ctx.egui_wants_pointer_input();
    if editor.state.settle() {
        editor.state.status = "edit applied: simulation restarted".into();
    }
    if step_once {
        commands.queue(|world: &mut World| bevy_shotcrete::step(world));
    }
    if export {
        let dir = editor.state.export_dir();
        let name = editor.state.path.display().to_string();
        commands.queue(move |world: &mut World| {
            let mut report = bevy_shotcrete::export::RunReport::from_world(world, &name, 0.0);
            let status = bevy_shotcrete::export::prepare_output_dir(&dir)
                .and_then(|()| bevy_shotcrete::export::write_results(world, &mut report, &dir, None))
                .map_or_else(|e| format!("not exported: {e}"), |()| format!("exported to {}", dir.display()));
            world.resource_mut::<Editor>().state.status = status;
        });
    }
    Ok(())
}
