//! The flags of every command that reads scans: what their numbers mean.

use itdnet::lidar::Sensor;
use itdnet::lidar::source::{ScanSource, Stated};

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
