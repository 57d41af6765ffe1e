//! `[model]`: the finite-element discretisation of the link and its
//! structural damping, one ratio or one per mode.

use serde::{Deserialize, Serialize};

use super::*;

/// Discretisation of the structural model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Largest finite-element length [m]; `beam.length / element_length`
    /// may not exceed [`MAX_FE_ELEMENTS`] (500).
    pub element_length: f64,
    /// Open-loop structural damping ratio ζ of the flexible modes [-]:
    /// one number for every mode, or a list, one per mode from the first
    /// (an identified rig's, `flexlink identify`), whose last entry holds
    /// for every mode beyond it.
    pub modal_damping: ModalDamping,
}

/// The most entries a per-mode `model.modal_damping` list may have.
pub const MAX_DAMPING_ENTRIES: usize = 64;

/// Structural damping ratios ζ_i of the flexible modes [-] (`model.modal_damping`).
///
/// A link's structural damping is one number in a datasheet model and one
/// per mode once it has been measured (glue, clamp and plates damp each mode
/// differently), so the key takes either. Every user asks [`Self::of`] for a
/// mode's ratio; the list's last entry holds for the modes beyond it, so a
/// list fitted on the first four modes still gives a 16-mode plant a value.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ModalDamping {
    /// The same ζ for every mode.
    Uniform(f64),
    /// ζ of mode 1, 2, …; the last entry repeats for higher modes.
    PerMode(Vec<f64>),
}

impl ModalDamping {
    /// ζ of flexible mode `mode` (0-based).
    pub fn of(&self, mode: usize) -> f64 {
        match self {
            Self::Uniform(z) => *z,
            Self::PerMode(list) => match list.get(mode).or(list.last()) {
                Some(z) => *z,
                None => f64::NAN,
            },
        }
    }

    /// The entries as given (one for [`Self::Uniform`]).
    pub fn values(&self) -> &[f64] {
        match self {
            Self::Uniform(z) => core::slice::from_ref(z),
            Self::PerMode(list) => list,
        }
    }

    /// Every ratio multiplied by `s` (a robustness scale).
    pub fn scaled(&self, s: f64) -> Self {
        match self {
            Self::Uniform(z) => Self::Uniform(z * s),
            Self::PerMode(list) => Self::PerMode(list.iter().map(|z| z * s).collect()),
        }
    }

    /// The smallest ratio among the first `modes` modes.
    pub fn min_of_first(&self, modes: usize) -> f64 {
        (0..modes.max(1))
            .map(|i| self.of(i))
            .fold(f64::INFINITY, f64::min)
    }
}

impl From<f64> for ModalDamping {
    fn from(z: f64) -> Self {
        Self::Uniform(z)
    }
}

impl<'de> Deserialize<'de> for ModalDamping {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = ModalDamping;
            fn expecting(&self, f: &mut core::fmt::Formatter) -> core::fmt::Result {
                f.write_str("a damping ratio or a list of them, one per mode")
            }
            fn visit_f64<E>(self, z: f64) -> Result<ModalDamping, E> {
                Ok(ModalDamping::Uniform(z))
            }
            fn visit_i64<E>(self, z: i64) -> Result<ModalDamping, E> {
                Ok(ModalDamping::Uniform(z as f64))
            }
            fn visit_u64<E>(self, z: u64) -> Result<ModalDamping, E> {
                Ok(ModalDamping::Uniform(z as f64))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<ModalDamping, A::Error> {
                let mut list = Vec::new();
                while let Some(z) = seq.next_element::<f64>()? {
                    if list.len() == MAX_DAMPING_ENTRIES {
                        return Err(serde::de::Error::invalid_length(
                            MAX_DAMPING_ENTRIES + 1,
                            &"at most 64 damping ratios",
                        ));
                    }
                    list.push(z);
                }
                Ok(ModalDamping::PerMode(list))
            }
        }
        d.deserialize_any(Visit)
    }
}

/// The rules of the discretisation (its element count against
/// [`MAX_FE_ELEMENTS`]) and of the damping ratios.
pub(super) fn validate_model(cfg: &Config, v: &mut Validator) {
    let b = &cfg.beam;
    let h = cfg.model.element_length;
    v.positive("model.element_length", h);
    if h > b.length / 8.0 {
        v.fail("model.element_length", h, "must be <= beam.length / 8");
    }
    // Only meaningful once both lengths passed their own rules.
    let elements = b.length / h;
    if h.is_finite()
        && h > 0.0
        && b.length > 0.0
        && b.length <= MAX_BEAM_LENGTH
        && elements > MAX_FE_ELEMENTS as f64
    {
        v.fail(
            "model.element_length",
            h,
            format!(
                "gives {} elements over beam.length = {} m; must be >= beam.length / {MAX_FE_ELEMENTS} = {} m \
                 (at most {MAX_FE_ELEMENTS} finite elements)",
                Compact(elements.ceil()),
                Compact(b.length),
                Compact(b.length / MAX_FE_ELEMENTS as f64)
            ),
        );
    }
    match &cfg.model.modal_damping {
        ModalDamping::Uniform(z) => v.range("model.modal_damping", *z, 0.0, 1.0),
        ModalDamping::PerMode(list) if list.is_empty() => v.fail(
            "model.modal_damping",
            "[]",
            "must be a number or a non-empty list, one per mode",
        ),
        ModalDamping::PerMode(list) => {
            for (i, z) in list.iter().enumerate() {
                v.range(&format!("model.modal_damping[{i}]"), *z, 0.0, 1.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::tests::*;

    #[test]
    fn modal_damping_is_one_ratio_or_one_per_mode() {
        let per_mode = with(|t| {
            set(
                t,
                "model.modal_damping",
                toml::Value::Array(vec![toml::Value::Float(0.004), toml::Value::Float(0.002)]),
            )
        })
        .unwrap();
        let z = &per_mode.model.modal_damping;
        assert_eq!([z.of(0), z.of(1), z.of(7)], [0.004, 0.002, 0.002]);
        assert_eq!(z.min_of_first(8), 0.002);
        assert_eq!(z.scaled(2.0).of(0), 0.008);
        let model = crate::model::StructuralModel::build(
            &per_mode,
            &crate::model::ModelOptions {
                modes: 3,
                with_plates: true,
                element_length: None,
            },
        )
        .unwrap();
        assert_eq!(model.zeta.as_slice(), [0.004, 0.002, 0.002]);
        // It reads back as written.
        let text = toml::to_string(&per_mode).unwrap();
        assert_eq!(Config::from_toml(&text).unwrap().model.modal_damping, *z);
        let one = Config::embedded_default().unwrap();
        assert_eq!(one.model.modal_damping, ModalDamping::Uniform(0.01));
    }
}
