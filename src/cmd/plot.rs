//! `cell plot`: a PNG line plot of a CSV table (the model card's sweeps), or with
//! `--learning-curve` the plot of a training run's `curve.csv`.
//!
//! The first column is x; every further column is a series, coloured in order by
//! [`cell::plotting::PALETTE`] (blue, orange, green, red, purple, brown, grey). Empty cells
//! are gaps. The header names the x axis and the series (the legend); `--title` and `--y-label`
//! name the rest.

use anyhow::{bail, Context};
use cell::plotting::{plot_xy, Labels, XySeries, PALETTE};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct PlotArgs {
    /// The CSV table: x, then one column per series, with a header row.
    pub csv: PathBuf,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Bottom of the y axis.
    #[arg(long, default_value_t = 0.0)]
    pub y_min: f64,
    /// Top of the y axis.
    #[arg(long, default_value_t = 1.0)]
    pub y_max: f64,
    /// The CSV is a training run's `curve.csv`: plot its learning curve as `cell train` does.
    #[arg(long)]
    pub learning_curve: bool,
    /// The plot's title.
    #[arg(long, default_value = "")]
    pub title: String,
    /// The y axis' name (with its unit).
    #[arg(long, default_value = "")]
    pub y_label: String,
    /// Ticks on the x axis every this much from 0 (default: one at each row's x).
    #[arg(long)]
    pub x_step: Option<f64>,
}

/// The series of a CSV table, and its x values.
pub fn parse_table(text: &str) -> anyhow::Result<(Vec<String>, Vec<XySeries>, Vec<f64>)> {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .context("empty table")?
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    if header.len() < 2 {
        bail!("the table needs an x column and at least one series");
    }
    if header.len() - 1 > PALETTE.len() {
        bail!("at most {} series", PALETTE.len());
    }
    let mut series: Vec<XySeries> = (1..header.len())
        .map(|k| (Vec::new(), PALETTE[k - 1]))
        .collect();
    let mut xs = Vec::new();
    for (n, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let x: f64 = cells[0]
            .parse()
            .with_context(|| format!("row {}: x {:?} is not a number", n + 2, cells[0]))?;
        if !x.is_finite() {
            bail!("row {}: x is not finite", n + 2);
        }
        xs.push(x);
        for (k, s) in series.iter_mut().enumerate() {
            match cells.get(k + 1) {
                None | Some(&"") => {}
                Some(v) => {
                    let y: f64 = v
                        .parse()
                        .with_context(|| format!("row {}: {v:?} is not a number", n + 2))?;
                    s.0.push((x, y));
                }
            }
        }
    }
    Ok((header, series, xs))
}

pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    if args.learning_curve {
        let png = super::train::learning_curve_png(&args.csv)?;
        std::fs::write(&args.out, png)
            .with_context(|| format!("writing {}", args.out.display()))?;
        println!("wrote {}", args.out.display());
        return Ok(());
    }
    let text = std::fs::read_to_string(&args.csv)
        .with_context(|| format!("reading {}", args.csv.display()))?;
    let (header, series, xs) = parse_table(&text)?;
    if args.y_min.partial_cmp(&args.y_max) != Some(std::cmp::Ordering::Less) {
        bail!(
            "--y-min {} must be below --y-max {}",
            args.y_min,
            args.y_max
        );
    }
    let legend: Vec<&str> = header.iter().skip(1).map(String::as_str).collect();
    let xs = match args.x_step {
        Some(step) if step > 0.0 && step.is_finite() => {
            let top = xs.iter().copied().fold(0.0f64, f64::max);
            let n = (top / step).ceil().min(1000.0) as usize;
            (0..=n).map(|k| k as f64 * step).collect()
        }
        Some(step) => bail!("--x-step {step} must be a positive number"),
        None => xs,
    };
    let png = plot_xy(
        &series,
        &xs,
        (args.y_min, args.y_max),
        &Labels {
            title: &args.title,
            x: &header[0],
            y: &args.y_label,
            legend: &legend,
        },
    )?;
    std::fs::write(&args.out, png).with_context(|| format!("writing {}", args.out.display()))?;
    let names = ["blue", "orange", "green", "red", "purple", "brown", "grey"];
    for (k, h) in header.iter().skip(1).enumerate() {
        println!("{}: {h}", names[k]);
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_parse_with_gaps_and_bad_cells_are_named() {
        let (h, s, xs) = parse_table("B,a,b\n2,0.5,\n4,0.6,0.7\n").unwrap();
        assert_eq!(h, ["B", "a", "b"]);
        assert_eq!(xs, [2.0, 4.0]);
        assert_eq!(s[0].0, [(2.0, 0.5), (4.0, 0.6)]);
        assert_eq!(s[1].0, [(4.0, 0.7)]);
        let e = parse_table("B,a\n2,zero\n").unwrap_err().to_string();
        assert!(e.contains("row 2"), "{e}");
        assert!(parse_table("B\n2\n").is_err());
        let png = plot_xy(&s, &xs, (0.4, 0.8), &Labels::default()).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
