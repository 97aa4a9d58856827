//! Joint trajectories read back from the files a run writes (`<robot>_trajectory.csv`, or the
//! `<robot>_trajectory.json` in the shape of ROS `trajectory_msgs/JointTrajectory`), so that a path planned
//! once, or edited by hand, or recorded on a controller, can be simulated as a joint path.
//!
//! Joints are matched by name; joints the file does not have keep their initial position, mimic joints
//! follow theirs (a column for one is ignored), and positions outside a joint's limits are errors. Times
//! increase strictly. Errors name the file and the row or point, and the column or joint.

use std::path::Path;

use crate::model::RobotModel;
use crate::path::JointTrajectory;

/// Reads a trajectory file (`.csv` or `.json`) for `model`; `initial` gives the joints it does not name.
pub fn read_trajectory(path: &Path, model: &RobotModel, initial: &[f64]) -> Result<JointTrajectory, String> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| format!("{name}: cannot read the trajectory: {e}"))?;
    let (names, rows) = match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("csv") => csv_rows(&text, &name)?,
        Some("json") => json_rows(&text, &name)?,
        _ => return Err(format!("{name}: a trajectory is a .csv or a .json file")),
    };
    let mut columns = Vec::with_capacity(names.len());
    for (k, n) in names.iter().enumerate() {
        if names[..k].contains(n) {
            return Err(format!("{name}: joint \"{n}\" appears twice"));
        }
        let Some(j) = model.joint(n) else {
            return Err(format!(
                "{name}: joint \"{n}\" is not a joint of the robot (movable joints: {})",
                model.joint_names()
            ));
        };
        columns.push(model.joints[j].is_actuated().then_some(j));
    }
    let mut trajectory = JointTrajectory::default();
    for (what, time, values) in rows {
        if let Some(&last) = trajectory.times.last()
            && time <= last
        {
            return Err(format!("{name}: {what}: time {time} s is not after the previous {last} s"));
        }
        let mut q = initial.to_vec();
        for ((value, column), joint_name) in values.iter().zip(&columns).zip(&names) {
            let Some(j) = *column else { continue };
            let joint = &model.joints[j];
            if !joint.within_limits(*value) {
                return Err(format!(
                    "{name}: {what}, joint \"{joint_name}\": {value} is outside the joint's limits [{}, {}]",
                    joint.lower, joint.upper
                ));
            }
            q[j] = *value;
        }
        model.apply_mimics(&mut q);
        if let Some(message) = model.mimic_outside_limits(&q) {
            return Err(format!("{name}: {what}: {message}"));
        }
        trajectory.times.push(time);
        trajectory.positions.push(q);
    }
    if trajectory.times.is_empty() {
        return Err(format!("{name}: the trajectory has no points"));
    }
    Ok(trajectory)
}

type Rows = (Vec<String>, Vec<(String, f64, Vec<f64>)>);

/// Header `time_s, <joint>...`; one row per point.
fn csv_rows(text: &str, name: &str) -> Result<Rows, String> {
    let mut reader = csv::ReaderBuilder::new().comment(Some(b'#')).trim(csv::Trim::All).from_reader(text.as_bytes());
    let header = reader.headers().map_err(|e| format!("{name}: the header row cannot be read: {e}"))?.clone();
    if header.get(0) != Some("time_s") {
        return Err(format!(
            "{name}: the first column must be \"time_s\", then one column per joint{}",
            bevy_shotcrete::scene::toolpath::commented_header_hint(text)
        ));
    }
    let names: Vec<String> = header.iter().skip(1).map(str::to_owned).collect();
    let mut rows = Vec::new();
    for (k, record) in reader.records().enumerate() {
        let record = record.map_err(|e| format!("{name}: row {}: {e}", k + 1))?;
        let line = record.position().map_or(0, |p| p.line());
        let what = format!("row {} (line {line})", k + 1);
        let mut values = Vec::with_capacity(record.len());
        for (c, cell) in record.iter().enumerate() {
            let v = cell.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
                format!("{name}: {what}, column \"{}\": \"{cell}\" is not a finite number", &header[c])
            })?;
            values.push(v);
        }
        rows.push((what, values[0], values[1..].to_vec()));
    }
    Ok((names, rows))
}

/// `joint_names` and `points[].positions` with `time_from_start` as `{sec, nanosec}` (ROS 2) or
/// `{secs, nsecs}` (ROS 1).
fn json_rows(text: &str, name: &str) -> Result<Rows, String> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("{name}: not a JSON trajectory: {e}"))?;
    let names: Vec<String> = value["joint_names"]
        .as_array()
        .ok_or_else(|| format!("{name}: no \"joint_names\" list"))?
        .iter()
        .map(|n| n.as_str().map(str::to_owned).ok_or_else(|| format!("{name}: \"joint_names\" holds a non-string")))
        .collect::<Result<_, _>>()?;
    let points = value["points"].as_array().ok_or_else(|| format!("{name}: no \"points\" list"))?;
    let mut rows = Vec::with_capacity(points.len());
    for (k, p) in points.iter().enumerate() {
        let what = format!("points[{k}]");
        let positions: Vec<f64> = p["positions"]
            .as_array()
            .ok_or_else(|| format!("{name}: {what} has no \"positions\""))?
            .iter()
            .map(|x| x.as_f64().ok_or_else(|| format!("{name}: {what}.positions holds a non-number")))
            .collect::<Result<_, _>>()?;
        if positions.len() != names.len() {
            return Err(format!("{name}: {what} has {} positions for {} joint names", positions.len(), names.len()));
        }
        let t = &p["time_from_start"];
        let part = |a: &str, b: &str| t[a].as_f64().or_else(|| t[b].as_f64());
        let (Some(sec), Some(nanosec)) = (part("sec", "secs"), part("nanosec", "nsecs")) else {
            return Err(format!("{name}: {what}.time_from_start needs sec and nanosec"));
        };
        rows.push((what, sec + nanosec * 1e-9, positions));
    }
    Ok((names, rows))
}
