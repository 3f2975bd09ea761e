//! Plots as PNG and SVG (plotters), with an embedded font so text renders on a fresh
//! machine that has no system fonts.
//!
//! The drawing is the optional feature `plots` (on by default): without it (a lean build,
//! such as the Python extension's) [`line_plot`] and [`histogram_plot`] write nothing and
//! return no paths, and everything else works as before.

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::eval::HistogramBin;

#[cfg(feature = "plots")]
mod draw;

/// A point of a line series.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Abscissa.
    pub x: f64,
    /// Ordinate.
    pub y: f64,
}

/// A named line series.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// The points, in drawing order.
    pub points: Vec<Point>,
}

/// Titles and axis labels of a figure.
#[derive(Clone, Debug, PartialEq)]
pub struct Labels {
    /// Figure title.
    pub title: String,
    /// Horizontal axis label.
    pub x: String,
    /// Vertical axis label.
    pub y: String,
}

/// Writes a line plot as `<stem>.png` and `<stem>.svg`; returns both paths (none without
/// the `plots` feature).
pub fn line_plot(stem: &Path, labels: &Labels, series: &[Series]) -> Result<Vec<PathBuf>> {
    #[cfg(feature = "plots")]
    return draw::line_plot(stem, labels, series);
    #[cfg(not(feature = "plots"))]
    {
        let _ = (stem, labels, series);
        Ok(Vec::new())
    }
}

/// Writes a histogram as `<stem>.png` and `<stem>.svg`; returns both paths (none without
/// the `plots` feature).
pub fn histogram_plot(stem: &Path, labels: &Labels, bins: &[HistogramBin]) -> Result<Vec<PathBuf>> {
    #[cfg(feature = "plots")]
    return draw::histogram_plot(stem, labels, bins);
    #[cfg(not(feature = "plots"))]
    {
        let _ = (stem, labels, bins);
        Ok(Vec::new())
    }
}
