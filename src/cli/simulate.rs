//! `itdnet simulate` and `itdnet realism`: the synthetic twin.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::ValueEnum;
use itdnet::sim::scanner::Sensor;
use itdnet::sim::{self, Options, Selection, WorldKind};

use super::progress::with_bar;

#[derive(clap::Args)]
pub struct SimulateArgs {
    /// The world: kitti (real poses of 00-10), apollo (database + query run), boreas
    /// (forward, forward, reverse).
    #[arg(long, default_value = "kitti")]
    world: WorldArg,
    /// KITTI sequences to render, comma-separated (kitti only); all of 00-10 by default.
    #[arg(long, value_delimiter = ',')]
    seq: Vec<String>,
    /// The dataset root to write.
    #[arg(long)]
    out: PathBuf,
    /// Source frames START..END of each run (END exclusive, either may be left out).
    #[arg(long)]
    frames: Option<String>,
    /// Render every N-th frame.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// World seed; the same seed writes byte-identical datasets.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sensor preset: hdl64, os1-64, vls128, hdl32 or vlp16; by default the world's own.
    #[arg(long)]
    sensor: Option<String>,
    /// Firings per revolution (azimuth resolution 360 / N degrees); the preset's by default.
    #[arg(long)]
    columns: Option<usize>,
    /// Returns nearer than this are dropped, metres; the preset's by default.
    #[arg(long)]
    min_range: Option<f64>,
    /// Returns farther than this are dropped, metres; the preset's by default.
    #[arg(long)]
    max_range: Option<f64>,
    /// Five frames per run at a quarter of the azimuth resolution: for CI, in seconds.
    #[arg(long, conflicts_with_all = ["frames", "stride"])]
    tiny: bool,
    /// The real KITTI folder with sequences/NN/{poses,calib,times}.txt
    /// ($ITDNET_SHARED/data/kitti, by default ../shared/data/kitti).
    #[arg(long, default_value_os_t = sim::default_kitti_dir())]
    kitti: PathBuf,
}

#[derive(clap::Args)]
pub struct RealismArgs {
    /// Folder to write realism.md and realism.png into.
    #[arg(long)]
    out: PathBuf,
    /// World seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The real KITTI folder holding the four real scans (00/000000, 00/000005, 05/000000,
    /// 07/000000 under sequences/NN/velodyne/) and their sequences' poses, calib and times
    /// ($ITDNET_SHARED/data/kitti, by default ../shared/data/kitti).
    #[arg(long, default_value_os_t = sim::default_kitti_dir())]
    kitti: PathBuf,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum WorldArg {
    Kitti,
    Apollo,
    Boreas,
}

pub fn simulate(args: &SimulateArgs) -> anyhow::Result<()> {
    let world = match args.world {
        WorldArg::Kitti => WorldKind::Kitti,
        WorldArg::Apollo => WorldKind::Apollo,
        WorldArg::Boreas => WorldKind::Boreas,
    };
    let mut sensor = match &args.sensor {
        Some(name) => Sensor::preset(name)?,
        None => Sensor::from(world.default_sensor()),
    };
    sensor.columns = args.columns.unwrap_or(sensor.columns);
    sensor.min_range = args.min_range.unwrap_or(sensor.min_range);
    sensor.max_range = args.max_range.unwrap_or(sensor.max_range);
    if world != WorldKind::Kitti && !args.seq.is_empty() {
        bail!("--seq applies to --world kitti only");
    }
    let sequences = if args.seq.is_empty() {
        (0..=10).map(|k| format!("{k:02}")).collect()
    } else {
        args.seq.clone()
    };
    let mut options = Options {
        world,
        sequences,
        kitti: args.kitti.clone(),
        out: args.out.clone(),
        selection: Selection {
            stride: args.stride,
            ..parse_frames(args.frames.as_deref())?
        },
        seed: args.seed,
        sensor,
    };
    if args.tiny {
        options = options.tiny();
    }
    let started = std::time::Instant::now();
    let summary = with_bar("scans", |progress| sim::simulate(&options, progress))?;
    let seconds = started.elapsed().as_secs_f64();
    tracing::info!(
        scans = summary.scans,
        points = summary.points,
        seconds = format!("{seconds:.1}"),
        scans_per_second = format!("{:.1}", summary.scans as f64 / seconds),
        out = %options.out.display(),
        "simulated"
    );
    Ok(())
}

/// `START..END`, either side optional.
pub fn parse_frames(text: Option<&str>) -> anyhow::Result<Selection> {
    let Some(text) = text else {
        return Ok(Selection::default());
    };
    let Some((a, b)) = text.split_once("..") else {
        bail!("--frames {text}: expected START..END");
    };
    let number = |s: &str| -> anyhow::Result<Option<usize>> {
        if s.is_empty() {
            Ok(None)
        } else {
            Ok(Some(s.parse().with_context(|| {
                format!("--frames {text}: '{s}' is not a frame number")
            })?))
        }
    };
    Ok(Selection {
        start: number(a)?.unwrap_or(0),
        end: number(b)?,
        stride: 1,
    })
}

pub fn realism(args: &RealismArgs) -> anyhow::Result<()> {
    // The inputs read and --out made before the rendering, which takes a while.
    let real = sim::realism::read_real(&args.kitti)?;
    std::fs::create_dir_all(&args.out).with_context(|| args.out.display().to_string())?;
    let pairs = sim::realism::compare(&real, args.seed)?;
    let md = args.out.join("realism.md");
    std::fs::write(&md, sim::realism::markdown(&pairs, args.seed))
        .with_context(|| md.display().to_string())?;
    sim::realism::write_figure(&args.out.join("realism.png"), &pairs)?;
    for p in &pairs {
        tracing::info!(
            scan = %p.name,
            points = format!("{:+.1}%", 100.0 * p.points_error()),
            valid = format!("{:+.1} points", 100.0 * p.valid_error()),
            within_bounds = p.within_bounds(),
            "twin vs real"
        );
    }
    Ok(())
}
