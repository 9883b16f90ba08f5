//! `itdnet ground-truth`: the revisit ground truth of a KITTI-layout dataset's sequences,
//! in the files the twin writes, for tools that read it from files.

use std::path::PathBuf;

use anyhow::{Context, bail};
use itdnet::lidar::pose;

#[derive(clap::Args)]
pub struct TruthArgs {
    /// The dataset root: DIR/sequences/NN/poses.txt (KITTI's layout).
    dataset: PathBuf,
    /// Sequences, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    seq: Vec<String>,
    /// A frame's true matches lie within this many metres (the protocol's 5).
    #[arg(long, default_value_t = 5.0)]
    radius: f64,
    /// The frames just before a query are not its matches: this many (the protocol's 50).
    #[arg(long, default_value_t = 50)]
    exclude_recent: usize,
    /// Replace ground truth a sequence already has (a twin's own, say).
    #[arg(long)]
    force: bool,
}

pub fn ground_truth(args: &TruthArgs) -> anyhow::Result<()> {
    if !(args.radius > 0.0 && args.radius.is_finite()) {
        bail!(
            "--radius {}: it must be a positive distance in metres",
            args.radius
        );
    }
    // Every sequence read and checked before any is written: nothing is replaced when one
    // of them is refused.
    let mut read = Vec::new();
    for sequence in &args.seq {
        let dir = args.dataset.join("sequences").join(sequence);
        // A twin writes its own, with the exclusion counted in source frames (50 of them are
        // 10 of a stride-5 twin's): replaced only when asked.
        let existing = dir
            .join("gt")
            .join(format!("positives_{}m.txt", args.radius));
        if existing.exists() && !args.force {
            bail!(
                "{}: this sequence already has its ground truth; --force replaces it \
                 (nothing was written)",
                existing.display()
            );
        }
        // The protocol's positions: the camera's, as poses.txt stores them (KITTI's
        // published revisit counts come from these).
        let positions = pose::read_kitti_protocol_positions(&dir)
            .with_context(|| format!("sequence {sequence} (nothing was written)"))?;
        read.push((sequence, dir, positions));
    }
    for (sequence, dir, positions) in read {
        let positives = pose::positives(&positions, args.radius, args.exclude_recent);
        pose::write_ground_truth(&dir, args.radius, &positives)?;
        tracing::info!(
            sequence,
            frames = positions.len(),
            revisits = positives.iter().filter(|p| !p.is_empty()).count(),
            out = %dir.join("gt").display(),
            "ground truth written"
        );
    }
    Ok(())
}
