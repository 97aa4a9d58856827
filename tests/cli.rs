//! The `shotcrete` command end to end: outputs, their formats, and errors with their exit codes.

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "../plugins/bevy_shotcrete_robot/tests/robots/data.rs"]
mod data;
use data::robot_data;

fn shotcrete() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_shotcrete"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("shotcrete-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn read_npy(path: &Path) -> (Vec<usize>, Vec<f32>) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
    let n = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = std::str::from_utf8(&b[10..10 + n]).unwrap();
    let shape = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
    let shape: Vec<usize> =
        shape.split(',').filter(|s| !s.trim().is_empty()).map(|s| s.trim().parse().unwrap()).collect();
    let data = b[10 + n..].chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    (shape, data)
}

#[test]
fn run_writes_a_report_heightfields_and_heat_maps() {
    let out = temp_dir("run");
    let status = shotcrete()
        .args(["run", "scenes/wall.ron", "--duration", "0.3", "--seed", "5", "--quiet", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    for key in [
        "seed",
        "dt_s",
        "sim_time_s",
        "wall_time_s",
        "realtime_factor",
        "held_back_particles",
        "airborne_mass_kg",
        "escaped_mass_kg",
        "rebound_events",
    ] {
        assert!(report.get(key).is_some(), "report lacks {key}");
    }
    assert_eq!(report["seed"], 5);
    // The whole process (load, simulate, write the other files) takes longer than its steps alone.
    let (steps_s, process_s) = (report["wall_time_s"].as_f64().unwrap(), report["process_time_s"].as_f64().unwrap());
    assert!(process_s > steps_s && process_s < 60.0, "process {process_s} s, steps {steps_s} s");
    assert!((report["sim_time_s"].as_f64().unwrap() - 0.3).abs() < 1e-9);
    let emitted = report["emitted"]["mass_kg"].as_f64().unwrap();
    assert!(report["emitted"]["particles"].as_u64().unwrap() == 30_000);
    let surfaces = report["surfaces"].as_array().unwrap();
    let mut deposited = 0.0;
    for s in surfaces {
        let name = s["name"].as_str().unwrap();
        let [nu, nv] = [s["grid"][0].as_u64().unwrap() as usize, s["grid"][1].as_u64().unwrap() as usize];
        let (shape, data) = read_npy(&out.join(s["heightfield"].as_str().unwrap()));
        assert_eq!(shape, vec![nv, nu], "{name}");
        let cell = s["cell_size_m"][0].as_f64().unwrap() * s["cell_size_m"][1].as_f64().unwrap();
        let volume: f64 = data.iter().map(|&h| h as f64).sum::<f64>() * cell;
        // float32 storage: the volume agrees with the deposited mass to single precision.
        let mass = s["deposited_mass_kg"].as_f64().unwrap();
        assert!((volume * 2300.0 - mass).abs() <= 1e-5 * mass.max(1e-9), "{name}: {volume} m^3 vs {mass} kg");
        let max = data.iter().copied().fold(0.0f32, f32::max) as f64;
        assert!((max - s["max_thickness_m"].as_f64().unwrap()).abs() <= 1e-6 * max.max(1e-12));
        deposited += mass;
        let heat = image::open(out.join(s["heat_map"].as_str().unwrap())).unwrap();
        assert!(heat.width() as usize >= nu && heat.height() as usize >= nv);
        let hits = image::open(out.join(s["hit_counts"].as_str().unwrap())).unwrap().into_luma16();
        assert_eq!((hits.width() as usize, hits.height() as usize), (nu, nv));
        let total: u64 = hits.pixels().map(|p| p.0[0] as u64).sum();
        assert_eq!(total, s["deposited_particles"].as_u64().unwrap(), "{name}: hit counts");
    }
    let balance = emitted
        - deposited
        - report["airborne_mass_kg"].as_f64().unwrap()
        - report["escaped_mass_kg"].as_f64().unwrap();
    assert!(balance.abs() < 1e-9 * emitted);
    let leftovers: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| {
            let n = e.unwrap().file_name().to_string_lossy().into_owned();
            n.ends_with(".tmp").then_some(n)
        })
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_same_seed_gives_the_same_report_and_files() {
    let strip = |mut v: serde_json::Value| {
        v.as_object_mut().unwrap().remove("wall_time_s");
        v.as_object_mut().unwrap().remove("realtime_factor");
        v.as_object_mut().unwrap().remove("process_time_s");
        v
    };
    let mut reports = Vec::new();
    let mut npys = Vec::new();
    for k in 0..2 {
        let out = temp_dir(&format!("det{k}"));
        let ok = shotcrete()
            .args(["run", "scenes/tunnel.ron", "--duration", "0.2", "--quiet", "--out"])
            .arg(&out)
            .status()
            .unwrap();
        assert!(ok.success());
        reports.push(strip(serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap()));
        npys.push(std::fs::read(out.join("lining.npy")).unwrap());
        let _ = std::fs::remove_dir_all(&out);
    }
    assert_eq!(reports[0], reports[1]);
    assert!(npys[0] == npys[1]);
}

#[test]
fn bad_scenes_exit_2_with_the_reason() {
    let dir = temp_dir("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.ron");
    std::fs::write(&bad, "Scene(simulation: (dt_s: -1.0))").unwrap();
    let out = shotcrete().arg("run").arg(&bad).arg("--out").arg(dir.join("o")).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("simulation.dt_s") && err.contains("--dt"), "{err}");
    assert!(!dir.join("o").exists(), "no output folder for a scene that did not load");

    let out = shotcrete().args(["run", "scenes/no-such-scene.ron"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-scene.ron"));

    let out = shotcrete().args(["run", "scenes/wall.ron", "--dt", "0.5", "--quiet"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("simulation.dt_s (or --dt): 0.5 is outside"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unwritable_output_folder_fails_before_the_simulation() {
    let dir = temp_dir("unwritable");
    std::fs::create_dir_all(&dir).unwrap();
    // A file where the output folder should be.
    let blocker = dir.join("file");
    std::fs::write(&blocker, "x").unwrap();
    let out =
        shotcrete().args(["run", "scenes/wall.ron", "--quiet", "--out"]).arg(blocker.join("out")).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot write"), "{}", String::from_utf8_lossy(&out.stderr));
    // Nothing was simulated: the run stopped before the progress of any step was reported.
    assert!(!String::from_utf8_lossy(&out.stderr).contains("simulated"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_interrupted_run_writes_a_consistent_partial_report() {
    let out = temp_dir("interrupt");
    // The default scene takes seconds in a debug build: stop it part-way with SIGTERM.
    let mut child = shotcrete()
        .args(["run", "scenes/wall.ron", "--duration", "600", "--quiet", "--out"])
        .arg(&out)
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // bash's builtin kill: no procps package needed.
    let killed = Command::new("bash").args(["-c", &format!("kill -TERM {}", child.id())]).status().unwrap();
    assert!(killed.success());
    let status = child.wait().unwrap();
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(status.code(), Some(130), "interrupted runs exit 130");
    assert_eq!(report["partial"], true);
    let sim = report["sim_time_s"].as_f64().unwrap();
    assert!(sim > 0.0 && sim < 600.0, "{sim}");
    assert!((report["steps"].as_f64().unwrap() * 0.001 - sim).abs() < 1e-6, "whole steps only");
    let emitted = report["emitted"]["mass_kg"].as_f64().unwrap();
    assert!(report["mass_balance_residual_kg"].as_f64().unwrap().abs() <= 1e-9 * emitted);
    for s in report["surfaces"].as_array().unwrap() {
        assert!(out.join(s["heightfield"].as_str().unwrap()).exists());
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_robot_scene_runs_and_reports_exposure_per_link() {
    let out = temp_dir("robot");
    let status = shotcrete()
        .args(["run", "scenes/robot_wall.ron", "--duration", "0.5", "--quiet", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let links: Vec<&str> =
        report["robot_exposure"].as_array().unwrap().iter().map(|e| e["name"].as_str().unwrap()).collect();
    assert_eq!(links.len(), 8, "every link of the arm: {links:?}");
    assert!(links.contains(&"tool0") && links.contains(&"base_link"));
    for key in ["impacts", "rebounds", "adhered_mass_kg", "struck_mass_kg", "impact_energy_j"] {
        assert!(report["robot_exposure"][0].get(key).is_some(), "robot_exposure lacks {key}");
    }
    assert_eq!(report["robots"][0]["unreachable"].as_array().unwrap().len(), 0);
    assert_eq!(report["obstacles"][0]["name"], "pedestal");
}

#[test]
fn a_broken_robot_is_a_clear_error_with_exit_status_2() {
    let dir = temp_dir("badrobot");
    std::fs::create_dir_all(&dir).unwrap();
    let scene = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/robot_wall.ron"))
        .unwrap()
        .replace("../assets/robots/arm6/arm6.urdf", "arm.urdf");
    std::fs::write(dir.join("scene.ron"), scene).unwrap();
    // The arm with its elbow's parent link misspelt.
    let urdf = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/robots/arm6/arm6.urdf"))
        .unwrap()
        .replace("<parent link=\"upper_arm_link\"/>", "<parent link=\"upper_arm\"/>");
    std::fs::write(dir.join("arm.urdf"), urdf).unwrap();
    let out = shotcrete().arg("run").arg(dir.join("scene.ron")).arg("--out").arg(dir.join("out")).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("arm.urdf")
            && stderr.contains("joint \"elbow_joint\": parent link \"upper_arm\" is not defined"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"));
    assert!(!dir.join("out/report.json").exists(), "no results for a scene that did not load");
}

#[test]
fn bench_goes_on_when_its_reader_goes_away() {
    // Standard output closed before the first figure is written, as `shotcrete bench | head -1` does it
    // after one line: the rest of the run must not panic on the broken pipe.
    let mut child = shotcrete()
        .args(["bench", "scenes/wall.ron", "--duration", "0.05", "--repeat", "2"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn check_describes_a_valid_scene_without_simulating_it() {
    let out = shotcrete().args(["check", "scenes/robot_wall.ron"]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("valid"), "{stdout}");
    // The wall: 3 m x 2.5 m at 1 cm is 300 x 250 cells; the nozzle emits 50 000 particles/s for 11.6 s.
    let wall = stdout.lines().find(|l| l.trim_start().starts_with("wall:")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(wall.contains("300 x 250 cells"), "{wall}");
    assert!(stdout.contains("up to 580000"), "{stdout}");
    assert!(stdout.contains("robot arm"), "{stdout}");
    assert!(stdout.contains("estimated memory"), "{stdout}");
    // Nothing was simulated, so nothing was written.
    assert!(!stdout.contains("simulated"), "{stdout}");
}

#[test]
fn check_refuses_a_bad_scene_with_exit_status_2() {
    let dir = temp_dir("check");
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.ron");
    let wall = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/wall.ron")).unwrap();
    std::fs::write(&bad, wall.replace("spread_deg: 12.0", "spread_deg: 190.0")).unwrap();
    let out = shotcrete().arg("check").arg(&bad).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("spread_deg"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_command_explains_itself_with_an_example_and_its_exit_codes() {
    for command in ["", "run", "bench", "sweep", "check"] {
        let out = shotcrete().args([command, "--help"].into_iter().filter(|a| !a.is_empty())).output().unwrap();
        let help = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{command}");
        assert!(help.contains("Example") && help.contains("Exit status"), "{command} --help:\n{help}");
    }
}

#[test]
fn compare_tabulates_two_runs_and_refuses_a_folder_without_a_report() {
    let (a, b) = (temp_dir("compare-a"), temp_dir("compare-b"));
    // The second run sprays for twice as long: more on the target.
    for (dir, seed, duration) in [(&a, "1", "1.0"), (&b, "2", "2.0")] {
        let status = shotcrete()
            .args(["run", "scenes/wall.ron", "--quiet", "--seed", seed, "--duration", duration, "--out"])
            .arg(dir)
            .status()
            .unwrap();
        assert!(status.success());
    }
    let out = shotcrete().arg("compare").arg(&a).arg(&b).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8(out.stdout).unwrap();
    let report = |d: &PathBuf| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join("report.json")).unwrap()).unwrap()
    };
    let (ra, rb) = (report(&a), report(&b));
    let mean = |r: &serde_json::Value| r["targets"][0]["mean_thickness_m"].as_f64().unwrap() * 1000.0;
    let row = table.lines().find(|l| l.starts_with("rastered: mean thickness")).unwrap_or_else(|| panic!("{table}"));
    let cells: Vec<&str> = row.split("  ").map(str::trim).filter(|c| !c.is_empty()).collect();
    assert_eq!(cells[1], format!("{:.2} mm", mean(&ra)), "{row}");
    assert_eq!(cells[2], format!("{:.2} mm", mean(&rb)), "{row}");
    assert_eq!(cells[3], format!("{:+.2} mm", mean(&rb) - mean(&ra)), "{row}");
    assert!(mean(&rb) > mean(&ra));
    let total = |r: &serde_json::Value| r["waste"]["total_kg"].as_f64().unwrap();
    let waste = table.lines().find(|l| l.starts_with("waste: total")).unwrap();
    assert!(waste.contains(&format!("{:+.3} kg", total(&rb) - total(&ra))), "{waste}");
    let missing = temp_dir("compare-missing");
    let out = shotcrete().arg("compare").arg(&a).arg(&missing).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("report.json") && err.contains("compare-missing"), "{err}");
    for d in [a, b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn set_overrides_any_field_and_the_report_records_it() {
    let report = |args: &[&str], name: &str| -> serde_json::Value {
        let out = temp_dir(name);
        let status = shotcrete()
            .args(["run", "scenes/wall.ron", "--quiet", "--duration", "0.2"])
            .args(args)
            .arg("--out")
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success(), "{args:?}");
        let r = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        r
    };
    let plain = report(&[], "set-plain");
    let again = report(&[], "set-again");
    let slower = report(&["--set", "nozzles[0].nozzle.rate_per_s=20000"], "set-rate");
    assert_eq!(plain["schema_version"], 3);
    assert_eq!(plain["tool_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(plain["scene_hash"], again["scene_hash"], "the same input, the same hash");
    assert_ne!(plain["scene_hash"], slower["scene_hash"]);
    assert_eq!(slower["overrides"], serde_json::json!(["nozzles[0].nozzle.rate_per_s=20000"]));
    // 0.2 s at 20000 particles/s instead of 100000.
    assert_eq!(slower["emitted"]["particles"].as_u64().unwrap() * 5, plain["emitted"]["particles"].as_u64().unwrap());
    // A wrong path: the nearest valid one, exit status 2, no output.
    for (set, expected) in [
        ("nozzles[0].nozzle.sped_m_s.max=30", "the nearest valid path is nozzles[0].nozzle.speed_m_s"),
        ("nozzles[2].nozzle.rate_per_s=1", "indices 0 to 0"),
        ("simulation.dt_s=0.5", "simulation.dt_s"),
    ] {
        let out = shotcrete().args(["check", "scenes/wall.ron", "--set", set]).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{set}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expected), "{set}: {err}");
    }
}

/// The cluster route (`python/`): its pytest test starts a Dask scheduler and two workers on 127.0.0.1 and runs
/// a plan with this binary. Skipped where Python lacks dask and pytest, unless SHOTCRETE_PYTHON_TESTS=required.
#[test]
fn a_plan_runs_on_a_dask_cluster_like_a_local_batch() {
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let required = std::env::var("SHOTCRETE_PYTHON_TESTS").is_ok_and(|v| v == "required");
    let probe = Command::new(&python).args(["-c", "import distributed, pytest"]).output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        assert!(!required, "{python} with dask[distributed] and pytest is needed: {probe:?}");
        eprintln!("skipped: {python} with dask[distributed] and pytest not found");
        return;
    }
    let out = Command::new(&python)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "python/tests"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("SHOTCRETE_BIN", env!("CARGO_BIN_EXE_shotcrete"))
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(text.contains("1 passed") && !text.contains("skipped"), "{text}");
}

#[test]
fn batch_runs_a_plan_skips_finished_rows_and_collect_rebuilds_the_table() {
    let dir = temp_dir("batch");
    std::fs::create_dir_all(&dir).unwrap();
    let plan = dir.join("plan.csv");
    std::fs::write(
        &plan,
        "name,seed,simulation.duration_s,nozzles[0].motion.Raster.pass_spacing_m\nnarrow,1,0.3,0.2\nwide,1,0.3,0.3\nbad,1,0.3,-1\n",
    )
    .unwrap();
    let out = dir.join("out");
    let run = || shotcrete().arg("batch").arg(&plan).arg("--out").arg(&out).args(["--jobs", "2"]).output().unwrap();
    let first = run();
    // The negative spacing is refused: that row fails (exit status 3), the others run.
    assert_eq!(first.status.code(), Some(3), "{}", String::from_utf8_lossy(&first.stderr));
    let csv = std::fs::read_to_string(out.join("batch.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(
        lines[0].starts_with("name,status,simulation.duration_s,nozzles[0].motion.Raster.pass_spacing_m,seed,"),
        "{}",
        lines[0]
    );
    assert!(lines[0].contains("rastered.coverage"), "{}", lines[0]);
    // Rows by folder name, as `collect` lists them.
    assert!(lines[2].starts_with("narrow,ok,0.3,0.2,1,") && lines[3].starts_with("wide,ok,0.3,0.3,1,"), "{csv}");
    assert!(lines[1].starts_with("bad,invalid,"), "{csv}");
    assert!(std::fs::read_to_string(out.join("bad/failed.txt")).unwrap().contains("pass_spacing_m"));
    // The rows' reports are those of single runs with the same overrides.
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("narrow/report.json")).unwrap()).unwrap();
    assert_eq!(
        report["overrides"],
        serde_json::json!(["simulation.duration_s=0.3", "nozzles[0].motion.Raster.pass_spacing_m=0.2"])
    );
    // Again: the finished rows are skipped.
    let second = run();
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("narrow: skipped") && err.contains("wide: skipped"), "{err}");
    // collect rebuilds the same table from the folders.
    let copy = dir.join("again.csv");
    let status = shotcrete().arg("collect").arg(&out).arg("--out").arg(&copy).status().unwrap();
    assert!(status.success());
    assert_eq!(std::fs::read_to_string(&copy).unwrap(), std::fs::read_to_string(out.join("batch.csv")).unwrap());
    let listed = shotcrete().arg("batch").arg(&plan).arg("--list").output().unwrap();
    assert_eq!(String::from_utf8_lossy(&listed.stdout), "narrow\nwide\nbad\n");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn one_thread_or_two_give_the_same_bits() {
    let run = |threads: &str| {
        let out = temp_dir(&format!("threads-{threads}"));
        let status = shotcrete()
            .args(["run", "scenes/paper.ron", "--quiet", "--duration", "0.5", "--threads", threads, "--out"])
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success());
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "npy"))
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
            .collect();
        files.sort();
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        (files, report)
    };
    let (one, r1) = run("1");
    let (two, r2) = run("2");
    assert!(!one.is_empty());
    assert_eq!(one, two, "heightfields differ between 1 and 2 threads");
    for key in ["emitted", "waste", "targets", "surfaces", "scene_hash", "rebound_events"] {
        assert_eq!(r1[key], r2[key], "{key}");
    }
}

#[test]
fn a_product_plan_makes_every_combination_and_a_crashed_row_is_tried_once_more() {
    let dir = temp_dir("product");
    std::fs::create_dir_all(&dir).unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/wall.ron");
    let plan = dir.join("plan.ron");
    std::fs::write(
        &plan,
        format!(
            "(scene: {:?}, product: [(\"simulation.duration_s\", [\"0.1\", \"0.2\"]), (\"nozzles[0].nozzle.rate_per_s\", [\"20000\", \"40000\"])], seeds: [3])",
            scene.display().to_string()
        ),
    )
    .unwrap();
    // A runner that crashes on its first call for each row and runs the real binary on the second.
    let runner = dir.join("flaky.sh");
    std::fs::write(
        &runner,
        format!(
            "#!/bin/sh\nfor a in \"$@\"; do case \"$prev\" in --out) out=\"$a\";; esac; prev=\"$a\"; done\n\
             mark=\"$out.first\"\nif [ ! -e \"$mark\" ]; then mkdir -p \"$(dirname \"$mark\")\"; touch \"$mark\"; kill -SEGV $$; fi\n\
             exec {:?} \"$@\"\n",
            env!("CARGO_BIN_EXE_shotcrete")
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&runner, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = dir.join("out");
    let done = shotcrete()
        .arg("batch")
        .arg(&plan)
        .arg("--out")
        .arg(&out)
        .env("SHOTCRETE_BATCH_RUNNER", &runner)
        .output()
        .unwrap();
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    let table = std::fs::read_to_string(out.join("batch.csv")).unwrap();
    let rows: Vec<&str> = table.lines().skip(1).collect();
    // 2 x 2 combinations, the last path varying fastest, every row run after its crash.
    let expected = [("0.1", "20000"), ("0.1", "40000"), ("0.2", "20000"), ("0.2", "40000")];
    assert_eq!(rows.len(), 4, "{table}");
    for (k, (row, (d, r))) in rows.iter().zip(expected).enumerate() {
        assert!(row.starts_with(&format!("row-{:04},ok,{d},{r},3,", k + 1)), "{row}");
        assert!(out.join(format!("row-{:04}.first", k + 1)).exists(), "row {} did not crash first", k + 1);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A scene with a UR10 facing a wall, its URDF at `urdf`.
fn ur10_scene(urdf: &Path) -> String {
    let text = std::fs::read_to_string("scenes/robot_wall.ron").unwrap();
    let start = text.find("robots: [").unwrap();
    let end = text.find("obstacles: [").unwrap();
    let robot = format!(
        r#"robots: [(name: "arm", urdf: "{}", base: (translation: (0.0, 0.6, 1.2), rotation_deg: (0.0, 90.0, 0.0)),
        material: "steel", tool: Some((nozzle: "nozzle", link: "tool0", xyz: (0.0, 0.0, 0.1))),
        path: Raster((surface: "wall", u_m: (1.3, 1.7), v_m: (0.5, 0.9), standoff_m: 0.5, spacing: Overlap(0.5), speed_m_s: 0.5)))],
    "#,
        urdf.display()
    );
    format!("{}{robot}{}", &text[..start], &text[end..])
}

#[test]
fn a_published_urdf_runs_and_its_broken_variants_exit_2_with_their_message() {
    let Some(data) = robot_data() else { return };
    let urdf = data.join("ur_description/urdf/ur10_robot.urdf");
    let dir = temp_dir("published");
    std::fs::create_dir_all(&dir).unwrap();
    // As published: checked, then run briefly; the trajectory files come out.
    std::fs::write(dir.join("ur10.ron"), ur10_scene(&urdf)).unwrap();
    let out = dir.join("out");
    let o = shotcrete()
        .arg("run")
        .arg(dir.join("ur10.ron"))
        .args(["--duration", "0.3", "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("arm_trajectory.csv")).unwrap();
    assert!(
        csv.starts_with(
            "time_s,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\n"
        ),
        "{csv}"
    );
    let ros: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("arm_trajectory.json")).unwrap()).unwrap();
    assert_eq!(ros["joint_names"].as_array().unwrap().len(), 6);
    assert_eq!(ros["points"].as_array().unwrap().len(), csv.lines().count() - 1);
    assert!(ros["points"][1]["time_from_start"]["nanosec"].as_u64().unwrap() > 0);
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["robots"][0]["trajectory_csv"], "arm_trajectory.csv");
    // Broken copies beside their meshes (`package://` resolved to the installed files).
    let mesh_dir = data.join("ur_description/meshes/ur10/collision");
    let text = std::fs::read_to_string(&urdf).unwrap().replace(
        "package://example-robot-data/robots/ur_description/meshes/ur10/collision/",
        &format!("{}/", mesh_dir.display()),
    );
    std::fs::write(dir.join("lfs.stl"), "version https://git-lfs.github.com/spec/v1\noid sha256:1\nsize 9\n").unwrap();
    let limit = text.find("<limit").unwrap();
    let velocity = limit + text[limit..].find("velocity=").unwrap();
    let velocity_end = velocity + text[velocity..][10..].find('"').unwrap() + 11;
    let variants: Vec<(&str, String, &str)> = vec![
        ("missing_mesh", text.replacen("forearm.stl", "no_forearm.stl", 1), "no_forearm.stl\" not found"),
        (
            "unknown_link",
            text.replacen("<child link=\"forearm_link\"/>", "<child link=\"fore_arm\"/>", 1),
            "child link \"fore_arm\" is not defined",
        ),
        ("no_velocity", format!("{}{}", &text[..velocity], &text[velocity_end..]), "has no velocity"),
        (
            "lfs_pointer",
            text.replacen(
                &format!("{}/forearm.stl", mesh_dir.display()),
                &dir.join("lfs.stl").display().to_string(),
                1,
            ),
            "Git LFS pointer",
        ),
        ("xacro", text.replacen("<link ", "<xacro:arg name=\"prefix\" default=\"\"/>\n<link ", 1), "is a xacro file"),
    ];
    for (name, urdf_text, message) in variants {
        let file = dir.join(format!("{name}.urdf"));
        std::fs::write(&file, urdf_text).unwrap();
        let scene = dir.join(format!("{name}.ron"));
        std::fs::write(&scene, ur10_scene(&file)).unwrap();
        let o = shotcrete().arg("check").arg(&scene).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{name}: {stderr}");
        assert!(stderr.contains(message) && stderr.contains(&format!("{name}.urdf")), "{name}: {stderr}");
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    }
}

#[test]
fn an_unreachable_path_warns_even_when_quiet_and_is_an_error_with_require_reach() {
    let out = temp_dir("reach");
    // The arm 2 m further from the wall than its reach.
    let far = ["--set", "robots[0].base.translation=[0.0, 0.8, 3.35]", "--duration", "0.05"];
    let o =
        shotcrete().args(["run", "scenes/robot_wall.ron", "--quiet", "--out"]).arg(&out).args(far).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success() && stderr.contains("warning: robot \"arm\"") && stderr.contains("out of reach"),
        "{stderr}"
    );
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert!(report["robots"][0]["max_position_error_m"].as_f64().unwrap() > 1.0, "the worst error covers every target");
    let out = temp_dir("reach_required");
    let o = shotcrete()
        .args(["run", "scenes/robot_wall.ron", "--quiet", "--require-reach", "--out"])
        .arg(&out)
        .args(far)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("out of reach") && !out.join("report.json").exists(), "{stderr}");
    let o = shotcrete().args(["check", "scenes/robot_wall.ron", "--require-reach"]).output().unwrap();
    assert!(o.status.success(), "the bundled path is in reach: {}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bench_runs_a_robot_scene_beside_its_twin_without_robots() {
    let o = shotcrete()
        .args(["bench", "scenes/robot_wall.ron", "--repeat", "1", "--twin", "--duration", "0.2"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ratio: f64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("median ratio to the twin without robots: "))
        .unwrap_or_else(|| panic!("{stdout}"))
        .parse()
        .unwrap();
    assert!(ratio > 0.0 && ratio.is_finite(), "{stdout}");
    assert!(stdout.contains("twin 1: without robots 0.200 s"), "{stdout}");
    let o = shotcrete().args(["bench", "scenes/wall.ron", "--twin", "--duration", "0.1"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("it has none"));
}
