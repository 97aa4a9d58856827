//! The reference documents keep up with the code: every serde field and variant of the types a scene
//! file is read into is listed in `docs/scene-format.md`, and every field of the report's types in
//! `docs/outputs.md`, each written in backticks.
//!
//! The types are found by reading this crate's sources as text: each `#[derive(..)]` that names
//! `Deserialize` (or `Serialize`, for the report), the struct or enum after it, and in its body the
//! fields and variants serde sees (`#[serde(rename = "..")]` honoured, `#[serde(skip)]` left out).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// A serialised type found in the sources: its name and the names serde uses for its members.
#[derive(Debug)]
struct SerdeType {
    file: PathBuf,
    name: String,
    members: Vec<String>,
}

/// Removes `//` comments (doc comments included) so that their words are not taken for fields.
fn strip_comments(text: &str) -> String {
    text.lines().map(|l| l.find("//").map_or(l, |i| &l[..i])).collect::<Vec<_>>().join("\n")
}

/// The text between the bracket at `open` (`(`, `{` or `[`) and its match.
fn bracketed(text: &str, open: usize) -> &str {
    let (o, c) = match text.as_bytes()[open] {
        b'{' => (b'{', b'}'),
        b'[' => (b'[', b']'),
        _ => (b'(', b')'),
    };
    let mut depth = 0;
    for (i, &b) in text.as_bytes().iter().enumerate().skip(open) {
        if b == o {
            depth += 1;
        } else if b == c {
            depth -= 1;
            if depth == 0 {
                return &text[open + 1..i];
            }
        }
    }
    panic!("unbalanced brackets");
}

fn rename_of(attrs: &str) -> Option<String> {
    let i = attrs.find("rename = \"")? + "rename = \"".len();
    Some(attrs[i..i + attrs[i..].find('"')?].to_owned())
}

/// The members of a body at nesting depth zero (struct fields) or, for an enum, its variants and the
/// fields of its struct variants.
fn members(body: &str, is_enum: bool) -> Vec<String> {
    let mut out = Vec::new();
    let mut depth = 0usize;
    let mut attrs = String::new();
    let mut expect_item = true;
    let bytes = body.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        let b = bytes[i];
        match b {
            b'#' if bytes.get(i + 1) == Some(&b'[') => {
                let inner = bracketed(body, i + 1);
                attrs.push_str(inner);
                i += inner.len() + 3;
                continue;
            }
            b'{' | b'(' | b'<' | b'[' => {
                depth += 1;
                // A struct variant's fields follow its brace.
                if is_enum && depth == 1 && b == b'{' {
                    expect_item = true;
                }
            }
            b'}' | b')' | b'>' | b']' => depth = depth.saturating_sub(1),
            b',' => {
                if depth == 0 || (is_enum && depth == 1) {
                    expect_item = true;
                }
            }
            _ if (b.is_ascii_alphabetic() || b == b'_') && expect_item && (depth == 0 || (is_enum && depth == 1)) => {
                let start = i;
                while i < bytes.len() && (bytes[i].is_ascii_alphanumeric() || bytes[i] == b'_') {
                    i += 1;
                }
                let word = &body[start..i];
                if word == "pub" || word == "crate" {
                    continue;
                }
                let rest = body[i..].trim_start();
                let is_field = rest.starts_with(':') && !rest.starts_with("::");
                let is_variant = is_enum && depth == 0;
                // A flattened field's own fields are what serde writes: they are listed with its type.
                let skipped = attrs.replace("skip_serializing_if", "").contains("skip") || attrs.contains("flatten");
                if (is_field || is_variant) && !skipped {
                    out.push(rename_of(&attrs).unwrap_or_else(|| word.to_owned()));
                }
                attrs.clear();
                expect_item = false;
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    out
}

/// Every type in `files` whose derive list names `derive`.
fn serde_types(files: &[PathBuf], derive: &str) -> Vec<SerdeType> {
    let mut found = Vec::new();
    for file in files {
        let text = strip_comments(&std::fs::read_to_string(file).unwrap());
        let mut at = 0;
        while let Some(k) = text[at..].find("#[derive(") {
            let start = at + k;
            let list = bracketed(&text, start + "#[derive".len());
            at = start + 1;
            if !list.split(',').any(|d| d.trim().rsplit("::").next() == Some(derive)) {
                continue;
            }
            let after = &text[start..];
            let Some(item) =
                ["pub struct ", "pub enum "].iter().filter_map(|kw| after.find(kw).map(|p| (p, *kw))).min()
            else {
                continue;
            };
            let (p, kw) = item;
            let head = &after[p + kw.len()..];
            let name: String = head.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            let open = head.find(['{', '(', ';']).unwrap();
            let members = match head.as_bytes()[open] {
                b'{' => members(bracketed(head, open), kw == "pub enum "),
                _ => Vec::new(),
            };
            found.push(SerdeType { file: file.clone(), name, members });
        }
    }
    found
}

/// What of `types` the document does not name in backticks (and, with `headings`, types without a
/// `### Name` section).
fn missing_from(doc: &str, types: &[SerdeType], headings: bool) -> BTreeSet<String> {
    let ticked: BTreeSet<&str> = doc.split('`').skip(1).step_by(2).collect();
    let mut missing = BTreeSet::new();
    for t in types {
        if headings && !doc.contains(&format!("### {}", t.name)) {
            missing.insert(format!("{} (no `### {}` section; {})", t.name, t.name, t.file.display()));
        }
        for m in &t.members {
            if !ticked.contains(m.as_str())
                && !ticked.iter().any(|x| x.split(['.', ' ', '[', ':', '(']).any(|w| w == m))
            {
                missing.insert(format!("{}.{m} ({})", t.name, t.file.display()));
            }
        }
    }
    missing
}

/// Fails, listing what is missing, unless `docs/<name>` describes every member of `types`.
fn assert_describes(name: &str, types: &[SerdeType], headings: bool) {
    let doc = std::fs::read_to_string(crate_dir().join("../../docs").join(name)).unwrap();
    let missing = missing_from(&doc, types, headings);
    assert!(
        missing.is_empty(),
        "docs/{name} does not describe:\n{}",
        missing.into_iter().collect::<Vec<_>>().join("\n")
    );
}

#[test]
fn every_serde_field_of_the_scene_types_is_in_the_scene_reference() {
    let mut files = Vec::new();
    sources(&crate_dir().join("src"), &mut files);
    files.retain(|f| !f.ends_with("export/report.rs"));
    let types = serde_types(&files, "Deserialize");
    // The scanner itself must see the types a scene is made of, or this test would pass on nothing.
    for expected in ["Scene", "SurfaceSpec", "SimulationSettings", "Nozzle", "SurfaceMaterial", "RobotSpec"] {
        assert!(
            types.iter().any(|t| t.name == expected),
            "{expected} not found among {:?}",
            types.iter().map(|t| &t.name).collect::<Vec<_>>()
        );
    }
    let settings = types.iter().find(|t| t.name == "SimulationSettings").unwrap();
    assert!(settings.members.iter().any(|m| m == "dt_s") && settings.members.len() >= 15, "{settings:?}");
    assert_describes("scene-format.md", &types, true);
}

#[test]
fn every_field_of_the_report_is_in_the_outputs_reference() {
    let types = serde_types(&[crate_dir().join("src/export/report.rs")], "Serialize");
    assert!(types.iter().any(|t| t.name == "RunReport" && t.members.iter().any(|m| m == "process_time_s")));
    assert_describes("outputs.md", &types, false);
}

#[test]
fn the_scanner_reads_renames_skips_variants_and_their_fields() {
    let body = r#"
        #[serde(rename = "size")]
        pub size_m: (f64, f64),
        #[serde(skip)]
        scratch: Vec<u8>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub optional_s: Option<f64>,
        pub map: BTreeMap<String, Vec<(f64, f64)>>,
    "#;
    assert_eq!(members(body, false), ["size", "optional_s", "map"]);
    let body =
        "Rectangle { size_m: (f64, f64) },\n Cylinder { radius_m: f64, arc_deg: (f64, f64) },\n Flat,\n Tuple(f64),";
    assert_eq!(members(body, true), ["Rectangle", "size_m", "Cylinder", "radius_m", "arc_deg", "Flat", "Tuple"]);
}
