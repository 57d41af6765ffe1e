//! Numbers in messages. A reason must fit the 160-byte operator reply and
//! read the way it was typed, so values are printed compactly ([`Compact`]:
//! `1e308`, not 309 digits) and computed limits to four significant
//! digits ([`Compact4`]). Every message of the config, the supervisor and
//! the controller formats its numbers through these.

use std::fmt;

/// A number printed compactly for a message: plain for moderate values
/// (`0.2`, `2`, `150`), with an exponent otherwise (`1e308`, `2.5e-7`), in
/// the shortest form that reads back to the same value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compact(pub f64);

impl fmt::Display for Compact {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        let a = x.abs();
        if x == 0.0 || !x.is_finite() || (1e-4..1e6).contains(&a) {
            write!(f, "{x}")
        } else {
            write!(f, "{x:e}")
        }
    }
}

/// A limit printed to four significant digits, compactly (`0.3927`,
/// `3.2e-6`): a stability limit is a computed figure, not a typed one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compact4(pub f64);

impl fmt::Display for Compact4 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.0.abs();
        if self.0 == 0.0 || !self.0.is_finite() || (1e-3..1e6).contains(&a) {
            write!(f, "{}", Compact(sig4(self.0)))
        } else {
            write!(f, "{:.3e}", self.0)
        }
    }
}

/// `x` rounded to four significant digits.
fn sig4(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(3 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compact_numbers() {
        for (x, s) in [
            (1e308, "1e308"),
            (0.2, "0.2"),
            (2.0, "2"),
            (-150.5, "-150.5"),
            (2.5e-7, "2.5e-7"),
            (0.0, "0"),
            (f64::NAN, "NaN"),
        ] {
            assert_eq!(Compact(x).to_string(), s);
        }
    }
}
