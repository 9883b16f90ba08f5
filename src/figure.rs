//! Figures a person looks at, as PNG: range images, and the evaluator's charts (line
//! charts, heatmaps) drawn with a built-in bitmap font, so no plotting or font crate.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::lidar::projection::{EMPTY, RangeImage};

/// Why a figure could not be written.
#[derive(Debug, Error)]
pub enum FigureError {
    /// The file could not be created or encoded.
    #[error("{path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
}

/// Viridis at five stops: dark blue for far, yellow for near; empty pixels stay black.
const VIRIDIS: [[f32; 3]; 5] = [
    [68.0, 1.0, 84.0],
    [59.0, 82.0, 139.0],
    [33.0, 145.0, 140.0],
    [94.0, 201.0, 98.0],
    [253.0, 231.0, 37.0],
];

/// The normalised range shown brightest (2 m of an 80 m image); nearer is clamped to it.
const NEAREST: f32 = 0.025;

fn viridis(t: f32) -> [u8; 3] {
    let x = t.clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f32;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f32;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    [0, 1, 2].map(|c| (a[c] + (b[c] - a[c]) * f).round() as u8)
}

/// Renders a range image as RGB rows: the range channel above the intensity channel,
/// each image row repeated so that the picture is at least 256 pixels tall per channel.
/// Range is shown on a log scale (viridis, yellow near) so that the near street and far
/// facades both have contrast.
pub fn render_range_image(image: &RangeImage) -> (usize, usize, Vec<u8>) {
    let repeat = (256 / image.height).max(1);
    let (w, h) = (image.width, 2 * image.height * repeat);
    let mut rgb = Vec::with_capacity(w * h * 3);
    for channel in 0..2 {
        for row in 0..image.height {
            let line: Vec<u8> = (0..w)
                .flat_map(|col| {
                    let v = image.data[channel * image.height * w + row * w + col];
                    if v == EMPTY {
                        [0, 0, 0]
                    } else if channel == 0 {
                        viridis(1.0 - (v.max(NEAREST) / NEAREST).ln() / (1.0 / NEAREST).ln())
                    } else {
                        let g = (v.clamp(0.0, 1.0).sqrt() * 255.0).round() as u8;
                        [g, g, g]
                    }
                })
                .collect();
            for _ in 0..repeat {
                rgb.extend_from_slice(&line);
            }
        }
    }
    (w, h, rgb)
}

/// Stacks RGB pictures of equal width top to bottom, `gap` white rows between them.
pub fn stack(panels: &[(usize, usize, Vec<u8>)], gap: usize) -> (usize, usize, Vec<u8>) {
    let width = panels.first().map_or(0, |p| p.0);
    let mut rgb = Vec::new();
    for (i, (w, _, panel)) in panels.iter().enumerate() {
        assert_eq!(*w, width, "stacked panels must have one width");
        if i > 0 {
            rgb.resize(rgb.len() + gap * width * 3, 255);
        }
        rgb.extend_from_slice(panel);
    }
    (width, rgb.len() / (3 * width.max(1)), rgb)
}

/// Writes `rgb` (8-bit, row-major) as a PNG file, atomically: an interrupted write leaves
/// the old figure, not half a new one.
pub fn write_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), FigureError> {
    let fail = |reason: String| FigureError::Write {
        path: path.to_owned(),
        reason,
    };
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| fail(e.to_string()))?;
    writer
        .write_image_data(rgb)
        .map_err(|e| fail(e.to_string()))?;
    writer.finish().map_err(|e| fail(e.to_string()))?;
    crate::fsutil::write_atomic(path, &bytes).map_err(|e| fail(e.to_string()))
}

/// Writes a range image as a PNG a person can look at (see [`render_range_image`]).
pub fn write_range_image_png(path: &Path, image: &RangeImage) -> Result<(), FigureError> {
    let (w, h, rgb) = render_range_image(image);
    write_png(path, w, h, &rgb)
}

/// A 5 x 7 bitmap font for chart labels: digits, capitals and a little punctuation
/// (lower case is drawn as capitals). One byte a row, the low 5 bits, the top bit left.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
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
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '@' => [0x0E, 0x11, 0x17, 0x15, 0x17, 0x10, 0x0F],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        'A' => [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        _ => [0; 7],
    }
}

/// An RGB picture to draw charts on.
pub struct Canvas {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major RGB.
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            rgb: vec![255; width * height * 3],
        }
    }

    /// Sets one pixel; outside the canvas, nothing.
    pub fn put(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&color);
        }
    }

    /// Fills a rectangle.
    pub fn fill(&mut self, x: i64, y: i64, w: i64, h: i64, color: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, color);
            }
        }
    }

    /// A straight line `thickness` pixels wide (Bresenham, squares along it).
    pub fn line(
        &mut self,
        (x0, y0): (i64, i64),
        (x1, y1): (i64, i64),
        thickness: i64,
        color: [u8; 3],
    ) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        let half = thickness / 2;
        loop {
            self.fill(x - half, y - half, thickness, thickness, color);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Text in the 5 x 7 font, each font pixel `scale` x `scale`, top-left at (x, y).
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, color: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            let rows = glyph(c);
            let left = x + i as i64 * 6 * scale;
            for (r, bits) in rows.iter().enumerate() {
                for b in 0..5 {
                    if bits & (0x10 >> b) != 0 {
                        self.fill(left + b * scale, y + r as i64 * scale, scale, scale, color);
                    }
                }
            }
        }
    }

    /// The width of `text` drawn at `scale`.
    pub fn text_width(text: &str, scale: i64) -> i64 {
        text.chars().count() as i64 * 6 * scale - scale
    }

    /// Writes the canvas as a PNG.
    pub fn save(&self, path: &Path) -> Result<(), FigureError> {
        write_png(path, self.width, self.height, &self.rgb)
    }
}

/// One line of a chart: a label and its (x, y) points.
#[derive(Clone, Debug)]
pub struct Series {
    /// The legend's label.
    pub label: String,
    /// The points, drawn joined in order; non-finite ones are left out.
    pub points: Vec<(f64, f64)>,
}

/// A line chart's frame: title, axis labels and ranges.
#[derive(Clone, Debug)]
pub struct Chart {
    /// Above the plot.
    pub title: String,
    /// Under the x axis.
    pub x_label: String,
    /// Left of the y axis.
    pub y_label: String,
    /// x from, to.
    pub x_range: (f64, f64),
    /// y from, to.
    pub y_range: (f64, f64),
}

/// Line colours, one per series in turn (the tableau palette).
const PALETTE: [[u8; 3]; 6] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
];

/// Formats a tick value: two decimals on an axis spanning at most 2, else an integer.
fn tick(v: f64, span: f64) -> String {
    if span <= 2.0 {
        format!("{v:.2}")
    } else {
        format!("{}", v.round() as i64)
    }
}

/// Draws a line chart with a grid of 5 x 5 ticks and a legend, 640 x 480.
pub fn line_chart(chart: &Chart, series: &[Series]) -> Canvas {
    let (w, h) = (640i64, 480i64);
    let (left, right, top, bottom) = (80i64, 20i64, 40i64, 60i64);
    let mut canvas = Canvas::new(w as usize, h as usize);
    let black = [0, 0, 0];
    let grey = [220, 220, 220];
    let (x0, x1) = chart.x_range;
    let (y0, y1) = chart.y_range;
    let px = |x: f64| {
        left + ((x - x0) / (x1 - x0).max(1e-12) * (w - left - right) as f64).round() as i64
    };
    let py = |y: f64| {
        h - bottom - ((y - y0) / (y1 - y0).max(1e-12) * (h - top - bottom) as f64).round() as i64
    };
    for i in 0..=5 {
        let f = i as f64 / 5.0;
        let (xv, yv) = (x0 + f * (x1 - x0), y0 + f * (y1 - y0));
        canvas.line((px(xv), top), (px(xv), h - bottom), 1, grey);
        canvas.line((left, py(yv)), (w - right, py(yv)), 1, grey);
        let label = tick(xv, x1 - x0);
        canvas.text(
            px(xv) - Canvas::text_width(&label, 1) / 2,
            h - bottom + 8,
            &label,
            1,
            black,
        );
        let label = tick(yv, y1 - y0);
        canvas.text(
            left - 8 - Canvas::text_width(&label, 1),
            py(yv) - 3,
            &label,
            1,
            black,
        );
    }
    canvas.line((left, h - bottom), (w - right, h - bottom), 1, black);
    canvas.line((left, top), (left, h - bottom), 1, black);
    canvas.text(
        (w - Canvas::text_width(&chart.title, 2)) / 2,
        10,
        &chart.title,
        2,
        black,
    );
    canvas.text(
        (left + w - right - Canvas::text_width(&chart.x_label, 2)) / 2,
        h - 30,
        &chart.x_label,
        2,
        black,
    );
    // The y label, written horizontally above the axis (the font does not rotate).
    canvas.text(8, top - 14, &chart.y_label, 1, black);
    for (i, s) in series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let points: Vec<(i64, i64)> = s
            .points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|&(x, y)| (px(x), py(y)))
            .collect();
        for pair in points.windows(2) {
            canvas.line(pair[0], pair[1], 2, color);
        }
        for &(x, y) in &points {
            canvas.fill(x - 2, y - 2, 5, 5, color);
        }
        let ly = top + 10 + 14 * i as i64;
        canvas.fill(w - right - 150, ly, 16, 4, color);
        canvas.text(w - right - 128, ly - 2, &s.label, 1, black);
    }
    canvas
}

/// Draws a square-celled heatmap of `rows x cols` values in [lo, hi] (viridis, yellow
/// high) with a title and a colour bar, at most 640 pixels a side.
pub fn heatmap(
    title: &str,
    values: &[f64],
    rows: usize,
    cols: usize,
    (lo, hi): (f64, f64),
) -> Canvas {
    let cell = (512 / rows.max(cols).max(1)).max(1) as i64;
    let (mw, mh) = (cell * cols as i64, cell * rows as i64);
    let (left, top) = (40i64, 40i64);
    let mut canvas = Canvas::new((left + mw + 90) as usize, (top + mh + 30) as usize);
    let black = [0, 0, 0];
    for r in 0..rows {
        for c in 0..cols {
            let v = values[r * cols + c];
            let color = if v.is_finite() {
                viridis(((v - lo) / (hi - lo).max(1e-12)) as f32)
            } else {
                [255, 255, 255]
            };
            canvas.fill(
                left + c as i64 * cell,
                top + r as i64 * cell,
                cell,
                cell,
                color,
            );
        }
    }
    canvas.text(left, 12, title, 2, black);
    let bar_x = left + mw + 20;
    for y in 0..mh {
        let t = 1.0 - y as f32 / mh.max(1) as f32;
        canvas.fill(bar_x, top + y, 16, 1, viridis(t));
    }
    canvas.text(bar_x + 22, top, &tick(hi, 1.0), 1, black);
    canvas.text(bar_x + 22, top + mh - 7, &tick(lo, 1.0), 1, black);
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_pixels_are_black_and_near_is_bright() {
        let image = RangeImage {
            height: 1,
            width: 2,
            data: vec![EMPTY, 0.0, EMPTY, 1.0],
        };
        let (w, h, rgb) = render_range_image(&image);
        assert_eq!((w, h), (2, 512));
        assert_eq!(&rgb[..3], &[0, 0, 0]);
        assert_eq!(&rgb[3..6], &[253, 231, 37]);
        let intensity_row = &rgb[256 * 2 * 3..];
        assert_eq!(&intensity_row[3..6], &[255, 255, 255]);
    }

    #[test]
    fn a_chart_draws_its_series_inside_the_axes() {
        let chart = Chart {
            title: "R@N".into(),
            x_label: "N".into(),
            y_label: "RECALL".into(),
            x_range: (1.0, 20.0),
            y_range: (0.0, 1.0),
        };
        let series = [Series {
            label: "a".into(),
            points: vec![(1.0, 0.0), (20.0, 1.0), (f64::NAN, 0.5)],
        }];
        let canvas = line_chart(&chart, &series);
        assert_eq!((canvas.width, canvas.height), (640, 480));
        // The series's first point sits at the bottom-left corner of the plot area.
        let at = |x: usize, y: usize| &canvas.rgb[(y * 640 + x) * 3..(y * 640 + x) * 3 + 3];
        assert_eq!(at(80, 420), &PALETTE[0]);
        assert_eq!(at(620, 40), &PALETTE[0]);
    }

    #[test]
    fn heatmap_cells_take_the_colour_of_their_value() {
        let canvas = heatmap("M", &[0.0, 1.0, 1.0, 0.0], 2, 2, (0.0, 1.0));
        let at = |x: usize, y: usize| {
            let i = (y * canvas.width + x) * 3;
            [canvas.rgb[i], canvas.rgb[i + 1], canvas.rgb[i + 2]]
        };
        assert_eq!(at(41, 41), viridis(0.0));
        assert_eq!(at(40 + 256 + 1, 41), viridis(1.0));
    }

    #[test]
    fn stacked_panels_keep_their_order_with_white_gaps() {
        let panel = |v: u8| (2, 1, vec![v; 6]);
        let (w, h, rgb) = stack(&[panel(1), panel(2)], 1);
        assert_eq!((w, h), (2, 3));
        assert_eq!(rgb, [vec![1; 6], vec![255; 6], vec![2; 6]].concat());
    }
}
