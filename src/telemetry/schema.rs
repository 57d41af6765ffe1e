//! The MCAP channels of a recording, written once: one field table per
//! message, from which its CDR encoder, its CDR decoder, its ROS 2 message
//! definition, its CSV columns and the record's bit-exact equality all
//! come.
//!
//! Encoding choice: CDR (`message_encoding = "cdr"`, little-endian XCDR1,
//! as ROS 2 writes it) with one `ros2msg` schema per channel — one of
//! MCAP's well-known encodings, which Foxglove and PlotJuggler decode from
//! the schema in the file alone (no ROS installation), and Python reads
//! with `mcap-ros2-support`. It replaced JSON, which cost ≈ 1.2 kB per
//! cycle before compression and ≈ 265 B after: a binary layout is half the
//! size before compression, and its fixed offsets let zstd find the
//! repeated high bytes and zero channels of every cycle (see the crate's
//! README for the measured figure).
//!
//! Exactness: every float is its 8 IEEE bytes (`telemetry/cdr.rs`), so
//! NaN payloads, signed zeros and infinities come back bit for bit, and
//! the writer does no formatting at all. Arrays always hold all
//! [`MAX_CHANNELS`] entries (the unused ones included), so a record
//! round-trips exactly; `channels` says how many are valid.
//!
//! # The tables
//!
//! Each `message!` below is one channel. Its fields, in wire order, are
//!
//! - `head`: fields of the [`CycleRecord`] itself, `cycle` first in every
//!   message (the reader files a message under its cycle);
//! - `part`: the fields of one struct of the record (a protocol struct, or
//!   one the table defines, [`CycleTiming`]), each either recorded (a line
//!   of the table) or excluded with its reason (`except`). The macro
//!   builds the struct from every listed field, without `..`, so a field
//!   added to [`Measurement`], [`Command`] or [`PlantTruth`] stops the
//!   crate from compiling ("missing field `…` in initializer", in
//!   `every_field_is_recorded_or_excluded`) until it is recorded or
//!   excluded; the test `every_protocol_field_is_recorded_or_excluded`
//!   also checks that the listed fields tile the struct's layout byte for
//!   byte;
//! - `derived`: values computed from the record for other tools (the mode
//!   name, `busy_ns`, the truth flag), written and skipped when read back.
//!
//! A line is `name: type, "csv column", "comment [unit]";`: the type gives
//! the CDR encoding and the ROS 2 type, the comment is the line's comment
//! in the message definition (and the field's doc where the table defines
//! the struct), and the CSV column is `-` for none, with `{}` standing for
//! the channel number of an array.
//!
//! # Adding a field
//!
//! - A field of a protocol struct: one line in its message's table (or in
//!   its `except` list, with the reason).
//! - A per-cycle value of the controller (a tare offset, a noise σ, a
//!   health state): one line in the `/timing` table, which defines
//!   [`CycleTiming`]; the loop then fills it where it builds the record
//!   (`src/runtime.rs`, a literal without `..`, so the compiler points
//!   there). A field of [`CycleRecord`] itself goes in a `head`
//!   (`cycle_record_is_covered` fails to compile until it is somewhere).
//! - Then bump [`FORMAT_VERSION`](super::recorder::FORMAT_VERSION): the
//!   test `the_format_version_names_the_layout` fails on any change of the
//!   wire layout until the version and its fingerprint there are updated,
//!   and the reader refuses recordings of another version by name.
//!
//! The message descriptors are public but hidden from the docs: the
//! recording reader and the CSV export in `flexlink-tools` work from them,
//! so that the writer and the reader share one definition of every
//! message. They are not an API for anyone else.

use crate::protocol::{Command, MAX_CHANNELS, Measurement, PlantTruth, plant_status};

pub use super::cdr::{DecodeError, Value};
use super::cdr::{In, Out, Wire, WireIn};
use super::record::CycleRecord;

/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "cdr";
/// The schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// Where a field of a message comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[doc(hidden)]
pub enum Role {
    /// A field of the [`CycleRecord`] itself.
    Head,
    /// A field of the message's [`Part`].
    Part,
    /// Computed from the record; written, skipped when read back.
    Derived,
}

/// One field of a message, in wire order.
#[doc(hidden)]
pub struct Field {
    /// The field's name in the message definition.
    pub name: &'static str,
    /// Its ROS 2 type.
    pub ros_type: &'static str,
    /// Its comment in the message definition, with the unit.
    pub doc: &'static str,
    /// Its CSV column (`{}` stands for the channel of an array), if any.
    pub csv: Option<&'static str>,
    /// Where it comes from.
    pub role: Role,
    get: fn(&CycleRecord) -> Value,
    set: fn(&mut CycleRecord, &mut In<'_>) -> Result<(), DecodeError>,
}

impl Field {
    /// The field's value in `r`.
    pub fn value(&self, r: &CycleRecord) -> Value {
        (self.get)(r)
    }
}

/// The struct of the record a message carries the fields of.
#[doc(hidden)]
pub struct Part {
    /// The path of the struct in [`CycleRecord`] (`["measurement", "truth"]`).
    pub path: &'static [&'static str],
    /// The struct's name.
    pub type_name: &'static str,
    /// `size_of` the struct [bytes].
    pub size: usize,
    /// The fields not recorded in this message, and why.
    pub excluded: &'static [(&'static str, &'static str)],
    layout: fn() -> Vec<(&'static str, usize, usize)>,
}

impl Part {
    /// `(name, offset, size)` of every field the table decides on,
    /// recorded or excluded, as the compiler lays them out.
    pub fn layout(&self) -> Vec<(&'static str, usize, usize)> {
        (self.layout)()
    }
}

/// One channel of a recording.
#[doc(hidden)]
pub struct Message {
    /// The topic.
    pub topic: &'static str,
    /// The schema name (`flexlink/msg/…`).
    pub schema_name: &'static str,
    /// The first comment line of the definition.
    pub about: &'static str,
    /// The fields, in wire order.
    pub fields: &'static [Field],
    /// The struct whose fields the message carries, if any.
    pub part: Option<Part>,
    publish: fn(&CycleRecord) -> u64,
}

impl Message {
    /// The ROS 2 message definition (`ros2msg`), one line per field with
    /// its comment.
    pub fn definition(&self) -> String {
        let mut s = format!("# {}\n", self.about);
        for f in self.fields {
            s.push_str(&format!("{} {} # {}\n", f.ros_type, f.name, f.doc));
        }
        s
    }

    /// The message's MCAP `publish_time`: the stamp of its source.
    pub fn publish_time(&self, r: &CycleRecord) -> u64 {
        (self.publish)(r)
    }

    /// Encodes the message of `r` into `buf`.
    pub(crate) fn encode(&self, r: &CycleRecord, buf: &mut Vec<u8>) {
        let mut out = Out::start(buf);
        for f in self.fields {
            out.value(f.value(r));
        }
    }

    /// Decodes a message into the fields of `r` it carries; the others
    /// are left as they are. A message longer or shorter than the layout
    /// is an error.
    pub fn decode_into(&self, b: &[u8], r: &mut CycleRecord) -> Result<(), DecodeError> {
        let mut i = In::start(b)?;
        for f in self.fields {
            (f.set)(r, &mut i)?;
        }
        i.end(self.fields.last().map_or("the header", |f| f.name))
    }
}

/// The cycle a message belongs to (every message begins with it).
#[doc(hidden)]
pub fn cycle_of(b: &[u8]) -> Result<u64, DecodeError> {
    let mut i = In::start(b)?;
    u64::read(&mut i, "cycle")
}

/// `"-"` → no column.
const fn csv_column(s: &'static str) -> Option<&'static str> {
    match s.as_bytes() {
        b"-" => None,
        _ => Some(s),
    }
}

/// One channel's table → its topic constant and a module with its
/// [`Message`] (see the module doc for the grammar).
macro_rules! message {
    (@part) => { None };
    (@part $p:expr) => { Some($p) };

    // A part whose struct the table defines: the struct, then the table.
    (
        $(#[$mdoc:meta])*
        mod $m:ident, $tconst:ident = $topic:literal, $schema:literal, $about:literal;
        publish |$pr:ident| $pe:expr;
        head { cycle: $cdoc:literal; $($h:ident: $hty:ty, $hcsv:literal, $hdoc:literal;)* }
        part $($path:ident).+ : struct $pty:ident $sdoc:literal {
            $($f:ident: $fty:ty, $fcsv:literal, $fdoc:literal;)*
        }
        derived { $($d:ident: $dty:ty = |$dr:ident| $de:expr, $dcsv:literal, $ddoc:literal;)* }
    ) => {
        #[doc = $sdoc]
        ///
        /// Defined by its message table in `telemetry::schema`: a field is
        /// one line there.
        #[derive(Debug, Clone, Copy, PartialEq, Default)]
        pub struct $pty {
            $(#[doc = $fdoc] pub $f: $fty,)*
        }
        message! {
            $(#[$mdoc])*
            mod $m, $tconst = $topic, $schema, $about;
            publish |$pr| $pe;
            head { cycle: $cdoc; $($h: $hty, $hcsv, $hdoc;)* }
            part $($path).+ : $pty { $($f: $fty, $fcsv, $fdoc;)* } except {}
            derived { $($d: $dty = |$dr| $de, $dcsv, $ddoc;)* }
        }
    };

    (
        $(#[$mdoc:meta])*
        mod $m:ident, $tconst:ident = $topic:literal, $schema:literal, $about:literal;
        publish |$pr:ident| $pe:expr;
        head { cycle: $cdoc:literal; $($h:ident: $hty:ty, $hcsv:literal, $hdoc:literal;)* }
        $(part $($path:ident).+ : $pty:ident {
            $($f:ident: $fty:ty, $fcsv:literal, $fdoc:literal;)*
        } except {
            $($x:ident: $xwhy:literal;)*
        })?
        derived { $($d:ident: $dty:ty = |$dr:ident| $de:expr, $dcsv:literal, $ddoc:literal;)* }
    ) => {
        #[doc = concat!("Topic of the `", $schema, "` channel.")]
        pub const $tconst: &str = $topic;

        $(#[$mdoc])*
        #[doc(hidden)]
        pub mod $m {
            #[allow(unused_imports)]
            use super::*;

            $(
                fn part(r: &CycleRecord) -> &$pty {
                    &r.$($path).+
                }

                fn part_mut(r: &mut CycleRecord) -> &mut $pty {
                    &mut r.$($path).+
                }

                /// Every field of the struct, recorded or excluded, and no
                /// `..`: a field added to the struct stops compilation here
                /// ("missing field … in initializer") until the table
                /// records it or lists it in `except` with the reason.
                #[allow(dead_code)]
                fn every_field_is_recorded_or_excluded(p: &$pty) -> $pty {
                    $pty { $($f: p.$f,)* $($x: p.$x,)* }
                }

                fn layout() -> Vec<(&'static str, usize, usize)> {
                    let p = <$pty as Default>::default();
                    vec![
                        $((
                            stringify!($f),
                            core::mem::offset_of!($pty, $f),
                            core::mem::size_of_val(&p.$f),
                        ),)*
                        $((
                            stringify!($x),
                            core::mem::offset_of!($pty, $x),
                            core::mem::size_of_val(&p.$x),
                        ),)*
                    ]
                }
            )?

            /// The channel: its fields in wire order.
            pub const MESSAGE: Message = Message {
                topic: $topic,
                schema_name: $schema,
                about: $about,
                publish: {
                    fn publish($pr: &CycleRecord) -> u64 {
                        $pe
                    }
                    publish
                },
                fields: &[
                    Field {
                        name: "cycle",
                        ros_type: <u64 as Wire>::ROS,
                        doc: $cdoc,
                        csv: None,
                        role: Role::Head,
                        get: {
                            fn get(r: &CycleRecord) -> Value {
                                Wire::value(r.cycle)
                            }
                            get
                        },
                        set: {
                            fn set(r: &mut CycleRecord, i: &mut In<'_>) -> Result<(), DecodeError> {
                                r.cycle = WireIn::read(i, "cycle")?;
                                Ok(())
                            }
                            set
                        },
                    },
                    $(Field {
                        name: stringify!($h),
                        ros_type: <$hty as Wire>::ROS,
                        doc: $hdoc,
                        csv: csv_column($hcsv),
                        role: Role::Head,
                        get: {
                            fn get(r: &CycleRecord) -> Value {
                                Wire::value(r.$h)
                            }
                            get
                        },
                        set: {
                            fn set(r: &mut CycleRecord, i: &mut In<'_>) -> Result<(), DecodeError> {
                                r.$h = <$hty as WireIn>::read(i, stringify!($h))?;
                                Ok(())
                            }
                            set
                        },
                    },)*
                    $($(Field {
                        name: stringify!($f),
                        ros_type: <$fty as Wire>::ROS,
                        doc: $fdoc,
                        csv: csv_column($fcsv),
                        role: Role::Part,
                        get: {
                            fn get(r: &CycleRecord) -> Value {
                                Wire::value(part(r).$f)
                            }
                            get
                        },
                        set: {
                            fn set(r: &mut CycleRecord, i: &mut In<'_>) -> Result<(), DecodeError> {
                                part_mut(r).$f = <$fty as WireIn>::read(i, stringify!($f))?;
                                Ok(())
                            }
                            set
                        },
                    },)*)?
                    $(Field {
                        name: stringify!($d),
                        ros_type: <$dty as Wire>::ROS,
                        doc: $ddoc,
                        csv: csv_column($dcsv),
                        role: Role::Derived,
                        get: {
                            fn get($dr: &CycleRecord) -> Value {
                                let v: $dty = $de;
                                Wire::value(v)
                            }
                            get
                        },
                        set: {
                            fn set(_: &mut CycleRecord, i: &mut In<'_>) -> Result<(), DecodeError> {
                                <$dty as Wire>::skip(i, stringify!($d))
                            }
                            set
                        },
                    },)*
                ],
                part: message!(@part $(Part {
                    path: &[$(stringify!($path)),+],
                    type_name: stringify!($pty),
                    size: core::mem::size_of::<$pty>(),
                    excluded: &[$((stringify!($x), $xwhy)),*],
                    layout,
                })?),
            };
        }
    };
}

message! {
    /// `/measurement`: the sensor part of [`Measurement`].
    mod measurement, TOPIC_MEASUREMENT = "/measurement", "flexlink/msg/Measurement",
        "One plant measurement as the controller used it (protocol::Measurement without truth).";
    publish |r| r.measurement.stamp_ns;
    head { cycle: "control cycle number, strictly increasing"; }
    part measurement: Measurement {
        seq: u64, "-", "measurement sequence number, from 1";
        stamp_ns: u64, "stamp_ns", "plant time of the sample [ns]";
        command_seq: u64, "-", "seq of the last command the plant applied";
        theta: f64, "theta_rad", "joint angle [rad], + towards the surface";
        theta_dot: f64, "theta_dot_rad_s", "joint rate [rad/s]";
        force: f64, "force_N", "measured contact force [N], + in compression";
        v_ps: [f64; MAX_CHANNELS], "v_ps{}_V", "piezo sensor voltages [V]";
        channels: u32, "-", "number of valid piezo channels";
        status: u32, "status", "protocol::plant_status flags";
        watchdog_trips: u64, "watchdog_trips",
            "plant watchdog trips since the plant process started (protocol v2)";
    } except {
        truth: "recorded on /truth (flexlink/msg/PlantTruth)";
        readback_torque: "not recorded (format 4): the loop's readback interlock judges it (fault::READBACK)";
        readback_v_pa: "not recorded (format 4): the loop's readback interlock judges it (fault::READBACK)";
    }
    derived {}
}

message! {
    /// `/command`: the whole [`Command`].
    mod command, TOPIC_COMMAND = "/command", "flexlink/msg/Command",
        "The actuator command the controller sent (protocol::Command).";
    publish |r| r.command.stamp_ns;
    head { cycle: "control cycle number, strictly increasing"; }
    part command: Command {
        seq: u64, "-", "command sequence number, from 1";
        stamp_ns: u64, "-", "controller time of publication [ns]";
        measurement_seq: u64, "-", "seq of the measurement it answers";
        torque: f64, "torque_Nm", "joint torque request [N m], + towards the surface";
        v_pa: [f64; MAX_CHANNELS], "v_pa{}_V", "piezo actuator voltage requests [V]";
        channels: u32, "-", "number of valid piezo channels";
        enable: u32, "enable", "1: apply; 0: safe state (zero outputs)";
        mode: u32, "-", "controller mode (protocol::mode)";
        faults: u32, "faults", "latched protocol::fault flags";
    } except {}
    derived {}
}

message! {
    /// `/truth`: [`PlantTruth`] of the measurement.
    mod truth, TOPIC_TRUTH = "/truth", "flexlink/msg/PlantTruth",
        "Simulator ground truth beside the measurement (protocol::PlantTruth); zero from hardware.";
    publish |r| r.measurement.stamp_ns;
    head { cycle: "control cycle number, strictly increasing"; }
    part measurement.truth: PlantTruth {
        tip_y: f64, "tip_y_m", "tip displacement [m], + towards the surface";
        tip_y_dot: f64, "tip_y_dot_m_s", "tip velocity [m/s]";
        surface_y: f64, "surface_y_m", "surface position [m]";
        contact_force: f64, "truth_force_N", "exact Hertz contact force [N]";
        energy: f64, "energy_J", "mechanical energy [J]";
        piezo_energy_removed: f64, "piezo_energy_removed_J",
            "cumulative energy removed by the piezo actuators [J]";
        applied_torque: f64, "applied_torque_Nm", "joint torque actually applied [N m]";
        applied_v_pa: [f64; MAX_CHANNELS], "applied_v_pa{}_V",
            "piezo voltages actually applied [V]";
        contact_onsets: u32, "contact_onsets", "contact onsets since the run began";
        reserved: u32, "-", "padding, zero";
        last_onset_ns: u64, "last_onset_ns", "plant time of the last contact onset [ns], 0 if none";
    } except {}
    derived {
        valid: bool = |r| r.measurement.status & plant_status::TRUTH_VALID != 0, "truth_valid",
            "plant_status::TRUTH_VALID was set (the reader takes it from /measurement)";
    }
}

message! {
    /// `/timing`: [`CycleTiming`] and the controller time.
    mod timing, TOPIC_TIMING = "/timing", "flexlink/msg/Timing", "Timing of one control cycle.";
    publish |r| r.time_ns;
    head {
        cycle: "control cycle number, strictly increasing";
        // The CSV's time_ns and t_s columns come first, beside cycle.
        time_ns: u64, "-", "controller time of the cycle [ns] (= log_time)";
    }
    part timing: struct CycleTiming
        "What the controller measured of one cycle: how long its phases took [ns]." {
        wake_latency_ns: u64, "wake_latency_ns", "wake-up latency, woke - planned [ns]";
        read_ns: u64, "read_ns", "read phase: receive the measurement [ns]";
        compute_ns: u64, "compute_ns", "compute phase: supervisor and laws [ns]";
        write_ns: u64, "write_ns", "write phase: send the command [ns]";
        tare_offset_n: f64, "tare_offset_N", "force tare offset subtracted from the force [N] (running mean while the tare runs)";
        tare_sigma_n: f64, "tare_sigma_N", "force noise sigma measured by the tare [N]";
        tare_state: u32, "tare_state", "0 no tare yet, 1 running, 2 final";
        health: u32, "health", "health monitor's last window: 0 healthy, 1 saturation, 2 force band, 3 piezo RMS";
    }
    derived {
        busy_ns: u64 = |r| {
            let t = &r.timing;
            t.read_ns.saturating_add(t.compute_ns).saturating_add(t.write_ns)
        }, "-", "read + compute + write [ns]";
    }
}

message! {
    /// `/mode`: one message at the first cycle and at every change.
    mod mode, TOPIC_MODE = "/mode", "flexlink/msg/Mode",
        "The controller mode, written at the first cycle and at every change.";
    publish |r| r.time_ns;
    head {
        cycle: "first cycle in this mode";
        mode: u32, "mode", "protocol::mode value";
    }
    derived {
        name: &'static str = |r| crate::protocol::mode::tag(r.mode), "mode_name",
            "IDLE, APPROACH, CONTACT, REGULATE, FAULT, STOPPED or UNKNOWN";
    }
}

/// All topics of a recording, in channel order.
pub const TOPICS: [&str; 5] = [
    TOPIC_MEASUREMENT,
    TOPIC_COMMAND,
    TOPIC_TRUTH,
    TOPIC_TIMING,
    TOPIC_MODE,
];

/// The channels of a recording, in [`TOPICS`] order. All but [`MODE`]
/// carry one message per cycle.
#[doc(hidden)]
pub const MESSAGES: [&Message; 5] = [
    &measurement::MESSAGE,
    &command::MESSAGE,
    &truth::MESSAGE,
    &timing::MESSAGE,
    &mode::MESSAGE,
];

/// The index of `/mode` in [`MESSAGES`]: written at the first cycle and
/// on every change, carried forward when read.
#[doc(hidden)]
pub const MODE: usize = 4;

/// Every field of [`CycleRecord`] and no `..`: a field added to the
/// record stops compilation here until it is listed, and the test
/// `every_record_field_is_in_a_message` then wants it in a message's
/// `head` or `part`.
macro_rules! record_fields {
    ($($f:ident),* $(,)?) => {
        #[allow(dead_code)]
        fn cycle_record_is_covered(r: &CycleRecord) -> CycleRecord {
            CycleRecord { $($f: r.$f),* }
        }
        #[cfg(test)]
        const RECORD_FIELDS: &[&str] = &[$(stringify!($f)),*];
    };
}
record_fields!(cycle, time_ns, measurement, command, mode, timing);

#[cfg(test)]
mod tests {
    use super::super::recorder::FORMAT_VERSION;
    use super::*;

    /// A record with a distinct, non-zero, finite value in every field
    /// (literals without `..`: a new field must be given one here).
    fn full_record() -> CycleRecord {
        let f = |i: u32| 1.5 * f64::from(i) - 1e-7;
        let fs = |i: u32| core::array::from_fn(|k| f(i + k as u32) * 3.0);
        CycleRecord {
            cycle: 1_000_001,
            time_ns: 2_000_002,
            measurement: Measurement {
                seq: 3,
                stamp_ns: 4,
                command_seq: 5,
                theta: f(6),
                theta_dot: f(7),
                force: f(8),
                v_ps: fs(9),
                channels: 4,
                status: plant_status::TRUTH_VALID | plant_status::SIMULATED,
                watchdog_trips: 11,
                truth: PlantTruth {
                    tip_y: f(12),
                    tip_y_dot: f(13),
                    surface_y: f(14),
                    contact_force: f(15),
                    energy: f(16),
                    piezo_energy_removed: f(17),
                    applied_torque: f(18),
                    applied_v_pa: fs(19),
                    contact_onsets: 20,
                    reserved: 21,
                    last_onset_ns: 22,
                },
                readback_torque: 0.0,
                readback_v_pa: [0.0; MAX_CHANNELS],
            },
            command: Command {
                seq: 23,
                stamp_ns: 24,
                measurement_seq: 25,
                torque: f(26),
                v_pa: fs(27),
                channels: 3,
                enable: 1,
                mode: 2,
                faults: 29,
            },
            mode: 3,
            timing: CycleTiming {
                wake_latency_ns: 31,
                read_ns: 32,
                compute_ns: 33,
                write_ns: 34,
                tare_offset_n: f(35),
                tare_sigma_n: f(36),
                tare_state: 2,
                health: 3,
            },
        }
    }

    fn round_trip(r: &CycleRecord) -> CycleRecord {
        let mut back = CycleRecord::default();
        let mut buf = Vec::new();
        for m in MESSAGES {
            m.encode(r, &mut buf);
            assert_eq!(cycle_of(&buf).unwrap(), r.cycle, "{}", m.topic);
            m.decode_into(&buf, &mut back).unwrap();
        }
        back
    }

    #[test]
    fn every_protocol_field_is_recorded_or_excluded() {
        for m in MESSAGES {
            let Some(p) = &m.part else { continue };
            let mut layout = p.layout();
            layout.sort_by_key(|&(_, offset, _)| offset);
            // The decided fields tile the struct: none is left out.
            let mut at = 0;
            for &(name, offset, size) in &layout {
                assert_eq!(
                    offset, at,
                    "{}.{name}: a field of {} at offset {at} is neither recorded nor excluded",
                    p.type_name, p.type_name
                );
                at += size;
            }
            assert_eq!(
                at, p.size,
                "{}: the fields after offset {at} are neither recorded nor excluded",
                p.type_name
            );
            // Recorded fields are the table's part lines; exclusions have a
            // reason, and one that says "recorded on" names the message
            // whose part it is.
            let recorded: Vec<&str> = m
                .fields
                .iter()
                .filter(|f| f.role == Role::Part)
                .map(|f| f.name)
                .collect();
            assert_eq!(recorded.len() + p.excluded.len(), layout.len());
            for &(name, why) in p.excluded {
                assert!(!recorded.contains(&name), "{name} recorded and excluded");
                assert!(!why.trim().is_empty(), "{}.{name}: no reason", p.type_name);
                if let Some(rest) = why.strip_prefix("recorded on ") {
                    let topic = rest.split_whitespace().next().unwrap_or("");
                    let other = MESSAGES.iter().find(|o| o.topic == topic);
                    let path: Vec<&str> = p.path.iter().copied().chain([name]).collect();
                    assert!(
                        other.is_some_and(|o| o.part.as_ref().is_some_and(|q| q.path == path)),
                        "{}.{name} is said to be recorded on {topic}, whose part is not it",
                        p.type_name
                    );
                }
            }
        }
    }

    #[test]
    fn every_record_field_is_in_a_message() {
        for &name in RECORD_FIELDS {
            let head = MESSAGES.iter().any(|m| {
                m.fields
                    .iter()
                    .any(|f| f.role == Role::Head && f.name == name)
            });
            let part = MESSAGES
                .iter()
                .any(|m| m.part.as_ref().is_some_and(|p| p.path[0] == name));
            assert!(head || part, "CycleRecord.{name} is in no message");
        }
        for (m, topic) in MESSAGES.iter().zip(TOPICS) {
            assert_eq!(m.topic, topic);
            assert_eq!(m.fields[0].name, "cycle", "{topic}: cycle first");
        }
    }

    #[test]
    fn a_record_round_trips_through_its_messages() {
        let r = full_record();
        let back = round_trip(&r);
        // Derived equality: every field of every struct, whatever the
        // tables say.
        assert_eq!(back, r);
        assert!(back.bit_eq(&r));
        // Bit patterns: NaN payloads, signed zeros, infinities.
        let mut r = full_record();
        r.measurement.theta = f64::from_bits(0x7ff0_0000_0000_0abc);
        r.measurement.v_ps[7] = -0.0;
        r.measurement.force = f64::NEG_INFINITY;
        r.command.v_pa[0] = f64::from_bits(0xfff8_dead_beef_0001);
        let back = round_trip(&r);
        assert!(back.bit_eq(&r));
        assert_eq!(back.measurement.v_ps[7].to_bits(), (-0.0f64).to_bits());
        let mut other = back;
        other.measurement.watchdog_trips += 1;
        assert!(!other.bit_eq(&r), "bit_eq compares watchdog_trips");
    }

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
    fn definitions_are_ros2_messages_that_match_the_encoders() {
        let r = CycleRecord {
            mode: crate::protocol::mode::REGULATE,
            ..CycleRecord::default()
        };
        let mut buf = Vec::new();
        let mut columns = Vec::new();
        for m in MESSAGES {
            let def = m.definition();
            assert!(def.is_ascii(), "{}: ROS 2 definitions are ASCII", m.topic);
            m.encode(&r, &mut buf);
            assert_eq!(buf.len(), implied_size(&def, "REGULATE".len()), "{def}");
            let mut names = Vec::new();
            for f in m.fields {
                let ok = f.name.starts_with(|c: char| c.is_ascii_lowercase())
                    && f.name
                        .chars()
                        .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
                assert!(ok, "{}: field name {:?}", m.topic, f.name);
                assert!(!names.contains(&f.name), "{}: {} twice", m.topic, f.name);
                names.push(f.name);
                if let Some(c) = f.csv {
                    assert_eq!(
                        c.contains("{}"),
                        f.ros_type.ends_with(']'),
                        "{}: CSV column {c:?}: {{}} for the channel of an array, and only there",
                        f.name
                    );
                    assert!(!columns.contains(&c), "CSV column {c} twice");
                    columns.push(c);
                }
            }
        }
    }

    #[test]
    fn bad_messages_are_errors_that_name_the_field() {
        let r = full_record();
        let mut buf = Vec::new();
        measurement::MESSAGE.encode(&r, &mut buf);
        let mut back = CycleRecord::default();
        let e = measurement::MESSAGE
            .decode_into(&buf[..buf.len() - 1], &mut back)
            .unwrap_err();
        assert!(e.expected.starts_with("watchdog_trips"), "{e}");
        let mut long = buf.clone();
        long.extend_from_slice(&[0; 8]);
        let e = measurement::MESSAGE
            .decode_into(&long, &mut back)
            .unwrap_err();
        assert!(
            e.expected
                .contains("end of the message after watchdog_trips"),
            "{e}"
        );
        let e = measurement::MESSAGE
            .decode_into(b"{}", &mut back)
            .unwrap_err();
        assert!(e.expected.contains("CDR header"), "{e}");
        // A string without its NUL.
        mode::MESSAGE.encode(&r, &mut buf);
        let n = buf.len();
        buf[n - 1] = b'X';
        let e = mode::MESSAGE.decode_into(&buf, &mut back).unwrap_err();
        assert!(e.expected.contains("name: a NUL-terminated string"), "{e}");
    }

    /// FNV-1a of the wire layout: topics, schema names, field types and
    /// names in order (comments and CSV columns are not layout).
    fn layout_fingerprint() -> (String, u64) {
        let mut s = String::new();
        for m in MESSAGES {
            s.push_str(&format!("{} {}:", m.topic, m.schema_name));
            for f in m.fields {
                s.push_str(&format!(" {} {};", f.ros_type, f.name));
            }
            s.push('\n');
        }
        let h = s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        (s, h)
    }

    #[test]
    fn the_format_version_names_the_layout() {
        let (layout, h) = layout_fingerprint();
        // Version 3 added Measurement.watchdog_trips and put PlantTruth's
        // fields in the protocol's order; version 4 the force tare and the
        // health monitor's state on /timing.
        assert!(
            (FORMAT_VERSION, h) == ("4", 0xe8fd_4ea4_4d7c_586c),
            "the recording layout changed (fingerprint {h:#018x}, format version \
             {FORMAT_VERSION}):\n{layout}\nbump recorder::FORMAT_VERSION and put the new \
             version and fingerprint here"
        );
    }
}
