//! Place recognition over maps: building a map from a dataset ([`build`]) and answering
//! where a scan was taken ([`query`]). Glue between [`crate::lidar`],
//! [`crate::descriptor`] and [`crate::map`], with no logic of its own beyond the
//! candidate re-ranking and the match decision.

pub mod build;
pub mod calibrate;
pub mod query;

use std::sync::Arc;

use thiserror::Error;

use crate::descriptor::{DescribeError, Rank};
use crate::lidar::cloud::PointCloud;
use crate::lidar::kitti::KittiError;
use crate::lidar::points::PointsError;
use crate::lidar::source::Misfit;
use crate::map::{Description, MapError, Place, Scan};

/// A described scan as a map stores it: the index's key, and the whole descriptor where
/// the key is not all of it (a query re-ranks with it); with its points for a map that
/// keeps its scans.
pub fn map_scan(
    place: Place,
    descriptor: Vec<f32>,
    rank: &dyn Rank,
    cloud: Option<Arc<PointCloud>>,
) -> Scan {
    let (key, descriptor) = key_and_descriptor(descriptor, rank);
    Scan {
        place,
        key,
        descriptor,
        cloud,
    }
}

/// The key of a descriptor, and the descriptor itself where the key is not all of it.
pub fn key_and_descriptor(descriptor: Vec<f32>, rank: &dyn Rank) -> Description {
    let key = rank.key(&descriptor);
    let whole = (key != descriptor).then_some(descriptor);
    (key, whole)
}

/// Why a map could not be built or queried.
#[derive(Debug, Error)]
pub enum PlaceError {
    /// The dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] KittiError),
    /// The query scan could not be read.
    #[error(transparent)]
    Scan(#[from] PointsError),
    /// A scan could not be described.
    #[error("{scan}: {cause}")]
    Describe {
        /// The scan.
        scan: String,
        /// The cause.
        #[source]
        cause: DescribeError,
    },
    /// A scan does not fit the map's sensor or intensity scale.
    #[error("{scan}: {cause}")]
    Source {
        /// The scan.
        scan: String,
        /// Why.
        #[source]
        cause: Misfit,
    },
    /// The descriptor is unknown.
    #[error(transparent)]
    Descriptor(#[from] DescribeError),
    /// The map refused.
    #[error(transparent)]
    Map(#[from] MapError),
    /// The map was built with another descriptor than the one given.
    #[error("map '{map}' was built with the descriptor '{built}', not '{given}'")]
    DescriptorMismatch {
        /// The map.
        map: String,
        /// Its descriptor.
        built: String,
        /// The one given.
        given: String,
    },
    /// A map's threshold could not be calibrated.
    #[error("map '{map}' cannot be calibrated: {reason}")]
    Calibration {
        /// The map.
        map: String,
        /// Why.
        reason: String,
    },
    /// Restoration was asked where the query cannot restore.
    #[error("map '{map}': this query cannot restore its scan: {why}")]
    CannotRestore {
        /// The map.
        map: String,
        /// Why not.
        why: &'static str,
    },
    /// The map directory holds several maps and none was named.
    #[error("the map directory holds {count} maps ({names}): name one with --name")]
    WhichMap {
        /// How many.
        count: usize,
        /// Their names.
        names: String,
    },
}
