//! `itdnet eval`: the paper's benchmark on a dataset through the real graphs.

use std::path::PathBuf;

use itdnet::eval::plan::{BoreasSplit, ProtocolKind, QueryWeather};
use itdnet::eval::report;
use itdnet::eval::run::{self, EvalOptions, Mode};

use super::models::ModelArgs;
use super::progress::with_bar;
use super::source::SourceArgs;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// The clean dataset root: DIR/sequences/NN/{velodyne/*.bin, poses.txt, calib.txt,
    /// times.txt} (what `itdnet simulate` writes). The database comes from it, and the
    /// clean twin of every query.
    #[arg(long)]
    dataset: PathBuf,
    /// Where the weather queries are: the folder `itdnet weather-twin --out` wrote (its
    /// test/KIND_mixed is used), a KIND_mixed folder's parent, or one run folder holding
    /// sequences/ (as `itdnet weather` writes). Not needed for --weather clean.
    #[arg(long)]
    weather_root: Option<PathBuf>,
    /// kitti (same-sequence revisits, 50 frames excluded, 5 m), apollo (run 00 against
    /// run 01, 5 m) or boreas (run 00 against 01, or 01 and 02 with --boreas hard; 15 m).
    #[arg(long, default_value = "kitti")]
    protocol: ProtocolKind,
    /// The (database) sequence.
    #[arg(long, default_value = "00")]
    seq: String,
    /// Query sequences, comma-separated; by default the protocol's (kitti: --seq).
    #[arg(long, value_delimiter = ',')]
    query_seq: Option<Vec<String>>,
    /// Boreas's query set: easy (forward) or hard (both directions).
    #[arg(long, default_value = "easy")]
    boreas: BoreasSplit,
    /// The queries' weather: fog, rain, snow or clean.
    #[arg(long, default_value = "snow")]
    weather: QueryWeather,
    /// direct (LPR only), separate or union (LDR then LPR), auto (union's graphs as the
    /// service's restore=auto runs them: restored only where the scan as it came finds no
    /// match, and answered restored where that is nearer).
    #[arg(long, default_value = "union")]
    mode: Mode,
    /// itdnet, scancontext (the training-free row, --mode direct), or itdnet-sc (both fused).
    #[arg(long, default_value = "itdnet")]
    descriptor: String,
    /// Results folder: results.json, results.md, PNG figures, descriptors as .npy.
    #[arg(long)]
    out: PathBuf,
    /// Every N-th frame of each sequence (database and queries), for speed.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    stride: u32,
    /// The true-match radius, metres, instead of the protocol's.
    #[arg(long)]
    radius: Option<f64>,
    /// Frames excluded before each query, instead of the protocol's 50 (kitti).
    #[arg(long)]
    exclude_recent: Option<u32>,
    /// What the dataset's scans are, when not KITTI's (e.g. vlp16, or 255 for the 8-bit
    /// intensities of Ouster or Velodyne scans read by graphs trained on KITTI).
    #[command(flatten)]
    source: SourceArgs,
    /// The longest N of the Recall@N curve.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=1000))]
    curve: u32,
    #[command(flatten)]
    model: ModelArgs,
}

pub fn eval(args: &EvalArgs) -> anyhow::Result<()> {
    let options = EvalOptions {
        protocol: args.protocol,
        dataset: args.dataset.clone(),
        weather_root: args.weather_root.clone(),
        seq: args.seq.clone(),
        query_seqs: args.query_seq.clone(),
        boreas: args.boreas,
        weather: args.weather,
        mode: args.mode,
        descriptor: args.descriptor.clone(),
        models: args.model.descriptor_options(false),
        stride: args.stride as usize,
        radius: args.radius,
        exclude_recent: args.exclude_recent,
        source: args.source.stated(),
        curve: args.curve as usize,
    };
    let evaluation = with_bar("scans", |progress| run::evaluate(&options, progress))?;
    let files = report::write(&args.out, &evaluation)?;
    super::print_line(format_args!(
        "{}\n{}",
        report::TABLE_HEADER,
        report::table_row(&evaluation)
    ))?;
    tracing::info!(out = %args.out.display(), files = files.len(), "written");
    Ok(())
}
