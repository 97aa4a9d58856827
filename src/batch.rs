//! Many runs: `shotcrete batch PLAN --out DIR [--jobs N]` runs each row of a plan into `DIR/<row>/`, and
//! `shotcrete collect DIR...` tabulates finished outputs (`batch.csv`).
//!
//! A plan is a CSV file whose columns are `--set` paths (the values in its cells), with optional `name`,
//! `seed` and `scene` columns; or a RON file for a cartesian product:
//! `(scene: "wall.ron", product: {"nozzles[0].motion.Raster.speed_m_s": ["0.5", "1.0"]}, seeds: [1, 2])`.
//! Scene paths are relative to the plan's folder. Each row runs as a child process of this program
//! (`shotcrete run ... --threads T`), so that a crash takes one row down, not the batch; a row that crashes is
//! tried once more. A row whose `report.json` is already there, complete, with the same scene hash, tool
//! version and report schema, is skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use bevy_shotcrete::export::{REPORT_SCHEMA_VERSION, RunReport, write_atomic};
use bevy_shotcrete::scene::Override;
use serde::Deserialize;

use crate::Overrides;
use crate::runner::RunError;

/// One row of a plan.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanRow {
    /// The row's folder name.
    pub name: String,
    pub scene: PathBuf,
    pub seed: Option<u64>,
    pub overrides: Vec<Override>,
}

/// The RON form of a plan: every combination of the product's values, for each seed.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProductPlan {
    scene: PathBuf,
    /// Override path to its values, combined in the order the paths are given.
    product: Vec<(String, Vec<String>)>,
    #[serde(default)]
    seeds: Vec<u64>,
}

fn bad(path: &Path, message: String) -> RunError {
    RunError::Input(format!("{}: {message}", path.display()))
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 100
        && name.chars().all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        && !name.starts_with('.')
}

/// Reads a plan (CSV, or RON by its `.ron` extension); `default_scene` serves rows that name none.
pub fn read_plan(path: &Path, default_scene: &Path) -> Result<Vec<PlanRow>, RunError> {
    let dir = path.parent().map(Path::to_owned).unwrap_or_default();
    let text = std::fs::read_to_string(path).map_err(|e| bad(path, format!("cannot read the plan ({e})")))?;
    let rows = if path.extension().is_some_and(|e| e == "ron") {
        let plan: ProductPlan = ron::Options::default()
            .from_str(&text)
            .map_err(|e| bad(path, format!("line {}, column {}: {}", e.span.start.line, e.span.start.col, e.code)))?;
        let mut combos: Vec<Vec<Override>> = vec![Vec::new()];
        for (p, values) in &plan.product {
            if values.is_empty() {
                return Err(bad(path, format!("product \"{p}\" has no values")));
            }
            combos = combos
                .into_iter()
                .flat_map(|c| {
                    values.iter().map(move |v| {
                        let mut c = c.clone();
                        c.push(Override { path: p.clone(), value: v.clone() });
                        c
                    })
                })
                .collect();
        }
        let seeds: Vec<Option<u64>> =
            if plan.seeds.is_empty() { vec![None] } else { plan.seeds.iter().map(|&s| Some(s)).collect() };
        let mut rows = Vec::new();
        for c in &combos {
            for &seed in &seeds {
                rows.push(PlanRow { name: String::new(), scene: dir.join(&plan.scene), seed, overrides: c.clone() });
            }
        }
        rows
    } else {
        let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(text.as_bytes());
        let header: Vec<String> =
            reader.headers().map_err(|e| bad(path, e.to_string()))?.iter().map(String::from).collect();
        let mut rows = Vec::new();
        for (k, record) in reader.records().enumerate() {
            let line = k + 2;
            let record = record.map_err(|e| bad(path, format!("line {line}: {e}")))?;
            let mut row =
                PlanRow { name: String::new(), scene: default_scene.to_owned(), seed: None, overrides: Vec::new() };
            for (column, cell) in header.iter().zip(record.iter()) {
                match column.as_str() {
                    "name" => row.name = cell.to_owned(),
                    "scene" if !cell.is_empty() => row.scene = dir.join(cell),
                    "seed" if !cell.is_empty() => {
                        row.seed = Some(cell.parse().map_err(|_| {
                            bad(path, format!("line {line}, column \"seed\": \"{cell}\" is not a whole number"))
                        })?)
                    }
                    "scene" | "seed" => {}
                    _ if cell.is_empty() => {}
                    _ => row.overrides.push(Override { path: column.clone(), value: cell.to_owned() }),
                }
            }
            rows.push(row);
        }
        rows
    };
    if rows.is_empty() {
        return Err(bad(path, "the plan has no rows".into()));
    }
    let mut rows = rows;
    let mut seen = std::collections::BTreeSet::new();
    for (k, row) in rows.iter_mut().enumerate() {
        if row.name.is_empty() {
            row.name = format!("row-{:04}", k + 1);
        }
        if !valid_name(&row.name) {
            return Err(bad(
                path,
                format!("row {}: name \"{}\" must be 1-100 letters, digits, '_', '-' or '.'", k + 1, row.name),
            ));
        }
        if !seen.insert(row.name.clone()) {
            return Err(bad(path, format!("row {}: name \"{}\" is used by another row", k + 1, row.name)));
        }
    }
    Ok(rows)
}

/// `shotcrete batch PLAN --list`: the rows' names, one a line.
pub fn list(plan: &Path, scene: &Path) -> Result<(), RunError> {
    for row in read_plan(plan, scene)? {
        println!("{}", row.name);
    }
    Ok(())
}

/// What happened to a row.
#[derive(Clone, Debug, PartialEq)]
enum Outcome {
    Ran,
    Skipped,
    /// Bad input (exit status 2): not tried again.
    Invalid(String),
    /// Crashed twice.
    Failed(String),
}

/// Whether `dir` holds a complete report of `hash` from this program.
fn finished(dir: &Path, hash: &str) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join("report.json")) else { return false };
    let Ok(r) = serde_json::from_str::<RunReport>(&text) else { return false };
    !r.partial
        && r.schema_version == REPORT_SCHEMA_VERSION
        && r.tool_version == env!("CARGO_PKG_VERSION")
        && r.scene_hash.as_deref() == Some(hash)
}

/// Runs one row (at most twice) as a child process.
fn run_row(row: &PlanRow, out: &Path, threads: usize, require_reach: bool) -> Outcome {
    let dir = out.join(&row.name);
    let options = Overrides { seed: row.seed, set: row.overrides.clone(), ..Default::default() };
    let hash = match crate::runner::load(&row.scene, &options) {
        Ok(scene) => bevy_shotcrete::scene::scene_hash(&scene),
        Err(e) => return record_failure(&dir, Outcome::Invalid(e.to_string())),
    };
    // A failure of an earlier attempt no longer stands (the row is done, or about to be tried again).
    let _ = std::fs::remove_file(dir.join("failed.txt"));
    if finished(&dir, &hash) {
        return Outcome::Skipped;
    }
    // The program a row runs: this one, or SHOTCRETE_BATCH_RUNNER (a wrapper that sets up each run, say).
    let exe = std::env::var_os("SHOTCRETE_BATCH_RUNNER")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::current_exe().unwrap_or_else(|_| PathBuf::from("shotcrete")));
    let mut last = String::new();
    for _attempt in 0..2 {
        let mut command = std::process::Command::new(&exe);
        command.arg("run").arg(&row.scene).arg("--out").arg(&dir).arg("--quiet");
        command.arg("--threads").arg(threads.to_string());
        if require_reach {
            command.arg("--require-reach");
        }
        if let Some(seed) = row.seed {
            command.arg("--seed").arg(seed.to_string());
        }
        for o in &row.overrides {
            command.arg("--set").arg(o.to_string());
        }
        match command.output() {
            Ok(o) if o.status.success() => return Outcome::Ran,
            // Bad input, or a path out of reach under --require-reach: the same again on a second try.
            Ok(o) if matches!(o.status.code(), Some(2 | 4)) => {
                return record_failure(&dir, Outcome::Invalid(String::from_utf8_lossy(&o.stderr).trim().to_owned()));
            }
            Ok(o) => {
                last = format!("{}: {}", o.status, String::from_utf8_lossy(&o.stderr).trim());
            }
            Err(e) => last = format!("cannot start {}: {e}", exe.display()),
        }
    }
    record_failure(&dir, Outcome::Failed(last))
}

/// Leaves `failed.txt` in the row's folder (what `collect` reads), and returns the outcome.
fn record_failure(dir: &Path, outcome: Outcome) -> Outcome {
    let text = match &outcome {
        Outcome::Invalid(m) => format!("invalid\n{m}\n"),
        Outcome::Failed(m) => format!("failed\n{m}\n"),
        _ => return outcome,
    };
    let _ = std::fs::create_dir_all(dir);
    let _ = write_atomic(&dir.join("failed.txt"), text.as_bytes());
    outcome
}

/// `shotcrete batch`: runs the rows (all, or only `only`, 1-based), `jobs` at a time, each with `threads`
/// threads; then writes `DIR/batch.csv` (unless a single row was asked for). Returns whether every row ran
/// or was skipped.
pub fn batch(
    plan: &Path,
    scene: &Path,
    out: &Path,
    jobs: usize,
    threads: usize,
    only: Option<usize>,
    require_reach: bool,
) -> Result<bool, RunError> {
    let rows = read_plan(plan, scene)?;
    bevy_shotcrete::export::prepare_output_dir(out)?;
    let chosen: Vec<&PlanRow> = match only {
        Some(k) if k == 0 || k > rows.len() => {
            return Err(bad(plan, format!("--row {k}: the plan has rows 1 to {}", rows.len())));
        }
        Some(k) => vec![&rows[k - 1]],
        None => rows.iter().collect(),
    };
    let next = AtomicUsize::new(0);
    let outcomes: Mutex<Vec<(usize, Outcome)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs.clamp(1, chosen.len().max(1)) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(row) = chosen.get(k) else { break };
                    let outcome = run_row(row, out, threads, require_reach);
                    eprintln!("{}: {}", row.name, describe(&outcome));
                    outcomes.lock().unwrap_or_else(|e| e.into_inner()).push((k, outcome));
                }
            });
        }
    });
    let outcomes = outcomes.into_inner().unwrap_or_else(|e| e.into_inner());
    let bad_rows = outcomes.iter().filter(|(_, o)| matches!(o, Outcome::Invalid(_) | Outcome::Failed(_))).count();
    if only.is_none() {
        // In the order `collect` gives: by folder name (row-0001, row-0002, ... in plan order).
        let mut names: Vec<String> = rows.iter().map(|r| r.name.clone()).collect();
        names.sort();
        let table = table(&[out.to_owned()], Some(&names))?;
        write_atomic(&out.join("batch.csv"), table.as_bytes())?;
        eprintln!(
            "{} rows: {} run, {} skipped, {bad_rows} failed; table in {}",
            outcomes.len(),
            outcomes.iter().filter(|(_, o)| *o == Outcome::Ran).count(),
            outcomes.iter().filter(|(_, o)| *o == Outcome::Skipped).count(),
            out.join("batch.csv").display()
        );
    }
    Ok(bad_rows == 0)
}

fn describe(o: &Outcome) -> String {
    match o {
        Outcome::Ran => "ran".into(),
        Outcome::Skipped => "skipped (finished before, same scene and tool)".into(),
        Outcome::Invalid(m) => format!("invalid: {}", m.lines().next().unwrap_or_default()),
        Outcome::Failed(m) => format!("failed twice: {}", m.lines().next().unwrap_or_default()),
    }
}

/// One row of the table: the row's folder, its status and its report (if any).
struct Found {
    name: String,
    status: String,
    report: Option<RunReport>,
}

fn find_rows(dir: &Path, names: Option<&[String]>) -> Result<Vec<Found>, RunError> {
    let mut folders: Vec<String> = match names {
        Some(n) => n.to_vec(),
        None => std::fs::read_dir(dir)
            .map_err(|e| bad(dir, format!("cannot read the folder ({e})")))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| dir.join(n).join("report.json").exists() || dir.join(n).join("failed.txt").exists())
            .collect(),
    };
    if names.is_none() {
        folders.sort();
    }
    let mut found = Vec::new();
    for name in folders {
        let row = dir.join(&name);
        let report = std::fs::read_to_string(row.join("report.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<RunReport>(&t).ok());
        let failed = std::fs::read_to_string(row.join("failed.txt")).ok();
        let status = match (&report, &failed) {
            (_, Some(f)) => f.lines().next().unwrap_or("failed").to_owned(),
            (Some(r), None) if r.partial => "partial".into(),
            (Some(_), None) => "ok".into(),
            (None, None) => "missing".into(),
        };
        found.push(Found { name, status, report: if failed.is_some() { None } else { report } });
    }
    Ok(found)
}

/// The table of `dirs`' rows as CSV: `name`, `status`, one column per override path (first seen first),
/// `seed`, the report's headline figures, and per target its coverage and thickness figures.
pub fn table(dirs: &[PathBuf], names: Option<&[String]>) -> Result<String, RunError> {
    let mut found = Vec::new();
    for d in dirs {
        found.extend(find_rows(d, names)?);
    }
    let mut paths: Vec<String> = Vec::new();
    let mut targets: Vec<String> = Vec::new();
    let mut values: Vec<BTreeMap<String, String>> = Vec::new();
    for f in &found {
        let mut v = BTreeMap::new();
        if let Some(r) = &f.report {
            for o in &r.overrides {
                let (p, x) = o.split_once('=').unwrap_or((o, ""));
                if !paths.iter().any(|q| q == p) {
                    paths.push(p.to_owned());
                }
                v.insert(p.to_owned(), x.to_owned());
            }
            for t in &r.targets {
                if !targets.contains(&t.name) {
                    targets.push(t.name.clone());
                }
            }
        }
        values.push(v);
    }
    const FIGURES: [&str; 13] = [
        "seed",
        "sim_time_s",
        "wall_time_s",
        "realtime_factor",
        "emitted_kg",
        "deposited_kg",
        "on_target_kg",
        "rebound_kg",
        "overspray_kg",
        "fallout_kg",
        "on_machine_kg",
        "waste_share",
        "scene_hash",
    ];
    const PER_TARGET: [&str; 5] = ["coverage", "mean_thickness_m", "p5_thickness_m", "under_share", "top_up_volume_m3"];
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = vec!["name".into(), "status".into()];
    header.extend(paths.iter().cloned());
    header.extend(FIGURES.iter().map(|s| s.to_string()));
    for t in &targets {
        header.extend(PER_TARGET.iter().map(|c| format!("{t}.{c}")));
    }
    let csv_err = |e: csv::Error| RunError::Input(format!("cannot write the table: {e}"));
    w.write_record(&header).map_err(csv_err)?;
    for (f, v) in found.iter().zip(&values) {
        let mut row: Vec<String> = vec![f.name.clone(), f.status.clone()];
        row.extend(paths.iter().map(|p| v.get(p).cloned().unwrap_or_default()));
        match &f.report {
            Some(r) => {
                let x = &r.waste;
                row.push(r.seed.to_string());
                for n in [
                    r.sim_time_s,
                    r.wall_time_s,
                    r.realtime_factor,
                    r.emitted.mass_kg,
                    r.deposited_mass_kg,
                    x.on_target_kg,
                    x.rebound_kg,
                    x.overspray_kg,
                    x.fallout_kg,
                    x.on_machine_kg,
                    x.share_of_emitted,
                ] {
                    row.push(n.to_string());
                }
                row.push(r.scene_hash.clone().unwrap_or_default());
                for t in &targets {
                    match r.targets.iter().find(|u| &u.name == t) {
                        Some(u) => {
                            for n in
                                [u.coverage, u.mean_thickness_m, u.p5_thickness_m, u.under_share, u.top_up_volume_m3]
                            {
                                row.push(n.to_string());
                            }
                        }
                        None => row.extend(std::iter::repeat_n(String::new(), PER_TARGET.len())),
                    }
                }
            }
            None => row.extend(std::iter::repeat_n(String::new(), FIGURES.len() + PER_TARGET.len() * targets.len())),
        }
        w.write_record(&row).map_err(csv_err)?;
    }
    let bytes = w.into_inner().map_err(|e| RunError::Input(format!("cannot write the table: {e}")))?;
    Ok(String::from_utf8(bytes).expect("CSV of UTF-8 cells"))
}

/// `shotcrete collect DIR... [--out FILE]`: the table of finished outputs, into FILE (default: the one
/// folder's `batch.csv`).
pub fn collect(dirs: &[PathBuf], out: Option<&Path>) -> Result<(), RunError> {
    let file = match (out, dirs) {
        (Some(f), _) => f.to_owned(),
        (None, [one]) => one.join("batch.csv"),
        _ => {
            return Err(RunError::Input("collect: with several folders, say where the table goes (--out FILE)".into()));
        }
    };
    let table = table(dirs, None)?;
    if table.lines().count() <= 1 {
        let list: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
        return Err(RunError::Input(format!(
            "collect: no finished run (a folder with report.json) in {}",
            list.join(", ")
        )));
    }
    write_atomic(&file, table.as_bytes())?;
    eprintln!("{} rows into {}", table.lines().count() - 1, file.display());
    Ok(())
}
