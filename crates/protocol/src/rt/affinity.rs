//! CPU affinity of whole groups of threads: keeping the daemon's non-RT
//! threads (logger, recorder, status and operator) off the RT core.
//!
//! Linux threads inherit the affinity of the thread that spawns them, so
//! the daemon moves its main thread to `rt.housekeeping_cpus` before it
//! spawns anything; the logger and recorder threads (and any zstd worker)
//! then start there. The RT thread either pins itself to `rt.cpu`
//! ([`crate::rt::setup::RtSetup`]) or, unpinned, takes back the process's
//! original mask ([`set_current`] with what [`current`] returned first).
//! `sched_setaffinity` is not a cgroup limit: moving between CPUs of the
//! process's `CPUAffinity=` needs no privilege.

/// CPUs a `cpu_set_t` can name (`CPU_SETSIZE`).
pub const MAX_CPUS: usize = 8 * core::mem::size_of::<libc::cpu_set_t>();

/// Why an affinity change failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AffinityError {
    /// A CPU index beyond what a `cpu_set_t` holds.
    OutOfRange {
        /// The CPU asked for.
        cpu: usize,
        /// [`MAX_CPUS`].
        limit: usize,
    },
    /// The set was empty.
    Empty,
    /// The kernel refused (`EINVAL`: none of the CPUs is online or allowed).
    Refused {
        /// The CPUs asked for.
        cpus: Vec<usize>,
        /// The errno.
        errno: i32,
    },
}

impl core::fmt::Display for AffinityError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::OutOfRange { cpu, limit } => {
                write!(f, "CPU {cpu}: expected a CPU number < {limit}")
            }
            Self::Empty => write!(f, "empty CPU set: expected at least one CPU"),
            Self::Refused { cpus, errno } => write!(
                f,
                "sched_setaffinity({cpus:?}) refused: {} (expected online CPUs of the process's allowed set)",
                std::io::Error::from_raw_os_error(*errno)
            ),
        }
    }
}

impl std::error::Error for AffinityError {}

/// The calling thread's CPUs, ascending.
pub fn current() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is valid; pid 0 is the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..MAX_CPUS)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// Moves the calling thread to `cpus` (threads it spawns later inherit
/// them).
pub fn set_current(cpus: &[usize]) -> Result<(), AffinityError> {
    set_thread(0, cpus)
}

/// Moves every thread of this process that exists now to `cpus` (for the
/// threads started before the daemon's set-up, e.g. the signal handler's);
/// returns how many moved.
pub fn set_all_threads(cpus: &[usize]) -> Result<usize, AffinityError> {
    let mut n = 0;
    for task in std::fs::read_dir("/proc/self/task")
        .into_iter()
        .flatten()
        .flatten()
    {
        if let Some(tid) = task
            .file_name()
            .to_str()
            .and_then(|t| t.parse::<i32>().ok())
        {
            set_thread(tid, cpus)?;
            n += 1;
        }
    }
    Ok(n)
}

/// Moves thread `tid` of this process (0: the calling thread) to `cpus`.
fn set_thread(tid: i32, cpus: &[usize]) -> Result<(), AffinityError> {
    if cpus.is_empty() {
        return Err(AffinityError::Empty);
    }
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET is bounds-checked
    // below; pid 0 is the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        for &c in cpus {
            if c >= MAX_CPUS {
                return Err(AffinityError::OutOfRange {
                    cpu: c,
                    limit: MAX_CPUS,
                });
            }
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(tid, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(AffinityError::Refused {
            cpus: cpus.to_vec(),
            errno: std::io::Error::last_os_error().raw_os_error().unwrap_or(0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_moves_and_its_children_inherit() {
        std::thread::spawn(|| {
            let all = current();
            assert!(!all.is_empty());
            let one = [all[0]];
            set_current(&one).unwrap();
            assert_eq!(current(), one);
            let child = std::thread::spawn(current).join().unwrap();
            assert_eq!(child, one, "a spawned thread inherits the mask");
            set_current(&all).unwrap();
            assert_eq!(current(), all);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn bad_sets_are_errors_naming_the_cpus() {
        assert_eq!(set_current(&[]), Err(AffinityError::Empty));
        assert!(matches!(
            set_current(&[MAX_CPUS]),
            Err(AffinityError::OutOfRange { .. })
        ));
        let e = std::thread::spawn(|| set_current(&[MAX_CPUS - 1]))
            .join()
            .unwrap()
            .unwrap_err();
        assert!(e.to_string().contains("Invalid argument"), "{e}");
    }
}
