//! `itdnet project`: a scan to a range image.

use std::path::PathBuf;

use anyhow::bail;
use itdnet::lidar::points::{self, Limits};
use itdnet::lidar::projection::Projection;
use itdnet::{figure, npy};

use super::source::{FormatArg, format_of};

#[derive(clap::Args)]
pub struct ProjectArgs {
    /// The scan: KITTI .bin, Boreas .bin (with --format boreas), .pcd, .ply, .npy or .cdr (a
    /// serialized ROS 2 PointCloud2).
    scan: PathBuf,
    /// Output file; .png writes a picture (range above intensity), .npy the tensor.
    #[arg(long)]
    out: PathBuf,
    /// Sensor preset: hdl64, os1-64, vls128, hdl32 or vlp16 (docs/projection.md).
    #[arg(long, default_value = itdnet::lidar::Sensor::Hdl64.name())]
    sensor: String,
    /// Scan format; by default guessed from the extension (.pcd, .ply, .npy, .cdr, else KITTI
    /// .bin).
    #[arg(long)]
    format: Option<FormatArg>,
    /// Largest number of points accepted in one scan.
    #[arg(long, default_value_t = Limits::default().max_points)]
    max_points: usize,
}

pub fn project(args: &ProjectArgs) -> anyhow::Result<()> {
    let projection = Projection::preset(&args.sensor)?;
    let format = format_of(args.format, &args.scan);
    let limits = Limits {
        max_points: args.max_points,
    };
    if itdnet::fsutil::same_file(&args.scan, &args.out) {
        bail!(
            "--out {}: is the scan itself; writing it would destroy the input",
            args.out.display()
        );
    }
    let cloud = points::read(&args.scan, format, limits)?;
    let image = projection.project(&cloud);
    match args.out.extension().and_then(|e| e.to_str()) {
        Some("png") => figure::write_range_image_png(&args.out, &image)?,
        Some("npy") => npy::write(&args.out, &[2, image.height, image.width], &image.data)?,
        _ => bail!(
            "--out {}: the extension must be .png or .npy",
            args.out.display()
        ),
    }
    tracing::info!(
        scan = %args.scan.display(),
        points = cloud.points.len(),
        valid_pixels = format!("{:.1}%", 100.0 * image.valid_share()),
        out = %args.out.display(),
        "projected"
    );
    Ok(())
}
