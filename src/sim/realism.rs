//! How the twin compares with the real KITTI scans it imitates: the twin is rendered at
//! the pose of each real scan in `../shared/data/kitti` (same sensor, same street
//! layout, other buildings), and both are summarised by the same statistics.

use std::fmt::Write as _;
use std::path::Path;

use crate::figure;
use crate::lidar::points::{self, Format, Limits, PointCloud};
use crate::lidar::projection::{Projection, RangeImage};

use super::SimError;
use super::dynamic::Actors;
use super::routes::{self, KITTI_MOUNT_HEIGHT};
use super::scanner::{Scanner, Sensor};

/// The real scans: (sequence, frame).
pub const REAL_SCANS: [(&str, usize); 4] = [("00", 0), ("00", 5), ("05", 0), ("07", 0)];

/// Upper edges of the range histogram's bins, metres (the first bin starts at 0).
pub const RANGE_BINS: [f64; 8] = [5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0];

/// A point is ground when it lies less than 0.33 m above the road under the sensor.
pub const GROUND_BELOW: f64 = -(KITTI_MOUNT_HEIGHT - 0.33);

/// The bounds the twin must keep: points per scan within 25 %, valid-pixel share within
/// 10 percentage points.
pub const POINTS_TOLERANCE: f64 = 0.25;
/// See [`POINTS_TOLERANCE`].
pub const VALID_TOLERANCE: f64 = 0.10;

/// Summary statistics of one scan.
#[derive(Clone, Debug, PartialEq)]
pub struct Stats {
    /// Points in the scan.
    pub points: usize,
    /// Share of points per range bin ([`RANGE_BINS`]).
    pub ranges: Vec<f64>,
    /// Share of points on the ground ([`GROUND_BELOW`]).
    pub ground: f64,
    /// Share of points per tenth of reflectance (0 to 1).
    pub intensities: Vec<f64>,
    /// Mean reflectance.
    pub mean_intensity: f64,
    /// Share of pixels of the `hdl64` range image that hold a point.
    pub valid: f64,
}

/// Summarises a KITTI-style scan (reflectance 0 to 1).
pub fn stats(cloud: &PointCloud, projection: &Projection) -> Stats {
    let n = cloud.points.len().max(1) as f64;
    let mut ranges = vec![0.0; RANGE_BINS.len()];
    let mut intensities = vec![0.0; 10];
    let (mut ground, mut sum) = (0.0, 0.0);
    for p in &cloud.points {
        let r = p.range() as f64;
        if let Some(bin) = RANGE_BINS.iter().position(|&edge| r < edge) {
            ranges[bin] += 1.0 / n;
        }
        let i = (p.intensity as f64).clamp(0.0, 1.0);
        intensities[((i * 10.0) as usize).min(9)] += 1.0 / n;
        sum += i;
        if (p.z as f64) < GROUND_BELOW {
            ground += 1.0 / n;
        }
    }
    Stats {
        points: cloud.points.len(),
        ranges,
        ground,
        intensities,
        mean_intensity: sum / n,
        valid: projection.project(cloud).valid_share(),
    }
}

/// A real scan and its twin.
#[derive(Clone, Debug)]
pub struct Pair {
    /// `seq/frame`.
    pub name: String,
    /// The real scan's statistics.
    pub real: Stats,
    /// The twin's statistics.
    pub twin: Stats,
    /// The real scan's range image.
    pub real_image: RangeImage,
    /// The twin's range image.
    pub twin_image: RangeImage,
}

impl Pair {
    /// Twin points per scan relative to the real scan's, minus one.
    pub fn points_error(&self) -> f64 {
        self.twin.points as f64 / self.real.points as f64 - 1.0
    }

    /// Twin valid-pixel share minus the real one.
    pub fn valid_error(&self) -> f64 {
        self.twin.valid - self.real.valid
    }

    /// Whether the twin keeps the bounds.
    pub fn within_bounds(&self) -> bool {
        self.points_error().abs() <= POINTS_TOLERANCE && self.valid_error().abs() <= VALID_TOLERANCE
    }
}

/// One of [`REAL_SCANS`], read, with the route it was recorded on.
pub struct RealScan {
    seq: &'static str,
    frame: usize,
    cloud: PointCloud,
    route: routes::Route,
}

/// Reads every real scan under `kitti` (`sequences/NN/velodyne/*.bin`) and its route: a
/// missing one fails before any rendering.
pub fn read_real(kitti: &Path) -> Result<Vec<RealScan>, SimError> {
    REAL_SCANS
        .iter()
        .map(|&(seq, frame)| {
            let path = kitti
                .join("sequences")
                .join(seq)
                .join("velodyne")
                .join(format!("{frame:06}.bin"));
            Ok(RealScan {
                seq,
                frame,
                cloud: points::read(&path, Format::KittiBin, Limits::default())?,
                route: routes::kitti(kitti, seq)?,
            })
        })
        .collect()
}

/// Renders the twin of every real scan with the `hdl64` sensor and the world of `seed`,
/// and compares.
pub fn compare(real: &[RealScan], seed: u64) -> Result<Vec<Pair>, SimError> {
    let projection = Projection::hdl64();
    let scanner = Scanner::new(Sensor::hdl64())?;
    let mut pairs = Vec::new();
    for scan in real {
        let world = super::world(seed, &scan.route);
        let run = &scan.route.runs[0];
        let actors = Actors::new(&world, run);
        let twin = super::render(&scanner, &world, &actors, run, scan.frame).cloud;
        pairs.push(Pair {
            name: format!("{}/{:06}", scan.seq, scan.frame),
            real: stats(&scan.cloud, &projection),
            twin: stats(&twin, &projection),
            real_image: projection.project(&scan.cloud),
            twin_image: projection.project(&twin),
        });
    }
    Ok(pairs)
}

fn row(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| format!("{:.3}", v))
        .collect::<Vec<_>>()
        .join(" | ")
}

/// The report's tables as markdown.
pub fn markdown(pairs: &[Pair], seed: u64) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Realism: the twin against the real KITTI scans\n");
    let _ = writeln!(
        md,
        "Generated by `itdnet realism --out docs` (do not edit): the `kitti` twin rendered at the \
         pose of each real scan in `../shared/data/kitti`, both summarised alike. Bounds: points \
         per scan within {:.0} %, valid-pixel share of the 64 x 1024 range image within {:.0} \
         points. Ground: points below {GROUND_BELOW:.2} m (sensor frame). `docs/realism.png`: \
         each twin's range image above the real one. What the numbers mean: `docs/simulator.md`.\n",
        100.0 * POINTS_TOLERANCE,
        100.0 * VALID_TOLERANCE
    );
    let _ = writeln!(
        md,
        "| scan | points real | points twin | diff | valid px real | valid px twin | diff (points) | ground real | ground twin | mean refl. real | mean refl. twin | bounds |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for p in pairs {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:+.1} % | {:.1} % | {:.1} % | {:+.1} | {:.1} % | {:.1} % | {:.3} | {:.3} | {} |",
            p.name,
            p.real.points,
            p.twin.points,
            100.0 * p.points_error(),
            100.0 * p.real.valid,
            100.0 * p.twin.valid,
            100.0 * p.valid_error(),
            100.0 * p.real.ground,
            100.0 * p.twin.ground,
            p.real.mean_intensity,
            p.twin.mean_intensity,
            if p.within_bounds() { "kept" } else { "MISSED" },
        );
    }
    let mut edges = vec!["0".to_string()];
    edges.extend(RANGE_BINS.iter().map(|e| format!("{e}")));
    let bins: Vec<String> = edges
        .windows(2)
        .map(|w| format!("{}-{} m", w[0], w[1]))
        .collect();
    let _ = writeln!(
        md,
        "\nShare of points per range bin:\n\n| scan | {} |",
        bins.join(" | ")
    );
    let _ = writeln!(md, "|---|{}", "---|".repeat(bins.len()));
    for p in pairs {
        let _ = writeln!(md, "| {} real | {} |", p.name, row(&p.real.ranges));
        let _ = writeln!(md, "| {} twin | {} |", p.name, row(&p.twin.ranges));
    }
    let tenths: Vec<String> = (0..10)
        .map(|k| format!("{:.1}-{:.1}", k as f64 / 10.0, (k + 1) as f64 / 10.0))
        .collect();
    let _ = writeln!(
        md,
        "\nShare of points per reflectance bin:\n\n| scan | {} |",
        tenths.join(" | ")
    );
    let _ = writeln!(md, "|---|{}", "---|".repeat(10));
    for p in pairs {
        let _ = writeln!(md, "| {} real | {} |", p.name, row(&p.real.intensities));
        let _ = writeln!(md, "| {} twin | {} |", p.name, row(&p.twin.intensities));
    }
    let _ = writeln!(
        md,
        "\nWorld seed {seed}; `hdl64` sensor and projection (64 x 1024)."
    );
    md
}

/// Writes the figure: for each pair, the twin's range image above the real one (range
/// channel, every second repeated row of [`figure::render_range_image`]).
pub fn write_figure(path: &Path, pairs: &[Pair]) -> Result<(), SimError> {
    let mut rgb = Vec::new();
    let mut size = (0, 0);
    for (k, p) in pairs.iter().enumerate() {
        for image in [&p.twin_image, &p.real_image] {
            let (w, h, pixels) = figure::render_range_image(image);
            let range_rows = h / 2;
            for y in (0..range_rows).step_by(2) {
                rgb.extend_from_slice(&pixels[y * w * 3..(y + 1) * w * 3]);
                size.1 += 1;
            }
            size.0 = w;
        }
        if k + 1 < pairs.len() {
            for _ in 0..8 {
                rgb.extend(std::iter::repeat_n(255u8, size.0 * 3));
                size.1 += 1;
            }
        }
    }
    Ok(figure::write_png(path, size.0, size.1, &rgb)?)
}
