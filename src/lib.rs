//! itdnet: LiDAR place recognition that keeps working in snow, fog and rain.
//!
//! The library holds every concern apart from the command line: [`lidar`] decodes scans,
//! reads poses and projects scans to range images; [`model`] runs the exported graphs
//! through ONNX Runtime; [`sim`] renders the synthetic twin datasets; [`weather`] degrades
//! scans with fog, rain, snow, wet ground and sensor corruptions; [`descriptor`] turns scans into vectors (Scan Context, and the
//! ITDNet engine through the same seam); [`map`] keeps described scans with their poses in
//! a persistent faiss index + SQLite store; [`place`] builds maps from datasets and
//! answers "where am I?"; [`eval`] runs the paper's benchmarks through the real graphs;
//! [`server`] serves it all over HTTP; [`figure`] and [`npy`] write what people and the
//! Python half read.
//!
//! ```no_run
//! use itdnet::lidar::{points, projection::Projection};
//! let cloud = points::read(
//!     "../shared/data/kitti/sequences/00/velodyne/000000.bin".as_ref(),
//!     points::Format::KittiBin,
//!     points::Limits::default(),
//! )?;
//! let image = Projection::hdl64().project(&cloud);
//! println!("{:.1} % of pixels hold a point", 100.0 * image.valid_share());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

pub mod descriptor;
pub mod eval;
pub mod figure;
pub mod fsutil;
pub mod lidar;
pub mod map;
pub mod model;
pub mod npy;
pub mod place;
pub mod progress;
pub mod server;
pub mod sim;
pub mod weather;
