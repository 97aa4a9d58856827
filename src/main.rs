//! `shotcrete`: the command-line runner of the bevy_shotcrete simulation.
//!
//! - `shotcrete run [SCENE] [--out DIR]` simulates a scene headless and writes its results;
//! - `shotcrete bench [SCENE]` times a scene's simulation (release builds) without writing files;
//! - `shotcrete sweep [SCENE]` charts speed against accuracy over the method choices;
//! - `shotcrete edit [SCENE]` opens the interactive editor (feature `editor`, on by default).
//!
//! Exit status: 0 on success, 2 for bad input (arguments or scene), 1 when results cannot be written,
//! 130 when Ctrl-C or SIGTERM stopped the run (its results so far are written, the report marked partial).

#[cfg(feature = "editor")]
mod editor;
mod heap;
mod runner;
mod sweep;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// mimalloc rather than the system allocator: it backs its memory with transparent huge pages, and the
/// simulation's random reads over heightfields, particle records and calendars miss the TLB far less
/// (`paper.ron` 3 % faster, 9 % slower with `MIMALLOC_ALLOW_THP=0`). The price is resident memory: the
/// 10-million-particle run peaks at 40-42 MB against 19 MB with the system allocator.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The bundled default scene.
pub const DEFAULT_SCENE: &str = "scenes/wall.ron";

#[derive(Parser, Debug)]
#[command(name = "shotcrete", version, about = "Shotcrete process simulation: spray, rebound, deposition")]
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
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate a scene headless and write report.json, heightfields (.npy) and heat maps (.png).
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
    /// Time a scene's simulation: prints the real-time factor of each repeat, beside a reference workload
    /// that tells how fast the machine ran, and the median.
    Bench {
        #[arg(default_value = DEFAULT_SCENE)]
        scene: PathBuf,
        /// How many times to run it.
        #[arg(long, default_value_t = 3)]
        repeat: u32,
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Speed against accuracy: runs the scene over the method choices and writes sweep.csv, sweep.svg and
    /// sweep.png (release builds).
    Sweep {
        #[arg(default_value = "scenes/sweep.ron")]
        scene: PathBuf,
        #[arg(long, default_value = "out/sweep")]
        out: PathBuf,
        /// Fewer points and a lighter reference.
        #[arg(long)]
        quick: bool,
    },
    /// Open a scene in the interactive editor: a 3D view with live heat maps and panels to edit, run and
    /// save it.
    #[cfg(feature = "editor")]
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run { scene, out, overrides, quiet } => runner::run(&scene, out, &overrides, quiet),
        Command::Bench { scene, repeat, overrides } => runner::bench(&scene, repeat, &overrides).map(|()| false),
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
