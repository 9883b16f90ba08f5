//! `itdnet weather`, `weather-twin` and `weather-figures`: adverse weather on scans.

use std::path::PathBuf;

use clap::ValueEnum;
use itdnet::weather::dataset::{self, Level, Run, Selection};
use itdnet::weather::twin::{self, Split, TwinOptions};
use itdnet::weather::{Kind, Overrides, Sensor, Severity, SnowModel, Weather, figures};

use super::progress::with_bar;

#[derive(clap::Args)]
pub struct WeatherArgs {
    /// A KITTI .bin scan, or a dataset root holding sequences/NN/velodyne/*.bin.
    input: PathBuf,
    /// For a scan, the output .bin (labels go beside it as .label, parameters as .json);
    /// for a dataset, the output root: the run goes to OUT/KIND_SEVERITY (or KIND_custom).
    #[arg(long)]
    out: PathBuf,
    /// fog, rain, snow, wet-ground, beam-missing, crosstalk, motion-blur or cross-sensor.
    #[arg(long)]
    kind: Kind,
    /// light, moderate or heavy (the parameters of each are in docs/weather.md).
    #[arg(long, default_value = "moderate")]
    severity: Severity,
    /// Fog extinction alpha, 1/m; beta follows as 0.046 / MOR unless given.
    #[arg(long)]
    alpha: Option<f64>,
    /// Fog backscatter beta, 1/(m sr).
    #[arg(long)]
    beta: Option<f64>,
    /// Rain rate, mm/h.
    #[arg(long)]
    rain_rate: Option<f64>,
    /// Snowfall rate, mm/h of water equivalent.
    #[arg(long)]
    snowfall_rate: Option<f64>,
    /// Terminal velocity of the snow flakes, m/s.
    #[arg(long)]
    terminal_velocity: Option<f64>,
    /// Snow model: geometric (Hahner 2022, default) or lisa (faster).
    #[arg(long)]
    snow_model: Option<SnowModel>,
    /// Height of the water film on the ground, mm.
    #[arg(long)]
    water_height: Option<f64>,
    /// Seed; each scan of a dataset derives its own from it, its sequence and frame.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The sensor that recorded the scans: hdl64 (KITTI, reflectance 0-1), os1-64, vls128,
    /// hdl32 or vlp16 (8-bit intensities, as Ouster and Velodyne's 32, 16 and 128-beam
    /// sensors store them).
    #[arg(long, default_value = itdnet::lidar::Sensor::Hdl64.name())]
    sensor: String,
    /// Dataset only: just these sequences, comma-separated.
    #[arg(long, value_delimiter = ',')]
    sequences: Option<Vec<String>>,
    /// Dataset only: just a few frames per sequence (for CI).
    #[arg(long)]
    tiny: bool,
}

#[derive(clap::Args)]
pub struct TwinArgs {
    /// The clean dataset root (sequences/NN/velodyne/*.bin).
    input: PathBuf,
    /// Output root: OUT/test/KIND_mixed and OUT/train/KIND_mixed.
    #[arg(long)]
    out: PathBuf,
    /// Which split: test (00, 07), train (03-06, 08-10) or both.
    #[arg(long, value_enum, default_value = "both")]
    split: SplitArg,
    /// Just a few frames per sequence (for CI).
    #[arg(long)]
    tiny: bool,
    /// Every N-th frame only (the full training sets need ~90 GB).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    every: u32,
    /// Seed of every run.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SplitArg {
    Test,
    Train,
    Both,
}

#[derive(clap::Args)]
pub struct FiguresArgs {
    /// A KITTI .bin scan.
    #[arg(default_value = "../shared/data/kitti/sequences/00/velodyne/000000.bin")]
    scan: PathBuf,
    /// Folder for the PNGs, one per kind.
    #[arg(long, default_value = "docs/weather")]
    out: PathBuf,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn weather(args: &WeatherArgs) -> anyhow::Result<()> {
    let overrides = Overrides {
        alpha: args.alpha,
        beta: args.beta,
        rain_rate: args.rain_rate,
        snowfall_rate: args.snowfall_rate,
        terminal_velocity: args.terminal_velocity,
        snow_model: args.snow_model,
        water_height: args.water_height,
    };
    let weather = Weather::with_overrides(args.kind, args.severity, &overrides)?;
    let sensor = Sensor::preset(&args.sensor)?;
    if !args.input.exists() {
        anyhow::bail!(
            "{}: no such scan (.bin) or dataset folder",
            args.input.display()
        );
    }
    if args.input.is_file() {
        if args.tiny || args.sequences.is_some() {
            anyhow::bail!(
                "{}: --tiny and --sequences choose scans of a dataset folder, not of one scan",
                args.input.display()
            );
        }
        // The scan, its labels and its parameters go beside one another: OUT.bin,
        // OUT.label, OUT.json.
        if args.out.extension().is_none_or(|e| e != "bin") {
            anyhow::bail!(
                "--out {}: a scan's output is a .bin file (its labels and parameters are \
                 written beside it as .label and .json)",
                args.out.display()
            );
        }
        for written in ["bin", "label", "json"].map(|e| args.out.with_extension(e)) {
            if itdnet::fsutil::same_file(&args.input, &written) {
                anyhow::bail!(
                    "--out {}: writes {}, the input scan itself; that would destroy the input",
                    args.out.display(),
                    written.display()
                );
            }
        }
        let counts = dataset::degrade_file(&args.input, &args.out, &weather, &sensor, args.seed)?;
        tracing::info!(
            scan = %args.input.display(),
            points_in = counts.points_in,
            points_out = counts.points_out,
            weather_points = counts.weather_points,
            out = %args.out.display(),
            "degraded"
        );
        return Ok(());
    }
    let level = if overrides.is_empty() {
        args.severity.name()
    } else {
        "custom"
    };
    let run = Run {
        name: format!("{}_{level}", args.kind),
        levels: vec![Level {
            name: level.to_owned(),
            weather,
        }],
        sensor,
        seed: args.seed,
    };
    let selection = Selection {
        sequences: args.sequences.clone(),
        limit: args.tiny.then_some(twin::TINY_FRAMES),
        ..Selection::default()
    };
    let scans = dataset::find_scans(&args.input, &selection)?;
    let missing: Vec<&str> = (args.sequences.iter().flatten())
        .filter(|wanted| !scans.iter().any(|s| s.sequence == **wanted))
        .map(String::as_str)
        .collect();
    if !missing.is_empty() {
        anyhow::bail!(
            "{}: no scans of sequence {} (sequences/NN/velodyne/*.bin); nothing was written",
            args.input.display(),
            missing.join(", ")
        );
    }
    let summary = with_bar("scans", |progress| {
        dataset::degrade_dataset(&args.input, &scans, &selection, &args.out, &run, progress)
    })?;
    tracing::info!(
        run = run.name,
        scans = scans.len(),
        weather_points = summary.total().weather_points,
        out = %args.out.join(&run.name).display(),
        "degraded dataset"
    );
    Ok(())
}

pub fn weather_twin(args: &TwinArgs) -> anyhow::Result<()> {
    let splits = match args.split {
        SplitArg::Test => vec![Split::Test],
        SplitArg::Train => vec![Split::Train],
        SplitArg::Both => vec![Split::Test, Split::Train],
    };
    let options = TwinOptions {
        splits,
        tiny: args.tiny,
        every: args.every as usize,
        seed: args.seed,
        sensor: Sensor::hdl64(),
    };
    let done = with_bar("scans", |progress| {
        twin::generate(&args.input, &args.out, &options, progress)
    })?;
    for (name, summary) in done {
        tracing::info!(
            run = name,
            scans = summary.total().scans,
            weather_points = summary.total().weather_points,
            "written"
        );
    }
    Ok(())
}

pub fn weather_figures(args: &FiguresArgs) -> anyhow::Result<()> {
    for path in figures::write_figures(&args.scan, &args.out, &Sensor::hdl64(), args.seed)? {
        tracing::info!(figure = %path.display(), "written");
    }
    Ok(())
}
