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
use crate::metrics::{EnsembleMetrics, ImpactCount, ImpactMetrics, MetricParams};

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

/// One column of the demo's tables: a case that ran, or a case whose
/// controller was refused at start-up, with the reason.
#[derive(Debug, Clone, Copy)]
pub enum Column<'a, M> {
    /// The case ran; its metrics.
    Ran(&'a M),
    /// The case was refused; why (flexlinkd's message).
    Refused(&'a str),
}

/// What a refused case shows in every cell of its column.
const REFUSED: &str = "refused";

/// The label of the impacts row: which count the cells show (the plant's
/// own or the measured force's, [`ImpactCount`]), or, if the columns were
/// counted differently, a generic label and the count in each cell.
fn impacts_label(sources: &[ImpactCount]) -> (String, bool) {
    match sources.first() {
        Some(&first) if sources.iter().all(|&s| s == first) && first != ImpactCount::Mixed => (
            format!("impacts (contact onsets, {})", first.describe()),
            false,
        ),
        _ => ("impacts (contact onsets)".to_string(), true),
    }
}

/// The cell of a column: `f` of a case that ran, "refused" otherwise.
fn cell<M>(c: &Column<'_, M>, f: &dyn Fn(&M) -> String) -> String {
    match c {
        Column::Ran(m) => f(m),
        Column::Refused(_) => REFUSED.to_string(),
    }
}

/// The lines under a table that say why each refused case was refused.
fn refusal_lines<M>(cases: &[(&str, Column<'_, M>)]) -> String {
    let mut out = String::new();
    for (label, c) in cases {
        if let Column::Refused(why) = c {
            let _ = writeln!(out, "\nrefused: {label}: {why}");
        }
    }
    out
}

/// The metrics of one or more runs as a Markdown table, one column per run,
/// followed by a line explaining "—". The demo prints exactly this string
/// and `report.md` contains it verbatim.
///
/// Formats: forces [N] to 3 decimals, times [s] to 4 decimals (0.1 ms,
/// one period at 10 kHz), voltages [V] to 1 decimal, energy [J] with 4
/// significant digits. The impacts row says whose count it shows (the
/// plant's or the measured force's); beside a plant count, a second row
/// shows the measured force's.
pub fn format_metrics_table(runs: &[(&str, &ImpactMetrics)]) -> String {
    let cases: Vec<(&str, Column<'_, ImpactMetrics>)> =
        runs.iter().map(|(l, m)| (*l, Column::Ran(*m))).collect();
    format_case_table(&cases)
}

/// [`format_metrics_table`] with refused cases: each shows "refused" in
/// its column, and a line under the table gives the reason.
pub fn format_case_table(cases: &[(&str, Column<'_, ImpactMetrics>)]) -> String {
    let mut header = vec!["metric".to_string()];
    header.extend(cases.iter().map(|(l, _)| l.to_string()));
    let row = |name: &str, f: &dyn Fn(&ImpactMetrics) -> String| {
        let mut r = vec![name.to_string()];
        r.extend(cases.iter().map(|(_, c)| cell(c, f)));
        r
    };
    let ran: Vec<&ImpactMetrics> = cases
        .iter()
        .filter_map(|(_, c)| match c {
            Column::Ran(m) => Some(*m),
            Column::Refused(_) => None,
        })
        .collect();
    let sources: Vec<ImpactCount> = ran.iter().map(|m| m.impacts_counted_by).collect();
    let (label, per_cell) = impacts_label(&sources);
    let mut rows = vec![row(&label, &|m| {
        if per_cell {
            format!("{} ({})", m.impacts, m.impacts_counted_by.describe())
        } else {
            m.impacts.to_string()
        }
    })];
    if sources.contains(&ImpactCount::Plant) {
        rows.push(row("impacts in the measured force", &|m| {
            m.measured_impacts.to_string()
        }));
    }
    rows.extend([
        row("contact losses", &|m| m.contact_losses.to_string()),
        row("peak contact force [N]", &|m| {
            format!("{:.3}", m.peak_force_n)
        }),
        row("peak force, first impact [N]", &|m| {
            opt(m.first_impact_peak_n, |v| format!("{v:.3}"))
        }),
        row("peak force, later impacts [N]", &|m| {
            opt(m.later_impact_peak_n, |v| format!("{v:.3}"))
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
        out += "\n— : no contact (first contact, first impact), no second impact (later \
                impacts), not in the band at the end (settle), no ground truth recorded (energy).\n";
    }
    out += &refusal_lines(cases);
    out
}

/// The ensemble metrics of each case as a Markdown table: one column per
/// case, each cell "mean / worst" (see [`EnsembleMetrics`] for "worst").
/// The demo prints exactly this string with `--ensemble` and `report.md`
/// contains it verbatim.
pub fn format_ensemble_table(cases: &[(&str, &EnsembleMetrics)]) -> String {
    let cols: Vec<(&str, Column<'_, EnsembleMetrics>)> =
        cases.iter().map(|(l, e)| (*l, Column::Ran(*e))).collect();
    format_ensemble_case_table(&cols)
}

/// [`format_ensemble_table`] with refused cases, as [`format_case_table`].
pub fn format_ensemble_case_table(cases: &[(&str, Column<'_, EnsembleMetrics>)]) -> String {
    let mut header = vec!["metric (mean / worst)".to_string()];
    header.extend(cases.iter().map(|(l, _)| l.to_string()));
    let row = |name: &str, f: &dyn Fn(&EnsembleMetrics) -> String| {
        let mut r = vec![name.to_string()];
        r.extend(cases.iter().map(|(_, c)| cell(c, f)));
        r
    };
    let sources: Vec<ImpactCount> = cases
        .iter()
        .filter_map(|(_, c)| match c {
            Column::Ran(e) => Some(e.worst.impacts_counted_by),
            Column::Refused(_) => None,
        })
        .collect();
    let (label, per_cell) = impacts_label(&sources);
    let mw = |mean: String, worst: String| format!("{mean} / {worst}");
    let mut rows = vec![
        row("members", &|e| e.members.to_string()),
        row(&label, &|e| {
            let v = mw(
                format!("{:.1}", e.mean.impacts),
                e.worst.impacts.to_string(),
            );
            if per_cell {
                format!("{v} ({})", e.worst.impacts_counted_by.describe())
            } else {
                v
            }
        }),
    ];
    if sources.contains(&ImpactCount::Plant) {
        rows.push(row("impacts in the measured force, worst", &|e| {
            e.worst.measured_impacts.to_string()
        }));
    }
    rows.extend([
        row("contact losses", &|e| {
            mw(
                format!("{:.1}", e.mean.contact_losses),
                e.worst.contact_losses.to_string(),
            )
        }),
        row("peak contact force [N]", &|e| {
            mw(
                format!("{:.3}", e.mean.peak_force_n),
                format!("{:.3}", e.worst.peak_force_n),
            )
        }),
        row("later / first impact peak (worst) [-]", &|e| {
            opt(e.worst_later_over_first, |v| format!("{v:.3}"))
        }),
        row("first contact [s]", &|e| {
            mw(
                opt(e.mean.first_contact_s, |v| format!("{v:.4}")),
                opt(e.worst.first_contact_s, |v| format!("{v:.4}")),
            )
        }),
        row("in the settle band from [s]", &|e| {
            mw(
                opt(e.mean.settle_s, |v| format!("{v:.4}")),
                opt(e.worst.settle_s, |v| format!("{v:.4}")),
            )
        }),
        row("peak v_pa magnitude [V]", &|e| {
            mw(
                format!("{:.1}", e.mean.peak_voltage_v + 0.0),
                format!("{:.1}", e.worst.peak_voltage_v + 0.0),
            )
        }),
        row("time in saturation [s]", &|e| {
            mw(
                format!("{:.4}", e.mean.saturated_s + 0.0),
                format!("{:.4}", e.worst.saturated_s + 0.0),
            )
        }),
        row("time in saturation, worst [% of run]", &|e| {
            format!("{:.1}", 100.0 * e.worst_saturated_fraction + 0.0)
        }),
    ]);
    let mut out = table(&header, &rows);
    if rows.iter().flatten().any(|c| c.contains(NONE)) {
        out += "\n— : a member never settles (settle), no member has a second impact \
                (later / first), no contact (first contact).\n";
    }
    out += &refusal_lines(cases);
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
    pub ensemble_table: Option<&'a str>,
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
        "Metric parameters: f_d = {} N, settle band ±{} of f_d, contact in the measured \
         force when f > {} N and released when f ≤ {} N (hysteresis; raised to 8σ̂ and 4σ̂ \
         of the measured force noise σ̂ where that is larger: `force_noise_n` in \
         metrics.json), amplifier limit ±{} V. Impacts are the plant's own count of \
         contact onsets when the recording carries it (`impacts_counted_by`).\n",
        p.f_desired(),
        format_percent(p.settle_band()),
        p.contact_on(),
        p.contact_off(),
        p.voltage_limit()
    );

    if let Some(e) = i.ensemble_table {
        let _ = writeln!(s, "## Impact metrics over the surface ensemble\n");
        s += e;
        s += "\nThe figures and the single-run table below show the member with the \
              surface closest to its nominal position.\n\n";
    }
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
            first_impact_peak_n: Some(31.4159),
            later_impact_peak_n: Some(12.5),
            first_contact_s: Some(0.60123),
            settle_s: None,
            peak_voltage_v: 200.0,
            saturated_s: 0.0123,
            piezo_energy_j: Some(0.001234567),
            truth_impacts: None,
            impacts_counted_by: ImpactCount::MeasuredForce,
            measured_impacts: 3,
            force_noise_n: 0.0,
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
        assert_eq!(lines.len(), 2 + 10);
        let w = lines[0].chars().count();
        assert!(lines.iter().all(|l| l.chars().count() == w), "{t}");
        assert!(t.contains(" 31.416 |"), "{t}");
        assert!(t.contains("0.6012"));
        assert!(t.contains("1.2346e-3"));
        assert!(t.contains(" 200.0 |"));
        assert!(t.contains("— : no contact"));
        assert_eq!(t.lines().filter(|l| l.starts_with('|')).count(), 12);
        assert!(t.contains("—"));
        assert!(
            t.contains("impacts (contact onsets, in the measured force)"),
            "{t}"
        );
        assert!(
            !t.contains("impacts in the measured force"),
            "no second impacts row without a plant count"
        );
        let c = ImpactMetrics {
            truth_impacts: Some(3),
            impacts_counted_by: ImpactCount::Plant,
            measured_impacts: 190,
            ..m()
        };
        let t = format_metrics_table(&[("a", &c)]);
        assert!(
            t.contains("impacts (contact onsets, counted by the plant)"),
            "{t}"
        );
        assert!(t.contains("impacts in the measured force"), "{t}");
        assert!(t.contains(" 190 |"), "{t}");
        // Columns counted differently say so in each cell.
        let t = format_metrics_table(&[("a", &c), ("b", &a)]);
        assert!(t.contains("3 (counted by the plant)"), "{t}");
        assert!(t.contains("3 (in the measured force)"), "{t}");
    }

    #[test]
    fn a_refused_case_shows_in_its_column_with_the_reason() {
        let a = m();
        let t = format_case_table(&[
            ("paper", Column::Refused("the gains are unstable")),
            ("flexlink", Column::Ran(&a)),
        ]);
        let lines: Vec<&str> = t.lines().filter(|l| l.starts_with('|')).collect();
        assert_eq!(lines.len(), 12, "{t}");
        assert!(
            lines[2..].iter().all(|l| l.contains("refused")),
            "every row of the refused column: {t}"
        );
        assert!(t.contains(" 31.416 |"), "{t}");
        assert!(
            t.contains("\nrefused: paper: the gains are unstable\n"),
            "{t}"
        );
        // The impacts row names the count of the cases that ran.
        assert!(
            t.contains("impacts (contact onsets, in the measured force)"),
            "{t}"
        );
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
