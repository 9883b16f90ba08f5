//! The weather twin: the test and training sets of the paper's protocol (Weather-KITTI:
//! train on sequences 03-06 and 08-10, test on 00 and 07), each under snow, fog and rain,
//! from any clean dataset in the KITTI layout (the synthetic twin, or real KITTI).
//!
//! Every set mixes severities scan by scan, as Weather-KITTI does: a test scan draws light,
//! moderate or heavy (the named presets, so results can be split by severity through each
//! sequence's `severity.txt`); a training scan draws from the training levels, which for
//! fog are the five extinctions of WEATHER.md and for rain and snow the three presets.

use std::path::Path;

use serde::Serialize;

use super::dataset::{self, DatasetError, Level, Run, Selection, Summary};
use super::{FogParams, Kind, Sensor, Severity, Weather};
use crate::progress::Report;

/// The sequences of each split (the paper's protocol).
pub const TEST_SEQUENCES: [&str; 2] = ["00", "07"];
/// Training sequences.
pub const TRAIN_SEQUENCES: [&str; 7] = ["03", "04", "05", "06", "08", "09", "10"];
/// The weathers of the twin.
pub const KINDS: [Kind; 3] = [Kind::Snow, Kind::Fog, Kind::Rain];
/// Fog extinctions of the training mix, 1/m (WEATHER.md).
pub const TRAIN_FOG_ALPHAS: [f64; 5] = [0.005, 0.01, 0.02, 0.03, 0.06];
/// Frames per sequence with `--tiny`.
pub const TINY_FRAMES: usize = 3;

/// A split of the protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// Sequences 00 and 07.
    Test,
    /// Sequences 03-06 and 08-10.
    Train,
}

impl Split {
    /// Folder name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Test => "test",
            Split::Train => "train",
        }
    }

    fn sequences(self) -> &'static [&'static str] {
        match self {
            Split::Test => &TEST_SEQUENCES,
            Split::Train => &TRAIN_SEQUENCES,
        }
    }
}

/// The levels one scan of `kind` in `split` draws from.
pub fn levels(kind: Kind, split: Split) -> Vec<Level> {
    if (kind, split) == (Kind::Fog, Split::Train) {
        return TRAIN_FOG_ALPHAS
            .iter()
            .map(|&alpha| Level {
                name: format!("alpha-{alpha}"),
                weather: Weather::Fog(FogParams::from_alpha(alpha)),
            })
            .collect();
    }
    Severity::ALL
        .iter()
        .map(|&severity| Level {
            name: severity.name().to_owned(),
            weather: Weather::preset(kind, severity),
        })
        .collect()
}

/// How to build the twin.
#[derive(Clone, Debug, PartialEq)]
pub struct TwinOptions {
    /// Which splits.
    pub splits: Vec<Split>,
    /// Only [`TINY_FRAMES`] frames per sequence (for CI).
    pub tiny: bool,
    /// Every `every`-th frame.
    pub every: usize,
    /// The seed of every run.
    pub seed: u64,
    /// The sensor that recorded the clean scans.
    pub sensor: Sensor,
}

/// Writes `output/SPLIT/KIND_mixed` for every split and weather; returns each run's name
/// and summary. Sequences of a split missing from the input are left out with a warning.
/// Each run reports its progress as [`dataset::degrade_dataset`] does.
pub fn generate(
    input: &Path,
    output: &Path,
    options: &TwinOptions,
    progress: Report,
) -> Result<Vec<(String, Summary)>, DatasetError> {
    let mut done = Vec::new();
    for &split in &options.splits {
        let selection = Selection {
            sequences: Some(split.sequences().iter().map(|s| s.to_string()).collect()),
            every: options.every,
            limit: options.tiny.then_some(TINY_FRAMES),
        };
        let scans = dataset::find_scans(input, &selection)?;
        for wanted in split.sequences() {
            if !scans.iter().any(|s| s.sequence == *wanted) {
                tracing::warn!(
                    split = split.name(),
                    sequence = wanted,
                    "no scans, left out"
                );
            }
        }
        for kind in KINDS {
            let run = Run {
                name: format!("{}/{}_mixed", split.name(), kind.name()),
                levels: levels(kind, split),
                sensor: options.sensor.clone(),
                seed: options.seed,
            };
            let summary =
                dataset::degrade_dataset(input, &scans, &selection, output, &run, progress)?;
            done.push((run.name, summary));
        }
    }
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn test_sets_use_the_presets_and_fog_training_the_five_extinctions() {
        let test = levels(Kind::Rain, Split::Test);
        assert_eq!(test.len(), 3);
        assert_eq!(
            test[2].weather,
            Weather::preset(Kind::Rain, Severity::Heavy)
        );
        let fog = levels(Kind::Fog, Split::Train);
        assert_eq!(fog.len(), 5);
        assert_eq!(fog[0].name, "alpha-0.005");
        // The test severities lie within what training saw.
        for level in levels(Kind::Fog, Split::Test) {
            let Weather::Fog(p) = level.weather else {
                panic!("not fog")
            };
            assert!(TRAIN_FOG_ALPHAS.contains(&p.alpha));
        }
    }
}
