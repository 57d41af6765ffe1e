//! The one trait a driver author implements.

use core::fmt;

use flexlink_protocol::{Command, Measurement};

/// When a sample is taken, as the kit tells [`Hardware::read`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Control periods since the previous read: 0 for the first sample
    /// (taken before any period has run), 1 normally, more after a late
    /// wake-up in real time (the missed periods are gone; a simulator
    /// integrates them with the outputs held).
    pub periods: u64,
    /// How many of those `periods` ran before the output change the kit
    /// made at this tick (a new command applied, or the safe state) took
    /// effect: 0 when a new command came (it drives every period due now),
    /// `periods` when nothing changed, and in between when the watchdog
    /// expired part-way through a late catch-up. Hardware ignores it (its
    /// outputs were what they were); a simulator integrates the first
    /// `held` periods with the outputs it had, and the rest with the new
    /// ones.
    pub held: u64,
    /// The period [ns].
    pub period_ns: u64,
    /// The stamp the kit puts on this sample [ns]: plant time in lockstep
    /// (0 for the first sample), the `CLOCK_MONOTONIC` time of the period's
    /// end in real time.
    pub stamp_ns: u64,
    /// `CLOCK_MONOTONIC` at the call [ns].
    pub now_ns: u64,
}

/// The hardware behind a driver: the amplifiers, the motor drive and the
/// sensors (or a simulation of them).
///
/// The kit calls [`Self::apply`] once for every new command with
/// `enable = 1` while the watchdog is clear, [`Self::safe_state`] on every
/// change into the safe state (a command with `enable != 1`, a watchdog
/// trip, shutdown, an error), and [`Self::read`] once per published sample.
/// Between calls the hardware holds its last outputs (zero-order hold).
///
/// All calls are on the driver's loop thread, every period: they must not
/// block for longer than a fraction of a period, and should not allocate.
pub trait Hardware {
    /// What can go wrong in the hardware.
    type Error: fmt::Display;

    /// The number of piezo channels the hardware has (0..=8). The kit
    /// publishes it as `Measurement::channels`; it must equal the
    /// controller's configured count.
    fn channels(&self) -> u32;

    /// Applies `cmd` (its `enable` is 1): joint torque `cmd.torque` [N·m],
    /// piezo voltages `cmd.v_pa[..min(cmd.channels, channels())]` [V]
    /// (zero for the rest). Clamp to the hardware's own limits here.
    fn apply(&mut self, cmd: &Command) -> Result<(), Self::Error>;

    /// Zero torque and zero voltage on every channel, amplifiers disabled,
    /// at once.
    fn safe_state(&mut self) -> Result<(), Self::Error>;

    /// Samples the sensors at `tick` into `m`: `theta` [rad], `theta_dot`
    /// [rad/s], `force` [N], `v_ps[..channels()]` [V]; for a simulator also
    /// `truth` with the `SIMULATED` and `TRUTH_VALID` bits of `status`, and
    /// `FINISHED` at the end of a scripted run. Hardware whose drive and
    /// amplifiers report what they apply (the drive's measured current as a
    /// torque, the amplifiers' monitor outputs) fills `readback_torque`
    /// [N·m] and `readback_v_pa[..channels()]` [V] with that report and
    /// sets `READBACK_VALID` (protocol v4): `flexlink check-driver` judges
    /// the safe state from it, and `flexlinkd` faults when it disagrees
    /// with the command. Report what the hardware says, never the command
    /// itself. Without the bit the kit zeroes both. `m` comes zeroed; the kit
    /// fills `seq`, `stamp_ns`, `command_seq`, `channels`,
    /// `watchdog_trips` and the other status bits afterwards.
    fn read(&mut self, tick: &Tick, m: &mut Measurement) -> Result<(), Self::Error>;

    /// For a scripted run (a simulator with a set duration): how many more
    /// periods until it ends, so that the real-time catch-up after a late
    /// wake-up never runs past it. Hardware leaves the default (`None`).
    fn periods_to_finish(&self) -> Option<u64> {
        None
    }

    /// The last look at a sample before it is published, for a
    /// simulator's fault injection (e.g. a corrupted `seq` for the
    /// controller's interlock tests). A driver for real hardware leaves the
    /// default, which changes nothing: the kit's rules hold only then.
    fn inject(&mut self, m: &mut Measurement) {
        let _ = m;
    }
}
