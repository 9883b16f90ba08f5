//! ONNX Runtime: finding its shared library, one process-wide environment, and graphs of
//! a batch input, an optional second input that does not depend on the batch (the LPR's
//! row elevations) and one output.
//!
//! The library is loaded at run time (`ort`'s `load-dynamic`): from `ORT_DYLIB_PATH`, or
//! from the `onnxruntime` wheel inside a `.venv` in the current directory or one above it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::ep::ArbitrarilyConfigurableExecutionProvider;
use ort::session::Session;
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};
use ort::value::{TensorElementType, TensorRef};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The environment variable naming the ONNX Runtime shared library.
pub const DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// Why ONNX Runtime or a graph could not be used.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// Neither source of the shared library exists.
    #[error(
        "ONNX Runtime not found: set {DYLIB_ENV} to libonnxruntime.so, or create .venv with the \
         onnxruntime wheel (`make venv`); looked for {looked}"
    )]
    LibraryNotFound {
        /// Where it looked.
        looked: String,
    },
    /// The library exists but could not be loaded or initialised.
    #[error("ONNX Runtime at {path}: {reason}")]
    LibraryLoad {
        /// The library.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
    /// A graph could not be loaded.
    #[error("graph {path}: {reason}")]
    GraphLoad {
        /// The graph file.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
    /// Inference failed.
    #[error("running {graph}: {reason}")]
    Inference {
        /// The graph's file name.
        graph: String,
        /// The cause.
        reason: String,
    },
}

/// Finds the ONNX Runtime shared library: `ORT_DYLIB_PATH` if set, else the wheel in the
/// nearest `.venv` from the current directory upwards.
pub fn library_path() -> Result<PathBuf, RuntimeError> {
    if let Some(path) = std::env::var_os(DYLIB_ENV) {
        let path = PathBuf::from(path);
        return if path.is_file() {
            Ok(path)
        } else {
            Err(RuntimeError::LibraryNotFound {
                looked: format!("{DYLIB_ENV}={} (no such file)", path.display()),
            })
        };
    }
    let cwd = std::env::current_dir().unwrap_or_default();
    for dir in cwd.ancestors() {
        if let Some(found) = find_in_venv(&dir.join(".venv")) {
            return Ok(found);
        }
    }
    Err(RuntimeError::LibraryNotFound {
        looked: format!(
            "{DYLIB_ENV} (unset) and .venv/lib/python3*/site-packages/onnxruntime/capi/ in {} and above",
            cwd.display()
        ),
    })
}

/// `libonnxruntime.so.*` inside a virtual environment's onnxruntime package.
fn find_in_venv(venv: &Path) -> Option<PathBuf> {
    let lib = std::fs::read_dir(venv.join("lib")).ok()?;
    for python in lib.flatten() {
        let capi = python.path().join("site-packages/onnxruntime/capi");
        for entry in std::fs::read_dir(&capi).into_iter().flatten().flatten() {
            let name = entry.file_name();
            if name.to_string_lossy().starts_with("libonnxruntime.so") {
                return Some(entry.path());
            }
        }
    }
    None
}

static ENVIRONMENT: OnceLock<Result<Environment, String>> = OnceLock::new();

/// The process-wide ONNX Runtime environment, loading the library on first use.
pub fn environment() -> Result<&'static Environment, RuntimeError> {
    let path = library_path()?;
    let result = ENVIRONMENT.get_or_init(|| {
        ort::init_from(&path)
            .map_err(|e| e.to_string())?
            .with_name("itdnet")
            .build()
            .map_err(|e| e.to_string())
    });
    result.as_ref().map_err(|reason| RuntimeError::LibraryLoad {
        path,
        reason: reason.clone(),
    })
}

/// Which ONNX Runtime execution provider runs a graph.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    /// ONNX Runtime's own CPU kernels, in fp32: exact, and available in every build.
    Cpu,
    /// The OpenVINO provider on the CPU, in the [`Precision`] each graph asks for: the LDR
    /// in bf16 where the CPU has bf16 instructions (~4x faster on AMX-BF16 cores, DESIGN.md),
    /// the LPR in f32. Falls back to [`Provider::Cpu`], with a warning, where the library
    /// has no OpenVINO provider.
    #[default]
    OpenVino,
}

impl Provider {
    /// The name the command line and logs use.
    pub fn name(self) -> &'static str {
        match self {
            Provider::Cpu => "cpu",
            Provider::OpenVino => "openvino",
        }
    }
}

impl std::fmt::Display for Provider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Provider {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cpu" => Ok(Provider::Cpu),
            "openvino" => Ok(Provider::OpenVino),
            _ => Err(format!("unknown provider '{s}' (known: cpu, openvino)")),
        }
    }
}

/// The precision a graph may run in on OpenVINO.
///
/// Measured on an AMD EPYC (Zen 5) with AVX512-BF16 (docs/models.md, "bf16 and the
/// descriptor"): in bf16 the shipped LPR's descriptors lay 0.10-0.19 (grid distance) from
/// their f32 selves, a fifth of the distance between real scans 3.55 m apart, and the LPR
/// ran slower (1.9 against 0.7 ms); the LDR ran 1.6x faster, and behind it an f32 LPR's
/// descriptors stayed within 0.06.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// bf16 where the CPU has bf16 instructions, else f32: the restoration, an image the
    /// LPR reads again.
    Fastest,
    /// f32 everywhere: descriptors, which a map keeps and compares with those described on
    /// other machines, against a threshold calibrated in f32.
    F32,
}

impl Precision {
    /// The OpenVINO precision hint on this CPU.
    fn openvino_hint(self) -> &'static str {
        match self {
            Precision::Fastest if cpu_has_bf16() => "bf16",
            _ => "f32",
        }
    }
}

/// How sessions run.
#[derive(Clone, Debug)]
pub struct SessionConfig {
    /// Threads for one operator (and OpenVINO's inference threads); the machine has 2 cores.
    pub intra_threads: usize,
    /// Graph optimisation level 0 (none) to 3 (all).
    pub optimization_level: u8,
    /// The execution provider asked for; [`Graph::provider`] says which one runs.
    pub provider: Provider,
    /// Whether ONNX Runtime's idle intra-op threads spin before they block. Off by
    /// default: on two shared cores a spinning thread takes the core from the decoding,
    /// projection and search that follow a graph call, and from the other session.
    pub spinning: bool,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            intra_threads: 2,
            optimization_level: 3,
            provider: Provider::default(),
            spinning: false,
        }
    }
}

impl SessionConfig {
    /// The default configuration on `provider`.
    pub fn with_provider(provider: Provider) -> Self {
        Self {
            provider,
            ..Self::default()
        }
    }
}

/// Whether the CPU has bf16 instructions (`amx_bf16` or `avx512_bf16` in /proc/cpuinfo).
/// Without them OpenVINO's bf16 hint emulates bf16 and is slower, not faster: on an
/// AVX-512 Xeon without either, the LDR took 207 ms in bf16 against 53 ms in f32.
pub fn cpu_has_bf16() -> bool {
    std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|info| lists_bf16(&info))
}

/// Whether a /proc/cpuinfo text lists a bf16 instruction set among its flags.
fn lists_bf16(cpuinfo: &str) -> bool {
    cpuinfo
        .lines()
        .filter(|line| line.starts_with("flags"))
        .flat_map(|line| {
            line.split_once(':')
                .map_or("", |(_, flags)| flags)
                .split_whitespace()
        })
        .any(|flag| flag == "amx_bf16" || flag == "avx512_bf16")
}

/// The OpenVINO provider as DESIGN.md verified it: device CPU, the precision hint `hint`,
/// `threads` inference threads, unpinned. An unknown key here makes registration fail
/// (caught).
fn openvino(threads: usize, hint: &str) -> ort::ep::ExecutionProviderDispatch {
    let load_config = serde_json::json!({
        "CPU": {
            "INFERENCE_PRECISION_HINT": hint,
            "INFERENCE_NUM_THREADS": threads.to_string(),
            // Pinned, the engines of two inference workers share the first core (measured:
            // 85 answered/s at 100 q/s against 99.5 unpinned); the cores are shared with the
            // HTTP, projection and search threads anyway.
            "ENABLE_CPU_PINNING": "NO",
        }
    });
    ort::ep::OpenVINO::default()
        .with_device_type("CPU")
        .with_arbitrary_config("load_config", load_config.to_string())
        .build()
        .error_on_failure()
}

/// A graph with an f32 batch input, optionally a second f32 input, and an f32 output.
pub struct Graph {
    session: Session,
    provider: Provider,
    name: String,
    input: Inlet,
    second: Option<Inlet>,
    output: Inlet,
}

/// A tensor of a graph: its name and declared shape (-1 for a dynamic dimension).
#[derive(Clone, Debug, PartialEq)]
pub struct Inlet {
    /// The tensor's name.
    pub name: String,
    /// Its declared shape.
    pub shape: Vec<i64>,
}

impl Inlet {
    fn of(outlet: &ort::value::Outlet) -> Result<Self, String> {
        Ok(Self {
            name: outlet.name().to_owned(),
            shape: f32_shape(outlet)?,
        })
    }
}

/// The declared shape of an f32 tensor (-1 for a dynamic dimension), or why it is not one.
fn f32_shape(outlet: &ort::value::Outlet) -> Result<Vec<i64>, String> {
    let ty = outlet.dtype();
    match (ty.tensor_type(), ty.tensor_shape()) {
        (Some(TensorElementType::Float32), Some(shape)) => Ok(shape.iter().copied().collect()),
        _ => Err(format!("'{}' is {ty}, not an f32 tensor", outlet.name())),
    }
}

impl Graph {
    /// Loads a graph file, checking that it has one or two inputs and at least one output.
    ///
    /// With [`Provider::OpenVino`] asked for, a provider that does not register, or a
    /// session it cannot build, is logged and the graph loads on the CPU provider instead:
    /// a slower engine is better than none, and the log line says which one runs.
    pub fn load(
        path: &Path,
        config: &SessionConfig,
        precision: Precision,
    ) -> Result<Self, RuntimeError> {
        let env = environment()?;
        let fail = |reason: String| RuntimeError::GraphLoad {
            path: path.to_owned(),
            reason,
        };
        let level = match config.optimization_level {
            0 => GraphOptimizationLevel::Disable,
            1 => GraphOptimizationLevel::Level1,
            2 => GraphOptimizationLevel::Level2,
            _ => GraphOptimizationLevel::Level3,
        };
        let builder = || -> Result<SessionBuilder, RuntimeError> {
            Session::builder(env)
                .and_then(|b| Ok(b.with_optimization_level(level)?))
                .and_then(|b| Ok(b.with_intra_threads(config.intra_threads)?))
                .and_then(|b| Ok(b.with_intra_op_spinning(config.spinning)?))
                .map_err(|e| fail(e.to_string()))
        };
        let file = path.display();
        let mut openvino_session = None;
        if config.provider == Provider::OpenVino {
            let provider = openvino(config.intra_threads, precision.openvino_hint());
            match builder()?.with_execution_providers([provider]) {
                Err(e) => tracing::warn!(
                    graph = %file,
                    "the OpenVINO provider did not register ({e}); running on the CPU provider"
                ),
                Ok(mut b) => match b.commit_from_file(path) {
                    Ok(session) => openvino_session = Some(session),
                    Err(e) => tracing::warn!(
                        graph = %file,
                        "no OpenVINO session ({e}); running on the CPU provider"
                    ),
                },
            }
        }
        let (session, provider) = match openvino_session {
            Some(session) => (session, Provider::OpenVino),
            None => (
                builder()?
                    .commit_from_file(path)
                    .map_err(|e| fail(e.to_string()))?,
                Provider::Cpu,
            ),
        };
        tracing::info!(
            graph = %file,
            provider = provider.name(),
            precision = if provider == Provider::OpenVino { precision.openvino_hint() } else { "fp32" },
            threads = config.intra_threads,
            "graph loaded"
        );
        let (input, second) = match session.inputs() {
            [input] => (input, None),
            [input, second] => (input, Some(Inlet::of(second).map_err(fail)?)),
            inputs => {
                return Err(fail(format!(
                    "{} inputs where one or two are expected",
                    inputs.len()
                )));
            }
        };
        let Some(output) = session.outputs().first() else {
            return Err(fail("no output".into()));
        };
        Ok(Self {
            name: path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            input: Inlet::of(input).map_err(fail)?,
            second,
            output: Inlet::of(output).map_err(fail)?,
            session,
            provider,
        })
    }

    /// The provider that actually runs this graph (after any fallback).
    pub fn provider(&self) -> Provider {
        self.provider
    }

    /// The graph file's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The batch input.
    pub fn input(&self) -> &Inlet {
        &self.input
    }

    /// The second input, where the graph has one.
    pub fn second_input(&self) -> Option<&Inlet> {
        self.second.as_ref()
    }

    /// The output.
    pub fn output(&self) -> &Inlet {
        &self.output
    }

    /// Runs the graph on one batch of `shape`, and `second` as its second input (a vector)
    /// where it has one; returns the output's shape and values.
    pub fn run(
        &mut self,
        shape: &[usize],
        data: &[f32],
        second: &[f32],
    ) -> Result<(Vec<usize>, Vec<f32>), RuntimeError> {
        let fail = |reason: String| RuntimeError::Inference {
            graph: self.name.clone(),
            reason,
        };
        let tensor =
            TensorRef::from_array_view((shape.to_vec(), data)).map_err(|e| fail(e.to_string()))?;
        let outputs = match &self.second {
            None => self
                .session
                .run(ort::inputs![self.input.name.as_str() => tensor]),
            Some(inlet) => {
                let vector = TensorRef::from_array_view((vec![second.len()], second))
                    .map_err(|e| fail(e.to_string()))?;
                self.session.run(ort::inputs![
                    self.input.name.as_str() => tensor,
                    inlet.name.as_str() => vector,
                ])
            }
        }
        .map_err(|e| fail(e.to_string()))?;
        let (out_shape, values) = outputs[self.output.name.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(|e| fail(e.to_string()))?;
        let out_shape = out_shape.iter().map(|&d| d as usize).collect();
        Ok((out_shape, values.to_vec()))
    }
}

#[cfg(test)]
mod tests {
    use super::lists_bf16;

    #[test]
    fn bf16_is_read_from_the_cpu_flags_only() {
        let amx = "processor : 0\nflags : fpu avx2 avx512f amx_bf16 amx_tile\n";
        assert!(lists_bf16(amx));
        assert!(lists_bf16("flags\t\t: sse2 avx512_bf16\n"));
        assert!(!lists_bf16("flags : fpu sse2 avx2 avx512f avx512bw\n"));
        // A model name that mentions bf16 is not a flag.
        assert!(!lists_bf16(
            "model name : amx_bf16 edition\nflags : fpu avx2\n"
        ));
    }
}
