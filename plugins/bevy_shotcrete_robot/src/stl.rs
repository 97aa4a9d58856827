//! STL meshes (binary and ASCII) for collision geometry. Vertices are welded by exact position so the
//! triangle mesh is connected.

use std::collections::HashMap;
use std::path::Path;

use bevy::math::DVec3;

/// The most triangles a collision mesh may have.
pub const MAX_TRIANGLES: usize = 2_000_000;

/// Reads an STL file into welded vertices and triangles.
pub fn read_stl(path: &Path) -> Result<(Vec<DVec3>, Vec<[u32; 3]>), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    parse_stl(&bytes)
}

/// Parses STL bytes: binary when the size matches the triangle count in the header, ASCII otherwise.
pub fn parse_stl(bytes: &[u8]) -> Result<(Vec<DVec3>, Vec<[u32; 3]>), String> {
    let corners = if bytes.len() >= 84 && {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        n.checked_mul(50).and_then(|b| b.checked_add(84)) == Some(bytes.len())
    } {
        binary_corners(bytes)?
    } else {
        ascii_corners(bytes)?
    };
    if corners.is_empty() {
        return Err("the mesh has no triangles".into());
    }
    let mut welded: HashMap<[u64; 3], u32> = HashMap::new();
    let mut vertices = Vec::new();
    let mut triangles = Vec::with_capacity(corners.len() / 3);
    for tri in corners.chunks_exact(3) {
        let mut ids = [0u32; 3];
        for (k, p) in tri.iter().enumerate() {
            if !p.is_finite() {
                return Err(format!("triangle {} has a non-finite vertex", triangles.len()));
            }
            let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
            ids[k] = *welded.entry(key).or_insert_with(|| {
                vertices.push(*p);
                (vertices.len() - 1) as u32
            });
        }
        // Degenerate triangles (two corners the same) carry no surface.
        if ids[0] != ids[1] && ids[1] != ids[2] && ids[0] != ids[2] {
            triangles.push(ids);
        }
    }
    if triangles.is_empty() {
        return Err("every triangle of the mesh is degenerate".into());
    }
    Ok((vertices, triangles))
}

fn binary_corners(bytes: &[u8]) -> Result<Vec<DVec3>, String> {
    let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
    if n > MAX_TRIANGLES {
        return Err(format!("{n} triangles; at most {MAX_TRIANGLES} are allowed"));
    }
    let f = |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]) as f64;
    let mut corners = Vec::with_capacity(3 * n);
    for t in 0..n {
        // 12 bytes of normal, then three corners of 12 bytes, then 2 bytes of attributes.
        let base = 84 + 50 * t + 12;
        for c in 0..3 {
            let o = base + 12 * c;
            corners.push(DVec3::new(f(o), f(o + 4), f(o + 8)));
        }
    }
    Ok(corners)
}

fn ascii_corners(bytes: &[u8]) -> Result<Vec<DVec3>, String> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| "neither a binary STL (size does not match) nor ASCII text".to_owned())?;
    if !text.trim_start().starts_with("solid") {
        return Err("not an STL file: ASCII STL starts with \"solid\", and the size does not match a binary one".into());
    }
    let mut corners = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        if words.next() != Some("vertex") {
            continue;
        }
        let mut xyz = [0.0; 3];
        for x in &mut xyz {
            *x = words
                .next()
                .and_then(|w| w.parse::<f64>().ok())
                .ok_or_else(|| format!("line {}: a vertex needs three numbers", line_no + 1))?;
        }
        corners.push(DVec3::from(xyz));
        if corners.len() > 3 * MAX_TRIANGLES {
            return Err(format!("more than {MAX_TRIANGLES} triangles"));
        }
    }
    if corners.len() % 3 != 0 {
        return Err(format!("{} vertices do not make whole triangles", corners.len()));
    }
    Ok(corners)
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

    #[test]
    fn binary_and_ascii_give_the_same_welded_mesh() {
        let tris =
            [[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]];
        let (v, t) = parse_stl(&binary(&tris)).unwrap();
        assert_eq!(v.len(), 4, "shared corners are welded");
        assert_eq!(t.len(), 2);
        let ascii = "solid sq\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\n\
                     facet normal 0 0 1\nouter loop\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid sq\n";
        assert_eq!(parse_stl(ascii.as_bytes()).unwrap(), (v, t));
    }

    #[test]
    fn broken_files_are_refused_with_a_reason() {
        assert!(parse_stl(b"hello").unwrap_err().contains("not an STL"));
        assert!(parse_stl(b"solid x\nvertex 1 2\n").unwrap_err().contains("three numbers"));
        assert!(parse_stl(b"solid x\nendsolid\n").unwrap_err().contains("no triangles"));
    }
}
