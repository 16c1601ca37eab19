//! The demo's results table, as fixed-width text.

use super::Row;

/// The table: one line per run, accuracy (metres), mean iterations, MFLOPs per scene, scenes/s.
pub fn render_table(rows: &[Row]) -> String {
    let header = [
        "run",
        "minADE",
        "minFDE",
        "MR",
        "brier-minFDE",
        "mean iters",
        "MFLOPs/scene",
        "scenes/s",
    ];
    let cells: Vec<[String; 8]> = rows
        .iter()
        .map(|r| {
            [
                r.label.clone(),
                format!("{:.3}", r.metrics.min_ade),
                format!("{:.3}", r.metrics.min_fde),
                format!("{:.3}", r.metrics.miss_rate),
                format!("{:.3}", r.metrics.brier_min_fde),
                format!("{:.2}", r.mean_iterations),
                format!("{:.1}", r.mflops),
                format!("{:.0}", r.scenes_per_second),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for row in &cells {
        for (w, c) in widths.iter_mut().zip(row) {
            *w = (*w).max(c.len());
        }
    }
    let line = |items: &[String]| -> String {
        let mut out = String::new();
        for (i, (item, w)) in items.iter().zip(widths).enumerate() {
            if i == 0 {
                out.push_str(&format!("{item:<w$}"));
            } else {
                out.push_str(&format!("  {item:>w$}"));
            }
        }
        out.trim_end().to_string()
    };
    let mut out = line(&header.map(String::from));
    out.push('\n');
    let total = widths.iter().sum::<usize>() + 2 * (widths.len() - 1);
    out.push_str(&"-".repeat(total));
    out.push('\n');
    for row in &cells {
        out.push_str(&line(row));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::Metrics;

    #[test]
    fn columns_line_up() {
        let row = |label: &str, fde: f64| Row {
            label: label.into(),
            metrics: Metrics {
                scenes: 10,
                min_ade: 1.0,
                min_fde: fde,
                miss_rate: 0.5,
                brier_min_fde: 2.0,
            },
            mean_iterations: 1.5,
            mflops: 12.25,
            scenes_per_second: 1234.0,
        };
        let text = render_table(&[row("backbone alone", 2.5), row("fixed 1", 12.25)]);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[0].starts_with("run") && lines[0].contains("minFDE"));
        assert_eq!(lines[2].len(), lines[3].len());
        assert!(lines[3].contains("12.250") && lines[3].ends_with("1234"));
    }
}
