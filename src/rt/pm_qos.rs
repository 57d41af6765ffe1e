//! Holding `/dev/cpu_dma_latency`: no deep C-states while the daemon runs.
//!
//! A core in a deep C-state takes tens to hundreds of microseconds to wake,
//! and a periodic loop sleeps between cycles, so it pays that on many
//! wake-ups. While a process keeps `/dev/cpu_dma_latency` open with a
//! 32-bit value written to it, the kernel's PM QoS keeps every CPU in
//! states whose exit latency is at most that many microseconds (0: polling
//! or C1 only). The request ends when the file is closed, so the
//! [`CpuDmaLatency`] guard must live as long as the loop; `flexlinkd` keeps
//! it for its whole run, as cyclictest does for its own.

use std::fs::File;
use std::io::Write;
use std::path::Path;

/// The PM QoS device.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// An open `/dev/cpu_dma_latency` holding a value; closing (dropping) it
/// ends the request.
#[derive(Debug)]
pub struct CpuDmaLatency {
    _file: File,
    value_us: i32,
}

/// Why the hold could not be taken.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HoldError {
    /// The device.
    pub device: String,
    /// What failed (`"open"`, `"write"`).
    pub op: &'static str,
    /// The OS error text.
    pub error: String,
}

impl core::fmt::Display for HoldError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "cannot hold {}: {} failed: {} (expected a writable device: run as root, or install \
             deploy/60-flexlink-cpu-dma-latency.rules; see deploy/README.md, step 4)",
            self.device, self.op, self.error
        )
    }
}

impl std::error::Error for HoldError {}

impl CpuDmaLatency {
    /// Opens [`DEVICE`] and writes `value_us`.
    pub fn hold(value_us: i32) -> Result<Self, HoldError> {
        Self::hold_at(Path::new(DEVICE), value_us)
    }

    /// Like [`CpuDmaLatency::hold`] on another path (for tests).
    pub fn hold_at(device: &Path, value_us: i32) -> Result<Self, HoldError> {
        let err = |op, e: std::io::Error| HoldError {
            device: device.display().to_string(),
            op,
            error: e.to_string(),
        };
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open(device)
            .map_err(|e| err("open", e))?;
        // The kernel takes a binary s32 (or a hex string); one write.
        file.write_all(&value_us.to_ne_bytes())
            .map_err(|e| err("write", e))?;
        Ok(Self {
            _file: file,
            value_us,
        })
    }

    /// The value held [µs].
    pub fn value_us(&self) -> i32 {
        self.value_us
    }
}

/// The value `/dev/cpu_dma_latency` reports now (the strictest request of
/// every holder) [µs], if it can be read.
pub fn current_us() -> Option<i32> {
    let mut b = [0u8; 4];
    let mut f = File::open(DEVICE).ok()?;
    std::io::Read::read_exact(&mut f, &mut b).ok()?;
    Some(i32::from_ne_bytes(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_the_value_as_a_binary_s32_and_names_failures() {
        let dir = std::env::temp_dir().join(format!("flexlink-pmqos-{}", std::process::id()));
        let hold = CpuDmaLatency::hold_at(&dir, 0);
        // A missing device is an open failure naming the path.
        let e = hold.unwrap_err();
        assert_eq!(e.op, "open");
        assert!(e.to_string().contains(&dir.display().to_string()), "{e}");
        std::fs::write(&dir, b"").unwrap();
        let h = CpuDmaLatency::hold_at(&dir, 7).unwrap();
        assert_eq!(h.value_us(), 7);
        drop(h);
        assert_eq!(std::fs::read(&dir).unwrap(), 7i32.to_ne_bytes());
        std::fs::remove_file(&dir).unwrap();
    }
}
