//! Plots, each written as SVG and PNG with `plotters` (text in DejaVu Sans, shipped in
//! `trainer/assets/` under its licence, so that no system font is needed), every file through a
//! temporary file renamed into place.

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are a valid TrueType font (shipped with the crate); a failure here would
        // only leave text undrawn, which the tests would see.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// The palette of the series, in order (blue, red, green, orange, purple, grey).
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(127, 127, 127),
];

/// A drawing that can be rendered on any plotters backend.
pub trait Figure {
    /// Size in pixels.
    fn size(&self) -> (u32, u32);
    /// Draws onto `root`.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>;
}

/// plotters' error, as text (its error type is generic over the backend).
pub fn perr<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plotting: {e:?}")
}

/// Writes `stem.svg` and `stem.png`.
pub fn save<F: Figure>(figure: &F, stem: &Path) -> anyhow::Result<()> {
    register_font();
    let size = figure.size();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        figure.draw(&root)?;
        root.present().map_err(perr)?;
    }
    let svg_path = stem.with_extension("svg");
    crate::files::write_atomic(&svg_path, svg.as_bytes())
        .with_context(|| format!("writing the plot {}", svg_path.display()))?;
    let png_path = stem.with_extension("png");
    let dir = png_path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!(
        ".{}.{}.tmp.png",
        png_path.file_stem().unwrap_or_default().to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        {
            let root = BitMapBackend::new(&tmp, size).into_drawing_area();
            root.fill(&WHITE).map_err(perr)?;
            figure.draw(&root)?;
            root.present().map_err(perr)?;
        }
        std::fs::rename(&tmp, &png_path)
            .with_context(|| format!("writing the plot {}", png_path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// One named curve of `(x, y)` points.
#[derive(Clone, Debug)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// Points in order of `x`.
    pub points: Vec<(f64, f64)>,
}

/// The finite range of values, padded; `(0, 1)` when there is none.
pub fn range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-9);
    (lo - pad * span, hi + pad * span)
}

/// A line chart of curves (optionally a logarithmic y axis) with optional horizontal lines.
#[derive(Clone, Debug)]
pub struct LinePlot {
    /// Title.
    pub title: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// The curves.
    pub curves: Vec<Curve>,
    /// Logarithmic y.
    pub log_y: bool,
    /// Dashed horizontal lines `(y, label)` (unlabelled ones stay out of the legend).
    pub hlines: Vec<(f64, String)>,
    /// A fixed y range instead of the data's.
    pub y_range: Option<(f64, f64)>,
}

fn finite(points: &[(f64, f64)], log_y: bool) -> Vec<(f64, f64)> {
    points
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite() && (!log_y || p.1 > 0.0))
        .collect()
}

/// Draws a line chart into `area` (shared by [`LinePlot`] and the stacked panels).
fn line_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &LinePlot,
    caption_size: u32,
) -> anyhow::Result<()> {
    let pts = || p.curves.iter().flat_map(|c| finite(&c.points, p.log_y));
    let (x0, x1) = match range(pts().map(|q| q.0), 0.0) {
        // A single x (a curve of one point): a unit-wide axis around it.
        (a, b) if b - a < 1e-6 => (a - 0.5, b + 0.5),
        r => r,
    };
    let ys = pts()
        .map(|q| q.1)
        .chain(p.hlines.iter().map(|h| h.0))
        .filter(|&y| !p.log_y || y > 0.0);
    let (y0, y1) = if let Some(r) = p.y_range {
        r
    } else if p.log_y {
        let (lo, hi) = range(ys, 0.0);
        (lo.max(1e-12) / 1.5, hi.max(1e-12) * 1.5)
    } else {
        range(ys, 0.05)
    };
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&p.title, ("sans-serif", caption_size))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(64);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(p.x_label.as_str())
                .y_desc(p.y_label.as_str())
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(perr)?;
            for (y, label) in &p.hlines {
                let style = RGBColor(90, 90, 90).stroke_width(1);
                let s = chart
                    .draw_series(DashedLineSeries::new(vec![(x0, *y), (x1, *y)], 6, 4, style))
                    .map_err(perr)?;
                if !label.is_empty() {
                    s.label(label.clone())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
                }
            }
            for (i, c) in p.curves.iter().enumerate() {
                let color = PALETTE[i % PALETTE.len()];
                let points = finite(&c.points, p.log_y);
                if points.len() == 1 {
                    // No line to draw through one point: mark it.
                    chart
                        .draw_series(points.iter().map(|&q| Circle::new(q, 4, color.filled())))
                        .map_err(perr)?;
                }
                chart
                    .draw_series(LineSeries::new(points, color.stroke_width(2)))
                    .map_err(perr)?
                    .label(c.label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(perr)?;
        }};
    }
    if p.log_y {
        body!(builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(perr)?);
    } else {
        body!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(perr)?);
    }
    Ok(())
}

impl Figure for LinePlot {
    fn size(&self) -> (u32, u32) {
        (800, 500)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        line_chart(root, self, 22)
    }
}

/// Line charts stacked vertically, sharing nothing but the figure.
#[derive(Clone, Debug)]
pub struct Stacked {
    /// The panels, top to bottom.
    pub panels: Vec<LinePlot>,
}

impl Figure for Stacked {
    fn size(&self) -> (u32, u32) {
        (900, 300 * self.panels.len().max(1) as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let areas = root.split_evenly((self.panels.len().max(1), 1));
        for (p, a) in self.panels.iter().zip(&areas) {
            line_chart(a, p, 18)?;
        }
        Ok(())
    }
}

/// An oriented rectangle to draw: centre, heading, length, width, colour index, filled.
#[derive(Clone, Copy, Debug)]
pub struct Shape {
    /// Centre x, m.
    pub cx: f64,
    /// Centre y, m.
    pub cy: f64,
    /// Heading, rad.
    pub heading: f64,
    /// Length, m.
    pub length: f64,
    /// Width, m.
    pub width: f64,
    /// Index into [`PALETTE`] (or `usize::MAX` for black).
    pub color: usize,
}

impl Shape {
    fn corners(&self) -> Vec<(f64, f64)> {
        let (s, c) = self.heading.sin_cos();
        let (hl, hw) = (self.length / 2.0, self.width / 2.0);
        [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw), (hl, hw)]
            .iter()
            .map(|&(a, b)| (self.cx + a * c - b * s, self.cy + a * s + b * c))
            .collect()
    }
}

fn color_of(i: usize) -> RGBColor {
    if i == usize::MAX {
        BLACK
    } else {
        PALETTE[i % PALETTE.len()]
    }
}

/// A top-down road view: lane lines, paths, circles (the safety disks), vehicle rectangles.
#[derive(Clone, Debug)]
pub struct RoadView {
    /// Title.
    pub title: String,
    /// Paths, one colour each in palette order (black for the obstacle's, if labelled so).
    pub paths: Vec<Curve>,
    /// Circles `(cx, cy, r)`, drawn dashed grey.
    pub circles: Vec<(f64, f64, f64)>,
    /// Rectangles.
    pub shapes: Vec<Shape>,
    /// x range, m.
    pub x_range: (f64, f64),
    /// y range, m.
    pub y_range: (f64, f64),
    /// Lane boundaries `y`, drawn as thin grey lines.
    pub lanes: Vec<f64>,
}

impl RoadView {
    fn draw_into<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let mut chart = ChartBuilder::on(area)
            .caption(&self.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(44)
            .build_cartesian_2d(
                self.x_range.0..self.x_range.1,
                self.y_range.0..self.y_range.1,
            )
            .map_err(perr)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(perr)?;
        for &y in &self.lanes {
            chart
                .draw_series(LineSeries::new(
                    vec![(self.x_range.0, y), (self.x_range.1, y)],
                    RGBColor(170, 170, 170).stroke_width(1),
                ))
                .map_err(perr)?;
        }
        for &(cx, cy, r) in &self.circles {
            let pts: Vec<(f64, f64)> = (0..=180)
                .map(|k| {
                    let a = k as f64 / 180.0 * std::f64::consts::TAU;
                    (cx + r * a.cos(), cy + r * a.sin())
                })
                .filter(|p| p.1 >= self.y_range.0 && p.1 <= self.y_range.1)
                .collect();
            chart
                .draw_series(DashedLineSeries::new(
                    pts,
                    4,
                    3,
                    RGBColor(120, 120, 120).stroke_width(1),
                ))
                .map_err(perr)?;
        }
        let labelled = self.paths.iter().any(|p| !p.label.is_empty());
        for (i, c) in self.paths.iter().enumerate() {
            let color = if c.label == "preceding vehicle" {
                BLACK
            } else {
                PALETTE[i % PALETTE.len()]
            };
            let s = chart
                .draw_series(LineSeries::new(
                    finite(&c.points, false),
                    color.stroke_width(2),
                ))
                .map_err(perr)?;
            if !c.label.is_empty() {
                s.label(c.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            }
        }
        for sh in &self.shapes {
            let color = color_of(sh.color);
            chart
                .draw_series(std::iter::once(Polygon::new(
                    sh.corners(),
                    color.mix(0.35).filled(),
                )))
                .map_err(perr)?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    sh.corners(),
                    color.stroke_width(1),
                )))
                .map_err(perr)?;
        }
        if labelled {
            chart
                .configure_series_labels()
                .label_font(("sans-serif", 12))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(perr)?;
        }
        Ok(())
    }
}

impl Figure for RoadView {
    fn size(&self) -> (u32, u32) {
        (1100, 420)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        self.draw_into(root)
    }
}

/// Road views side by side in a grid of `cols` columns.
#[derive(Clone, Debug)]
pub struct RoadGrid {
    /// The views.
    pub views: Vec<RoadView>,
    /// Columns.
    pub cols: usize,
}

impl Figure for RoadGrid {
    fn size(&self) -> (u32, u32) {
        let rows = self.views.len().div_ceil(self.cols.max(1)).max(1);
        (1200, 330 * rows as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let cols = self.cols.max(1);
        let rows = self.views.len().div_ceil(cols).max(1);
        let areas = root.split_evenly((rows, cols));
        for (v, a) in self.views.iter().zip(&areas) {
            v.draw_into(a)?;
        }
        Ok(())
    }
}

/// Histograms of several samples over common bins, bars side by side.
#[derive(Clone, Debug)]
pub struct Histogram {
    /// Title.
    pub title: String,
    /// x axis label.
    pub x_label: String,
    /// `(label, values)`.
    pub series: Vec<(String, Vec<f64>)>,
    /// Number of bins.
    pub bins: usize,
}

impl Histogram {
    /// The bin edges and, per series, the counts.
    pub fn counts(&self) -> (Vec<f64>, Vec<Vec<usize>>) {
        let bins = self.bins.max(1);
        let (lo, hi) = range(self.series.iter().flat_map(|s| s.1.iter().copied()), 0.02);
        let w = (hi - lo) / bins as f64;
        let edges: Vec<f64> = (0..=bins).map(|i| lo + w * i as f64).collect();
        let counts = self
            .series
            .iter()
            .map(|(_, v)| {
                let mut c = vec![0usize; bins];
                for &x in v.iter().filter(|x| x.is_finite()) {
                    let i = (((x - lo) / w) as usize).min(bins - 1);
                    c[i] += 1;
                }
                c
            })
            .collect();
        (edges, counts)
    }
}

impl Figure for Histogram {
    fn size(&self) -> (u32, u32) {
        (800, 450)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()> {
        let (edges, counts) = self.counts();
        let top = counts.iter().flatten().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
        let (x0, x1) = (edges[0], edges[edges.len() - 1]);
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, 0.0..top)
            .map_err(perr)?;
        chart
            .configure_mesh()
            .x_desc(self.x_label.as_str())
            .y_desc("episodes")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(perr)?;
        let n = self.series.len().max(1) as f64;
        for (k, ((label, _), c)) in self.series.iter().zip(&counts).enumerate() {
            let color = PALETTE[k % PALETTE.len()];
            let bars = c.iter().enumerate().map(|(i, &count)| {
                let w = edges[i + 1] - edges[i];
                let a = edges[i] + w * k as f64 / n;
                Rectangle::new(
                    [(a, 0.0), (a + w / n, count as f64)],
                    color.mix(0.8).filled(),
                )
            });
            chart
                .draw_series(bars)
                .map_err(perr)?
                .label(label.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.filled())
                });
        }
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(0.0, 0.0), (0.0, top)],
                BLACK.stroke_width(1),
            )))
            .map_err(perr)?;
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(perr)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("dcbf_plot_{name}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_line_plot_is_written_as_svg_and_png_with_its_labels() {
        let dir = temp("line");
        let plot = LinePlot {
            title: "loss".into(),
            x_label: "epoch".into(),
            y_label: "loss".into(),
            curves: vec![
                Curve {
                    label: "train".into(),
                    points: vec![(1.0, 0.5), (2.0, 0.2), (3.0, 0.1)],
                },
                Curve {
                    label: "validation".into(),
                    points: vec![(1.0, 0.6), (2.0, 0.3), (3.0, f64::NAN)],
                },
            ],
            log_y: true,
            hlines: vec![],
            y_range: None,
        };
        save(&plot, &dir.join("loss")).unwrap();
        let s = std::fs::read_to_string(dir.join("loss.svg")).unwrap();
        assert!(s.starts_with("<svg"));
        assert!(s.contains("validation") && s.contains("train"));
        assert!(s.matches("<polyline").count() >= 2, "two curves");
        let png = std::fs::read(dir.join("loss.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(png.len() > 5_000, "a drawn image, not an empty one");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn histogram_counts_every_finite_value_once() {
        let h = Histogram {
            title: String::new(),
            x_label: String::new(),
            series: vec![
                ("a".into(), vec![0.0, 1.0, 2.0, 3.0, f64::NAN]),
                ("b".into(), vec![-1.0, 3.0]),
            ],
            bins: 4,
        };
        let (edges, counts) = h.counts();
        assert_eq!(edges.len(), 5);
        assert_eq!(counts[0].iter().sum::<usize>(), 4);
        assert_eq!(counts[1].iter().sum::<usize>(), 2);
        let dir = temp("hist");
        save(&h, &dir.join("h")).unwrap();
        assert!(dir.join("h.png").is_file() && dir.join("h.svg").is_file());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
