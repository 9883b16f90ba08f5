//! Point clouds, their file formats, poses, the sensors, what a scan's numbers mean, and
//! the range projection.

pub mod cloud;
pub mod kitti;
pub mod pcd;
pub mod ply;
pub mod pointcloud2;
pub mod points;
pub mod pose;
pub mod projection;
pub mod sensor;
pub mod source;

pub use sensor::Sensor;
