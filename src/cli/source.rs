//! The flags of every command that reads scans: what their numbers mean.

use std::path::Path;

use clap::ValueEnum;
use itdnet::lidar::Sensor;
use itdnet::lidar::points::Format;
use itdnet::lidar::source::{ScanSource, Stated};

/// A scan file's format, where its extension does not say it (a Boreas `.bin`).
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FormatArg {
    Kitti,
    Boreas,
    Pcd,
    Ply,
    Npy,
    Pointcloud2,
}

/// The format of the scan at `path`: `arg` when given, else guessed from the extension
/// (.pcd, .ply, .npy, .cdr, else KITTI .bin).
pub fn format_of(arg: Option<FormatArg>, path: &Path) -> Format {
    match arg {
        Some(FormatArg::Kitti) => Format::KittiBin,
        Some(FormatArg::Boreas) => Format::BoreasBin,
        Some(FormatArg::Pcd) => Format::Pcd,
        Some(FormatArg::Ply) => Format::Ply,
        Some(FormatArg::Npy) => Format::Npy,
        Some(FormatArg::Pointcloud2) => Format::PointCloud2,
        None => Format::from_path(path),
    }
}

#[derive(clap::Args, Clone, Debug)]
pub struct SourceArgs {
    /// The sensor that took the scans (hdl64, os1-64, vls128, hdl32, vlp16); its intensity
    /// scale unless --intensity-scale says otherwise. By default a map's own, or KITTI's
    /// (hdl64).
    #[arg(long)]
    pub sensor: Option<Sensor>,
    /// The full scale of the scans' intensities: 1 for KITTI's reflectance, 255 for
    /// 8-bit counts (Ouster, VLS-128, HDL-32E, VLP-16).
    #[arg(long)]
    pub intensity_scale: Option<f64>,
}

impl SourceArgs {
    /// What the flags say.
    pub fn stated(&self) -> Stated {
        Stated {
            sensor: self.sensor,
            intensity_scale: self.intensity_scale,
        }
    }

    /// The scans' source: what the flags say, the rest KITTI's.
    pub fn source(&self) -> anyhow::Result<ScanSource> {
        Ok(ScanSource::stated(&self.stated(), &ScanSource::default())?)
    }
}
