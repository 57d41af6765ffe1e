//! The simulated plant as the driver kit's hardware: `flexlink-plant` is
//! one implementation of [`flexlink_driver::Hardware`], so the simulator
//! and a real driver share the code that keeps the protocol (pacing,
//! watchdog, numbering, flags, safe outputs on SIGTERM).
//!
//! The kit decides *what* the outputs are; the [`Plant`] decides what they
//! do:
//! - [`Hardware::apply`] latches the command for the next period
//!   (zero-order hold), [`Hardware::safe_state`] latches an `enable = 0`
//!   command (zero torque, amplifiers off);
//! - [`Hardware::read`] integrates the periods the kit says have passed —
//!   none for the first sample, one per command in lockstep, one or more
//!   per wake-up in real time, the first [`Tick::held`] of them with the
//!   outputs as they were (a watchdog trip part-way through a late
//!   catch-up zeroes the rest) — and samples the sensors;
//! - [`Hardware::inject`] puts back the plant's own sample numbering, so
//!   that `--inject seq:…` faults reach the wire for the controller's
//!   interlock tests.
//!
//! The plant is stepped with [`Watch::Off`], so its own watchdog stays
//! inert: the kit's watchdog, with the same plant-time rule, governs.

use core::convert::Infallible;

use flexlink_driver::{Hardware, Tick};
use flexlink_protocol::{Command, Measurement};

use crate::plant::{Plant, Watch};

/// A [`Plant`] behind the kit's hardware trait.
pub struct SimHardware<'a> {
    plant: &'a mut Plant,
    /// The command for the next period: the last applied one, or the safe
    /// state, once; `None` holds what the plant has.
    pending: Option<Command>,
    /// The `seq` of the last command applied (kept on the safe command).
    applied_seq: u64,
    /// The channel count the plant publishes (`--channels` may differ
    /// from the configured one).
    channels_out: u32,
    /// The plant's own number for the sample just read.
    plant_seq: u64,
    started: bool,
}

impl<'a> SimHardware<'a> {
    /// Wraps `plant`; it must not have published a sample yet.
    pub fn new(plant: &'a mut Plant) -> Self {
        let channels_out = plant.channels() as u32;
        Self {
            plant,
            pending: None,
            applied_seq: 0,
            channels_out,
            plant_seq: 0,
            started: false,
        }
    }
}

impl Hardware for SimHardware<'_> {
    type Error = Infallible;

    fn channels(&self) -> u32 {
        self.channels_out
    }

    fn apply(&mut self, cmd: &Command) -> Result<(), Infallible> {
        self.applied_seq = cmd.seq;
        self.pending = Some(*cmd);
        Ok(())
    }

    fn safe_state(&mut self) -> Result<(), Infallible> {
        self.pending = Some(Command {
            seq: self.applied_seq,
            enable: 0,
            ..Command::default()
        });
        Ok(())
    }

    fn read(&mut self, tick: &Tick, m: &mut Measurement) -> Result<(), Infallible> {
        if !self.started {
            // Plant time 0 is the stamp of the first sample: 0 in
            // lockstep, the CLOCK_MONOTONIC start in real time.
            self.started = true;
            self.plant.set_stamp_origin(tick.stamp_ns);
        }
        // The first `held` periods run with what the plant has; the change
        // the kit made at this tick (a command, or the safe state) takes
        // effect from the next one. The plant's own watchdog stays off: the
        // kit's governs.
        let held = tick.held.min(tick.periods);
        for _ in 0..held {
            self.plant.advance(None, Watch::Off);
        }
        if tick.periods > held {
            let latched = self.pending.take();
            self.plant.advance(latched.as_ref(), Watch::Off);
            for _ in held + 1..tick.periods {
                self.plant.advance(None, Watch::Off);
            }
        }
        *m = self.plant.measure();
        self.plant_seq = m.seq;
        self.channels_out = m.channels;
        Ok(())
    }

    fn periods_to_finish(&self) -> Option<u64> {
        self.plant.periods_to_finish()
    }

    fn inject(&mut self, m: &mut Measurement) {
        // The plant numbers its samples 1, 2, 3… like the kit, except
        // where an injected `seq` fault says otherwise.
        m.seq = self.plant_seq;
    }
}
