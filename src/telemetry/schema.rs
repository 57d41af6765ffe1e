//! The MCAP channels of a recording: topics, ROS 2 message definitions and
//! their CDR encoding.
//!
//! Encoding choice: CDR (`message_encoding = "cdr"`, little-endian XCDR1,
//! as ROS 2 writes it) with one `ros2msg` schema per channel — one of
//! MCAP's well-known encodings, which Foxglove and PlotJuggler decode from
//! the schema in the file alone (no ROS installation), and Python reads
//! with `mcap-ros2-support`. It replaced JSON, which cost ≈ 1.2 kB per
//! cycle before compression and ≈ 265 B after: a binary layout is half the
//! size before compression, and its fixed offsets let zstd find the
//! repeated high bytes and zero channels of every cycle, ≈ 190 B a cycle
//! on the default run (see the crate's README for the measured figure).
//!
//! Exactness: every float is its 8 IEEE bytes, so NaN payloads, signed
//! zeros and infinities come back bit for bit, and the writer does no
//! formatting at all. Arrays always hold all [`MAX_CHANNELS`] entries (the
//! unused ones included), so a record round-trips exactly; `channels` says
//! how many are valid.
//!
//! Each message is written and read by the pair of functions below, and
//! its definition text ([`schemas`]) lists the same fields in the same
//! order; a test checks that the definitions and the encoders agree
//! field by field. The message types and [`assemble`] are public but
//! hidden from the docs: the recording reader in `flexlink-tools` decodes
//! with them, so that the writer and the reader share one definition of
//! every message. They are not an API for anyone else.

use crate::protocol::{Command, MAX_CHANNELS, Measurement, PlantTruth, plant_status};

use super::record::{CycleRecord, CycleTiming};

/// Topic of the measurement channel.
pub const TOPIC_MEASUREMENT: &str = "/measurement";
/// Topic of the command channel.
pub const TOPIC_COMMAND: &str = "/command";
/// Topic of the ground-truth channel.
pub const TOPIC_TRUTH: &str = "/truth";
/// Topic of the timing channel.
pub const TOPIC_TIMING: &str = "/timing";
/// Topic of the mode channel (one message per mode change).
pub const TOPIC_MODE: &str = "/mode";
/// All topics of a recording, in channel order.
pub const TOPICS: [&str; 5] = [
    TOPIC_MEASUREMENT,
    TOPIC_COMMAND,
    TOPIC_TRUTH,
    TOPIC_TIMING,
    TOPIC_MODE,
];

/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "cdr";
/// The schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// The name of a `protocol::mode` value in recordings (`"IDLE"`…,
/// `"UNKNOWN"` for others), from the protocol's one table
/// ([`crate::protocol::mode::NAMES`]).
pub use crate::protocol::mode::tag as mode_name;

/// The CDR encapsulation header: little-endian plain CDR, no options.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Appends CDR primitives, aligned to their size from the end of the
/// encapsulation header.
struct Out<'a>(&'a mut Vec<u8>);

impl Out<'_> {
    fn start(buf: &mut Vec<u8>) -> Out<'_> {
        buf.clear();
        buf.extend_from_slice(&CDR_LE);
        Out(buf)
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - CDR_LE.len()).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u64(&mut self, v: u64) -> &mut Self {
        self.align(8);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.u64(v.to_bits())
    }
    fn f64s(&mut self, v: &[f64; MAX_CHANNELS]) -> &mut Self {
        for &x in v {
            self.f64(x);
        }
        self
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn bool(&mut self, v: bool) -> &mut Self {
        self.0.push(u8::from(v));
        self
    }
    fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
        self
    }
}

/// Why a message did not decode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeError {
    /// What was expected (a field, the header).
    pub expected: String,
    /// What came.
    pub found: String,
}

impl core::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "expected {}, found {}", self.expected, self.found)
    }
}

/// Reads CDR primitives with the writer's alignment.
struct In<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> In<'a> {
    fn start(buf: &'a [u8]) -> Result<Self, DecodeError> {
        if buf.len() < 4 || buf[..4] != CDR_LE {
            return Err(DecodeError {
                expected: "the little-endian CDR header 00 01 00 00".into(),
                found: format!("{:02x?}", &buf[..buf.len().min(4)]),
            });
        }
        Ok(Self { buf, at: 4 })
    }
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        while !(self.at - 4).is_multiple_of(n.clamp(1, 8)) {
            self.at += 1;
        }
        let end = self.at + n;
        if end > self.buf.len() {
            return Err(DecodeError {
                expected: format!("{what} ({n} bytes at offset {})", self.at),
                found: format!("a {}-byte message", self.buf.len()),
            });
        }
        let s = &self.buf[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u64(&mut self, what: &str) -> Result<u64, DecodeError> {
        let b = self.take(8, what)?;
        Ok(u64::from_le_bytes(b.try_into().unwrap_or_default()))
    }
    fn f64(&mut self, what: &str) -> Result<f64, DecodeError> {
        self.u64(what).map(f64::from_bits)
    }
    fn f64s(&mut self, what: &str) -> Result<[f64; MAX_CHANNELS], DecodeError> {
        let mut a = [0.0; MAX_CHANNELS];
        for x in &mut a {
            *x = self.f64(what)?;
        }
        Ok(a)
    }
    fn u32(&mut self, what: &str) -> Result<u32, DecodeError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes(b.try_into().unwrap_or_default()))
    }
    fn bool(&mut self, what: &str) -> Result<bool, DecodeError> {
        Ok(self.take(1, what)?[0] != 0)
    }
}

/// `/measurement`: the sensor part of [`Measurement`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[doc(hidden)]
pub struct MeasurementMsg {
    pub cycle: u64,
    pub seq: u64,
    pub stamp_ns: u64,
    pub command_seq: u64,
    pub theta: f64,
    pub theta_dot: f64,
    pub force: f64,
    pub v_ps: [f64; MAX_CHANNELS],
    pub channels: u32,
    pub status: u32,
}

/// `/command`: the whole [`Command`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[doc(hidden)]
pub struct CommandMsg {
    pub cycle: u64,
    pub seq: u64,
    pub stamp_ns: u64,
    pub measurement_seq: u64,
    pub torque: f64,
    pub v_pa: [f64; MAX_CHANNELS],
    pub channels: u32,
    pub enable: u32,
    pub mode: u32,
    pub faults: u32,
}

/// `/truth`: [`PlantTruth`] of the measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
#[doc(hidden)]
pub struct TruthMsg {
    pub cycle: u64,
    pub tip_y: f64,
    pub tip_y_dot: f64,
    pub surface_y: f64,
    pub contact_force: f64,
    pub energy: f64,
    pub piezo_energy_removed: f64,
    pub applied_torque: f64,
    pub applied_v_pa: [f64; MAX_CHANNELS],
    pub last_onset_ns: u64,
    pub contact_onsets: u32,
    pub reserved: u32,
    /// `plant_status::TRUTH_VALID` of the measurement (informative; the
    /// reader takes the flag from `/measurement`).
    pub valid: bool,
}

/// `/timing`: [`CycleTiming`] and the controller time.
#[derive(Debug, Clone, Copy, PartialEq)]
#[doc(hidden)]
pub struct TimingMsg {
    pub cycle: u64,
    pub time_ns: u64,
    pub wake_latency_ns: u64,
    pub read_ns: u64,
    pub compute_ns: u64,
    pub write_ns: u64,
    /// read + compute + write, for plotting; ignored when read back.
    pub busy_ns: u64,
}

/// `/mode` (the name is written for tools and ignored when read back).
#[derive(Debug, Clone, Copy, PartialEq)]
#[doc(hidden)]
pub struct ModeMsg {
    pub cycle: u64,
    pub mode: u32,
}

/// Encodes `/measurement` of `r` into `buf`.
pub(crate) fn encode_measurement(r: &CycleRecord, buf: &mut Vec<u8>) {
    let m = &r.measurement;
    Out::start(buf)
        .u64(r.cycle)
        .u64(m.seq)
        .u64(m.stamp_ns)
        .u64(m.command_seq)
        .f64(m.theta)
        .f64(m.theta_dot)
        .f64(m.force)
        .f64s(&m.v_ps)
        .u32(m.channels)
        .u32(m.status);
}

/// Encodes `/command` of `r` into `buf`.
pub(crate) fn encode_command(r: &CycleRecord, buf: &mut Vec<u8>) {
    let c = &r.command;
    Out::start(buf)
        .u64(r.cycle)
        .u64(c.seq)
        .u64(c.stamp_ns)
        .u64(c.measurement_seq)
        .f64(c.torque)
        .f64s(&c.v_pa)
        .u32(c.channels)
        .u32(c.enable)
        .u32(c.mode)
        .u32(c.faults);
}

/// Encodes `/truth` of `r` into `buf`.
pub(crate) fn encode_truth(r: &CycleRecord, buf: &mut Vec<u8>) {
    let t = &r.measurement.truth;
    Out::start(buf)
        .u64(r.cycle)
        .f64(t.tip_y)
        .f64(t.tip_y_dot)
        .f64(t.surface_y)
        .f64(t.contact_force)
        .f64(t.energy)
        .f64(t.piezo_energy_removed)
        .f64(t.applied_torque)
        .f64s(&t.applied_v_pa)
        .u64(t.last_onset_ns)
        .u32(t.contact_onsets)
        .u32(t.reserved)
        .bool(r.measurement.status & plant_status::TRUTH_VALID != 0);
}

/// Encodes `/timing` of `r` into `buf`.
pub(crate) fn encode_timing(r: &CycleRecord, buf: &mut Vec<u8>) {
    let t = &r.timing;
    Out::start(buf)
        .u64(r.cycle)
        .u64(r.time_ns)
        .u64(t.wake_latency_ns)
        .u64(t.read_ns)
        .u64(t.compute_ns)
        .u64(t.write_ns)
        .u64(
            t.read_ns
                .saturating_add(t.compute_ns)
                .saturating_add(t.write_ns),
        );
}

/// Encodes `/mode` (the first cycle in `mode`) into `buf`.
pub(crate) fn encode_mode(cycle: u64, mode: u32, buf: &mut Vec<u8>) {
    Out::start(buf).u64(cycle).u32(mode).string(mode_name(mode));
}

impl MeasurementMsg {
    /// Decodes a `/measurement` message.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let mut i = In::start(b)?;
        Ok(Self {
            cycle: i.u64("cycle")?,
            seq: i.u64("seq")?,
            stamp_ns: i.u64("stamp_ns")?,
            command_seq: i.u64("command_seq")?,
            theta: i.f64("theta")?,
            theta_dot: i.f64("theta_dot")?,
            force: i.f64("force")?,
            v_ps: i.f64s("v_ps")?,
            channels: i.u32("channels")?,
            status: i.u32("status")?,
        })
    }
}

impl CommandMsg {
    /// Decodes a `/command` message.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let mut i = In::start(b)?;
        Ok(Self {
            cycle: i.u64("cycle")?,
            seq: i.u64("seq")?,
            stamp_ns: i.u64("stamp_ns")?,
            measurement_seq: i.u64("measurement_seq")?,
            torque: i.f64("torque")?,
            v_pa: i.f64s("v_pa")?,
            channels: i.u32("channels")?,
            enable: i.u32("enable")?,
            mode: i.u32("mode")?,
            faults: i.u32("faults")?,
        })
    }
}

impl TruthMsg {
    /// Decodes a `/truth` message.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let mut i = In::start(b)?;
        Ok(Self {
            cycle: i.u64("cycle")?,
            tip_y: i.f64("tip_y")?,
            tip_y_dot: i.f64("tip_y_dot")?,
            surface_y: i.f64("surface_y")?,
            contact_force: i.f64("contact_force")?,
            energy: i.f64("energy")?,
            piezo_energy_removed: i.f64("piezo_energy_removed")?,
            applied_torque: i.f64("applied_torque")?,
            applied_v_pa: i.f64s("applied_v_pa")?,
            last_onset_ns: i.u64("last_onset_ns")?,
            contact_onsets: i.u32("contact_onsets")?,
            reserved: i.u32("reserved")?,
            valid: i.bool("valid")?,
        })
    }
}

impl TimingMsg {
    /// Decodes a `/timing` message.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let mut i = In::start(b)?;
        Ok(Self {
            cycle: i.u64("cycle")?,
            time_ns: i.u64("time_ns")?,
            wake_latency_ns: i.u64("wake_latency_ns")?,
            read_ns: i.u64("read_ns")?,
            compute_ns: i.u64("compute_ns")?,
            write_ns: i.u64("write_ns")?,
            busy_ns: i.u64("busy_ns")?,
        })
    }
}

impl ModeMsg {
    /// Decodes a `/mode` message (its name string is not read).
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let mut i = In::start(b)?;
        Ok(Self {
            cycle: i.u64("cycle")?,
            mode: i.u32("mode")?,
        })
    }
}

/// Rebuilds a record from the messages of one cycle.
#[doc(hidden)]
pub fn assemble(
    m: &MeasurementMsg,
    c: &CommandMsg,
    t: &TruthMsg,
    timing: &TimingMsg,
    mode: u32,
) -> CycleRecord {
    CycleRecord {
        cycle: m.cycle,
        time_ns: timing.time_ns,
        measurement: Measurement {
            seq: m.seq,
            stamp_ns: m.stamp_ns,
            command_seq: m.command_seq,
            theta: m.theta,
            theta_dot: m.theta_dot,
            force: m.force,
            v_ps: m.v_ps,
            channels: m.channels,
            status: m.status,
            // Not recorded: the status flags carry the trips a recording
            // needs (WATCHDOG_TRIPPED per cycle).
            watchdog_trips: 0,
            truth: PlantTruth {
                tip_y: t.tip_y,
                tip_y_dot: t.tip_y_dot,
                surface_y: t.surface_y,
                contact_force: t.contact_force,
                energy: t.energy,
                piezo_energy_removed: t.piezo_energy_removed,
                applied_torque: t.applied_torque,
                applied_v_pa: t.applied_v_pa,
                contact_onsets: t.contact_onsets,
                reserved: t.reserved,
                last_onset_ns: t.last_onset_ns,
            },
        },
        command: Command {
            seq: c.seq,
            stamp_ns: c.stamp_ns,
            measurement_seq: c.measurement_seq,
            torque: c.torque,
            v_pa: c.v_pa,
            channels: c.channels,
            enable: c.enable,
            mode: c.mode,
            faults: c.faults,
        },
        mode,
        timing: CycleTiming {
            wake_latency_ns: timing.wake_latency_ns,
            read_ns: timing.read_ns,
            compute_ns: timing.compute_ns,
            write_ns: timing.write_ns,
        },
    }
}

/// The `(schema name, ROS 2 message definition)` of each topic in
/// [`TOPICS`] order. Units in the comments; arrays hold all
/// [`MAX_CHANNELS`] channels, the first `channels` valid.
pub(crate) fn schemas() -> [(&'static str, &'static str); 5] {
    [
        (
            "flexlink/msg/Measurement",
            "# One plant measurement as the controller used it (protocol::Measurement without truth).\n\
             uint64 cycle # control cycle number, strictly increasing\n\
             uint64 seq # measurement sequence number, from 1\n\
             uint64 stamp_ns # plant time of the sample [ns]\n\
             uint64 command_seq # seq of the last command the plant applied\n\
             float64 theta # joint angle [rad], + towards the surface\n\
             float64 theta_dot # joint rate [rad/s]\n\
             float64 force # measured contact force [N], + in compression\n\
             float64[8] v_ps # piezo sensor voltages [V]\n\
             uint32 channels # number of valid piezo channels\n\
             uint32 status # protocol::plant_status flags\n",
        ),
        (
            "flexlink/msg/Command",
            "# The actuator command the controller sent (protocol::Command).\n\
             uint64 cycle # control cycle number, strictly increasing\n\
             uint64 seq # command sequence number, from 1\n\
             uint64 stamp_ns # controller time of publication [ns]\n\
             uint64 measurement_seq # seq of the measurement it answers\n\
             float64 torque # joint torque request [N m], + towards the surface\n\
             float64[8] v_pa # piezo actuator voltage requests [V]\n\
             uint32 channels # number of valid piezo channels\n\
             uint32 enable # 1: apply; 0: safe state (zero outputs)\n\
             uint32 mode # controller mode (protocol::mode)\n\
             uint32 faults # latched protocol::fault flags\n",
        ),
        (
            "flexlink/msg/PlantTruth",
            "# Simulator ground truth beside the measurement (protocol::PlantTruth); zero from hardware.\n\
             uint64 cycle # control cycle number, strictly increasing\n\
             float64 tip_y # tip displacement [m], + towards the surface\n\
             float64 tip_y_dot # tip velocity [m/s]\n\
             float64 surface_y # surface position [m]\n\
             float64 contact_force # exact Hertz contact force [N]\n\
             float64 energy # mechanical energy [J]\n\
             float64 piezo_energy_removed # cumulative energy removed by the piezo actuators [J]\n\
             float64 applied_torque # joint torque actually applied [N m]\n\
             float64[8] applied_v_pa # piezo voltages actually applied [V]\n\
             uint64 last_onset_ns # plant time of the last contact onset [ns], 0 if none\n\
             uint32 contact_onsets # contact onsets since the run began\n\
             uint32 reserved # padding, zero\n\
             bool valid # plant_status::TRUTH_VALID was set\n",
        ),
        (
            "flexlink/msg/Timing",
            "# Timing of one control cycle.\n\
             uint64 cycle # control cycle number, strictly increasing\n\
             uint64 time_ns # controller time of the cycle [ns] (= log_time)\n\
             uint64 wake_latency_ns # wake-up latency, woke - planned [ns]\n\
             uint64 read_ns # read phase [ns]\n\
             uint64 compute_ns # compute phase [ns]\n\
             uint64 write_ns # write phase [ns]\n\
             uint64 busy_ns # read + compute + write [ns]\n",
        ),
        (
            "flexlink/msg/Mode",
            "# The controller mode, written at the first cycle and at every change.\n\
             uint64 cycle # first cycle in this mode\n\
             uint32 mode # protocol::mode value\n\
             string name # IDLE, APPROACH, CONTACT, REGULATE, FAULT, STOPPED or UNKNOWN\n",
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The encoded size a definition implies (CDR alignment, strings as
    /// the `len` given).
    fn implied_size(def: &str, string_len: usize) -> usize {
        let mut at = 0usize;
        for line in def.lines() {
            let line = line.split('#').next().unwrap_or("").trim();
            let Some((ty, _name)) = line.split_once(' ') else {
                continue;
            };
            let (base, n) = match ty.split_once('[') {
                Some((b, rest)) => (b, rest.trim_end_matches(']').parse::<usize>().unwrap()),
                None => (ty, 1),
            };
            let size = match base {
                "uint64" | "float64" => 8,
                "uint32" => 4,
                "bool" => 1,
                "string" => {
                    at = at.div_ceil(4) * 4 + 4 + string_len + 1;
                    continue;
                }
                other => panic!("type {other}"),
            };
            at = at.div_ceil(size) * size + size * n;
        }
        at + 4
    }

    #[test]
    fn definitions_match_the_encoders() {
        let r = CycleRecord::default();
        let mut buf = Vec::new();
        let defs = schemas();
        encode_measurement(&r, &mut buf);
        assert_eq!(buf.len(), implied_size(defs[0].1, 0));
        encode_command(&r, &mut buf);
        assert_eq!(buf.len(), implied_size(defs[1].1, 0));
        encode_truth(&r, &mut buf);
        assert_eq!(buf.len(), implied_size(defs[2].1, 0));
        encode_timing(&r, &mut buf);
        assert_eq!(buf.len(), implied_size(defs[3].1, 0));
        encode_mode(0, 3, &mut buf);
        assert_eq!(buf.len(), implied_size(defs[4].1, "REGULATE".len()));
    }

    #[test]
    fn floats_round_trip_bit_exactly_and_short_messages_are_errors() {
        let mut r = CycleRecord::default();
        r.measurement.theta = f64::from_bits(0x7ff0_0000_0000_0abc);
        r.measurement.v_ps[7] = -0.0;
        r.measurement.force = f64::NEG_INFINITY;
        let mut buf = Vec::new();
        encode_measurement(&r, &mut buf);
        let m = MeasurementMsg::decode(&buf).unwrap();
        assert_eq!(m.theta.to_bits(), r.measurement.theta.to_bits());
        assert_eq!(m.v_ps[7].to_bits(), (-0.0f64).to_bits());
        assert_eq!(m.force, f64::NEG_INFINITY);
        let e = MeasurementMsg::decode(&buf[..buf.len() - 1]).unwrap_err();
        assert!(e.expected.starts_with("status"), "{e}");
        let e = MeasurementMsg::decode(b"{}").unwrap_err();
        assert!(e.expected.contains("CDR header"), "{e}");
    }
}
