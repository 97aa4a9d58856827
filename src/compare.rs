//! `shotcrete compare OUT_A OUT_B`: two runs' results side by side, per target the change in coverage and
//! mean thickness, and the change in each kind of waste.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use bevy_shotcrete::export::RunReport;

use crate::runner::RunError;

/// Reads `dir/report.json`, or says why it cannot (exit status 2: the input is bad).
fn read_report(dir: &Path) -> Result<RunReport, RunError> {
    let path = dir.join("report.json");
    let bad = |message: String| RunError::Input(format!("{}: {message}", path.display()));
    let text = std::fs::read_to_string(&path).map_err(|e| {
        bad(format!("cannot read it ({e}); give an output folder of `shotcrete run` that holds a report.json"))
    })?;
    serde_json::from_str(&text).map_err(|e| {
        bad(format!("not a report of this version of shotcrete (line {}, column {}: {e})", e.line(), e.column()))
    })
}

fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

fn mm(x: f64) -> String {
    format!("{:.2} mm", 1000.0 * x)
}

fn kg(x: f64) -> String {
    format!("{x:.3} kg")
}

fn signed(x: f64, unit: &str, scale: f64, digits: usize) -> String {
    format!("{:+.*} {unit}", digits, scale * x)
}

/// The comparison as a plain-text table.
pub fn table(a: &RunReport, b: &RunReport, names: (&str, &str)) -> String {
    let mut rows: Vec<[String; 4]> = vec![["".into(), names.0.into(), names.1.into(), "change".into()]];
    for ta in &a.targets {
        let Some(tb) = b.targets.iter().find(|t| t.name == ta.name) else { continue };
        let n = &ta.name;
        rows.push([
            format!("{n}: coverage"),
            pct(ta.coverage),
            pct(tb.coverage),
            signed(tb.coverage - ta.coverage, "pp", 100.0, 1),
        ]);
        rows.push([
            format!("{n}: mean thickness"),
            mm(ta.mean_thickness_m),
            mm(tb.mean_thickness_m),
            signed(tb.mean_thickness_m - ta.mean_thickness_m, "mm", 1000.0, 2),
        ]);
        rows.push([
            format!("{n}: p5 thickness"),
            mm(ta.p5_thickness_m),
            mm(tb.p5_thickness_m),
            signed(tb.p5_thickness_m - ta.p5_thickness_m, "mm", 1000.0, 2),
        ]);
        rows.push([
            format!("{n}: top-up volume"),
            format!("{:.4} m3", ta.top_up_volume_m3),
            format!("{:.4} m3", tb.top_up_volume_m3),
            signed(tb.top_up_volume_m3 - ta.top_up_volume_m3, "m3", 1.0, 4),
        ]);
    }
    let (wa, wb) = (&a.waste, &b.waste);
    let waste: [(&str, f64, f64); 6] = [
        ("waste: rebound", wa.rebound_kg, wb.rebound_kg),
        ("waste: overspray", wa.overspray_kg, wb.overspray_kg),
        ("waste: fall-out", wa.fallout_kg, wb.fallout_kg),
        ("waste: on machine", wa.on_machine_kg, wb.on_machine_kg),
        ("waste: total", wa.total_kg, wb.total_kg),
        ("on targets", wa.on_target_kg, wb.on_target_kg),
    ];
    for (label, x, y) in waste {
        rows.push([label.into(), kg(x), kg(y), signed(y - x, "kg", 1.0, 3)]);
    }
    rows.push([
        "waste share of emitted".into(),
        pct(wa.share_of_emitted),
        pct(wb.share_of_emitted),
        signed(wb.share_of_emitted - wa.share_of_emitted, "pp", 100.0, 1),
    ]);
    let widths: Vec<usize> = (0..4).map(|c| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0)).collect();
    let mut out = String::new();
    for (k, r) in rows.iter().enumerate() {
        let _ = writeln!(
            out,
            "{:<w0$}  {:>w1$}  {:>w2$}  {:>w3$}",
            r[0],
            r[1],
            r[2],
            r[3],
            w0 = widths[0],
            w1 = widths[1],
            w2 = widths[2],
            w3 = widths[3]
        );
        if k == 0 {
            let _ = writeln!(out, "{}", "-".repeat(widths.iter().sum::<usize>() + 6));
        }
    }
    let only = |x: &RunReport, y: &RunReport| -> Vec<String> {
        x.targets.iter().filter(|t| !y.targets.iter().any(|u| u.name == t.name)).map(|t| t.name.clone()).collect()
    };
    for (side, list) in [(names.0, only(a, b)), (names.1, only(b, a))] {
        if !list.is_empty() {
            let _ = writeln!(out, "targets only in {side}: {}", list.join(", "));
        }
    }
    out
}

/// Prints the comparison of two output folders.
pub fn compare(a: &PathBuf, b: &PathBuf) -> Result<(), RunError> {
    let (ra, rb) = (read_report(a)?, read_report(b)?);
    print!("{}", table(&ra, &rb, (&a.display().to_string(), &b.display().to_string())));
    Ok(())
}
