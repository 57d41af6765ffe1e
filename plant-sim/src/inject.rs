//! Fault injection into published measurements, for end-to-end tests of
//! the controller's interlocks (invalid measurements, sequence faults).
//!
//! A spec is `FIELD:KIND@T` with an optional `xN` suffix:
//! - FIELD is `theta`, `theta_dot`, `force`, `vps` (every channel) or
//!   `vps.I` (channel I, 0-based), and KIND is `nan`, `inf`, `-inf` or
//!   `value=X` (a finite value, e.g. out of range);
//! - or FIELD is `seq` and KIND is `jump` (the sample skips one sequence
//!   number, and the count continues from there: 99, 100, 102, 103),
//!   `repeat` (the sample carries the previous sample's number: 99, 100,
//!   100, 101) or `back` (it carries one less than the previous: 99, 100,
//!   99, 101);
//! - T is plant time [s]: the fault hits the first sample published at
//!   plant time ≥ T, and with `xN` the N samples from there (default 1).
//!
//! Only the published sensor fields and `seq` are touched; the ground truth
//! stays true. Several specs may be given; they apply independently.

use core::fmt;
use core::str::FromStr;

use flexlink_protocol::{MAX_CHANNELS, Measurement};

/// A measured field that a fault can hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Field {
    /// [`Measurement::theta`].
    Theta,
    /// [`Measurement::theta_dot`].
    ThetaDot,
    /// [`Measurement::force`].
    Force,
    /// [`Measurement::v_ps`]: one channel, or all with `None`.
    Vps(Option<usize>),
}

/// The value a data fault writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Corruption {
    /// NaN.
    Nan,
    /// +∞.
    Inf,
    /// −∞.
    NegInf,
    /// A given finite value (SI unit of the field).
    Value(f64),
}

impl Corruption {
    fn value(self) -> f64 {
        match self {
            Self::Nan => f64::NAN,
            Self::Inf => f64::INFINITY,
            Self::NegInf => f64::NEG_INFINITY,
            Self::Value(x) => x,
        }
    }
}

/// A sequence-number fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqFault {
    /// Skip one number.
    Jump,
    /// Repeat the previous number.
    Repeat,
    /// One less than the previous number.
    Back,
}

/// What an injection does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Overwrite a measured field.
    Data {
        /// The field.
        field: Field,
        /// The value written.
        corruption: Corruption,
    },
    /// Corrupt the sequence number.
    Seq(SeqFault),
}

/// One parsed `--inject` spec.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    /// What is done.
    pub fault: Fault,
    /// From plant time [s].
    pub at: f64,
    /// For this many samples (≥ 1).
    pub count: u32,
}

/// Why an `--inject` spec was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InjectError {
    /// The spec as given.
    pub spec: String,
    /// What was expected.
    pub reason: String,
}

impl fmt::Display for InjectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "--inject {:?}: {}", self.spec, self.reason)
    }
}

impl std::error::Error for InjectError {}

impl FromStr for Injection {
    type Err = InjectError;

    fn from_str(spec: &str) -> Result<Self, InjectError> {
        let err = |reason: String| InjectError {
            spec: spec.to_owned(),
            reason,
        };
        let (what, when) = spec
            .rsplit_once('@')
            .ok_or_else(|| err("expected FIELD:KIND@T[xN]; no '@T' found".into()))?;
        let (t_text, count) = match when.split_once('x') {
            Some((t, n)) => {
                let n: u32 = n
                    .parse()
                    .map_err(|_| err(format!("count 'x{n}': expected a whole number >= 1")))?;
                if n == 0 {
                    return Err(err("count 'x0': expected a whole number >= 1".into()));
                }
                (t, n)
            }
            None => (when, 1),
        };
        let at: f64 = t_text
            .parse()
            .map_err(|_| err(format!("time '{t_text}': expected seconds of plant time")))?;
        if !(at.is_finite() && at >= 0.0) {
            return Err(err(format!("time {at}: expected a finite time >= 0 s")));
        }
        let (field, kind) = what
            .split_once(':')
            .ok_or_else(|| err("expected FIELD:KIND before '@'".into()))?;
        let fault = if field == "seq" {
            Fault::Seq(match kind {
                "jump" => SeqFault::Jump,
                "repeat" => SeqFault::Repeat,
                "back" => SeqFault::Back,
                other => {
                    return Err(err(format!(
                        "seq kind '{other}': expected jump, repeat or back"
                    )));
                }
            })
        } else {
            let field = match field {
                "theta" => Field::Theta,
                "theta_dot" => Field::ThetaDot,
                "force" => Field::Force,
                "vps" => Field::Vps(None),
                f => match f.strip_prefix("vps.").map(str::parse::<usize>) {
                    Some(Ok(i)) if i < MAX_CHANNELS => Field::Vps(Some(i)),
                    Some(_) => {
                        return Err(err(format!(
                            "field '{f}': expected vps.I with I in 0..{MAX_CHANNELS}"
                        )));
                    }
                    None => {
                        return Err(err(format!(
                            "field '{f}': expected theta, theta_dot, force, vps, vps.I or seq"
                        )));
                    }
                },
            };
            let corruption = match kind {
                "nan" => Corruption::Nan,
                "inf" => Corruption::Inf,
                "-inf" => Corruption::NegInf,
                k => match k.strip_prefix("value=").map(str::parse::<f64>) {
                    Some(Ok(x)) if x.is_finite() => Corruption::Value(x),
                    _ => {
                        return Err(err(format!(
                            "kind '{k}': expected nan, inf, -inf or value=X with X finite"
                        )));
                    }
                },
            };
            Fault::Data { field, corruption }
        };
        Ok(Self { fault, at, count })
    }
}

/// Applies injections to samples and numbers them.
///
/// All storage is made at construction; [`Injector::stamp`] allocates
/// nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Injector {
    /// (injection, its start in ns of plant time, samples left).
    faults: Vec<(Injection, u64, u32)>,
    /// The next sequence number a fault-free sample gets.
    next_seq: u64,
}

impl Injector {
    /// An injector for `faults`; the first sample gets sequence number 1.
    pub fn new(faults: &[Injection]) -> Self {
        Self {
            faults: faults
                .iter()
                .map(|f| (*f, (f.at * 1e9).round() as u64, f.count))
                .collect(),
            next_seq: 1,
        }
    }

    /// Numbers `m` and applies every fault due at plant time `t_ns` [ns]
    /// (compared in whole ns, so `@0.5` hits the sample at 0.5 s exactly).
    pub fn stamp(&mut self, t_ns: u64, m: &mut Measurement) {
        let mut seq = None;
        for (inj, at_ns, left) in &mut self.faults {
            if *left == 0 || t_ns < *at_ns {
                continue;
            }
            *left -= 1;
            match inj.fault {
                Fault::Data { field, corruption } => {
                    let x = corruption.value();
                    match field {
                        Field::Theta => m.theta = x,
                        Field::ThetaDot => m.theta_dot = x,
                        Field::Force => m.force = x,
                        Field::Vps(Some(i)) => m.v_ps[i] = x,
                        Field::Vps(None) => m.v_ps.iter_mut().for_each(|v| *v = x),
                    }
                }
                Fault::Seq(s) => seq = Some(s),
            }
        }
        m.seq = match seq {
            None => {
                self.next_seq += 1;
                self.next_seq - 1
            }
            Some(SeqFault::Jump) => {
                self.next_seq += 2;
                self.next_seq - 1
            }
            Some(SeqFault::Repeat) => self.next_seq.saturating_sub(1),
            Some(SeqFault::Back) => self.next_seq.saturating_sub(2),
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Injection {
        s.parse().unwrap()
    }

    #[test]
    fn parses_every_form() {
        assert_eq!(
            parse("theta:nan@0.5"),
            Injection {
                fault: Fault::Data {
                    field: Field::Theta,
                    corruption: Corruption::Nan
                },
                at: 0.5,
                count: 1
            }
        );
        assert_eq!(
            parse("vps.3:value=1e4@1x5"),
            Injection {
                fault: Fault::Data {
                    field: Field::Vps(Some(3)),
                    corruption: Corruption::Value(1e4)
                },
                at: 1.0,
                count: 5
            }
        );
        assert_eq!(
            parse("force:-inf@0").fault,
            Fault::Data {
                field: Field::Force,
                corruption: Corruption::NegInf
            }
        );
        assert_eq!(parse("seq:back@2x3").fault, Fault::Seq(SeqFault::Back));
        assert_eq!(parse("theta_dot:inf@0.1").count, 1);
    }

    #[test]
    fn refuses_bad_specs_saying_what_was_expected() {
        for (s, needle) in [
            ("theta:nan", "no '@T'"),
            ("theta@1", "FIELD:KIND"),
            ("omega:nan@1", "expected theta"),
            ("vps.9:nan@1", "vps.I"),
            ("force:value=abc@1", "value=X"),
            ("force:nan@-1", ">= 0"),
            ("force:nan@1x0", ">= 1"),
            ("seq:skip@1", "jump, repeat or back"),
        ] {
            let e = s.parse::<Injection>().unwrap_err();
            assert!(e.to_string().contains(needle), "{s}: {e}");
        }
    }

    #[test]
    fn sequence_faults_number_as_documented() {
        let run = |spec: &str| -> Vec<u64> {
            let mut inj = Injector::new(&[parse(spec)]);
            (0..6)
                .map(|k| {
                    let mut m = Measurement::default();
                    inj.stamp(k * 1_000_000_000, &mut m);
                    m.seq
                })
                .collect()
        };
        assert_eq!(run("seq:jump@2"), [1, 2, 4, 5, 6, 7]);
        assert_eq!(run("seq:repeat@2"), [1, 2, 2, 3, 4, 5]);
        assert_eq!(run("seq:back@2"), [1, 2, 1, 3, 4, 5]);
        assert_eq!(run("seq:jump@2x2"), [1, 2, 4, 6, 7, 8]);
    }

    #[test]
    fn data_faults_hit_n_samples_from_t() {
        let mut inj = Injector::new(&[parse("vps:value=999@0.25x2"), parse("force:nan@0.5")]);
        let mut hits = Vec::new();
        for k in 0..6 {
            let mut m = Measurement::default();
            inj.stamp(k * 100_000_000, &mut m);
            hits.push((m.v_ps[7] == 999.0, m.force.is_nan()));
        }
        assert_eq!(
            hits,
            [
                (false, false),
                (false, false),
                (false, false),
                (true, false),
                (true, false),
                (false, true)
            ]
        );
    }
}
