//! Figures of every weather on a real scan: one PNG per kind, three range images stacked
//! top to bottom (clean, light, heavy), each with its range channel above its intensity
//! channel, as `figure::render_range_image` draws them.

use std::path::{Path, PathBuf};

use super::dataset::DatasetError;
use super::{Kind, Sensor, Severity, Weather, apply};
use crate::figure;
use crate::fsutil::IoError;
use crate::lidar::points::{self, Format, Limits};
use crate::lidar::projection::Projection;

/// White rows between the panels.
const GAP: usize = 8;

/// Writes `out_dir/KIND.png` for every kind, from the KITTI scan at `scan`; returns the
/// files written.
pub fn write_figures(
    scan: &Path,
    out_dir: &Path,
    sensor: &Sensor,
    seed: u64,
) -> Result<Vec<PathBuf>, DatasetError> {
    let cloud = points::read(scan, Format::KittiBin, Limits::default())?;
    std::fs::create_dir_all(out_dir).map_err(IoError::at(out_dir))?;
    let projection = Projection::hdl64();
    let clean = figure::render_range_image(&projection.project(&cloud));
    let mut written = Vec::new();
    for kind in Kind::ALL {
        let mut panels = vec![clean.clone()];
        for severity in [Severity::Light, Severity::Heavy] {
            let weather = Weather::preset(kind, severity);
            let degraded = apply(&cloud, &weather, sensor, seed)
                .map_err(|cause| DatasetError::weather(scan, &cloud, cause))?;
            panels.push(figure::render_range_image(
                &projection.project(&degraded.cloud),
            ));
        }
        let (w, h, rgb) = figure::stack(&panels, GAP);
        let path = out_dir.join(format!("{}.png", kind.name()));
        figure::write_png(&path, w, h, &rgb)?;
        written.push(path);
    }
    Ok(written)
}
