//! The CDR primitives of a recording: little-endian plain CDR (XCDR1, as
//! ROS 2 writes it), each primitive aligned to its size from the end of
//! the 4-byte encapsulation header; strings as a `u32` length (with the
//! NUL) and the bytes with their NUL.
//!
//! Only the types a recording uses are here, each with its ROS 2 type name
//! ([`Wire::ROS`]), so that a message table names a Rust type and gets its
//! encoding, its decoding and its line of the message definition from it.
//! Floats are their 8 IEEE bytes: NaN payloads, signed zeros and
//! infinities come back bit for bit, and the writer formats nothing.

use crate::protocol::MAX_CHANNELS;

/// The CDR encapsulation header: little-endian plain CDR, no options.
pub(crate) const HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a message did not decode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeError {
    /// What was expected (a field, the header, the end of the message).
    pub expected: String,
    /// What came.
    pub found: String,
}

impl core::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "expected {}, found {}", self.expected, self.found)
    }
}

impl std::error::Error for DecodeError {}

/// A field's value as the recording holds it: what the writer encodes,
/// the CSV prints and [`crate::telemetry::CycleRecord::bit_eq`] compares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// `uint64`.
    U64(u64),
    /// `uint32`.
    U32(u32),
    /// `float64`.
    F64(f64),
    /// `float64[MAX_CHANNELS]`: all channels, the unused ones included.
    F64s([f64; MAX_CHANNELS]),
    /// `bool`.
    Bool(bool),
    /// `string`.
    Str(&'static str),
}

impl Value {
    /// Equality comparing floats by their bits (NaN payloads, signed
    /// zeros), as a bit-exact replay must.
    pub fn bit_eq(&self, other: &Value) -> bool {
        match (self, other) {
            (Value::F64(a), Value::F64(b)) => a.to_bits() == b.to_bits(),
            (Value::F64s(a), Value::F64s(b)) => {
                a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
            }
            (a, b) => a == b,
        }
    }

    fn put(&self, out: &mut Out<'_>) {
        match *self {
            Value::U64(v) => out.u64(v),
            Value::U32(v) => out.u32(v),
            Value::F64(v) => out.u64(v.to_bits()),
            Value::F64s(v) => v.iter().for_each(|x| out.u64(x.to_bits())),
            Value::Bool(v) => out.0.push(u8::from(v)),
            Value::Str(s) => {
                out.u32(s.len() as u32 + 1);
                out.0.extend_from_slice(s.as_bytes());
                out.0.push(0);
            }
        }
    }
}

/// Appends CDR primitives to a message.
pub(crate) struct Out<'a>(&'a mut Vec<u8>);

impl Out<'_> {
    /// Clears `buf` and writes the encapsulation header.
    pub(crate) fn start(buf: &mut Vec<u8>) -> Out<'_> {
        buf.clear();
        buf.extend_from_slice(&HEADER);
        Out(buf)
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - HEADER.len()).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u64(&mut self, v: u64) {
        self.align(8);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// Appends `v`.
    pub(crate) fn value(&mut self, v: Value) {
        v.put(self);
    }
}

/// Reads CDR primitives with the writer's alignment.
pub(crate) struct In<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> In<'a> {
    /// Checks the encapsulation header.
    pub(crate) fn start(buf: &'a [u8]) -> Result<Self, DecodeError> {
        if buf.len() < HEADER.len() || buf[..HEADER.len()] != HEADER {
            return Err(DecodeError {
                expected: "the little-endian CDR header 00 01 00 00".into(),
                found: format!("{:02x?}", &buf[..buf.len().min(HEADER.len())]),
            });
        }
        Ok(Self {
            buf,
            at: HEADER.len(),
        })
    }

    /// `n` bytes aligned to `align`, for the field `what`.
    fn take(&mut self, n: usize, align: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        while !(self.at - HEADER.len()).is_multiple_of(align) {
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
        let b = self.take(8, 8, what)?;
        Ok(u64::from_le_bytes(b.try_into().unwrap_or_default()))
    }

    fn u32(&mut self, what: &str) -> Result<u32, DecodeError> {
        let b = self.take(4, 4, what)?;
        Ok(u32::from_le_bytes(b.try_into().unwrap_or_default()))
    }

    /// Checks that the message ends after `last`, its last field.
    pub(crate) fn end(&self, last: &str) -> Result<(), DecodeError> {
        if self.at == self.buf.len() {
            return Ok(());
        }
        Err(DecodeError {
            expected: format!("the end of the message after {last} at offset {}", self.at),
            found: format!(
                "{} more bytes (a message of another layout)",
                self.buf.len() - self.at
            ),
        })
    }
}

/// A Rust type a recording encodes: its ROS 2 type and its [`Value`].
pub(crate) trait Wire: Copy {
    /// The ROS 2 message type (`uint64`, `float64[8]`, …).
    const ROS: &'static str;
    /// The value, for the encoder and the CSV.
    fn value(self) -> Value;
    /// Reads past one encoded value, for a field that is written for
    /// other tools and not read back (a derived field).
    fn skip(i: &mut In<'_>, what: &str) -> Result<(), DecodeError>;
}

/// A [`Wire`] type that decodes back into the record.
pub(crate) trait WireIn: Wire {
    /// Reads one value of the field `what`.
    fn read(i: &mut In<'_>, what: &str) -> Result<Self, DecodeError>;
}

macro_rules! wire {
    ($t:ty, $ros:literal, |$v:ident| $value:expr, |$i:ident, $w:ident| $read:expr) => {
        impl Wire for $t {
            const ROS: &'static str = $ros;
            fn value(self) -> Value {
                let $v = self;
                $value
            }
            fn skip(i: &mut In<'_>, what: &str) -> Result<(), DecodeError> {
                <$t as WireIn>::read(i, what).map(drop)
            }
        }
        impl WireIn for $t {
            fn read($i: &mut In<'_>, $w: &str) -> Result<Self, DecodeError> {
                $read
            }
        }
    };
}

wire!(u64, "uint64", |v| Value::U64(v), |i, w| i.u64(w));
wire!(u32, "uint32", |v| Value::U32(v), |i, w| i.u32(w));
wire!(f64, "float64", |v| Value::F64(v), |i, w| i
    .u64(w)
    .map(f64::from_bits));
wire!(bool, "bool", |v| Value::Bool(v), |i, w| Ok(i
    .take(1, 1, w)?[0]
    != 0));
wire!(
    [f64; MAX_CHANNELS],
    "float64[8]",
    |v| Value::F64s(v),
    |i, w| {
        let mut a = [0.0; MAX_CHANNELS];
        for x in &mut a {
            *x = f64::from_bits(i.u64(w)?);
        }
        Ok(a)
    }
);
// The ROS type above spells the array length out.
const _: () = assert!(MAX_CHANNELS == 8);

impl Wire for &'static str {
    const ROS: &'static str = "string";
    fn value(self) -> Value {
        Value::Str(self)
    }
    fn skip(i: &mut In<'_>, what: &str) -> Result<(), DecodeError> {
        let n = i.u32(what)? as usize;
        let s = i.take(n, 1, what)?;
        if s.last() != Some(&0) {
            return Err(DecodeError {
                expected: format!("{what}: a NUL-terminated string"),
                found: format!("{n} bytes without a final NUL"),
            });
        }
        Ok(())
    }
}
