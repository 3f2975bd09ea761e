//! The drawing behind [`super::line_plot`] and [`super::histogram_plot`] (feature `plots`).

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{Labels, Series};
use crate::error::{ExperimentError, Result};
use crate::eval::HistogramBin;

/// DejaVu Sans (Bitstream Vera licence, see `assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
const FAMILY: &str = "qrl-sans";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is embedded in the crate and loads in the tests, so this cannot fail.
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("embedded font is a valid TrueType file"));
    });
}

const COLORS: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 0),
    RGBColor(255, 187, 120),
];

/// `stem` with `.ext` appended (not `with_extension`, which would eat a dotted stem such as
/// `single_qubit_d0.1`).
fn with_suffix(stem: &Path, ext: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Plot {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

fn bounds(series: &[Series]) -> (f64, f64, f64, f64) {
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.x.is_finite() && p.y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in pts {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    (x0, x1, y0 - pad, y1 + pad)
}

/// A horizontal tick: integers without decimals ("500", not "500.0"), millions as "20M".
fn tick_label(v: &f64) -> String {
    let v = *v;
    let trim = |x: f64| {
        let t = format!("{x:.3}");
        let t = t.trim_end_matches('0').trim_end_matches('.');
        if t == "-0" {
            "0".to_owned()
        } else {
            t.to_owned()
        }
    };
    if v.abs() >= 1e6 {
        format!("{}M", trim(v / 1e6))
    } else {
        trim(v)
    }
}

fn draw_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: &Labels,
    series: &[Series],
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (x0, x1, y0, y1) = bounds(series);
    let mut chart = ChartBuilder::on(root)
        .caption(&labels.title, (FAMILY, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(labels.x.as_str())
        .y_desc(labels.y.as_str())
        .x_label_formatter(&tick_label)
        .label_style((FAMILY, 14))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, s) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                s.points
                    .iter()
                    .filter(|p| p.y.is_finite())
                    .map(|p| (p.x, p.y)),
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(s.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

fn draw_histogram<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: &Labels,
    bins: &[HistogramBin],
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let max = bins.iter().map(|b| b.count).max().unwrap_or(1).max(1) as f64;
    let x0 = bins.first().map_or(0.0, |b| b.low);
    let x1 = bins.last().map_or(1.0, |b| b.high);
    let mut chart = ChartBuilder::on(root)
        .caption(&labels.title, (FAMILY, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, 0.0..max * 1.05)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(labels.x.as_str())
        .y_desc(labels.y.as_str())
        // Counts: "25000", not "25000.0".
        .y_label_formatter(&tick_label)
        .label_style((FAMILY, 14))
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(
            bins.iter().map(|b| {
                Rectangle::new([(b.low, 0.0), (b.high, b.count as f64)], COLORS[0].filled())
            }),
        )
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

/// Something drawable on any plotters backend, so one figure is rendered as PNG and SVG
/// by the same code.
trait Figure {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String>;
}

struct Lines<'a> {
    labels: &'a Labels,
    series: &'a [Series],
}

impl Figure for Lines<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        draw_lines(root, self.labels, self.series)
    }
}

struct Histogram<'a> {
    labels: &'a Labels,
    bins: &'a [HistogramBin],
}

impl Figure for Histogram<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        draw_histogram(root, self.labels, self.bins)
    }
}

/// Renders `figure` to `<stem>.png` and `<stem>.svg`; returns both paths.
///
/// Each file is drawn into a temporary file beside it and renamed into place, like every
/// other file the crate writes ([`crate::fsio::write_atomic`]): a kill never leaves a
/// truncated plot.
fn render(stem: &Path, figure: &impl Figure) -> Result<Vec<PathBuf>> {
    register_font();
    let png = with_suffix(stem, "png");
    let svg = with_suffix(stem, "svg");
    crate::fsio::replace_atomically(&png, |tmp| {
        figure
            .draw(&BitMapBackend::new(tmp, (900, 560)).into_drawing_area())
            .map_err(|e| plot_err(&png, e))
    })?;
    crate::fsio::replace_atomically(&svg, |tmp| {
        figure
            .draw(&SVGBackend::new(tmp, (900, 560)).into_drawing_area())
            .map_err(|e| plot_err(&svg, e))
    })?;
    Ok(vec![png, svg])
}

/// Writes a line plot as `<stem>.png` and `<stem>.svg`; returns both paths.
pub(super) fn line_plot(stem: &Path, labels: &Labels, series: &[Series]) -> Result<Vec<PathBuf>> {
    render(stem, &Lines { labels, series })
}

/// Writes a histogram as `<stem>.png` and `<stem>.svg`; returns both paths.
pub(super) fn histogram_plot(
    stem: &Path,
    labels: &Labels,
    bins: &[HistogramBin],
) -> Result<Vec<PathBuf>> {
    render(stem, &Histogram { labels, bins })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::Point;

    #[test]
    fn ticks_have_no_spurious_decimals() {
        assert_eq!(tick_label(&500.0), "500");
        assert_eq!(tick_label(&0.0), "0");
        assert_eq!(tick_label(&0.25), "0.25");
        assert_eq!(tick_label(&20_000_000.0), "20M");
        assert_eq!(tick_label(&2_500_000.0), "2.5M");
    }

    #[test]
    fn plots_are_written_with_text() {
        let dir = std::env::temp_dir().join(format!("qrl-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let labels = Labels {
            title: "Fidelity".into(),
            x: "epoch".into(),
            y: "F".into(),
        };
        let s = Series {
            label: "d = 0.1".into(),
            points: (0..10)
                .map(|i| Point {
                    x: i as f64,
                    y: 0.5 + 0.04 * i as f64,
                })
                .collect(),
        };
        let files = line_plot(&dir.join("curve_d0.1"), &labels, &[s]).unwrap();
        assert!(files[0].ends_with("curve_d0.1.png"), "{files:?}");
        for f in &files {
            assert!(std::fs::metadata(f).unwrap().len() > 1000, "{f:?}");
        }
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        assert!(svg.contains("Fidelity") && svg.contains("d = 0.1"));
        let bins = vec![
            HistogramBin {
                low: 0.0,
                high: 0.5,
                count: 3,
            },
            HistogramBin {
                low: 0.5,
                high: 1.0,
                count: 25_000,
            },
        ];
        let files = histogram_plot(&dir.join("hist"), &labels, &bins).unwrap();
        assert!(files.iter().all(|f| f.exists()));
        // Count ticks are integers: "25000" (or "20000"), never "25000.0".
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        let texts: Vec<&str> = svg.lines().map(str::trim).collect();
        assert!(
            texts.contains(&"20000") || texts.contains(&"25000"),
            "{svg}"
        );
        assert!(
            !texts.iter().any(|t| t.ends_with("000.0")),
            "a count tick with a decimal"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
