//! The MCAP channels of a recording: topics, JSON messages and their JSON
//! Schemas.
//!
//! Encoding choice: JSON messages (`message_encoding = "json"`) with one
//! `jsonschema` schema per channel. Foxglove and PlotJuggler both open it
//! with no plug-in, Python reads it with the standard `json` module, and
//! `mcap cat --json` prints it. Its cost — about 4× the bytes of the raw
//! record and a few µs of formatting per cycle — is paid on the writer
//! thread, never on the RT thread.
//!
//! Exactness: floats are written in Rust's shortest round-trip form and
//! parsed back with serde_json's `float_roundtrip` parser, so every finite
//! value comes back bit for bit. JSON has no NaN or infinity, so those are
//! written as the strings `"NaN"`, `"Infinity"` and `"-Infinity"` (a NaN
//! with a non-default payload as `"NaN:0x<16 hex digits>"`, its bits); a
//! plotting tool shows a gap there. Integer fields are JSON integers; note
//! that JavaScript tools (Foxglove) round integers above 2⁵³ ≈ 9·10¹⁵, i.e.
//! nanosecond stamps after 104 days of uptime.
//!
//! Arrays always hold all [`MAX_CHANNELS`] entries (the unused ones
//! included), so a record round-trips exactly; `channels` says how many are
//! valid.
//!
//! The message types and [`assemble`] are public but hidden from the docs:
//! the recording reader in `flexlink-tools` decodes with them, so that the
//! writer and the reader share one definition of every message. They are
//! not an API for anyone else.

use serde::de::{self, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{Value, json};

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

/// The name of a `protocol::mode` value in recordings (`"IDLE"`…,
/// `"UNKNOWN"` for others), from the protocol's one table
/// ([`crate::protocol::mode::NAMES`]).
pub use crate::protocol::mode::tag as mode_name;

/// An f64 that survives JSON exactly, non-finite values included.
#[derive(Debug, Clone, Copy, Default)]
#[doc(hidden)]
pub struct Num(pub f64);

const NAN_PREFIX: &str = "NaN:0x";

impl Serialize for Num {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let v = self.0;
        if v.is_finite() {
            s.serialize_f64(v)
        } else if v.is_nan() {
            if v.to_bits() == f64::NAN.to_bits() {
                s.serialize_str("NaN")
            } else {
                s.serialize_str(&format!("{NAN_PREFIX}{:016x}", v.to_bits()))
            }
        } else if v > 0.0 {
            s.serialize_str("Infinity")
        } else {
            s.serialize_str("-Infinity")
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Num;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str("a number or one of \"NaN\", \"Infinity\", \"-Infinity\", \"NaN:0x…\"")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Num, E> {
                Ok(Num(v))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Num, E> {
                match v {
                    "NaN" => Ok(Num(f64::NAN)),
                    "Infinity" => Ok(Num(f64::INFINITY)),
                    "-Infinity" => Ok(Num(f64::NEG_INFINITY)),
                    _ => v
                        .strip_prefix(NAN_PREFIX)
                        .and_then(|h| u64::from_str_radix(h, 16).ok())
                        .map(|b| Num(f64::from_bits(b)))
                        .ok_or_else(|| E::invalid_value(de::Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

fn nums(a: &[f64; MAX_CHANNELS]) -> [Num; MAX_CHANNELS] {
    a.map(Num)
}

fn floats(a: &[Num; MAX_CHANNELS]) -> [f64; MAX_CHANNELS] {
    a.map(|n| n.0)
}

/// `/measurement`: the sensor part of [`Measurement`].
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[doc(hidden)]
pub struct MeasurementMsg {
    pub cycle: u64,
    pub seq: u64,
    pub stamp_ns: u64,
    pub command_seq: u64,
    pub theta: Num,
    pub theta_dot: Num,
    pub force: Num,
    pub v_ps: [Num; MAX_CHANNELS],
    pub channels: u32,
    pub status: u32,
}

/// `/command`: the whole [`Command`].
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[doc(hidden)]
pub struct CommandMsg {
    pub cycle: u64,
    pub seq: u64,
    pub stamp_ns: u64,
    pub measurement_seq: u64,
    pub torque: Num,
    pub v_pa: [Num; MAX_CHANNELS],
    pub channels: u32,
    pub enable: u32,
    pub mode: u32,
    pub faults: u32,
}

/// `/truth`: [`PlantTruth`] of the measurement.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[doc(hidden)]
pub struct TruthMsg {
    pub cycle: u64,
    /// `plant_status::TRUTH_VALID` of the measurement (informative; the
    /// reader takes the flag from `/measurement`).
    #[serde(default)]
    pub valid: bool,
    pub tip_y: Num,
    pub tip_y_dot: Num,
    pub surface_y: Num,
    pub contact_force: Num,
    pub energy: Num,
    pub piezo_energy_removed: Num,
    pub applied_torque: Num,
    pub applied_v_pa: [Num; MAX_CHANNELS],
    pub contact_onsets: u32,
    pub reserved: u32,
    pub last_onset_ns: u64,
}

/// `/timing`: [`CycleTiming`] and the controller time.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[doc(hidden)]
pub struct TimingMsg {
    pub cycle: u64,
    pub time_ns: u64,
    pub wake_latency_ns: u64,
    pub read_ns: u64,
    pub compute_ns: u64,
    pub write_ns: u64,
    /// read + compute + write, for plotting; ignored when read back.
    #[serde(default)]
    pub busy_ns: u64,
}

/// `/mode` as written.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct ModeOut {
    pub cycle: u64,
    pub mode: u32,
    pub name: &'static str,
}

/// `/mode` as read (the name is ignored).
#[derive(Debug, Clone, Copy, Deserialize)]
#[doc(hidden)]
pub struct ModeIn {
    pub cycle: u64,
    pub mode: u32,
}

pub(crate) fn measurement_msg(r: &CycleRecord) -> MeasurementMsg {
    let m = &r.measurement;
    MeasurementMsg {
        cycle: r.cycle,
        seq: m.seq,
        stamp_ns: m.stamp_ns,
        command_seq: m.command_seq,
        theta: Num(m.theta),
        theta_dot: Num(m.theta_dot),
        force: Num(m.force),
        v_ps: nums(&m.v_ps),
        channels: m.channels,
        status: m.status,
    }
}

pub(crate) fn command_msg(r: &CycleRecord) -> CommandMsg {
    let c = &r.command;
    CommandMsg {
        cycle: r.cycle,
        seq: c.seq,
        stamp_ns: c.stamp_ns,
        measurement_seq: c.measurement_seq,
        torque: Num(c.torque),
        v_pa: nums(&c.v_pa),
        channels: c.channels,
        enable: c.enable,
        mode: c.mode,
        faults: c.faults,
    }
}

pub(crate) fn truth_msg(r: &CycleRecord) -> TruthMsg {
    let t = &r.measurement.truth;
    TruthMsg {
        cycle: r.cycle,
        valid: r.measurement.status & plant_status::TRUTH_VALID != 0,
        tip_y: Num(t.tip_y),
        tip_y_dot: Num(t.tip_y_dot),
        surface_y: Num(t.surface_y),
        contact_force: Num(t.contact_force),
        energy: Num(t.energy),
        piezo_energy_removed: Num(t.piezo_energy_removed),
        applied_torque: Num(t.applied_torque),
        applied_v_pa: nums(&t.applied_v_pa),
        contact_onsets: t.contact_onsets,
        reserved: t.reserved,
        last_onset_ns: t.last_onset_ns,
    }
}

pub(crate) fn timing_msg(r: &CycleRecord) -> TimingMsg {
    let t = &r.timing;
    TimingMsg {
        cycle: r.cycle,
        time_ns: r.time_ns,
        wake_latency_ns: t.wake_latency_ns,
        read_ns: t.read_ns,
        compute_ns: t.compute_ns,
        write_ns: t.write_ns,
        busy_ns: t
            .read_ns
            .saturating_add(t.compute_ns)
            .saturating_add(t.write_ns),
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
            theta: m.theta.0,
            theta_dot: m.theta_dot.0,
            force: m.force.0,
            v_ps: floats(&m.v_ps),
            channels: m.channels,
            status: m.status,
            // Not recorded: the status flags carry the trips a recording
            // needs (WATCHDOG_TRIPPED per cycle).
            watchdog_trips: 0,
            truth: PlantTruth {
                tip_y: t.tip_y.0,
                tip_y_dot: t.tip_y_dot.0,
                surface_y: t.surface_y.0,
                contact_force: t.contact_force.0,
                energy: t.energy.0,
                piezo_energy_removed: t.piezo_energy_removed.0,
                applied_torque: t.applied_torque.0,
                applied_v_pa: floats(&t.applied_v_pa),
                contact_onsets: t.contact_onsets,
                reserved: t.reserved,
                last_onset_ns: t.last_onset_ns,
            },
        },
        command: Command {
            seq: c.seq,
            stamp_ns: c.stamp_ns,
            measurement_seq: c.measurement_seq,
            torque: c.torque.0,
            v_pa: floats(&c.v_pa),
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

const NONFINITE: &str =
    " Non-finite values are the strings \"NaN\", \"Infinity\", \"-Infinity\" or \"NaN:0x<bits>\".";

fn num(desc: &str) -> Value {
    json!({ "type": "number", "description": format!("{desc}.{NONFINITE}") })
}

fn int(desc: &str) -> Value {
    json!({ "type": "integer", "minimum": 0, "description": desc })
}

fn nums_schema(desc: &str) -> Value {
    json!({
        "type": "array",
        "minItems": MAX_CHANNELS,
        "maxItems": MAX_CHANNELS,
        "items": { "type": "number" },
        "description": format!("{desc}; all {MAX_CHANNELS} entries, the first `channels` valid.{NONFINITE}")
    })
}

fn object(title: &str, desc: &str, props: Vec<(&str, Value)>) -> Value {
    let required: Vec<&str> = props.iter().map(|(k, _)| *k).collect();
    let properties: serde_json::Map<String, Value> =
        props.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": desc,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

const CYCLE: &str = "Control cycle number, strictly increasing";

/// The `(schema name, JSON Schema)` of each topic in [`TOPICS`] order.
pub(crate) fn schemas() -> [(&'static str, Value); 5] {
    [
        (
            "flexlink.Measurement",
            object(
                "flexlink.Measurement",
                "One plant measurement as the controller used it (protocol::Measurement without truth).",
                vec![
                    ("cycle", int(CYCLE)),
                    ("seq", int("Measurement sequence number, from 1")),
                    ("stamp_ns", int("Plant time of the sample [ns]")),
                    (
                        "command_seq",
                        int("seq of the last command the plant applied"),
                    ),
                    ("theta", num("Joint angle θ [rad], + towards the surface")),
                    ("theta_dot", num("Joint rate θ̇ [rad/s]")),
                    ("force", num("Measured contact force [N], + in compression")),
                    ("v_ps", nums_schema("Piezo sensor voltages v_ps [V]")),
                    ("channels", int("Number of valid piezo channels")),
                    ("status", int("protocol::plant_status flags")),
                ],
            ),
        ),
        (
            "flexlink.Command",
            object(
                "flexlink.Command",
                "The actuator command the controller sent (protocol::Command).",
                vec![
                    ("cycle", int(CYCLE)),
                    ("seq", int("Command sequence number, from 1")),
                    ("stamp_ns", int("Controller time of publication [ns]")),
                    ("measurement_seq", int("seq of the measurement it answers")),
                    (
                        "torque",
                        num("Joint torque request τ [N·m], + towards the surface"),
                    ),
                    (
                        "v_pa",
                        nums_schema("Piezo actuator voltage requests v_pa [V]"),
                    ),
                    ("channels", int("Number of valid piezo channels")),
                    ("enable", int("1: apply; 0: safe state (zero outputs)")),
                    ("mode", int("Controller mode (protocol::mode)")),
                    ("faults", int("Latched protocol::fault flags")),
                ],
            ),
        ),
        (
            "flexlink.PlantTruth",
            object(
                "flexlink.PlantTruth",
                "Simulator ground truth beside the measurement (protocol::PlantTruth); zero from hardware.",
                vec![
                    ("cycle", int(CYCLE)),
                    (
                        "valid",
                        json!({"type": "boolean", "description": "plant_status::TRUTH_VALID was set"}),
                    ),
                    (
                        "tip_y",
                        num("Tip displacement y [m], + towards the surface"),
                    ),
                    ("tip_y_dot", num("Tip velocity ẏ [m/s]")),
                    ("surface_y", num("Surface position [m]")),
                    ("contact_force", num("Exact Hertz contact force [N]")),
                    ("energy", num("Mechanical energy [J]")),
                    (
                        "piezo_energy_removed",
                        num("Cumulative energy removed by the piezo actuators [J]"),
                    ),
                    ("applied_torque", num("Joint torque actually applied [N·m]")),
                    (
                        "applied_v_pa",
                        nums_schema("Piezo voltages actually applied [V]"),
                    ),
                    ("contact_onsets", int("Contact onsets since the run began")),
                    ("reserved", int("Padding, zero")),
                    (
                        "last_onset_ns",
                        int("Plant time of the last contact onset [ns], 0 if none"),
                    ),
                ],
            ),
        ),
        (
            "flexlink.Timing",
            object(
                "flexlink.Timing",
                "Timing of one control cycle.",
                vec![
                    ("cycle", int(CYCLE)),
                    (
                        "time_ns",
                        int("Controller time of the cycle [ns] (= log_time)"),
                    ),
                    (
                        "wake_latency_ns",
                        int("Wake-up latency, woke − planned [ns]"),
                    ),
                    ("read_ns", int("Read phase [ns]")),
                    ("compute_ns", int("Compute phase [ns]")),
                    ("write_ns", int("Write phase [ns]")),
                    ("busy_ns", int("read + compute + write [ns]")),
                ],
            ),
        ),
        (
            "flexlink.Mode",
            object(
                "flexlink.Mode",
                "The controller mode, written at the first cycle and at every change.",
                vec![
                    ("cycle", int("First cycle in this mode")),
                    ("mode", int("protocol::mode value")),
                    (
                        "name",
                        json!({"type": "string", "enum": ["IDLE", "APPROACH", "CONTACT", "REGULATE", "FAULT", "STOPPED", "UNKNOWN"]}),
                    ),
                ],
            ),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(v: f64) -> f64 {
        let s = serde_json::to_string(&Num(v)).unwrap();
        serde_json::from_str::<Num>(&s).unwrap().0
    }

    #[test]
    fn floats_round_trip_bit_exactly() {
        let odd_nan = f64::from_bits(0x7ff0_0000_0000_0abc);
        for v in [
            0.0,
            -0.0,
            0.1,
            1.0 / 3.0,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            -1.2345678901234567e-300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -f64::NAN,
            odd_nan,
        ] {
            assert_eq!(round(v).to_bits(), v.to_bits(), "{v:e}");
        }
        assert_eq!(serde_json::to_string(&Num(f64::NAN)).unwrap(), "\"NaN\"");
        assert!(serde_json::from_str::<Num>("\"nan\"").is_err());
        assert_eq!(serde_json::from_str::<Num>("3").unwrap().0, 3.0);
    }

    #[test]
    fn schemas_name_every_message_field() {
        let r = CycleRecord::default();
        let msgs = [
            serde_json::to_value(measurement_msg(&r)).unwrap(),
            serde_json::to_value(command_msg(&r)).unwrap(),
            serde_json::to_value(truth_msg(&r)).unwrap(),
            serde_json::to_value(timing_msg(&r)).unwrap(),
            serde_json::to_value(ModeOut {
                cycle: 0,
                mode: 0,
                name: "IDLE",
            })
            .unwrap(),
        ];
        for ((name, schema), msg) in schemas().iter().zip(&msgs) {
            let props = schema["properties"].as_object().unwrap();
            let fields = msg.as_object().unwrap();
            let mut a: Vec<&String> = props.keys().collect();
            let mut b: Vec<&String> = fields.keys().collect();
            a.sort();
            b.sort();
            assert_eq!(a, b, "{name}");
        }
    }
}
