//! The benchmark evaluator: the paper's protocols run through the real graphs (ONNX
//! Runtime) or Scan Context, with the metrics of `../shared/reference/ITDNET.md`, written
//! as the paper-style table (Markdown and JSON) and figures (PNG).
//!
//! [`plan`] picks the database and query scans of a protocol; [`metrics`] and [`ssim`]
//! are the metrics, defined as `training/itdnet_training/metrics.py` defines them (the
//! parity test holds them equal); [`run`] describes the scans and computes the figures;
//! [`report`] writes them.

pub mod metrics;
pub mod plan;
pub mod report;
pub mod run;
pub mod ssim;

use std::path::PathBuf;

use thiserror::Error;

use crate::descriptor::DescribeError;
use crate::figure::FigureError;
use crate::fsutil::IoError;
use crate::lidar::kitti::KittiError;
use crate::lidar::pose::PoseError;
use crate::lidar::source::Misfit;
use crate::model::engine::EngineError;
use crate::npy::NpyError;

/// Why an evaluation could not run.
#[derive(Debug, Error)]
pub enum EvalError {
    /// A sequence could not be read.
    #[error(transparent)]
    Dataset(#[from] KittiError),
    /// A scan could not be decoded.
    #[error(transparent)]
    Scan(#[from] crate::lidar::points::PointsError),
    /// Poses or calibration could not be read.
    #[error(transparent)]
    Pose(#[from] PoseError),
    /// A calibration is not invertible.
    #[error("{path}: Tr is not invertible")]
    Calibration {
        /// The calib.txt.
        path: PathBuf,
    },
    /// No weather run was found under the weather root.
    #[error(
        "no weather tree: looked for {looked} (give --weather-root the folder `itdnet weather-twin --out` wrote, or a run folder holding sequences/)"
    )]
    NoWeatherTree {
        /// The folders tried.
        looked: String,
    },
    /// Weather queries were asked for without a weather root.
    #[error("--weather {weather} needs --weather-root (the weather twin's folder)")]
    WeatherRootRequired {
        /// The weather asked for.
        weather: String,
    },
    /// The weather run's record names another weather than the one asked for.
    #[error(
        "{path} records a run of {recorded}, not of --weather {asked}: give --weather-root that weather's run"
    )]
    OtherWeather {
        /// The run's `weather.json`.
        path: PathBuf,
        /// The kinds it records.
        recorded: String,
        /// The weather asked for.
        asked: String,
    },
    /// No query scan was found.
    #[error("no query scans in sequences {seqs} (stride, or the weather tree, left none)")]
    NoQueries {
        /// The sequences searched.
        seqs: String,
    },
    /// A scan's intensities pass the full scale taken for the dataset.
    #[error("{path}: {cause} (for eval: --intensity-scale)")]
    Source {
        /// The scan.
        path: PathBuf,
        /// Why it cannot be read at that scale.
        cause: Misfit,
    },
    /// A scan cannot be described (the projection keeps none of its returns, say).
    #[error("{path}: {cause}")]
    Undescribable {
        /// The scan.
        path: PathBuf,
        /// Why.
        cause: DescribeError,
    },
    /// The options do not make sense together.
    #[error("{0}")]
    Options(String),
    /// A descriptor could not be built or run.
    #[error(transparent)]
    Describe(#[from] DescribeError),
    /// The engine failed.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// SSIM refused two images.
    #[error(transparent)]
    Ssim(#[from] ssim::SsimError),
    /// A result file could not be written.
    #[error(transparent)]
    Write(#[from] IoError),
    /// A figure could not be written.
    #[error(transparent)]
    Figure(#[from] FigureError),
    /// A descriptor array could not be written.
    #[error(transparent)]
    Npy(#[from] NpyError),
}
