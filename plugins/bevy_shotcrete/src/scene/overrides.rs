//! Overrides of any scene field by its path (`--set nozzles[0].nozzle.speed_m_s.max=30`), and the
//! scene's fingerprint for provenance.
//!
//! A path names fields with `.` and list elements with `[index]`, from the scene's top level:
//! `simulation.dt_s`, `surfaces[1].cell_size_m`, `targets[0].tolerance_m[0]`; a map's entry by its key
//! (`materials.wet_mix`), and an enum's data by its variant (`materials.wet_mix.Custom.density_kg_m3`,
//! `nozzles[0].motion.Raster.speed_m_s`). An optional value that is set is named like the value itself.
//! The value is read by the type of what it replaces: a number, `true`/`false`, or text (an enum's
//! variant without data, `simulation.integrator=ExplicitEuler`); a whole structure, list or option is given in
//! JSON (`simulation.bounds={"min":[-5,0,-5],"max":[5,5,5]}`, `null` for none).

use serde_json::Value;

use super::format::Scene;

/// One `PATH=VALUE`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Override {
    pub path: String,
    pub value: String,
}

impl std::str::FromStr for Override {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (path, value) =
            s.split_once('=').ok_or_else(|| format!("`{s}` is not PATH=VALUE (nozzles[0].nozzle.rate_per_s=50000)"))?;
        let path = path.trim();
        if path.is_empty() {
            return Err(format!("`{s}` names no field before the `=`"));
        }
        Ok(Override { path: path.to_owned(), value: value.trim().to_owned() })
    }
}

impl std::fmt::Display for Override {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}={}", self.path, self.value)
    }
}

/// One step of a path.
#[derive(Clone, Debug, PartialEq)]
enum Step {
    Field(String),
    Index(usize),
}

fn parse_path(path: &str) -> Result<Vec<Step>, String> {
    let mut steps = Vec::new();
    for part in path.split('.') {
        let (name, mut rest) = part.split_once('[').map_or((part, ""), |(n, r)| (n, r));
        if name.is_empty() && steps.is_empty() {
            return Err(format!("`{path}` must start with a field name (simulation, nozzles[0], ...)"));
        }
        if part.is_empty() || (name.is_empty() && !part.starts_with('[')) || part.starts_with('[') {
            return Err(format!("`{path}`: an empty field name (two dots, or a dot before `[` or at the end)"));
        }
        if !name.is_empty() {
            steps.push(Step::Field(name.to_owned()));
        }
        while !rest.is_empty() {
            let (index, after) = rest.split_once(']').ok_or_else(|| format!("`{path}`: a `[` without its `]`"))?;
            let index =
                index.trim().parse().map_err(|_| format!("`{path}`: `[{index}]` is not an index (0, 1, ...)"))?;
            steps.push(Step::Index(index));
            rest = after.strip_prefix('[').unwrap_or(after);
            if !after.is_empty() && !after.starts_with('[') {
                return Err(format!("`{path}`: `{after}` after `]`; separate fields with `.`"));
            }
        }
    }
    Ok(steps)
}

/// The edit distance between two names (for "did you mean").
fn distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let here = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != cb)).min(row[j] + 1).min(row[j + 1] + 1);
            prev = here;
        }
    }
    row[b.len()]
}

fn shown(steps: &[Step]) -> String {
    let mut s = String::new();
    for step in steps {
        match step {
            Step::Field(f) if s.is_empty() => s.push_str(f),
            Step::Field(f) => {
                s.push('.');
                s.push_str(f);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// The new value of a leaf that held `old`.
fn new_value(old: &Value, text: &str, path: &str) -> Result<Value, String> {
    let bad = |what: &str| format!("{path}={text}: {what}");
    match old {
        Value::Number(_) => {
            let x: f64 = text.parse().map_err(|_| bad("must be a number"))?;
            if !x.is_finite() {
                return Err(bad("must be a finite number"));
            }
            // Integers stay integers (a seed or a count), others are floats.
            Ok(match text.parse::<u64>() {
                Ok(n) => Value::from(n),
                Err(_) => match text.parse::<i64>() {
                    Ok(n) => Value::from(n),
                    Err(_) => Value::from(x),
                },
            })
        }
        Value::Bool(_) => match text {
            "true" => Ok(Value::Bool(true)),
            "false" => Ok(Value::Bool(false)),
            _ => Err(bad("must be true or false")),
        },
        Value::String(_) => Ok(Value::String(text.trim_matches('"').to_owned())),
        Value::Null | Value::Array(_) | Value::Object(_) => {
            serde_json::from_str(text).map_err(|e| bad(&format!("a structure, list or option is given in JSON ({e})")))
        }
    }
}

fn set(root: &mut Value, steps: &[Step], text: &str, path: &str) -> Result<(), String> {
    let mut here = root;
    for (k, step) in steps.iter().enumerate() {
        let at = if k == 0 { "the scene".to_owned() } else { shown(&steps[..k]) };
        here = match (step, here) {
            (Step::Field(name), Value::Object(map)) => {
                if !map.contains_key(name) {
                    let mut names: Vec<&String> = map.keys().collect();
                    names.sort_by_key(|n| (distance(n, name), n.as_str()));
                    let nearest = names.first().map_or(String::new(), |n| {
                        let mut p = steps[..k].to_vec();
                        p.push(Step::Field((*n).clone()));
                        format!("; the nearest valid path is {}", shown(&p))
                    });
                    return Err(format!("{path}: {at} has no field `{name}`{nearest}"));
                }
                map.get_mut(name).expect("checked")
            }
            (Step::Index(i), Value::Array(list)) => {
                let n = list.len();
                list.get_mut(*i).ok_or_else(|| match n {
                    0 => format!("{path}: {at} is empty"),
                    _ => format!(
                        "{path}: {at} has {n} element{} (indices 0 to {})",
                        if n == 1 { "" } else { "s" },
                        n - 1
                    ),
                })?
            }
            (Step::Field(name), Value::Null) => {
                return Err(format!("{path}: {at} is not set, so it has no `{name}`: set {at} whole (in JSON)"));
            }
            (Step::Field(name), _) => return Err(format!("{path}: {at} is a value, not a structure with `{name}`")),
            (Step::Index(i), _) => return Err(format!("{path}: {at} is not a list, so `[{i}]` names nothing")),
        };
    }
    let value = new_value(here, text, path)?;
    *here = value;
    Ok(())
}

/// The scene with `overrides` applied in order, or what is wrong with the first one that fails (the
/// result is not validated: call [`Scene::validate`]).
pub fn apply_overrides(scene: &Scene, overrides: &[Override]) -> Result<Scene, String> {
    if overrides.is_empty() {
        return Ok(scene.clone());
    }
    let mut value = serde_json::to_value(scene).map_err(|e| format!("the scene cannot be edited by path: {e}"))?;
    // JSON has no infinity: a scene that writes `inf` (a cohesion switched off, say) does not come back.
    if serde_json::from_value::<Scene>(value.clone()).ok().as_ref() != Some(scene) {
        return Err("--set cannot edit this scene: it holds a value JSON cannot carry (an infinite number); edit the file instead".into());
    }
    for o in overrides {
        let steps = parse_path(&o.path)?;
        set(&mut value, &steps, &o.value, &o.path)?;
    }
    serde_json::from_value(value).map_err(|e| {
        let list: Vec<String> = overrides.iter().map(|o| o.to_string()).collect();
        format!("{}: {e}", list.join(" "))
    })
}

/// A fingerprint of the scene's content: 16 hexadecimal digits of 64-bit FNV-1a over its JSON form (fields
/// in declaration order, maps by key), the same for the same scene on any machine.
pub fn scene_hash(scene: &Scene) -> String {
    let text = serde_json::to_string(scene).unwrap_or_else(|_| scene.to_ron());
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall() -> Scene {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenes/wall.ron"));
        Scene::load(path).unwrap()
    }

    fn o(s: &str) -> Override {
        s.parse().unwrap()
    }

    #[test]
    fn any_field_is_set_by_its_path() {
        let scene = wall();
        let set = apply_overrides(
            &scene,
            &[
                o("nozzles[0].nozzle.speed_m_s.max=30"),
                o("simulation.integrator=ExplicitEuler"),
                o("simulation.seed=12"),
                o("targets[0].tolerance_m[1]=0.004"),
                o("nozzles[0].motion.Raster.speed_m_s=0.5"),
                o("simulation.bounds=null"),
            ],
        )
        .unwrap();
        assert_eq!(set.nozzles[0].nozzle.speed_m_s.max, 30.0);
        assert_eq!(set.simulation.integrator, crate::Integrator::ExplicitEuler);
        assert_eq!(set.simulation.seed, 12);
        assert_eq!(set.targets[0].tolerance_m, (0.002, 0.004));
        assert_eq!(set.simulation.bounds, None);
        let crate::NozzleMotion::Raster { speed_m_s, .. } = set.nozzles[0].motion else { panic!() };
        assert_eq!(speed_m_s, 0.5);
        // Nothing else changed.
        let mut back = set.clone();
        back.nozzles[0].nozzle.speed_m_s.max = scene.nozzles[0].nozzle.speed_m_s.max;
        back.simulation = scene.simulation.clone();
        back.targets = scene.targets.clone();
        back.nozzles[0].motion = scene.nozzles[0].motion.clone();
        assert_eq!(back, scene);
        assert_ne!(scene_hash(&set), scene_hash(&scene));
        assert_eq!(scene_hash(&scene), scene_hash(&wall()));
    }

    #[test]
    fn a_wrong_path_names_the_nearest_valid_one() {
        let scene = wall();
        let e = apply_overrides(&scene, &[o("nozzles[0].nozzle.sped_m_s.max=30")]).unwrap_err();
        assert!(e.contains("no field `sped_m_s`") && e.contains("nozzles[0].nozzle.speed_m_s"), "{e}");
        let e = apply_overrides(&scene, &[o("nozzles[3].nozzle.rate_per_s=1")]).unwrap_err();
        assert!(e.contains("1 element (indices 0 to 0)"), "{e}");
        let e = apply_overrides(&scene, &[o("simulation.dt_s=fast")]).unwrap_err();
        assert!(e.contains("must be a number"), "{e}");
        let e = apply_overrides(&scene, &[o("simulation.integrator=Leapfrog")]).unwrap_err();
        assert!(e.contains("Leapfrog"), "{e}");
        assert!("simulation.dt_s".parse::<Override>().unwrap_err().contains("PATH=VALUE"));
        for bad in ["simulation..dt_s=1", "simulation.dt_s.=1", "nozzles.[0].nozzle.rate_per_s=1"] {
            assert!(apply_overrides(&scene, &[o(bad)]).unwrap_err().contains("empty field name"), "{bad}");
        }
        let nested = apply_overrides(&scene, &[o("targets[0].tolerance_m[0]=0.001")]).unwrap();
        assert_eq!(nested.targets[0].tolerance_m.0, 0.001);
    }
}
