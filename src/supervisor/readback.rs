//! The output readback interlock (protocol v4, [`fault::READBACK`]).
//!
//! A driver whose drive and amplifiers report what they apply sets
//! `READBACK_VALID` and puts that report in
//! [`Measurement::readback_torque`] and [`Measurement::readback_v_pa`].
//! Flags can lie (a driver that clears `ACTUATORS_ENABLED` after a
//! watchdog trip and leaves its amplifiers on looks conforming); the
//! readback is what the hardware says it does, so the controller holds it
//! to the commands it sent.
//!
//! Why a window and not the one command in effect: an amplifier's
//! bandwidth, a current loop and an output delay make the readback lag the
//! command. A first-order lag's output always lies between the smallest
//! and the largest of its recent inputs (its state is a weighted mean of
//! them), and a delay's output is one of them. So the rule is: every
//! output read back lies within [min − tolerance, max + tolerance] of the
//! commands in effect over the last `supervisor.readback.window`, i.e. the
//! commands whose `seq` is within that many periods up to the sample's
//! `command_seq` (a command with `enable != 1` counts as zero outputs).
//! While the sample says `WATCHDOG_TRIPPED` the outputs must be 0. The
//! fault latches after `supervisor.readback.cycles` samples in a row
//! outside, so that one odd sample (a step the lag model does not cover,
//! a corrupted read) does not stop a run.
//!
//! A sample whose `command_seq` names no command the monitor kept (from
//! before a restart, or older than its ring) is not judged. Nothing here
//! allocates: the last [`MAX_READBACK_WINDOW`] commands sit in a fixed
//! ring.

use super::params::MAX_READBACK_WINDOW;
use crate::protocol::{Command, MAX_CHANNELS, Measurement, plant_status};

#[cfg(doc)]
use crate::protocol::fault;

/// The interlock's settings, from `[supervisor.readback]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadbackParams {
    /// How far the torque may lie outside the window's commands [N·m].
    pub torque_tolerance: f64,
    /// How far a plate voltage may lie outside them [V].
    pub voltage_tolerance: f64,
    /// The window in control periods, 1..=[`MAX_READBACK_WINDOW`].
    pub window: u32,
    /// Samples in a row outside before the fault latches, ≥ 1.
    pub cycles: u32,
}

/// Which output disagreed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// The joint torque.
    Torque,
    /// Piezo channel i.
    Voltage(u8),
}

/// The disagreement that latched the fault, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disagreement {
    /// The output.
    pub output: Output,
    /// What the driver read back [N·m or V].
    pub readback: f64,
    /// The smallest and the largest command of the window [N·m or V]
    /// (both 0 while tripped).
    pub range: (f64, f64),
    /// The tolerance that applied [N·m or V].
    pub tolerance: f64,
}

impl core::fmt::Display for Disagreement {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let unit = match self.output {
            Output::Torque => {
                f.write_str("output readback torque")?;
                "N·m"
            }
            Output::Voltage(i) => {
                write!(f, "output readback v_pa[{i}]")?;
                "V"
            }
        };
        write!(
            f,
            " = {:.4} {unit}: expected within {:.4} {unit} of the commands \
             in effect, [{:.4}, {:.4}] {unit}",
            self.readback, self.tolerance, self.range.0, self.range.1
        )
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Sent {
    seq: u64,
    torque: f64,
    v_pa: [f64; MAX_CHANNELS],
}

/// The readback monitor.
#[derive(Debug, Clone)]
pub struct ReadbackMonitor {
    params: ReadbackParams,
    channels: usize,
    ring: [Sent; MAX_READBACK_WINDOW],
    /// Commands recorded so far (the ring holds the last ones).
    count: usize,
    outside: u32,
    samples: u64,
}

impl ReadbackMonitor {
    /// A monitor for `channels` piezo channels.
    pub fn new(params: ReadbackParams, channels: usize) -> Self {
        Self {
            params,
            channels: channels.min(MAX_CHANNELS),
            ring: [Sent::default(); MAX_READBACK_WINDOW],
            count: 0,
            outside: 0,
            samples: 0,
        }
    }

    /// Measurements that carried a readback so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Records the command sent this cycle (its outputs in effect: zero
    /// unless `enable = 1`).
    pub fn sent(&mut self, cmd: &Command) {
        let mut s = Sent {
            seq: cmd.seq,
            ..Sent::default()
        };
        if cmd.enable == 1 {
            s.torque = cmd.torque;
            let n = (cmd.channels as usize).min(self.channels);
            s.v_pa[..n].copy_from_slice(&cmd.v_pa[..n]);
        }
        self.ring[self.count % MAX_READBACK_WINDOW] = s;
        self.count += 1;
    }

    /// The range of every output (0 the torque, 1 + i channel i) over the
    /// commands with `seq` in (last − window, last], in one pass over the
    /// ring; `None` if the ring holds none of them.
    fn ranges(&self, last: u64) -> Option<[(f64, f64); 1 + MAX_CHANNELS]> {
        let first = last.saturating_sub(u64::from(self.params.window.max(1)) - 1);
        let kept = self.count.min(MAX_READBACK_WINDOW);
        let mut r = [(f64::INFINITY, f64::NEG_INFINITY); 1 + MAX_CHANNELS];
        let mut found = false;
        for s in &self.ring[..kept] {
            if s.seq < first || s.seq > last || s.seq == 0 {
                continue;
            }
            found = true;
            for (k, range) in r.iter_mut().enumerate().take(1 + self.channels) {
                let x = if k == 0 { s.torque } else { s.v_pa[k - 1] };
                *range = (range.0.min(x), range.1.max(x));
            }
        }
        found.then_some(r)
    }

    /// Judges the readback of `m` (an accepted measurement); returns the
    /// disagreement once `cycles` samples in a row were outside.
    pub fn check(&mut self, m: &Measurement) -> Option<Disagreement> {
        if m.status & plant_status::READBACK_VALID == 0 {
            return None;
        }
        self.samples += 1;
        let tripped = m.status & plant_status::WATCHDOG_TRIPPED != 0;
        let ranges = if tripped || m.command_seq == 0 {
            [(0.0, 0.0); 1 + MAX_CHANNELS]
        } else {
            self.ranges(m.command_seq)?
        };
        let mut worst: Option<Disagreement> = None;
        for (k, &range) in ranges.iter().enumerate().take(1 + self.channels) {
            let (readback, tolerance, output) = if k == 0 {
                (
                    m.readback_torque,
                    self.params.torque_tolerance,
                    Output::Torque,
                )
            } else {
                (
                    m.readback_v_pa[k - 1],
                    self.params.voltage_tolerance,
                    Output::Voltage((k - 1) as u8),
                )
            };
            let inside = readback >= range.0 - tolerance && readback <= range.1 + tolerance;
            if !inside && worst.is_none() {
                worst = Some(Disagreement {
                    output,
                    readback,
                    range,
                    tolerance,
                });
            }
        }
        match worst {
            None => {
                self.outside = 0;
                None
            }
            Some(d) => {
                self.outside = self.outside.saturating_add(1);
                (self.outside == self.params.cycles.max(1)).then_some(d)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ReadbackParams {
        ReadbackParams {
            torque_tolerance: 0.5,
            voltage_tolerance: 10.0,
            window: 20,
            cycles: 5,
        }
    }

    fn cmd(seq: u64, enable: u32, torque: f64, v: f64) -> Command {
        let mut c = Command {
            seq,
            torque,
            channels: 4,
            enable,
            ..Command::default()
        };
        c.v_pa[..4].fill(v);
        c
    }

    fn sample(command_seq: u64, torque: f64, v: f64, status: u32) -> Measurement {
        let mut m = Measurement {
            command_seq,
            readback_torque: torque,
            status: status | plant_status::READBACK_VALID,
            channels: 4,
            ..Measurement::default()
        };
        m.readback_v_pa[..4].fill(v);
        m
    }

    #[test]
    fn a_lagging_readback_inside_the_window_is_accepted() {
        let mut r = ReadbackMonitor::new(params(), 4);
        // A step from 0 to 200 V seen through a lag: every value between
        // the two commands is inside.
        r.sent(&cmd(1, 1, 0.0, 0.0));
        for k in 2..40 {
            r.sent(&cmd(k, 1, 1.0, 200.0));
            let lag = 200.0 * (1.0 - (-(k as f64 - 1.0) / 3.0).exp());
            assert_eq!(r.check(&sample(k, 1.0, lag, 0)), None, "k = {k}");
        }
        assert_eq!(r.samples(), 38);
    }

    #[test]
    fn outputs_kept_after_a_trip_latch_after_the_configured_samples() {
        let mut r = ReadbackMonitor::new(params(), 4);
        for k in 1..10 {
            r.sent(&cmd(k, 1, 1.0, 100.0));
            assert_eq!(r.check(&sample(k, 1.0, 100.0, 0)), None);
        }
        // Tripped, but the drive still applies 1 N·m: four samples pass,
        // the fifth latches, and names the torque.
        for k in 0..4 {
            let m = sample(9, 1.0, 0.0, plant_status::WATCHDOG_TRIPPED);
            assert_eq!(r.check(&m), None, "sample {k}");
        }
        let d = r
            .check(&sample(9, 1.0, 0.0, plant_status::WATCHDOG_TRIPPED))
            .expect("latched");
        assert_eq!(d.output, Output::Torque);
        assert_eq!(d.range, (0.0, 0.0));
        assert!(d.to_string().contains("torque = 1.0000 N·m"), "{d}");
    }

    #[test]
    fn plate_voltages_left_on_with_enable_zero_are_caught() {
        let mut r = ReadbackMonitor::new(params(), 4);
        r.sent(&cmd(1, 1, 1.0, 50.0));
        let mut latched = None;
        for k in 2..40 {
            // enable = 0 commands; the torque goes to 0, the plates stay.
            r.sent(&cmd(k, 0, 1.0, 50.0));
            if let Some(d) = r.check(&sample(k, 0.0, 50.0, 0)) {
                latched = Some((k, d));
                break;
            }
        }
        // Inside while the enabled command is in the window (20 periods),
        // then 5 samples outside.
        let (k, d) = latched.expect("latched");
        assert_eq!(k, 21 + 4);
        assert_eq!(d.output, Output::Voltage(0));
    }

    #[test]
    fn no_readback_and_unknown_commands_are_not_judged() {
        let mut r = ReadbackMonitor::new(params(), 4);
        let mut m = sample(1, 5.0, 99.0, 0);
        m.status = 0;
        for _ in 0..10 {
            assert_eq!(r.check(&m), None);
        }
        assert_eq!(r.samples(), 0);
        // A command the monitor never saw (before a restart).
        for _ in 0..10 {
            assert_eq!(r.check(&sample(77, 5.0, 99.0, 0)), None);
        }
    }
}
