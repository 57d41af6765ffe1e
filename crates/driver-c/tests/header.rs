//! `include/flexlink_driver.h` is what cbindgen makes of the sources now,
//! and C lays its structs out as Rust and docs/protocol.md do.
//!
//! Regenerate the header after a change to the wire types (or to the C
//! entry points) with
//!
//! ```sh
//! FLEXLINK_BLESS_HEADER=1 cargo test --release -p flexlink-driver-c --test header
//! ```

use std::path::{Path, PathBuf};

fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn header_path() -> PathBuf {
    crate_dir().join("include/flexlink_driver.h")
}

/// The items of the protocol crate that a C driver needs, each with its
/// doc comment and attributes, as they stand in `crates/protocol/src/lib.rs`
/// (rustfmt's layout: an item's docs and attributes directly above it, a
/// struct closed by `}` in column 0). The rest of the crate (service
/// names, the control request, mode and fault tables, the iceoryx2 helpers)
/// stays out of the header: the kit handles the services, and their
/// constants' short names (`IDLE`, `SET`, …) would litter a C namespace.
const WIRE_ITEMS: [&str; 5] = [
    "pub const MAX_CHANNELS:",
    "pub const PROTOCOL_VERSION:",
    "pub struct PlantTruth {",
    "pub struct Measurement {",
    "pub struct Command {",
];

fn wire_items(lib: &str) -> String {
    let lines: Vec<&str> = lib.lines().collect();
    let mut out = String::new();
    for start in WIRE_ITEMS {
        let at = lines
            .iter()
            .position(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("crates/protocol/src/lib.rs has no line {start:?}"));
        let mut first = at;
        while first > 0 && {
            let l = lines[first - 1].trim_start();
            l.starts_with("///") || l.starts_with("#[")
        } {
            first -= 1;
        }
        let last = if start.ends_with('{') {
            at + lines[at..]
                .iter()
                .position(|l| *l == "}")
                .unwrap_or_else(|| panic!("{start:?}: no closing brace"))
        } else {
            at
        };
        for l in &lines[first..=last] {
            out += l;
            out.push('\n');
        }
        out.push('\n');
    }
    out
}

/// The header cbindgen generates from the protocol crate's wire types
/// ([`WIRE_ITEMS`]) and this crate's entry points, with `cbindgen.toml`.
fn generate() -> String {
    let dir = crate_dir();
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let lib = std::fs::read_to_string(dir.join("../protocol/src/lib.rs")).unwrap();
    let wire = out_dir("header").join("wire.rs");
    std::fs::write(&wire, wire_items(&lib)).unwrap();
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(&wire)
        .with_src(dir.join("src/lib.rs"))
        .generate()
        .expect("cbindgen");
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).expect("UTF-8 header")
}

#[test]
fn the_committed_header_is_what_cbindgen_generates() {
    let generated = generate();
    let path = header_path();
    if std::env::var_os("FLEXLINK_BLESS_HEADER").is_some() {
        std::fs::write(&path, &generated).expect("write the header");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "{} is not what cbindgen generates from the sources now; regenerate it with\n    \
         FLEXLINK_BLESS_HEADER=1 cargo test --release -p flexlink-driver-c --test header\n\
         and commit it. cbindgen now says:\n{generated}",
        path.display()
    );
}

/// The fields of every `typedef struct NAME { … } NAME;` in the header, in
/// order: (struct, fields).
fn header_structs(header: &str) -> Vec<(String, Vec<String>)> {
    let mut out = Vec::new();
    let mut lines = header.lines().map(str::trim);
    while let Some(line) = lines.next() {
        let Some(name) = line
            .strip_prefix("typedef struct ")
            .and_then(|l| l.strip_suffix(" {"))
        else {
            continue;
        };
        let mut fields = Vec::new();
        for l in lines.by_ref() {
            if l.starts_with('}') {
                break;
            }
            if l.is_empty() || l.starts_with("//") || l.starts_with("/*") || l.starts_with('*') {
                continue;
            }
            // `type name;`, `type *name;` or `type name[N];`
            let decl = l.trim_end_matches(';');
            let decl = decl.split('[').next().unwrap_or(decl);
            let field = decl
                .rsplit([' ', '*'])
                .next()
                .unwrap_or_else(|| panic!("{name}: cannot read the field in {l:?}"));
            fields.push(field.to_owned());
        }
        out.push((name.to_owned(), fields));
    }
    out
}

/// One struct as the C compiler lays it out: size, alignment, and
/// (field, offset, size) in order.
#[derive(Debug)]
struct CLayout {
    size: usize,
    align: usize,
    fields: Vec<(String, usize, usize)>,
}

/// Compiles a program against the committed header with `cc` that prints
/// every struct's layout, runs it and reads its output.
fn c_layouts() -> std::collections::BTreeMap<String, CLayout> {
    let header = std::fs::read_to_string(header_path()).expect("the header");
    let structs = header_structs(&header);
    assert!(
        structs.len() >= 6,
        "expected the wire types and the driver structs in the header, found {structs:?}"
    );
    let mut c = String::from(
        "#include <stdio.h>\n#include <stddef.h>\n#include \"flexlink_driver.h\"\nint main(void) {\n",
    );
    for (s, fields) in &structs {
        c += &format!("  printf(\"{s} %zu %zu\\n\", sizeof({s}), _Alignof({s}));\n");
        for f in fields {
            c += &format!(
                "  printf(\"{s}.{f} %zu %zu\\n\", offsetof({s}, {f}), sizeof((({s} *)0)->{f}));\n"
            );
        }
    }
    c += "  return 0;\n}\n";
    let dir = out_dir("layout");
    let src = dir.join("layout.c");
    let exe = dir.join("layout");
    std::fs::write(&src, c).unwrap();
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let out = std::process::Command::new(&cc)
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
        .arg(crate_dir().join("include"))
        .arg("-o")
        .arg(&exe)
        .arg(&src)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cc} (a C compiler is needed): {e}"));
    assert!(
        out.status.success(),
        "{cc} rejected the header:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = std::process::Command::new(&exe).output().unwrap();
    assert!(run.status.success());
    let mut layouts = std::collections::BTreeMap::new();
    for line in String::from_utf8(run.stdout).unwrap().lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        let (a, b): (usize, usize) = (w[1].parse().unwrap(), w[2].parse().unwrap());
        match w[0].split_once('.') {
            None => {
                layouts.insert(
                    w[0].to_owned(),
                    CLayout {
                        size: a,
                        align: b,
                        fields: Vec::new(),
                    },
                );
            }
            Some((s, f)) => layouts
                .get_mut(s)
                .unwrap()
                .fields
                .push((f.to_owned(), a, b)),
        }
    }
    layouts
}

/// A directory for this test's files under the target directory.
fn out_dir(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target = exe
        .ancestors()
        .find(|p| p.file_name().is_some_and(|n| n == "target"))
        .map(Path::to_path_buf)
        .unwrap_or_else(std::env::temp_dir);
    let dir = target.join("flexlink-driver-c").join(name);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[path = "../../../tests/common/protocol_doc.rs"]
mod protocol_doc;

/// The rows (field, offset, size) of the table under "### `name`" in
/// docs/protocol.md, and its stated size.
fn doc_table(name: &str) -> (Vec<(String, usize, usize)>, usize) {
    let doc = std::fs::read_to_string(crate_dir().join("../../docs/protocol.md")).unwrap();
    let named = |ty: &str| (ty == "PlantTruth").then(size_of::<flexlink_driver::PlantTruth>);
    let t = protocol_doc::doc_table(&doc, name, &named);
    let rows = t
        .rows
        .into_iter()
        .map(|f| (f.name, f.offset, f.size))
        .collect();
    (rows, t.size)
}

#[test]
fn c_lays_out_the_wire_types_as_the_protocol_document_and_rust_do() {
    use flexlink_driver::{Command, Measurement, PlantTruth};
    let c = c_layouts();
    for (c_name, doc_name, size, align) in [
        (
            "FlexlinkMeasurement",
            "Measurement",
            size_of::<Measurement>(),
            align_of::<Measurement>(),
        ),
        (
            "FlexlinkCommand",
            "Command",
            size_of::<Command>(),
            align_of::<Command>(),
        ),
        (
            "FlexlinkPlantTruth",
            "PlantTruth",
            size_of::<PlantTruth>(),
            align_of::<PlantTruth>(),
        ),
    ] {
        let l = c
            .get(c_name)
            .unwrap_or_else(|| panic!("{c_name} missing from the header"));
        let (rows, doc_size) = doc_table(doc_name);
        assert_eq!(
            l.fields, rows,
            "{c_name}: (field, offset, size) in C against docs/protocol.md's {doc_name} table"
        );
        assert_eq!((l.size, l.align), (size, align), "{c_name}: C against Rust");
        assert_eq!(l.size, doc_size, "{c_name}: C against the documented size");
    }
}

#[test]
fn c_lays_out_the_driver_structs_as_rust_does() {
    use core::mem::offset_of;
    use flexlink_driver_c::{FlexlinkDriverCallbacks, FlexlinkDriverOptions, FlexlinkTick};
    macro_rules! rust {
        ($t:ty { $($f:ident),* $(,)? }) => {{
            let v: $t = unsafe_zeroed::<$t>();
            (
                size_of::<$t>(),
                align_of::<$t>(),
                vec![$((stringify!($f).to_owned(), offset_of!($t, $f), size_of_val(&v.$f))),*],
            )
        }};
    }
    /// An all-zero value: every field of these structs is an integer, a
    /// float, a raw pointer or an `Option` of a function pointer, for which
    /// zero is valid (0, 0.0, NULL, None).
    fn unsafe_zeroed<T>() -> T {
        // SAFETY: see above; called only for the three structs below.
        unsafe { core::mem::zeroed() }
    }
    let c = c_layouts();
    let expected = [
        (
            "FlexlinkTick",
            rust!(FlexlinkTick {
                periods,
                held,
                period_ns,
                stamp_ns,
                now_ns
            }),
        ),
        (
            "FlexlinkDriverOptions",
            rust!(FlexlinkDriverOptions {
                prefix,
                iceoryx_config,
                node_name,
                rate_hz,
                watchdog_timeout_s,
                lockstep,
                channels,
                rt_priority,
                rt_cpu,
                rt_lock_memory,
                rt_require
            }),
        ),
        (
            "FlexlinkDriverCallbacks",
            rust!(FlexlinkDriverCallbacks {
                read,
                apply,
                safe_state,
                user
            }),
        ),
    ];
    for (name, (size, align, fields)) in expected {
        let l = c
            .get(name)
            .unwrap_or_else(|| panic!("{name} missing from the header"));
        assert_eq!(
            l.fields, fields,
            "{name}: (field, offset, size) in C against Rust"
        );
        assert_eq!(
            (l.size, l.align),
            (size, align),
            "{name}: size and alignment"
        );
    }
}
