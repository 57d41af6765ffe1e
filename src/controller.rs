//! The controller: one pure `step` per control cycle that turns the latest
//! measurement into the next command.
//!
//! ```text
//!  measurement ─► supervisor.observe ─► law for the mode ─► supervisor.check_request ─► saturation ─► Command
//!                  (screen, interlocks,   Approach: PD on ramp     (torque / voltage       (NaN → 0)
//!                   mode transitions)     Contact, Regulate: Eq. 9   fault limits)
//!                                         + Eq. 10 in every active mode, if structural control is on
//! ```
//!
//! Everything per cycle is allocation-free and lock-free, so `step` can run
//! on the real-time thread; `tests/controller_no_alloc.rs` proves it with a
//! counting global allocator. The loop around it owns the clock and the I/O.
//!
//! # A cycle without a fresh measurement
//! When nothing arrived, or what arrived was rejected, the laws run on the
//! last accepted sample, held (the supervisor's stale interlock bounds how
//! long). This keeps the approach reference moving with time and gives the
//! differentiator the sample-and-hold input it would see from a slow
//! sensor, so its time base stays exact.
//!
//! # Live parameters, double-buffered
//! [`Controller::stage_all`] validates a set of changes (f_d, K_pf,
//! structural on/off) as a whole and parks all of them, or refuses all of
//! them and parks nothing; the next [`Controller::step`] applies every
//! parked change at its start, so a cycle never runs with half an update. K_pf and f_d
//! are checked against a table of the largest stable K_pf per f_d
//! ([`KpfLimits`], computed off-line by [`flexlink_model::stability::force_margin`]):
//! raising f_d stiffens the linearised contact and can make a K_pf unstable
//! that was fine before.
//!
//! # Identify
//! In the identification experiment ([`flexlink_model::identify`]) the joint PD of
//! the approach law (`control.approach.kp`, `kd`) holds the hub at the
//! angle it had on entry, the plan's torque is added to the PD's, the
//! plan's voltages go to the plates open loop (no structural law), and
//! both are saturated per output. The command carries what was applied
//! (the fit's inputs).
//!
//! # Differentiator state
//! The piezo differentiator is primed with the held v_ps whenever the
//! controller enters an active mode or structural control is switched on,
//! so the first derivative is zero rather than a spike of b₀·v_ps.

use core::fmt;

use crate::law::approach::{ApproachLaw, TipSpeedRamp};
use crate::law::force_law::ForceLaw;
use crate::law::piezo_damping::PiezoDamping;
use crate::law::rate_feedback::RateFeedback;
use crate::law::saturation::Limits;
use crate::law::{ChannelVector, GainMatrix, MAX_CHANNELS, padded_gain};
use crate::protocol::{Command, Measurement, param};
use crate::supervisor::{
    Degrade, Event, Events, Mode, Operator, OperatorRefusal, Supervisor, SupervisorParams,
};
use flexlink_model::config::{
    Compact, Compact4, Config, ConfigErrors, FlexlinkGains, Gains, Profile, validate_gains,
};
use flexlink_model::discrete::differentiator::{Coefficients, DifferentiatorError, Discretisation};
use flexlink_model::discrete::rate_feedback::{
    DiscreteSs, LawInput, RateFeedbackDesign, RateFeedbackError, Y_FORCE, Y_THETA, Y_THETA_DOT,
    Y_VPS,
};
use flexlink_model::stability::force_margin::KpfLimits;

/// Why [`ControllerParams`] could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamsError {
    /// The configuration or the gains broke a rule.
    Config(ConfigErrors),
    /// The differentiator could not be designed.
    Differentiator(DifferentiatorError),
    /// The flexlink profile's law could not be built.
    RateFeedback(RateFeedbackError),
    /// `control.profile = "flexlink"` but no flexlink gains were given.
    MissingFlexlinkGains,
    /// The configured K_pf is not below the stability limit.
    Kpf {
        /// `control.force.kpf` [-].
        value: f64,
        /// The limit at the configured f_d, `None` if the table has none.
        limit: Option<f64>,
        /// `control.force.desired` [N].
        desired_force: f64,
    },
}

impl fmt::Display for ParamsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config(e) => write!(f, "{e}"),
            Self::Differentiator(e) => write!(f, "{e}"),
            Self::RateFeedback(e) => write!(f, "flexlink gains: {e}"),
            Self::MissingFlexlinkGains => write!(
                f,
                "control.profile = \"flexlink\": expected the gains file of control.flexlink.gains \
                 (write it with `flexlink design`)"
            ),
            Self::Kpf {
                value,
                limit: Some(limit),
                desired_force,
            } => write!(
                f,
                "control.force.kpf = {}: must be < {}, the largest stable K_pf at \
                 control.force.desired = {} N",
                Compact(*value),
                Compact4(*limit),
                Compact(*desired_force)
            ),
            Self::Kpf {
                value,
                limit: None,
                desired_force,
            } => write!(
                f,
                "control.force.kpf = {}: no stability limit known at \
                 control.force.desired = {} N",
                Compact(*value),
                Compact(*desired_force)
            ),
        }
    }
}

impl std::error::Error for ParamsError {}

impl From<ConfigErrors> for ParamsError {
    fn from(e: ConfigErrors) -> Self {
        Self::Config(e)
    }
}

/// Everything the controller needs, fixed at start-up.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerParams {
    /// The piezo channel count m (≤ 8).
    pub channels: usize,
    /// The loop period T = 1/`control.rate_hz` [s].
    pub period: f64,
    /// r_h + L_b, joint axis to tip [m].
    pub lever: f64,
    /// The approach law (DESIGN.md §3).
    pub approach: ApproachLaw,
    /// The force law (Eq. 9) with the start-up K_pf; its f_d is the
    /// supervisor's (`supervisor.desired_force` at start-up).
    pub force: ForceLaw,
    /// `control.limits`.
    pub limits: Limits,
    /// G1 [V/V], zero-padded.
    pub g1: GainMatrix,
    /// G2 [V·s/V], zero-padded.
    pub g2: GainMatrix,
    /// The v̇_ps differentiator.
    pub differentiator: Coefficients,
    /// Structural control at start-up.
    pub structural: bool,
    /// The flexlink profile's rate-feedback law, discretised at the loop
    /// period; `None` is the paper profile (Eq. 10 with G1, G2). This is the
    /// one encoding of `control.profile` ([`Self::profile`]).
    pub rate_feedback: Option<DiscreteSs>,
    /// The supervisor's thresholds.
    pub supervisor: SupervisorParams,
    /// The largest stable K_pf per f_d; [`KpfLimits::none`] until
    /// [`with_kpf_limits`](Self::with_kpf_limits) sets it.
    pub kpf_limits: KpfLimits,
    /// The identification experiment (`[identify]`); `None`: `identify`
    /// is refused.
    pub identify: Option<flexlink_model::identify::Plan>,
}

impl ControllerParams {
    /// Builds the parameters from a configuration and its gains (the
    /// paper's G1, G2, and for `control.profile = "flexlink"` the flexlink
    /// gains, which that profile requires), with structural control on at
    /// start-up if `structural`. Checks the whole configuration and the
    /// gains (m×m, symmetric, PSD) again, so it is safe on a hand-edited
    /// `Config`.
    pub fn from_config(
        config: &Config,
        gains: &Gains,
        flexlink: Option<&FlexlinkGains>,
        structural: bool,
    ) -> Result<Self, ParamsError> {
        config.validate()?;
        let m = config.channels();
        validate_gains(gains, m)?;
        let pad = |g: &flexlink_model::config::SquareGain, key: &str| {
            padded_gain(g.matrix()).ok_or_else(|| {
                ParamsError::Config(ConfigErrors(vec![
                    flexlink_model::config::ConfigError::Invalid {
                        key: key.into(),
                        value: format!("{g:?}"),
                        rule: format!("must be {m}x{m} and finite"),
                    },
                ]))
            })
        };
        let c = &config.control;
        let lever = config.hub.radius + config.beam.length;
        let period = config.period();
        let rate_feedback = match (c.profile, flexlink) {
            (Profile::Paper, _) => None,
            (Profile::Flexlink, None) => return Err(ParamsError::MissingFlexlinkGains),
            (Profile::Flexlink, Some(g)) => {
                flexlink_model::config::validate_flexlink_gains(g, m)?;
                let law = RateFeedbackDesign::from_gains(g).map_err(ParamsError::RateFeedback)?;
                Some(law.discretise(period).map_err(ParamsError::RateFeedback)?)
            }
        };
        Ok(Self {
            channels: m,
            period,
            lever,
            approach: ApproachLaw {
                ramp: TipSpeedRamp {
                    speed: config.scenario.tip_speed,
                    time_constant: config.scenario.ramp_time_constant,
                },
                lever,
                kp: c.approach.kp,
                kd: c.approach.kd,
            },
            force: ForceLaw {
                lever,
                kpf: c.force.kpf,
            },
            limits: Limits {
                torque: c.limits.torque,
                voltage: c.limits.voltage,
            },
            g1: pad(&gains.g1, "gains.g1")?,
            g2: pad(&gains.g2, "gains.g2")?,
            differentiator: Coefficients::design(
                c.piezo.derivative_cutoff_hz,
                period,
                Discretisation::default(),
            )
            .map_err(ParamsError::Differentiator)?,
            structural,
            rate_feedback,
            supervisor: SupervisorParams::from_config(config),
            kpf_limits: KpfLimits::none(),
            identify: Some(
                flexlink_model::identify::Plan::new(&config.identify, c.rate_hz, m).map_err(
                    |e| {
                        ParamsError::Config(ConfigErrors(vec![
                            flexlink_model::config::ConfigError::from(e),
                        ]))
                    },
                )?,
            ),
        })
    }

    /// Which controller runs (`control.profile`): the flexlink profile if
    /// it has the rate-feedback law.
    pub fn profile(&self) -> Profile {
        match self.rate_feedback {
            Some(_) => Profile::Flexlink,
            None => Profile::Paper,
        }
    }

    /// Sets the K_pf stability table, refusing it if the start-up K_pf is
    /// not below the limit at the start-up f_d (K_pf = 0, feed-forward
    /// only, needs no limit).
    pub fn with_kpf_limits(mut self, limits: KpfLimits) -> Result<Self, ParamsError> {
        let (kpf, f_d) = (self.force.kpf, self.supervisor.desired_force);
        if kpf > 0.0 {
            match limits.at(f_d) {
                Some(l) if kpf < l => {}
                limit => {
                    return Err(ParamsError::Kpf {
                        value: kpf,
                        limit,
                        desired_force: f_d,
                    });
                }
            }
        }
        self.kpf_limits = limits;
        Ok(self)
    }
}

/// A live parameter change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamUpdate {
    /// f_d [N].
    DesiredForce(f64),
    /// K_pf [-].
    Kpf(f64),
    /// Structural (piezo) control on or off.
    Structural(bool),
}

impl ParamUpdate {
    /// The update for a wire [`param`] id and value (structural: 0 or 1).
    pub fn from_wire(id: u32, value: f64) -> Result<Self, Refusal> {
        match id {
            param::FORCE_DESIRED => Ok(Self::DesiredForce(value)),
            param::KPF => Ok(Self::Kpf(value)),
            param::STRUCTURAL if value == 0.0 => Ok(Self::Structural(false)),
            param::STRUCTURAL if value == 1.0 => Ok(Self::Structural(true)),
            param::STRUCTURAL => Err(Refusal::Invalid {
                key: "control.piezo.enabled",
                value,
                rule: "must be 0 (off) or 1 (on)",
            }),
            other => Err(Refusal::UnknownParam { param: other }),
        }
    }
}

/// Why a request was refused; nothing changed. `Copy`, so the loop can
/// pass it to a non-RT thread to be formatted. Values print compactly
/// ([`Compact`]) so a reason fits the 160-byte operator reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Refusal {
    /// A mode request was refused by the supervisor.
    Operator(OperatorRefusal),
    /// The request kind is not an operator request (START, STOP, RESET).
    UnknownRequest {
        /// The kind received.
        kind: u32,
    },
    /// The parameter id is unknown.
    UnknownParam {
        /// The id received.
        param: u32,
    },
    /// A `SET` carried no parameter, or more than
    /// [`crate::protocol::MAX_SET_PARAMS`].
    ParamCount {
        /// The count received.
        count: u32,
    },
    /// A `SET` named the same parameter twice.
    Duplicate {
        /// The config key of the parameter.
        key: &'static str,
    },
    /// The value broke a rule.
    Invalid {
        /// The config key of the parameter.
        key: &'static str,
        /// The value received.
        value: f64,
        /// The rule.
        rule: &'static str,
    },
    /// f_d outside (contact_threshold, force_limit).
    OutOfRange {
        /// The config key of the parameter.
        key: &'static str,
        /// The value received.
        value: f64,
        /// Exclusive lower bound.
        above: f64,
        /// Exclusive upper bound.
        below: f64,
    },
    /// K_pf at or above the stability limit at the f_d it would run with.
    UnstableKpf {
        /// The K_pf that would run [-].
        kpf: f64,
        /// The largest stable K_pf there [-].
        limit: f64,
        /// The f_d it would run with [N].
        desired_force: f64,
    },
    /// No stability limit is known at this f_d.
    NoStabilityLimit {
        /// The K_pf that would run [-].
        kpf: f64,
        /// The f_d it would run with [N].
        desired_force: f64,
    },
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Operator(e) => write!(f, "{e}"),
            Self::UnknownRequest { kind } => {
                write!(
                    f,
                    "request kind {kind}: expected start (1), stop (2), reset (3) or identify (6)"
                )
            }
            Self::UnknownParam { param } => write!(
                f,
                "parameter {param}: expected force_desired (1), kpf (2) or structural (3)"
            ),
            Self::ParamCount { count } => write!(
                f,
                "set with {count} parameters: expected 1..={}",
                crate::protocol::MAX_SET_PARAMS
            ),
            Self::Duplicate { key } => write!(f, "{key} given twice: expected each key once"),
            Self::Invalid { key, value, rule } => write!(f, "{key} = {}: {rule}", Compact(*value)),
            Self::OutOfRange {
                key,
                value,
                above,
                below,
            } => write!(
                f,
                "{key} = {}: must be > {} and < {}",
                Compact(*value),
                Compact(*above),
                Compact(*below)
            ),
            Self::UnstableKpf {
                kpf,
                limit,
                desired_force,
            } => write!(
                f,
                "control.force.kpf = {}: the force loop would be unstable; must be < {} \
                 at control.force.desired = {} N",
                Compact(*kpf),
                Compact4(*limit),
                Compact(*desired_force)
            ),
            Self::NoStabilityLimit { kpf, desired_force } => write!(
                f,
                "control.force.kpf = {}: no stability limit known at control.force.desired = \
                 {} N; refused",
                Compact(*kpf),
                Compact(*desired_force)
            ),
        }
    }
}

impl std::error::Error for Refusal {}

/// The live parameters in effect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveParams {
    /// f_d [N].
    pub desired_force: f64,
    /// K_pf [-].
    pub kpf: f64,
    /// Structural control on.
    pub structural: bool,
}

/// Counters since construction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Calls to `step`.
    pub cycles: u64,
    /// Cycles in which any output was clamped.
    pub saturation_cycles: u64,
    /// Cycles in which the torque was clamped.
    pub torque_saturation_cycles: u64,
    /// Cycles in which any voltage was clamped.
    pub voltage_saturation_cycles: u64,
    /// Measurements rejected (invalid or out of sequence).
    pub rejections: u64,
    /// Events dropped for lack of buffer room.
    pub dropped_events: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Staged {
    desired_force: Option<f64>,
    kpf: Option<f64>,
    structural: Option<bool>,
}

/// The structural law of a profile, the one the controller runs.
// The variants differ in size (the rate feedback's state space is larger
// than Eq. 10's); the controller holds one law for its life and never moves
// it in the loop, and a Box would put a pointer chase into every cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum StructuralLaw {
    /// The paper profile: collocated piezo damping, Eq. 10.
    Eq10(PiezoDamping),
    /// The flexlink profile: rate feedback from every sensor to every
    /// actuator.
    RateFeedback(RateFeedback),
}

impl StructuralLaw {
    /// Clears the law's state (an operator `reset`).
    fn reset(&mut self) {
        match self {
            Self::Eq10(piezo) => piezo.reset(),
            Self::RateFeedback(rf) => rf.reset(),
        }
    }
}

/// The controller state machine and laws.
#[derive(Debug, Clone)]
pub struct Controller {
    params: ControllerParams,
    /// Structural control on (a live parameter; f_d is the supervisor's,
    /// K_pf the force law's).
    structural: bool,
    staged: Staged,
    supervisor: Supervisor,
    force: ForceLaw,
    /// The structural law of the profile.
    law: StructuralLaw,
    seq: u64,
    prev_mode: Mode,
    /// (t₀ [s], θ₀ [rad], v₀ [m/s]) of the current approach: its start
    /// time, angle and tip speed (0 from rest; a lost contact resumes at
    /// the hub's speed, capped to the ramp's v_max).
    approach_origin: Option<(f64, f64, f64)>,
    prime_piezo: bool,
    /// The angle the identification holds the hub at [rad].
    hold_theta: f64,
    /// This cycle's excitation (a field, so `step` needs no stack copy).
    excitation: flexlink_model::identify::Excitation,
    events: Events,
    pending: Events,
    counters: Counters,
}

impl Controller {
    /// A controller in Idle.
    pub fn new(params: ControllerParams) -> Self {
        Self {
            structural: params.structural,
            staged: Staged::default(),
            // The supervisor runs the experiment this controller has.
            supervisor: Supervisor::new(SupervisorParams {
                identify_total: params
                    .identify
                    .as_ref()
                    .map_or(0, flexlink_model::identify::Plan::total_cycles),
                ..params.supervisor
            }),
            force: params.force,
            law: match params.rate_feedback {
                None => StructuralLaw::Eq10(PiezoDamping::new(
                    params.g1,
                    params.g2,
                    params.differentiator,
                )),
                Some(ss) => StructuralLaw::RateFeedback(RateFeedback::new(ss)),
            },
            seq: 0,
            prev_mode: Mode::Idle,
            approach_origin: None,
            prime_piezo: true,
            hold_theta: 0.0,
            excitation: flexlink_model::identify::Excitation::default(),
            events: Events::new(),
            pending: Events::new(),
            counters: Counters::default(),
            params,
        }
    }

    /// The fixed parameters.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// The live parameters in effect (staged changes not yet included).
    pub fn live(&self) -> LiveParams {
        LiveParams {
            desired_force: self.supervisor.desired_force(),
            kpf: self.force.kpf,
            structural: self.structural,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.supervisor.mode()
    }

    /// The latched [`crate::protocol::fault`] bits.
    pub fn faults(&self) -> u32 {
        self.supervisor.faults()
    }

    /// The fault bit that latched first, 0 if none.
    pub fn first_fault(&self) -> u32 {
        self.supervisor.first_fault()
    }

    /// The supervisor, read-only (tare, contact threshold, health).
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// The counters.
    pub fn counters(&self) -> Counters {
        Counters {
            rejections: self.supervisor.rejections(),
            dropped_events: self.events.dropped() + self.pending.dropped(),
            ..self.counters
        }
    }

    /// What happened in the last `step`, including operator requests made
    /// between it and the step before. Forward these to the logger.
    pub fn events(&self) -> &[Event] {
        self.events.as_slice()
    }

    /// Validates one live change and parks it for the start of the next
    /// `step`; [`Self::stage_all`] of one update.
    pub fn stage(&mut self, update: ParamUpdate) -> Result<(), Refusal> {
        self.stage_all(&[update])
    }

    /// Validates a set of live changes as a whole and parks all of them for
    /// the start of the next `step`, or refuses them all and parks nothing
    /// (the first broken rule is the reason). Each parameter may appear
    /// once. The K_pf stability limit is checked for the pair (K_pf, f_d)
    /// that would run, so `f_d=3 kpf=0.3` is judged together. A later
    /// stage of a parameter, before the next step, replaces it.
    pub fn stage_all(&mut self, updates: &[ParamUpdate]) -> Result<(), Refusal> {
        let mut next = Staged::default();
        for &update in updates {
            match update {
                ParamUpdate::DesiredForce(f) => {
                    if next.desired_force.is_some() {
                        return Err(Refusal::Duplicate {
                            key: "control.force.desired",
                        });
                    }
                    let p = &self.params.supervisor;
                    if !f.is_finite() {
                        return Err(Refusal::Invalid {
                            key: "control.force.desired",
                            value: f,
                            rule: "must be finite",
                        });
                    }
                    if !(f > p.tare.floor && f < p.force_limit) {
                        return Err(Refusal::OutOfRange {
                            key: "control.force.desired",
                            value: f,
                            above: p.tare.floor,
                            below: p.force_limit,
                        });
                    }
                    next.desired_force = Some(f);
                }
                ParamUpdate::Kpf(k) => {
                    if next.kpf.is_some() {
                        return Err(Refusal::Duplicate {
                            key: "control.force.kpf",
                        });
                    }
                    if !(k.is_finite() && k >= 0.0) {
                        return Err(Refusal::Invalid {
                            key: "control.force.kpf",
                            value: k,
                            rule: "must be finite and >= 0",
                        });
                    }
                    next.kpf = Some(k);
                }
                ParamUpdate::Structural(on) => {
                    if next.structural.is_some() {
                        return Err(Refusal::Duplicate {
                            key: "control.piezo.enabled",
                        });
                    }
                    next.structural = Some(on);
                }
            }
        }
        // The pair that would run after this and everything parked before.
        let f_d = next
            .desired_force
            .or(self.staged.desired_force)
            .unwrap_or(self.supervisor.desired_force());
        let kpf = next.kpf.or(self.staged.kpf).unwrap_or(self.force.kpf);
        if next.desired_force.is_some() || next.kpf.is_some() {
            self.check_stable(kpf, f_d)?;
        }
        let s = &mut self.staged;
        s.desired_force = next.desired_force.or(s.desired_force);
        s.kpf = next.kpf.or(s.kpf);
        s.structural = next.structural.or(s.structural);
        Ok(())
    }

    fn check_stable(&self, kpf: f64, f_d: f64) -> Result<(), Refusal> {
        if kpf == 0.0 {
            return Ok(());
        }
        match self.params.kpf_limits.at(f_d) {
            None => Err(Refusal::NoStabilityLimit {
                kpf,
                desired_force: f_d,
            }),
            Some(limit) if kpf >= limit => Err(Refusal::UnstableKpf {
                kpf,
                limit,
                desired_force: f_d,
            }),
            Some(_) => Ok(()),
        }
    }

    /// Applies an operator request ([`crate::protocol::request_kind`]
    /// START, STOP or RESET) now; its mode change is reported in the next
    /// step's [`events`](Self::events).
    pub fn operator(&mut self, request_kind: u32) -> Result<(), Refusal> {
        let op = Operator::from_wire(request_kind)
            .ok_or(Refusal::UnknownRequest { kind: request_kind })?;
        self.supervisor
            .operator(op, &mut self.pending)
            .map_err(Refusal::Operator)?;
        if op == Operator::Reset {
            self.law.reset();
            self.approach_origin = None;
        }
        Ok(())
    }

    fn apply_staged(&mut self) {
        let s = core::mem::take(&mut self.staged);
        if let Some(f) = s.desired_force {
            self.supervisor.set_desired_force(f);
        }
        if let Some(k) = s.kpf {
            self.force.kpf = k;
        }
        if let Some(on) = s.structural {
            if on && !self.structural {
                self.prime_piezo = true;
            }
            self.structural = on;
        }
    }

    /// One control cycle at controller time `now_s` [s], with the
    /// measurement that arrived since the last cycle (`None` if nothing
    /// did). Returns the command to publish, every field filled: `seq`
    /// increments by one per call, `measurement_seq` is the last accepted
    /// measurement's, and outside Approach/Contact/Regulate the outputs are
    /// safe (`enable = 0`, zero torque, zero voltages). `stamp_ns` is
    /// `now_s` in ns; the loop may overwrite it with its own clock.
    pub fn step(&mut self, fresh: Option<&Measurement>, now_s: f64) -> Command {
        self.events.clear();
        for e in self.pending.as_slice() {
            self.events.push(*e);
        }
        self.pending.clear();
        self.apply_staged();
        self.counters.cycles += 1;
        self.seq += 1;
        let seq = self.seq;

        let obs = self.supervisor.observe(fresh, now_s, &mut self.events);
        let mut mode = obs.mode;
        let mut torque = 0.0;
        let mut v_pa = ChannelVector::zeros();
        if mode.is_active() {
            let entering = !self.prev_mode.is_active();
            // An active mode always has an accepted sample; without one the
            // outputs stay zero and check_request still decides.
            if let Some(s) = obs.sample
                && mode == Mode::Identify
            {
                if self.prev_mode != Mode::Identify {
                    self.hold_theta = s.theta;
                }
                let a = &self.params.approach;
                torque = a.kp * (self.hold_theta - s.theta) - a.kd * s.theta_dot;
                if let Some(plan) = &self.params.identify {
                    plan.excitation(self.supervisor.identify_cycle(), &mut self.excitation);
                    torque += self.excitation.torque;
                    for i in 0..self.params.channels {
                        v_pa[i] = self.excitation.v_pa[i];
                    }
                }
            } else if let Some(s) = obs.sample {
                if mode == Mode::Approach
                    && (self.prev_mode != Mode::Approach || self.approach_origin.is_none())
                {
                    // From rest, or resumed after a lost contact at the
                    // hub's speed, never faster than the ramp's v_max.
                    let v0 = if self.prev_mode.is_active() {
                        let a = &self.params.approach;
                        (s.theta_dot * a.lever).clamp(0.0, a.ramp.speed)
                    } else {
                        0.0
                    };
                    self.approach_origin = Some((now_s, s.theta, v0));
                }
                torque = match mode {
                    Mode::Approach => {
                        let (t0, theta0, v0) =
                            self.approach_origin.unwrap_or((now_s, s.theta, 0.0));
                        self.params.approach.torque_from(
                            now_s - t0,
                            theta0,
                            v0,
                            s.theta,
                            s.theta_dot,
                        )
                    }
                    _ => self.force.torque(s.force, self.supervisor.desired_force()),
                };
                if self.structural {
                    let prime = entering || self.prime_piezo;
                    self.prime_piezo = false;
                    match &mut self.law {
                        // Paper profile: Eq. 10.
                        StructuralLaw::Eq10(piezo) => {
                            if prime {
                                piezo.prime(&s.v_ps);
                            }
                            v_pa = piezo.step(&s.v_ps);
                        }
                        // Flexlink profile: the rate feedback runs in every
                        // active mode; its torque correction joins Eq. 9 in
                        // contact only (the approach keeps its PD).
                        StructuralLaw::RateFeedback(rf) => {
                            let y = law_input(&s, self.params.channels);
                            if prime {
                                rf.prime(&y);
                            }
                            let u = rf.step(&y);
                            if mode != Mode::Approach {
                                // The torque row's request stays within
                                // the drive: a fast impact's ḟ would ask
                                // for ten times the drive's range (and trip
                                // torque_fault), of which only ±limit can
                                // act. The row is a static gain on its
                                // filtered rates, so clipping its output
                                // winds nothing up.
                                let limit = self.params.limits.torque;
                                torque += u[0].clamp(-limit, limit);
                            }
                            for i in 0..self.params.channels {
                                v_pa[i] = u[1 + i];
                            }
                        }
                    }
                }
            }
            mode = self
                .supervisor
                .check_request(torque, &v_pa, seq, &mut self.events);
        }

        let mut out = None;
        if mode.is_active() {
            let (limits, m) = (&self.params.limits, self.params.channels);
            let o = match self.law {
                // Identify: each output clamped on its own, so a plate's
                // excitation is never scaled by another's.
                _ if mode == Mode::Identify => limits.apply(torque, &v_pa, m),
                StructuralLaw::Eq10(_) => limits.apply(torque, &v_pa, m),
                // The multivariable law keeps the direction of its piezo
                // vector (README, "A direction-preserving clamp").
                StructuralLaw::RateFeedback(_) => limits.apply_direction(torque, &v_pa, m),
            };
            let v_sq = o.v_pa.iter().map(|v| v * v).sum();
            let (m, degrade) = self.supervisor.outputs(
                o.report.any(),
                v_sq,
                self.structural && mode != Mode::Identify,
                &mut self.events,
            );
            mode = m;
            if degrade == Some(Degrade::StructuralOff) {
                // Eq. 9 alone from the next cycle (the supervisor logged
                // why); an operator `set structural=on` brings it back.
                self.structural = false;
            }
            out = Some(o);
        }

        let mut cmd = Command {
            seq,
            stamp_ns: if now_s.is_finite() && now_s > 0.0 {
                (now_s * 1e9) as u64
            } else {
                0
            },
            measurement_seq: obs.sample.map_or(0, |s| s.seq),
            torque: 0.0,
            v_pa: [0.0; MAX_CHANNELS],
            channels: self.params.channels as u32,
            enable: 0,
            mode: mode.wire(),
            faults: self.supervisor.faults(),
        };
        if let Some(out) = out.filter(|_| mode.is_active()) {
            if out.report.any() {
                self.counters.saturation_cycles += 1;
            }
            if out.report.torque {
                self.counters.torque_saturation_cycles += 1;
            }
            if out.report.voltage_mask != 0 {
                self.counters.voltage_saturation_cycles += 1;
            }
            cmd.torque = out.torque;
            cmd.v_pa.copy_from_slice(out.v_pa.as_slice());
            cmd.enable = 1;
        }
        self.supervisor.sent(&cmd);
        self.prev_mode = mode;
        cmd
    }
}

/// The rate-feedback input y = [θ, θ̇, f, v_ps,1…m] of a sample.
#[inline]
fn law_input(s: &crate::supervisor::Sample, channels: usize) -> LawInput {
    let mut y = LawInput::zeros();
    y[Y_THETA] = s.theta;
    y[Y_THETA_DOT] = s.theta_dot;
    y[Y_FORCE] = s.force;
    for i in 0..channels.min(crate::protocol::MAX_CHANNELS) {
        y[Y_VPS + i] = s.v_ps[i];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{fault, mode, plant_status, request_kind};
    use crate::supervisor::Cause;
    use flexlink_model::config::{SquareGain, parse_toml};

    const T: f64 = 1e-4;

    fn gains(g1: f64, g2: f64) -> Gains {
        Gains {
            source: "test".into(),
            g1: SquareGain::diagonal(4, g1),
            g2: SquareGain::diagonal(4, g2),
        }
    }

    /// Default config, G1 = I, G2 = 1e-3·I, a flat K_pf limit of 0.4 from
    /// 0.05 N to 60 N, autostart as given.
    fn controller_with(autostart: bool, edit: impl Fn(&mut Config)) -> Controller {
        let mut cfg = Config::embedded_default().unwrap();
        cfg.control.profile = Profile::Paper;
        cfg.supervisor.autostart = autostart;
        // A one-sample tare: these cases are about the laws, computed by
        // hand from the first samples (the tare has tests of its own).
        cfg.control.force.tare_seconds = cfg.period();
        edit(&mut cfg);
        let p = ControllerParams::from_config(&cfg, &gains(1.0, 1e-3), None, true)
            .unwrap()
            .with_kpf_limits(KpfLimits::from_points(&[(0.05, 0.4), (60.0, 0.4)]).unwrap())
            .unwrap();
        Controller::new(p)
    }

    fn controller() -> Controller {
        controller_with(true, |_| {})
    }

    fn meas(k: u64, theta: f64, theta_dot: f64, force: f64, v: [f64; 4]) -> Measurement {
        Measurement {
            seq: k,
            stamp_ns: k * 100_000,
            command_seq: k - 1,
            theta,
            theta_dot,
            force,
            v_ps: [v[0], v[1], v[2], v[3], 0.0, 0.0, 0.0, 0.0],
            channels: 4,
            ..Default::default()
        }
    }

    const V: [f64; 4] = [1.0, 2.0, -1.0, 0.5];

    fn assert_safe(c: &Command) {
        assert_eq!(c.enable, 0);
        assert_eq!(c.torque, 0.0);
        assert!(c.v_pa.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn params_from_default_config() {
        let mut cfg = Config::embedded_default().unwrap();
        cfg.control.profile = Profile::Paper;
        let g: Gains = parse_toml(flexlink_model::config::DEFAULT_GAINS_TOML).unwrap();
        let p = ControllerParams::from_config(&cfg, &g, None, false).unwrap();
        assert_eq!(p.lever, 0.5);
        assert_eq!(p.period, 1e-4);
        assert_eq!(p.channels, 4);
        assert_eq!(p.approach.kp, 20.0);
        assert_eq!(p.force.kpf, 0.2);
        assert_eq!(p.limits.voltage, 200.0);
        assert!(!p.structural);
        // The default K_pf 0.2 needs a limit above it.
        let e = p
            .clone()
            .with_kpf_limits(KpfLimits::from_points(&[(1.0, 0.15), (3.0, 0.15)]).unwrap())
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "control.force.kpf = 0.2: must be < 0.15, the largest stable K_pf at \
             control.force.desired = 2 N"
        );
        assert!(p.clone().with_kpf_limits(KpfLimits::none()).is_err());
        // Gains of the wrong size are refused by key.
        let e = ControllerParams::from_config(&cfg, &gains(1.0, 1.0), None, true);
        assert!(e.is_ok());
        let bad = Gains {
            g1: SquareGain::diagonal(1, 1.0),
            ..gains(1.0, 1.0)
        };
        let e = ControllerParams::from_config(&cfg, &bad, None, true).unwrap_err();
        assert!(e.to_string().starts_with("gains.g1"), "{e}");
    }

    #[test]
    fn idle_outputs_are_safe() {
        let mut c = controller_with(false, |_| {});
        let cmd = c.step(None, 0.0);
        assert_safe(&cmd);
        assert_eq!((cmd.seq, cmd.mode, cmd.measurement_seq), (1, mode::IDLE, 0));
        let cmd = c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), T);
        assert_safe(&cmd);
        assert_eq!((cmd.seq, cmd.measurement_seq, cmd.channels), (2, 1, 4));
    }

    #[test]
    fn approach_command_by_hand() {
        let mut c = controller();
        // First cycle: autostart; origin θ₀ = 0 at t₀ = 0, t = 0:
        // τ = K_p·0 + K_d·(0 − 0.1) = −0.28 N·m. v_ps is held after priming,
        // so v̇ = 0 and v_pa = −G1·v_ps = [−1, −2, 1, −0.5] V.
        let cmd = c.step(Some(&meas(1, 0.0, 0.1, 0.0, V)), 0.0);
        assert_eq!((cmd.mode, cmd.enable, cmd.faults), (mode::APPROACH, 1, 0));
        assert!((cmd.torque + 0.28).abs() < 1e-15);
        assert_eq!(&cmd.v_pa[..4], &[-1.0, -2.0, 1.0, -0.5]);
        assert!(cmd.v_pa[4..].iter().all(|&v| v == 0.0));
        assert_eq!(
            c.events()[0],
            Event::ModeChanged {
                from: Mode::Idle,
                to: Mode::Approach,
                cause: Cause::Autostart
            }
        );
        assert!(
            matches!(c.events()[1], Event::TareFinished { tare, .. } if tare.offset == 0.0),
            "the one-sample tare: {:?}",
            c.events()
        );
        // t = 0.1 s (law test): θ_ref = 0.00735758882342885, θ̇_ref =
        // 0.126424111765712; θ = 0.005, θ̇ = 0.1 → τ = 0.121139289412569.
        let cmd = c.step(Some(&meas(2, 0.005, 0.1, 0.0, V)), 0.1);
        assert!(
            (cmd.torque - 0.121_139_289_412_569).abs() < 1e-14,
            "{}",
            cmd.torque
        );
        assert_eq!(&cmd.v_pa[..4], &[-1.0, -2.0, 1.0, -0.5]);
        assert_eq!((cmd.seq, cmd.measurement_seq), (2, 2));
        assert!(c.events().is_empty());
    }

    #[test]
    fn contact_and_regulate_commands_by_hand() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        // f = 1.5 N > 0.05: Contact in this cycle, Eq. 9:
        // τ = 0.5·[0.2·(2 − 1.5) + 2] = 1.05 N·m.
        let cmd = c.step(Some(&meas(2, 0.1, 0.0, 1.5, V)), T);
        assert_eq!(cmd.mode, mode::CONTACT);
        assert!((cmd.torque - 1.05).abs() < 1e-15);
        assert_eq!(&cmd.v_pa[..4], &[-1.0, -2.0, 1.0, -0.5]);
        // f = 2.05 N (in band ±0.1) held for 50 ms at 10 kHz: Regulate at
        // the 501st in-band sample (t − t_in = 500·T = 0.05 s);
        // τ = 0.5·[0.2·(−0.05) + 2] = 0.995 N·m.
        // (The expected k is computed with the supervisor's own float
        // arithmetic, t_k − t_0 ≥ 0.05, to be exact about rounding.)
        let t = |k: u64| 2.0 * T + k as f64 * T;
        let expect = (0..600u64).find(|&k| t(k) - t(0) >= 0.05).unwrap();
        assert!((500..=501).contains(&expect));
        let mut last = Command::default();
        for k in 0..=expect {
            last = c.step(Some(&meas(3 + k, 0.1, 0.0, 2.05, V)), t(k));
            assert_eq!(last.mode == mode::REGULATE, k == expect, "{k}");
        }
        assert!((last.torque - 0.995).abs() < 1e-15);
        assert_eq!(last.enable, 1);
    }

    #[test]
    fn piezo_derivative_by_hand() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        // v_ps[0]: 1 → 1.001 V. v̇ = b₀·0.001 (b₀ = (1 − p)/T = 7191.90 s⁻¹),
        // v_pa[0] = −1.001 − 1e-3·b₀·0.001 = −1.001 − 7.1919e-3 V.
        let b0 = c.params().differentiator.b0;
        let cmd = c.step(Some(&meas(2, 0.0, 0.0, 0.0, [1.001, 2.0, -1.0, 0.5])), T);
        assert!((cmd.v_pa[0] - (-1.001 - 1e-6 * b0)).abs() < 1e-12);
        assert!((b0 - 7191.90).abs() < 0.01, "{b0}");
        assert_eq!(cmd.v_pa[1], -2.0);
        // Structural off (staged): zero voltages from the next step on.
        c.stage(ParamUpdate::Structural(false)).unwrap();
        assert!(c.live().structural, "not before the next step");
        let cmd = c.step(Some(&meas(3, 0.0, 0.0, 0.0, V)), 2.0 * T);
        assert!(cmd.v_pa.iter().all(|&v| v == 0.0));
        assert_eq!(cmd.enable, 1);
        // On again: primed, no spike though v_ps changed meanwhile.
        c.stage(ParamUpdate::Structural(true)).unwrap();
        let cmd = c.step(
            Some(&meas(4, 0.0, 0.0, 0.0, [3.0, 2.0, -1.0, 0.5])),
            3.0 * T,
        );
        assert_eq!(&cmd.v_pa[..4], &[-3.0, -2.0, 1.0, -0.5]);
    }

    #[test]
    fn saturation_is_counted() {
        let mut c = controller();
        // v_ps = 300 V on channel 0 (within vps_range 1000): −300 → −200.
        let cmd = c.step(Some(&meas(1, 0.0, 0.0, 0.0, [300.0, 0.0, 0.0, 0.0])), 0.0);
        assert_eq!(cmd.v_pa[0], -200.0);
        assert_eq!(cmd.mode, mode::APPROACH);
        // θ = −0.3 rad behind the reference: τ = 20·0.3 = 6 → 5 N·m.
        let cmd = c.step(Some(&meas(2, -0.3, 0.0, 0.0, [300.0, 0.0, 0.0, 0.0])), 0.0);
        assert_eq!(cmd.torque, 5.0);
        let n = c.counters();
        assert_eq!(
            (
                n.saturation_cycles,
                n.torque_saturation_cycles,
                n.voltage_saturation_cycles
            ),
            (2, 1, 2)
        );
        assert_eq!(n.cycles, 2);
    }

    #[test]
    fn faults_give_safe_outputs() {
        // Force over the limit.
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        let cmd = c.step(Some(&meas(2, 0.0, 0.0, 70.0, V)), T);
        assert_safe(&cmd);
        assert_eq!((cmd.mode, cmd.faults), (mode::FAULT, fault::FORCE_LIMIT));
        // Stays safe with good data.
        let cmd = c.step(Some(&meas(3, 0.0, 0.0, 0.0, V)), 2.0 * T);
        assert_safe(&cmd);
        assert_eq!(cmd.faults, fault::FORCE_LIMIT);
        // Torque request over torque_fault (50 N·m): θ = −3 rad →
        // τ = 20·3 = 60 N·m before saturation → TORQUE_LIMIT, safe output.
        let mut c = controller();
        let cmd = c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        assert_eq!(cmd.enable, 1);
        let cmd = c.step(Some(&meas(2, -3.0, 0.0, 0.0, V)), T);
        assert_safe(&cmd);
        assert_eq!(cmd.faults, fault::TORQUE_LIMIT);
        // Voltage request over voltage_fault (here 500 V): v_ps = 600.
        let mut c = controller_with(true, |cfg| cfg.supervisor.voltage_fault = 500.0);
        let cmd = c.step(Some(&meas(1, 0.0, 0.0, 0.0, [600.0, 0.0, 0.0, 0.0])), 0.0);
        assert_safe(&cmd);
        assert_eq!(cmd.faults, fault::VOLTAGE_LIMIT);
        assert_eq!(c.first_fault(), fault::VOLTAGE_LIMIT);
    }

    #[test]
    fn nan_measurement_never_reaches_the_command() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        let good = c.step(Some(&meas(2, 0.0, 0.0, 1.0, V)), T);
        assert_eq!(good.mode, mode::CONTACT);
        let mut m = meas(3, f64::NAN, f64::NAN, f64::NAN, [f64::NAN; 4]);
        m.v_ps = [f64::NAN; MAX_CHANNELS];
        let cmd = c.step(Some(&m), 2.0 * T);
        // Rejected: the held sample (seq 2) drives the same Eq. 9 torque.
        assert_eq!(cmd.measurement_seq, 2);
        assert_eq!(cmd.torque, good.torque);
        assert!(cmd.v_pa.iter().all(|v| v.is_finite()));
        assert_eq!(c.counters().rejections, 1);
        // Two more: INVALID_MEASUREMENT (and STALE) latch, outputs safe.
        for k in 0..2 {
            m.seq = 4 + k;
            m.stamp_ns = m.seq * 100_000;
            let cmd = c.step(Some(&m), (3 + k) as f64 * T);
            assert!(cmd.torque.is_finite());
        }
        assert_eq!(c.mode(), Mode::Fault);
        assert_eq!(c.first_fault(), fault::INVALID_MEASUREMENT);
    }

    #[test]
    fn nan_time_is_a_fault_not_a_nan_command() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        let cmd = c.step(Some(&meas(2, 0.0, 0.0, 0.0, V)), f64::NAN);
        assert_safe(&cmd);
        assert_eq!(cmd.faults, fault::NON_FINITE_OUTPUT);
        assert_eq!(cmd.stamp_ns, 0);
    }

    #[test]
    fn watchdog_and_stale_latch() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        let mut m = meas(2, 0.0, 0.0, 0.0, V);
        m.status = plant_status::WATCHDOG_TRIPPED;
        m.command_seq = 1;
        let cmd = c.step(Some(&m), T);
        assert_safe(&cmd);
        assert_eq!(cmd.faults, fault::PLANT_WATCHDOG);
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        assert_eq!(c.step(None, T).enable, 1);
        assert_eq!(c.step(None, 2.0 * T).enable, 1);
        let cmd = c.step(None, 3.0 * T);
        assert_safe(&cmd);
        assert_eq!(cmd.faults, fault::STALE_MEASUREMENT);
    }

    #[test]
    fn operator_cycle() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        assert_eq!(
            c.operator(request_kind::START),
            Err(Refusal::Operator(OperatorRefusal::WrongMode {
                request: Operator::Start,
                mode: Mode::Approach
            }))
        );
        assert_eq!(
            c.operator(request_kind::SET),
            Err(Refusal::UnknownRequest {
                kind: request_kind::SET
            })
        );
        c.operator(request_kind::STOP).unwrap();
        let cmd = c.step(Some(&meas(2, 0.2, 0.0, 0.0, V)), 1.0);
        assert_safe(&cmd);
        assert_eq!(cmd.mode, mode::STOPPED);
        assert!(matches!(
            c.events(),
            [Event::ModeChanged {
                to: Mode::Stopped,
                ..
            }]
        ));
        // Restart from the pose reached: θ₀ = 0.2, t₀ = 1.5; at t₀ the
        // torque is only −K_d·θ̇ = −2.8·0.05 = −0.14 N·m.
        c.operator(request_kind::START).unwrap();
        let cmd = c.step(Some(&meas(3, 0.2, 0.05, 0.0, V)), 1.5);
        assert_eq!(cmd.mode, mode::APPROACH);
        assert!((cmd.torque + 0.14).abs() < 1e-15, "{}", cmd.torque);
        c.operator(request_kind::STOP).unwrap();
        c.operator(request_kind::RESET).unwrap();
        assert_eq!(c.mode(), Mode::Idle);
        let cmd = c.step(Some(&meas(4, 0.2, 0.0, 0.0, V)), 2.0);
        assert_safe(&cmd);
        assert_eq!(c.events().len(), 2);
    }

    #[test]
    fn staged_parameters_apply_at_the_next_step() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        c.step(Some(&meas(2, 0.0, 0.0, 1.0, V)), T);
        assert_eq!(c.mode(), Mode::Contact);
        // f_d = 3, K_pf = 0.3 staged: τ = 0.5·[0.3·(3 − 1) + 3] = 1.8 N·m.
        c.stage(ParamUpdate::DesiredForce(3.0)).unwrap();
        c.stage(ParamUpdate::Kpf(0.3)).unwrap();
        assert_eq!(c.live().kpf, 0.2);
        let cmd = c.step(Some(&meas(3, 0.0, 0.0, 1.0, V)), 2.0 * T);
        assert!((cmd.torque - 1.8).abs() < 1e-15, "{}", cmd.torque);
        assert_eq!(
            c.live(),
            LiveParams {
                desired_force: 3.0,
                kpf: 0.3,
                structural: true
            }
        );
        // Refusals name the key and change nothing.
        let e = c.stage(ParamUpdate::Kpf(0.4)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "control.force.kpf = 0.4: the force loop would be unstable; must be < 0.4 at \
             control.force.desired = 3 N"
        );
        let e = c.stage(ParamUpdate::DesiredForce(60.0)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "control.force.desired = 60: must be > 0.05 and < 60"
        );
        assert!(c.stage(ParamUpdate::DesiredForce(f64::NAN)).is_err());
        assert!(c.stage(ParamUpdate::Kpf(-0.1)).is_err());
        assert_eq!(
            ParamUpdate::from_wire(99, 1.0),
            Err(Refusal::UnknownParam { param: 99 })
        );
        assert!(ParamUpdate::from_wire(param::STRUCTURAL, 0.5).is_err());
        assert_eq!(
            ParamUpdate::from_wire(param::KPF, 0.1),
            Ok(ParamUpdate::Kpf(0.1))
        );
        let cmd = c.step(Some(&meas(4, 0.0, 0.0, 1.0, V)), 3.0 * T);
        assert!((cmd.torque - 1.8).abs() < 1e-15);
    }

    #[test]
    fn a_multi_key_set_is_all_or_nothing() {
        let mut c = controller();
        c.step(Some(&meas(1, 0.0, 0.0, 1.0, V)), 0.0);
        let before = c.live();
        // f_d = 3 is fine on its own, K_pf = 0.9 is not: neither is parked.
        let e = c
            .stage_all(&[ParamUpdate::DesiredForce(3.0), ParamUpdate::Kpf(0.9)])
            .unwrap_err();
        assert!(matches!(e, Refusal::UnstableKpf { .. }), "{e}");
        c.step(Some(&meas(2, 0.0, 0.0, 1.0, V)), T);
        assert_eq!(c.live(), before);
        // The same key twice is refused whole, too.
        assert_eq!(
            c.stage_all(&[ParamUpdate::Kpf(0.1), ParamUpdate::Kpf(0.2)]),
            Err(Refusal::Duplicate {
                key: "control.force.kpf"
            })
        );
        // A valid set lands in one cycle, every key at once.
        c.stage_all(&[
            ParamUpdate::DesiredForce(3.0),
            ParamUpdate::Kpf(0.1),
            ParamUpdate::Structural(false),
        ])
        .unwrap();
        assert_eq!(c.live(), before);
        c.step(Some(&meas(3, 0.0, 0.0, 1.0, V)), 2.0 * T);
        assert_eq!(
            c.live(),
            LiveParams {
                desired_force: 3.0,
                kpf: 0.1,
                structural: false
            }
        );
    }

    #[test]
    fn refusals_print_values_compactly() {
        let mut c = controller();
        let e = c.stage(ParamUpdate::DesiredForce(1e308)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "control.force.desired = 1e308: must be > 0.05 and < 60"
        );
        // The largest f64 still leaves the reason whole in the 160-byte
        // operator reply ("refused: " + this).
        let e = c.stage(ParamUpdate::Kpf(f64::MAX)).unwrap_err();
        assert!(
            "refused: ".len() + e.to_string().len() <= crate::protocol::MESSAGE_LEN,
            "{e}"
        );
        assert_eq!(Compact4(0.392_712).to_string(), "0.3927");
        assert_eq!(Compact4(3.2e-9).to_string(), "3.200e-9");
    }

    #[test]
    fn force_limit_table_tracks_desired_force() {
        // A falling limit: 0.4 at 2 N, 0.25 at 10 N. K_pf 0.3 is fine at
        // f_d = 2 but not at 10 (between 2 and 10 the smaller, 0.25, holds).
        let mut cfg = Config::embedded_default().unwrap();
        cfg.control.profile = Profile::Paper;
        cfg.supervisor.autostart = false;
        let p = ControllerParams::from_config(&cfg, &gains(0.0, 0.0), None, false)
            .unwrap()
            .with_kpf_limits(KpfLimits::from_points(&[(2.0, 0.4), (10.0, 0.25)]).unwrap())
            .unwrap();
        let mut c = Controller::new(p);
        c.stage(ParamUpdate::Kpf(0.3)).unwrap();
        assert!(matches!(
            c.stage(ParamUpdate::DesiredForce(5.0)),
            Err(Refusal::UnstableKpf { limit, .. }) if limit == 0.25
        ));
        // Outside the table no limit is known.
        assert!(matches!(
            c.stage(ParamUpdate::DesiredForce(1.0)),
            Err(Refusal::NoStabilityLimit { .. })
        ));
        // With K_pf = 0 (feed-forward only) any f_d in range is accepted.
        c.stage(ParamUpdate::Kpf(0.0)).unwrap();
        c.stage(ParamUpdate::DesiredForce(1.0)).unwrap();
    }

    #[test]
    fn command_sequence_increments_in_every_mode() {
        let mut c = controller();
        let mut seqs = Vec::new();
        seqs.push(c.step(None, 0.0).seq);
        seqs.push(c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), T).seq);
        for k in 0..5 {
            seqs.push(c.step(None, (2 + k) as f64 * T).seq); // faults on the 3rd
        }
        assert_eq!(c.mode(), Mode::Fault);
        assert_eq!(seqs, (1..=7).collect::<Vec<u64>>());
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        fn any_f64() -> impl Strategy<Value = f64> {
            prop_oneof![
                4 => -100.0..100.0f64,
                1 => Just(f64::NAN),
                1 => Just(f64::INFINITY),
                1 => Just(f64::NEG_INFINITY),
                1 => -1e6..1e6f64,
            ]
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(64))]
            /// Whatever arrives, every command is finite, within the
            /// limits, safe when not enabled, and numbered in sequence.
            #[test]
            fn commands_are_always_finite_and_bounded(
                samples in proptest::collection::vec(
                    (any_f64(), any_f64(), any_f64(), any_f64(), any_f64(), 0u8..10),
                    1..200,
                )
            ) {
                let mut c = controller();
                let mut k = 0u64;
                for (i, (th, thd, f, v0, v1, skip)) in samples.into_iter().enumerate() {
                    let fresh = if skip == 0 { None } else {
                        k += if skip == 9 { 2 } else { 1 };
                        Some(meas(k, th * 0.01, thd, f.abs() * 0.05, [v0, v1, 0.1, -0.1]))
                    };
                    let cmd = c.step(fresh.as_ref(), i as f64 * T);
                    prop_assert_eq!(cmd.seq, i as u64 + 1);
                    prop_assert!(cmd.torque.is_finite() && cmd.torque.abs() <= 5.0);
                    for v in cmd.v_pa {
                        prop_assert!(v.is_finite() && v.abs() <= 200.0);
                    }
                    if cmd.enable == 0 {
                        prop_assert_eq!(cmd.torque, 0.0);
                        prop_assert!(cmd.v_pa.iter().all(|&v| v == 0.0));
                    }
                    prop_assert_eq!(cmd.enable == 1, Mode::from_wire(cmd.mode).unwrap().is_active());
                }
            }
        }
    }

    /// Drives `c` (the paper profile, structural on) through a tare and a
    /// contact into Regulate with f = f_d held, and returns the next k.
    fn into_regulate(c: &mut Controller) -> u64 {
        let mut k = 1;
        c.step(Some(&meas(k, 0.0, 0.0, 0.0, V)), 0.0);
        while c.mode() != Mode::Regulate {
            k += 1;
            c.step(Some(&meas(k, 0.0, 0.0, 2.0, V)), k as f64 * T);
            assert!(k < 1000, "no Regulate");
        }
        k + 1
    }

    #[test]
    fn health_monitor_names_a_limit_cycle_and_degrades_in_order() {
        // The fixture: the 0.2 %-damping plant's limit cycle as measured,
        // ±0.22 N at 25 Hz around f_d in Regulate (the band is ±0.1 N).
        let mut c = controller();
        let mut k = into_regulate(&mut c);
        let t_start = k as f64 * T;
        let mut steps = Vec::new();
        while steps.len() < 2 && k < 20_000 {
            let t = k as f64 * T;
            let f = 2.0 + 0.22 * (2.0 * std::f64::consts::PI * 25.0 * (t - t_start)).sin();
            let cmd = c.step(Some(&meas(k, 0.0, 0.0, f, V)), t);
            for e in c.events() {
                if let Event::Health { symptom, action } = e {
                    steps.push((t - t_start, *symptom, *action, cmd.mode));
                }
            }
            k += 1;
        }
        use crate::supervisor::{HealthAction, Symptom};
        assert_eq!(steps.len(), 2, "{steps:?}");
        let (t1, s1, a1, m1) = steps[0];
        assert!(matches!(s1, Symptom::ForceBand(x) if x > 0.5), "{s1:?}");
        assert_eq!((a1, m1), (HealthAction::StructuralOff, mode::REGULATE));
        assert!(t1 <= 0.5, "named within 0.5 s: {t1}");
        assert!(!c.live().structural, "Eq. 9 alone after the first step");
        assert!(c.supervisor().degraded());
        let (t2, _, a2, m2) = steps[1];
        assert_eq!((a2, m2), (HealthAction::SafeStop, mode::FAULT));
        assert!(t2 > t1 && t2 - t1 <= 0.5, "{t1} {t2}");
        assert_eq!(c.faults(), fault::LIMIT_CYCLE);
        // The safe stop's command is safe.
        let cmd = c.step(Some(&meas(k, 0.0, 0.0, 2.0, V)), k as f64 * T);
        assert_safe(&cmd);
    }

    #[test]
    fn health_monitor_stays_quiet_on_a_noisy_healthy_regulation() {
        // 10 s in Regulate with ±0.04 N (2σ of 0.02 N noise) of jitter and
        // the plates answering it with a few volts: no alarm.
        let mut c = controller();
        let k0 = into_regulate(&mut c);
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        for k in k0..k0 + 100_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let u = (x >> 11) as f64 / (1u64 << 53) as f64;
            let f = 2.0 + 0.08 * (u - 0.5);
            let v = [1.0 + u, -1.0, 0.5, -u];
            c.step(Some(&meas(k, 0.0, 0.0, f, v)), k as f64 * T);
            assert!(
                !c.events().iter().any(|e| matches!(e, Event::Health { .. })),
                "false alarm at {k}: {:?}",
                c.events()
            );
        }
        assert_eq!(c.mode(), Mode::Regulate);
        assert_eq!(c.supervisor().health().1, 0);
    }

    /// A short experiment at 10 kHz: hold 5 ms, period 10 ms, 1 + 1 + 2
    /// periods (45 ms), lines 100 Hz … 4 kHz.
    fn identify_controller() -> Controller {
        controller_with(false, |c| {
            c.identify.hold_seconds = 0.005;
            c.identify.period_seconds = 0.01;
            c.identify.ramp_periods = 1;
            c.identify.transient_periods = 1;
            c.identify.periods = 2;
            c.identify.f_min_hz = 100.0;
            c.identify.f_max_hz = 4000.0;
            c.control.force.tare_seconds = 0.002;
        })
    }

    #[test]
    fn identify_holds_the_hub_adds_the_plan_and_stops_at_its_end() {
        let mut c = identify_controller();
        let plan = c.params().identify.clone().unwrap();
        let total = plan.total_cycles();
        assert_eq!(total, 50 + 4 * 100);
        let (kp, kd) = (c.params().approach.kp, c.params().approach.kd);
        // Idle, one fresh sample at θ = 0.1 rad.
        let mut k = 1;
        assert_safe(&c.step(Some(&meas(k, 0.1, 0.0, 0.0, V)), 0.0));
        c.operator(request_kind::IDENTIFY).unwrap();
        let mut n_identify = 0u64;
        let mut exc = flexlink_model::identify::Excitation::default();
        let mut ramped = false;
        while n_identify <= total + 5 {
            k += 1;
            // The hub drifts a little around 0.1 rad.
            let theta = 0.1 + 1e-3 * ((k as f64) * 0.01).sin();
            let cmd = c.step(Some(&meas(k, theta, 0.02, 0.0, V)), k as f64 * T);
            if cmd.mode != mode::IDENTIFY {
                assert_eq!(cmd.mode, mode::STOPPED, "cycle {n_identify}");
                assert_safe(&cmd);
                break;
            }
            assert_eq!(cmd.enable, 1);
            plan.excitation(n_identify, &mut exc);
            // Held at the angle of the first Identify sample.
            let theta0 = 0.1 + 1e-3 * (0.02f64).sin();
            let hold = kp * (theta0 - theta) - kd * 0.02;
            assert!(
                (cmd.torque - (hold + exc.torque)).abs() < 1e-12,
                "cycle {n_identify}"
            );
            for i in 0..4 {
                // Open loop: the plan's voltage, no structural law.
                assert_eq!(cmd.v_pa[i], exc.v_pa[i], "cycle {n_identify}, plate {i}");
            }
            if n_identify < plan.hold_cycles() {
                assert!(exc.v_pa.iter().all(|&v| v == 0.0));
            } else if n_identify > plan.hold_cycles() {
                ramped |= exc.v_pa[0] != 0.0;
            }
            assert_eq!(c.supervisor().identify_cycle(), n_identify + 1);
            n_identify += 1;
        }
        assert!(ramped);
        assert_eq!(
            n_identify, total,
            "exactly total_cycles() commands carry IDENTIFY"
        );
        assert_eq!(c.mode(), Mode::Stopped);
        assert_eq!(c.faults(), 0);
        assert!(c.events().iter().any(|e| matches!(
            e,
            Event::ModeChanged {
                from: Mode::Identify,
                to: Mode::Stopped,
                cause: Cause::IdentifyFinished
            }
        )));
        // Stays stopped; the count stays for the status.
        k += 1;
        assert_safe(&c.step(Some(&meas(k, 0.1, 0.0, 0.0, V)), k as f64 * T));
        assert_eq!(c.supervisor().identify_cycle(), total);
    }

    #[test]
    fn the_force_guard_aborts_into_a_latched_fault_with_safe_outputs() {
        let mut c = identify_controller();
        let guard = c.params().supervisor.identify_guard;
        let mut k = 1;
        c.step(Some(&meas(k, 0.0, 0.0, 0.0, V)), 0.0);
        c.operator(request_kind::IDENTIFY).unwrap();
        // Past the tare (20 cycles) and into the excitation.
        for _ in 0..80 {
            k += 1;
            let cmd = c.step(Some(&meas(k, 0.0, 0.0, 0.0, V)), k as f64 * T);
            assert_eq!(cmd.mode, mode::IDENTIFY);
        }
        // The tip touches: just above the guard.
        k += 1;
        let cmd = c.step(Some(&meas(k, 0.0, 0.0, guard * 1.01, V)), k as f64 * T);
        assert_eq!(cmd.mode, mode::FAULT);
        assert_safe(&cmd);
        assert_eq!(c.faults(), fault::IDENTIFY_GUARD);
        assert_eq!(c.first_fault(), fault::IDENTIFY_GUARD);
        // Latched: the force goes away, the outputs stay safe, and neither
        // identify nor start nor stop leaves Fault; reset does.
        for _ in 0..10 {
            k += 1;
            assert_safe(&c.step(Some(&meas(k, 0.0, 0.0, 0.0, V)), k as f64 * T));
        }
        assert!(c.operator(request_kind::IDENTIFY).is_err());
        assert!(c.operator(request_kind::START).is_err());
        assert!(c.operator(request_kind::STOP).is_err());
        assert_eq!(c.mode(), Mode::Fault);
        c.operator(request_kind::RESET).unwrap();
        k += 1;
        c.step(Some(&meas(k, 0.0, 0.0, 0.0, V)), k as f64 * T);
        assert_eq!(c.mode(), Mode::Idle);
        // A contact during the tare trips it too (a raw force beyond any
        // offset the tare accepts plus the guard).
        c.operator(request_kind::IDENTIFY).unwrap();
        k += 1;
        let cmd = c.step(Some(&meas(k, 0.0, 0.0, 0.0, V)), k as f64 * T);
        assert_eq!(cmd.mode, mode::IDENTIFY);
        k += 1;
        let cmd = c.step(Some(&meas(k, 0.0, 0.0, 7.0, V)), k as f64 * T);
        assert_eq!(cmd.mode, mode::FAULT);
        assert_eq!(c.faults(), fault::IDENTIFY_GUARD);
    }

    #[test]
    fn identify_is_refused_while_the_tip_touches_and_in_the_wrong_mode() {
        let mut c = identify_controller();
        // No measurement yet.
        assert!(matches!(
            c.operator(request_kind::IDENTIFY),
            Err(Refusal::Operator(OperatorRefusal::NoFreshMeasurement))
        ));
        c.step(Some(&meas(1, 0.0, 0.0, 3.0, V)), 0.0);
        let e = c.operator(request_kind::IDENTIFY).unwrap_err();
        assert!(
            matches!(e, Refusal::Operator(OperatorRefusal::TipInContact { .. })),
            "{e}"
        );
        assert!(e.to_string().contains("the tip touches"), "{e}");
        assert_eq!(c.mode(), Mode::Idle);
        c.step(Some(&meas(2, 0.0, 0.0, 0.0, V)), T);
        c.operator(request_kind::START).unwrap();
        c.step(Some(&meas(3, 0.0, 0.0, 0.0, V)), 2.0 * T);
        assert_eq!(c.mode(), Mode::Approach);
        let e = c.operator(request_kind::IDENTIFY).unwrap_err();
        assert!(e.to_string().contains("expected idle or stopped"), "{e}");
        // Stop, then identify from Stopped; stop cuts it short.
        c.operator(request_kind::STOP).unwrap();
        c.step(Some(&meas(4, 0.0, 0.0, 0.0, V)), 3.0 * T);
        c.operator(request_kind::IDENTIFY).unwrap();
        let cmd = c.step(Some(&meas(5, 0.0, 0.0, 0.0, V)), 4.0 * T);
        assert_eq!(cmd.mode, mode::IDENTIFY);
        c.operator(request_kind::STOP).unwrap();
        assert_safe(&c.step(Some(&meas(6, 0.0, 0.0, 0.0, V)), 5.0 * T));
        assert_eq!(c.mode(), Mode::Stopped);
        assert_eq!(c.supervisor().identify_cycle(), 1);
    }

    #[test]
    fn identify_keeps_every_interlock_armed() {
        let mut c = identify_controller();
        c.step(Some(&meas(1, 0.0, 0.0, 0.0, V)), 0.0);
        c.operator(request_kind::IDENTIFY).unwrap();
        c.step(Some(&meas(2, 0.0, 0.0, 0.0, V)), T);
        // The plant goes silent: stale after supervisor.stale_cycles.
        for i in 0..3 {
            c.step(None, (3 + i) as f64 * T);
        }
        assert_eq!(c.mode(), Mode::Fault);
        assert_eq!(c.faults(), fault::STALE_MEASUREMENT);
        // An autostart into Identify while the tip touches latches the
        // guard instead.
        let mut c = controller_with(true, |_| {});
        let mut p = c.params().clone();
        p.supervisor.autostart_identify = true;
        c = Controller::new(p);
        let cmd = c.step(Some(&meas(1, 0.0, 0.0, 5.0, V)), 0.0);
        assert_eq!(cmd.mode, mode::FAULT);
        assert_eq!(c.faults(), fault::IDENTIFY_GUARD);
    }
}
