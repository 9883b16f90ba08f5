//! Place recognition over maps: building a map from a dataset ([`build`]) and answering
//! where a scan was taken ([`query`]). Glue between [`crate::lidar`],
//! [`crate::descriptor`] and [`crate::map`], with no logic of its own beyond the
//! candidate re-ranking and the match decision.

pub mod build;
pub mod query;

use thiserror::Error;

use crate::descriptor::{DescribeError, Rank};
use crate::lidar::kitti::KittiError;
use crate::lidar::points::PointsError;
use crate::map::{MapError, Place, Scan};

/// A described scan as a map stores it: the index's key, and the whole descriptor where
/// the key is not all of it (a query re-ranks with it).
pub fn map_scan(place: Place, descriptor: Vec<f32>, rank: &dyn Rank) -> Scan {
    let key = rank.key(&descriptor);
    Scan {
        place,
        descriptor: (key != descriptor).then_some(descriptor),
        key,
    }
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
    /// The map directory holds several maps and none was named.
    #[error("the map directory holds {count} maps ({names}): name one with --name")]
    WhichMap {
        /// How many.
        count: usize,
        /// Their names.
        names: String,
    },
}
