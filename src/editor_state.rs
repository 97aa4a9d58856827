//! The editor's state, apart from any window: the scene as last accepted, the draft the panels edit, the
//! selection, and what was refused.
//!
//! Panels edit [`EditorState::draft`] freely. [`EditorState::settle`] then validates a changed draft the
//! way `run` validates a scene file: a valid draft becomes the scene (and the world is rebuilt from it, a
//! new [`EditorState::generation`]); an invalid one is refused, its problems kept in
//! [`EditorState::refused`] with their field paths and allowed ranges, and the world keeps running the last
//! accepted scene. What is saved is the accepted scene, as RON that `run` loads to the same scene.

use std::path::{Path, PathBuf};

use bevy_shotcrete::physics::geometry::SurfaceShape;
use bevy_shotcrete::scene::robots::{ObstacleShape, ObstacleSpec};
use bevy_shotcrete::scene::{FieldError, NozzleSpec, Pose, RebarGridSpec, Scene, SceneError, SurfaceSpec};

/// What the inspector shows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Selection {
    #[default]
    None,
    Surface(usize),
    RebarGrid(usize),
    Obstacle(usize),
    Nozzle(usize),
    Robot(usize),
    Simulation,
}

/// The editor's state.
#[derive(Clone, Debug)]
pub struct EditorState {
    /// Where the scene came from and is saved to.
    pub path: PathBuf,
    /// The accepted scene: what the world runs.
    pub scene: Scene,
    /// What the panels edit.
    pub draft: Scene,
    pub selected: Selection,
    /// Why the draft was refused (empty when the draft is the scene or was accepted).
    pub refused: Vec<FieldError>,
    /// Bumped whenever the world must be rebuilt from the scene.
    pub generation: u64,
    /// The last thing that happened, for the status line.
    pub status: String,
}

impl EditorState {
    /// A state for an already validated scene.
    pub fn new(scene: Scene, path: PathBuf) -> Self {
        Self {
            path,
            draft: scene.clone(),
            scene,
            selected: Selection::None,
            refused: Vec::new(),
            generation: 0,
            status: String::new(),
        }
    }

    pub fn load(path: &Path) -> Result<Self, SceneError> {
        Ok(Self::new(Scene::load(path)?, path.to_owned()))
    }

    /// Accepts a changed draft if it validates, else refuses it (keeping the reasons). Returns whether the
    /// scene changed.
    pub fn settle(&mut self) -> bool {
        if self.draft == self.scene {
            self.refused.clear();
            return false;
        }
        match self.draft.validate() {
            Ok(()) => {
                self.scene = self.draft.clone();
                self.refused.clear();
                self.generation += 1;
                true
            }
            Err(errors) => {
                self.refused = errors;
                false
            }
        }
    }

    /// Drops the draft's refused changes.
    pub fn revert(&mut self) {
        self.draft = self.scene.clone();
        self.refused.clear();
    }

    /// Restarts the simulation of the accepted scene.
    pub fn reset(&mut self) {
        self.generation += 1;
    }

    fn unique(&self, base: &str, taken: impl Fn(&Scene, &str) -> bool) -> String {
        (1..).map(|k| format!("{base}{k}")).find(|n| !taken(&self.draft, n)).expect("a free name")
    }

    /// Adds a 1 m x 1 m rectangle to the draft, selected.
    pub fn add_surface(&mut self) {
        let name = self.unique("surface", |s, n| s.all_surfaces().iter().any(|x| x.name == n));
        let material = self.draft.materials.keys().next().cloned().unwrap_or_default();
        self.draft.surfaces.push(SurfaceSpec {
            name,
            shape: SurfaceShape::Rectangle { size_m: (1.0, 1.0) },
            pose: Pose { translation: (0.0, 0.5, 0.0), ..Default::default() },
            material,
            cell_size_m: 0.02,
            encasement: None,
        });
        self.selected = Selection::Surface(self.draft.surfaces.len() - 1);
    }

    /// Adds a 1 m x 1 m mesh of 12 mm bars at 150 mm, 50 mm in front of the origin, selected.
    pub fn add_rebar_grid(&mut self) {
        let name = self.unique("mesh", |s, n| s.rebar_grids.iter().any(|x| x.name == n));
        let material = self.draft.materials.keys().next().cloned().unwrap_or_default();
        self.draft.rebar_grids.push(RebarGridSpec {
            name,
            pose: Pose { translation: (0.0, 1.0, 0.05), ..Default::default() },
            size_m: (1.0, 1.0),
            spacing_m: (0.15, 0.15),
            bar_diameter_m: 0.012,
            material,
            cell_size_m: 0.005,
            encasement: None,
        });
        self.selected = Selection::RebarGrid(self.draft.rebar_grids.len() - 1);
    }

    /// Adds a 0.5 m box obstacle to the draft, selected.
    pub fn add_obstacle(&mut self) {
        let name = self
            .unique("obstacle", |s, n| s.obstacles.iter().any(|x| x.name == n) || s.robots.iter().any(|x| x.name == n));
        let material = self.draft.materials.keys().next().cloned().unwrap_or_default();
        self.draft.obstacles.push(ObstacleSpec {
            name,
            shape: ObstacleShape::Box { size_m: (0.5, 0.5, 0.5) },
            pose: Pose { translation: (0.0, 0.25, 1.0), ..Default::default() },
            material,
        });
        self.selected = Selection::Obstacle(self.draft.obstacles.len() - 1);
    }

    /// Adds a default nozzle 1.5 m in front of the origin, looking at it, selected.
    pub fn add_nozzle(&mut self) {
        let name = self.unique("nozzle", |s, n| s.nozzles.iter().any(|x| x.name == n));
        self.draft.nozzles.push(NozzleSpec {
            name,
            pose: Pose { translation: (0.0, 1.0, 1.5), rotation_deg: (0.0, 0.0, 0.0), look_at: Some((0.0, 1.0, 0.0)) },
            nozzle: Default::default(),
            motion: Default::default(),
            toolpath: None,
        });
        self.selected = Selection::Nozzle(self.draft.nozzles.len() - 1);
    }

    /// Removes the selected item from the draft.
    pub fn remove_selected(&mut self) {
        let d = &mut self.draft;
        match self.selected {
            Selection::Surface(k) if k < d.surfaces.len() => drop(d.surfaces.remove(k)),
            Selection::RebarGrid(k) if k < d.rebar_grids.len() => drop(d.rebar_grids.remove(k)),
            Selection::Obstacle(k) if k < d.obstacles.len() => drop(d.obstacles.remove(k)),
            Selection::Nozzle(k) if k < d.nozzles.len() => drop(d.nozzles.remove(k)),
            Selection::Robot(k) if k < d.robots.len() => drop(d.robots.remove(k)),
            _ => return,
        }
        self.selected = Selection::None;
    }

    /// Writes the accepted scene as RON to `path` (atomically) and makes it the scene's path.
    pub fn save(&mut self, path: &Path) -> Result<(), String> {
        let mut text = String::from("// Written by `shotcrete edit`.\n");
        text.push_str(&self.scene.to_ron());
        text.push('\n');
        bevy_shotcrete::export::write_atomic(path, text.as_bytes()).map_err(|e| e.to_string())?;
        self.path = path.to_owned();
        self.status = format!("saved {}", path.display());
        Ok(())
    }

    /// Where results exported from the window go: `out/<scene file stem>`.
    pub fn export_dir(&self) -> PathBuf {
        let stem = self.path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
        PathBuf::from("out").join(stem)
    }
}
