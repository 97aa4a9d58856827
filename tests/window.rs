//! One real window: `shotcrete edit scenes/wall.ron` under Xvfb with a software Vulkan renderer sprays,
//! takes a screenshot and exits; the screenshot must show the wall's heat map and the panels.
//!
//! Needs `xvfb-run` (Debian's `xvfb`) and a Vulkan driver (`mesa-vulkan-drivers`); `.ci/run` installs them
//! and sets `SHOTCRETE_WINDOW_TEST=required`, which makes their absence a failure. Elsewhere the test says
//! it was skipped.

use std::process::Command;

#[test]
fn the_editor_window_shows_the_heat_map_and_the_panels() {
    let required = std::env::var("SHOTCRETE_WINDOW_TEST").is_ok_and(|v| v == "required");
    let have_xvfb = Command::new("sh").args(["-c", "command -v xvfb-run"]).output().is_ok_and(|o| o.status.success());
    if !have_xvfb {
        assert!(!required, "xvfb-run is missing (apt-get install xvfb mesa-vulkan-drivers)");
        eprintln!("skipped: no xvfb-run on this machine");
        return;
    }
    let shot = std::env::temp_dir().join(format!("shotcrete-window-{}.png", std::process::id()));
    let _ = std::fs::remove_file(&shot);
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x800x24"])
        .arg(env!("CARGO_BIN_EXE_shotcrete"))
        .args(["edit", "scenes/wall.ron", "--after", "2.0", "--screenshot"])
        .arg(&shot)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        // Software Vulkan compiles its pipelines over the first frames: 250 frames leave room to spare.
        .env("SHOTCRETE_SCREENSHOT_MIN_FRAMES", "250")
        .output()
        .unwrap();
    assert!(out.status.success(), "edit failed: {}\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    let img = image::open(&shot).unwrap_or_else(|e| panic!("{}: {e}", shot.display())).to_rgb8();
    let _ = std::fs::remove_file(&shot);
    assert_eq!((img.width(), img.height()), (1280, 800));
    let background = [20u8, 23, 28]; // the clear colour, sRGB 0.08, 0.09, 0.11
    let near = |a: [u8; 3], b: [u8; 3]| a.iter().zip(b).all(|(x, y)| (*x as i32 - y as i32).abs() <= 6);
    // The 3D view between the panels: the wall fills its middle with the heat map's colours.
    let (x0, x1, y0, y1) = (420, 860, 200, 600);
    let mut colours = std::collections::HashSet::new();
    let mut scene_pixels = 0;
    for y in (y0..y1).step_by(4) {
        for x in (x0..x1).step_by(4) {
            let p = img.get_pixel(x, y).0;
            if !near(p, background) {
                scene_pixels += 1;
                colours.insert([p[0] / 8, p[1] / 8, p[2] / 8]);
            }
        }
    }
    let total = ((x1 - x0) / 4 * (y1 - y0) / 4) as f64;
    eprintln!("view: {:.0} % drawn, {} colours", 100.0 * scene_pixels as f64 / total, colours.len());
    assert!(scene_pixels as f64 > 0.3 * total, "the view is mostly background");
    // Viridis runs from dark purple through teal to yellow: the layer's spots give several hues.
    let viridis_like = colours.iter().filter(|c| c[2] > c[0] && c[1] > 4).count();
    assert!(colours.len() >= 6 && viridis_like >= 3, "no heat map: {colours:?}");
    // The panels (egui's dark grey) at both sides, the left one with text (lighter pixels) on it.
    for (xa, xb, text) in [(10, 250, 20), (1110, 1270, 0)] {
        let mut grey = 0;
        let mut light = 0;
        for y in (100..700).step_by(5) {
            for x in (xa..xb).step_by(5) {
                let p = img.get_pixel(x, y).0;
                let spread = p.iter().max().unwrap() - p.iter().min().unwrap();
                if spread < 8 && (20..=70).contains(&p[0]) {
                    grey += 1;
                }
                if p[0] > 150 && spread < 40 {
                    light += 1;
                }
            }
        }
        assert!(grey > 1500 && light >= text, "panel at x {xa}-{xb}: {grey} grey, {light} text pixels");
    }
}
