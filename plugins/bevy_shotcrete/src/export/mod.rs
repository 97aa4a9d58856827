//! Results for machines first: `report.json`, heightfields as `.npy`, heat maps and hit counts as PNG.
//!
//! In an output folder a run writes, per surface `<name>`:
//! - `<name>.npy`: the thickness in metres, float32 little-endian, shape `[nv, nu]`, element `[j, i]` the
//!   cell at u index `i` and v index `j` (row 0 is v = 0), readable by `numpy.load`;
//! - `<name>.png`: a heat map of the thickness (viridis, 0 at the bottom of the colour bar, the maximum
//!   at its top), drawn as a picture: +u to the right, +v up; the colour bar's labels are in millimetres;
//! - `<name>_hits.png`: the adhered-particle counts per cell as a 16-bit greyscale PNG (saturating at
//!   65535), oriented like the heat map;
//! - `<name>.vts`: the surface in world coordinates with its thickness and hit counts, for ParaView
//!   ([`vtk`]);
//!
//! per declared target `<target>_deviation.png` ([`images::deviation_map`]); per nozzle `<nozzle>_path.csv`
//! and `<nozzle>_path.vtp` (its sampled path); per robot (from [`RobotTrajectories`])
//! `<robot>_trajectory.csv` and `<robot>_trajectory.json` ([`trajectory_csv`], [`trajectory_json`]); `timeline.csv` and `timeline.png` (when the timeline is
//! recorded; the chart needs the DejaVu Sans font); `scene.pvd`, the ParaView collection of the `.vts` and
//! `.vtp` files;
//! and last `report.json` ([`RunReport`]). Every file is written to a temporary name in the same folder and
//! renamed into place, so a reader sees each file whole or not at all, and a `report.json` only once the
//! files it names are in place.

pub mod charts;
pub mod images;
pub mod report;
pub mod vtk;

use std::io::Write;
use std::path::{Path, PathBuf};

use bevy::ecs::prelude::*;

use bevy::ecs::name::Name;

use crate::particles::MassLedger;
use crate::physics::heightfield::Heightfield;
use crate::schedule::SimulationClock;
use crate::surfaces::surface::SurfaceIndex;
use crate::targets::SprayTargets;
use crate::targets::timeline::{NozzlePaths, Timeline, declared_targets, timeline_row};

pub use images::*;
pub use report::*;

/// Why results could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("cannot write {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("cannot encode {}: {message}", path.display())]
    Encode { path: PathBuf, message: String },
}

/// Writes `bytes` to `path` whole or not at all: a temporary file in the same folder, synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    let io = |source| ExportError::Io { path: path.to_owned(), source };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

/// Checks that `dir` exists (creating it) and takes files, before any work is spent on a run.
pub fn prepare_output_dir(dir: &Path) -> Result<(), ExportError> {
    std::fs::create_dir_all(dir).map_err(|source| ExportError::Io { path: dir.to_owned(), source })?;
    let probe = dir.join(format!(".write-test.{}", std::process::id()));
    std::fs::write(&probe, b"ok").map_err(|source| ExportError::Io { path: dir.to_owned(), source })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// A float32 `.npy` file of the heightfield's thickness, shape `[nv, nu]`.
pub fn npy_bytes(hf: &Heightfield) -> Vec<u8> {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {}), }}", hf.nv, hf.nu);
    // Magic (6) + version (2) + length (2) + header + '\n' is padded to a multiple of 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 4 * hf.thickness.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for &h in &hf.thickness {
        out.extend_from_slice(&(h as f32).to_le_bytes());
    }
    out
}

/// Writes every surface's files and then the report into `dir`.
///
/// `started`, when given, is when the process began: the report's `process_time_s` is then the time from
/// it until just before `report.json` is written (loading, planning, simulating and the other files).
pub fn write_results(
    world: &mut World,
    report: &mut RunReport,
    dir: &Path,
    started: Option<std::time::Instant>,
) -> Result<(), ExportError> {
    let index = world.resource::<SurfaceIndex>().clone();
    let mut paraview = Vec::new();
    {
        let mut q = world.query::<&Heightfield>();
        for (indexed, s) in index.surfaces.iter().zip(&report.surfaces) {
            let Ok(hf) = q.get(world, indexed.entity) else {
                continue;
            };
            write_atomic(&dir.join(&s.heightfield), &npy_bytes(hf))?;
            let path = dir.join(&s.heat_map);
            write_atomic(&path, &png_rgb(&heat_map(hf), &path)?)?;
            let path = dir.join(&s.hit_counts);
            write_atomic(&path, &png_l16(&hit_count_image(hf), &path)?)?;
            let path = dir.join(&s.vtk);
            write_atomic(&path, &vtk::surface_vts(&indexed.shape, hf, &s.name, &path)?)?;
            paraview.push(s.vtk.clone());
        }
    }
    {
        let mut q = world.query::<(Entity, &SprayTargets, &Heightfield, Option<&Name>)>();
        for (target, rect, hf, _) in declared_targets(q.iter(world), &index) {
            let path = dir.join(format!("{}_deviation.png", target.name));
            write_atomic(&path, &png_rgb(&deviation_map(hf, &rect, target), &path)?)?;
        }
    }
    if let Some(paths) = world.get_resource::<NozzlePaths>() {
        for (_, name, samples) in &paths.paths {
            let path = dir.join(format!("{name}_path.csv"));
            write_atomic(&path, &path_csv(samples, &path)?)?;
            let file = format!("{name}_path.vtp");
            let path = dir.join(&file);
            write_atomic(&path, &vtk::path_vtp(samples, name, &path)?)?;
            paraview.push(file);
        }
    }
    if let Some(trajectories) = world.get_resource::<RobotTrajectories>() {
        for (t, r) in trajectories.0.iter().zip(&report.robots) {
            let path = dir.join(&r.trajectory_csv);
            write_atomic(&path, &trajectory_csv(t, &path)?)?;
            write_atomic(&dir.join(&r.trajectory_json), &trajectory_json(t))?;
        }
    }
    write_atomic(&dir.join(&report.paraview), &vtk::collection_pvd(&paraview))?;
    if let Some(file) = report.timeline.clone() {
        let mut timeline = world.get_resource::<Timeline>().cloned().unwrap_or_default();
        // The run's end, if the last row was due earlier.
        let now = world.resource::<SimulationClock>().time_s;
        if timeline.rows.last().is_none_or(|r| r.time_s < now) {
            let mut q = world.query::<(Entity, &SprayTargets, &Heightfield, Option<&Name>)>();
            let targets = declared_targets(q.iter(world), &index);
            timeline.targets = targets.iter().map(|(t, ..)| t.name.clone()).collect();
            let (clock, ledger, pool) = (
                world.resource::<SimulationClock>(),
                world.resource::<MassLedger>(),
                world.resource::<crate::particles::ParticlePool>(),
            );
            timeline.rows.push(timeline_row(clock, ledger, pool, &targets));
        }
        let path = dir.join(&file);
        write_atomic(&path, &timeline_csv(&timeline, &path)?)?;
        report.timeline_chart = None;
        if charts::register_font() {
            let path = dir.join("timeline.png");
            let img = charts::bitmap((1500, 460), |root| charts::draw_timeline(root, &timeline))
                .map_err(|message| ExportError::Encode { path: path.clone(), message })?;
            write_atomic(&path, &png_rgb(&img, &path)?)?;
            report.timeline_chart = Some("timeline.png".into());
        }
    }
    if let Some(started) = started {
        report.process_time_s = Some(started.elapsed().as_secs_f64());
    }
    let json = serde_json::to_vec_pretty(report).expect("report serialises");
    write_atomic(&dir.join("report.json"), &json)
}

/// A nozzle's sampled path as CSV: `time_s,x_m,y_m,z_m,dx,dy,dz` (world frame; `d` the spray axis).
pub fn path_csv(samples: &[(f64, bevy::math::DVec3, bevy::math::DVec3)], path: &Path) -> Result<Vec<u8>, ExportError> {
    let encode = |e: csv::Error| ExportError::Encode { path: path.to_owned(), message: e.to_string() };
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(["time_s", "x_m", "y_m", "z_m", "dx", "dy", "dz"]).map_err(encode)?;
    for (t, p, d) in samples {
        w.serialize((t, p.x, p.y, p.z, d.x, d.y, d.z)).map_err(encode)?;
    }
    w.into_inner().map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })
}

/// A robot's trajectory as CSV: `time_s` and one column per moving joint (radians or metres), one row
/// per planned sample, each value written so that it reads back to the same bits.
pub fn trajectory_csv(t: &TrajectoryRecord, path: &Path) -> Result<Vec<u8>, ExportError> {
    let encode = |e: csv::Error| ExportError::Encode { path: path.to_owned(), message: e.to_string() };
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header = vec!["time_s".to_owned()];
    header.extend(t.joint_names.iter().cloned());
    w.write_record(&header).map_err(encode)?;
    for (time, q) in t.times_s.iter().zip(&t.positions) {
        let mut row = vec![time.to_string()];
        row.extend(q.iter().map(f64::to_string));
        w.write_record(&row).map_err(encode)?;
    }
    w.into_inner().map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })
}

/// A robot's trajectory in the shape of ROS `trajectory_msgs/JointTrajectory` (ROS 2 field names): the
/// joints that move on their own, and per sample their `positions` and `time_from_start` as
/// `{sec, nanosec}`.
pub fn trajectory_json(t: &TrajectoryRecord) -> Vec<u8> {
    let names: Vec<&String> = t.joint_names.iter().zip(&t.actuated).filter(|(_, a)| **a).map(|(n, _)| n).collect();
    let points: Vec<serde_json::Value> = t
        .times_s
        .iter()
        .zip(&t.positions)
        .map(|(&time, q)| {
            let positions: Vec<f64> = q.iter().zip(&t.actuated).filter(|(_, a)| **a).map(|(x, _)| *x).collect();
            let total_ns = (time * 1e9).round() as i64;
            let (sec, nanosec) = (total_ns.div_euclid(1_000_000_000), total_ns.rem_euclid(1_000_000_000));
            serde_json::json!({
                "positions": positions,
                "velocities": [],
                "accelerations": [],
                "effort": [],
                "time_from_start": { "sec": sec as i32, "nanosec": nanosec },
            })
        })
        .collect();
    let message = serde_json::json!({
        "header": { "stamp": { "sec": 0, "nanosec": 0 }, "frame_id": "" },
        "joint_names": names,
        "points": points,
    });
    serde_json::to_vec_pretty(&message).expect("a trajectory serialises")
}

/// The timeline as CSV: one row per record, the waste split in kg, then per target its coverage,
/// mean thickness, and shares under and over tolerance (columns `<target>.coverage` and so on).
pub fn timeline_csv(timeline: &Timeline, path: &Path) -> Result<Vec<u8>, ExportError> {
    let encode = |e: csv::Error| ExportError::Encode { path: path.to_owned(), message: e.to_string() };
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = [
        "time_s",
        "emitted_kg",
        "on_target_kg",
        "rebound_kg",
        "overspray_kg",
        "fallout_kg",
        "on_machine_kg",
        "airborne_kg",
        "waste_share",
    ]
    .map(String::from)
    .to_vec();
    for t in &timeline.targets {
        for column in ["coverage", "mean_thickness_m", "under_share", "over_share"] {
            header.push(format!("{t}.{column}"));
        }
    }
    w.write_record(&header).map_err(encode)?;
    for r in &timeline.rows {
        let x = &r.waste;
        let mut row = vec![
            r.time_s,
            r.emitted_kg,
            x.on_target_kg,
            x.rebound_kg,
            x.overspray_kg,
            x.fallout_kg,
            x.on_machine_kg,
            x.airborne_kg,
            x.share_of_emitted,
        ];
        for c in &r.targets {
            row.extend([c.coverage, c.mean_thickness_m, c.under_share, c.over_share]);
        }
        w.serialize(row).map_err(encode)?;
    }
    w.into_inner().map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::images::*;
    use super::*;
    use bevy::math::DVec2;

    #[test]
    fn a_trajectory_message_has_ros_times_and_only_the_joints_that_move_on_their_own() {
        let t = TrajectoryRecord {
            robot: "arm".into(),
            joint_names: vec!["a".into(), "b".into()],
            actuated: vec![true, false],
            times_s: vec![0.0, 0.9999999999, 1.25],
            positions: vec![vec![0.1, 0.2], vec![0.3, 0.6], vec![-0.5, -1.0]],
        };
        let m: serde_json::Value = serde_json::from_slice(&trajectory_json(&t)).unwrap();
        assert_eq!(m["joint_names"], serde_json::json!(["a"]));
        let times: Vec<(i64, i64)> = m["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| (p["time_from_start"]["sec"].as_i64().unwrap(), p["time_from_start"]["nanosec"].as_i64().unwrap()))
            .collect();
        // 0.9999999999 s rounds to the nanosecond: a whole second, carried.
        assert_eq!(times, [(0, 0), (1, 0), (1, 250_000_000)]);
        assert_eq!(m["points"][2]["positions"], serde_json::json!([-0.5]));
        let csv = String::from_utf8(trajectory_csv(&t, Path::new("arm_trajectory.csv")).unwrap()).unwrap();
        assert_eq!(csv, "time_s,a,b\n0,0.1,0.2\n0.9999999999,0.3,0.6\n1.25,-0.5,-1\n");
    }

    #[test]
    fn npy_header_is_aligned_and_describes_the_array() {
        let mut hf = Heightfield::new(DVec2::new(0.3, 0.2), 0.1);
        hf.thickness[1 * 3 + 2] = 0.25;
        let b = npy_bytes(&hf);
        let header_len = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + header_len]).unwrap();
        assert!(header.contains("'shape': (2, 3)") && header.contains("'<f4'") && header.ends_with('\n'));
        let data = &b[10 + header_len..];
        assert_eq!(data.len(), 6 * 4);
        let v = f32::from_le_bytes(data[5 * 4..6 * 4].try_into().unwrap());
        assert_eq!(v, 0.25);
    }

    #[test]
    fn colour_map_runs_dark_to_bright() {
        assert_eq!(colour(0.0), VIRIDIS[0]);
        assert_eq!(colour(1.0), VIRIDIS[8]);
        let lum = |c: [u8; 3]| c.iter().map(|&v| v as u32).sum::<u32>();
        assert!(lum(colour(0.2)) < lum(colour(0.8)));
        assert_eq!(mm_label(12.345), "12.3");
        assert_eq!(mm_label(0.5), "0.500");
    }

    #[test]
    fn heat_map_puts_high_v_at_the_top() {
        let mut hf = Heightfield::new(DVec2::new(1.0, 1.0), 0.5);
        hf.thickness[1 * 2] = 0.01; // i = 0, j = 1: top-left in the picture
        let img = heat_map(&hf);
        assert_eq!(img.get_pixel(1, 8 + 1).0, VIRIDIS[8]);
        // 64 pixels per cell at most: the bottom row of the map is cell j = 0.
        assert_eq!(img.get_pixel(1, 8 + 127).0, VIRIDIS[0]);
    }
}
