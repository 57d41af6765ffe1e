//! The simulated plant: link + devices + watchdog + fault injection, one
//! control period at a time, with no I/O and no clock of its own.
//!
//! This is the pure core that both pacing modes drive ([`crate::pacing`]):
//! `step(command, watch) -> Measurement`. Keeping the clock injected and
//! the I/O outside is what makes lockstep runs bit-identical and lets the
//! tests run the plant for 10⁵ periods without a process or a sleep.
//!
//! Per period:
//! 1. a fresh command (if any) is latched and held (zero-order hold) and
//!    feeds the watchdog, which runs on plant time ([`crate::watchdog`]);
//! 2. the actuators take their targets from it — zero when the command has
//!    `enable = 0`, when the watchdog has tripped, or after shutdown;
//! 3. the link is integrated over the period with the held torque and the
//!    amplifiers' exact first-order voltage curves; with an output delay
//!    (`plant.output_delay`, converter and amplifier latency, rounded to
//!    whole RK4 sub-steps) the actuators keep the previous command for that
//!    long and switch to the new one inside the period;
//! 4. the sensors are read at the end of the period and the measurement is
//!    numbered, flagged and, if asked, corrupted ([`crate::inject`]).
//!
//! Command channels: the first `min(command.channels, m)` voltages are
//! applied, the rest of the m amplifiers get 0 V.

use core::fmt;

use flexlink_model::config::{Compact, Config};
use flexlink_model::model::{ModelError, StructuralModel};
use flexlink_protocol::{Command, MAX_CHANNELS, Measurement, PlantTruth, plant_status};

use crate::devices::{Amplifiers, MotorDrive, SensorModel, Sensors, sensor_matrix};
use crate::dynamics::{self, Drive, Dynamics, LinkError, LinkParams};
use crate::inject::{Injection, Injector};
use crate::watchdog::{self, Watchdog};

/// How a [`Plant`] is set up beyond the config.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlantOptions {
    /// Lockstep pacing: sets [`plant_status::LOCKSTEP`] and leaves the
    /// watchdog inert ([`crate::watchdog`]).
    pub lockstep: bool,
    /// Use the exact sensor matrix instead of Eq. 7 (`--exact-sensor`);
    /// `plant.exact_sensor = true` in the config does the same.
    pub exact_sensor: bool,
    /// Publish this channel count instead of the configured one
    /// (`--channels`, the mismatch test). Extra channels read 0 V.
    pub channels_out: Option<u32>,
    /// Faults to inject into the published samples.
    pub injections: Vec<Injection>,
    /// Mark the sample at or after this plant time [s] as
    /// [`plant_status::FINISHED`].
    pub finish_after: Option<f64>,
    /// Added to the plant time for `stamp_ns` and `last_onset_ns` [ns]
    /// (0 in lockstep; the `CLOCK_MONOTONIC` start in realtime).
    pub stamp_origin_ns: u64,
}

/// Why a plant could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum PlantError {
    /// The structural model failed.
    Model(ModelError),
    /// The link could not be set up.
    Link(LinkError),
    /// `--channels` asked for more than the wire carries.
    ChannelsOut {
        /// The count asked for.
        got: u32,
    },
    /// The control period rounds to less than 1 ns.
    Period {
        /// `control.rate_hz`.
        rate_hz: f64,
    },
    /// Real time only: the watchdog timeout is shorter than one control
    /// period, so the watchdog would trip between any two commands.
    WatchdogBelowPeriod {
        /// `plant.watchdog_timeout` [s].
        timeout: f64,
        /// The control period [s].
        period: f64,
    },
}

impl fmt::Display for PlantError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Model(e) => write!(f, "structural model: {e}"),
            Self::Link(e) => write!(f, "link dynamics: {e}"),
            Self::ChannelsOut { got } => write!(
                f,
                "--channels {got}: expected 0..={MAX_CHANNELS} published channels"
            ),
            Self::Period { rate_hz } => write!(
                f,
                "control.rate_hz = {rate_hz}: expected a period of at least 1 ns"
            ),
            Self::WatchdogBelowPeriod { timeout, period } => write!(
                f,
                "plant.watchdog_timeout = {}: must be >= one control period (1 / control.rate_hz \
                 = {} s) in real time, or the watchdog trips between any two commands",
                Compact(*timeout),
                Compact(*period)
            ),
        }
    }
}

impl std::error::Error for PlantError {}

impl From<ModelError> for PlantError {
    fn from(e: ModelError) -> Self {
        Self::Model(e)
    }
}

impl From<LinkError> for PlantError {
    fn from(e: LinkError) -> Self {
        Self::Link(e)
    }
}

/// What the command watchdog ([`crate::watchdog`]) is told about a period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Watch {
    /// The watchdog is inert: lockstep pacing (every period has its
    /// command), or a test of the physics.
    Off,
    /// Real time, and the wake-up that integrates this period found a fresh
    /// command: the controller was alive through it. A late wake-up passes
    /// this for every period due at it, the command itself with the first.
    Heard,
    /// Real time, and nothing new arrived.
    Silent,
}

/// The command as latched (zero-order hold).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Held {
    seq: u64,
    enable: bool,
    torque: f64,
    v_pa: [f64; MAX_CHANNELS],
    channels: usize,
}

/// The simulated plant.
pub struct Plant {
    link: Box<dyn Dynamics>,
    amps: Amplifiers,
    motor: MotorDrive,
    sensors: Sensors,
    watchdog: Watchdog,
    injector: Injector,
    held: Held,
    drive: Drive,
    /// The drive of the delayed first part of a period.
    drive_before: Drive,
    /// `plant.output_delay` in RK4 sub-steps (0 ..= substeps).
    delay_substeps: u32,
    /// The RK4 sub-step [s].
    substep: f64,
    shutdown: bool,
    lockstep: bool,
    channels: usize,
    channels_out: u32,
    period: f64,
    period_ns: u64,
    periods: u64,
    commands: u64,
    finish_period: Option<u64>,
    stamp_origin_ns: u64,
    surface_y: f64,
    last_status: u32,
    /// The period count at the last sample.
    sampled_at: Option<u64>,
}

impl fmt::Debug for Plant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Plant")
            .field("dof", &self.link.dof())
            .field("channels", &self.channels)
            .field("periods", &self.periods)
            .field("lockstep", &self.lockstep)
            .finish_non_exhaustive()
    }
}

impl Plant {
    /// Builds the plant of `cfg` (`plant.modes` modes, `[plant]` devices,
    /// `contact.stiffness`, `scenario.surface_y`, `control.rate_hz`). The
    /// link starts at rest at q = 0.
    ///
    /// The period is `control.rate_hz` rounded to whole ns, so that plant
    /// time and the ns stamps agree exactly (10 kHz: 100 000 ns).
    pub fn new(cfg: &Config, opts: &PlantOptions) -> Result<Self, PlantError> {
        let model = StructuralModel::plant(cfg)?;
        let which = if opts.exact_sensor || cfg.plant.exact_sensor {
            SensorModel::Exact
        } else {
            SensorModel::Eq7
        };
        let period_ns = (1e9 / cfg.control.rate_hz).round();
        if !(period_ns.is_finite() && period_ns >= 1.0) {
            return Err(PlantError::Period {
                rate_hz: cfg.control.rate_hz,
            });
        }
        let period_ns = period_ns as u64;
        let period = period_ns as f64 * 1e-9;
        let params = LinkParams {
            model: model.rotating(),
            sensor: sensor_matrix(&model, which),
            contact_stiffness: cfg.contact.stiffness,
            restitution: cfg.contact.restitution,
            surface_y: cfg.scenario.surface_y,
            period,
            substeps: cfg.plant.substeps,
            coulomb_friction: cfg.hub.coulomb_friction,
        };
        Self::from_params(&params, cfg, opts)
    }

    /// Builds the plant around explicit link parameters (tests use this to
    /// vary the model), with the devices of `cfg.plant`. `params.period`
    /// is used as is.
    pub fn from_params(
        params: &LinkParams,
        cfg: &Config,
        opts: &PlantOptions,
    ) -> Result<Self, PlantError> {
        let channels = params.model.b_p.ncols();
        let channels_out = match opts.channels_out {
            Some(n) if n as usize > MAX_CHANNELS => {
                return Err(PlantError::ChannelsOut { got: n });
            }
            Some(n) => n,
            None => channels.min(MAX_CHANNELS) as u32,
        };
        let link = dynamics::build(params)?;
        let period = params.period;
        let period_ns = (period * 1e9).round() as u64;
        let pl = &cfg.plant;
        let watchdog = watchdog::from_seconds(pl.watchdog_timeout);
        if !opts.lockstep && watchdog.timeout_ns() < period_ns {
            return Err(PlantError::WatchdogBelowPeriod {
                timeout: pl.watchdog_timeout,
                period,
            });
        }
        let finish_period = opts
            .finish_after
            .map(|t| ((t / period) - 1e-9).ceil().max(0.0) as u64);
        Ok(Self {
            link,
            amps: Amplifiers::new(channels, pl.amplifier_limit, pl.amplifier_bandwidth_hz),
            motor: MotorDrive::new(pl.torque_limit, pl.torque_bandwidth_hz),
            sensors: Sensors::new(&pl.sensors, channels),
            watchdog,
            injector: Injector::new(&opts.injections),
            held: Held::default(),
            drive: Drive::default(),
            drive_before: Drive::default(),
            delay_substeps: {
                let n = f64::from(pl.substeps.max(1));
                ((pl.output_delay / period * n).round().clamp(0.0, n)) as u32
            },
            substep: period / f64::from(pl.substeps.max(1)),
            shutdown: false,
            lockstep: opts.lockstep,
            channels,
            channels_out,
            period,
            period_ns,
            periods: 0,
            commands: 0,
            finish_period,
            stamp_origin_ns: opts.stamp_origin_ns,
            surface_y: params.surface_y,
            last_status: 0,
            sampled_at: None,
        })
    }

    /// Sets the origin added to plant time in the stamps [ns] (realtime:
    /// the `CLOCK_MONOTONIC` time of the first sample).
    pub fn set_stamp_origin(&mut self, origin_ns: u64) {
        self.stamp_origin_ns = origin_ns;
    }

    /// The sample at the current time, numbered: seq 1 at t = 0 when called
    /// first. Does not advance.
    pub fn initial_measurement(&mut self) -> Measurement {
        self.measure()
    }

    /// Advances one control period and returns the new sample
    /// ([`Plant::advance`] then [`Plant::measure`]).
    ///
    /// `command`: a fresh command (latched and held), or `None` to hold the
    /// previous one. `watch`: what the watchdog learns about this period
    /// ([`Watch::Off`] in lockstep, where the watchdog is inert anyway).
    pub fn step(&mut self, command: Option<&Command>, watch: Watch) -> Measurement {
        self.advance(command, watch);
        self.measure()
    }

    /// Advances one control period without taking a sample (realtime
    /// catch-up after a late wake-up integrates the missed periods and
    /// samples once).
    pub fn advance(&mut self, command: Option<&Command>, watch: Watch) {
        let start_ns = self.periods * self.period_ns;
        // Output delay: the actuators act on what they had for the first
        // `delay_substeps` sub-steps, whatever this period brings.
        let split = self.delay_substeps;
        if split > 0 {
            self.amps.drive_into(&mut self.drive_before);
            self.motor.drive_into(&mut self.drive_before);
            self.amps.advance(f64::from(split) * self.substep);
            self.motor.advance(f64::from(split) * self.substep);
        }
        if let Some(c) = command {
            self.latch(c);
        }
        let tripped = match watch {
            Watch::Off => false,
            _ if self.lockstep => false,
            Watch::Heard | Watch::Silent => {
                if command.is_some() || watch == Watch::Heard {
                    self.watchdog.feed(start_ns);
                }
                self.watchdog.check(start_ns, self.period_ns)
            }
        };
        let enabled = self.held.enable && !tripped && !self.shutdown;
        if enabled {
            self.amps.command(&self.held.v_pa, self.held.channels);
            self.motor.command(self.held.torque);
        } else {
            self.amps.off();
            self.motor.off();
        }
        self.amps.drive_into(&mut self.drive);
        self.motor.drive_into(&mut self.drive);
        if split > 0 {
            self.link
                .advance_split(&self.drive_before, split, &self.drive);
            let rest = self.period - f64::from(split) * self.substep;
            if rest > 0.0 {
                self.amps.advance(rest);
                self.motor.advance(rest);
            }
        } else {
            self.link.advance(&self.drive);
            self.amps.advance(self.period);
            self.motor.advance(self.period);
        }
        self.periods += 1;
        self.last_status = if enabled {
            plant_status::ACTUATORS_ENABLED
        } else {
            0
        } | if tripped {
            plant_status::WATCHDOG_TRIPPED
        } else {
            0
        };
    }

    /// Zeroes the actuators for good (SIGTERM), advances one period so that
    /// the zeroing is seen, and returns that last sample.
    pub fn shutdown_step(&mut self) -> Measurement {
        self.shutdown = true;
        self.step(None, Watch::Off)
    }

    fn latch(&mut self, c: &Command) {
        self.commands += 1;
        self.held = Held {
            seq: c.seq,
            enable: c.enable == 1,
            torque: c.torque,
            v_pa: c.v_pa,
            channels: (c.channels as usize).min(MAX_CHANNELS),
        };
    }

    fn stamp(&self, t: f64) -> u64 {
        self.stamp_origin_ns
            .saturating_add((t * 1e9).round().max(0.0) as u64)
    }

    /// The sample at the current time: sensors read, numbered (the first
    /// sample is seq 1), flagged and, if asked, corrupted.
    pub fn measure(&mut self) -> Measurement {
        let out = self.link.output();
        let since = (self.periods - self.sampled_at.unwrap_or(self.periods)).max(1);
        self.sampled_at = Some(self.periods);
        let r = self.sensors.read(&out, since as f64 * self.period);
        // The readback (protocol v4) is what the drive and amplifier models
        // apply now, after their lags: a simulator's report, like a real
        // drive's, not ground truth (which `truth` carries).
        let mut status = plant_status::SIMULATED
            | plant_status::TRUTH_VALID
            | plant_status::READBACK_VALID
            | self.last_status;
        if self.lockstep {
            status |= plant_status::LOCKSTEP;
        }
        if self.finished() {
            status |= plant_status::FINISHED;
        }
        let mut v_ps = [0.0; MAX_CHANNELS];
        let n_out = (self.channels_out as usize).min(MAX_CHANNELS);
        v_ps[..n_out].copy_from_slice(&r.v_ps[..n_out]);
        let mut readback_v_pa = [0.0; MAX_CHANNELS];
        readback_v_pa[..n_out].copy_from_slice(&self.amps.output()[..n_out]);
        let mut m = Measurement {
            seq: 0,
            stamp_ns: self
                .stamp_origin_ns
                .saturating_add(self.periods * self.period_ns),
            command_seq: self.held.seq,
            theta: r.theta,
            theta_dot: r.theta_dot,
            force: r.force,
            v_ps,
            channels: self.channels_out,
            status,
            watchdog_trips: self.watchdog.trips(),
            truth: PlantTruth {
                tip_y: out.tip_y,
                tip_y_dot: out.tip_y_dot,
                surface_y: self.surface_y,
                contact_force: out.contact_force,
                energy: out.energy,
                piezo_energy_removed: out.piezo_energy_removed,
                applied_torque: self.motor.applied(),
                applied_v_pa: *self.amps.output(),
                contact_onsets: out.onsets,
                reserved: 0,
                last_onset_ns: out.last_onset_time.map_or(0, |t| self.stamp(t)),
            },
            readback_torque: self.motor.applied(),
            readback_v_pa,
        };
        self.injector.stamp(self.periods * self.period_ns, &mut m);
        m
    }

    /// Periods left until `finish_after` (`None`: no end set).
    pub fn periods_to_finish(&self) -> Option<u64> {
        self.finish_period.map(|p| p.saturating_sub(self.periods))
    }

    /// Whether the run has reached `finish_after`.
    pub fn finished(&self) -> bool {
        self.finish_period.is_some_and(|p| self.periods >= p)
    }

    /// Plant time [s].
    pub fn time(&self) -> f64 {
        self.link.time()
    }

    /// Periods advanced so far.
    pub fn periods(&self) -> u64 {
        self.periods
    }

    /// Commands latched so far.
    pub fn commands(&self) -> u64 {
        self.commands
    }

    /// The control period [s].
    pub fn period(&self) -> f64 {
        self.period
    }

    /// The control period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The number of configured piezo channels m.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// How often the watchdog has tripped.
    pub fn watchdog_trips(&self) -> u64 {
        self.watchdog.trips()
    }

    /// The watchdog timeout [ns].
    pub fn watchdog_timeout_ns(&self) -> u64 {
        self.watchdog.timeout_ns()
    }

    /// The link (ground truth, state).
    pub fn link(&self) -> &dyn Dynamics {
        self.link.as_ref()
    }

    /// The link, mutable (tests set initial states).
    pub fn link_mut(&mut self) -> &mut dyn Dynamics {
        self.link.as_mut()
    }
}
