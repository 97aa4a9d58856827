//! The `sweep` command: speed against accuracy over the method choices.
//!
//! Each point runs `scenes/sweep.ron` (or a given scene) with one setting changed and records the wall
//! time per simulated second and the error of its wall heightfield against a converged reference: the L1
//! difference of the deposited volume, binned on a common 10 cm grid, divided by the emitted volume
//! (the fraction of the material that landed in the wrong place, or not at all). Method groups (integrator, drag, dt,
//! splat, cell size, collision skipping) are compared with a reference at the same emission
//! rate (Analytic, dt = 0.1 ms), so that both see the same particles and the difference is the method's;
//! the rate group is compared with a reference at 1 000 000 particles/s, so the difference is the
//! statistical noise. The collision-test group (segment against end point) runs the scene with a
//! reinforcement mesh in front of the wall, against a reference of its own. A pencil jet gives the
//! hit-point error against the analytic parabola.
//!
//! Writes `sweep.csv`, `sweep.svg` and `sweep.png` into the output folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use bevy::ecs::name::Name;
use bevy::transform::components::GlobalTransform;
use bevy_shotcrete::export::write_atomic;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::{Scene, headless_app};
use plotters::prelude::*;

use crate::runner::RunError;

/// One point of the sweep.
#[derive(Clone, Debug)]
pub struct Point {
    pub group: &'static str,
    pub label: String,
    /// The setting that varies within the group (a time step, a cell size, a rate), as the chart labels
    /// the point.
    pub setting: String,
    pub wall_s_per_sim_s: f64,
    pub l1_error: f64,
    pub hit_point_error_m: Option<f64>,
}

const BIN_M: f64 = 0.1;

/// What one run gives the sweep.
struct Run {
    /// The wall's deposited volume binned on `BIN_M` cells (row-major over the wall's extent).
    bins: Vec<f64>,
    /// The emitted volume at the wall material's density.
    emitted_m3: f64,
    wall_s_per_sim_s: f64,
    /// Height of the wall deposit's centroid in the world.
    centroid_y: Option<f64>,
}

fn run(scene: &Scene, wall: &str) -> Run {
    let mut app = headless_app(scene);
    let start = Instant::now();
    bevy_shotcrete::steps(app.world_mut(), scene.simulation.step_count());
    let per_s = start.elapsed().as_secs_f64() / scene.simulation.duration_s.max(1e-9);
    let world = app.world_mut();
    let mut q = world.query::<(&Name, &SpraySurface, &Heightfield, &GlobalTransform)>();
    let (_, surface, hf, global) = q.iter(world).find(|(n, ..)| n.as_str() == wall).expect("the scene has the wall");
    let extent = surface.shape.extent();
    let (bu, bv) = ((extent.x / BIN_M).round().max(1.0) as usize, (extent.y / BIN_M).round().max(1.0) as usize);
    let mut bins = vec![0.0; bu * bv];
    let (mut sum, mut moment) = (0.0, 0.0);
    for j in 0..hf.nv {
        for i in 0..hf.nu {
            let volume = hf.thickness[j * hf.nu + i] * hf.cell_area();
            let (u, v) = ((i as f64 + 0.5) * hf.du, (j as f64 + 0.5) * hf.dv);
            let (a, b) = (((u / BIN_M) as usize).min(bu - 1), ((v / BIN_M) as usize).min(bv - 1));
            bins[b * bu + a] += volume;
            sum += volume;
            moment += volume * v;
        }
    }
    // Centroid height in the world (the wall's v axis is world +Y in these scenes).
    let centroid_y = (sum > 0.0).then(|| global.translation().y as f64 - 0.5 * extent.y + moment / sum);
    let emitted_m3 = world.resource::<MassLedger>().emitted_mass_kg / surface.material.density_kg_m3;
    Run { bins, emitted_m3, wall_s_per_sim_s: per_s, centroid_y }
}

/// The misplaced volume, `Σ |V - V_ref|` over the bins, as a fraction of the emitted volume.
fn l1(run: &Run, reference: &Run) -> f64 {
    let misplaced: f64 = run.bins.iter().zip(&reference.bins).map(|(x, y)| (x - y).abs()).sum();
    misplaced / reference.emitted_m3.max(1e-30)
}

/// Runs the whole sweep.
pub fn sweep(scene_path: &Path, out: &Path, quick: bool) -> Result<Vec<Point>, RunError> {
    let base = crate::runner::load(scene_path, &crate::Overrides::default())?;
    let refuse = |field: &str, message: &str| {
        RunError::Scene(bevy_shotcrete::scene::SceneError::Invalid {
            path: scene_path.to_owned(),
            errors: vec![bevy_shotcrete::scene::FieldError { field: field.into(), message: message.into() }],
        })
    };
    if let Some(k) = base.nozzles.iter().position(|n| n.toolpath.is_some()) {
        return Err(refuse(
            &format!("nozzles[{k}].toolpath"),
            "the sweep runs the core alone, which does not follow toolpath files: give the nozzle a pose or a motion",
        ));
    }
    if !base.robots.is_empty() || !base.obstacles.is_empty() {
        return Err(refuse(
            "robots",
            "the sweep compares flight methods on surfaces alone: remove robots and obstacles",
        ));
    }
    let Some(first) = base.surfaces.first() else {
        return Err(refuse("surfaces", "the sweep measures the deposit on the first surface: the scene has none"));
    };
    bevy_shotcrete::export::prepare_output_dir(out)?;
    let wall = first.name.clone();
    let with = |f: &dyn Fn(&mut Scene)| {
        let mut s = base.clone();
        f(&mut s);
        s
    };
    let set_rate = |s: &mut Scene, r: f64| s.nozzles[0].nozzle.rate_per_s = r;
    let mut points = Vec::new();
    let mut point = |group: &'static str, label: String, setting: String, scene: Scene, reference: &Run| {
        let r = run(&scene, &wall);
        let e = l1(&r, reference);
        eprintln!("  {group:<11} {label:<38} {:>8.4} s/s  error {e:.5}", r.wall_s_per_sim_s);
        points.push(Point {
            group,
            label,
            setting,
            wall_s_per_sim_s: r.wall_s_per_sim_s,
            l1_error: e,
            hit_point_error_m: None,
        });
    };
    let ms = |dt: f64| format!("{} ms", dt * 1e3);
    eprintln!("references ...");
    let fine = |s: &mut Scene| s.simulation.dt_s = 1e-4;
    let reference = run(&with(&fine), &wall);
    let quadratic = Drag::Quadratic { coefficient_per_m: 0.023 };
    let reference_drag = run(
        &with(&|s| {
            fine(s);
            s.simulation.drag = quadratic;
        }),
        &wall,
    );
    // Strong drag: k dt = 2.5 at 10 ms, past explicit Euler's stability limit of 2.
    let strong = Drag::Linear { rate_per_s: 250.0 };
    let reference_strong = run(
        &with(&|s| {
            fine(s);
            s.simulation.drag = strong;
        }),
        &wall,
    );
    let reference_rate = run(
        &with(&|s| {
            fine(s);
            set_rate(s, if quick { 300_000.0 } else { 1_000_000.0 });
        }),
        &wall,
    );

    let dts: &[f64] = if quick { &[3e-4, 1e-3, 1e-2] } else { &[1e-4, 3e-4, 1e-3, 3e-3, 1e-2] };
    for &integrator in &[Integrator::ExplicitEuler, Integrator::SemiImplicitEuler, Integrator::Analytic] {
        for &dt in dts {
            let scene = with(&|s| {
                s.simulation.integrator = integrator;
                s.simulation.dt_s = dt;
            });
            let group = match integrator {
                Integrator::ExplicitEuler => "dt/Euler",
                Integrator::SemiImplicitEuler => "dt/semi-implicit",
                Integrator::Analytic => "dt/analytic",
            };
            point(group, format!("{integrator:?} dt {} ms", dt * 1e3), ms(dt), scene, &reference);
        }
        let scene = with(&|s| {
            s.simulation.integrator = integrator;
            s.simulation.drag = quadratic;
        });
        point("drag", format!("{integrator:?} quadratic drag 1 ms"), format!("{integrator:?}"), scene, &reference_drag);
    }
    for &integrator in &[Integrator::ExplicitEuler, Integrator::Analytic] {
        let scene = with(&|s| {
            s.simulation.integrator = integrator;
            s.simulation.drag = strong;
            s.simulation.dt_s = 0.01;
        });
        let setting = format!("{integrator:?}");
        point("stability", format!("{integrator:?} drag 250/s dt 10 ms"), setting, scene, &reference_strong);
    }
    let rates: &[f64] = if quick { &[1e4, 1e5] } else { &[1e4, 3e4, 1e5, 3e5, 1e6] };
    for &rate in rates {
        let setting = format!("{rate:.0e}/s");
        point("rate", format!("{} particles/s", rate), setting, with(&|s| set_rate(s, rate)), &reference_rate);
    }
    for &cell in &[0.01, 0.02, 0.05, 0.1] {
        point(
            "cell size",
            format!("cell {} cm", cell * 100.0),
            format!("{} cm", cell * 100.0),
            with(&|s| s.surfaces[0].cell_size_m = cell),
            &reference,
        );
    }
    for &splat in &[Splat::Nearest, Splat::Bilinear] {
        point("splat", format!("{splat:?}"), format!("{splat:?}"), with(&|s| s.simulation.splat = splat), &reference);
    }
    for &skip in &[false, true] {
        point(
            "skipping",
            format!("skip_free_flight {skip}"),
            if skip { "skip".into() } else { "no skip".into() },
            with(&|s| s.simulation.skip_free_flight = skip),
            &reference,
        );
    }
    // The collision test, on the scene with a reinforcement mesh 5 cm in front of its wall (12 mm bars
    // at 15 cm), against its own converged reference (segment test, 0.1 ms): the end-point test lets
    // particles through the bars at long steps, and the wall loses the mesh's shadow.
    let meshed = |s: &mut Scene| {
        let (x, y, z) = s.surfaces[0].pose.translation;
        s.rebar_grids.push(bevy_shotcrete::scene::RebarGridSpec {
            name: "mesh".into(),
            pose: bevy_shotcrete::scene::Pose { translation: (x, y, z + 0.05), ..Default::default() },
            size_m: (1.8, 1.8),
            spacing_m: (0.15, 0.15),
            bar_diameter_m: 0.012,
            material: s.surfaces[0].material.clone(),
            cell_size_m: 0.01,
            encasement: None,
        });
    };
    let reference_mesh = run(
        &with(&|s| {
            meshed(s);
            fine(s);
        }),
        &wall,
    );
    let collision_dts: &[f64] = if quick { &[1e-3, 1e-2] } else { &[1e-4, 1e-3, 3e-3, 1e-2] };
    for &test in &[CollisionTest::Segment, CollisionTest::EndPoint] {
        for &dt in collision_dts {
            let scene = with(&|s| {
                meshed(s);
                s.simulation.collision_test = test;
                s.simulation.dt_s = dt;
            });
            let group = match test {
                CollisionTest::Segment => "collision/segment",
                CollisionTest::EndPoint => "collision/end-point",
            };
            point(group, format!("{test:?} over rebar dt {} ms", dt * 1e3), ms(dt), scene, &reference_mesh);
        }
    }
    // A pencil jet: every particle leaves the tip along the axis at one speed, so the mean hit height has
    // an analytic answer, y0 - g t^2 / 2 with t = d / v (no drag).
    let pencil = |s: &mut Scene| {
        let n = &mut s.nozzles[0].nozzle;
        (n.spread_deg, n.aperture_diameter_m, n.speed_m_s.min, n.speed_m_s.max, n.rate_per_s) =
            (0.0, 0.0, 25.0, 25.0, 20_000.0);
        s.materials.insert("wet_mix".into(), bevy_shotcrete::scene::MaterialSpec::Preset(MaterialPreset::CatchPlane));
    };
    let (y0, d) =
        (base.nozzles[0].pose.translation.1, base.nozzles[0].pose.translation.2 - base.surfaces[0].pose.translation.2);
    let t = d / 25.0;
    let expected = y0 - 0.5 * 9.81 * t * t;
    for &integrator in &[Integrator::ExplicitEuler, Integrator::Analytic] {
        for &dt in dts {
            let scene = with(&|s| {
                pencil(s);
                s.simulation.integrator = integrator;
                s.simulation.dt_s = dt;
            });
            let r = run(&scene, &wall);
            let (per_s, err) = (r.wall_s_per_sim_s, r.centroid_y.map_or(f64::NAN, |y| (y - expected).abs()));
            eprintln!("  hit point   {integrator:?} dt {} ms: {err:.3e} m", dt * 1e3);
            points.push(Point {
                group: "hit point",
                label: format!("{integrator:?} dt {} ms", dt * 1e3),
                setting: ms(dt),
                wall_s_per_sim_s: per_s,
                l1_error: f64::NAN,
                hit_point_error_m: Some(err),
            });
        }
    }
    write_outputs(&points, out)?;
    Ok(points)
}

fn csv(points: &[Point]) -> String {
    let mut s = String::from("group,label,setting,wall_s_per_sim_s,l1_error,hit_point_error_m\n");
    for p in points {
        let hit = p.hit_point_error_m.map(|e| format!("{e:.6e}")).unwrap_or_default();
        let l1 = if p.l1_error.is_finite() { format!("{:.6e}", p.l1_error) } else { String::new() };
        s.push_str(&format!("{},{},{},{:.6e},{l1},{hit}\n", p.group, p.label, p.setting, p.wall_s_per_sim_s));
    }
    s
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, points: &[Point]) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let pts: Vec<&Point> = points.iter().filter(|p| p.l1_error.is_finite() && p.l1_error > 0.0).collect();
    let (x0, x1) =
        pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.wall_s_per_sim_s), b.max(p.wall_s_per_sim_s)));
    let (y0, y1) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.l1_error), b.max(p.l1_error)));
    let mut chart = ChartBuilder::on(&root)
        .caption("Speed against accuracy (sweep.ron)", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d((x0 * 0.7..x1 * 1.4).log_scale(), (y0 * 0.5..y1 * 2.0).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("wall time per simulated second [s]")
        .x_label_formatter(&|v| format!("{v:.0e}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .y_desc("misplaced volume on the wall / emitted volume")
        .draw()
        .map_err(err)?;
    let groups = [
        "dt/Euler",
        "dt/semi-implicit",
        "dt/analytic",
        "drag",
        "stability",
        "rate",
        "cell size",
        "splat",
        "skipping",
        "collision/segment",
        "collision/end-point",
    ];
    // Each group is one line through its settings in the order they were run (finer to coarser), each
    // point labelled with its setting: the trade-off a method makes reads along its line.
    for (k, group) in groups.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        let members: Vec<&&Point> = pts.iter().filter(|p| p.group == *group).collect();
        let series: Vec<(f64, f64)> = members.iter().map(|p| (p.wall_s_per_sim_s, p.l1_error)).collect();
        if series.is_empty() {
            continue;
        }
        chart.draw_series(LineSeries::new(series.clone(), colour.stroke_width(2))).map_err(err)?;
        chart
            .draw_series(series.iter().map(|&(x, y)| plotters::element::Circle::new((x, y), 4, colour.filled())))
            .map_err(err)?
            .label(*group)
            .legend(move |(x, y)| PathElement::new(vec![(x - 8, y), (x + 8, y)], colour.stroke_width(2)));
        let font = ("sans-serif", 11).into_font().color(&colour);
        chart
            .draw_series(members.iter().map(|p| {
                EmptyElement::at((p.wall_s_per_sim_s, p.l1_error))
                    + Text::new(p.setting.clone(), (5, -13), font.clone())
            }))
            .map_err(err)?;
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
    root.present().map_err(err)
}

fn write_outputs(points: &[Point], out: &Path) -> Result<(), RunError> {
    write_atomic(&out.join("sweep.csv"), csv(points).as_bytes())?;
    if !bevy_shotcrete::export::charts::register_font() {
        eprintln!("note: no DejaVu Sans font (Debian package fonts-dejavu-core): wrote sweep.csv but no charts");
        return Ok(());
    }
    let encode = |path: PathBuf, message: String| {
        RunError::Export(bevy_shotcrete::export::ExportError::Encode { path, message })
    };
    let mut svg = String::new();
    draw(SVGBackend::with_string(&mut svg, (900, 640)).into_drawing_area(), points)
        .map_err(|m| encode(out.join("sweep.svg"), m))?;
    write_atomic(&out.join("sweep.svg"), svg.as_bytes())?;
    {
        let mut pixels = vec![0u8; 900 * 640 * 3];
        draw(BitMapBackend::with_buffer(&mut pixels, (900, 640)).into_drawing_area(), points)
            .map_err(|m| encode(out.join("sweep.png"), m))?;
        let img = image::RgbImage::from_raw(900, 640, pixels).expect("buffer size");
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(img.as_raw(), 900, 640, image::ExtendedColorType::Rgb8)
            .map_err(|e| encode(out.join("sweep.png"), e.to_string()))?;
        write_atomic(&out.join("sweep.png"), &png)?;
    }
    Ok(())
}

use image::ImageEncoder;
