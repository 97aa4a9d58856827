//! Where the published robot descriptions are: the `robots` folder of the `example-robot-data` package
//! (PyPI), found through `SHOTCRETE_ROBOT_DATA` or Python's site-packages. Shared by the robot crate's
//! tests and the command-line tests.

use std::path::PathBuf;

/// The `robots` folder of the installed `example-robot-data`, or `None` (after saying why) when absent
/// and not required.
pub fn robot_data() -> Option<PathBuf> {
    let from_env = std::env::var_os("SHOTCRETE_ROBOT_DATA").filter(|s| !s.is_empty()).map(PathBuf::from);
    // The interpreter's site-packages, then the user's (where pip installs without write access).
    let found = from_env.or_else(|| {
        let out = std::process::Command::new("python3")
            .args([
                "-c",
                "import site, sysconfig; print(sysconfig.get_paths()['purelib']); print(site.getusersitepackages())",
            ])
            .output()
            .ok()?;
        String::from_utf8(out.stdout)
            .ok()?
            .lines()
            .map(|site| PathBuf::from(site.trim()).join("cmeel.prefix/share/example-robot-data/robots"))
            .find(|p| p.join("ur_description").is_dir())
    });
    match found {
        Some(p) if p.join("ur_description").is_dir() => Some(p),
        _ if std::env::var("SHOTCRETE_REAL_ROBOTS").as_deref() == Ok("required") => {
            panic!(
                "SHOTCRETE_REAL_ROBOTS=required but example-robot-data is not installed (pip install example-robot-data)"
            )
        }
        _ => {
            eprintln!("skipped: example-robot-data not installed (pip install example-robot-data)");
            None
        }
    }
}
