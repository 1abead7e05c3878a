//! The loss curve of a run as a PNG, drawn from its metrics log with [`crate::draw`]: training loss
//! against step as a line, validation loss as dots, on a log-scale y axis with a grid line per decade
//! (and fainter ones at 2..9 of each) or on a linear axis when some loss is not positive; labelled
//! axes, tick values and a legend.

use std::path::Path;

use glam::Vec2;
use image::{Rgba, RgbaImage};
use serde_json::Value;

use super::log::read_log;
use super::TrainError;
use crate::draw::{draw_segment, draw_text};
use crate::fs::write_atomic;

const WIDTH: u32 = 800;
const HEIGHT: u32 = 480;
/// The plot area's distances from the image edges.
const LEFT: f32 = 100.0;
const RIGHT: f32 = 24.0;
const TOP: f32 = 50.0;
const BOTTOM: f32 = 60.0;
/// Font scale: 10 x 14 pixel glyphs, 12 pixels apart.
const TEXT: u32 = 2;
const ADVANCE: f32 = 6.0 * TEXT as f32;

const BACKGROUND: Rgba<u8> = Rgba([255, 255, 255, 255]);
const INK: Rgba<u8> = Rgba([40, 40, 40, 255]);
const GRID: Rgba<u8> = Rgba([215, 215, 215, 255]);
const FAINT: Rgba<u8> = Rgba([238, 238, 238, 255]);
pub const TRAIN_COLOR: Rgba<u8> = Rgba([31, 119, 180, 255]);
pub const VALIDATION_COLOR: Rgba<u8> = Rgba([230, 110, 0, 255]);

/// `(step, loss)` points of a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Curves {
    pub train: Vec<(f64, f64)>,
    pub validation: Vec<(f64, f64)>,
}

impl Curves {
    /// Training `loss` and validation `metrics.loss` of metrics-log lines (finite values only).
    pub fn from_log(lines: &[Value]) -> Curves {
        let mut curves = Curves::default();
        for line in lines {
            let (Some(step), kind) = (line["step"].as_f64(), line["kind"].as_str()) else { continue };
            let (points, loss) = match kind {
                Some("train") => (&mut curves.train, &line["loss"]),
                Some("val") => (&mut curves.validation, &line["metrics"]["loss"]),
                _ => continue,
            };
            if let Some(loss) = loss.as_f64().filter(|l| l.is_finite()) {
                points.push((step, loss));
            }
        }
        curves
    }

    fn points(&self) -> impl Iterator<Item = &(f64, f64)> {
        self.train.iter().chain(&self.validation)
    }
}

/// Data-to-pixel mapping of the plot area.
struct Axes {
    x: (f64, f64),
    /// The y range, in log10 units on a log scale.
    y: (f64, f64),
    log: bool,
}

impl Axes {
    fn fit(curves: &Curves) -> Axes {
        let (mut x0, mut x1) = min_max(curves.points().map(|p| p.0));
        if x1 <= x0 {
            (x0, x1) = (x0 - 0.5, x0 + 0.5);
        }
        let log = curves.points().all(|p| p.1 > 0.0);
        let (lo, hi) = min_max(curves.points().map(|p| if log { p.1.log10() } else { p.1 }));
        let y = if log {
            let (lo, hi) = (lo.floor(), hi.ceil());
            (lo, if hi > lo { hi } else { lo + 1.0 })
        } else if hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (lo - 1.0, hi + 1.0)
        };
        Axes { x: (x0, x1), y, log }
    }

    fn px(&self, step: f64) -> f32 {
        let width = WIDTH as f32 - LEFT - RIGHT;
        LEFT + ((step - self.x.0) / (self.x.1 - self.x.0)) as f32 * width
    }

    fn py(&self, loss: f64) -> f32 {
        let height = HEIGHT as f32 - TOP - BOTTOM;
        let t = if self.log { loss.log10() } else { loss };
        TOP + (1.0 - ((t - self.y.0) / (self.y.1 - self.y.0)) as f32) * height
    }

    /// Labelled y ticks as loss values, and unlabelled minor ones.
    fn y_ticks(&self) -> (Vec<f64>, Vec<f64>) {
        if !self.log {
            return (nice_ticks(self.y.0, self.y.1), Vec::new());
        }
        let decades = (self.y.1 - self.y.0) as i32;
        let stride = (decades + 7) / 8;
        let major = (0..=decades).step_by(stride as usize).map(|k| 10f64.powi(self.y.0 as i32 + k)).collect();
        let minor = (0..decades)
            .flat_map(|k| (2..10).map(move |m| m as f64 * 10f64.powi(self.y.0 as i32 + k)))
            .collect();
        (major, if stride == 1 { minor } else { Vec::new() })
    }
}

fn min_max(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// Ticks at multiples of 1, 2 or 5 times a power of ten, about six across `[lo, hi]`.
fn nice_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 6.0;
    let power = 10f64.powf(raw.log10().floor());
    let step =
        [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * power).find(|&s| s >= raw).unwrap_or(10.0 * power);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// A tick label: plain decimals from 0.001 to 99999, `1.5E-5` style beyond.
fn format_number(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e5).contains(&v.abs()) {
        return format!("{v:.1E}").replace(".0E", "E");
    }
    let fixed = format!("{v:.3}");
    fixed.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn text_width(text: &str) -> f32 {
    text.chars().count() as f32 * ADVANCE - TEXT as f32
}

/// The chart of `curves`, or `None` when there is no point to draw.
pub fn draw_loss_curve(curves: &Curves) -> Option<RgbaImage> {
    curves.points().next()?;
    let axes = Axes::fit(curves);
    let mut image = RgbaImage::from_pixel(WIDTH, HEIGHT, BACKGROUND);
    let (left, right, top, bottom) = (LEFT, WIDTH as f32 - RIGHT, TOP, HEIGHT as f32 - BOTTOM);
    let glyph_h = 7.0 * TEXT as f32;

    let (major, minor) = axes.y_ticks();
    for &v in &minor {
        let y = axes.py(v);
        draw_segment(&mut image, Vec2::new(left, y), Vec2::new(right, y), 0.5, FAINT);
    }
    for &v in &major {
        let y = axes.py(v);
        draw_segment(&mut image, Vec2::new(left, y), Vec2::new(right, y), 0.5, GRID);
        let label = format_number(v);
        draw_text(
            &mut image,
            Vec2::new(left - 10.0 - text_width(&label), y - glyph_h / 2.0),
            &label,
            TEXT,
            INK,
        );
    }
    for step in nice_ticks(axes.x.0, axes.x.1) {
        let x = axes.px(step);
        draw_segment(&mut image, Vec2::new(x, top), Vec2::new(x, bottom), 0.5, GRID);
        let label = format_number(step);
        draw_text(&mut image, Vec2::new(x - text_width(&label) / 2.0, bottom + 10.0), &label, TEXT, INK);
    }
    for (a, b) in [((left, top), (left, bottom)), ((left, bottom), (right, bottom))] {
        draw_segment(&mut image, Vec2::from(a), Vec2::from(b), 1.0, INK);
    }

    for pair in curves.train.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        draw_segment(
            &mut image,
            Vec2::new(axes.px(a.0), axes.py(a.1)),
            Vec2::new(axes.px(b.0), axes.py(b.1)),
            1.2,
            TRAIN_COLOR,
        );
    }
    if let [(step, loss)] = curves.train[..] {
        let at = Vec2::new(axes.px(step), axes.py(loss));
        draw_segment(&mut image, at, at, 2.0, TRAIN_COLOR);
    }
    for &(step, loss) in &curves.validation {
        let at = Vec2::new(axes.px(step), axes.py(loss));
        draw_segment(&mut image, at, at, 3.5, VALIDATION_COLOR);
    }

    let title = if axes.log { "LOSS (LOG SCALE)" } else { "LOSS" };
    draw_text(&mut image, Vec2::new(left, 18.0), title, TEXT, INK);
    draw_text(
        &mut image,
        Vec2::new((left + right - text_width("STEP")) / 2.0, HEIGHT as f32 - 26.0),
        "STEP",
        TEXT,
        INK,
    );
    let mut legend = Vec::new();
    if !curves.train.is_empty() {
        legend.push(("TRAIN", TRAIN_COLOR));
    }
    if !curves.validation.is_empty() {
        legend.push(("VALIDATION", VALIDATION_COLOR));
    }
    let mut x = right;
    for (label, color) in legend.into_iter().rev() {
        x -= text_width(label);
        draw_text(&mut image, Vec2::new(x, 18.0), label, TEXT, INK);
        x -= 30.0;
        draw_segment(&mut image, Vec2::new(x, 25.0), Vec2::new(x + 20.0, 25.0), 2.0, color);
        x -= 24.0;
    }
    Some(image)
}

/// Draws the loss curve of the metrics log at `log` into the PNG `png` (atomically); writes nothing
/// while the log has no loss.
pub fn write_loss_curve(log: &Path, png: &Path) -> Result<(), TrainError> {
    let Some(image) = draw_loss_curve(&Curves::from_log(&read_log(log)?)) else { return Ok(()) };
    let mut bytes = std::io::Cursor::new(Vec::new());
    image
        .write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| TrainError::Plot { path: png.to_path_buf(), detail: e.to_string() })?;
    write_atomic(png, bytes.get_ref())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn near(image: &RgbaImage, at: (f32, f32), color: Rgba<u8>) -> bool {
        let (x, y) = (at.0.round() as i64, at.1.round() as i64);
        (-2..=2).any(|dy| {
            (-2..=2).any(|dx| {
                let (px, py) = (x + dx, y + dy);
                px >= 0 && py >= 0 && *image.get_pixel(px as u32, py as u32) == color
            })
        })
    }

    #[test]
    fn losses_are_drawn_on_a_log_scale() {
        let loss = |s: f64| 10.0 * 0.5f64.powf(s / 10.0);
        let curves = Curves {
            train: (1..=100).map(|s| (s as f64, loss(s as f64))).collect(),
            validation: vec![(50.0, 0.5), (100.0, 0.05)],
        };
        let image = draw_loss_curve(&curves).unwrap();
        assert_eq!(image.dimensions(), (WIDTH, HEIGHT));
        let axes = Axes::fit(&curves);
        assert!(axes.log && axes.y == (-3.0, 1.0), "{:?}", axes.y);
        // Log scale: loss 10^-1 sits three quarters of the way down the four decades.
        let plot_h = HEIGHT as f32 - TOP - BOTTOM;
        assert!((axes.py(0.1) - (TOP + 0.5 * plot_h)).abs() < 1e-3);
        for s in [1.0, 33.0, 50.0, 100.0] {
            assert!(near(&image, (axes.px(s), axes.py(loss(s))), TRAIN_COLOR), "train at step {s}");
        }
        assert!(near(&image, (axes.px(50.0), axes.py(0.5)), VALIDATION_COLOR));
        assert!(!near(&image, (axes.px(50.0), axes.py(3.0)), TRAIN_COLOR), "nothing where no loss is");
        assert_eq!(axes.y_ticks().0, vec![1e-3, 1e-2, 1e-1, 1.0, 10.0]);
        assert_eq!(format_number(1e-3), "0.001");
        assert_eq!(format_number(1e-5), "1E-5");
        assert_eq!(format_number(2500.0), "2500");
        assert_eq!(nice_ticks(1.0, 100.0), vec![20.0, 40.0, 60.0, 80.0, 100.0]);
    }

    #[test]
    fn a_loss_below_zero_switches_to_a_linear_axis_and_no_points_no_image() {
        let curves = Curves { train: vec![(1.0, -1.0), (2.0, 3.0)], validation: Vec::new() };
        let axes = Axes::fit(&curves);
        assert!(!axes.log);
        assert!(draw_loss_curve(&curves).is_some());
        assert!(draw_loss_curve(&Curves::default()).is_none());
        let lines: Vec<Value> = [
            r#"{"kind":"train","step":1,"loss":2.0}"#,
            r#"{"kind":"val","step":1,"metrics":{"loss":1.5}}"#,
            r#"{"kind":"train","step":2,"loss":null}"#,
        ]
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
        assert_eq!(
            Curves::from_log(&lines),
            Curves { train: vec![(1.0, 2.0)], validation: vec![(1.0, 1.5)] }
        );
    }
}
