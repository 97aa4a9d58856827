//! A target's figures from its surface's heightfield.
//!
//! Every cell the region touches counts by the share of its area inside the region (a cell cut by the
//! region's edge counts by the part inside), so the figures do not jump as a region's edge crosses cell
//! boundaries. With `a_c` a cell's area inside the region, `h_c` its thickness and `A = Σ a_c`:
//! - mean `Σ a_c h_c / A`, standard deviation `sqrt(Σ a_c (h_c - mean)^2 / A)` (of the area, not a sample);
//! - percentiles by area: the thinnest `h_c` at which the area of cells no thicker reaches that share of `A`
//!   (cells in increasing thickness, ties in cell order);
//! - `coverage`, `under_share`, `over_share`: the shares of `A` within, below and above
//!   `[design - minus, design + plus]`;
//! - placed volume `Σ a_c h_c`, design volume `A design`, top-up volume `Σ a_c max(0, design - h_c)` (what
//!   brings every thin cell up to the design thickness).

use serde::{Deserialize, Serialize};

use super::SprayTarget;
use crate::physics::geometry::UvRect;
use crate::physics::heightfield::Heightfield;

/// One target's figures (`report.json`'s `targets[]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetReport {
    pub name: String,
    /// The surface it lies on.
    pub surface: String,
    pub design_thickness_m: f64,
    /// `[minus, plus]`, metres.
    pub tolerance_m: [f64; 2],
    /// The region in the surface's heightfield coordinates: `[[u_from, u_to], [v_from, v_to]]`, metres.
    pub region_uv_m: [[f64; 2]; 2],
    /// The region's area, and the cells it touches.
    pub area_m2: f64,
    pub cells: usize,
    pub mean_thickness_m: f64,
    pub std_thickness_m: f64,
    pub min_thickness_m: f64,
    pub max_thickness_m: f64,
    pub p5_thickness_m: f64,
    pub p50_thickness_m: f64,
    pub p95_thickness_m: f64,
    /// `std / mean`; `null` while nothing lies on the region.
    pub coefficient_of_variation: Option<f64>,
    /// Shares of the area within tolerance, thinner and thicker.
    pub coverage: f64,
    pub under_share: f64,
    pub over_share: f64,
    pub placed_volume_m3: f64,
    pub design_volume_m3: f64,
    pub top_up_volume_m3: f64,
    /// The deviation map's PNG file.
    pub deviation_map: String,
}

/// The figures a timeline records (no percentiles: no sort).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Coverage {
    pub area_m2: f64,
    pub mean_thickness_m: f64,
    pub coverage: f64,
    pub under_share: f64,
    pub over_share: f64,
    pub placed_volume_m3: f64,
    pub top_up_volume_m3: f64,
}

/// Shares of a cell below this are rounding at a region's edge, not area of the region.
pub const SLIVER: f64 = 1e-9;

/// The cells of `hf` that `rect` touches, as `(cell index, area inside the region)`, in cell order.
pub fn region_cells(hf: &Heightfield, rect: &UvRect) -> Vec<(usize, f64)> {
    let (is, js) = rect.cell_ranges(hf.nu, hf.nv, hf.du, hf.dv);
    let area = hf.cell_area();
    let mut cells = Vec::with_capacity(is.len() * js.len());
    for j in js {
        for i in is.clone() {
            let share = rect.cell_share(i, j, hf.du, hf.dv);
            // A region's edge on a cell boundary leaves the neighbour a rounding sliver: not a cell of it.
            if share > SLIVER {
                cells.push((j * hf.nu + i, share * area));
            }
        }
    }
    cells
}

/// Coverage, mean and volumes of `target` (whose region is `rect`) on `hf`.
pub fn coverage(hf: &Heightfield, rect: &UvRect, target: &SprayTarget) -> Coverage {
    let (lo, hi) = target.band_m();
    let design = target.design_thickness_m;
    let mut c = Coverage::default();
    let (mut under, mut within, mut over) = (0.0, 0.0, 0.0);
    for (cell, a) in region_cells(hf, rect) {
        let h = hf.thickness[cell];
        c.area_m2 += a;
        c.placed_volume_m3 += a * h;
        c.top_up_volume_m3 += a * (design - h).max(0.0);
        if h < lo {
            under += a;
        } else if h > hi {
            over += a;
        } else {
            within += a;
        }
    }
    if c.area_m2 > 0.0 {
        c.mean_thickness_m = c.placed_volume_m3 / c.area_m2;
        c.under_share = under / c.area_m2;
        c.over_share = over / c.area_m2;
        c.coverage = within / c.area_m2;
    }
    c
}

/// Every figure of `target` (region `rect`) on `hf`, the surface named `surface`.
pub fn measure(hf: &Heightfield, rect: &UvRect, target: &SprayTarget, surface: &str) -> TargetReport {
    let cells = region_cells(hf, rect);
    let c = coverage(hf, rect, target);
    let mean = c.mean_thickness_m;
    let variance = if c.area_m2 > 0.0 {
        cells.iter().map(|&(k, a)| a * (hf.thickness[k] - mean).powi(2)).sum::<f64>() / c.area_m2
    } else {
        0.0
    };
    let std = variance.sqrt();
    let mut by_thickness: Vec<(f64, f64)> = cells.iter().map(|&(k, a)| (hf.thickness[k], a)).collect();
    // Stable: equal thicknesses stay in cell order.
    by_thickness.sort_by(|x, y| x.0.total_cmp(&y.0));
    let percentile = |p: f64| {
        let wanted = p * c.area_m2;
        let mut cumulative = 0.0;
        for &(h, a) in &by_thickness {
            cumulative += a;
            if cumulative >= wanted {
                return h;
            }
        }
        by_thickness.last().map_or(0.0, |x| x.0)
    };
    TargetReport {
        name: target.name.clone(),
        surface: surface.to_owned(),
        design_thickness_m: target.design_thickness_m,
        tolerance_m: [target.tolerance_m.0, target.tolerance_m.1],
        region_uv_m: [[rect.min.x, rect.max.x], [rect.min.y, rect.max.y]],
        area_m2: c.area_m2,
        cells: cells.len(),
        mean_thickness_m: mean,
        std_thickness_m: std,
        min_thickness_m: by_thickness.first().map_or(0.0, |x| x.0),
        max_thickness_m: by_thickness.last().map_or(0.0, |x| x.0),
        p5_thickness_m: percentile(0.05),
        p50_thickness_m: percentile(0.50),
        p95_thickness_m: percentile(0.95),
        coefficient_of_variation: (mean > 0.0).then(|| std / mean),
        coverage: c.coverage,
        under_share: c.under_share,
        over_share: c.over_share,
        placed_volume_m3: c.placed_volume_m3,
        design_volume_m3: c.area_m2 * target.design_thickness_m,
        top_up_volume_m3: c.top_up_volume_m3,
        deviation_map: format!("{}_deviation.png", target.name),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::targets::TargetRegion;
    use bevy::math::DVec2;

    fn target(design: f64) -> SprayTarget {
        SprayTarget {
            name: "t".into(),
            region: TargetRegion::Whole,
            design_thickness_m: design,
            tolerance_m: (0.002, 0.004),
        }
    }

    #[test]
    fn a_region_cutting_cells_counts_them_by_area() {
        // 4 x 2 cells of 0.1 m; the region covers u 0.05..0.25 (half, whole, half cell) and v 0..0.1.
        let mut hf = Heightfield::new(DVec2::new(0.4, 0.2), 0.1);
        hf.thickness = vec![0.01, 0.02, 0.03, 0.04, 1.0, 1.0, 1.0, 1.0];
        let rect = UvRect { min: DVec2::new(0.05, 0.0), max: DVec2::new(0.25, 0.1) };
        let cells = region_cells(&hf, &rect);
        assert_eq!(cells.iter().map(|c| c.0).collect::<Vec<_>>(), vec![0, 1, 2]);
        let r = measure(&hf, &rect, &target(0.02), "s");
        assert!((r.area_m2 - 0.02).abs() < 1e-15);
        // (0.5 * 0.01 + 1 * 0.02 + 0.5 * 0.03) / 2
        assert!((r.mean_thickness_m - 0.02).abs() < 1e-15);
        // Within [0.018, 0.024]: only the middle cell, half the area.
        assert!((r.coverage - 0.5).abs() < 1e-12 && (r.under_share - 0.25).abs() < 1e-12);
        assert!((r.over_share - 0.25).abs() < 1e-12);
        assert_eq!((r.min_thickness_m, r.max_thickness_m, r.p50_thickness_m), (0.01, 0.03, 0.02));
        // Top-up: the thin quarter of the area, 0.01 short.
        assert!((r.top_up_volume_m3 - 0.005 * 0.01).abs() < 1e-15);
        assert!((r.design_volume_m3 - 0.02 * 0.02).abs() < 1e-15);
    }

    #[test]
    fn an_edge_on_a_cell_boundary_takes_no_sliver_of_the_neighbour() {
        // 0.3 / 0.1 rounds below 3: cell 2 would get a share of about 1e-16.
        let mut hf = Heightfield::new(DVec2::new(1.0, 0.1), 0.1);
        hf.thickness = vec![0.0, 0.0, 0.0, 0.01, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0];
        let rect = UvRect { min: DVec2::new(0.3, 0.0), max: DVec2::new(0.5, 0.1) };
        assert_eq!(region_cells(&hf, &rect).iter().map(|c| c.0).collect::<Vec<_>>(), vec![3, 4]);
        let r = measure(&hf, &rect, &target(0.01), "s");
        assert_eq!((r.cells, r.min_thickness_m, r.coverage), (2, 0.01, 1.0));
    }

    #[test]
    fn an_arc_region_maps_degrees_to_arc_length() {
        use crate::physics::geometry::SurfaceShape;
        let shape = SurfaceShape::Cylinder { radius_m: 2.0, length_m: 4.0, arc_deg: (0.0, 180.0) };
        let r = TargetRegion::Arc { arc_deg: (45.0, 135.0), axial_m: (1.0, 3.0) }.uv_rect(&shape).unwrap();
        let q = std::f64::consts::FRAC_PI_4 * 2.0;
        assert!((r.min.x - q).abs() < 1e-12 && (r.max.x - 3.0 * q).abs() < 1e-12);
        assert_eq!((r.min.y, r.max.y), (1.0, 3.0));
        let bad = TargetRegion::Arc { arc_deg: (-10.0, 90.0), axial_m: (0.0, 1.0) }.uv_rect(&shape).unwrap_err();
        assert!(bad.contains("arc_deg") && bad.contains("[0, 180]"), "{bad}");
        let rect = SurfaceShape::Rectangle { size_m: (1.0, 1.0) };
        assert!(TargetRegion::Arc { arc_deg: (0.0, 1.0), axial_m: (0.0, 1.0) }.uv_rect(&rect).is_err());
    }
}
