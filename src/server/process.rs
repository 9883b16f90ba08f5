//! The process's own metrics, under the names Prometheus's client libraries use
//! (`process_cpu_seconds_total`, `process_resident_memory_bytes`, ...), and the data
//! folder's disk space, all read from the kernel when `/metrics` is scraped.
//!
//! On Linux they come from `/proc/self` and `statvfs`; elsewhere the process metrics are
//! left out (a scraper then shows them as absent, never as a made-up zero).

use std::fmt::Write;
use std::path::Path;

/// Appends the process metrics and the data folder's disk space (when given) to `out`.
pub fn render(out: &mut String, data: Option<&Path>) {
    #[cfg(target_os = "linux")]
    if let Some(p) = linux::read() {
        let _ = write!(
            out,
            "# HELP process_cpu_seconds_total User and system CPU time spent, seconds.\n\
             # TYPE process_cpu_seconds_total counter\n\
             process_cpu_seconds_total {}\n\
             # HELP process_resident_memory_bytes Resident memory size, bytes.\n\
             # TYPE process_resident_memory_bytes gauge\n\
             process_resident_memory_bytes {}\n\
             # HELP process_virtual_memory_bytes Virtual memory size, bytes.\n\
             # TYPE process_virtual_memory_bytes gauge\n\
             process_virtual_memory_bytes {}\n\
             # HELP process_open_fds Open file descriptors.\n\
             # TYPE process_open_fds gauge\n\
             process_open_fds {}\n\
             # HELP process_max_fds The limit on open file descriptors.\n\
             # TYPE process_max_fds gauge\n\
             process_max_fds {}\n\
             # HELP process_start_time_seconds Start time since the Unix epoch, seconds.\n\
             # TYPE process_start_time_seconds gauge\n\
             process_start_time_seconds {}\n\
             # HELP process_threads Threads of the process.\n\
             # TYPE process_threads gauge\n\
             process_threads {}\n",
            p.cpu_seconds,
            p.resident_bytes,
            p.virtual_bytes,
            p.open_fds,
            p.max_fds,
            p.start_time_seconds,
            p.threads,
        );
    }
    if let Some((free, size)) = data.and_then(disk_space) {
        let _ = write!(
            out,
            "# HELP itdnet_data_free_bytes Space left to the server on its data folder's file system.\n\
             # TYPE itdnet_data_free_bytes gauge\n\
             itdnet_data_free_bytes {free}\n\
             # HELP itdnet_data_size_bytes Size of the data folder's file system.\n\
             # TYPE itdnet_data_size_bytes gauge\n\
             itdnet_data_size_bytes {size}\n"
        );
    }
}

/// The limit on open files (soft and hard), if it can be read.
pub(super) fn open_files_limit() -> Option<libc::rlimit> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `limit` is a valid rlimit for getrlimit to fill.
    (unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) } == 0).then_some(limit)
}

/// Bytes available to an unprivileged writer, and the file system's size.
#[cfg(unix)]
#[allow(clippy::unnecessary_cast)] // statvfs's field types differ between platforms
fn disk_space(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    let mut stat = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `path` is a valid C string and `stat` a buffer statvfs fills on success.
    if unsafe { libc::statvfs(path.as_ptr(), stat.as_mut_ptr()) } != 0 {
        return None;
    }
    // SAFETY: statvfs returned 0, so it wrote the whole struct.
    let stat = unsafe { stat.assume_init() };
    let block = stat.f_frsize as u64;
    Some((stat.f_bavail as u64 * block, stat.f_blocks as u64 * block))
}

#[cfg(not(unix))]
fn disk_space(_: &Path) -> Option<(u64, u64)> {
    None
}

#[cfg(target_os = "linux")]
mod linux {
    use std::time::{SystemTime, UNIX_EPOCH};

    pub struct Process {
        pub cpu_seconds: f64,
        pub resident_bytes: u64,
        pub virtual_bytes: u64,
        pub open_fds: usize,
        pub max_fds: u64,
        pub start_time_seconds: f64,
        pub threads: u64,
    }

    /// `/proc/self/stat`'s fields after the command name (which may hold spaces and
    /// parentheses, so the split is at the last `)`), numbered as proc(5) numbers them
    /// from 3 (state) on.
    fn stat_fields(stat: &str) -> Option<Vec<&str>> {
        let (_, rest) = stat.rsplit_once(')')?;
        Some(rest.split_whitespace().collect())
    }

    #[allow(clippy::unnecessary_cast)] // rlim_t differs between platforms
    pub fn read() -> Option<Process> {
        let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
        let fields = stat_fields(&stat)?;
        let field = |n: usize| -> Option<u64> { fields.get(n - 3)?.parse().ok() };
        // SAFETY: sysconf has no preconditions.
        let (ticks, page) = unsafe {
            (
                libc::sysconf(libc::_SC_CLK_TCK),
                libc::sysconf(libc::_SC_PAGESIZE),
            )
        };
        if ticks <= 0 || page <= 0 {
            return None;
        }
        let ticks = ticks as f64;
        let cpu_seconds = (field(14)? + field(15)?) as f64 / ticks;
        let boot = std::fs::read_to_string("/proc/stat")
            .ok()?
            .lines()
            .find_map(|l| l.strip_prefix("btime ")?.trim().parse::<u64>().ok())?;
        let max_fds = super::open_files_limit()?.rlim_cur as u64;
        let now = SystemTime::now().duration_since(UNIX_EPOCH).ok()?;
        let start_time_seconds = (boot as f64 + field(22)? as f64 / ticks).min(now.as_secs_f64());
        Some(Process {
            cpu_seconds,
            resident_bytes: field(24)? * page as u64,
            virtual_bytes: field(23)?,
            open_fds: std::fs::read_dir("/proc/self/fd").ok()?.count(),
            max_fds,
            start_time_seconds,
            threads: field(20)?,
        })
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn stat_fields_split_after_a_command_name_with_spaces_and_parentheses() {
            let stat = "42 (a (b) c) S 1 42 42 0 -1 0 0 0 0 0 7 3";
            let fields = stat_fields(stat).unwrap();
            assert_eq!(fields[0], "S"); // field 3
            assert_eq!(fields[14 - 3], "7"); // utime
            assert_eq!(fields[15 - 3], "3"); // stime
        }

        #[test]
        fn the_process_reads_itself() {
            let p = read().unwrap();
            assert!(p.resident_bytes > 0 && p.virtual_bytes >= p.resident_bytes);
            assert!(p.open_fds >= 3 && p.max_fds >= p.open_fds as u64);
            assert!(p.threads >= 1);
            let now = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .unwrap()
                .as_secs_f64();
            assert!(p.start_time_seconds > now - 86_400.0 * 365.0 && p.start_time_seconds <= now);
        }
    }
}
