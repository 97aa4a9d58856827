//! The `run` and `bench` commands.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bevy_shotcrete::export::{ExportError, RunReport, prepare_output_dir, write_results};
use bevy_shotcrete::scene::{FieldError, Scene, SceneError};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::Overrides;

/// Set by Ctrl-C (SIGINT) or SIGTERM: the run stops after the step under way and writes what it has.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Exit status of a run stopped by a signal, after its partial results were written.
pub const EXIT_INTERRUPTED: u8 = 130;

fn install_interrupt_handler() {
    // A second handler cannot be installed in one process; the first one is all a run needs.
    let _ = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst));
}

/// What can go wrong in a command.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{0}")]
    Scene(#[from] SceneError),
    #[error("{0}")]
    Export(#[from] ExportError),
    #[error("{scene}: {source}")]
    Robot { scene: PathBuf, source: bevy_shotcrete_robot::RobotError },
    /// Other bad input (a folder without a report, say), the message naming what and where.
    #[error("{0}")]
    Input(String),
    /// `--require-reach` and a robot path with targets out of reach.
    #[error("{0}")]
    Unreachable(String),
    /// The editor's window failed (no display, no graphics adapter, a screenshot not taken).
    #[error("{0}")]
    #[cfg_attr(not(feature = "editor"), allow(dead_code))]
    Editor(String),
}

impl RunError {
    pub fn exit_code(&self) -> u8 {
        match self {
            RunError::Scene(_) | RunError::Robot { .. } | RunError::Input(_) => 2,
            RunError::Export(_) | RunError::Editor(_) => 1,
            RunError::Unreachable(_) => EXIT_UNREACHABLE,
        }
    }
}

/// Finds the scene file: as given, or for the bundled default, beside this crate's sources too.
pub(crate) fn resolve(path: &Path) -> PathBuf {
    if !path.exists() && path == Path::new(crate::DEFAULT_SCENE) {
        let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
        if bundled.exists() {
            return bundled;
        }
    }
    path.to_owned()
}

/// Loads a scene and applies command-line overrides, validating the result.
pub fn load(path: &Path, overrides: &Overrides) -> Result<Scene, SceneError> {
    let path = resolve(path);
    let mut scene = Scene::parse_unvalidated(&Scene::read(&path)?, &path)?;
    if !overrides.set.is_empty() {
        scene = bevy_shotcrete::scene::apply_overrides(&scene, &overrides.set).map_err(|message| {
            SceneError::Invalid { path: path.clone(), errors: vec![FieldError { field: "--set".into(), message }] }
        })?;
    }
    let sim = &mut scene.simulation;
    if let Some(seed) = overrides.seed {
        sim.seed = seed;
    }
    if let Some(d) = overrides.duration {
        sim.duration_s = d;
    }
    if let Some(dt) = overrides.dt {
        sim.dt_s = dt;
    }
    scene.validate().map_err(|errors| SceneError::Invalid {
        path: path.clone(),
        errors: errors
            .into_iter()
            .map(|e| match e.field.as_str() {
                "simulation.seed" | "simulation.duration_s" | "simulation.dt_s" => {
                    let flag = e.field.trim_start_matches("simulation.").trim_end_matches("_s");
                    FieldError { field: format!("{} (or --{flag})", e.field), message: e.message }
                }
                _ => e,
            })
            .collect(),
    })?;
    Ok(scene)
}

/// The scene to simulate: with `--threads 1`, no work handed to other threads (the flight plan's helper
/// included), so that a run keeps to one core, as a batch's rows do; the results are the same bits. The
/// report's scene hash is of the scene as loaded, so it does not depend on the thread count.
fn one_core_if_asked(scene: &Scene, overrides: &Overrides) -> Scene {
    let mut scene = scene.clone();
    if overrides.threads == Some(1) {
        scene.simulation.parallel = false;
    }
    scene
}

/// Exit status of a run refused by `--require-reach` because a robot's path leaves targets out of reach.
pub const EXIT_UNREACHABLE: u8 = 4;

/// Builds the scene's app: robots and obstacles loaded (their files relative to the scene's folder) and
/// their paths planned. Joints started at a limit and unreachable path targets are reported on stderr
/// (and in report.json), unless `warn` is false (a repeat of a benchmark); with `require_reach`,
/// unreachable targets are an error.
pub fn build_app(
    scene: &Scene,
    scene_path: &Path,
    require_reach: bool,
    warn: bool,
) -> Result<bevy::app::App, RunError> {
    let path = resolve(scene_path);
    let dir = path.parent().map(Path::to_owned).unwrap_or_default();
    let app = bevy_shotcrete_robot::headless_app(scene, &dir)
        .map_err(|source| RunError::Robot { scene: path.clone(), source })?;
    let mut out_of_reach = Vec::new();
    if let Some(reports) = app.world().get_resource::<bevy_shotcrete::export::RobotReports>() {
        for r in &reports.0 {
            for c in r.clamped_initial_joints.iter().filter(|_| warn) {
                eprintln!(
                    "note: robot \"{}\": joint \"{}\" is not in initial_joints and 0 is outside its limits: it starts at {}",
                    r.name, c.joint, c.position
                );
            }
            if let Some(worst) = r.unreachable.iter().max_by(|a, b| a.position_error_m.total_cmp(&b.position_error_m)) {
                let line = format!(
                    "robot \"{}\": {} of {} path targets are out of reach (worst: waypoint {} at t = {:.2} s, {:.3} m and {:.1} deg off; first at t = {:.2} s)",
                    r.name,
                    r.unreachable.len(),
                    r.waypoints,
                    worst.waypoint,
                    worst.time_s,
                    worst.position_error_m,
                    worst.angle_error_deg,
                    r.unreachable[0].time_s,
                );
                if !require_reach && warn {
                    eprintln!("warning: {line}; see report.json (--require-reach makes this an error)");
                }
                out_of_reach.push(line);
            }
        }
    }
    if require_reach && !out_of_reach.is_empty() {
        return Err(RunError::Unreachable(format!("{}: {}", path.display(), out_of_reach.join("; "))));
    }
    Ok(app)
}

/// Simulates the scene to its duration; returns the app and the wall time of the steps.
fn simulate(mut app: bevy::app::App, scene: &Scene, progress: Option<&ProgressBar>) -> (bevy::app::App, f64) {
    let total = scene.simulation.step_count();
    let chunk = 50;
    let start = Instant::now();
    let mut done = 0;
    while done < total && !INTERRUPTED.load(Ordering::SeqCst) {
        let n = chunk.min(total - done);
        bevy_shotcrete::steps(app.world_mut(), n);
        done += n;
        if let Some(bar) = progress {
            if bar.is_hidden() && start.elapsed() > Duration::from_secs(1) {
                bar.set_draw_target(ProgressDrawTarget::stderr());
            }
            bar.set_position(done);
        }
    }
    (app, start.elapsed().as_secs_f64())
}

/// Runs a scene and writes its results. Returns whether the run was interrupted (its report is then
/// marked partial).
pub fn run(scene_path: &Path, out: Option<PathBuf>, overrides: &Overrides, quiet: bool) -> Result<bool, RunError> {
    let started = Instant::now();
    let scene = load(scene_path, overrides)?;
    let stem = scene_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(stem));
    // Fail on an unwritable folder now, not after the simulation.
    prepare_output_dir(&out)?;
    install_interrupt_handler();
    let bar = (!quiet).then(|| {
        let bar = ProgressBar::with_draw_target(Some(scene.simulation.step_count()), ProgressDrawTarget::hidden());
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {elapsed_precise} elapsed, {eta} left")
                .expect("valid template"),
        );
        bar
    });
    let app = build_app(&one_core_if_asked(&scene, overrides), scene_path, overrides.require_reach, true)?;
    let (mut app, wall) = simulate(app, &scene, bar.as_ref());
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut report = RunReport::from_world(app.world_mut(), &scene_path.display().to_string(), wall);
    report.set_provenance(&scene, &overrides.set, env!("CARGO_PKG_VERSION"));
    let interrupted = report.steps < scene.simulation.step_count();
    report.partial = interrupted;
    write_results(app.world_mut(), &mut report, &out, Some(started))?;
    if interrupted {
        eprintln!(
            "interrupted after {:.3} of {:.3} s simulated: partial results written to {}",
            report.sim_time_s,
            scene.simulation.duration_s,
            out.display()
        );
        return Ok(true);
    }
    if !quiet {
        let deposited: f64 = report.surfaces.iter().map(|s| s.deposited_mass_kg).sum();
        eprintln!(
            "simulated {:.3} s in {:.3} s ({:.1}x real time): {} particles, {:.2} kg emitted, {:.2} kg deposited, {} rebounds; results in {}",
            report.sim_time_s,
            report.wall_time_s,
            report.realtime_factor,
            report.emitted.particles,
            report.emitted.mass_kg,
            deposited,
            report.rebound_events,
            out.display()
        );
        for t in &report.targets {
            eprintln!(
                "target {}: coverage {:.1} % ({:.1} % thin, {:.1} % thick), mean {:.2} mm (p5 {:.2}, p95 {:.2}), top-up {:.4} m3",
                t.name,
                100.0 * t.coverage,
                100.0 * t.under_share,
                100.0 * t.over_share,
                1000.0 * t.mean_thickness_m,
                1000.0 * t.p5_thickness_m,
                1000.0 * t.p95_thickness_m,
                t.top_up_volume_m3
            );
        }
        let w = &report.waste;
        eprintln!(
            "waste {:.1} % of emitted: rebound {:.2} kg, overspray {:.2} kg, fall-out {:.2} kg, on machine {:.2} kg",
            100.0 * w.share_of_emitted,
            w.rebound_kg,
            w.overspray_kg,
            w.fallout_kg,
            w.on_machine_kg
        );
    }
    Ok(false)
}

/// A line on standard output, which may have been closed (`shotcrete bench | head -1`): the figures are
/// for a reader, and a reader gone away is no reason to stop (or to panic, as `println!` does).
fn say(line: std::fmt::Arguments) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stdout().lock(), "{line}");
}

/// Times `repeat` runs of a scene: prints each run's real-time factor, then the median. With `twin`, each
/// run is followed by one of the scene's twin without its robots (their nozzles following the same paths,
/// `bevy_shotcrete_robot::spawn::twin_without_robots`), and the ratio of the two factors is printed: what
/// the robots cost. The machine's own speed drifts: to compare two builds or two settings, alternate them
/// in one session and compare the ratio (`docs/performance.md`).
pub fn bench(scene_path: &Path, repeat: u32, overrides: &Overrides, twin: bool) -> Result<(), RunError> {
    let scene = load(scene_path, overrides)?;
    let scene = one_core_if_asked(&scene, overrides);
    let path = resolve(scene_path);
    let dir = path.parent().map(Path::to_owned).unwrap_or_default();
    if twin && scene.robots.is_empty() {
        return Err(RunError::Input(format!(
            "{}: --twin compares a scene with its robots removed: it has none",
            path.display()
        )));
    }
    let mut factors = Vec::new();
    let mut ratios = Vec::new();
    for k in 0..repeat.max(1) {
        let app = build_app(&scene, scene_path, overrides.require_reach, k == 0)?;
        let (mut app, wall) = simulate(app, &scene, None);
        let report = RunReport::from_world(app.world_mut(), &scene_path.display().to_string(), wall);
        drop(app);
        say(format_args!(
            "run {}: {:.3} s simulated in {:.3} s: {:.1}x real time, {} particles ({:.0} particles/s of wall time)",
            k + 1,
            report.sim_time_s,
            wall,
            report.realtime_factor,
            report.emitted.particles,
            report.emitted.particles as f64 / wall,
        ));
        factors.push(report.realtime_factor);
        if twin {
            let app = bevy_shotcrete_robot::spawn::twin_without_robots(&scene, &dir)
                .map_err(|source| RunError::Robot { scene: path.clone(), source })?;
            let (mut app, twin_wall) = simulate(app, &scene, None);
            let twin_report = RunReport::from_world(app.world_mut(), &scene_path.display().to_string(), twin_wall);
            drop(app);
            let ratio = report.realtime_factor / twin_report.realtime_factor;
            say(format_args!(
                "twin {}: without robots {:.3} s in {:.3} s: {:.1}x real time, {} particles; with robots {:.2} of that",
                k + 1,
                twin_report.sim_time_s,
                twin_wall,
                twin_report.realtime_factor,
                twin_report.emitted.particles,
                ratio
            ));
            ratios.push(ratio);
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
    };
    say(format_args!("median real-time factor: {:.1}x ({})", median(factors), scene_path.display()));
    if twin {
        say(format_args!("median ratio to the twin without robots: {:.2}", median(ratios)));
    }
    Ok(())
}
