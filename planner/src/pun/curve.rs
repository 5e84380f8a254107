//! The learning curve: a CSV of evaluation points (the binary plots it, `cell plot`).

use std::io::Write;

/// One evaluation point.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CurvePoint {
    pub updates: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub wall_s: f64,
    /// Mean utilization of the training episodes finished since the previous point.
    pub train_uti: f64,
    /// Held-back evaluation (arg-max policy).
    pub eval_uti: f64,
    pub eval_num: f64,
    pub eval_unpacks: f64,
    pub loss: f32,
    pub entropy: f32,
    pub lr: f32,
}

pub const CSV_HEADER: &str =
    "updates,env_steps,episodes,wall_s,train_uti,eval_uti,eval_num,eval_unpacks,loss,entropy,lr";

impl CurvePoint {
    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{:.1},{:.4},{:.4},{:.2},{:.2},{:.5},{:.4},{:.6}",
            self.updates,
            self.env_steps,
            self.episodes,
            self.wall_s,
            self.train_uti,
            self.eval_uti,
            self.eval_num,
            self.eval_unpacks,
            self.loss,
            self.entropy,
            self.lr
        )
    }

    /// Parses a row written by [`CurvePoint::csv_row`].
    pub fn parse(line: &str) -> Option<CurvePoint> {
        let f: Vec<&str> = line.trim().split(',').collect();
        if f.len() != 11 {
            return None;
        }
        Some(CurvePoint {
            updates: f[0].parse().ok()?,
            env_steps: f[1].parse().ok()?,
            episodes: f[2].parse().ok()?,
            wall_s: f[3].parse().ok()?,
            train_uti: f[4].parse().ok()?,
            eval_uti: f[5].parse().ok()?,
            eval_num: f[6].parse().ok()?,
            eval_unpacks: f[7].parse().ok()?,
            loss: f[8].parse().ok()?,
            entropy: f[9].parse().ok()?,
            lr: f[10].parse().ok()?,
        })
    }
}

/// Appends rows to a CSV file, writing the header first if the file is new.
pub fn append_csv(path: &std::path::Path, rows: &[CurvePoint]) -> std::io::Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)?;
    if new {
        writeln!(f, "{CSV_HEADER}")?;
    }
    for r in rows {
        writeln!(f, "{}", r.csv_row())?;
    }
    Ok(())
}

/// Reads the points of a CSV written by [`append_csv`] (bad lines skipped).
pub fn read_csv(path: &std::path::Path) -> std::io::Result<Vec<CurvePoint>> {
    let text = std::fs::read_to_string(path)?;
    Ok(text.lines().skip(1).filter_map(CurvePoint::parse).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_rows_round_trip() {
        let p = CurvePoint {
            updates: 5,
            env_steps: 250,
            episodes: 7,
            wall_s: 1.5,
            train_uti: 0.5,
            eval_uti: 0.625,
            eval_num: 12.5,
            eval_unpacks: 0.25,
            loss: 0.125,
            entropy: 0.5,
            lr: 0.001,
        };
        assert_eq!(CurvePoint::parse(&p.csv_row()), Some(p));
    }
}
