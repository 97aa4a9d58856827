//! `shotcrete`: the command-line runner of the bevy_shotcrete simulation.
//!
//! - `shotcrete run [SCENE] [--out DIR]` simulates a scene headless and writes its results;
//! - `shotcrete bench [SCENE]` times a scene's simulation (release builds) without writing files;
//! - `shotcrete sweep [SCENE]` charts speed against accuracy over the method choices;
//! - `shotcrete compare OUT_A OUT_B` tabulates two runs' targets and waste side by side;
//! - `shotcrete check SCENE` loads and validates a scene (robots and meshes included) without simulating;
//! - `shotcrete edit [SCENE]` opens the interactive editor (feature `editor`: `--features editor`).
//!
//! Exit status: 0 on success, 2 for bad input (arguments or scene), 1 when results cannot be written,
//! 130 when Ctrl-C or SIGTERM stopped the run (its results so far are written, the report marked partial).

mod batch;
mod check;
mod compare;
#[cfg(feature = "editor")]
mod editor;
mod runner;
mod sweep;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// mimalloc rather than the system allocator: it backs its memory with transparent huge pages, and the
/// simulation's scattered reads over heightfields and particle records miss the TLB less. The price is
/// some resident memory (`docs/performance.md`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The top-level help's closing lines: examples, then the exit codes.
const TOP_HELP: &str = "Examples:\n  shotcrete run scenes/wall.ron --out out/wall\n  shotcrete check scenes/robot_wall.ron\n  \
shotcrete bench scenes/paper.ron --repeat 5\n\nEvery command: `shotcrete COMMAND --help`. Exit status: 0 success; 2 bad \
input (arguments, scene, robot or mesh files: the message names the file, line and column, or the field and its \
allowed range); 1 results could not be written; 130 interrupted by Ctrl-C or SIGTERM (the results so far are \
written, the report marked partial).";

/// The bundled default scene.
pub const DEFAULT_SCENE: &str = "scenes/wall.ron";

#[derive(Parser, Debug)]
#[command(
    name = "shotcrete",
    version,
    about = "Shotcrete process simulation: spray, rebound, deposition",
    after_help = TOP_HELP
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Values that override the scene's simulation settings.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct Overrides {
    /// Random seed (overrides simulation.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Simulated duration in seconds (overrides simulation.duration_s).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Time step in seconds (overrides simulation.dt_s).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Any scene field by its path, before --seed, --duration and --dt (repeatable):
    /// `--set nozzles[0].nozzle.speed_m_s.max=30`.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<bevy_shotcrete::scene::Override>,
    /// Threads of the simulation's task pool [default: one per core].
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=1024))]
    pub threads: Option<u16>,
    /// Refuse a robot path with targets out of reach (exit status 4) instead of warning and running it.
    #[arg(long)]
    pub require_reach: bool,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate a scene headless and write report.json, heightfields (.npy) and heat maps (.png).
    #[command(after_help = concat!(
        "Example:\n  shotcrete run scenes/wall.ron --out out/wall --duration 2\n\n",
        "Outputs: docs/outputs.md. Exit status: 0 success; 2 bad input; 1 results could not be written ",
        "(checked before simulating); 4 a robot path out of reach with --require-reach (nothing written); ",
        "130 interrupted (partial results written)."
    ))]
    Run {
        /// Scene file (RON).
        #[arg(default_value = DEFAULT_SCENE)]
        scene: PathBuf,
        /// Output folder [default: out/<scene name>].
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        overrides: Overrides,
        /// No progress bar.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Time a scene's simulation without writing files: prints the real-time factor of each repeat and
    /// the median (release builds).
    #[command(after_help = concat!(
        "Example:\n  shotcrete bench scenes/paper.ron --repeat 5\n\n",
        "The machine's speed drifts: compare two builds or settings alternated in one session, as a ratio ",
        "(docs/performance.md). Exit status: 0 success; 2 bad input."
    ))]
    Bench {
        #[arg(default_value = DEFAULT_SCENE)]
        scene: PathBuf,
        /// How many times to run it.
        #[arg(long, default_value_t = 3)]
        repeat: u32,
        /// After each run, run the scene's twin without its robots (their nozzles following the same
        /// paths) and print the ratio of the two real-time factors.
        #[arg(long)]
        twin: bool,
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Speed against accuracy: runs the scene over the method choices and writes sweep.csv, sweep.svg and
    /// sweep.png (release builds).
    #[command(after_help = concat!(
        "Example:\n  shotcrete sweep scenes/sweep.ron --out out/sweep --quick\n\n",
        "Exit status: 0 success; 2 bad input; 1 results could not be written."
    ))]
    Sweep {
        #[arg(default_value = "scenes/sweep.ron")]
        scene: PathBuf,
        #[arg(long, default_value = "out/sweep")]
        out: PathBuf,
        /// Fewer points and a lighter reference.
        #[arg(long)]
        quick: bool,
    },
    /// Check a scene without simulating: parses and validates it, loads its robots (URDF and meshes) and
    /// plans their paths, and prints what the run would hold: surfaces and cells, nozzles, particles to
    /// emit, estimated memory.
    #[command(after_help = concat!(
        "Example:\n  shotcrete check scenes/robot_wall.ron\n\n",
        "Exit status: 0 the scene is valid; 2 bad input (the message names the file, line and column, or ",
        "the field and its allowed range); 4 a robot path out of reach with --require-reach."
    ))]
    Check {
        scene: PathBuf,
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Run every row of a plan into its own folder and tabulate them (DIR/batch.csv). PLAN is a CSV file whose
    /// columns are --set paths (plus optional name, seed and scene columns), or a RON cartesian product.
    #[command(after_help = concat!(
        "Example:\n  shotcrete batch docs/study/plan.csv --out out/study --jobs 2\n\n",
        "A plan.csv:\n  name,nozzles[0].motion.Raster.pass_spacing_m,seed\n  narrow,0.2,1\n  wide,0.3,1\n\n",
        "Each row runs as `shotcrete run` in a child process (--threads 1 unless --threads is given) into DIR/<name> ",
        "(row-0001, ... without a name column); a row whose report.json is there with the same scene hash and ",
        "tool version is skipped; a row that crashes is tried once more. Exit status: 0 every row ran or was ",
        "skipped; 3 some rows failed (their folders hold failed.txt); 2 bad input."
    ))]
    Batch {
        plan: PathBuf,
        /// The folder of the rows' folders and batch.csv.
        #[arg(long, required_unless_present = "list")]
        out: Option<PathBuf>,
        /// Rows run at once.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=256))]
        jobs: u16,
        /// Threads per row.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=1024))]
        threads: u16,
        /// The scene of rows that name none (no scene column).
        #[arg(long, default_value = DEFAULT_SCENE)]
        scene: PathBuf,
        /// Run only this row (1-based) and write no table: for a cluster's workers (python/).
        #[arg(long)]
        row: Option<usize>,
        /// Pass --require-reach to every row: a row whose robot path leaves targets out of reach fails.
        #[arg(long)]
        require_reach: bool,
        /// Print the plan's row names, one a line, and run nothing.
        #[arg(long, conflicts_with = "row")]
        list: bool,
    },
    /// Rebuild the batch table from finished outputs: one row per folder holding report.json (or failed.txt).
    #[command(
        after_help = "Example:\n  shotcrete collect out/study\n\nExit status: 0 success; 2 no finished run found."
    )]
    Collect {
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Where the table goes [default: DIR/batch.csv for one folder].
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Compare two runs' results: per target the change in coverage, mean and p5 thickness and top-up
    /// volume, and the change in each kind of waste, as a table.
    #[command(after_help = concat!(
        "Example:\n  shotcrete run scenes/wall.ron --out out/a\n  shotcrete run scenes/wall.ron --out out/b --seed 2\n",
        "  shotcrete compare out/a out/b\n\n",
        "Targets are matched by name. Exit status: 0 success; 2 a folder holds no readable report.json."
    ))]
    Compare {
        /// The first run's output folder.
        a: PathBuf,
        /// The second run's output folder.
        b: PathBuf,
    },
    /// Open a scene in the interactive editor: a 3D view with live heat maps and panels to edit, run and
    /// save it.
    #[cfg(feature = "editor")]
    #[command(after_help = concat!(
        "Example:\n  shotcrete edit scenes/robot_wall.ron\n",
        "  xvfb-run -a -s \"-screen 0 1280x800x24\" shotcrete edit scenes/wall.ron --after 2 --screenshot wall.png\n\n",
        "Right mouse button orbits, middle button pans, the wheel zooms. Exit status: 0 success; 2 bad input; ",
        "1 no window or graphics adapter, or the screenshot could not be saved."
    ))]
    Edit {
        #[arg(default_value = DEFAULT_SCENE)]
        scene: PathBuf,
        /// Spray for `--after` seconds of simulated time, save a screenshot to this PNG file and exit.
        #[arg(long)]
        screenshot: Option<PathBuf>,
        /// Simulated seconds before the screenshot.
        #[arg(long, default_value_t = 1.0, requires = "screenshot")]
        after: f64,
    },
}

/// Sizes the simulation's task pool before any app is built (Bevy's task pool plugin keeps a pool that exists).
fn set_threads(threads: Option<u16>) {
    if let Some(n) = threads {
        bevy::tasks::ComputeTaskPool::get_or_init(|| {
            bevy::tasks::TaskPoolBuilder::new().num_threads(n as usize).thread_name("Compute Task Pool".into()).build()
        });
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Command::Run { overrides, .. } | Command::Bench { overrides, .. } | Command::Check { overrides, .. } =
        &cli.command
    {
        set_threads(overrides.threads);
    }
    let result = match cli.command {
        Command::Run { scene, out, overrides, quiet } => runner::run(&scene, out, &overrides, quiet),
        Command::Bench { scene, repeat, overrides, twin } => {
            runner::bench(&scene, repeat, &overrides, twin).map(|()| false)
        }
        Command::Check { scene, overrides } => check::check(&scene, &overrides).map(|()| false),
        Command::Compare { a, b } => compare::compare(&a, &b).map(|()| false),
        Command::Batch { plan, scene, list: true, .. } => batch::list(&plan, &scene).map(|()| false),
        Command::Batch { plan, out, jobs, threads, scene, row, require_reach, .. } => {
            let out = out.expect("clap requires --out without --list");
            match batch::batch(&plan, &scene, &out, jobs as usize, threads as usize, row, require_reach) {
                Ok(true) => Ok(false),
                Ok(false) => return ExitCode::from(3),
                Err(e) => Err(e),
            }
        }
        Command::Collect { dirs, out } => batch::collect(&dirs, out.as_deref()).map(|()| false),
        Command::Sweep { scene, out, quick } => sweep::sweep(&scene, &out, quick).map(|_| false),
        #[cfg(feature = "editor")]
        Command::Edit { scene, screenshot, after } => editor::edit(&scene, screenshot, after).map(|()| false),
    };
    match result {
        Ok(false) => ExitCode::SUCCESS,
        Ok(true) => ExitCode::from(runner::EXIT_INTERRUPTED),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
