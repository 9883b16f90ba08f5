//! The flags of every command that loads the ITDNet graphs: where they are and which
//! ONNX Runtime provider runs them.

use std::path::PathBuf;

use itdnet::descriptor::DescriptorOptions;
use itdnet::model::runtime::{Provider, SessionConfig};

#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    /// The export folder (manifest.json, ldr.onnx, lpr.onnx) of the "itdnet" descriptor.
    #[arg(long, env = "ITDNET_MODELS", default_value = "onnx")]
    pub models: PathBuf,
    /// ONNX Runtime execution provider: openvino (the LDR in bf16 where the CPU has bf16
    /// instructions, else f32; the LPR in f32; falls back to cpu with a warning when it does
    /// not register) or cpu (fp32).
    #[arg(long, env = "ITDNET_PROVIDER", default_value = "openvino")]
    pub provider: Provider,
    /// ONNX Runtime threads per graph.
    #[arg(long, env = "ITDNET_THREADS", default_value_t = 2)]
    pub threads: usize,
}

impl ModelArgs {
    /// The session configuration these flags ask for.
    pub fn session(&self) -> SessionConfig {
        SessionConfig {
            intra_threads: self.threads.max(1),
            ..SessionConfig::with_provider(self.provider)
        }
    }

    /// What `descriptor::by_name` needs, restoring scans or not (of KITTI's scans: the
    /// command sets another source where it has one).
    pub fn descriptor_options(&self, restore: bool) -> DescriptorOptions {
        DescriptorOptions {
            models: Some(self.models.clone()),
            session: self.session(),
            restore,
            source: Default::default(),
        }
    }
}
