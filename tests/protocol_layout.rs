//! `docs/protocol.md` against the protocol crate
//! (`crates/protocol/src/lib.rs`): every payload table in the document must
//! list exactly the struct's fields, in order, with the
//! offsets, types and total size the compiler gives them, and the fields
//! must tile the struct without padding. A foreign driver is written from
//! that document, so a drift between the two is a protocol bug.

use core::mem::{align_of, offset_of, size_of, size_of_val};

use flexlink::protocol::{
    Command, ControlRequest, ControlResponse, ControllerStatus, Measurement, ParamValue, PlantTruth,
};
use iceoryx2::prelude::ZeroCopySend;

const DOC: &str = include_str!("../docs/protocol.md");

#[path = "common/protocol_doc.rs"]
mod protocol_doc;
use protocol_doc::DocField as Field;

macro_rules! layout {
    ($t:ty { $($f:ident : $ty:literal),* $(,)? }) => {{
        let v = <$t>::default();
        vec![$(Field {
            offset: offset_of!($t, $f),
            name: stringify!($f).to_owned(),
            ty: $ty.to_owned(),
            size: size_of_val(&v.$f),
        }),*]
    }};
}

/// The document's struct types, by the compiler's sizes.
fn named(ty: &str) -> Option<usize> {
    match ty {
        "PlantTruth" => Some(size_of::<PlantTruth>()),
        "ParamValue" => Some(size_of::<ParamValue>()),
        _ => None,
    }
}

/// The rows of the table under "### `name`", and the "Size: N bytes,
/// alignment A" it states.
fn doc_table(name: &str) -> (Vec<Field>, usize, usize) {
    let t = protocol_doc::doc_table(DOC, name, &named);
    let align = t
        .align
        .unwrap_or_else(|| panic!("{name}: no 'alignment A' after 'Size:'"));
    (t.rows, t.size, align)
}

fn check<T>(name: &str, expected: Vec<Field>) {
    let (rows, size, align) = doc_table(name);
    assert_eq!(
        rows, expected,
        "{name}: docs/protocol.md table vs crates/protocol/src/lib.rs"
    );
    assert_eq!(size, size_of::<T>(), "{name}: documented size");
    assert_eq!(align, align_of::<T>(), "{name}: documented alignment");
    let mut end = 0;
    for f in &expected {
        assert_eq!(f.offset, end, "{name}.{}: padding before it", f.name);
        end = f.offset + f.size;
    }
    assert_eq!(end, size_of::<T>(), "{name}: padding at the end");
}

#[test]
fn measurement_table_matches() {
    check::<Measurement>(
        "Measurement",
        layout!(Measurement {
            seq: "u64",
            stamp_ns: "u64",
            command_seq: "u64",
            theta: "f64",
            theta_dot: "f64",
            force: "f64",
            v_ps: "[f64; 8]",
            channels: "u32",
            status: "u32",
            watchdog_trips: "u64",
            truth: "PlantTruth",
            readback_torque: "f64",
            readback_v_pa: "[f64; 8]",
        }),
    );
}

#[test]
fn plant_truth_table_matches() {
    check::<PlantTruth>(
        "PlantTruth",
        layout!(PlantTruth {
            tip_y: "f64",
            tip_y_dot: "f64",
            surface_y: "f64",
            contact_force: "f64",
            energy: "f64",
            piezo_energy_removed: "f64",
            applied_torque: "f64",
            applied_v_pa: "[f64; 8]",
            contact_onsets: "u32",
            reserved: "u32",
            last_onset_ns: "u64",
        }),
    );
}

#[test]
fn command_table_matches() {
    check::<Command>(
        "Command",
        layout!(Command {
            seq: "u64",
            stamp_ns: "u64",
            measurement_seq: "u64",
            torque: "f64",
            v_pa: "[f64; 8]",
            channels: "u32",
            enable: "u32",
            mode: "u32",
            faults: "u32",
        }),
    );
}

#[test]
fn status_table_matches() {
    check::<ControllerStatus>(
        "ControllerStatus",
        layout!(ControllerStatus {
            seq: "u64",
            stamp_ns: "u64",
            cycles: "u64",
            overruns: "u64",
            rejected_measurements: "u64",
            rate_hz: "f64",
            latency_ns: "[u64; 4]",
            worst_latency_ns: "u64",
            worst_cycle: "u64",
            f_d: "f64",
            kpf: "f64",
            mode: "u32",
            faults: "u32",
            first_fault: "u32",
            structural_enabled: "u32",
            recorded_cycles: "u64",
            recorder_lost_cycles: "u64",
            preflight_latency_ns: "[u64; 4]",
            preflight_limit_ns: "u64",
            recorder_errno: "i32",
            preflight: "u32",
            tare_offset: "f64",
            tare_sigma: "f64",
            contact_threshold: "f64",
            health_alarms: "u64",
            tare_state: "u32",
            health: "u32",
            degraded: "u32",
            reserved: "u32",
            identify_cycle: "u64",
            identify_total: "u64",
            link_seq_gaps: "u64",
            link_repeated_stamps: "u64",
            link_double_answers: "u64",
            readback_samples: "u64",
        }),
    );
}

#[test]
fn control_tables_match() {
    check::<ControlRequest>(
        "ControlRequest",
        layout!(ControlRequest {
            kind: "u32",
            count: "u32",
            deadline_ns: "u64",
            params: "[ParamValue; 3]",
        }),
    );
    check::<ParamValue>(
        "ParamValue",
        layout!(ParamValue {
            param: "u32",
            reserved: "u32",
            value: "f64",
        }),
    );
    check::<ControlResponse>(
        "ControlResponse",
        layout!(ControlResponse {
            outcome: "u32",
            mode: "u32",
            f_d: "f64",
            kpf: "f64",
            structural_enabled: "u32",
            message_len: "u32",
            message: "[u8; 160]",
        }),
    );
}

#[test]
fn type_names_are_documented() {
    // SAFETY: `type_name` only returns the static name set by the derive.
    let names = unsafe {
        [
            <PlantTruth as ZeroCopySend>::type_name(),
            <Measurement as ZeroCopySend>::type_name(),
            <Command as ZeroCopySend>::type_name(),
            <ControllerStatus as ZeroCopySend>::type_name(),
            <ControlRequest as ZeroCopySend>::type_name(),
            <ControlResponse as ZeroCopySend>::type_name(),
            <ParamValue as ZeroCopySend>::type_name(),
        ]
    };
    for name in names {
        assert!(
            name.ends_with(&format!("/v{}", flexlink::protocol::PROTOCOL_VERSION)),
            "{name}: the type name carries the protocol version"
        );
        if name.contains("plant-truth") {
            continue; // embedded, never a service payload
        }
        assert!(
            DOC.contains(&format!("`{name}`")),
            "docs/protocol.md does not name the type {name}"
        );
    }
    // The example a C driver copies: name, size and alignment of the
    // measurement, and the user header.
    let example = format!(
        "`\"{}\"`, {}, {}",
        // SAFETY: type_name only reads the name the derive stored; it is
        // unsafe because implementing it wrongly breaks iceoryx2's checks.
        unsafe { <Measurement as ZeroCopySend>::type_name() },
        size_of::<Measurement>(),
        align_of::<Measurement>()
    );
    assert!(
        DOC.contains(&example),
        "docs/protocol.md lacks the type example {example}"
    );
    assert!(DOC.contains("`\"()\"`, 0, 1"), "the user header example");
    assert!(
        DOC.contains(&format!(
            "# The flexlink protocol (v{})",
            flexlink::protocol::PROTOCOL_VERSION
        )),
        "the title names the protocol version"
    );
}

/// Whether some table row reads `| value | `name` | ...`.
fn has_row(value: u32, name: &str) -> bool {
    DOC.lines().any(|line| {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        cells.len() > 3
            && cells[1].parse::<u32>().ok() == Some(value)
            && cells[2] == format!("`{name}`")
    })
}

#[test]
fn flag_and_enum_tables_match() {
    use flexlink::protocol::{fault, mode, outcome, param, plant_status, request_kind};
    let bit = |flag: u32| flag.trailing_zeros();
    let rows: &[(u32, &str)] = &[
        (bit(plant_status::ACTUATORS_ENABLED), "ACTUATORS_ENABLED"),
        (bit(plant_status::WATCHDOG_TRIPPED), "WATCHDOG_TRIPPED"),
        (bit(plant_status::SIMULATED), "SIMULATED"),
        (bit(plant_status::TRUTH_VALID), "TRUTH_VALID"),
        (bit(plant_status::LOCKSTEP), "LOCKSTEP"),
        (bit(plant_status::FINISHED), "FINISHED"),
        (bit(fault::STALE_MEASUREMENT), "STALE_MEASUREMENT"),
        (bit(fault::INVALID_MEASUREMENT), "INVALID_MEASUREMENT"),
        (bit(fault::SEQUENCE), "SEQUENCE"),
        (bit(fault::FORCE_LIMIT), "FORCE_LIMIT"),
        (bit(fault::TORQUE_LIMIT), "TORQUE_LIMIT"),
        (bit(fault::VOLTAGE_LIMIT), "VOLTAGE_LIMIT"),
        (bit(fault::CHANNEL_MISMATCH), "CHANNEL_MISMATCH"),
        (bit(fault::PLANT_WATCHDOG), "PLANT_WATCHDOG"),
        (bit(fault::NON_FINITE_OUTPUT), "NON_FINITE_OUTPUT"),
        (bit(fault::FORCE_SENSOR), "FORCE_SENSOR"),
        (bit(fault::LIMIT_CYCLE), "LIMIT_CYCLE"),
        (bit(fault::IDENTIFY_GUARD), "IDENTIFY_GUARD"),
        (mode::IDLE, "IDLE"),
        (mode::APPROACH, "APPROACH"),
        (mode::CONTACT, "CONTACT"),
        (mode::REGULATE, "REGULATE"),
        (mode::FAULT, "FAULT"),
        (mode::STOPPED, "STOPPED"),
        (mode::IDENTIFY, "IDENTIFY"),
        (request_kind::START, "START"),
        (request_kind::STOP, "STOP"),
        (request_kind::RESET, "RESET"),
        (request_kind::SET, "SET"),
        (request_kind::GET, "GET"),
        (request_kind::IDENTIFY, "IDENTIFY"),
        (param::FORCE_DESIRED, "FORCE_DESIRED"),
        (param::KPF, "KPF"),
        (param::STRUCTURAL, "STRUCTURAL"),
        (outcome::REFUSED, "REFUSED"),
        (outcome::APPLIED, "APPLIED"),
        (outcome::EXPIRED, "EXPIRED"),
        (outcome::UNKNOWN, "UNKNOWN"),
    ];
    for &(v, name) in rows {
        assert!(
            has_row(v, name),
            "docs/protocol.md lacks the row | {v} | `{name}` |"
        );
    }
}
