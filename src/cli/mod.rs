//! One file per command: its arguments (clap) and the glue that calls the library.

pub mod eval;
pub mod map;
pub mod models;
pub mod progress;
pub mod project;
pub mod serve;
pub mod simulate;
pub mod source;
pub mod truth;
pub mod weather;

/// Standard output's reader went away (`itdnet query ... | head -1`): `main` ends as a
/// process that SIGPIPE ended does, without a word.
#[derive(Debug, thiserror::Error)]
#[error("standard output is closed")]
pub struct StdoutClosed;

/// Writes `text` and a newline to standard output; a closed pipe is [`StdoutClosed`].
pub fn print_line(text: impl std::fmt::Display) -> anyhow::Result<()> {
    use std::io::Write;
    writeln!(std::io::stdout().lock(), "{text}").map_err(|e| match e.kind() {
        std::io::ErrorKind::BrokenPipe => anyhow::Error::new(StdoutClosed),
        _ => anyhow::Error::new(e).context("writing to standard output"),
    })
}
