//! Small SVG line charts with axes, ticks, grid, labels and a legend.
//!
//! Hand-written rather than `plotters`: the charts need ~300 lines, come out byte-for-byte
//! deterministic (testable as text, diff-friendly in reports), need no font files, and keep
//! this crate's dependency tree small.

use std::fmt::Write as _;
use std::path::Path;

use crate::{HeatMapError, atomic_write};

/// Tableau-10 colours, distinguishable and print-friendly.
const PALETTE: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];
const MARGIN_LEFT: f64 = 72.0;
const MARGIN_RIGHT: f64 = 24.0;
const MARGIN_TOP: f64 = 44.0;
const MARGIN_BOTTOM: f64 = 56.0;

/// One named line; a non-finite `y` breaks the line (a gap).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// `[x, y]` points in drawing order.
    pub points: Vec<[f64; 2]>,
}

/// A line chart, rendered to SVG by [`LineChart::to_svg`].
#[derive(Debug, Clone, PartialEq)]
pub struct LineChart {
    title: String,
    x_label: String,
    y_label: String,
    size: [f64; 2],
    series: Vec<Series>,
}

impl LineChart {
    /// An empty 800×400 chart with a title.
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: String::new(),
            y_label: String::new(),
            size: [800.0, 400.0],
            series: Vec::new(),
        }
    }

    /// Sets the x-axis label (with its unit, e.g. `"time (s)"`).
    pub fn x_label(mut self, label: impl Into<String>) -> Self {
        self.x_label = label.into();
        self
    }

    /// Sets the y-axis label.
    pub fn y_label(mut self, label: impl Into<String>) -> Self {
        self.y_label = label.into();
        self
    }

    /// Sets the size in pixels (at least 240×160).
    pub fn size(mut self, width: u32, height: u32) -> Self {
        self.size = [f64::from(width.max(240)), f64::from(height.max(160))];
        self
    }

    /// Adds a line.
    pub fn series(mut self, name: impl Into<String>, points: Vec<[f64; 2]>) -> Self {
        self.series.push(Series {
            name: name.into(),
            points,
        });
        self
    }

    /// The lines added so far.
    pub fn lines(&self) -> &[Series] {
        &self.series
    }

    /// The axis ranges and tick steps: `([x_lo, x_hi, x_step], [y_lo, y_hi, y_step])`.
    /// y always includes 0 (counts and speeds are read against zero).
    pub fn axes(&self) -> ([f64; 3], [f64; 3]) {
        let finite = || {
            self.series
                .iter()
                .flat_map(|s| s.points.iter())
                .filter(|p| p[0].is_finite() && p[1].is_finite())
        };
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, 0.0f64, f64::MIN);
        for p in finite() {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
            y1 = y1.max(p[1]);
        }
        if x0 > x1 {
            (x0, x1) = (0.0, 1.0);
        }
        if y1 < y0 {
            y1 = 1.0;
        }
        if x1 == x0 {
            (x0, x1) = (x0 - 0.5, x1 + 0.5);
        }
        if y1 == y0 {
            y1 = y0 + 1.0;
        }
        // Headroom so a line at the maximum does not run along the frame.
        y1 += 0.05 * (y1 - y0);
        let xs = nice_step(x1 - x0, 8);
        let ys = nice_step(y1 - y0, 6);
        // Both axes end on ticks, so the last value has a label to read against.
        (
            [(x0 / xs).floor() * xs, (x1 / xs).ceil() * xs, xs],
            [(y0 / ys).floor() * ys, (y1 / ys).ceil() * ys, ys],
        )
    }

    /// The chart as a standalone SVG document.
    pub fn to_svg(&self) -> String {
        let [w, h] = self.size;
        let (pl, pr, pt, pb) = (MARGIN_LEFT, w - MARGIN_RIGHT, MARGIN_TOP, h - MARGIN_BOTTOM);
        let ([x0, x1, xs], [y0, y1, ys]) = self.axes();
        let sx = |x: f64| pl + (x - x0) / (x1 - x0) * (pr - pl);
        let sy = |y: f64| pb - (y - y0) / (y1 - y0) * (pb - pt);
        let mut s = String::new();
        let _ = writeln!(
            s,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
             viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
             <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
             <text x=\"{:.1}\" y=\"24\" font-size=\"16\" font-weight=\"bold\" text-anchor=\"middle\">{}</text>",
            w / 2.0,
            escape(&self.title)
        );
        // Grid and tick labels.
        let _ = writeln!(s, "<g stroke=\"#e0e0e0\" stroke-width=\"1\">");
        let x_ticks = ticks(x0, x1, xs);
        let y_ticks = ticks(y0, y1, ys);
        for &x in &x_ticks {
            let _ = writeln!(
                s,
                "<line x1=\"{0:.1}\" y1=\"{pt}\" x2=\"{0:.1}\" y2=\"{pb}\"/>",
                sx(x)
            );
        }
        for &y in &y_ticks {
            let _ = writeln!(
                s,
                "<line x1=\"{pl}\" y1=\"{0:.1}\" x2=\"{pr}\" y2=\"{0:.1}\"/>",
                sy(y)
            );
        }
        let _ = writeln!(s, "</g>\n<g fill=\"#333\">");
        for &x in &x_ticks {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                sx(x),
                pb + 16.0,
                tick_label(x, xs)
            );
        }
        for &y in &y_ticks {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                pl - 6.0,
                sy(y) + 4.0,
                tick_label(y, ys)
            );
        }
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" font-size=\"13\">{}</text>\n\
             <text transform=\"translate({:.1},{:.1}) rotate(-90)\" text-anchor=\"middle\" \
             font-size=\"13\">{}</text>\n</g>",
            (pl + pr) / 2.0,
            h - 14.0,
            escape(&self.x_label),
            18.0,
            (pt + pb) / 2.0,
            escape(&self.y_label)
        );
        // Axes.
        let _ = writeln!(
            s,
            "<path d=\"M{pl},{pt} V{pb} H{pr}\" fill=\"none\" stroke=\"#333\" stroke-width=\"1.2\"/>"
        );
        // Lines, broken at gaps; isolated points become dots.
        for (i, series) in self.series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            for run in series
                .points
                .split(|p| !(p[0].is_finite() && p[1].is_finite()))
                .filter(|r| !r.is_empty())
            {
                if run.len() == 1 {
                    let _ = writeln!(
                        s,
                        "<circle cx=\"{:.2}\" cy=\"{:.2}\" r=\"2.5\" fill=\"{colour}\"/>",
                        sx(run[0][0]),
                        sy(run[0][1])
                    );
                    continue;
                }
                let pts: Vec<String> = run
                    .iter()
                    .map(|p| format!("{:.2},{:.2}", sx(p[0]), sy(p[1])))
                    .collect();
                let _ = writeln!(
                    s,
                    "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.8\" \
                     stroke-linejoin=\"round\" points=\"{}\"/>",
                    pts.join(" ")
                );
            }
        }
        // Legend, top right inside the plot.
        if !self.series.is_empty() {
            let longest = self
                .series
                .iter()
                .map(|s| s.name.chars().count())
                .max()
                .unwrap_or(0);
            let lw = 34.0 + 7.0 * longest as f64;
            let lh = 8.0 + 18.0 * self.series.len() as f64;
            let (lx, ly) = (pr - lw - 8.0, pt + 8.0);
            let _ = writeln!(
                s,
                "<rect x=\"{lx:.1}\" y=\"{ly:.1}\" width=\"{lw:.1}\" height=\"{lh:.1}\" fill=\"white\" \
                 fill-opacity=\"0.85\" stroke=\"#999\"/>"
            );
            for (i, series) in self.series.iter().enumerate() {
                let y = ly + 16.0 + 18.0 * i as f64;
                let _ = writeln!(
                    s,
                    "<line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"{}\" stroke-width=\"3\"/>\
                     <text x=\"{:.1}\" y=\"{:.1}\">{}</text>",
                    lx + 6.0,
                    y - 4.0,
                    lx + 26.0,
                    y - 4.0,
                    PALETTE[i % PALETTE.len()],
                    lx + 30.0,
                    y,
                    escape(&series.name)
                );
            }
        }
        if self
            .series
            .iter()
            .all(|s| s.points.iter().all(|p| !p[1].is_finite()))
        {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"#999\">no data</text>",
                (pl + pr) / 2.0,
                (pt + pb) / 2.0
            );
        }
        s.push_str("</svg>\n");
        s
    }

    /// Writes the SVG to `path` atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), HeatMapError> {
        let svg = self.to_svg();
        atomic_write(path.as_ref(), |w| {
            std::io::Write::write_all(w, svg.as_bytes())
        })
    }
}

/// A 1-2-5 step giving at most `max_ticks` intervals over `span`.
pub(crate) fn nice_step(span: f64, max_ticks: usize) -> f64 {
    let raw = span / max_ticks as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let nice = if norm <= 1.0 {
        1.0
    } else if norm <= 2.0 {
        2.0
    } else if norm <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

/// Multiples of `step` within `[lo, hi]` (with a little tolerance).
fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn tick_label(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    let s = format!("{v:.decimals$}");
    if s == "-0" { "0".into() } else { s }
}

/// Escapes text for SVG/XML.
pub(crate) fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps_follow_1_2_5() {
        assert_eq!(nice_step(10.0, 5), 2.0);
        assert_eq!(nice_step(100.0, 8), 20.0);
        assert_eq!(nice_step(0.7, 6), 0.2);
        assert_eq!(nice_step(37.0, 6), 10.0);
        assert_eq!(ticks(0.0, 10.0, 2.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(ticks(0.3, 1.0, 0.2).len(), 4);
        assert_eq!(tick_label(0.4, 0.2), "0.4");
        assert_eq!(tick_label(40.0, 10.0), "40");
    }

    #[test]
    fn chart_has_axes_ticks_labels_and_legend() {
        let chart = LineChart::new("Counts <demo>")
            .x_label("time (s)")
            .y_label("count")
            .series("cars", vec![[0.0, 1.0], [1.0, 3.0], [2.0, 7.0]])
            .series(
                "people & dogs",
                vec![[0.0, 0.0], [1.0, f64::NAN], [2.0, 2.0]],
            );
        let ([x0, x1, xs], [y0, y1, ys]) = chart.axes();
        assert_eq!((x0, x1, xs), (0.0, 2.0, 0.5));
        assert_eq!((y0, y1, ys), (0.0, 8.0, 2.0));
        let svg = chart.to_svg();
        assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
        assert!(svg.contains(">Counts &lt;demo&gt;<"));
        assert!(svg.contains(">time (s)<") && svg.contains(">count<"));
        assert!(svg.contains(">cars<") && svg.contains(">people &amp; dogs<"));
        // y ticks 0, 2, …, 8 and x ticks 0, 0.5, …, 2.
        for t in ["0", "2", "4", "6", "8", "0.5", "1.5"] {
            assert!(svg.contains(&format!(">{t}</text>")), "tick {t}");
        }
        // The gap splits the second series into two dots; the first is one polyline.
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert_eq!(svg.matches("<circle").count(), 2);
        // The first point (0, 1) is at the left axis, 1/8 up from the bottom.
        let y = 400.0 - MARGIN_BOTTOM - (400.0 - MARGIN_BOTTOM - MARGIN_TOP) / 8.0;
        assert!(
            svg.contains(&format!("points=\"{MARGIN_LEFT:.2},{y:.2} ")),
            "{svg}"
        );
    }

    #[test]
    fn empty_chart_says_no_data() {
        let svg = LineChart::new("x")
            .series("speed", vec![[0.0, f64::NAN]])
            .to_svg();
        assert!(svg.contains(">no data<"));
        assert!(svg.ends_with("</svg>\n"));
    }
}
