//! Charts drawn with `plotters`: the timeline (`timeline.png`), and the font they need.

use plotters::prelude::*;

use crate::targets::timeline::Timeline;

/// Registers DejaVu Sans (Debian's `fonts-dejavu-core`) as the charts' sans-serif font, once; false when
/// the font is not installed (charts are then not drawn: their CSV files still are).
pub fn register_font() -> bool {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let path = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
        match std::fs::read(path) {
            Ok(bytes) => {
                plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into_boxed_slice()))
                    .is_ok()
            }
            Err(_) => false,
        }
    })
}

/// An RGB bitmap of `size` drawn by `draw`, or the drawing's error.
pub fn bitmap(
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<image::RgbImage, String> {
    let mut pixels = vec![0u8; (size.0 * size.1 * 3) as usize];
    draw(BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area())?;
    Ok(image::RgbImage::from_raw(size.0, size.1, pixels).expect("buffer of the drawing's size"))
}

const SERIES: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// The timeline chart: the targets' coverage and mean thickness against time, and the waste beside them.
pub fn draw_timeline(
    root: DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    timeline: &Timeline,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<_>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((1, 3));
    let t_end = timeline.rows.last().map_or(1.0, |r| r.time_s).max(1e-9);
    let rows = &timeline.rows;
    let panel = |area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
                 title: &str,
                 y_label: &str,
                 series: Vec<(String, Vec<(f64, f64)>)>|
     -> Result<(), String> {
        let err = |e: DrawingAreaErrorKind<_>| e.to_string();
        let y_max = series.iter().flat_map(|(_, s)| s.iter().map(|p| p.1)).fold(0.0f64, f64::max);
        let y_max = if y_max > 0.0 { y_max * 1.08 } else { 1.0 };
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..t_end, 0.0..y_max)
            .map_err(err)?;
        chart.configure_mesh().x_desc("simulated time (s)").y_desc(y_label).draw().map_err(err)?;
        for (k, (name, points)) in series.into_iter().enumerate() {
            let colour = SERIES[k % SERIES.len()];
            chart
                .draw_series(LineSeries::new(points, colour.stroke_width(2)))
                .map_err(err)?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)
    };
    let per_target = |f: &dyn Fn(&crate::targets::metrics::Coverage) -> f64| -> Vec<(String, Vec<(f64, f64)>)> {
        timeline
            .targets
            .iter()
            .enumerate()
            .map(|(k, name)| {
                (name.clone(), rows.iter().filter_map(|r| r.targets.get(k).map(|c| (r.time_s, f(c)))).collect())
            })
            .collect()
    };
    panel(&panels[0], "coverage (within tolerance)", "share of area (%)", per_target(&|c| 100.0 * c.coverage))?;
    panel(&panels[1], "mean thickness", "mm", per_target(&|c| 1000.0 * c.mean_thickness_m))?;
    let waste = |name: &str, f: fn(&crate::targets::WasteReport) -> f64| {
        (name.to_owned(), rows.iter().map(|r| (r.time_s, f(&r.waste))).collect::<Vec<_>>())
    };
    panel(
        &panels[2],
        "where the material went",
        "kg",
        vec![
            waste("on targets", |w| w.on_target_kg),
            waste("rebound", |w| w.rebound_kg),
            waste("overspray", |w| w.overspray_kg),
            waste("fall-out", |w| w.fallout_kg),
            waste("on machine", |w| w.on_machine_kg),
        ],
    )?;
    root.present().map_err(err)
}
