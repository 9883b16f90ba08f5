//! How a long job (rendering, degrading, describing a dataset) tells its caller how far it
//! is: the library counts, the command line draws the bar. The library never draws.

/// One report of a job's progress.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Progress<'a> {
    /// A job of `total` steps begins (again, for a job of several runs); `name` says which
    /// run, or is empty when there is one.
    Begin {
        /// The run.
        name: &'a str,
        /// Its steps.
        total: usize,
    },
    /// This many more steps are done.
    Advance(usize),
}

/// Where a job reports; called from its worker threads, so `Sync`.
pub type Report<'r> = &'r (dyn Fn(Progress) + Sync);
