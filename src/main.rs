//! The `itdnet` command line: parses arguments and calls the library. Each command's
//! arguments and glue live in `src/cli/<command>.rs`.

mod cli;

use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use cli::{eval, map, project, serve, simulate, truth, weather};

/// LiDAR place recognition that keeps working in snow, fog and rain.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Project a scan to a range image: a PNG to look at, or a 2 x H x W .npy tensor.
    Project(project::ProjectArgs),
    /// Build and manage maps of described scans with poses.
    #[command(subcommand)]
    Map(map::MapCommand),
    /// Find where a scan was taken: the nearest places of a map, as JSON on stdout.
    Query(map::QueryArgs),
    /// Evaluate place recognition under weather with the paper's protocols: table + figures.
    Eval(eval::EvalArgs),
    /// Render a synthetic twin dataset in the KITTI odometry layout (docs/simulator.md).
    Simulate(simulate::SimulateArgs),
    /// Write the revisit ground truth of a KITTI-layout dataset's sequences (gt/*.txt).
    GroundTruth(truth::TruthArgs),
    /// Compare twin scans with the real KITTI scans: a markdown report and a PNG.
    Realism(simulate::RealismArgs),
    /// Degrade a scan or a whole dataset by weather or a sensor corruption (docs/weather.md).
    Weather(weather::WeatherArgs),
    /// Generate the weather twin: test (00, 07) and training sets under snow, fog and rain.
    WeatherTwin(weather::TwinArgs),
    /// Draw clean / light / heavy range images of a scan for every weather kind.
    WeatherFigures(weather::FiguresArgs),
    /// Serve place recognition over HTTP (api/openapi.yaml, docs/service.md).
    Serve(serve::ServeArgs),
    /// Manage the service's API keys.
    #[command(subcommand)]
    Keys(serve::KeysCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if matches!(cli.command, Command::Serve(_)) {
        // The service logs JSON lines, one per request, for log collectors.
        itdnet::server::logging::init_json();
    } else {
        tracing_subscriber::fmt()
            .with_env_filter(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| "info,ort=warn".into()),
            )
            .with_writer(std::io::stderr)
            .log_internal_errors(false)
            .init();
    }
    let result = match &cli.command {
        Command::Project(args) => project::project(args).context("itdnet project"),
        Command::Map(map::MapCommand::Build(args)) => {
            map::map_build(args).context("itdnet map build")
        }
        Command::Map(map::MapCommand::Redescribe(args)) => {
            map::map_redescribe(args).context("itdnet map redescribe")
        }
        Command::Map(map::MapCommand::Calibrate(args)) => {
            map::map_calibrate(args).context("itdnet map calibrate")
        }
        Command::Query(args) => map::run_query(args).context("itdnet query"),
        Command::Eval(args) => eval::eval(args).context("itdnet eval"),
        Command::Simulate(args) => simulate::simulate(args).context("itdnet simulate"),
        Command::GroundTruth(args) => truth::ground_truth(args).context("itdnet ground-truth"),
        Command::Realism(args) => simulate::realism(args).context("itdnet realism"),
        Command::Weather(args) => weather::weather(args).context("itdnet weather"),
        Command::WeatherTwin(args) => weather::weather_twin(args).context("itdnet weather-twin"),
        Command::WeatherFigures(args) => {
            weather::weather_figures(args).context("itdnet weather-figures")
        }
        Command::Serve(args) => serve::serve(args).context("itdnet serve"),
        Command::Keys(command) => serve::keys(command).context("itdnet keys"),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of stdout went away (`itdnet query ... | head -1`): end as a process
        // that SIGPIPE ended does (128 + 13), without a word.
        Err(e) if e.chain().any(|c| c.is::<cli::StdoutClosed>()) => ExitCode::from(141),
        Err(e) => {
            eprintln!("error: {}", chain(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and each of its sources, joined by ": ". The library's messages already say
/// their cause (so a log line or an HTTP body is complete on its own): a source whose text
/// is already there is left out, so nothing is said twice.
fn chain(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for link in e.chain() {
        let link = link.to_string();
        if text.contains(&link) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&link);
    }
    text
}
