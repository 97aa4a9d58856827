//! Collision meshes from STL (binary and ASCII), COLLADA (`.dae`) and Wavefront OBJ files, read with
//! openrr's `mesh-loader` (the reader robot description tools use).
//!
//! Every mesh of a file is taken; a COLLADA file's `<unit meter="...">` scales it into metres and its
//! nodes' transforms place its geometries (as `mesh-loader` applies them: one placement per geometry, and
//! transforms within 1e-2 of the identity taken as the identity). COLLADA's `<up_axis>` is not applied: ROS tools take a
//! mesh's coordinates as they are in the link frame, and so does this reader. Vertices are welded by
//! exact position so that the triangle mesh is connected, and degenerate triangles are dropped.

use std::collections::HashMap;
use std::path::Path;

use bevy::math::DVec3;

/// The most triangles a collision mesh may have.
pub const MAX_TRIANGLES: usize = 2_000_000;

/// What a Git LFS pointer file starts with (the mesh itself was never fetched).
const LFS_POINTER: &[u8] = b"version https://git-lfs.github.com/spec/";

/// A triangle mesh: welded vertices (metres, in the file's frame) and triangles as vertex indices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<DVec3>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// The mesh scaled along its axes (URDF `scale`, a scene obstacle's `scale`); a mirroring scale (an odd
    /// number of negative factors) reverses the triangles' winding so that their normals still point out.
    pub fn scaled(mut self, scale: DVec3) -> Self {
        for v in &mut self.vertices {
            *v *= scale;
        }
        if scale.x * scale.y * scale.z < 0.0 {
            for t in &mut self.triangles {
                t.swap(1, 2);
            }
        }
        self
    }
}

/// Reads a mesh file; the format follows the extension (`.stl`, `.dae`, `.obj`, any case).
pub fn read_mesh(path: &Path) -> Result<TriangleMesh, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    parse_mesh(&bytes, path)
}

/// Parses mesh bytes; `path` gives the format by its extension (and names the file in errors).
pub fn parse_mesh(bytes: &[u8], path: &Path) -> Result<TriangleMesh, String> {
    if bytes.starts_with(LFS_POINTER) {
        return Err(
            "is a Git LFS pointer, not the mesh: fetch the file itself (`git lfs pull` in its repository)".into()
        );
    }
    let extension = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let kind = extension.as_deref().unwrap_or("").to_uppercase();
    if !matches!(extension.as_deref(), Some("stl" | "dae" | "obj")) {
        return Err(format!(
            "unknown mesh format \"{}\" (STL .stl, COLLADA .dae or Wavefront .obj)",
            kind.to_lowercase()
        ));
    }
    // The loader's COLLADA reader has paths that panic on some malformed files rather than returning an
    // error: a panic there is this file's error, not the program's end.
    let loaded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let loader = mesh_loader::Loader::default();
        match extension.as_deref() {
            Some("stl") => loader.load_stl_from_slice(bytes, path),
            Some("dae") => loader.load_collada_from_slice(bytes, path),
            _ => loader.load_obj_from_slice(bytes, path),
        }
    }));
    let scene = match loaded {
        Ok(Ok(scene)) => scene,
        Ok(Err(e)) => return Err(format!("cannot be read as {kind}: {e}")),
        Err(_) => return Err(format!("cannot be read as {kind}: the file is malformed (the reader gave up)")),
    };
    let mut welded: HashMap<[u64; 3], u32> = HashMap::new();
    let mut mesh = TriangleMesh::default();
    for part in &scene.meshes {
        if mesh.triangles.len() + part.faces.len() > MAX_TRIANGLES {
            return Err(format!("more than {MAX_TRIANGLES} triangles"));
        }
        let mut ids = Vec::with_capacity(part.vertices.len());
        for (k, v) in part.vertices.iter().enumerate() {
            let p = DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            if !p.is_finite() {
                return Err(format!("vertex {k} of mesh \"{}\" is not finite", part.name));
            }
            let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
            ids.push(*welded.entry(key).or_insert_with(|| {
                mesh.vertices.push(p);
                (mesh.vertices.len() - 1) as u32
            }));
        }
        for (k, face) in part.faces.iter().enumerate() {
            let corner = |c: u32| {
                ids.get(c as usize).copied().ok_or_else(|| {
                    format!("face {k} of mesh \"{}\" refers to vertex {c}, which it does not have", part.name)
                })
            };
            let t = [corner(face[0])?, corner(face[1])?, corner(face[2])?];
            // Degenerate triangles (two corners the same) carry no surface.
            if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                mesh.triangles.push(t);
            }
        }
    }
    if mesh.triangles.is_empty() {
        return Err("the mesh has no triangles".into());
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn binary(triangles: &[[[f32; 3]; 3]]) -> Vec<u8> {
        let mut b = vec![0u8; 80];
        b.extend((triangles.len() as u32).to_le_bytes());
        for t in triangles {
            b.extend([0u8; 12]);
            for c in t {
                for x in c {
                    b.extend(x.to_le_bytes());
                }
            }
            b.extend([0u8; 2]);
        }
        b
    }

    const SQUARE: [[[f32; 3]; 3]; 2] =
        [[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]];

    fn sorted(mut v: Vec<DVec3>) -> Vec<[f64; 3]> {
        v.sort_by(|a, b| a.to_array().partial_cmp(&b.to_array()).unwrap());
        v.into_iter().map(|p| p.to_array()).collect()
    }

    #[test]
    fn stl_binary_ascii_obj_and_collada_give_the_same_welded_square() {
        let stl = parse_mesh(&binary(&SQUARE), Path::new("sq.stl")).unwrap();
        assert_eq!(stl.vertices.len(), 4, "shared corners are welded");
        assert_eq!(stl.triangles.len(), 2);
        let ascii = "solid sq\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\n\
                     facet normal 0 0 1\nouter loop\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid sq\n";
        assert_eq!(parse_mesh(ascii.as_bytes(), Path::new("sq.STL")).unwrap(), stl);
        let obj = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 4\nf 2 3 4\n";
        let obj = parse_mesh(obj.as_bytes(), Path::new("sq.obj")).unwrap();
        assert_eq!(obj.triangles.len(), 2);
        assert_eq!(sorted(obj.vertices), sorted(stl.vertices.clone()));
        // The same square in millimetres, declared so: the unit brings it back to metres.
        let dae = collada_square("0.001", 1000.0);
        let dae = parse_mesh(dae.as_bytes(), Path::new("sq.dae")).unwrap();
        assert_eq!(dae.triangles.len(), 2);
        let got = sorted(dae.vertices);
        for (g, w) in got.iter().zip(sorted(stl.vertices)) {
            for k in 0..3 {
                assert!((g[k] - w[k]).abs() < 1e-6, "{got:?}");
            }
        }
    }

    #[test]
    fn a_mirroring_scale_keeps_the_normals_pointing_out() {
        let stl = parse_mesh(&binary(&SQUARE), Path::new("sq.stl")).unwrap();
        let normal = |m: &TriangleMesh| {
            let t = m.triangles[0];
            let (a, b, c) = (m.vertices[t[0] as usize], m.vertices[t[1] as usize], m.vertices[t[2] as usize]);
            (b - a).cross(c - a).normalize()
        };
        assert_eq!(normal(&stl), DVec3::Z);
        let mirrored = stl.clone().scaled(DVec3::new(1.0, -1.0, 1.0));
        assert_eq!(normal(&mirrored), DVec3::Z, "mirrored in y, the square still faces +z");
        assert_eq!(normal(&stl.scaled(DVec3::new(-1.0, -1.0, 2.0))), DVec3::Z, "two flips are a turn");
    }

    #[test]
    fn broken_files_are_refused_with_a_reason() {
        let lfs = b"version https://git-lfs.github.com/spec/v1\noid sha256:4d7a\nsize 12345\n";
        assert!(parse_mesh(lfs, Path::new("link.stl")).unwrap_err().contains("Git LFS pointer"));
        assert!(parse_mesh(b"solid x\nendsolid\n", Path::new("x.stl")).unwrap_err().contains("no triangles"));
        assert!(parse_mesh(b"ply\n", Path::new("x.ply")).unwrap_err().contains("unknown mesh format \"ply\""));
        assert!(parse_mesh(b"<COLLADA", Path::new("x.dae")).unwrap_err().contains("cannot be read as DAE"));
    }

    /// A COLLADA file with one square of side `side` in its own units of `meter` metres.
    pub(crate) fn collada_square(meter: &str, side: f64) -> String {
        let s = side;
        format!(
            r##"<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit meter="{meter}" name="unit"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries>
    <geometry id="sq-mesh" name="sq">
      <mesh>
        <source id="sq-pos">
          <float_array id="sq-pos-array" count="12">0 0 0 {s} 0 0 {s} {s} 0 0 {s} 0</float_array>
          <technique_common>
            <accessor source="#sq-pos-array" count="4" stride="3">
              <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
            </accessor>
          </technique_common>
        </source>
        <vertices id="sq-vtx"><input semantic="POSITION" source="#sq-pos"/></vertices>
        <triangles count="2">
          <input semantic="VERTEX" source="#sq-vtx" offset="0"/>
          <p>0 1 3 1 2 3</p>
        </triangles>
      </mesh>
    </geometry>
  </library_geometries>
  <library_visual_scenes>
    <visual_scene id="Scene" name="Scene">
      <node id="sq" name="sq"><instance_geometry url="#sq-mesh"/></node>
    </visual_scene>
  </library_visual_scenes>
  <scene><instance_visual_scene url="#Scene"/></scene>
</COLLADA>
"##
        )
    }
}
