//! Nozzle paths from CSV files, as offline-programming tools export them: a free nozzle follows one, a
//! robot's inverse kinematics solves one into joints.
//!
//! The file has a header row naming its columns (any order; other columns are ignored; lines starting
//! with `#` are comments). In the world frame ([`ToolpathFrame::World`], metres, Y up):
//! `time_s, x_m, y_m, z_m, dx, dy, dz`, the direction being where the nozzle sprays (any length but
//! zero): the layout of the `<nozzle>_path.csv` a run writes, so a simulated path can be sprayed again. On a surface ([`ToolpathFrame::Surface`]): `time_s, u_m, v_m, standoff_m`, the nozzle
//! `standoff_m` off the surface point (u, v) on the normal of the chosen side, spraying back along it.
//! Times increase strictly from row to row; between rows the tip moves on a straight line at constant
//! speed and the spray direction is interpolated linearly and normalised (keep rows close where the
//! direction turns far); before the first row the nozzle is at the first, after the last at the last.
//! Every error names the file, the row (and its line) and the column.

use std::path::Path;

use bevy::math::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use super::format::SurfaceSpec;
use super::robots::Side;

/// A nozzle path from a CSV file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolpathSpec {
    /// The CSV file, relative to the scene file's folder (or absolute).
    pub file: String,
    /// What the file's coordinates are in.
    #[serde(default)]
    pub frame: ToolpathFrame,
    /// Added to every row's time, seconds.
    #[serde(default)]
    pub start_s: f64,
    /// For a robot: time between the poses solved by inverse kinematics, along the straight lines between
    /// rows (every row is solved too), as a raster's `sample_s`. A free nozzle follows the lines exactly.
    #[serde(default = "default_sample")]
    pub sample_s: f64,
}

fn default_sample() -> f64 {
    0.02
}

/// The frame of a toolpath file's coordinates.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum ToolpathFrame {
    /// World coordinates and a spray direction: columns `time_s, x_m, y_m, z_m, dx, dy, dz`.
    #[default]
    World,
    /// A surface's heightfield coordinates and the stand-off: columns `time_s, u_m, v_m, standoff_m`.
    Surface {
        surface: String,
        #[serde(default)]
        side: Side,
    },
}

/// One row of a toolpath, in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToolpathPoint {
    pub time_s: f64,
    pub position: DVec3,
    /// Unit spray direction.
    pub direction: DVec3,
}

/// A toolpath read and placed in the world.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Toolpath {
    pub points: Vec<ToolpathPoint>,
}

impl Toolpath {
    /// Tip position and unit spray direction at time `t`.
    pub fn pose_at(&self, t: f64) -> (DVec3, DVec3) {
        let p = &self.points;
        let n = p.len();
        if t <= p[0].time_s || n == 1 {
            return (p[0].position, p[0].direction);
        }
        if t >= p[n - 1].time_s {
            return (p[n - 1].position, p[n - 1].direction);
        }
        let k = p.partition_point(|x| x.time_s <= t) - 1;
        let (a, b) = (&p[k], &p[k + 1]);
        let w = (t - a.time_s) / (b.time_s - a.time_s);
        let position = a.position + w * (b.position - a.position);
        let direction = (a.direction + w * (b.direction - a.direction)).try_normalize().unwrap_or(b.direction);
        (position, direction)
    }

    pub fn end_time(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.time_s)
    }

    /// The path sampled every `interval` along each straight piece, every row included: the poses a
    /// robot's inverse kinematics solves.
    pub fn samples(&self, interval: f64) -> Vec<ToolpathPoint> {
        let mut out = Vec::with_capacity(self.points.len());
        for w in self.points.windows(2) {
            out.push(w[0]);
            let n = ((w[1].time_s - w[0].time_s) / interval - 1e-9).ceil().max(1.0) as usize;
            for k in 1..n {
                let time_s = w[0].time_s + (w[1].time_s - w[0].time_s) * k as f64 / n as f64;
                let (position, direction) = self.pose_at(time_s);
                out.push(ToolpathPoint { time_s, position, direction });
            }
        }
        out.extend(self.points.last().copied());
        out
    }
}

/// A hint for a header written as a comment (NumPy's `savetxt` writes `# time_s,...`), which a reader
/// skips as a comment.
pub fn commented_header_hint(text: &str) -> &'static str {
    let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    if first.trim_start().starts_with('#') && first.contains("time_s") {
        " (the first line starts with # and is read as a comment: remove the # from the header)"
    } else {
        ""
    }
}

const WORLD_COLUMNS: [&str; 7] = ["time_s", "x_m", "y_m", "z_m", "dx", "dy", "dz"];
const SURFACE_COLUMNS: [&str; 4] = ["time_s", "u_m", "v_m", "standoff_m"];

/// Reads a toolpath file (relative paths against `dir`) and places it with the scene's `surfaces`.
/// Errors are messages naming the file, and the row and column where there is one.
pub fn read_toolpath(spec: &ToolpathSpec, surfaces: &[SurfaceSpec], dir: &Path) -> Result<Toolpath, String> {
    let path = Path::new(&spec.file);
    let path = if path.is_absolute() { path.to_owned() } else { dir.join(path) };
    let name = path.display();
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{name}: cannot read the toolpath: {e}"))?;
    let placed = match &spec.frame {
        ToolpathFrame::World => None,
        ToolpathFrame::Surface { surface, side } => {
            let s = surfaces.iter().find(|s| &s.name == surface).ok_or_else(|| {
                let known: Vec<_> = surfaces.iter().map(|s| format!("\"{}\"", s.name)).collect();
                format!(
                    "{name}: frame surface \"{surface}\" is not a surface of the scene (known: {})",
                    known.join(", ")
                )
            })?;
            let side = if *side == Side::Back { -1.0 } else { 1.0 };
            Some((s.placed(), side, s.shape.extent()))
        }
    };
    let wanted: &[&str] = if placed.is_some() { &SURFACE_COLUMNS } else { &WORLD_COLUMNS };
    let mut reader = csv::ReaderBuilder::new().comment(Some(b'#')).trim(csv::Trim::All).from_reader(text.as_bytes());
    let header = reader.headers().map_err(|e| format!("{name}: the header row cannot be read: {e}"))?.clone();
    let mut columns = Vec::with_capacity(wanted.len());
    for w in wanted {
        let at = header.iter().position(|h| h == *w).ok_or_else(|| {
            format!(
                "{name}: no column \"{w}\" in the header ({}); a {} toolpath has columns {}{}",
                header.iter().collect::<Vec<_>>().join(", "),
                if placed.is_some() { "surface" } else { "world" },
                wanted.join(", "),
                commented_header_hint(&text)
            )
        })?;
        if header.iter().filter(|h| h == w).count() > 1 {
            return Err(format!("{name}: column \"{w}\" appears twice in the header"));
        }
        columns.push(at);
    }
    let mut points: Vec<ToolpathPoint> = Vec::new();
    for (row, record) in reader.records().enumerate() {
        let row = row + 1;
        let record = record.map_err(|e| format!("{name}: row {row}: {e}"))?;
        let line = record.position().map_or(0, |p| p.line());
        let mut values = [0.0f64; 7];
        for (k, (&c, w)) in columns.iter().zip(wanted).enumerate() {
            let cell = record.get(c).unwrap_or("");
            values[k] = cell.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
                format!("{name}: row {row} (line {line}), column \"{w}\": \"{cell}\" is not a finite number")
            })?;
        }
        let time_s = values[0] + spec.start_s;
        if let Some(last) = points.last()
            && time_s <= last.time_s
        {
            return Err(format!(
                "{name}: row {row} (line {line}), column \"time_s\": {} is not after the previous row's {}",
                values[0],
                last.time_s - spec.start_s
            ));
        }
        let (position, direction) = match &placed {
            None => {
                let d = DVec3::new(values[4], values[5], values[6]);
                let direction = d.try_normalize().ok_or_else(|| {
                    format!(
                        "{name}: row {row} (line {line}), columns \"dx\", \"dy\", \"dz\": the spray direction is zero"
                    )
                })?;
                (DVec3::new(values[1], values[2], values[3]), direction)
            }
            Some((shape, side, extent)) => {
                let (u, v, standoff) = (values[1], values[2], values[3]);
                for (c, x, size) in [("u_m", u, extent.x), ("v_m", v, extent.y)] {
                    if !(0.0..=size + 1e-9).contains(&x) {
                        return Err(format!(
                            "{name}: row {row} (line {line}), column \"{c}\": {x} is outside the surface's [0, {size}] m"
                        ));
                    }
                }
                if !(0.0..=100.0).contains(&standoff) {
                    return Err(format!(
                        "{name}: row {row} (line {line}), column \"standoff_m\": {standoff} is outside [0, 100] m"
                    ));
                }
                let (point, front) = shape.point_at(DVec2::new(u, v));
                let out = front * *side;
                (point + out * standoff, -out)
            }
        };
        points.push(ToolpathPoint { time_s, position, direction });
    }
    if points.is_empty() {
        return Err(format!("{name}: the toolpath has no rows"));
    }
    Ok(Toolpath { points })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::geometry::SurfaceShape;
    use crate::scene::Pose;

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("toolpath-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), text).unwrap();
        dir
    }

    fn spec(file: &str, frame: ToolpathFrame) -> ToolpathSpec {
        ToolpathSpec { file: file.into(), frame, start_s: 0.5, sample_s: 0.02 }
    }

    #[test]
    fn world_rows_are_followed_on_straight_lines_and_held_at_the_ends() {
        let dir = write("w.csv", "# exported\ntime_s,x_m,y_m,z_m,dx,dy,dz,speed\n0,0,1,1,0,0,-2,9\n1,1,1,1,0,-1,0,9\n");
        let path = read_toolpath(&spec("w.csv", ToolpathFrame::World), &[], &dir).unwrap();
        assert_eq!(path.points.len(), 2);
        assert_eq!(path.points[0].time_s, 0.5, "start_s is added");
        assert_eq!(path.pose_at(0.0), (DVec3::new(0.0, 1.0, 1.0), DVec3::NEG_Z));
        let (p, d) = path.pose_at(1.0);
        assert!((p - DVec3::new(0.5, 1.0, 1.0)).length() < 1e-12);
        assert!((d - DVec3::new(0.0, -1.0, -1.0).normalize()).length() < 1e-12);
        assert_eq!(path.pose_at(9.0), (DVec3::new(1.0, 1.0, 1.0), DVec3::NEG_Y));
    }

    #[test]
    fn surface_rows_stand_off_the_surface_and_spray_onto_it() {
        let wall = SurfaceSpec {
            name: "wall".into(),
            shape: SurfaceShape::Rectangle { size_m: (3.0, 2.0) },
            pose: Pose::default(),
            material: "m".into(),
            cell_size_m: 0.1,
            encasement: None,
        };
        let dir = write("s.csv", "time_s,u_m,v_m,standoff_m\n0,1.5,1.0,1.2\n");
        let frame = ToolpathFrame::Surface { surface: "wall".into(), side: Side::Front };
        let path = read_toolpath(&spec("s.csv", frame), std::slice::from_ref(&wall), &dir).unwrap();
        assert_eq!(path.points[0].position, DVec3::new(0.0, 0.0, 1.2));
        assert_eq!(path.points[0].direction, DVec3::NEG_Z);
    }

    #[test]
    fn errors_name_the_row_and_the_column() {
        let dir = write("bad.csv", "time_s,x_m,y_m,z_m,dx,dy,dz\n0,0,0,0,0,0,-1\n1,0,abc,0,0,0,-1\n");
        let e = read_toolpath(&spec("bad.csv", ToolpathFrame::World), &[], &dir).unwrap_err();
        assert!(e.contains("row 2 (line 3), column \"y_m\": \"abc\""), "{e}");
        let dir = write("back.csv", "time_s,x_m,y_m,z_m,dx,dy,dz\n1,0,0,0,0,0,-1\n1,0,0,0,0,0,-1\n");
        let e = read_toolpath(&spec("back.csv", ToolpathFrame::World), &[], &dir).unwrap_err();
        assert!(e.contains("row 2 (line 3), column \"time_s\": 1 is not after"), "{e}");
        let dir = write("zero.csv", "time_s,x_m,y_m,z_m,dx,dy,dz\n1,0,0,0,0,0,0\n");
        assert!(read_toolpath(&spec("zero.csv", ToolpathFrame::World), &[], &dir).unwrap_err().contains("row 1"));
        let dir = write("cols.csv", "t,x,y\n");
        let e = read_toolpath(&spec("cols.csv", ToolpathFrame::World), &[], &dir).unwrap_err();
        assert!(e.contains("no column \"time_s\""), "{e}");
        let e = read_toolpath(&spec("none.csv", ToolpathFrame::World), &[], &dir).unwrap_err();
        assert!(e.contains("cannot read"), "{e}");
        let dir = write("numpy.csv", "# time_s,x_m,y_m,z_m,dx,dy,dz\n0,0,0,0,0,0,-1\n");
        let e = read_toolpath(&spec("numpy.csv", ToolpathFrame::World), &[], &dir).unwrap_err();
        assert!(e.contains("remove the # from the header"), "{e}");
    }

    #[test]
    fn samples_lie_on_the_straight_pieces_with_every_row() {
        let dir = write("s2.csv", "time_s,x_m,y_m,z_m,dx,dy,dz\n0,0,0,0,0,0,-1\n0.1,1,0,0,0,0,-1\n0.11,1,1,0,0,0,-1\n");
        let path = read_toolpath(&spec("s2.csv", ToolpathFrame::World), &[], &dir).unwrap();
        let s = path.samples(0.02);
        // 0.1 s in 5 pieces, 0.01 s in one, and the last row.
        assert_eq!(s.len(), 7);
        for (a, b) in s.iter().zip([0.0, 0.2, 0.4, 0.6, 0.8, 1.0]) {
            assert!((a.position.x - b).abs() < 1e-12, "{s:?}");
        }
        assert_eq!(s[6].position, DVec3::new(1.0, 1.0, 0.0));
    }
}
