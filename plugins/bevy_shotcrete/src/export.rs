//! Results for machines first: `report.json`, heightfields as `.npy`, heat maps and hit counts as PNG.
//!
//! In an output folder a run writes, per surface `<name>`:
//! - `<name>.npy`: the thickness in metres, float32 little-endian, shape `[nv, nu]`, element `[j, i]` the
//!   cell at u index `i` and v index `j` (row 0 is v = 0), readable by `numpy.load`;
//! - `<name>.png`: a heat map of the thickness (viridis, 0 at the bottom of the colour bar, the maximum
//!   at its top), drawn as a picture: +u to the right, +v up; the colour bar's labels are in millimetres;
//! - `<name>_hits.png`: the adhered-particle counts per cell as a 16-bit greyscale PNG (saturating at
//!   65535), oriented like the heat map;
//!
//! and last `report.json` ([`RunReport`]). Every file is written to a temporary name in the same folder and
//! renamed into place, so a reader sees each file whole or not at all, and a `report.json` only once the
//! files it names are in place.

use std::io::Write;
use std::path::{Path, PathBuf};

use bevy::ecs::name::Name;
use bevy::ecs::prelude::*;
use image::{ImageBuffer, ImageEncoder, Luma, Rgb, RgbImage};
use serde::{Deserialize, Serialize};

use crate::heightfield::{Heightfield, Splat};
use crate::integrator::{Drag, Integrator};
use crate::ledger::MassLedger;
use crate::particles::ParticlePool;
use crate::schedule::{SimulationClock, SimulationSettings};
use crate::surface::{SpraySurface, SurfaceIndex, SurfaceTally};

/// Emission totals.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Emitted {
    pub particles: u64,
    pub mass_kg: f64,
}

/// One surface's results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfaceReport {
    pub name: String,
    /// "rectangle" or "cylinder".
    pub shape: String,
    /// Mass lying on the surface.
    pub deposited_mass_kg: f64,
    pub deposited_particles: u64,
    /// Particles that struck it (adhered or rebounded) and the rebounds among them.
    pub impacts: u64,
    pub rebounds: u64,
    /// Cohesion failures on this surface and the mass they shed.
    pub detachment_events: u64,
    pub detached_mass_kg: f64,
    pub mean_thickness_m: f64,
    pub max_thickness_m: f64,
    /// Cells along u and v.
    pub grid: [usize; 2],
    /// Cell size along u and v, in metres.
    pub cell_size_m: [f64; 2],
    /// The `.npy` file of thickness.
    pub heightfield: String,
    pub heat_map: String,
    pub hit_counts: String,
}

/// What struck one obstacle (a robot link or a scene obstacle).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExposureReport {
    /// The robot, for a link.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// The link's or obstacle's name.
    pub name: String,
    #[serde(flatten)]
    pub tally: crate::obstacle::ObstacleTally,
}

/// A target of a robot's path that inverse kinematics could not reach within tolerance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnreachableTarget {
    /// Index of the waypoint (a joint waypoint, or a sample of a Cartesian path).
    pub waypoint: usize,
    /// When the path wanted the nozzle there, in seconds of simulated time.
    pub time_s: f64,
    /// The target nozzle position (world frame).
    pub target_m: [f64; 3],
    /// How far from it the best solution left the nozzle, in metres and degrees of spray axis.
    pub position_error_m: f64,
    pub angle_error_deg: f64,
}

/// A robot's path as planned for the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotReport {
    pub name: String,
    pub urdf: String,
    pub tool_link: String,
    /// When the path ends (the robot holds its last pose after).
    pub path_duration_s: f64,
    /// Waypoints solved (joint waypoints, or samples of a Cartesian path).
    pub waypoints: usize,
    /// Worst errors over the reachable waypoints.
    pub max_position_error_m: f64,
    pub max_angle_error_deg: f64,
    pub unreachable: Vec<UnreachableTarget>,
}

/// Robot sections of the report, filled by whoever spawned robots (`bevy_shotcrete_robot`).
#[derive(bevy::ecs::resource::Resource, Clone, Debug, Default, PartialEq)]
pub struct RobotReports(pub Vec<RobotReport>);

/// The run's report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// The scene file.
    pub scene: String,
    /// True when the run was interrupted: the figures cover the `steps` simulated before it stopped,
    /// consistently (the ledger closes), but not the scene's whole duration.
    pub partial: bool,
    pub seed: u64,
    pub dt_s: f64,
    pub steps: u64,
    pub sim_time_s: f64,
    /// Wall-clock time of the simulation steps (not of loading or writing).
    pub wall_time_s: f64,
    /// `sim_time_s / wall_time_s`.
    pub realtime_factor: f64,
    pub integrator: Integrator,
    pub drag: Drag,
    pub splat: Splat,
    pub emitted: Emitted,
    /// Particles not emitted because the pool was full.
    pub held_back_particles: u64,
    pub held_back_mass_kg: f64,
    pub deposited_mass_kg: f64,
    /// Mass stuck to obstacles and robot links.
    pub obstacle_mass_kg: f64,
    pub airborne_particles: u64,
    pub airborne_mass_kg: f64,
    pub escaped_particles: u64,
    pub escaped_mass_kg: f64,
    pub out_of_bounds_particles: u64,
    /// Retired early because they could never reach a surface again.
    pub unreachable_particles: u64,
    pub expired_particles: u64,
    pub rebound_events: u64,
    /// Mass shed by cohesion failure (counted as airborne while it falls, deposited where it lands).
    pub fallout_mass_kg: f64,
    pub detachment_events: u64,
    /// Non-finite or out-of-range values caught before they entered the simulation (zero for a valid scene).
    pub numeric_faults: crate::ledger::NumericFaults,
    /// `emitted - (deposited + on obstacles + airborne + escaped)`, kg: zero to rounding.
    pub mass_balance_residual_kg: f64,
    pub surfaces: Vec<SurfaceReport>,
    /// Robots and their planned paths.
    #[serde(default)]
    pub robots: Vec<RobotReport>,
    /// Per robot link: what struck it (rebound reaching the machine, or the spray itself).
    #[serde(default)]
    pub robot_exposure: Vec<ExposureReport>,
    /// Per scene obstacle (not part of a robot): what struck it.
    #[serde(default)]
    pub obstacles: Vec<ExposureReport>,
}

impl RunReport {
    /// Gathers the report from a simulated world.
    pub fn from_world(world: &mut World, scene: &str, wall_time_s: f64) -> RunReport {
        let settings = world.resource::<SimulationSettings>().clone();
        let clock = world.resource::<SimulationClock>().clone();
        let ledger = world.resource::<MassLedger>().clone();
        let (airborne_particles, airborne_mass_kg) = {
            let pool = world.resource::<ParticlePool>();
            (pool.airborne_len() as u64, pool.total_mass())
        };
        let order: Vec<Entity> = world.resource::<SurfaceIndex>().surfaces.iter().map(|s| s.entity).collect();
        let mut q = world.query::<(Option<&Name>, &SpraySurface, &Heightfield, &SurfaceTally)>();
        let surfaces = order
            .iter()
            .enumerate()
            .filter_map(|(k, &e)| q.get(world, e).ok().map(|r| (k, r)))
            .map(|(k, (name, surface, hf, tally))| {
                let name = name.map(|n| n.as_str().to_owned()).unwrap_or_else(|| format!("surface{k}"));
                SurfaceReport {
                    shape: match surface.shape {
                        crate::geometry::SurfaceShape::Rectangle { .. } => "rectangle".into(),
                        crate::geometry::SurfaceShape::Cylinder { .. } => "cylinder".into(),
                    },
                    deposited_mass_kg: tally.deposited_mass_kg,
                    deposited_particles: tally.deposited_particles,
                    impacts: tally.impacts,
                    rebounds: tally.rebounds,
                    detachment_events: tally.detachment_events,
                    detached_mass_kg: tally.detached_mass_kg,
                    mean_thickness_m: hf.mean_thickness(),
                    max_thickness_m: hf.max_thickness(),
                    grid: [hf.nu, hf.nv],
                    cell_size_m: [hf.du, hf.dv],
                    heightfield: format!("{name}.npy"),
                    heat_map: format!("{name}.png"),
                    hit_counts: format!("{name}_hits.png"),
                    name,
                }
            })
            .collect();
        let exposure: Vec<ExposureReport> = world
            .get_resource::<crate::obstacle::ObstacleSet>()
            .map(|set| {
                set.obstacles
                    .iter()
                    .map(|o| ExposureReport { robot: o.robot.clone(), name: o.name.clone(), tally: o.tally.clone() })
                    .collect()
            })
            .unwrap_or_default();
        RunReport {
            scene: scene.to_owned(),
            partial: false,
            seed: settings.seed,
            dt_s: settings.dt_s,
            steps: clock.steps,
            sim_time_s: clock.time_s,
            wall_time_s,
            // Finite even for a run too short to time, so the report stays valid JSON numbers.
            realtime_factor: clock.time_s / wall_time_s.max(1e-9),
            integrator: settings.integrator,
            drag: settings.drag,
            splat: settings.splat,
            emitted: Emitted { particles: ledger.emitted_particles, mass_kg: ledger.emitted_mass_kg },
            held_back_particles: ledger.held_back_particles,
            held_back_mass_kg: ledger.held_back_mass_kg,
            deposited_mass_kg: ledger.deposited_mass_kg,
            obstacle_mass_kg: ledger.obstacle_mass_kg,
            airborne_particles,
            airborne_mass_kg,
            escaped_particles: ledger.escaped_particles,
            escaped_mass_kg: ledger.escaped_mass_kg,
            out_of_bounds_particles: ledger.out_of_bounds_particles,
            unreachable_particles: ledger.unreachable_particles,
            expired_particles: ledger.expired_particles,
            rebound_events: ledger.rebound_events,
            fallout_mass_kg: ledger.fallout_mass_kg,
            detachment_events: ledger.detachment_events,
            numeric_faults: ledger.faults.clone(),
            mass_balance_residual_kg: ledger.residual(airborne_mass_kg),
            surfaces,
            robots: world.get_resource::<RobotReports>().map(|r| r.0.clone()).unwrap_or_default(),
            robot_exposure: exposure.iter().filter(|e| e.robot.is_some()).cloned().collect(),
            obstacles: exposure.into_iter().filter(|e| e.robot.is_none()).collect(),
        }
    }
}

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

/// Viridis, sampled at nine points (matplotlib's colour map, public domain).
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

/// The heat-map colour of `x` in [0, 1].
pub fn colour(x: f64) -> [u8; 3] {
    let x = if x.is_finite() { x.clamp(0.0, 1.0) } else { 0.0 };
    let f = x * (VIRIDIS.len() - 1) as f64;
    let k = (f.floor() as usize).min(VIRIDIS.len() - 2);
    let t = f - k as f64;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    [0, 1, 2].map(|c| (a[c] as f64 + (b[c] as f64 - a[c] as f64) * t).round() as u8)
}

/// 5x7 glyphs for the colour-bar labels, one row per byte, bit 4 leftmost.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        'm' => [0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11],
        _ => [0; 7],
    }
}

fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32) {
    for (n, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5u32 {
                if bits & (0x10 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let px = x + (n as u32 * 6 + col) * scale + dx;
                            let py = y + row as u32 * scale + dy;
                            if px < img.width() && py < img.height() {
                                img.put_pixel(px, py, Rgb([0, 0, 0]));
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A label for a thickness in millimetres, three significant figures.
pub fn mm_label(mm: f64) -> String {
    if mm >= 100.0 {
        format!("{mm:.0}")
    } else if mm >= 10.0 {
        format!("{mm:.1}")
    } else if mm >= 1.0 {
        format!("{mm:.2}")
    } else {
        format!("{mm:.3}")
    }
}

/// The heat map of a heightfield, with a colour bar labelled in millimetres.
pub fn heat_map(hf: &Heightfield) -> RgbImage {
    let max = hf.max_thickness();
    let scale = (480 / hf.nu.max(hf.nv).max(1)).clamp(1, 64) as u32;
    let (w, h) = (hf.nu as u32 * scale, hf.nv as u32 * scale);
    let bar_w = 18;
    let margin = 8;
    let label_w = 6 * 2 * 6;
    let width = w + margin + bar_w + 6 + label_w + margin;
    let height = h.max(160) + 2 * margin;
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    for y in 0..h {
        let j = hf.nv - 1 - (y / scale) as usize;
        for x in 0..w {
            let i = (x / scale) as usize;
            let t = hf.thickness[j * hf.nu + i];
            img.put_pixel(x, y + margin, Rgb(colour(if max > 0.0 { t / max } else { 0.0 })));
        }
    }
    let bar_x = w + margin;
    let bar_h = h.max(160);
    for y in 0..bar_h {
        let c = Rgb(colour(1.0 - y as f64 / (bar_h - 1).max(1) as f64));
        for x in 0..bar_w {
            img.put_pixel(bar_x + x, y + margin, c);
        }
    }
    let text_x = bar_x + bar_w + 6;
    let max_mm = max * 1000.0;
    draw_text(&mut img, text_x, margin, &mm_label(max_mm), 2);
    draw_text(&mut img, text_x, margin + bar_h / 2 - 7, &mm_label(max_mm * 0.5), 2);
    draw_text(&mut img, text_x, margin + bar_h - 14, "0", 2);
    draw_text(&mut img, text_x, margin + 20, "mm", 2);
    img
}

/// The hit counts as a 16-bit greyscale image, oriented like [`heat_map`].
pub fn hit_count_image(hf: &Heightfield) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    ImageBuffer::from_fn(hf.nu as u32, hf.nv as u32, |x, y| {
        let j = hf.nv - 1 - y as usize;
        Luma([hf.hits[j * hf.nu + x as usize].min(u16::MAX as u32) as u16])
    })
}

fn png_rgb(img: &RgbImage, path: &Path) -> Result<Vec<u8>, ExportError> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)
        .map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })?;
    Ok(out)
}

fn png_l16(img: &ImageBuffer<Luma<u16>, Vec<u16>>, path: &Path) -> Result<Vec<u8>, ExportError> {
    // PNG stores 16-bit samples big-endian; the encoder takes native-endian bytes.
    let bytes: Vec<u8> = img.as_raw().iter().flat_map(|v| v.to_ne_bytes()).collect();
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&bytes, img.width(), img.height(), image::ExtendedColorType::L16)
        .map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })?;
    Ok(out)
}

/// Writes every surface's files and then the report into `dir`.
pub fn write_results(world: &mut World, report: &RunReport, dir: &Path) -> Result<(), ExportError> {
    let order: Vec<Entity> = world.resource::<SurfaceIndex>().surfaces.iter().map(|s| s.entity).collect();
    let mut q = world.query::<&Heightfield>();
    for (entity, s) in order.iter().zip(&report.surfaces) {
        let Ok(hf) = q.get(world, *entity) else {
            continue;
        };
        write_atomic(&dir.join(&s.heightfield), &npy_bytes(hf))?;
        let path = dir.join(&s.heat_map);
        write_atomic(&path, &png_rgb(&heat_map(hf), &path)?)?;
        let path = dir.join(&s.hit_counts);
        write_atomic(&path, &png_l16(&hit_count_image(hf), &path)?)?;
    }
    let json = serde_json::to_vec_pretty(report).expect("report serialises");
    write_atomic(&dir.join("report.json"), &json)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy::math::DVec2;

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
