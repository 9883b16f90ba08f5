//! The ITDNet engine: the LDR (restoration) and LPR (descriptor) graphs of one export,
//! loaded and checked against their manifest, run on batches of range images.

use std::path::{Path, PathBuf};

use thiserror::Error;

use super::manifest::{GraphSpec, Manifest, ManifestError, TensorSpec};
use super::runtime::{Graph, Inlet, Precision, Provider, RuntimeError, SessionConfig};
use crate::lidar::projection::{Projection, RangeImage};
use crate::lidar::source::ScanSource;

/// Why the engine could not load or run.
#[derive(Debug, Error)]
pub enum EngineError {
    /// The manifest was refused.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// ONNX Runtime failed.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// A graph's tensors disagree with the manifest.
    #[error("{path}: {reason}")]
    Contract {
        /// The graph file.
        path: PathBuf,
        /// What disagrees.
        reason: String,
    },
    /// Restoration was asked of an export without an LDR (a direct-mode run).
    #[error("these graphs have no LDR (a direct-mode export): restoration is not available")]
    NoLdr,
    /// An intensity scale that cannot be.
    #[error("intensity scale {0}: it must be positive and finite")]
    IntensityScale(f64),
    /// A graph answered a batch with a tensor of another shape.
    #[error("{graph} answered a batch with shape {got:?}, expected {expected:?}")]
    Output {
        /// The graph file's name.
        graph: String,
        /// The shape it returned.
        got: Vec<usize>,
        /// One output per image of the batch.
        expected: Vec<usize>,
    },
    /// An input image does not have the manifest's size.
    #[error("range image is {got}, the graphs take {expected}")]
    ImageSize {
        /// H x W of the image given.
        got: String,
        /// H x W of the manifest.
        expected: String,
    },
}

/// The two graphs of one export and their manifest.
pub struct Engine {
    manifest: Manifest,
    projection: Projection,
    /// The projection's row elevations, for the graphs that take them.
    row_elevation: Vec<f32>,
    ldr: Option<Graph>,
    lpr: Graph,
}

/// Whether a declared dimension (-1 = dynamic) accepts `size`.
fn accepts(declared: i64, size: usize) -> bool {
    declared == -1 || declared == size as i64
}

/// Why a graph's declared shapes break the contract, if they do: a dynamic batch,
/// `[batch, 2, height, width]` in and `[batch, output_dims..]` out (-1: dynamic).
fn shape_contract(
    input: &[i64],
    output: &[i64],
    height: usize,
    width: usize,
    output_dims: &[usize],
) -> Result<(), String> {
    let input_ok = input.len() == 4
        && accepts(input[1], 2)
        && accepts(input[2], height)
        && accepts(input[3], width);
    if !input_ok {
        return Err(format!(
            "input shape {input:?} does not take [batch, 2, {height}, {width}]"
        ));
    }
    let output_ok = output.len() == output_dims.len() + 1
        && output[1..]
            .iter()
            .zip(output_dims)
            .all(|(&d, &s)| accepts(d, s));
    if !output_ok {
        return Err(format!(
            "output shape {output:?} is not [batch, {output_dims:?}]"
        ));
    }
    // Batches of any size go through one run: a fixed batch would fail at the first batch
    // of another size, long after the service started.
    if input[0] != -1 || output[0] != -1 {
        return Err(format!(
            "the batch dimension is fixed (input {input:?}, output {output:?}): export the \
             graph with a dynamic batch, as training/itdnet_training/export.py does"
        ));
    }
    Ok(())
}

/// Why a graph's second input breaks the contract, if it does: it is the manifest's
/// `row_elevation`, `[height]`, or neither has one.
fn second_input_contract(
    second: Option<&Inlet>,
    spec: Option<&TensorSpec>,
    height: usize,
) -> Result<(), String> {
    match (second, spec) {
        (None, None) => Ok(()),
        (Some(inlet), Some(spec)) if inlet.name == spec.name => {
            if inlet.shape.len() == 1 && accepts(inlet.shape[0], height) {
                Ok(())
            } else {
                Err(format!(
                    "row elevation input '{}' is {:?}, not [{height}] (one per row)",
                    inlet.name, inlet.shape
                ))
            }
        }
        (Some(inlet), Some(spec)) => Err(format!(
            "the second input is '{}', the manifest's row_elevation says '{}'",
            inlet.name, spec.name
        )),
        (Some(inlet), None) => Err(format!(
            "the graph takes a second input '{}' that the manifest does not name",
            inlet.name
        )),
        (None, Some(spec)) => Err(format!(
            "the manifest's row_elevation '{}' is not an input of the graph",
            spec.name
        )),
    }
}

fn load_graph(
    dir: &Path,
    spec: &GraphSpec,
    output_dims: &[usize],
    config: &SessionConfig,
    precision: Precision,
    height: usize,
    width: usize,
) -> Result<Graph, EngineError> {
    let path = dir.join(&spec.file);
    Manifest::verify_graph_file(spec, &path)?;
    let graph = Graph::load(&path, config, precision)?;
    let contract = |reason: String| EngineError::Contract {
        path: path.clone(),
        reason,
    };
    let (input, output) = (graph.input(), graph.output());
    if input.name != spec.input.name || output.name != spec.output.name {
        return Err(contract(format!(
            "tensors are '{}' -> '{}', the manifest says '{}' -> '{}'",
            input.name, output.name, spec.input.name, spec.output.name
        )));
    }
    shape_contract(&input.shape, &output.shape, height, width, output_dims).map_err(contract)?;
    second_input_contract(graph.second_input(), spec.row_elevation.as_ref(), height)
        .map_err(contract)?;
    Ok(graph)
}

/// Runs `graph` on a batch of `shape` (and the rows' elevations, where it takes them),
/// checking it answered one `item`-shaped output per image: a graph that returned fewer
/// would otherwise shift every answer after the gap.
fn run_batch(
    graph: &mut Graph,
    shape: &[usize],
    data: &[f32],
    row_elevation: &[f32],
    item: &[usize],
) -> Result<Vec<f32>, EngineError> {
    let (got, values) = graph.run(shape, data, row_elevation)?;
    check_output(graph.name(), got, shape[0], item)?;
    Ok(values)
}

/// Refuses an output of shape `got` that is not one `item` per image of a batch of `images`.
fn check_output(
    graph: &str,
    got: Vec<usize>,
    images: usize,
    item: &[usize],
) -> Result<(), EngineError> {
    let expected: Vec<usize> = std::iter::once(images)
        .chain(item.iter().copied())
        .collect();
    if got != expected {
        return Err(EngineError::Output {
            graph: graph.to_owned(),
            got,
            expected,
        });
    }
    Ok(())
}

impl Engine {
    /// Loads `manifest.json`, `ldr.onnx` (unless the manifest has none: a direct-mode
    /// export) and `lpr.onnx` from `dir`, checks them against one another, and warms the
    /// graphs up with batches of one and two empty images.
    pub fn load(dir: &Path, config: &SessionConfig) -> Result<Self, EngineError> {
        let manifest = Manifest::read(&dir.join("manifest.json"))?;
        let projection = manifest.projection();
        let (h, w) = (projection.height, projection.width);
        let ldr = match &manifest.graphs.ldr {
            Some(spec) => Some(load_graph(
                dir,
                spec,
                &[2, h, w],
                config,
                Precision::Fastest,
                h,
                w,
            )?),
            None => None,
        };
        let lpr = load_graph(
            dir,
            &manifest.graphs.lpr,
            &[manifest.descriptor_size],
            config,
            Precision::F32,
            h,
            w,
        )?;
        let has_bev = manifest.config["lpr"]["bev"] == serde_json::Value::Bool(true);
        if has_bev && manifest.graphs.lpr.row_elevation.is_none() {
            tracing::warn!(
                models = %dir.display(),
                "these graphs' bird's-eye branch reads every sensor's rows at the training \
                 sensor's elevations: re-export them (export.py --graphs_from) for true heights \
                 on other sensors"
            );
        }
        let mut engine = Self {
            manifest,
            row_elevation: projection.row_elevations(),
            projection,
            ldr,
            lpr,
        };
        // One image (a query's batch) and two: a graph that declares a dynamic batch but
        // cannot run one is refused here, not at the service's first batch.
        let empty = RangeImage {
            height: h,
            width: w,
            data: vec![crate::lidar::projection::EMPTY; 2 * h * w],
        };
        let pair = [empty.clone(), empty];
        for batch in [&pair[..1], &pair[..]] {
            if engine.has_ldr() {
                engine.restore(batch)?;
            }
            engine.describe(batch)?;
        }
        Ok(engine)
    }

    /// The manifest the graphs came with.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The providers that actually run the LDR (if any) and the LPR (after any fallback).
    pub fn providers(&self) -> (Option<Provider>, Provider) {
        (self.ldr.as_ref().map(Graph::provider), self.lpr.provider())
    }

    /// Whether the export has a restoration network.
    pub fn has_ldr(&self) -> bool {
        self.ldr.is_some()
    }

    /// The projection scans must go through before they reach the graphs.
    pub fn projection(&self) -> &Projection {
        &self.projection
    }

    /// Reads scans of `source` instead of the manifest's: intensities of its full scale (255
    /// for the 8-bit intensities of Ouster or Boreas scans) keep the [0, 1] channel the
    /// graphs were trained on, and another sensor's beams fill the image's rows
    /// ([`ScanSource::projection`]), the graphs told those rows' elevations.
    pub fn set_source(&mut self, source: &ScanSource) -> Result<(), EngineError> {
        let scale = source.intensity_scale;
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(EngineError::IntensityScale(scale));
        }
        self.projection = source.projection(&self.manifest.projection());
        self.row_elevation = self.projection.row_elevations();
        Ok(())
    }

    /// Stacks images into one [batch, 2, H, W] tensor, refusing a wrong size.
    fn batch(&self, images: &[RangeImage]) -> Result<(Vec<usize>, Vec<f32>), EngineError> {
        let (h, w) = (self.projection.height, self.projection.width);
        let mut data = Vec::with_capacity(images.len() * 2 * h * w);
        for image in images {
            if (image.height, image.width) != (h, w) {
                return Err(EngineError::ImageSize {
                    got: format!("{} x {}", image.height, image.width),
                    expected: format!("{h} x {w}"),
                });
            }
            data.extend_from_slice(&image.data);
        }
        Ok((vec![images.len(), 2, h, w], data))
    }

    /// Restores weather-degraded images (LDR), one output per input.
    pub fn restore(&mut self, images: &[RangeImage]) -> Result<Vec<RangeImage>, EngineError> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let (shape, data) = self.batch(images)?;
        let (h, w) = (self.projection.height, self.projection.width);
        let ldr = self.ldr.as_mut().ok_or(EngineError::NoLdr)?;
        let restored = run_batch(ldr, &shape, &data, &self.row_elevation, &[2, h, w])?;
        Ok(restored
            .chunks_exact(2 * h * w)
            .map(|c| RangeImage {
                height: h,
                width: w,
                data: c.to_vec(),
            })
            .collect())
    }

    /// Describes images (LPR): one L2-normalised descriptor per input.
    pub fn describe(&mut self, images: &[RangeImage]) -> Result<Vec<Vec<f32>>, EngineError> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let (shape, data) = self.batch(images)?;
        let size = self.manifest.descriptor_size;
        let descriptors = run_batch(&mut self.lpr, &shape, &data, &self.row_elevation, &[size])?;
        Ok(descriptors
            .chunks_exact(size)
            .map(<[f32]>::to_vec)
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_of_a_dynamic_batch_and_the_manifest_sizes_are_taken() {
        assert_eq!(
            shape_contract(&[-1, 2, 64, 256], &[-1, 256], 64, 256, &[256]),
            Ok(())
        );
        assert_eq!(
            shape_contract(&[-1, 2, -1, -1], &[-1, -1], 64, 256, &[256]),
            Ok(())
        );
    }

    #[test]
    fn a_fixed_batch_is_refused_saying_how_to_export() {
        for (input, output) in [([1, 2, 64, 256], [-1, 256]), ([-1, 2, 64, 256], [1, 256])] {
            let why = shape_contract(&input, &output, 64, 256, &[256]).unwrap_err();
            assert!(why.contains("batch dimension is fixed"), "{why}");
            assert!(why.contains("dynamic batch"), "{why}");
        }
    }

    #[test]
    fn another_image_size_or_descriptor_length_is_refused() {
        let why = shape_contract(&[-1, 2, 32, 256], &[-1, 256], 64, 256, &[256]).unwrap_err();
        assert!(why.contains("does not take [batch, 2, 64, 256]"), "{why}");
        let why = shape_contract(&[], &[-1, 256], 64, 256, &[256]).unwrap_err();
        assert!(why.contains("input shape [] does not take"), "{why}");
        let why = shape_contract(&[-1, 2, 64, 256], &[], 64, 256, &[256]).unwrap_err();
        assert!(why.contains("output shape [] is not"), "{why}");
        let why = shape_contract(&[-1, 2, 64, 256], &[-1, 128], 64, 256, &[256]).unwrap_err();
        assert!(why.contains("is not [batch, [256]]"), "{why}");
    }

    #[test]
    fn a_second_input_is_the_manifests_row_elevation_of_one_value_per_row() {
        let inlet = |name: &str, shape: Vec<i64>| Inlet {
            name: name.into(),
            shape,
        };
        let spec = TensorSpec {
            name: "row_elevation".into(),
            shape: vec![crate::model::manifest::Dim::Fixed(64)],
            dtype: "float32".into(),
        };
        let rows = inlet("row_elevation", vec![64]);
        assert_eq!(second_input_contract(None, None, 64), Ok(()));
        assert_eq!(second_input_contract(Some(&rows), Some(&spec), 64), Ok(()));
        let dynamic = inlet("row_elevation", vec![-1]);
        assert_eq!(
            second_input_contract(Some(&dynamic), Some(&spec), 64),
            Ok(())
        );
        let refused = [
            (
                Some(inlet("row_elevation", vec![32])),
                Some(&spec),
                "not [64]",
            ),
            (
                Some(inlet("pitch", vec![64])),
                Some(&spec),
                "second input is 'pitch'",
            ),
            (Some(rows.clone()), None, "manifest does not name"),
            (None, Some(&spec), "not an input of the graph"),
        ];
        for (second, spec, why) in refused {
            let err = second_input_contract(second.as_ref(), spec, 64).unwrap_err();
            assert!(err.contains(why), "{err}");
        }
    }

    #[test]
    fn an_output_that_is_not_one_item_per_image_is_refused() {
        assert!(check_output("lpr.onnx", vec![3, 256], 3, &[256]).is_ok());
        let err = check_output("lpr.onnx", vec![1, 256], 3, &[256]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "lpr.onnx answered a batch with shape [1, 256], expected [3, 256]"
        );
    }
}
