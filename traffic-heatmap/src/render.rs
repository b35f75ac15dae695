//! Normalisation, colour maps, transparency, satellite overlays and legends.

use image::{GrayImage, Luma, Rgb, RgbImage, Rgba, RgbaImage};
use serde::{Deserialize, Serialize};

use crate::{HeatMap, HeatMapError, Layer};

/// A perceptual colour map (from the `colorous` crate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColourMap {
    /// Turbo (d3's polynomial fit): blue for low values, red for high ones, as in the paper.
    #[default]
    Turbo,
    /// Viridis (matplotlib): dark purple to yellow, colour-blind safe, monotone lightness.
    Viridis,
}

impl ColourMap {
    /// The colour at `t` ∈ [0, 1] (clamped).
    pub fn colour(self, t: f64) -> [u8; 3] {
        let g = match self {
            ColourMap::Turbo => colorous::TURBO,
            ColourMap::Viridis => colorous::VIRIDIS,
        };
        g.eval_continuous(if t.is_nan() { 0.0 } else { t })
            .into_array()
    }

    /// 256 colours, entry `i` for `t = i / 255` (the paper's 0..255 intensities).
    pub fn lut(self) -> [[u8; 3]; 256] {
        std::array::from_fn(|i| self.colour(i as f64 / 255.0))
    }
}

/// How cell values become intensities `t` ∈ [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// `t = v / max`.
    Linear,
    /// `t = ln(1 + k·v/max) / ln(1 + k)`: shows rarely visited places beside hot spots;
    /// `k` is the dynamic range (a value `max / k` gets `t = ln 2 / ln(1 + k)`).
    Log {
        /// `k > 0`, default 1000.
        dynamic_range: f32,
    },
}

impl Normalisation {
    /// Logarithmic normalisation with a dynamic range of 1000.
    pub fn log() -> Self {
        Normalisation::Log {
            dynamic_range: 1000.0,
        }
    }

    /// Intensity of `value` when `max` maps to 1 (0 for `max ≤ 0`), clamped to [0, 1].
    pub fn apply(self, value: f32, max: f32) -> f32 {
        if !(max > 0.0 && value > 0.0) {
            return 0.0;
        }
        let r = value / max;
        let t = match self {
            Normalisation::Linear => r,
            Normalisation::Log { dynamic_range: k } => (k * r).ln_1p() / k.ln_1p(),
        };
        t.clamp(0.0, 1.0)
    }

    /// The value whose intensity is `t` (for legend ticks).
    pub fn invert(self, t: f32, max: f32) -> f32 {
        let t = t.clamp(0.0, 1.0);
        match self {
            Normalisation::Linear => t * max,
            Normalisation::Log { dynamic_range: k } => (t * k.ln_1p()).exp_m1() / k * max,
        }
    }
}

/// How a layer is drawn: colour map, normalisation and transparency.
///
/// Opacity grows linearly from 0 at `transparent_below` to `opacity` at `opaque_above`
/// (intensities), so empty and rarely visited places leave the background visible.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RenderOptions {
    /// The colour map.
    pub colour_map: ColourMap,
    /// Linear or logarithmic.
    pub normalisation: Normalisation,
    /// The value drawn at full intensity; `None` = the layer's maximum.
    pub max_value: Option<f32>,
    /// Intensities at or below this are fully transparent (default 0.02).
    pub transparent_below: f32,
    /// Intensities at or above this get the full `opacity` (default 0.25).
    pub opaque_above: f32,
    /// Largest opacity of the heat colours over a background (default 0.8).
    pub opacity: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            colour_map: ColourMap::Turbo,
            normalisation: Normalisation::Linear,
            max_value: None,
            transparent_below: 0.02,
            opaque_above: 0.25,
            opacity: 0.8,
        }
    }
}

impl RenderOptions {
    /// Sets the colour map.
    pub fn colour_map(mut self, colour_map: ColourMap) -> Self {
        self.colour_map = colour_map;
        self
    }

    /// Sets the normalisation.
    pub fn normalisation(mut self, normalisation: Normalisation) -> Self {
        self.normalisation = normalisation;
        self
    }

    /// Fixes the value drawn at full intensity (to compare maps on one scale).
    pub fn max_value(mut self, max_value: f32) -> Self {
        self.max_value = Some(max_value);
        self
    }

    /// Sets the transparency ramp: 0 at or below `transparent_below`, `opacity` from
    /// `opaque_above` on.
    pub fn transparency(mut self, transparent_below: f32, opaque_above: f32, opacity: f32) -> Self {
        self.transparent_below = transparent_below;
        self.opaque_above = opaque_above;
        self.opacity = opacity;
        self
    }

    /// Checks the numbers; rendering functions call it.
    pub fn validate(&self) -> Result<(), HeatMapError> {
        let bad = |m: String| Err(HeatMapError::InvalidConfig(m));
        if let Normalisation::Log { dynamic_range } = self.normalisation
            && !(dynamic_range.is_finite() && dynamic_range > 0.0)
        {
            return bad(format!(
                "log dynamic range must be positive, got {dynamic_range}"
            ));
        }
        if let Some(m) = self.max_value
            && !(m.is_finite() && m > 0.0)
        {
            return bad(format!("max_value must be positive, got {m}"));
        }
        let (lo, hi, a) = (self.transparent_below, self.opaque_above, self.opacity);
        if !(0.0..=1.0).contains(&lo) || !(lo..=1.0).contains(&hi) || !(0.0..=1.0).contains(&a) {
            return bad(format!(
                "transparency needs 0 ≤ transparent_below ({lo}) ≤ opaque_above ({hi}) ≤ 1 and \
                 opacity ({a}) in [0, 1]"
            ));
        }
        Ok(())
    }

    /// Opacity at intensity `t`.
    pub fn alpha(&self, t: f32) -> f32 {
        if t <= self.transparent_below {
            0.0
        } else if t >= self.opaque_above {
            self.opacity
        } else {
            self.opacity * (t - self.transparent_below)
                / (self.opaque_above - self.transparent_below)
        }
    }

    /// The value at full intensity for `layer` of `heat`.
    pub fn resolved_max(&self, heat: &HeatMap, layer: Layer) -> f32 {
        self.max_value.unwrap_or_else(|| heat.max_value(layer))
    }
}

/// Precomputed colour + alpha per 0..255 intensity.
pub(crate) struct Palette {
    rgba: [[u8; 4]; 256],
    normalisation: Normalisation,
    max: f32,
}

impl Palette {
    pub(crate) fn new(opts: &RenderOptions, max: f32) -> Self {
        let lut = opts.colour_map.lut();
        let rgba = std::array::from_fn(|i| {
            let [r, g, b] = lut[i];
            let a = (opts.alpha(i as f32 / 255.0) * 255.0).round() as u8;
            [r, g, b, a]
        });
        Self {
            rgba,
            normalisation: opts.normalisation,
            max,
        }
    }

    pub(crate) fn intensity(&self, value: f32) -> u8 {
        (self.normalisation.apply(value, self.max) * 255.0).round() as u8
    }

    pub(crate) fn rgba(&self, value: f32) -> [u8; 4] {
        self.rgba[self.intensity(value) as usize]
    }

    /// Alpha-blends the colour of `value` over `base`.
    pub(crate) fn blend(&self, base: [u8; 3], value: f32) -> [u8; 3] {
        let [r, g, b, a] = self.rgba(value);
        if a == 0 {
            return base;
        }
        let a = f32::from(a) / 255.0;
        let mix = |bg: u8, fg: u8| (f32::from(bg) * (1.0 - a) + f32::from(fg) * a).round() as u8;
        [mix(base[0], r), mix(base[1], g), mix(base[2], b)]
    }
}

/// The paper's 0..255 intensity image of a layer, one pixel per cell.
pub fn intensity_image(
    heat: &HeatMap,
    layer: Layer,
    opts: &RenderOptions,
) -> Result<GrayImage, HeatMapError> {
    opts.validate()?;
    let palette = Palette::new(opts, opts.resolved_max(heat, layer));
    let g = heat.geometry();
    let values = heat.values(layer);
    let mut img = GrayImage::new(g.width_cells as u32, g.height_cells as u32);
    for (px, v) in img.pixels_mut().zip(values) {
        *px = Luma([palette.intensity(v)]);
    }
    Ok(img)
}

/// A layer as a colour image with transparency (RGBA), one pixel per cell.
pub fn render_rgba(
    heat: &HeatMap,
    layer: Layer,
    opts: &RenderOptions,
) -> Result<RgbaImage, HeatMapError> {
    opts.validate()?;
    let palette = Palette::new(opts, opts.resolved_max(heat, layer));
    let g = heat.geometry();
    let values = heat.values(layer);
    let mut img = RgbaImage::new(g.width_cells as u32, g.height_cells as u32);
    for (px, v) in img.pixels_mut().zip(values) {
        *px = Rgba(palette.rgba(v));
    }
    Ok(img)
}

/// A layer blended over the satellite image it was accumulated on (same size as the image;
/// coarser grids are sampled bilinearly at each pixel).
pub fn overlay_on_satellite(
    heat: &HeatMap,
    layer: Layer,
    satellite: &RgbImage,
    opts: &RenderOptions,
) -> Result<RgbImage, HeatMapError> {
    opts.validate()?;
    let g = heat.geometry();
    if satellite.dimensions() != (g.satellite_size[0], g.satellite_size[1]) {
        return Err(HeatMapError::ImageSize(format!(
            "satellite image is {}×{} but the heat map was built for {}×{}",
            satellite.width(),
            satellite.height(),
            g.satellite_size[0],
            g.satellite_size[1]
        )));
    }
    let palette = Palette::new(opts, opts.resolved_max(heat, layer));
    let mut out = satellite.clone();
    for (x, y, px) in out.enumerate_pixels_mut() {
        let [u, v] = g.pixel_to_cell(f64::from(x), f64::from(y));
        *px = Rgb(palette.blend(px.0, heat.sample(layer, u, v)));
    }
    Ok(out)
}

/// Where [`draw_legend`] puts the colour bar.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Corner {
    /// Top left.
    TopLeft,
    /// Top right.
    #[default]
    TopRight,
    /// Bottom left.
    BottomLeft,
    /// Bottom right.
    BottomRight,
}

/// Ticks of a legend from 0 to `max`: values and their intensities.
pub fn legend_ticks(opts: &RenderOptions, max: f32) -> Vec<(f32, f32)> {
    match opts.normalisation {
        Normalisation::Linear => (0..=4)
            .map(|i| {
                let t = i as f32 / 4.0;
                (t * max, t)
            })
            .collect(),
        Normalisation::Log { .. } => {
            // Decades below the maximum while they stay above ~5 % intensity.
            let mut ticks = vec![(max, 1.0)];
            let mut v = max / 10.0;
            while ticks.len() < 6 {
                let t = opts.normalisation.apply(v, max);
                if t < 0.05 {
                    break;
                }
                ticks.push((v, t));
                v /= 10.0;
            }
            ticks.push((0.0, 0.0));
            ticks.reverse();
            ticks
        }
    }
}

/// Formats a legend or axis number with at most three significant digits.
pub fn format_value(v: f32) -> String {
    let a = v.abs();
    if a == 0.0 {
        return "0".into();
    }
    if !(0.01..100_000.0).contains(&a) {
        let s = format!("{v:.1e}");
        return s.replace(".0e", "e");
    }
    let decimals = if a >= 100.0 {
        0
    } else if a >= 10.0 {
        1
    } else if a >= 1.0 {
        2
    } else {
        3
    };
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Draws a vertical colour bar with value labels into a corner of `image` (the raster legend
/// for PNG outputs; [`legend_svg`] makes one with a title for reports).
pub fn draw_legend(
    image: &mut RgbImage,
    opts: &RenderOptions,
    max_value: f32,
    corner: Corner,
) -> Result<(), HeatMapError> {
    opts.validate()?;
    let ticks = legend_ticks(opts, max_value);
    let labels: Vec<String> = ticks.iter().map(|(v, _)| format_value(*v)).collect();
    // Glyphs grow with the image so the legend stays readable on large frames.
    let scale = image.height().div_ceil(400).clamp(1, 4);
    let glyph_w = 4 * scale;
    let label_w = labels.iter().map(|l| l.len() as u32).max().unwrap_or(1) * glyph_w;
    let bar_h = (image.height() / 3).clamp(40, 256);
    let (bar_w, pad) = (8 * scale, 4 * scale);
    let box_w = pad + bar_w + pad + 2 * scale + label_w + pad;
    let box_h = pad + bar_h + pad + 5 * scale;
    if box_w + 2 > image.width() || box_h + 2 > image.height() {
        return Err(HeatMapError::ImageSize(format!(
            "image {}×{} is too small for a {box_w}×{box_h} legend",
            image.width(),
            image.height()
        )));
    }
    let (x0, y0) = match corner {
        Corner::TopLeft => (2, 2),
        Corner::TopRight => (image.width() - box_w - 2, 2),
        Corner::BottomLeft => (2, image.height() - box_h - 2),
        Corner::BottomRight => (image.width() - box_w - 2, image.height() - box_h - 2),
    };
    // Darkened backdrop so labels read on any background.
    for y in y0..y0 + box_h {
        for x in x0..x0 + box_w {
            let p = image.get_pixel_mut(x, y);
            p.0 = p.0.map(|c| c / 4);
        }
    }
    let lut = opts.colour_map.lut();
    let (bar_x, bar_y) = (x0 + pad, y0 + pad + (5 * scale) / 2);
    for dy in 0..bar_h {
        let t = 1.0 - dy as f32 / (bar_h - 1) as f32;
        let c = lut[(t * 255.0).round() as usize];
        for dx in 0..bar_w {
            image.put_pixel(bar_x + dx, bar_y + dy, Rgb(c));
        }
    }
    let white = Rgb([255, 255, 255]);
    for ((_, t), label) in ticks.iter().zip(&labels) {
        let y = bar_y + ((1.0 - t) * (bar_h - 1) as f32).round() as u32;
        for dx in 0..2 * scale {
            image.put_pixel(bar_x + bar_w + dx, y, white);
        }
        let ty = y.saturating_sub(2 * scale).max(y0);
        draw_text(
            image,
            bar_x + bar_w + 2 * scale + scale,
            ty,
            label,
            scale,
            white,
        );
    }
    Ok(())
}

/// 3×5 bitmap glyphs for numbers (rows top to bottom, bit 2 = left column).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        'e' => [0, 7, 7, 4, 7],
        _ => return None,
    })
}

fn draw_text(image: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, colour: Rgb<u8>) {
    for (i, c) in text.chars().enumerate() {
        let Some(rows) = glyph(c) else { continue };
        let gx = x + i as u32 * 4 * scale;
        for (ry, bits) in rows.iter().enumerate() {
            for col in 0..3u32 {
                if bits & (4 >> col) == 0 {
                    continue;
                }
                for sy in 0..scale {
                    for sx in 0..scale {
                        let (px, py) = (gx + col * scale + sx, y + ry as u32 * scale + sy);
                        if px < image.width() && py < image.height() {
                            image.put_pixel(px, py, colour);
                        }
                    }
                }
            }
        }
    }
}

/// A standalone SVG legend: title, colour bar and labelled ticks (`unit` follows the title,
/// e.g. `"stamps per cell"`).
pub fn legend_svg(opts: &RenderOptions, max_value: f32, title: &str, unit: &str) -> String {
    let (w, h, bar_x, bar_y, bar_w, bar_h) = (220.0, 310.0, 20.0, 52.0, 24.0, 240.0);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
         font-family=\"sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    // Stripes rather than a gradient: every SVG renderer draws them the same.
    const STRIPES: usize = 64;
    let stripe_h = bar_h / STRIPES as f64;
    for i in 0..STRIPES {
        let t = (i as f64 + 0.5) / STRIPES as f64;
        let [r, g, b] = opts.colour_map.colour(t);
        s += &format!(
            "<rect x=\"{bar_x}\" y=\"{:.2}\" width=\"{bar_w}\" height=\"{:.2}\" fill=\"#{r:02x}{g:02x}{b:02x}\"/>\n",
            bar_y + bar_h - (i + 1) as f64 * stripe_h,
            stripe_h + 0.6
        );
    }
    s += &format!(
        "<text x=\"{bar_x}\" y=\"18\" font-size=\"14\" font-weight=\"bold\">{}</text>\n\
         <text x=\"{bar_x}\" y=\"33\" font-size=\"11\" fill=\"#444\">{}{}</text>\n",
        crate::chart::escape(title),
        crate::chart::escape(unit),
        if matches!(opts.normalisation, Normalisation::Log { .. }) {
            " (log scale)"
        } else {
            ""
        }
    );
    s += &format!(
        "<rect x=\"{bar_x}\" y=\"{bar_y}\" width=\"{bar_w}\" height=\"{bar_h}\" fill=\"none\" stroke=\"#333\"/>\n"
    );
    for (v, t) in legend_ticks(opts, max_value) {
        let y = bar_y + (1.0 - f64::from(t)) * bar_h;
        s += &format!(
            "<line x1=\"{}\" y1=\"{y:.1}\" x2=\"{}\" y2=\"{y:.1}\" stroke=\"#333\"/>\
             <text x=\"{}\" y=\"{:.1}\" font-size=\"12\">{}</text>\n",
            bar_x + bar_w,
            bar_x + bar_w + 6.0,
            bar_x + bar_w + 10.0,
            y + 4.0,
            format_value(v)
        );
    }
    s += "</svg>\n";
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HeatSample;

    fn close(a: [u8; 3], b: [u8; 3], tol: i32) -> bool {
        a.iter()
            .zip(b)
            .all(|(x, y)| (i32::from(*x) - i32::from(y)).abs() <= tol)
    }

    /// d3's turbo polynomial, evaluated independently of the colour-map crate.
    fn d3_turbo(t: f64) -> [u8; 3] {
        let r =
            34.61 + t * (1172.33 - t * (10793.56 - t * (33300.12 - t * (38394.49 - t * 14825.05))));
        let g = 23.31 + t * (557.33 + t * (1225.33 - t * (3574.96 - t * (1073.77 + t * 707.56))));
        let b = 27.2 + t * (3211.1 - t * (15327.97 - t * (27814.0 - t * (22569.18 - t * 6838.66))));
        [r, g, b].map(|c| c.clamp(0.0, 255.0).round() as u8)
    }

    #[test]
    fn colour_maps_match_published_anchor_colours() {
        // matplotlib viridis: #440154, #21918c, #fde725.
        assert!(close(ColourMap::Viridis.colour(0.0), [0x44, 0x01, 0x54], 1));
        assert!(close(ColourMap::Viridis.colour(0.5), [0x21, 0x91, 0x8c], 1));
        assert!(close(ColourMap::Viridis.colour(1.0), [0xfd, 0xe7, 0x25], 1));
        for t in [0.0, 0.25, 0.5, 0.75, 1.0] {
            assert!(close(ColourMap::Turbo.colour(t), d3_turbo(t), 1), "{t}");
        }
        // Turbo is blue-ish low and red-ish high, as the paper asks.
        let [r, _, b] = ColourMap::Turbo.colour(0.25);
        assert!(b > 200 && r < 60);
        let [r, g, _] = ColourMap::Turbo.colour(0.8);
        assert!(r > 240 && g < 130);
    }

    #[test]
    fn normalisations_hit_their_defining_values() {
        let lin = Normalisation::Linear;
        assert_eq!(lin.apply(5.0, 10.0), 0.5);
        assert_eq!(lin.apply(20.0, 10.0), 1.0);
        assert_eq!(lin.apply(1.0, 0.0), 0.0);
        let log = Normalisation::log();
        assert!((log.apply(10.0, 10.0) - 1.0).abs() < 1e-6);
        // max / 1000 → ln 2 / ln 1001.
        let expected = 2f32.ln() / 1001f32.ln();
        assert!((log.apply(0.01, 10.0) - expected).abs() < 1e-6);
        assert!((log.invert(expected, 10.0) - 0.01).abs() < 1e-6);
        assert!((lin.invert(0.25, 8.0) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn rendering_gives_expected_colours_and_transparency_at_known_values() {
        // A 5×1 strip whose cells hold 0, 0.01, 0.5, 1 and 2 (2 is clipped by max = 1).
        let mut h = HeatMap::builder(5, 1).kernel_size(1).build().unwrap();
        for (x, w) in [(1.0, 0.01), (2.0, 0.5), (3.0, 1.0), (4.0, 2.0)] {
            h.add_frame(&[HeatSample::at_pixel(Layer::Pedestrians, x, 0.0).weighted(w)])
                .unwrap();
        }
        let opts = RenderOptions::default()
            .colour_map(ColourMap::Viridis)
            .max_value(1.0);
        let img = render_rgba(&h, Layer::Pedestrians, &opts).unwrap();
        let px = |x| img.get_pixel(x, 0).0;
        assert_eq!(px(0)[3], 0, "empty cell is transparent");
        assert_eq!(px(1)[3], 0, "1 % is below the 2 % threshold");
        // 0.5 → intensity 128 → viridis(128/255) ≈ #21918c, full opacity 0.8·255 = 204.
        assert!(close([px(2)[0], px(2)[1], px(2)[2]], [0x21, 0x91, 0x8c], 1));
        assert_eq!(px(2)[3], 204);
        assert!(close([px(3)[0], px(3)[1], px(3)[2]], [0xfd, 0xe7, 0x25], 1));
        assert_eq!(px(4), px(3));
        // Intensity image: the paper's 0..255 normalisation.
        let gray = intensity_image(&h, Layer::Pedestrians, &opts).unwrap();
        let g: Vec<u8> = gray.pixels().map(|p| p.0[0]).collect();
        assert_eq!(g, vec![0, 3, 128, 255, 255]);
        // Transparency ramp halfway between 0.02 and 0.25.
        assert!((opts.alpha(0.135) - 0.4).abs() < 1e-6);
    }

    #[test]
    fn overlay_blends_over_the_satellite_and_checks_its_size() {
        let mut h = HeatMap::builder(4, 4).kernel_size(1).build().unwrap();
        h.add_frame(&[HeatSample::at_pixel(Layer::Speeding, 1.0, 2.0)])
            .unwrap();
        let sat = RgbImage::from_pixel(4, 4, Rgb([100, 100, 100]));
        let opts = RenderOptions::default().transparency(0.02, 0.25, 0.5);
        let out = overlay_on_satellite(&h, Layer::Speeding, &sat, &opts).unwrap();
        assert_eq!(out.get_pixel(0, 0).0, [100, 100, 100]);
        let [r, g, b] = d3_turbo(1.0);
        let mix = |c: u8| ((100.0 + f32::from(c)) / 2.0).round() as u8;
        let got = out.get_pixel(1, 2).0;
        assert!(close(got, [mix(r), mix(g), mix(b)], 1), "{got:?}");
        let wrong = RgbImage::new(5, 4);
        assert!(matches!(
            overlay_on_satellite(&h, Layer::Speeding, &wrong, &opts),
            Err(HeatMapError::ImageSize(_))
        ));
    }

    #[test]
    fn legends_are_drawn_and_labelled() {
        let opts = RenderOptions::default();
        let ticks = legend_ticks(&opts, 40.0);
        assert_eq!(
            ticks.iter().map(|t| t.0).collect::<Vec<_>>(),
            vec![0.0, 10.0, 20.0, 30.0, 40.0]
        );
        let log_ticks = legend_ticks(
            &RenderOptions::default().normalisation(Normalisation::log()),
            1000.0,
        );
        assert_eq!(
            log_ticks.iter().map(|t| t.0).collect::<Vec<_>>(),
            vec![0.0, 1.0, 10.0, 100.0, 1000.0]
        );
        let mut img = RgbImage::from_pixel(300, 200, Rgb([200, 200, 200]));
        draw_legend(&mut img, &opts, 40.0, Corner::TopRight).unwrap();
        // The top of the bar is turbo(1), the backdrop darkened, the far corner untouched.
        let top = img
            .get_pixel(300 - 2 - legend_box_width(&opts, 40.0) + 4, 2 + 4 + 2)
            .0;
        assert!(close(top, d3_turbo(1.0), 1), "{top:?}");
        assert_eq!(img.get_pixel(0, 199).0, [200, 200, 200]);
        let mut tiny = RgbImage::new(10, 10);
        assert!(draw_legend(&mut tiny, &opts, 1.0, Corner::TopLeft).is_err());
        let svg = legend_svg(&opts, 40.0, "Pedestrians", "stamps per cell");
        assert!(
            svg.contains(">Pedestrians<")
                && svg.contains(">40<")
                && svg.matches("<rect").count() == 66
        );
    }

    fn legend_box_width(opts: &RenderOptions, max: f32) -> u32 {
        let n = legend_ticks(opts, max)
            .iter()
            .map(|(v, _)| format_value(*v).len() as u32)
            .max()
            .unwrap();
        4 + 8 + 4 + 2 + n * 4 + 4
    }

    #[test]
    fn numbers_format_compactly() {
        assert_eq!(format_value(0.0), "0");
        assert_eq!(format_value(12.5), "12.5");
        assert_eq!(format_value(1234.0), "1234");
        assert_eq!(format_value(0.125), "0.125");
        assert_eq!(format_value(2.0), "2");
        assert_eq!(format_value(0.001), "1e-3");
        assert_eq!(format_value(250_000.0), "2.5e5");
    }
}
