//! The payload tables of `docs/protocol.md`, read back for the tests that
//! hold the document, the Rust structs and the C header to one layout
//! (`tests/protocol_layout.rs`, `crates/driver-c/tests/header.rs`). One
//! parser, so the two tests cannot read the document differently.

/// One row of a payload table: `| offset | `name` | `type` | … |`.
#[derive(Debug, Clone, PartialEq)]
pub struct DocField {
    /// Byte offset as documented.
    pub offset: usize,
    /// Field name.
    pub name: String,
    /// Type as the document spells it (`f64`, `[f64; 8]`, `PlantTruth`).
    pub ty: String,
    /// Size in bytes of `ty`.
    pub size: usize,
}

/// A payload table and the "Size: N bytes, alignment A" under it.
#[derive(Debug, Clone, PartialEq)]
pub struct DocTable {
    /// The rows, in document order.
    pub rows: Vec<DocField>,
    /// The stated size in bytes.
    pub size: usize,
    /// The stated alignment in bytes, if the section states one.
    pub align: Option<usize>,
}

/// The size in bytes of a type as the document spells it; `named` sizes
/// the document's struct types (`PlantTruth`, `ParamValue`).
pub fn type_size(ty: &str, named: &dyn Fn(&str) -> Option<usize>) -> usize {
    match ty {
        "u8" => 1,
        "u32" | "i32" => 4,
        "u64" | "f64" => 8,
        _ => named(ty).unwrap_or_else(|| {
            let inner = ty
                .strip_prefix('[')
                .and_then(|t| t.strip_suffix(']'))
                .unwrap_or_else(|| panic!("unknown type {ty:?} in docs/protocol.md"));
            let (elem, n) = inner.split_once("; ").expect("[T; N]");
            type_size(elem, named) * n.parse::<usize>().expect("array length")
        }),
    }
}

/// The table under "### `name`" in `doc` (the text of docs/protocol.md).
pub fn doc_table(doc: &str, name: &str, named: &dyn Fn(&str) -> Option<usize>) -> DocTable {
    let heading = format!("### `{name}`");
    let start = doc
        .find(&heading)
        .unwrap_or_else(|| panic!("docs/protocol.md has no section {heading}"));
    let body = &doc[start + heading.len()..];
    let body = &body[..body.find("\n#").unwrap_or(body.len())];
    let size_line = body
        .split("Size: ")
        .nth(1)
        .unwrap_or_else(|| panic!("{name}: no 'Size: N bytes' in docs/protocol.md"));
    let size = size_line
        .split_whitespace()
        .next()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{name}: 'Size:' is not followed by a number"));
    let align = size_line.split("alignment ").nth(1).and_then(|a| {
        a.split(|c: char| !c.is_ascii_digit())
            .next()
            .and_then(|d| d.parse().ok())
    });
    let rows = body
        .lines()
        .filter_map(|line| {
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            let offset = cells.get(1)?.parse::<usize>().ok()?;
            let strip = |s: &str| s.trim_matches('`').to_owned();
            let ty = strip(cells[3]);
            Some(DocField {
                offset,
                name: strip(cells[2]),
                size: type_size(&ty, named),
                ty,
            })
        })
        .collect();
    DocTable { rows, size, align }
}
