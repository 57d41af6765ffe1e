//! Frequency responses from a periodic experiment: per-period DFTs of the
//! commanded inputs and the measured outputs, averaged over the measured
//! periods.
//!
//! The excitation is periodic with a whole number of samples per period,
//! so the DFT of one period of the steady state has no leakage: at an
//! excited bin k, Y(k) = G(e^{jω_k T})·U(k) exactly, with ω_k = 2πk/P_s
//! (P_s the period in seconds) and y_n, u_n the recorded samples of the
//! same cycle. What is not periodic (noise, what is left of the start
//! transient) varies from period to period; the spread of the per-period
//! spectra about their mean is the noise estimate of the mean
//! ([`Line::y_var`]), which weights the fit.
//!
//! Per excited line k of input j (a zippered multisine excites each line
//! on one input only) the H1 estimate of every output i is
//! Ĥ_ij = Σ_p Y_ip·U_jp* / Σ_p |U_jp|² and its coherence
//! γ²_ij = |Σ_p Y_ip·U_jp*|² / (Σ_p |Y_ip|² · Σ_p |U_jp|²): 1 when every
//! period shows the same response, towards 0 when noise dominates it.
//! The other inputs are not zero at that line when a feedback law closes
//! a loop through them (the hub's hold law feeds θ back to the torque), so
//! Ĥ_ij is the response the experiment saw, not the open-loop G_ij; the
//! fit uses every input's averaged spectrum and the figures compare Ĥ
//! with the fitted model read through the same estimator.
//!
//! DFT scaling: X(k) = (1/P)·Σ_n x_n·e^{−j2πkn/P}, so a cosine of
//! amplitude a at bin k reads |X(k)| = a/2.

use core::fmt;

use nalgebra::Complex;
use rustfft::FftPlanner;

/// Complex double.
pub type C64 = Complex<f64>;

/// Where the measured periods lie in the series and which bins each input
/// excites (what the fitter takes from the identification plan).
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Samples per period P.
    pub period_cycles: usize,
    /// Index (from the plan's cycle 0) of the first sample of the first
    /// measured period.
    pub first_measured: usize,
    /// Measured periods to average (at most what the series holds).
    pub periods: usize,
    /// The DFT bins excited on each input (bin k is k/period_seconds Hz).
    pub bins: Vec<Vec<usize>>,
    /// Sample period T [s].
    pub sample_period: f64,
}

impl Layout {
    /// The period [s].
    pub fn period_seconds(&self) -> f64 {
        self.period_cycles as f64 * self.sample_period
    }

    /// How many whole measured periods a series of `len` samples holds.
    pub fn periods_in(&self, len: usize) -> usize {
        if self.period_cycles == 0 {
            return 0;
        }
        (len.saturating_sub(self.first_measured) / self.period_cycles).min(self.periods)
    }
}

/// One excited line: the averaged spectra and the H1 estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// The DFT bin k.
    pub bin: usize,
    /// Its angular frequency 2πk/P_s [rad/s].
    pub omega: f64,
    /// The input this line excites.
    pub input: usize,
    /// The averaged spectrum of every input at this line.
    pub u: Vec<C64>,
    /// The averaged spectrum of every output.
    pub y: Vec<C64>,
    /// The noise variance of each averaged output spectrum,
    /// Σ_p |Y_p − Ȳ|² / (n_p (n_p − 1)) [output unit²].
    pub y_var: Vec<f64>,
    /// H1 of every output with respect to the excited input.
    pub h1: Vec<C64>,
    /// Coherence γ² of every output with the excited input [0, 1].
    pub coherence: Vec<f64>,
}

/// The estimated responses of one experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Frf {
    /// Every excited line, ascending in frequency.
    pub lines: Vec<Line>,
    /// Inputs.
    pub inputs: usize,
    /// Outputs.
    pub outputs: usize,
    /// Periods averaged.
    pub periods: usize,
    /// The period [s].
    pub period_seconds: f64,
}

/// Why the responses could not be estimated.
#[derive(Debug, Clone, PartialEq)]
pub enum FrfError {
    /// Fewer measured periods than needed for a noise estimate.
    TooFewPeriods {
        /// Whole measured periods in the series.
        got: usize,
        /// The least accepted.
        needed: usize,
    },
    /// The series have different lengths, or no input or output.
    Shape(String),
    /// A bin is at or above the Nyquist bin P/2, or 0.
    Bin {
        /// The input.
        input: usize,
        /// The bin.
        bin: usize,
        /// P.
        period_cycles: usize,
    },
    /// A sample is NaN or infinite.
    NotFinite {
        /// "input" or "output".
        what: &'static str,
        /// Its index.
        index: usize,
        /// The sample.
        sample: usize,
    },
}

impl fmt::Display for FrfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooFewPeriods { got, needed } => write!(
                f,
                "the recording holds {got} whole measured periods: expected at least {needed} \
                 (an experiment cut short by the force guard or a stop?)"
            ),
            Self::Shape(s) => write!(f, "series: {s}"),
            Self::Bin {
                input,
                bin,
                period_cycles,
            } => write!(
                f,
                "input {input} excites bin {bin}: expected 0 < bin < {} (half the {period_cycles} \
                 samples of a period)",
                period_cycles / 2
            ),
            Self::NotFinite {
                what,
                index,
                sample,
            } => write!(
                f,
                "{what} {index} is not finite at sample {sample}: expected a number"
            ),
        }
    }
}

impl std::error::Error for FrfError {}

/// The least number of measured periods [`estimate`] accepts.
pub const MIN_PERIODS: usize = 2;

/// Averages the per-period spectra of `inputs` and `outputs` (each one
/// series from the plan's cycle 0) over the measured periods of `layout`
/// that the series hold, at every excited bin.
pub fn estimate(layout: &Layout, inputs: &[&[f64]], outputs: &[&[f64]]) -> Result<Frf, FrfError> {
    if inputs.is_empty() || outputs.is_empty() {
        return Err(FrfError::Shape(format!(
            "expected at least one input and one output, got {} and {}",
            inputs.len(),
            outputs.len()
        )));
    }
    if layout.bins.len() != inputs.len() {
        return Err(FrfError::Shape(format!(
            "the plan has {} inputs, the series {}",
            layout.bins.len(),
            inputs.len()
        )));
    }
    let len = inputs[0].len();
    if inputs.iter().chain(outputs).any(|s| s.len() != len) {
        return Err(FrfError::Shape(
            "expected every input and output series to have the same length".into(),
        ));
    }
    let p = layout.period_cycles;
    let np = layout.periods_in(len);
    if np < MIN_PERIODS {
        return Err(FrfError::TooFewPeriods {
            got: np,
            needed: MIN_PERIODS,
        });
    }
    let mut excited: Vec<(usize, usize)> = Vec::new();
    for (j, bins) in layout.bins.iter().enumerate() {
        for &k in bins {
            if k == 0 || 2 * k >= p {
                return Err(FrfError::Bin {
                    input: j,
                    bin: k,
                    period_cycles: p,
                });
            }
            excited.push((k, j));
        }
    }
    excited.sort_unstable();
    let span = layout.first_measured..layout.first_measured + np * p;
    for (what, set) in [("input", inputs), ("output", outputs)] {
        for (i, s) in set.iter().enumerate() {
            if let Some(n) = s[span.clone()].iter().position(|x| !x.is_finite()) {
                return Err(FrfError::NotFinite {
                    what,
                    index: i,
                    sample: span.start + n,
                });
            }
        }
    }

    // spectra[signal][period][line]
    let fft = FftPlanner::<f64>::new().plan_fft_forward(p);
    let mut buf = vec![C64::new(0.0, 0.0); p];
    let scale = 1.0 / p as f64;
    let spectra = |s: &[f64], buf: &mut Vec<C64>| -> Vec<Vec<C64>> {
        (0..np)
            .map(|period| {
                let start = layout.first_measured + period * p;
                for (b, x) in buf.iter_mut().zip(&s[start..start + p]) {
                    *b = C64::new(*x * scale, 0.0);
                }
                fft.process(buf);
                excited.iter().map(|&(k, _)| buf[k]).collect()
            })
            .collect()
    };
    let us: Vec<Vec<Vec<C64>>> = inputs.iter().map(|s| spectra(s, &mut buf)).collect();
    let ys: Vec<Vec<Vec<C64>>> = outputs.iter().map(|s| spectra(s, &mut buf)).collect();

    let n = np as f64;
    let omega0 = core::f64::consts::TAU / layout.period_seconds();
    let lines = excited
        .iter()
        .enumerate()
        .map(|(l, &(k, j))| {
            let mean = |sp: &Vec<Vec<C64>>| sp.iter().map(|per| per[l]).sum::<C64>() / n;
            let u: Vec<C64> = us.iter().map(mean).collect();
            let y: Vec<C64> = ys.iter().map(mean).collect();
            let y_var = ys
                .iter()
                .zip(&y)
                .map(|(sp, m)| {
                    sp.iter().map(|per| (per[l] - m).norm_sqr()).sum::<f64>() / (n * (n - 1.0))
                })
                .collect();
            let suu: f64 = us[j].iter().map(|per| per[l].norm_sqr()).sum();
            let (h1, coherence) = ys
                .iter()
                .map(|sp| {
                    let syu: C64 = sp
                        .iter()
                        .zip(&us[j])
                        .map(|(yp, up)| yp[l] * up[l].conj())
                        .sum();
                    let syy: f64 = sp.iter().map(|per| per[l].norm_sqr()).sum();
                    let h = if suu > 0.0 {
                        syu / suu
                    } else {
                        C64::new(f64::NAN, f64::NAN)
                    };
                    let g = if suu > 0.0 && syy > 0.0 {
                        (syu.norm_sqr() / (syy * suu)).min(1.0)
                    } else {
                        0.0
                    };
                    (h, g)
                })
                .unzip();
            Line {
                bin: k,
                omega: omega0 * k as f64,
                input: j,
                u,
                y,
                y_var,
                h1,
                coherence,
            }
        })
        .collect();
    Ok(Frf {
        lines,
        inputs: inputs.len(),
        outputs: outputs.len(),
        periods: np,
        period_seconds: layout.period_seconds(),
    })
}

impl Frf {
    /// The mean coherence of output `i` over every excited line [0, 1].
    pub fn mean_coherence(&self, i: usize) -> f64 {
        if self.lines.is_empty() {
            return 0.0;
        }
        self.lines.iter().map(|l| l.coherence[i]).sum::<f64>() / self.lines.len() as f64
    }

    /// The coherent share of output `i`'s power: Σ γ²·|Ȳ|² / Σ |Ȳ|² over
    /// the lines, the coherence weighted by where the output has its power
    /// (a line the output barely responds to counts for little) [0, 1].
    pub fn coherent_power(&self, i: usize) -> f64 {
        let (num, den) = self.lines.iter().fold((0.0, 0.0), |(a, b), l| {
            let p = l.y[i].norm_sqr();
            (a + l.coherence[i] * p, b + p)
        });
        if den > 0.0 { num / den } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic uniform(−1, 1) sequence (SplitMix64).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
        fn gauss(&mut self) -> f64 {
            // Sum of 12 uniforms on (−1, 1): variance 4, so halve it.
            (0..12).map(|_| self.next()).sum::<f64>() * 0.5
        }
    }

    /// A zippered multisine: bins 1..=kmax dealt round-robin to `inputs`,
    /// random phases, unit amplitude per line.
    fn multisine(layout: &Layout, len: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
        let p = layout.period_cycles as f64;
        layout
            .bins
            .iter()
            .map(|bins| {
                let phases: Vec<f64> = bins
                    .iter()
                    .map(|_| rng.next() * std::f64::consts::PI)
                    .collect();
                (0..len)
                    .map(|n| {
                        bins.iter()
                            .zip(&phases)
                            .map(|(&k, ph)| {
                                (core::f64::consts::TAU * k as f64 * n as f64 / p + ph).cos()
                            })
                            .sum()
                    })
                    .collect()
            })
            .collect()
    }

    fn layout(inputs: usize, kmax: usize) -> Layout {
        let mut bins = vec![Vec::new(); inputs];
        for k in 1..=kmax {
            bins[(k - 1) % inputs].push(k);
        }
        Layout {
            period_cycles: 256,
            first_measured: 256 * 3,
            periods: 8,
            bins,
            sample_period: 1e-3,
        }
    }

    /// y_i[n+1] = a_i·y_i[n] + Σ_j b_ij·u_j[n] (two first-order outputs
    /// driven by both inputs): G_ij(z) = b_ij/(z − a_i).
    const A: [f64; 2] = [0.6, -0.3];
    const B: [[f64; 2]; 2] = [[1.0, 0.5], [-0.25, 2.0]];

    fn simulate(u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let len = u[0].len();
        let mut y = vec![vec![0.0; len]; 2];
        for n in 0..len - 1 {
            for i in 0..2 {
                y[i][n + 1] = A[i] * y[i][n] + B[i][0] * u[0][n] + B[i][1] * u[1][n];
            }
        }
        y
    }

    fn exact(i: usize, j: usize, omega: f64, t: f64) -> C64 {
        let z = C64::from_polar(1.0, omega * t);
        C64::new(B[i][j], 0.0) / (z - A[i])
    }

    #[test]
    fn h1_is_the_exact_transfer_function_at_the_lines() {
        let lay = layout(2, 60);
        let len = lay.first_measured + lay.periods * lay.period_cycles;
        let u = multisine(&lay, len, &mut Rng(7));
        let y = simulate(&u);
        let ins: Vec<&[f64]> = u.iter().map(Vec::as_slice).collect();
        let outs: Vec<&[f64]> = y.iter().map(Vec::as_slice).collect();
        let frf = estimate(&lay, &ins, &outs).unwrap();
        assert_eq!(frf.lines.len(), 60);
        assert_eq!(frf.periods, 8);
        for l in &frf.lines {
            // The zippered inputs: only the excited one is non-zero here.
            let other = 1 - l.input;
            assert!(l.u[other].norm() < 1e-12 * l.u[l.input].norm());
            for i in 0..2 {
                let g = exact(i, l.input, l.omega, lay.sample_period);
                assert!(
                    (l.h1[i] - g).norm() < 1e-9 * g.norm(),
                    "bin {} output {i}: {} vs {g}",
                    l.bin,
                    l.h1[i]
                );
                // Ȳ = G·Ū over both inputs, exactly.
                let pred = exact(i, 0, l.omega, lay.sample_period) * l.u[0]
                    + exact(i, 1, l.omega, lay.sample_period) * l.u[1];
                assert!((l.y[i] - pred).norm() < 1e-9 * pred.norm());
                assert!(l.coherence[i] > 1.0 - 1e-9, "{}", l.coherence[i]);
                assert!(l.y_var[i] < 1e-20, "{}", l.y_var[i]);
            }
        }
        assert!(frf.mean_coherence(0) > 1.0 - 1e-9);
    }

    #[test]
    fn output_noise_lowers_the_coherence_and_is_measured() {
        let lay = layout(2, 60);
        let len = lay.first_measured + lay.periods * lay.period_cycles;
        let mut rng = Rng(3);
        let u = multisine(&lay, len, &mut rng);
        let mut y = simulate(&u);
        let sigma = 0.5;
        for v in y[1].iter_mut() {
            *v += sigma * rng.gauss();
        }
        let ins: Vec<&[f64]> = u.iter().map(Vec::as_slice).collect();
        let outs: Vec<&[f64]> = y.iter().map(Vec::as_slice).collect();
        let frf = estimate(&lay, &ins, &outs).unwrap();
        // White noise of variance σ² puts σ²/P on each bin of a period's
        // spectrum (1/P scaling), σ²/(P·n_p) on the average.
        let expect = sigma * sigma / (lay.period_cycles * lay.periods) as f64;
        let mean_var = frf.lines.iter().map(|l| l.y_var[1]).sum::<f64>() / frf.lines.len() as f64;
        assert!(
            (mean_var / expect - 1.0).abs() < 0.2,
            "{mean_var} vs {expect}"
        );
        assert!(frf.mean_coherence(0) > 1.0 - 1e-9);
        let g1 = frf.mean_coherence(1);
        assert!(g1 < 0.999 && g1 > 0.3, "{g1}");
    }

    #[test]
    fn too_few_periods_and_bad_bins_are_refused() {
        let mut lay = layout(1, 10);
        let len = lay.first_measured + lay.period_cycles + 10;
        let u = [vec![0.0; len]];
        let ins: Vec<&[f64]> = u.iter().map(Vec::as_slice).collect();
        assert_eq!(
            estimate(&lay, &ins, &ins).unwrap_err(),
            FrfError::TooFewPeriods { got: 1, needed: 2 }
        );
        lay.bins[0].push(128);
        let u = [vec![0.0; lay.first_measured + 4 * lay.period_cycles]];
        let ins: Vec<&[f64]> = u.iter().map(Vec::as_slice).collect();
        assert!(matches!(
            estimate(&lay, &ins, &ins).unwrap_err(),
            FrfError::Bin { bin: 128, .. }
        ));
    }
}
