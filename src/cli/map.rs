//! `itdnet map build`, `itdnet map redescribe` and `itdnet query`: maps of described
//! scans, and "where am I?".

use std::path::PathBuf;

use clap::Subcommand;

use super::models::ModelArgs;
use super::progress::with_bar;
use super::source::{FormatArg, SourceArgs, format_of};
use itdnet::descriptor::scancontext;
use itdnet::lidar::points::Limits;
use itdnet::map::IndexSpec;
use itdnet::place::build::{self, BuildOptions};
use itdnet::place::calibrate::{self, Calibrating};
use itdnet::place::query::{self, Asked, Restore};

#[derive(Subcommand)]
pub enum MapCommand {
    /// Describe a KITTI-layout sequence into a map (frames already in the map are kept).
    Build(BuildArgs),
    /// Describe every scan of a map that keeps its scans again, with the graphs of
    /// --models (after new graphs ship: a map described by other graphs is refused for
    /// search).
    Redescribe(RedescribeArgs),
    /// Calibrate a map's own match threshold on its revisits (scans within --radius of
    /// another, more than --exclude-recent frames apart): its queries, here and on the
    /// service, are then decided by it in place of the graphs' threshold.
    Calibrate(CalibrateArgs),
}

#[derive(clap::Args)]
pub struct BuildArgs {
    /// Dataset root holding sequences/NN/{velodyne/*.bin, poses.txt, calib.txt, times.txt}.
    #[arg(long)]
    dataset: PathBuf,
    /// The sequence, e.g. 00.
    #[arg(long)]
    seq: String,
    /// The map directory (created if missing; it may hold many maps).
    #[arg(long)]
    out: PathBuf,
    /// The map's name in the directory; by default the sequence.
    #[arg(long)]
    name: Option<String>,
    /// The descriptor.
    #[arg(long, default_value = scancontext::NAME)]
    descriptor: String,
    /// Keep every N-th scan.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    stride: u32,
    /// faiss index: auto (exact below 20,000 scans, IVF above, chosen by the map's size)
    /// or a factory string: Flat (exact), IVF4096,Flat, HNSW32, ...
    #[arg(long, default_value = "auto")]
    index: String,
    /// faiss search parameters, e.g. nprobe=64 or efSearch=128.
    #[arg(long, default_value = "")]
    search_params: String,
    /// With --descriptor itdnet: restore each scan (LDR) before describing it; a map is
    /// normally built from clean scans, described by the LPR alone.
    #[arg(long)]
    restore: bool,
    /// What the sequence's scans are (recorded by a new map).
    #[command(flatten)]
    source: SourceArgs,
    /// A new map keeps each scan's points (zstd, about 1.8 MB a KITTI scan), so that
    /// `itdnet map redescribe` can describe it again with other graphs.
    #[arg(long)]
    keep_scans: bool,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(clap::Args)]
pub struct RedescribeArgs {
    /// The map directory (no server may have it open).
    #[arg(long)]
    maps: PathBuf,
    /// The map's name in the directory.
    #[arg(long)]
    name: String,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(clap::Args)]
pub struct QueryArgs {
    /// The scan: KITTI .bin, Boreas .bin (with --format boreas), .pcd, .ply, .npy or .cdr
    /// (a serialized ROS 2 PointCloud2).
    scan: PathBuf,
    /// Scan format; by default guessed from the extension (.pcd, .ply, .npy, .cdr, else
    /// KITTI .bin).
    #[arg(long)]
    format: Option<FormatArg>,
    /// The map directory.
    #[arg(long)]
    map: PathBuf,
    /// The map's name, if the directory holds more than one.
    #[arg(long)]
    name: Option<String>,
    /// Places to return (1 to 100, as the service's).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=100))]
    k: u32,
    /// Match threshold on the top distance, a finite distance >= 0; by default the map's
    /// own (`itdnet map calibrate`), else the descriptor's (Scan Context 0.13, ITDNet the
    /// manifest's).
    #[arg(long, value_parser = distance)]
    threshold: Option<f32>,
    /// With a learned map: when the scan is restored (LDR) before it is described. auto
    /// (as the service's `restore=auto`): described as it came, and restored and searched
    /// again only when its nearest place is no match, so the LDR never moves a scan the
    /// map recognises, the nearer answer kept; always; never.
    #[arg(long, value_enum, default_value_t = Restore::Auto)]
    restore: Restore,
    /// What the scan is, when not what the map holds (another intensity scale is rescaled
    /// to the map's; another sensor is refused).
    #[command(flatten)]
    source: SourceArgs,
    #[command(flatten)]
    model: ModelArgs,
}

pub fn map_build(args: &BuildArgs) -> anyhow::Result<()> {
    if args.restore && args.descriptor == scancontext::NAME {
        anyhow::bail!(
            "--restore: Scan Context reads scans as they are; only the learned descriptors \
             restore them (their LDR)"
        );
    }
    let options = BuildOptions {
        name: args.name.clone().unwrap_or_else(|| args.seq.clone()),
        stride: args.stride as usize,
        index: IndexSpec::new(&args.index, &args.search_params).map_err(anyhow::Error::msg)?,
        limits: Limits::default(),
        keep_scans: args.keep_scans,
        source: args.source.source()?,
    };
    let report = with_bar("scans described", |progress| {
        build::build_dir(
            &args.out,
            &args.dataset,
            &args.seq,
            &args.descriptor,
            &args.model.descriptor_options(args.restore),
            &options,
            progress,
        )
    })?;
    super::print_line(serde_json::to_string(&report)?)?;
    Ok(())
}

pub fn map_redescribe(args: &RedescribeArgs) -> anyhow::Result<()> {
    let report = with_bar("scans described", |progress| {
        build::redescribe_dir(
            &args.maps,
            &args.name,
            &args.model.descriptor_options(false),
            progress,
        )
    })?;
    super::print_line(serde_json::to_string(&report)?)?;
    Ok(())
}

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// The map directory (refused while a server holds its lock; a server reads the
    /// calibration when it starts).
    #[arg(long)]
    maps: PathBuf,
    /// The map's name in the directory.
    #[arg(long)]
    name: String,
    /// The precision the threshold keeps on the map's revisits.
    #[arg(long, default_value_t = Calibrating::default().precision)]
    precision: f64,
    /// A revisit's distance, metres.
    #[arg(long, default_value_t = Calibrating::default().radius_m)]
    radius: f64,
    /// Scans of the same sequence this many frames apart or fewer are no revisit (at most
    /// 1000: each search is that much deeper).
    #[arg(long, default_value_t = Calibrating::default().exclude_recent)]
    exclude_recent: u32,
    /// Remove the map's calibration instead: the graphs' threshold decides again.
    #[arg(long)]
    clear: bool,
    /// The export folder whose manifest ranks a learned map (its graphs are not run).
    #[arg(long, env = "ITDNET_MODELS", default_value = "onnx")]
    models: PathBuf,
}

pub fn map_calibrate(args: &CalibrateArgs) -> anyhow::Result<()> {
    if args.clear {
        calibrate::clear_dir(&args.maps, &args.name)?;
        super::print_line(serde_json::json!({"calibration": null}))?;
        return Ok(());
    }
    let asked = Calibrating {
        precision: args.precision,
        radius_m: args.radius,
        exclude_recent: args.exclude_recent,
    };
    let calibration = with_bar("scans searched", |progress| {
        calibrate::calibrate_dir(&args.maps, &args.name, &args.models, &asked, progress)
    })?;
    let report = serde_json::json!({ "calibration": calibration });
    super::print_line(report)?;
    Ok(())
}

/// A distance flag: a finite number >= 0.
fn distance(text: &str) -> Result<f32, String> {
    match text.parse::<f32>() {
        Ok(d) if d.is_finite() && d >= 0.0 => Ok(d),
        _ => Err(format!("{text} is not a finite distance >= 0")),
    }
}

pub fn run_query(args: &QueryArgs) -> anyhow::Result<()> {
    let answer = query::query_dir(
        &args.map,
        args.name.as_deref(),
        (&args.scan, format_of(args.format, &args.scan)),
        &args.source.stated(),
        &Asked {
            k: args.k as usize,
            threshold: args.threshold,
            restore: args.restore,
        },
        &args.model.descriptor_options(false),
    )?;
    super::print_line(serde_json::to_string_pretty(&answer)?)?;
    Ok(())
}
