//! Composite (transformed) beam sections over the plate spans.
//!
//! Where plates are bonded the link is a layered beam. Each layer k has its
//! own modulus E_k, density ρ_k, width b_k and thickness h_k, and sits at a
//! height z (m, measured from the mid-plane of the bare beam, positive towards
//! +y, the side that faces the surface). The neutral axis is the
//! modulus-weighted centroid z_n = Σ E_k·A_k·z_k / Σ E_k·A_k, and the bending
//! stiffness is EI = Σ E_k·(I_k + A_k·(z_k − z_n)²) (DESIGN.md §2). A bimorph
//! span of two 1 mm PZT plates on the 3 mm aluminium beam is about four times
//! as stiff as the bare beam.
//!
//! [`stations`] turns the plate layout into piecewise-uniform segments along
//! x, each with its section and the signed lever arm of every plate in it.

use crate::config::Config;

/// One rectangular layer of a section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layer {
    /// Height of the layer's mid-plane above the bare beam's mid-plane [m].
    pub z_mid: f64,
    /// Thickness h [m].
    pub thickness: f64,
    /// Width b [m].
    pub width: f64,
    /// Young's modulus E [Pa].
    pub modulus: f64,
    /// Density ρ [kg/m³].
    pub density: f64,
}

impl Layer {
    fn area(&self) -> f64 {
        self.width * self.thickness
    }
}

/// The properties of a composite section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Section {
    /// Bending stiffness EI about the neutral axis [N·m²].
    pub ei: f64,
    /// Mass per unit length ρA [kg/m].
    pub mass_per_length: f64,
    /// Neutral-axis height z_n above the bare beam's mid-plane [m].
    pub neutral_axis: f64,
}

/// The transformed section of a stack of layers.
pub fn composite(layers: &[Layer]) -> Section {
    let ea: f64 = layers.iter().map(|l| l.modulus * l.area()).sum();
    let z_n = layers
        .iter()
        .map(|l| l.modulus * l.area() * l.z_mid)
        .sum::<f64>()
        / ea;
    let ei = layers
        .iter()
        .map(|l| {
            let own = l.width * l.thickness.powi(3) / 12.0;
            l.modulus * (own + l.area() * (l.z_mid - z_n).powi(2))
        })
        .sum();
    let mass_per_length = layers.iter().map(|l| l.density * l.area()).sum();
    Section {
        ei,
        mass_per_length,
        neutral_axis: z_n,
    }
}

/// Which plate a [`PlateInSegment`] belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlateRole {
    /// The actuator on the +y face of channel `channel`.
    ActuatorTop,
    /// The actuator on the −y face of channel `channel`.
    ActuatorBottom,
    /// The sensor outside the bottom actuator of channel `channel`.
    Sensor,
}

/// A plate present over a segment, with its lever arm there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateInSegment {
    /// The piezo channel (bimorph pair) index.
    pub channel: usize,
    /// Actuator top, bottom or sensor.
    pub role: PlateRole,
    /// Signed distance from the segment's neutral axis to the plate's
    /// mid-plane [m] (positive on the +y side).
    pub z_p: f64,
    /// Plate width [m].
    pub width: f64,
}

/// A piecewise-uniform stretch of the link.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Start x [m].
    pub x0: f64,
    /// End x [m].
    pub x1: f64,
    /// Its section.
    pub section: Section,
    /// The plates bonded over it.
    pub plates: Vec<PlateInSegment>,
}

/// Everything about the link's layout that the FE model needs.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkLayout {
    /// Beam length L [m].
    pub length: f64,
    /// Segments covering [0, L] in order.
    pub segments: Vec<Segment>,
    /// The number of piezo channels m.
    pub channels: usize,
    /// e31 = d31/s11^E [C/m²] (negative for PZT).
    pub e31: f64,
    /// Sensor plate capacitance C_s = ε33^T·(1 − k31²)·A_s/s_s [F]
    /// ([`clamped_capacitance`]).
    pub sensor_capacitance: f64,
    /// α of Eq. 7 derived from the plate sizes (see [`LinkLayout::alpha`]).
    pub alpha: f64,
}

/// The permittivity of vacuum ε0 [F/m].
pub const EPSILON_0: f64 = 8.854_187_812_8e-12;

/// The capacitance [F] of a plate of `area` [m²] and `thickness` [m] whose
/// in-plane strain S1 the beam imposes: C = ε33^T·(1 − k31²)·A/s.
///
/// From the d-form constitutive law of the plate, S1 = s11^E·T1 + d31·E3 and
/// D3 = d31·T1 + ε33^T·E3, with S1 given (the 1-D beam model of Eq. 7, the
/// plate bonded to the beam) eliminating T1 leaves
/// D3 = e31·S1 + ε33^T·(1 − k31²)·E3, e31 = d31/s11^E, k31² = d31²/(s11^E·ε33^T).
/// Open-circuit (∫D3 dA = 0) the plate reads v = e31·∫S1 dA/(ε33^T(1 − k31²)·A/s):
/// its short-circuit charge over this strain-constrained capacitance. The
/// free-plate ε33^T would under-read PZT-5A by 1 − k31² ≈ 0.88.
pub fn clamped_capacitance(m: &crate::config::PiezoMaterial, area: f64, thickness: f64) -> f64 {
    let eps_t = m.eps33_rel * EPSILON_0;
    let k31_sq = m.d31 * m.d31 / (m.s11_e * eps_t);
    eps_t * (1.0 - k31_sq) * area / thickness
}

/// Builds the segments of the configured link. With `with_plates = false`
/// the link is the bare beam.
pub fn stations(cfg: &Config, with_plates: bool) -> LinkLayout {
    let b = &cfg.beam;
    let p = &cfg.piezo;
    let i_b = b.width * b.thickness.powi(3) / 12.0;
    let beam_layer = Layer {
        z_mid: 0.0,
        thickness: b.thickness,
        width: b.width,
        modulus: b.flexural_rigidity / i_b,
        density: b.mass_per_length / (b.width * b.thickness),
    };
    let e_p = 1.0 / p.material.s11_e;
    let (ta, ts) = (p.actuator.thickness, p.sensor.thickness);
    let half = b.thickness / 2.0;
    let plate = |z_mid: f64, g: &crate::config::PlateGeometry| Layer {
        z_mid,
        thickness: g.thickness,
        width: g.width,
        modulus: e_p,
        density: p.material.density,
    };
    let top = plate(half + ta / 2.0, &p.actuator);
    let bottom = plate(-half - ta / 2.0, &p.actuator);
    let sensor = plate(-half - ta - ts / 2.0, &p.sensor);

    let channels = if with_plates { p.stations.len() } else { 0 };
    // Plate spans: (x0, x1, channel, role, layer).
    let mut spans: Vec<(f64, f64, usize, PlateRole, Layer)> = Vec::new();
    for (ch, &x) in p.stations.iter().enumerate().take(channels) {
        let xa1 = x + p.actuator.length;
        spans.push((x, xa1, ch, PlateRole::ActuatorTop, top));
        spans.push((x, xa1, ch, PlateRole::ActuatorBottom, bottom));
        let c = x + p.actuator.length / 2.0;
        spans.push((
            c - p.sensor.length / 2.0,
            c + p.sensor.length / 2.0,
            ch,
            PlateRole::Sensor,
            sensor,
        ));
    }
    let mut cuts: Vec<f64> = vec![0.0, b.length];
    for s in &spans {
        cuts.push(s.0);
        cuts.push(s.1);
    }
    cuts.sort_by(f64::total_cmp);
    cuts.dedup_by(|a, b| (*a - *b).abs() < 1e-12);

    let mut segments = Vec::with_capacity(cuts.len());
    for w in cuts.windows(2) {
        let (x0, x1) = (w[0], w[1]);
        let mid = 0.5 * (x0 + x1);
        let here: Vec<_> = spans.iter().filter(|s| s.0 < mid && mid < s.1).collect();
        let mut layers = vec![beam_layer];
        layers.extend(here.iter().map(|s| s.4));
        let section = composite(&layers);
        let plates = here
            .iter()
            .map(|s| PlateInSegment {
                channel: s.2,
                role: s.3,
                z_p: s.4.z_mid - section.neutral_axis,
                width: s.4.width,
            })
            .collect();
        segments.push(Segment {
            x0,
            x1,
            section,
            plates,
        });
    }

    let e31 = p.material.d31 / p.material.s11_e;
    let sensor_capacitance = clamped_capacitance(&p.material, p.sensor.width * p.sensor.length, ts);
    // α (Eq. 7): under a curvature κ that is uniform over an actuator span,
    // the sensor's mid-plane strain is S1 = −z_s·κ, its short-circuit charge
    // e31·w_s·b_s·S1, and it reads that charge over its capacitance C_s; the
    // pair's column of B̄p is −e31·w_a·(z_top − z_bot)·b_a·κ; their ratio is
    // α. It depends only on the relative size of sensor and actuator, as the
    // paper says. The sensor's lever arm z_s is taken from the neutral axis
    // of the section it sits in (beam, both actuators and the sensor itself,
    // the same section the exact sensor of `assumed_modes` uses); the pair's
    // arm z_top − z_bot does not depend on the axis.
    let with_sensor = composite(&[beam_layer, top, bottom, sensor]);
    let z_s = (sensor.z_mid - with_sensor.neutral_axis).abs();
    let z_pair = top.z_mid - bottom.z_mid;
    let alpha = (p.sensor.width * z_s * p.sensor.length)
        / (sensor_capacitance * p.actuator.width * z_pair * p.actuator.length);
    LinkLayout {
        length: b.length,
        segments,
        channels,
        e31,
        sensor_capacitance,
        alpha,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn al() -> Layer {
        Layer {
            z_mid: 0.0,
            thickness: 0.003,
            width: 0.03,
            modulus: 4.70 / (0.03 * 0.003f64.powi(3) / 12.0),
            density: 2777.0,
        }
    }

    #[test]
    fn single_layer_is_itself() {
        let s = composite(&[al()]);
        assert!((s.ei - 4.70).abs() < 1e-12);
        assert!(s.neutral_axis.abs() < 1e-15);
    }

    #[test]
    fn bimorph_is_about_four_times_stiffer() {
        let e_p = 1.0 / 16.4e-12;
        let plate = |z| Layer {
            z_mid: z,
            thickness: 0.001,
            width: 0.03,
            modulus: e_p,
            density: 7750.0,
        };
        let s = composite(&[al(), plate(0.002), plate(-0.002)]);
        // Hand computation: each plate adds E_p·(b·h³/12 + b·h·d²)
        // = 60.98e9·(2.5e-12 + 3e-5·4e-6) = 7.47 N·m².
        let expect = 4.70 + 2.0 * e_p * (0.03 * 1e-9 / 12.0 + 0.03 * 0.001 * 0.002f64.powi(2));
        assert!((s.ei - expect).abs() < 1e-9 * expect);
        assert!(
            s.neutral_axis.abs() < 1e-15,
            "symmetric stack keeps the axis"
        );
        let ratio = s.ei / 4.70;
        assert!((3.5..4.5).contains(&ratio), "{ratio}");
    }

    #[test]
    fn one_sided_plate_shifts_the_axis_towards_it() {
        let e_p = 1.0 / 16.4e-12;
        let s = composite(&[
            al(),
            Layer {
                z_mid: 0.002,
                thickness: 0.001,
                width: 0.03,
                modulus: e_p,
                density: 7750.0,
            },
        ]);
        assert!(s.neutral_axis > 0.0 && s.neutral_axis < 0.002);
    }

    /// α of the default link by hand, from Eq. 7's definition: PZT-5A
    /// (s11^E = 16.4e-12 m²/N, d31 = −171 pm/V, ε33^T = 1700·ε0) on the 3 mm
    /// aluminium beam (E_b·I_b = 4.70 N·m², 30 mm wide), 1 mm actuators 30 mm
    /// wide and 100 mm long, a 0.5 mm sensor 10 × 10 mm outside the bottom
    /// actuator.
    #[test]
    fn alpha_of_the_default_link_matches_a_hand_computation() {
        let cfg = Config::embedded_default().unwrap();
        let eps0 = 8.854_187_812_8e-12;
        // k31² = d31²/(s11^E·ε33^T) = (171e-12)²/(16.4e-12·1700·ε0) = 0.118454.
        let k31_sq = (171e-12f64).powi(2) / (16.4e-12 * 1700.0 * eps0);
        assert!((k31_sq - 0.118_454).abs() < 1e-6);
        // C_s = ε33^T(1 − k31²)·A/s = 1700·ε0·0.881546·1e-4/5e-4 = 2.6538 nF.
        let c_s = 1700.0 * eps0 * (1.0 - k31_sq) * 1e-4 / 5e-4;
        assert!((c_s - 2.6538e-9).abs() < 1e-13);
        // Neutral axis of beam + 2 actuators + sensor: Σ E·A·z / Σ E·A with
        // E_b = 4.70/(0.03·0.003³/12) = 69.63 GPa, E_p = 60.98 GPa:
        // the two actuators cancel, the sensor (z = −2.75 mm, A = 5e-6 m²)
        // pulls the axis down by 81.96 µm.
        let e_b = 4.70 / (0.03 * 0.003f64.powi(3) / 12.0);
        let e_p = 1.0 / 16.4e-12;
        let (a_b, a_a, a_s) = (0.03 * 0.003, 0.03 * 0.001, 0.01 * 0.0005);
        let z_sensor = -0.0015 - 0.001 - 0.00025;
        let z_n = e_p * a_s * z_sensor / (e_b * a_b + 2.0 * e_p * a_a + e_p * a_s);
        assert!((z_n + 81.956e-6).abs() < 1e-9);
        // α = w_s·|z_s|·b_s / (C_s·w_a·(z_top − z_bot)·b_a), z_top − z_bot = 4 mm.
        let alpha = 0.01 * (z_sensor - z_n).abs() * 0.01 / (c_s * 0.03 * 0.004 * 0.1);
        assert!((alpha - 8.378e6).abs() < 1e3, "{alpha}");
        let layout = stations(&cfg, true);
        assert!(
            (layout.alpha / alpha - 1.0).abs() < 1e-9,
            "{} against {alpha}",
            layout.alpha
        );
        assert!((layout.sensor_capacitance / c_s - 1.0).abs() < 1e-12);
    }
}
