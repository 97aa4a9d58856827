//! ParaView files: every surface as a VTK XML structured grid (`<surface>.vts`) in world coordinates, every
//! nozzle's path as a VTK XML poly line (`<nozzle>_path.vtp`), and a collection (`scene.pvd`) that opens them
//! together. Written through the `vtkio` crate (the collection, a few lines of XML, by hand).
//!
//! A surface's grid has `(nu + 1) x (nv + 1)` points, the corners of its heightfield cells, placed by the
//! surface's pose (a cylinder's curved); its cell data are `thickness_m` (float64) and `hits` (the adhered
//! particles per cell, int32), cell `(i, j)` at flat index `j * nu + i` as in the `.npy` file. A path's
//! points are the nozzle tip's positions sampled during the run, with point data `time_s` and
//! `direction` (the spray axis, a unit vector).

use vtkio::model::{
    Attribute, Attributes, ByteOrder, DataArray, DataSet, ElementType, Extent, IOBuffer, Piece, PolyDataPiece,
    StructuredGridPiece, Version, VertexNumbers, Vtk,
};

use super::ExportError;
use crate::physics::geometry::PlacedShape;
use crate::physics::heightfield::Heightfield;

fn xml_bytes(vtk: Vtk, path: &std::path::Path) -> Result<Vec<u8>, ExportError> {
    let mut out = Vec::new();
    vtk.write_xml(&mut out).map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })?;
    Ok(out)
}

fn file(title: &str, data: DataSet) -> Vtk {
    Vtk { version: Version::Auto, title: title.to_owned(), byte_order: ByteOrder::LittleEndian, data, file_path: None }
}

/// A surface as a structured grid (see the module's documentation).
pub fn surface_vts(
    shape: &PlacedShape,
    hf: &Heightfield,
    title: &str,
    path: &std::path::Path,
) -> Result<Vec<u8>, ExportError> {
    let mut points = Vec::with_capacity(3 * (hf.nu + 1) * (hf.nv + 1));
    for j in 0..=hf.nv {
        for i in 0..=hf.nu {
            let (p, _) = shape.point_at(bevy::math::DVec2::new(i as f64 * hf.du, j as f64 * hf.dv));
            points.extend_from_slice(&[p.x, p.y, p.z]);
        }
    }
    let extent = Extent::Ranges([0..=hf.nu as i32, 0..=hf.nv as i32, 0..=0]);
    let hits: Vec<i32> = hf.hits.iter().map(|&h| h.min(i32::MAX as u32) as i32).collect();
    let piece = StructuredGridPiece {
        extent: extent.clone(),
        points: IOBuffer::F64(points),
        data: Attributes {
            point: Vec::new(),
            cell: vec![
                Attribute::scalars("thickness_m", 1).with_data(hf.thickness.clone()),
                Attribute::scalars("hits", 1).with_data(hits),
            ],
        },
    };
    let data = DataSet::StructuredGrid { extent, meta: None, pieces: vec![Piece::Inline(Box::new(piece))] };
    xml_bytes(file(title, data), path)
}

/// A nozzle's path as one poly line (see the module's documentation).
pub fn path_vtp(
    samples: &[(f64, bevy::math::DVec3, bevy::math::DVec3)],
    title: &str,
    path: &std::path::Path,
) -> Result<Vec<u8>, ExportError> {
    let points: Vec<f64> = samples.iter().flat_map(|(_, p, _)| [p.x, p.y, p.z]).collect();
    let directions: Vec<f64> = samples.iter().flat_map(|(_, _, d)| [d.x, d.y, d.z]).collect();
    let times: Vec<f64> = samples.iter().map(|s| s.0).collect();
    let n = samples.len() as u64;
    let lines = (n >= 2).then(|| VertexNumbers::XML { connectivity: (0..n).collect(), offsets: vec![n] });
    let direction = DataArray { name: "direction".into(), elem: ElementType::Vectors, data: IOBuffer::F64(directions) };
    let piece = PolyDataPiece {
        points: IOBuffer::F64(points),
        verts: None,
        lines,
        polys: None,
        strips: None,
        data: Attributes {
            point: vec![Attribute::scalars("time_s", 1).with_data(times), Attribute::DataArray(direction)],
            cell: Vec::new(),
        },
    };
    let data = DataSet::PolyData { meta: None, pieces: vec![Piece::Inline(Box::new(piece))] };
    xml_bytes(file(title, data), path)
}

/// A ParaView collection of `files` (names relative to the collection), each its own part at time 0.
pub fn collection_pvd(files: &[String]) -> Vec<u8> {
    let escape = |s: &str| s.replace('&', "&amp;").replace('"', "&quot;").replace('<', "&lt;");
    let mut out = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for (k, f) in files.iter().enumerate() {
        out.push_str(&format!("    <DataSet timestep=\"0\" group=\"\" part=\"{k}\" file=\"{}\"/>\n", escape(f)));
    }
    out.push_str("  </Collection>\n</VTKFile>\n");
    out.into_bytes()
}
