//! ITDNet as a descriptor: the exported LPR graph (and, when asked, the LDR before it) run
//! through ONNX Runtime, behind the same [`Describe`] seam as Scan Context, so that maps,
//! queries and the evaluator treat both alike.
//!
//! Scans are projected with the manifest's projection (never a hard-coded resolution), in
//! parallel with rayon, and the graphs run on batches of [`BATCH`] images: one image at a
//! time leaves most of ONNX Runtime's per-call cost and both cores' vector units idle.

use std::path::Path;

use rayon::prelude::*;

use super::fused::SHORTLIST;
use super::grid::Grid;
use super::{Comparison, Describe, DescribeError, Kind, Rank};
use crate::lidar::points::PointCloud;
use crate::lidar::projection::{Projection, RangeImage};
use crate::model::engine::{Engine, EngineError};
use crate::model::manifest::Manifest;
use crate::model::runtime::SessionConfig;

/// The name maps record.
pub const NAME: &str = "itdnet";

/// Images per graph call: large enough to amortise a call, small enough that a batch of
/// 64 x 1024 images (0.5 MB each, and the graphs' activations) stays in tens of MB.
pub const BATCH: usize = 16;

/// The euclidean distance of two unit descriptors from the map index's `1 - cosine`
/// (`|a - b|^2 = 2 (1 - cos)`): the distance the manifest's match threshold is on.
pub fn euclidean(index_distance: f32) -> f32 {
    (2.0 * index_distance).max(0.0).sqrt()
}

/// `image`, or why it cannot be described: the projection kept none of its scan's returns
/// (all beyond the graphs' range, say, or a scan in millimetres), and every such scan
/// would get one same, meaningless descriptor.
pub fn seen(image: RangeImage, projection: &Projection) -> Result<RangeImage, DescribeError> {
    if image.valid_share() > 0.0 {
        return Ok(image);
    }
    Err(DescribeError::NothingInRange {
        reason: format!(
            "the graphs' projection keeps returns from {} to {} m (is the scan in metres?)",
            projection.r_min, projection.r_max
        ),
    })
}

/// How ITDNet descriptors rank, apart from the graphs: the map index's order, on the
/// euclidean distance of the manifest's threshold; where the graphs emit a grid, the
/// index's [`SHORTLIST`] nearest re-ranked by the grids' distance (the threshold's scale
/// then).
#[derive(Clone, Debug)]
pub struct Ranking {
    threshold: f32,
    precision: Option<f32>,
    grid: Option<Grid>,
}

impl Ranking {
    /// The ranking of graphs with this manifest.
    pub fn of(manifest: &Manifest) -> Self {
        Self {
            threshold: manifest.match_threshold,
            precision: manifest.match_precision,
            grid: Grid::of(manifest),
        }
    }
}

impl Rank for Ranking {
    fn name(&self) -> &'static str {
        NAME
    }

    fn distance_from_index(&self, index_distance: f32) -> f32 {
        euclidean(index_distance)
    }

    fn threshold(&self) -> f32 {
        self.threshold
    }

    fn threshold_precision(&self) -> Option<f32> {
        self.precision
    }

    fn key(&self, descriptor: &[f32]) -> Vec<f32> {
        match &self.grid {
            Some(grid) => grid.key(descriptor).to_vec(),
            None => descriptor.to_vec(),
        }
    }

    fn compare(&self, query: &[f32], candidate: &[f32]) -> Option<Comparison> {
        self.grid.as_ref().map(|g| g.distance(query, candidate))
    }

    fn compare_all(&self, query: &[f32], candidates: &[&[f32]]) -> Vec<Option<Comparison>> {
        match &self.grid {
            None => vec![None; candidates.len()],
            Some(grid) => {
                let prepared = grid.prepare(query);
                candidates
                    .iter()
                    .map(|c| Some(grid.distance_from(&prepared, c)))
                    .collect()
            }
        }
    }

    fn rerank_depth(&self) -> usize {
        if self.grid.is_some() { SHORTLIST } else { 0 }
    }
}

/// The ITDNet engine as a descriptor.
pub struct Itdnet {
    engine: Engine,
    ranking: Ranking,
    restore: bool,
}

impl Itdnet {
    /// Loads the export in `models` (`manifest.json`, `ldr.onnx`, `lpr.onnx`). With
    /// `restore`, [`Describe`] passes each image through the LDR before the LPR (weather
    /// queries); without, the LPR alone describes it (the clean map, and the Direct mode).
    pub fn load(models: &Path, config: &SessionConfig, restore: bool) -> Result<Self, EngineError> {
        Ok(Self::from_engine(Engine::load(models, config)?, restore))
    }

    /// Wraps an engine already loaded.
    pub fn from_engine(engine: Engine, restore: bool) -> Self {
        Self {
            ranking: Ranking::of(engine.manifest()),
            engine,
            restore,
        }
    }

    /// The engine, for callers that need the restored images themselves (the evaluator's
    /// SSIM).
    pub fn engine_mut(&mut self) -> &mut Engine {
        &mut self.engine
    }

    /// How its descriptors rank.
    pub fn ranking(&self) -> &Ranking {
        &self.ranking
    }

    /// The engine.
    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// Projects scans with the manifest's projection, in parallel.
    pub fn project_all(&self, clouds: &[PointCloud]) -> Vec<RangeImage> {
        let projection = self.engine.projection();
        clouds.par_iter().map(|c| projection.project(c)).collect()
    }

    /// Restores images (LDR) in batches of [`BATCH`].
    pub fn restore_images(
        &mut self,
        images: &[RangeImage],
    ) -> Result<Vec<RangeImage>, EngineError> {
        let mut out = Vec::with_capacity(images.len());
        for chunk in images.chunks(BATCH) {
            out.extend(self.engine.restore(chunk)?);
        }
        Ok(out)
    }

    /// Describes images (LPR) in batches of [`BATCH`], restoring each batch first when
    /// `restore` is set.
    pub fn describe_images(
        &mut self,
        images: &[RangeImage],
        restore: bool,
    ) -> Result<Vec<Vec<f32>>, EngineError> {
        let mut out = Vec::with_capacity(images.len());
        for chunk in images.chunks(BATCH) {
            if restore {
                let restored = self.engine.restore(chunk)?;
                out.extend(self.engine.describe(&restored)?);
            } else {
                out.extend(self.engine.describe(chunk)?);
            }
        }
        Ok(out)
    }
}

impl Rank for Itdnet {
    fn name(&self) -> &'static str {
        NAME
    }

    fn distance_from_index(&self, index_distance: f32) -> f32 {
        self.ranking.distance_from_index(index_distance)
    }

    fn threshold(&self) -> f32 {
        self.ranking.threshold()
    }

    fn threshold_precision(&self) -> Option<f32> {
        self.ranking.threshold_precision()
    }

    fn key(&self, descriptor: &[f32]) -> Vec<f32> {
        self.ranking.key(descriptor)
    }

    fn compare(&self, query: &[f32], candidate: &[f32]) -> Option<Comparison> {
        self.ranking.compare(query, candidate)
    }

    fn compare_all(&self, query: &[f32], candidates: &[&[f32]]) -> Vec<Option<Comparison>> {
        self.ranking.compare_all(query, candidates)
    }

    fn rerank_depth(&self) -> usize {
        self.ranking.rerank_depth()
    }
}

impl Describe for Itdnet {
    fn dim(&self) -> usize {
        self.engine.manifest().descriptor_size
    }

    fn key_dim(&self) -> usize {
        self.engine.manifest().key_size()
    }

    fn graphs(&self) -> Option<&str> {
        Kind::Itdnet.graphs_sha256(Some(self.engine.manifest()))
    }

    fn describe(&mut self, cloud: &PointCloud) -> Result<Vec<f32>, DescribeError> {
        let mut all = self.describe_batch(std::slice::from_ref(cloud))?;
        Ok(all.pop().unwrap_or_default())
    }

    /// Projects in parallel, then runs the graphs on batches of [`BATCH`].
    fn describe_batch(&mut self, clouds: &[PointCloud]) -> Result<Vec<Vec<f32>>, DescribeError> {
        let projection = self.engine.projection();
        let images = (self.project_all(clouds).into_iter())
            .map(|image| seen(image, projection))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(self.describe_images(&images, self.restore)?)
    }

    fn can_restore(&self) -> bool {
        self.engine.has_ldr()
    }

    fn set_restore(&mut self, restore: bool) {
        self.restore = restore && self.engine.has_ldr();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::manifest::GridSpec;

    #[test]
    fn compare_all_answers_as_compare_does_for_each_candidate() {
        let grid = Grid::new(
            2,
            GridSpec {
                features: 3,
                sectors: 8,
            },
        );
        let ranking = Ranking {
            threshold: 0.5,
            precision: None,
            grid: Some(grid),
        };
        let row = |seed: usize| -> Vec<f32> {
            (0..26)
                .map(|i| ((i * seed + 3) % 11) as f32 / 10.0 - 0.5)
                .collect()
        };
        let (q, a, b) = (row(3), row(5), row(7));
        let all = ranking.compare_all(&q, &[&a, &b]);
        assert_eq!(all, vec![ranking.compare(&q, &a), ranking.compare(&q, &b)]);
        assert!(all.iter().all(Option::is_some));
        let global = Ranking {
            grid: None,
            ..ranking
        };
        assert_eq!(global.compare_all(&q, &[&a]), vec![None]);
    }
}
