//! `onnx/manifest.json`: the contract between the exporter (`training/`) and the service.
//!
//! The exporter writes it next to `ldr.onnx` and `lpr.onnx`; the service reads it, checks
//! each graph's sha256 and tensor names and shapes against it, and projects scans with its
//! projection, so a graph is never fed images made another way than it was trained on.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::fsutil::IoError;
use crate::lidar::projection::Projection;

/// The manifest format this build reads.
pub const FORMAT_VERSION: u32 = 1;

/// One dimension of a declared shape: a size, or a name for a dynamic one ("batch").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A dynamic dimension.
    Named(String),
}

/// A tensor of a graph: its name, shape and element type.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorSpec {
    /// The tensor's name in the graph.
    pub name: String,
    /// Its shape.
    pub shape: Vec<Dim>,
    /// Its element type; the service reads `float32` only.
    pub dtype: String,
}

/// One graph file and its tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraphSpec {
    /// File name, relative to the manifest's folder.
    pub file: String,
    /// Hex sha256 of the file.
    pub sha256: String,
    /// The input tensor.
    pub input: TensorSpec,
    /// The output tensor.
    pub output: TensorSpec,
    /// A second input, `[H]`: the elevation in radians of each image row's centre, which
    /// the engine fills from the scans' projection (another sensor's rows span another
    /// field). An LPR with a bird's-eye branch takes it; exports older than it have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub row_elevation: Option<TensorSpec>,
}

/// The graphs of an export.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Graphs {
    /// The restoration network: [batch, 2, H, W] in and out; absent from the export of a
    /// direct-mode run, which trains the LPR alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ldr: Option<GraphSpec>,
    /// The recognition network: [batch, 2, H, W] (and, with a bird's-eye branch, the rows'
    /// elevations) in, [batch, D] L2-normalised out.
    pub lpr: GraphSpec,
}

/// The shape of a learned grid: `features` rows of `sectors` values, row-major.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct GridSpec {
    /// Features per sector.
    pub features: usize,
    /// Azimuth sectors (the circular axis).
    pub sectors: usize,
}

/// The parsed manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Must equal [`FORMAT_VERSION`].
    pub format: u32,
    /// Model preset (`small`, `paper`, ...), for people.
    pub preset: String,
    /// How scans become the graphs' input.
    pub projection: Projection,
    /// The graphs.
    pub graphs: Graphs,
    /// Length of the LPR's output row: the descriptor, then the grid where there is one.
    pub descriptor_size: usize,
    /// The learned bird's-eye grid that ends the row (`descriptor::grid`), when the LPR
    /// has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<GridSpec>,
    /// How descriptors are compared; the service reads `euclidean` only.
    pub distance: String,
    /// Largest descriptor distance still called a match.
    pub match_threshold: f32,
    /// The share of accepted top-1 matches that were right on held-out data at that
    /// threshold, when it was calibrated to one (the exporter's default, 0.95); absent
    /// when the threshold was given by hand.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub match_precision: Option<f32>,
    /// The match threshold of the fused distance (`descriptor::fused`), calibrated on
    /// held-out data by scripts/calibrate_fusion.sh; absent until then.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fusion_threshold: Option<f32>,
    /// The precision [`Manifest::fusion_threshold`] was calibrated at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fusion_precision: Option<f32>,
    /// The models' configuration, kept for people.
    #[serde(default)]
    pub config: serde_json::Value,
    /// The exporter's ONNX Runtime against PyTorch check, kept for people.
    #[serde(default)]
    pub parity: serde_json::Value,
}

/// Why a manifest or its graphs were refused.
#[derive(Debug, Error)]
pub enum ManifestError {
    /// The manifest could not be read.
    #[error(transparent)]
    Io(#[from] IoError),
    /// The manifest is not valid JSON of the expected shape.
    #[error("{path}: {cause}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        cause: serde_json::Error,
    },
    /// The manifest and what it describes disagree.
    #[error("{path}: {reason}")]
    Mismatch {
        /// The manifest or graph file.
        path: PathBuf,
        /// What disagrees.
        reason: String,
    },
}

impl Manifest {
    /// Reads and validates `manifest.json` (format, projection, threshold); the graphs are
    /// checked by [`Manifest::verify_graph_file`].
    pub fn read(path: &Path) -> Result<Self, ManifestError> {
        let text = std::fs::read_to_string(path).map_err(IoError::at(path))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|cause| ManifestError::Parse {
                path: path.to_owned(),
                cause,
            })?;
        let mismatch = |reason: String| ManifestError::Mismatch {
            path: path.to_owned(),
            reason,
        };
        if manifest.format != FORMAT_VERSION {
            return Err(mismatch(format!(
                "format {} where this build reads {FORMAT_VERSION}",
                manifest.format
            )));
        }
        manifest
            .projection
            .validate()
            .map_err(|e| mismatch(e.to_string()))?;
        if manifest.descriptor_size == 0 || !manifest.match_threshold.is_finite() {
            return Err(mismatch(
                "descriptor_size must be positive and match_threshold finite".into(),
            ));
        }
        if let Some(grid) = manifest.grid
            && (grid.features == 0
                || grid.sectors == 0
                || grid
                    .features
                    .checked_mul(grid.sectors)
                    .is_none_or(|cells| cells >= manifest.descriptor_size))
        {
            return Err(mismatch(format!(
                "a grid of {} x {} does not fit a {}-long row after a descriptor",
                grid.features, grid.sectors, manifest.descriptor_size
            )));
        }
        if manifest.distance != "euclidean" {
            return Err(mismatch(format!(
                "distance '{}' where this build compares euclidean distances",
                manifest.distance
            )));
        }
        // A graph is a file of the export's own folder, never a path out of it.
        let graphs = manifest.graphs.ldr.iter().chain([&manifest.graphs.lpr]);
        for graph in graphs {
            let mut parts = Path::new(&graph.file).components();
            let plain = matches!(parts.next(), Some(std::path::Component::Normal(_)))
                && parts.next().is_none();
            if !plain {
                return Err(mismatch(format!(
                    "graph file '{}' is not a file name in the export's folder",
                    graph.file
                )));
            }
        }
        let (h, w) = (manifest.projection.height, manifest.projection.width);
        let image = [Dim::Fixed(2), Dim::Fixed(h), Dim::Fixed(w)];
        let descriptor = [Dim::Fixed(manifest.descriptor_size)];
        let mut expected = Vec::new();
        if let Some(ldr) = &manifest.graphs.ldr {
            expected.push(("ldr input", &ldr.input, &image[..]));
            expected.push(("ldr output", &ldr.output, &image[..]));
        }
        expected.push(("lpr input", &manifest.graphs.lpr.input, &image[..]));
        expected.push(("lpr output", &manifest.graphs.lpr.output, &descriptor[..]));
        for (what, tensor, dims) in expected {
            let shape_ok = tensor.shape.len() == dims.len() + 1 && tensor.shape[1..] == *dims;
            if !shape_ok || tensor.dtype != "float32" {
                return Err(mismatch(format!(
                    "{what} '{}' is {:?} {}, not [batch, {dims:?}] float32 for a {h} x {w} projection",
                    tensor.name, tensor.shape, tensor.dtype
                )));
            }
        }
        let ldr = manifest.graphs.ldr.iter().map(|graph| ("ldr", graph));
        for (what, graph) in ldr.chain([("lpr", &manifest.graphs.lpr)]) {
            let Some(rows) = &graph.row_elevation else {
                continue;
            };
            if rows.shape != [Dim::Fixed(h)] || rows.dtype != "float32" {
                return Err(mismatch(format!(
                    "{what} row_elevation '{}' is {:?} {}, not [{h}] float32 (one per row)",
                    rows.name, rows.shape, rows.dtype
                )));
            }
        }
        Ok(manifest)
    }

    /// The descriptor's length: the row less the grid.
    pub fn key_size(&self) -> usize {
        self.descriptor_size - self.grid.map_or(0, |g| g.features * g.sectors)
    }

    /// The projection the graphs were trained with.
    pub fn projection(&self) -> Projection {
        self.projection.clone()
    }

    /// Checks that a graph file's sha256 is the manifest's.
    pub fn verify_graph_file(spec: &GraphSpec, path: &Path) -> Result<(), ManifestError> {
        let bytes = std::fs::read(path).map_err(IoError::at(path))?;
        let digest = sha256_hex(&bytes);
        if !digest.eq_ignore_ascii_case(&spec.sha256) {
            return Err(ManifestError::Mismatch {
                path: path.to_owned(),
                reason: format!(
                    "sha256 is {digest}, the manifest says {}: graph and manifest are from different exports",
                    spec.sha256
                ),
            });
        }
        Ok(())
    }
}

/// Lower-case hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest_json(version: u32, height: usize) -> String {
        let graph = |name: &str, output: &str, shape: &str| {
            format!(
                r#"{{"file": "{name}.onnx", "sha256": "00",
                "input": {{"name": "range_image", "shape": ["batch", 2, 64, 1024], "dtype": "float32"}},
                "output": {{"name": "{output}", "shape": {shape}, "dtype": "float32"}}}}"#
            )
        };
        format!(
            r#"{{"format": {version}, "preset": "small",
            "projection": {{"sensor": "hdl64", "fov_up_deg": 3.0, "fov_down_deg": -25.0,
                "height": {height}, "width": 1024, "r_min": 2.0, "r_max": 80.0, "intensity_scale": 1.0}},
            "graphs": {{"ldr": {}, "lpr": {}}},
            "descriptor_size": 256, "distance": "euclidean", "match_threshold": 0.5}}"#,
            graph("ldr", "restored", r#"["batch", 2, 64, 1024]"#),
            graph("lpr", "descriptor", r#"["batch", 256]"#),
        )
    }

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("manifest.json");
        std::fs::write(&path, text).unwrap();
        (dir, path)
    }

    #[test]
    fn a_direct_export_without_an_ldr_is_a_valid_manifest() {
        let mut json: serde_json::Value = serde_json::from_str(&manifest_json(1, 64)).unwrap();
        json["graphs"].as_object_mut().unwrap().remove("ldr");
        let (_dir, path) = write(&json.to_string());
        let manifest = Manifest::read(&path).unwrap();
        assert!(manifest.graphs.ldr.is_none());
        assert_eq!(manifest.graphs.lpr.output.name, "descriptor");
    }

    #[test]
    fn a_grid_ends_the_row_after_the_key_and_one_that_does_not_fit_is_refused() {
        let mut json: serde_json::Value = serde_json::from_str(&manifest_json(1, 64)).unwrap();
        json["grid"] = serde_json::json!({"features": 3, "sectors": 64});
        let (_dir, path) = write(&json.to_string());
        let manifest = Manifest::read(&path).unwrap();
        assert_eq!(manifest.key_size(), 256 - 3 * 64);
        json["grid"] = serde_json::json!({"features": 4, "sectors": 64});
        let (_dir, path) = write(&json.to_string());
        let err = Manifest::read(&path).unwrap_err().to_string();
        assert!(
            err.contains("a grid of 4 x 64 does not fit a 256-long row"),
            "{err}"
        );
        // A product that overflows is refused as well, not wrapped to a fit.
        json["grid"] = serde_json::json!({"features": 1u64 << 32, "sectors": 1u64 << 32});
        let (_dir, path) = write(&json.to_string());
        let err = Manifest::read(&path).unwrap_err().to_string();
        assert!(err.contains("does not fit"), "{err}");
    }

    #[test]
    fn a_row_elevation_input_holds_one_float_per_row() {
        let mut json: serde_json::Value = serde_json::from_str(&manifest_json(1, 64)).unwrap();
        let rows = |shape: serde_json::Value, dtype: &str| serde_json::json!({"name": "row_elevation", "shape": shape, "dtype": dtype});
        json["graphs"]["lpr"]["row_elevation"] = rows(serde_json::json!([64]), "float32");
        let (_dir, path) = write(&json.to_string());
        let manifest = Manifest::read(&path).unwrap();
        assert_eq!(
            manifest.graphs.lpr.row_elevation.unwrap().name,
            "row_elevation"
        );
        for (shape, dtype) in [
            (serde_json::json!([32]), "float32"),
            (serde_json::json!(["batch", 64]), "float32"),
            (serde_json::json!([64]), "float64"),
        ] {
            json["graphs"]["lpr"]["row_elevation"] = rows(shape, dtype);
            let (_dir, path) = write(&json.to_string());
            let err = Manifest::read(&path).unwrap_err().to_string();
            assert!(
                err.contains("lpr row_elevation") && err.contains("not [64] float32"),
                "{err}"
            );
        }
    }

    #[test]
    fn valid_manifest_gives_its_projection() {
        let (_dir, path) = write(&manifest_json(1, 64));
        let manifest = Manifest::read(&path).unwrap();
        assert_eq!(manifest.projection(), Projection::hdl64());
        assert_eq!(manifest.descriptor_size, 256);
        assert_eq!(manifest.key_size(), 256);
        assert_eq!(manifest.graphs.lpr.output.name, "descriptor");
    }

    #[test]
    fn a_graph_file_outside_the_export_folder_is_refused() {
        for file in ["/dev/zero", "../lpr.onnx", "sub/lpr.onnx", ""] {
            let mut json: serde_json::Value = serde_json::from_str(&manifest_json(1, 64)).unwrap();
            json["graphs"]["lpr"]["file"] = file.into();
            let (_dir, path) = write(&json.to_string());
            let err = Manifest::read(&path).unwrap_err().to_string();
            assert!(
                err.contains("is not a file name in the export's folder"),
                "{file}: {err}"
            );
        }
    }

    #[test]
    fn other_format_version_is_refused() {
        let (_dir, path) = write(&manifest_json(2, 64));
        let err = Manifest::read(&path).unwrap_err().to_string();
        assert!(err.contains("format 2"), "{err}");
    }

    #[test]
    fn invalid_projection_is_refused() {
        let (_dir, path) = write(&manifest_json(1, 0));
        let err = Manifest::read(&path).unwrap_err().to_string();
        assert!(err.contains("height and width must be positive"), "{err}");
    }

    #[test]
    fn graph_shapes_that_disagree_with_the_projection_are_refused() {
        let (_dir, path) = write(&manifest_json(1, 32));
        let err = Manifest::read(&path).unwrap_err().to_string();
        assert!(
            err.contains("ldr input 'range_image'") && err.contains("32 x 1024"),
            "{err}"
        );
    }

    #[test]
    fn graph_with_another_sha256_is_refused() {
        let (dir, _) = write("");
        let graph = dir.path().join("lpr.onnx");
        std::fs::write(&graph, b"not the exported graph").unwrap();
        let tensor = |name: &str| TensorSpec {
            name: name.into(),
            shape: vec![Dim::Named("batch".into()), Dim::Fixed(256)],
            dtype: "float32".into(),
        };
        let spec = GraphSpec {
            file: "lpr.onnx".into(),
            sha256: sha256_hex(b"the exported graph"),
            input: tensor("range_image"),
            output: tensor("descriptor"),
            row_elevation: None,
        };
        let err = Manifest::verify_graph_file(&spec, &graph)
            .unwrap_err()
            .to_string();
        assert!(err.contains("different exports"), "{err}");
        std::fs::write(&graph, b"the exported graph").unwrap();
        Manifest::verify_graph_file(&spec, &graph).unwrap();
    }
}
