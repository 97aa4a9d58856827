//! Pictures of heightfields: heat maps (viridis, with a colour bar in millimetres) and hit-count images.

use std::path::Path;

use bevy::ecs::prelude::*;
use image::{ImageBuffer, ImageEncoder, Luma, Rgb, RgbImage};

use super::ExportError;
use crate::physics::heightfield::Heightfield;

/// Viridis, sampled at nine points (matplotlib's colour map, public domain).
pub(crate) const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

/// The heat-map colour of `x` in [0, 1].
pub fn colour(x: f64) -> [u8; 3] {
    let x = if x.is_finite() { x.clamp(0.0, 1.0) } else { 0.0 };
    let f = x * (VIRIDIS.len() - 1) as f64;
    let k = (f.floor() as usize).min(VIRIDIS.len() - 2);
    let t = f - k as f64;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    [0, 1, 2].map(|c| (a[c] as f64 + (b[c] as f64 - a[c] as f64) * t).round() as u8)
}

/// 5x7 glyphs for the colour-bar labels, one row per byte, bit 4 leftmost.
pub(crate) fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        'm' => [0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11],
        _ => [0; 7],
    }
}

pub(crate) fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32) {
    for (n, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5u32 {
                if bits & (0x10 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let px = x + (n as u32 * 6 + col) * scale + dx;
                            let py = y + row as u32 * scale + dy;
                            if px < img.width() && py < img.height() {
                                img.put_pixel(px, py, Rgb([0, 0, 0]));
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A label for a thickness in millimetres, three significant figures.
pub fn mm_label(mm: f64) -> String {
    if mm >= 100.0 {
        format!("{mm:.0}")
    } else if mm >= 10.0 {
        format!("{mm:.1}")
    } else if mm >= 1.0 {
        format!("{mm:.2}")
    } else {
        format!("{mm:.3}")
    }
}

/// The heat map of a heightfield, with a colour bar labelled in millimetres.
pub fn heat_map(hf: &Heightfield) -> RgbImage {
    let max = hf.max_thickness();
    let scale = (480 / hf.nu.max(hf.nv).max(1)).clamp(1, 64) as u32;
    let (w, h) = (hf.nu as u32 * scale, hf.nv as u32 * scale);
    let bar_w = 18;
    let margin = 8;
    let label_w = 6 * 2 * 6;
    let width = w + margin + bar_w + 6 + label_w + margin;
    let height = h.max(160) + 2 * margin;
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    for y in 0..h {
        let j = hf.nv - 1 - (y / scale) as usize;
        for x in 0..w {
            let i = (x / scale) as usize;
            let t = hf.thickness[j * hf.nu + i];
            img.put_pixel(x, y + margin, Rgb(colour(if max > 0.0 { t / max } else { 0.0 })));
        }
    }
    let bar_x = w + margin;
    let bar_h = h.max(160);
    for y in 0..bar_h {
        let c = Rgb(colour(1.0 - y as f64 / (bar_h - 1).max(1) as f64));
        for x in 0..bar_w {
            img.put_pixel(bar_x + x, y + margin, c);
        }
    }
    let text_x = bar_x + bar_w + 6;
    let max_mm = max * 1000.0;
    draw_text(&mut img, text_x, margin, &mm_label(max_mm), 2);
    draw_text(&mut img, text_x, margin + bar_h / 2 - 7, &mm_label(max_mm * 0.5), 2);
    draw_text(&mut img, text_x, margin + bar_h - 14, "0", 2);
    draw_text(&mut img, text_x, margin + 20, "mm", 2);
    img
}

/// The deviation colour of thickness `h` for the tolerance band `[lo, hi]` with `top` the colour bar's top:
/// blues below the band (darkest at no layer), a pale green within it, reds above it (darkest at `top`).
pub fn deviation_colour(h: f64, lo: f64, hi: f64, top: f64) -> [u8; 3] {
    let mix = |a: [u8; 3], b: [u8; 3], t: f64| {
        let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
        [0, 1, 2].map(|c| (a[c] as f64 + (b[c] as f64 - a[c] as f64) * t).round() as u8)
    };
    const DEEP_BLUE: [u8; 3] = [33, 102, 172];
    const PALE_BLUE: [u8; 3] = [171, 210, 233];
    const IN_BAND: [u8; 3] = [166, 219, 160];
    const PALE_RED: [u8; 3] = [244, 165, 130];
    const DEEP_RED: [u8; 3] = [178, 24, 43];
    if h < lo {
        mix(DEEP_BLUE, PALE_BLUE, if lo > 0.0 { h / lo } else { 1.0 })
    } else if h <= hi {
        IN_BAND
    } else {
        mix(PALE_RED, DEEP_RED, if top > hi { (h - hi) / (top - hi) } else { 1.0 })
    }
}

/// The deviation map of a target: the whole surface coloured by [`deviation_colour`] (cells outside the
/// target's region washed out), the region outlined in black, and a colour bar of thickness in
/// millimetres with the band's edges and the design thickness marked.
pub fn deviation_map(
    hf: &Heightfield,
    rect: &crate::physics::geometry::UvRect,
    target: &crate::targets::SprayTarget,
) -> RgbImage {
    let (lo, hi) = target.band_m();
    let top = (hi + (hi - lo).max(target.design_thickness_m * 0.5)).max(hf.max_thickness());
    let scale = (480 / hf.nu.max(hf.nv).max(1)).clamp(1, 64) as u32;
    let (w, h) = (hf.nu as u32 * scale, hf.nv as u32 * scale);
    let (bar_w, margin, label_w) = (18, 8, 6 * 2 * 6);
    let width = w + margin + bar_w + 6 + label_w + margin;
    let bar_h = h.max(200);
    let height = bar_h + 2 * margin;
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let wash = |c: [u8; 3]| c.map(|v| ((v as u32 + 2 * 255) / 3) as u8);
    for y in 0..h {
        let j = hf.nv - 1 - (y / scale) as usize;
        for x in 0..w {
            let i = (x / scale) as usize;
            let c = deviation_colour(hf.thickness[j * hf.nu + i], lo, hi, top);
            let inside = rect.cell_share(i, j, hf.du, hf.dv) > crate::targets::metrics::SLIVER;
            img.put_pixel(x, y + margin, Rgb(if inside { c } else { wash(c) }));
        }
    }
    // The region's outline, on the pixels of its edges.
    let px = |u: f64| ((u / hf.du) * scale as f64).round().clamp(0.0, (w.max(1) - 1) as f64) as u32;
    let py = |v: f64| margin + (h as f64 - (v / hf.dv) * scale as f64).round().clamp(0.0, (h.max(1) - 1) as f64) as u32;
    let (x0, x1, y0, y1) = (px(rect.min.x), px(rect.max.x), py(rect.max.y), py(rect.min.y));
    for x in x0..=x1 {
        for y in [y0, y1] {
            img.put_pixel(x, y, Rgb([0, 0, 0]));
        }
    }
    for y in y0..=y1 {
        for x in [x0, x1] {
            img.put_pixel(x, y, Rgb([0, 0, 0]));
        }
    }
    let bar_x = w + margin;
    let y_of = |t: f64| margin + ((1.0 - t / top) * (bar_h - 1) as f64).round() as u32;
    for y in 0..bar_h {
        let t = top * (1.0 - y as f64 / (bar_h - 1) as f64);
        let c = Rgb(deviation_colour(t, lo, hi, top));
        for x in 0..bar_w {
            img.put_pixel(bar_x + x, y + margin, c);
        }
    }
    let text_x = bar_x + bar_w + 6;
    let mut last_label_y: Option<u32> = None;
    // Labels from the top down, each kept clear of the one above it.
    for t in [top, hi, target.design_thickness_m, lo, 0.0] {
        let y = y_of(t).saturating_sub(7).min(margin + bar_h - 14);
        if last_label_y.is_some_and(|last| y < last + 18) {
            continue;
        }
        for x in bar_x..bar_x + bar_w {
            img.put_pixel(x, y_of(t).min(margin + bar_h - 1), Rgb([0, 0, 0]));
        }
        draw_text(&mut img, text_x, y, &mm_label(t * 1000.0), 2);
        last_label_y = Some(y);
    }
    draw_text(&mut img, text_x, margin + bar_h / 2 + 20, "mm", 2);
    img
}

/// The hit counts as a 16-bit greyscale image, oriented like [`heat_map`].
pub fn hit_count_image(hf: &Heightfield) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    ImageBuffer::from_fn(hf.nu as u32, hf.nv as u32, |x, y| {
        let j = hf.nv - 1 - y as usize;
        Luma([hf.hits[j * hf.nu + x as usize].min(u16::MAX as u32) as u16])
    })
}

pub(crate) fn png_rgb(img: &RgbImage, path: &Path) -> Result<Vec<u8>, ExportError> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)
        .map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })?;
    Ok(out)
}

pub(crate) fn png_l16(img: &ImageBuffer<Luma<u16>, Vec<u16>>, path: &Path) -> Result<Vec<u8>, ExportError> {
    // PNG stores 16-bit samples big-endian; the encoder takes native-endian bytes.
    let bytes: Vec<u8> = img.as_raw().iter().flat_map(|v| v.to_ne_bytes()).collect();
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&bytes, img.width(), img.height(), image::ExtendedColorType::L16)
        .map_err(|e| ExportError::Encode { path: path.to_owned(), message: e.to_string() })?;
    Ok(out)
}
