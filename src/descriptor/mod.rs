//! Descriptors: what turns a scan into the vectors a map stores and searches.
//!
//! [`Describe`] is the seam between a descriptor and the rest: Scan Context
//! ([`scancontext`]) is one implementation; the ITDNet engine (LDR + LPR through ONNX
//! Runtime, [`itdnet`]) is another, and [`fused`] ranks with both. A map records the name of the descriptor it was built
//! with, and [`by_name`] gives it back for querying.

pub mod fused;
pub mod grid;
pub mod itdnet;
pub mod scancontext;

use std::path::PathBuf;

use rayon::prelude::*;
use thiserror::Error;

use crate::lidar::points::PointCloud;
use crate::lidar::source::{Misfit, ScanSource};
use crate::model::engine::EngineError;
use crate::model::manifest::Manifest;
use crate::model::runtime::SessionConfig;

/// The descriptors [`by_name`] and [`Kind`] know.
pub const KNOWN: &str = "scancontext, itdnet, itdnet-sc";

/// Why a scan could not be described.
#[derive(Debug, Error)]
pub enum DescribeError {
    /// No descriptor has this name.
    #[error("unknown descriptor '{name}' (known: {known})")]
    Unknown {
        /// The name asked for.
        name: String,
        /// The names known.
        known: &'static str,
    },
    /// A learned descriptor was asked for without the folder of its graphs.
    #[error("the descriptor '{name}' needs its graphs: give the export's folder with --models")]
    ModelsRequired {
        /// The descriptor.
        name: String,
    },
    /// The ITDNet engine could not load or run.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The fused descriptor could not load.
    #[error(transparent)]
    Fused(#[from] fused::FusedError),
    /// What was said of the scans cannot be.
    #[error(transparent)]
    Source(#[from] Misfit),
    /// The scan holds nothing the descriptor can see.
    #[error("no point within the descriptor's range ({reason})")]
    NothingInRange {
        /// What the descriptor looks at.
        reason: String,
    },
}

/// An exact comparison of two descriptors, finer than the index's distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Comparison {
    /// 0 for identical places; the scale of [`Describe::threshold`].
    pub distance: f32,
    /// The rotation about z, degrees counter-clockwise in (-180, 180], that takes the map
    /// scan's points onto the query's, when the descriptor can tell.
    pub yaw_deg: Option<f32>,
}

/// How a map's candidates are ranked and the match decided: what a query needs once its
/// scan is described (a server describes on one thread and ranks on another).
///
/// A map indexes [`Rank::key`] of each descriptor; when [`Rank::compare`] gives an exact
/// comparison, a query re-ranks the index's candidates with it. A descriptor that is its
/// own key and whose index distance is final (a learned global descriptor) only implements
/// the two required methods.
pub trait Rank {
    /// The name a map records ("scancontext").
    fn name(&self) -> &'static str;

    /// Top-1 distances at or below this are a match.
    fn threshold(&self) -> f32;

    /// The vector the map's index searches; the descriptor itself unless it has a
    /// compact key.
    fn key(&self, descriptor: &[f32]) -> Vec<f32> {
        descriptor.to_vec()
    }

    /// The descriptor's distance given the index's (`1 - cosine` of the keys, see
    /// [`crate::map`]), when it has no exact comparison: the scale of
    /// [`Rank::threshold`].
    fn distance_from_index(&self, index_distance: f32) -> f32 {
        index_distance
    }

    /// An exact comparison to re-rank the index's candidates with; `None` when the
    /// index's distance is final.
    fn compare(&self, _query: &[f32], _candidate: &[f32]) -> Option<Comparison> {
        None
    }

    /// [`Rank::compare`] of one query with each of `candidates`, in order: the same
    /// answers, made faster where the query's side is prepared once (a grid's spectra).
    fn compare_all(&self, query: &[f32], candidates: &[&[f32]]) -> Vec<Option<Comparison>> {
        candidates.iter().map(|c| self.compare(query, c)).collect()
    }

    /// How many of the index's nearest candidates a query re-ranks with [`Rank::compare`]
    /// (0 without an exact comparison: the index's order is final).
    fn rerank_depth(&self) -> usize {
        0
    }

    /// The held-out precision [`Rank::threshold`] was calibrated at, when it was.
    fn threshold_precision(&self) -> Option<f32> {
        None
    }
}

/// A scan descriptor: a size, scan to vector, and how its vectors rank ([`Rank`]).
pub trait Describe: Rank {
    /// Length of what [`Describe::describe`] returns.
    fn dim(&self) -> usize;

    /// The descriptor of one scan (`&mut`: an ONNX Runtime session runs mutably).
    fn describe(&mut self, cloud: &PointCloud) -> Result<Vec<f32>, DescribeError>;

    /// The descriptors of many scans, in order. One at a time by default; a descriptor
    /// that gains from batches (a graph call per batch, not per scan) overrides it.
    fn describe_batch(&mut self, clouds: &[PointCloud]) -> Result<Vec<Vec<f32>>, DescribeError> {
        clouds.iter().map(|c| self.describe(c)).collect()
    }

    /// Length of [`Rank::key`].
    fn key_dim(&self) -> usize {
        self.dim()
    }

    /// The sha256 of the graph whose output a map stores (a learned descriptor's LPR), as
    /// [`crate::map::MapSpec::graphs`] records it; `None` for a training-free descriptor.
    fn graphs(&self) -> Option<&str> {
        None
    }

    /// Whether it can restore a scan (LDR) before describing it: not without an LDR
    /// (Scan Context, a direct-mode export's graphs).
    fn can_restore(&self) -> bool {
        false
    }

    /// Sets whether [`Describe::describe`] restores a scan before describing it; one that
    /// cannot ([`Describe::can_restore`]) describes scans as they came whatever it is told.
    fn set_restore(&mut self, _restore: bool) {}
}

/// What a descriptor needs beyond its name: the learned one needs its graphs.
#[derive(Clone, Debug, Default)]
pub struct DescriptorOptions {
    /// The export folder (`manifest.json`, `ldr.onnx`, `lpr.onnx`) for "itdnet".
    pub models: Option<PathBuf>,
    /// How its sessions run (provider, threads).
    pub session: SessionConfig,
    /// Whether it restores scans (LDR) before describing them (`map build --restore`; a
    /// query sets it per search, [`crate::place::query::query`]).
    pub restore: bool,
    /// The sensor and intensity scale of the scans it describes (the learned descriptors
    /// project them for it; Scan Context sees only their geometry).
    pub source: ScanSource,
}

/// The descriptors a map can be built with: the one place their names are matched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Scan Context (no graphs).
    ScanContext,
    /// The ITDNet graphs (LPR, after the LDR for weather queries).
    Itdnet,
    /// Both, fused ([`fused`]).
    Fused,
}

impl Kind {
    /// The name a map's spec records.
    pub fn name(self) -> &'static str {
        match self {
            Kind::ScanContext => scancontext::NAME,
            Kind::Itdnet => itdnet::NAME,
            Kind::Fused => fused::NAME,
        }
    }

    /// The descriptor of this name.
    pub fn from_name(name: &str) -> Result<Self, DescribeError> {
        match name {
            scancontext::NAME => Ok(Kind::ScanContext),
            itdnet::NAME => Ok(Kind::Itdnet),
            fused::NAME => Ok(Kind::Fused),
            _ => Err(DescribeError::Unknown {
                name: name.to_owned(),
                known: KNOWN,
            }),
        }
    }

    /// Whether it runs the graphs.
    pub fn is_learned(self) -> bool {
        self != Kind::ScanContext
    }

    /// Whether its descriptor holds a Scan Context matrix.
    pub fn has_scan_context(self) -> bool {
        self != Kind::Itdnet
    }

    /// The graphs' manifest, which a learned descriptor cannot do without.
    fn graphs(self, manifest: Option<&Manifest>) -> Result<Option<&Manifest>, DescribeError> {
        match manifest {
            None if self.is_learned() => Err(DescribeError::ModelsRequired {
                name: self.name().to_owned(),
            }),
            manifest => Ok(manifest),
        }
    }

    /// How its descriptors rank, for graphs with this manifest (`None`: no graphs). The
    /// fused descriptor needs a calibrated threshold.
    pub fn ranking(
        self,
        manifest: Option<&Manifest>,
    ) -> Result<Box<dyn Rank + Send + Sync>, DescribeError> {
        let manifest = self.graphs(manifest)?;
        Ok(match (self, manifest) {
            (Kind::Itdnet, Some(m)) => Box::new(itdnet::Ranking::of(m)),
            (Kind::Fused, Some(m)) => Box::new(fused::Fusion::calibrated(m, "the graphs")?),
            _ => Box::new(scancontext::ScanContext::default()),
        })
    }

    /// The sha256 a map of this descriptor records as the graphs that described it, for
    /// graphs with this manifest ([`Describe::graphs`]).
    pub fn graphs_sha256(self, manifest: Option<&Manifest>) -> Option<&str> {
        manifest
            .filter(|_| self.is_learned())
            .map(|m| m.graphs.lpr.sha256.as_str())
    }

    /// The length of the keys its map indexes: the learned descriptor without its grid,
    /// the fused one's whole learned row, Scan Context's ring key.
    pub fn key_dim(self, manifest: Option<&Manifest>) -> Result<usize, DescribeError> {
        Ok(match self.graphs(manifest)? {
            Some(m) if self == Kind::Itdnet => m.key_size(),
            Some(m) if self.is_learned() => m.descriptor_size,
            _ => scancontext::ScanContext::default().key_dim(),
        })
    }
}

impl<'de> serde::Deserialize<'de> for Kind {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        Kind::from_name(&name).map_err(serde::de::Error::custom)
    }
}

/// The descriptor of this name (a map's recorded one, or the user's choice).
pub fn by_name(
    name: &str,
    options: &DescriptorOptions,
) -> Result<Box<dyn Describe + Send>, DescribeError> {
    let kind = Kind::from_name(name)?;
    let models = match (kind, options.models.as_deref()) {
        (Kind::ScanContext, _) => return Ok(Box::new(scancontext::ScanContext::default())),
        (_, None) => {
            return Err(DescribeError::ModelsRequired {
                name: name.to_owned(),
            });
        }
        (_, Some(models)) => models,
    };
    let (session, restore) = (&options.session, options.restore);
    let mut net = itdnet::Itdnet::load(models, session, restore)?;
    net.engine_mut().set_source(&options.source)?;
    Ok(match kind {
        Kind::Fused => Box::new(fused::Fused::new(net, models)?),
        _ => Box::new(net),
    })
}

/// Describes clouds in parallel with a descriptor that needs no mutable state per scan;
/// Scan Context's batch path.
pub(crate) fn par_describe<F>(clouds: &[PointCloud], f: F) -> Result<Vec<Vec<f32>>, DescribeError>
where
    F: Fn(&PointCloud) -> Result<Vec<f32>, DescribeError> + Sync + Send,
{
    clouds.par_iter().map(f).collect()
}
