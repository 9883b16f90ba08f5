//! `itdnet serve` and `itdnet keys`: the HTTP service and its keys.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::builder::BoolishValueParser;
use clap::{Subcommand, ValueEnum};
use itdnet::server::keys::{KeyStore, Scope, unix_now, utc};
use itdnet::server::limits::Limits;
use itdnet::server::{self, Config, Seed};

use super::models::ModelArgs;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0: any free port, printed on stdout).
    #[arg(long, env = "ITDNET_ADDR", default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// Data folder: keys.json and maps/ (created if missing).
    #[arg(long, env = "ITDNET_DATA")]
    data: PathBuf,
    #[command(flatten)]
    model: ModelArgs,
    /// Serve Scan Context maps only, without graphs (--models is then not read).
    #[arg(long, env = "ITDNET_NO_MODELS", value_parser = BoolishValueParser::new())]
    no_models: bool,
    /// On first start, build a map from this KITTI-layout dataset (with --seed-seq).
    #[arg(long, env = "ITDNET_SEED_DATASET", requires = "seed_seq")]
    seed_dataset: Option<PathBuf>,
    /// The sequence of --seed-dataset; the map is named kitti-SEQ.
    #[arg(long, env = "ITDNET_SEED_SEQ", requires = "seed_dataset")]
    seed_seq: Option<String>,
    /// Largest query body, MiB.
    #[arg(long, env = "ITDNET_MAX_BODY_MIB", default_value_t = Limits::default().max_body_bytes >> 20)]
    max_body_mib: usize,
    /// Largest upload body (a whole batch), MiB.
    #[arg(long, env = "ITDNET_MAX_UPLOAD_MIB", default_value_t = Limits::default().max_upload_bytes >> 20)]
    max_upload_mib: usize,
    /// Most scans in one batch upload.
    #[arg(long, env = "ITDNET_MAX_BATCH_SCANS", default_value_t = Limits::default().max_batch_scans)]
    max_batch_scans: usize,
    /// Most points in one scan.
    #[arg(long, env = "ITDNET_MAX_POINTS", default_value_t = Limits::default().max_points)]
    max_points: usize,
    /// Deadline of a request, seconds.
    #[arg(long, env = "ITDNET_TIMEOUT_S", default_value_t = Limits::default().timeout.as_secs_f64())]
    timeout_s: f64,
    /// Uploads and queries worked on at once.
    #[arg(long, env = "ITDNET_CONCURRENCY", default_value_t = Limits::default().concurrency)]
    concurrency: usize,
    /// Requests that may wait for a slot before the server answers 503.
    #[arg(long, env = "ITDNET_QUEUE", default_value_t = Limits::default().queue)]
    queue: usize,
    /// Jobs that may wait for the inference thread before it answers 503.
    #[arg(long, env = "ITDNET_INFERENCE_QUEUE", default_value_t = Limits::default().inference_queue)]
    inference_queue: usize,
    /// Most images per inference batch (1: no batching).
    #[arg(long, env = "ITDNET_MAX_BATCH", default_value_t = Limits::default().max_batch)]
    max_batch: usize,
    /// Inference worker threads, each with its own copy of the graphs (and --threads
    /// threads for each graph).
    #[arg(long, env = "ITDNET_INFERENCE_WORKERS", default_value_t = Limits::default().inference_workers)]
    inference_workers: usize,
    /// Seconds a connection may take to send a request's headers, or stay idle.
    #[arg(long, env = "ITDNET_HEADER_TIMEOUT_S", default_value_t = Limits::default().header_timeout.as_secs_f64())]
    header_timeout_s: f64,
    /// Connections open at once.
    #[arg(long, env = "ITDNET_MAX_CONNECTIONS", default_value_t = Limits::default().max_connections)]
    max_connections: usize,
    /// Seconds a shutdown waits for the requests in flight.
    #[arg(long, env = "ITDNET_GRACE_S", default_value_t = Limits::default().grace.as_secs_f64())]
    grace_s: f64,
    /// Request bodies held in memory at once, MiB (at least --max-upload-mib).
    #[arg(long, env = "ITDNET_MAX_BUFFERED_MIB", default_value_t = Limits::default().max_buffered_bytes >> 20)]
    max_buffered_mib: usize,
    /// The slowest a request body may arrive after --body-grace-s, kB/s on average.
    #[arg(long, env = "ITDNET_MIN_BODY_KB_S", default_value_t = Limits::default().min_body_rate / 1e3)]
    min_body_kb_s: f64,
    /// Seconds a body may take before --min-body-kb-s counts.
    #[arg(long, env = "ITDNET_BODY_GRACE_S", default_value_t = Limits::default().body_grace.as_secs_f64())]
    body_grace_s: f64,
    /// Tokio worker threads.
    #[arg(long, env = "ITDNET_WORKERS", default_value_t = 2)]
    workers: usize,
    /// Let reads (maps, queries) in without a key; writes still need a write key.
    #[arg(long, env = "ITDNET_OPEN_READS", value_parser = BoolishValueParser::new())]
    open_reads: bool,
}

#[derive(Subcommand)]
pub enum KeysCommand {
    /// Make a key; it is printed once, on stdout, and stored only as its sha256.
    Create(KeyArgs),
    /// List the keys: name, scopes, when made, when they expire, and whether they work.
    List(DataArg),
    /// Revoke a key by name: a running server refuses it at once; it stays listed.
    Revoke(RevokeArgs),
}

#[derive(clap::Args)]
pub struct DataArg {
    /// The server's data folder.
    #[arg(long)]
    data: PathBuf,
}

#[derive(clap::Args)]
pub struct KeyArgs {
    /// The server's data folder.
    #[arg(long)]
    data: PathBuf,
    /// A name for the key (logs name keys by it).
    #[arg(long)]
    name: String,
    /// read: list and query maps; write: also create, upload and delete.
    #[arg(long, value_enum)]
    scope: ScopeArg,
    /// Days until the key stops working (fractions allowed); it never expires without.
    #[arg(long)]
    expires_in_days: Option<f64>,
}

#[derive(clap::Args)]
pub struct RevokeArgs {
    /// The server's data folder.
    #[arg(long)]
    data: PathBuf,
    /// The key's name.
    #[arg(long)]
    name: String,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ScopeArg {
    Read,
    Write,
}

pub fn serve(args: &ServeArgs) -> anyhow::Result<()> {
    let config = Config {
        data: args.data.clone(),
        models: (!args.no_models).then(|| args.model.models.clone()),
        session: args.model.session(),
        limits: Limits {
            max_body_bytes: args.max_body_mib << 20,
            max_upload_bytes: args.max_upload_mib << 20,
            max_batch_scans: args.max_batch_scans,
            max_points: args.max_points,
            timeout: seconds(args.timeout_s, "--timeout-s")?,
            concurrency: args.concurrency,
            queue: args.queue,
            inference_queue: args.inference_queue,
            max_batch: args.max_batch,
            inference_workers: args.inference_workers,
            header_timeout: seconds(args.header_timeout_s, "--header-timeout-s")?,
            max_connections: args.max_connections,
            grace: seconds(args.grace_s, "--grace-s")?,
            max_buffered_bytes: args.max_buffered_mib << 20,
            min_body_rate: args.min_body_kb_s * 1e3,
            body_grace: seconds(args.body_grace_s, "--body-grace-s")?,
        },
        open_reads: args.open_reads,
        seed: match (&args.seed_dataset, &args.seed_seq) {
            (Some(dataset), Some(seq)) => Some(Seed {
                dataset: dataset.clone(),
                seq: seq.clone(),
                map: format!("kitti-{seq}"),
            }),
            _ => None,
        },
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(args.workers.max(1))
        .thread_name("itdnet-http")
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let served = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.addr)
            .await
            .with_context(|| format!("binding {}", args.addr))?;
        let addr = listener.local_addr().context("the bound address")?;
        // The one line on stdout: scripts and tests read the port from it. A reader gone
        // away (`| head -1`) does not stop the service.
        let _ = super::print_line(format_args!("listening on http://{addr}"));
        tracing::info!(%addr, data = %args.data.display(), "listening");
        server::serve(listener, config, server::shutdown_signal()).await?;
        anyhow::Ok(())
    });
    // Work still on the blocking pool after the grace (a describe whose client has gone)
    // must not hold the exit.
    runtime.shutdown_timeout(Duration::from_secs(1));
    served
}

/// A flag's seconds as a duration.
fn seconds(value: f64, flag: &str) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(value).with_context(|| format!("{flag} is not a duration"))
}

pub fn keys(command: &KeysCommand) -> anyhow::Result<()> {
    match command {
        KeysCommand::Create(args) => {
            itdnet::fsutil::create_private_dir(&args.data)
                .with_context(|| format!("creating {}", args.data.display()))?;
            let scope = match args.scope {
                ScopeArg::Read => Scope::Read,
                ScopeArg::Write => Scope::Write,
            };
            let expires = match args.expires_in_days {
                None => None,
                Some(days) if days.is_finite() && days >= 0.0 => {
                    Some(unix_now().saturating_add((days * 86_400.0) as u64))
                }
                Some(days) => anyhow::bail!("--expires-in-days {days} is not a number of days"),
            };
            let path = args.data.join("keys.json");
            let key = KeyStore::create(&path, &args.name, &[scope], expires)?;
            // The key is kept only as its hash: unshown, it is lost, and says so.
            super::print_line(&key).inspect_err(|_| {
                eprintln!(
                    "the key '{}' was created but could not be shown: revoke it (itdnet keys \
                     revoke --name {}) and create another",
                    args.name, args.name
                )
            })?;
        }
        KeysCommand::List(DataArg { data }) => {
            // A mistyped folder would otherwise list as a server without keys.
            if !data.is_dir() {
                anyhow::bail!(
                    "--data {}: no such data folder (`itdnet keys create` makes one)",
                    data.display()
                );
            }
            let store = KeyStore::read(&data.join("keys.json"))?;
            let now = unix_now();
            super::print_line("name\tscopes\tcreated\texpires\tstate")?;
            for k in store.records() {
                let scopes: Vec<&str> = k.scopes.iter().map(|s| s.name()).collect();
                let when = |t: Option<u64>| t.map_or("-".to_owned(), utc);
                super::print_line(format!(
                    "{}\t{}\t{}\t{}\t{}",
                    k.name,
                    scopes.join(","),
                    when(k.created),
                    when(k.expires),
                    k.state(now)
                ))?;
            }
        }
        KeysCommand::Revoke(RevokeArgs { data, name }) => {
            KeyStore::revoke(&data.join("keys.json"), name)?;
            eprintln!("revoked the key '{name}'");
        }
    }
    Ok(())
}
