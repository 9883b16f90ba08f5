//! The command line's progress bars: a library job reports through a callback, the bar
//! on stderr draws it (hidden when stderr is not a terminal).

use indicatif::{ProgressBar, ProgressStyle};
use itdnet::progress::{Progress, Report};

/// Runs `job` with a progress bar of `what` (say "scans") that follows its reports, and
/// clears the bar when it returns, failed or not.
pub fn with_bar<T>(what: &str, job: impl FnOnce(Report) -> T) -> T {
    let bar = ProgressBar::new(0);
    if let Ok(style) = ProgressStyle::with_template(&format!(
        "{{msg}} {{bar:40}} {{pos}}/{{len}} {what}, {{per_sec}}, eta {{eta}}"
    )) {
        bar.set_style(style);
    }
    let report = |progress: Progress| match progress {
        Progress::Begin { name, total } => {
            bar.reset();
            bar.set_length(total as u64);
            bar.set_message(name.to_owned());
        }
        Progress::Advance(steps) => bar.inc(steps as u64),
    };
    let out = job(&report);
    bar.finish_and_clear();
    out
}
