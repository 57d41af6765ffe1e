//! The text side of the report: the metrics, design and latency tables, and
//! `report.md` around them.
//!
//! The tables are Markdown with padded columns, so the same string reads
//! well on a terminal (the demo prints [`format_metrics_table`]) and renders
//! as a table in a Markdown viewer. A test compares the demo's string with
//! the report's, so every number is formatted here and nowhere else.

use std::fmt::Write as _;

use super::scale::percentile;
use super::time_plots::format_percent;
use super::{DesignSummary, FigureFiles, ReportRun};
use crate::metrics::{ImpactMetrics, MetricParams};

const NONE: &str = "—";

/// A Markdown table with every column padded to its widest cell; the first
/// column left-aligned, the others right-aligned.
fn table(header: &[String], rows: &[Vec<String>]) -> String {
    let cols = header.len();
    let width = |c: usize, header: &[String], rows: &[Vec<String>]| {
        rows.iter()
            .map(|r| r.get(c).map_or(0, |s| s.chars().count()))
            .chain([header[c].chars().count(), 3])
            .max()
            .unwrap_or(3)
    };
    // A '|' inside a cell would end it.
    let esc = |s: &str| s.replace('|', "\\|");
    let header: Vec<String> = header.iter().map(|s| esc(s)).collect();
    let rows: Vec<Vec<String>> = rows
        .iter()
        .map(|r| r.iter().map(|s| esc(s)).collect())
        .collect();
    let widths: Vec<usize> = (0..cols).map(|c| width(c, &header, &rows)).collect();
    let pad = |s: &str, c: usize| {
        let n = widths[c].saturating_sub(s.chars().count());
        if c == 0 {
            format!("{s}{}", " ".repeat(n))
        } else {
            format!("{}{s}", " ".repeat(n))
        }
    };
    let mut out = String::new();
    let line = |cells: Vec<String>| format!("| {} |\n", cells.join(" | "));
    out += &line((0..cols).map(|c| pad(&header[c], c)).collect());
    out += &line(
        (0..cols)
            .map(|c| {
                if c == 0 {
                    format!(":{}", "-".repeat(widths[c] - 1))
                } else {
                    format!("{}:", "-".repeat(widths[c] - 1))
                }
            })
            .collect(),
    );
    for r in &rows {
        out += &line(
            (0..cols)
                .map(|c| pad(r.get(c).map_or("", String::as_str), c))
                .collect(),
        );
    }
    out
}

fn opt(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map_or_else(|| NONE.to_string(), f)
}

/// The metrics of one or more runs as a Markdown table, one column per run,
/// followed by a line explaining "—". The demo prints exactly this string
/// and `report.md` contains it verbatim.
///
/// Formats: forces [N] to 3 decimals, times [s] to 4 decimals (0.1 ms,
/// one period at 10 kHz), voltages [V] to 1 decimal, energy [J] with 4
/// significant digits.
pub fn format_metrics_table(runs: &[(&str, &ImpactMetrics)]) -> String {
    let mut header = vec!["metric".to_string()];
    header.extend(runs.iter().map(|(l, _)| l.to_string()));
    let row = |name: &str, f: &dyn Fn(&ImpactMetrics) -> String| {
        let mut r = vec![name.to_string()];
        r.extend(runs.iter().map(|(_, m)| f(m)));
        r
    };
    let mut rows = vec![row("impacts (contact onsets)", &|m| m.impacts.to_string())];
    if runs.iter().any(|(_, m)| m.truth_impacts.is_some()) {
        rows.push(row("impacts, plant ground truth", &|m| {
            m.truth_impacts
                .map_or_else(|| NONE.into(), |n| n.to_string())
        }));
    }
    rows.extend([
        row("contact losses", &|m| m.contact_losses.to_string()),
        row("peak contact force [N]", &|m| {
            format!("{:.3}", m.peak_force_n)
        }),
        row("first contact [s]", &|m| {
            opt(m.first_contact_s, |v| format!("{v:.4}"))
        }),
        row("in the settle band from [s]", &|m| {
            opt(m.settle_s, |v| format!("{v:.4}"))
        }),
        row("peak v_pa magnitude [V]", &|m| {
            format!("{:.1}", m.peak_voltage_v + 0.0)
        }),
        row("time in saturation [s]", &|m| {
            format!("{:.4}", m.saturated_s + 0.0)
        }),
        row("energy removed by the piezo loop [J]", &|m| {
            opt(m.piezo_energy_j, |v| format!("{v:.4e}"))
        }),
    ]);
    let mut out = table(&header, &rows);
    if rows.iter().flatten().any(|c| c == NONE) {
        out += "\n— : no contact (first contact), not in the band at the end (settle), \
                no ground truth recorded (energy).\n";
    }
    out
}

/// The design in the paper's Table 3 layout, then κ and its bound.
pub fn format_design_table(d: &DesignSummary) -> String {
    let header: Vec<String> = [
        "mode",
        "ω_d open [rad/s]",
        "ζ open",
        "ζ desired",
        "ω_d closed [rad/s]",
        "ζ closed",
    ]
    .map(String::from)
    .to_vec();
    let rows: Vec<Vec<String>> = d
        .rows
        .iter()
        .enumerate()
        .map(|(i, r)| {
            vec![
                (i + 1).to_string(),
                format!("{:.1}", r.omega_d_open),
                format!("{:.3}", r.zeta_open),
                format!("{:.3}", r.zeta_desired),
                format!("{:.1}", r.omega_d),
                format!("{:.3}", r.zeta),
            ]
        })
        .collect();
    let mut out = table(&header, &rows);
    let bound = match d.kappa_bound {
        Some(b) => format!(
            " (bound {b:.2}: {})",
            if d.kappa <= b { "met" } else { "EXCEEDED" }
        ),
        None => String::new(),
    };
    let _ = writeln!(
        out,
        "\nCondition number of the closed-loop modal matrix κ = σ_max(Φ̂)/σ_min(Φ̂) = {:.2}{bound}.",
        d.kappa
    );
    out
}

/// Wake-up latency percentiles per run [µs] as a Markdown table.
pub fn format_latency_table(runs: &[(&str, &[u64])]) -> String {
    let header: Vec<String> = [
        "run",
        "cycles",
        "min [µs]",
        "p50 [µs]",
        "p90 [µs]",
        "p99 [µs]",
        "p99.9 [µs]",
        "max [µs]",
    ]
    .map(String::from)
    .to_vec();
    let rows: Vec<Vec<String>> = runs
        .iter()
        .map(|(label, ns)| {
            let mut us: Vec<f64> = ns.iter().map(|&n| n as f64 * 1e-3).collect();
            us.sort_by(f64::total_cmp);
            let mut r = vec![label.to_string(), us.len().to_string()];
            if us.is_empty() {
                r.extend((0..6).map(|_| NONE.to_string()));
            } else {
                r.extend(
                    [0.0, 0.5, 0.9, 0.99, 0.999, 1.0]
                        .iter()
                        .map(|&q| format!("{:.1}", percentile(&us, q))),
                );
            }
            r
        })
        .collect();
    table(&header, &rows)
}

/// A code fence longer than any run of backticks in `body`.
fn fence(body: &str) -> String {
    let mut longest = 0;
    let mut run = 0;
    for c in body.chars() {
        if c == '`' {
            run += 1;
            longest = longest.max(run);
        } else {
            run = 0;
        }
    }
    "`".repeat((longest + 1).max(3))
}

fn fenced(lang: &str, body: &str) -> String {
    let f = fence(body);
    let nl = if body.ends_with('\n') { "" } else { "\n" };
    format!("{f}{lang}\n{body}{nl}{f}\n")
}

/// What `report.md` is made of.
pub(crate) struct Inputs<'a> {
    pub runs: &'a [ReportRun],
    pub design: Option<&'a DesignSummary>,
    pub config_text: &'a str,
    pub timing_summary: &'a str,
    pub params: &'a MetricParams,
    pub figures: &'a [FigureFiles],
}

fn figure_title(name: &str) -> &'static str {
    match name {
        "tip_displacement" => "Tip displacement (cf. paper Fig. 9)",
        "contact_force" => "Contact force (cf. paper Fig. 10a)",
        "piezo_voltage" => "Commanded piezo voltages",
        "modes" => "Poles of the design and plant models (cf. paper Fig. 3)",
        "timing" => "Control loop wake-up latency",
        _ => "Figure",
    }
}

/// The whole `report.md`.
pub(crate) fn report_markdown(i: &Inputs<'_>) -> String {
    let p = i.params;
    let mut s = String::new();
    let labels: Vec<&str> = i.runs.iter().map(|r| r.label.as_str()).collect();
    let _ = writeln!(s, "# flexlink run report\n");
    let _ = writeln!(s, "Runs: {}.\n", labels.join(", "));
    let _ = writeln!(
        s,
        "Metric parameters: f_d = {} N, settle band ±{} of f_d, contact when f > {} N \
         and released when f ≤ {} N (hysteresis), amplifier limit ±{} V.\n",
        p.f_desired(),
        format_percent(p.settle_band()),
        p.contact_on(),
        p.contact_off(),
        p.voltage_limit()
    );

    let _ = writeln!(s, "## Impact metrics\n");
    let pairs: Vec<(&str, &ImpactMetrics)> = i
        .runs
        .iter()
        .map(|r| (r.label.as_str(), &r.metrics))
        .collect();
    s += &format_metrics_table(&pairs);
    s += "\nThe same numbers, machine-readable: [metrics.json](metrics.json).\n\n";

    let _ = writeln!(s, "## Figures\n");
    for f in i.figures {
        let title = figure_title(f.name);
        let svg = file_name(&f.svg);
        let png = file_name(&f.png);
        let _ = writeln!(
            s,
            "### {title}\n\n![{title}]({svg})\n\n[SVG]({svg}) · [PNG]({png})\n"
        );
    }

    let _ = writeln!(s, "## Structural controller design (cf. paper Table 3)\n");
    match i.design {
        Some(d) => s += &format_design_table(d),
        None => s += "No design summary was given for this run.\n",
    }
    s += "\n";

    let _ = writeln!(s, "## Timing\n");
    let lat: Vec<(&str, &[u64])> = i
        .runs
        .iter()
        .map(|r| (r.label.as_str(), r.latency_ns.as_slice()))
        .collect();
    s += "Wake-up latency of the control loop (time past each period's deadline):\n\n";
    s += &format_latency_table(&lat);
    if !i.timing_summary.trim().is_empty() {
        s += "\nTiming statistics reported by the controller:\n\n";
        s += &fenced("text", i.timing_summary);
    }
    s += "\n";

    let _ = writeln!(s, "## Configuration\n");
    s += &fenced("toml", i.config_text);
    s
}

fn file_name(p: &std::path::Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::DesignRow;

    fn m() -> ImpactMetrics {
        ImpactMetrics {
            impacts: 3,
            contact_losses: 2,
            peak_force_n: 31.4159,
            first_contact_s: Some(0.60123),
            settle_s: None,
            peak_voltage_v: 200.0,
            saturated_s: 0.0123,
            piezo_energy_j: Some(0.001234567),
            truth_impacts: None,
        }
    }

    #[test]
    fn metrics_table_formats_and_aligns() {
        let a = m();
        let b = ImpactMetrics {
            impacts: 12,
            first_contact_s: None,
            piezo_energy_j: None,
            ..m()
        };
        let t = format_metrics_table(&[("with control", &a), ("without", &b)]);
        let lines: Vec<&str> = t.lines().take_while(|l| l.starts_with('|')).collect();
        assert_eq!(lines.len(), 2 + 8);
        let w = lines[0].chars().count();
        assert!(lines.iter().all(|l| l.chars().count() == w), "{t}");
        assert!(t.contains(" 31.416 |"), "{t}");
        assert!(t.contains("0.6012"));
        assert!(t.contains("1.2346e-3"));
        assert!(t.contains(" 200.0 |"));
        assert!(t.contains("— : no contact"));
        assert_eq!(t.lines().filter(|l| l.starts_with('|')).count(), 10);
        assert!(t.contains("—"));
        assert!(!t.contains("ground truth |"), "no truth row without truth");
        let c = ImpactMetrics {
            truth_impacts: Some(3),
            ..m()
        };
        let t = format_metrics_table(&[("a", &c)]);
        assert!(t.contains("impacts, plant ground truth"));
    }

    #[test]
    fn design_table_like_table_3() {
        let d = DesignSummary {
            rows: vec![DesignRow {
                omega_d_open: 22.6,
                zeta_open: 0.01,
                zeta_desired: 0.3,
                omega_d: 23.5,
                zeta: 0.31,
            }],
            kappa: 12.345,
            kappa_bound: Some(10.0),
        };
        let t = format_design_table(&d);
        assert!(t.contains("22.6") && t.contains("0.310") && t.contains("23.5"));
        assert!(
            t.contains("κ") && t.contains("12.35") && t.contains("EXCEEDED"),
            "{t}"
        );
    }

    #[test]
    fn fences_outgrow_backticks_in_the_body() {
        assert_eq!(fenced("toml", "a = 1"), "```toml\na = 1\n```\n");
        assert!(fenced("text", "x ```` y\n").starts_with("`````text\n"));
    }

    #[test]
    fn latency_table_percentiles() {
        let ns: Vec<u64> = (1..=1000).map(|k| k * 1000).collect();
        let t = format_latency_table(&[("r", &ns), ("empty", &[])]);
        assert!(t.contains(" 1000 |") && t.contains("1000.0 |"), "{t}");
        assert!(t.contains("500.0") && t.contains("990.0") && t.contains("999.0"));
        assert!(t.contains("—"));
    }
}
