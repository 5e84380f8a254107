//! The learning curve: a CSV of evaluation points and a PNG plot of it.
//!
//! The PNG is drawn into an RGB buffer and deflated here, so no image crate is needed; every plot
//! has a title, named axes and a legend ([`Labels`], in a 3×5 pixel font of capitals).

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

/// An RGB canvas.
pub struct Canvas {
    pub w: usize,
    pub h: usize,
    px: Vec<u8>,
}

impl Canvas {
    pub fn new(w: usize, h: usize) -> Canvas {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }

    pub fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A line of thickness `t` (Bresenham, stamped).
    pub fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3], t: i64) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            for ox in 0..t {
                for oy in 0..t {
                    self.set(x + ox - t / 2, y + oy - t / 2, c);
                }
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Text in a 3×5 pixel font (digits, capitals, a few signs; lower case drawn as capitals),
    /// scaled by `s`.
    pub fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3], scale: i64) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        for a in 0..scale {
                            for b in 0..scale {
                                self.set(
                                    x + (k as i64 * 4 + col) * scale + a,
                                    y + row as i64 * scale + b,
                                    c,
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    /// The canvas as a PNG file: rows filtered by "Up" (a row like the one above becomes
    /// zeros) and deflated with the fixed Huffman code and runs (distance-1 matches), which
    /// shrinks these plots of mostly white space from ≈ 1.2 MB (stored) to some kilobytes.
    pub fn to_png(&self) -> Vec<u8> {
        let stride = self.w * 3;
        let mut raw = Vec::with_capacity((stride + 1) * self.h);
        for (r, row) in self.px.chunks_exact(stride).enumerate() {
            if r == 0 {
                raw.push(0);
                raw.extend_from_slice(row);
            } else {
                raw.push(2);
                let up = &self.px[(r - 1) * stride..r * stride];
                raw.extend(row.iter().zip(up).map(|(&a, &b)| a.wrapping_sub(b)));
            }
        }
        let mut z = vec![0x78, 0x01];
        z.extend_from_slice(&deflate_fixed(&raw));
        z.extend_from_slice(&adler32(&raw).to_be_bytes());
        let mut out = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&(self.w as u32).to_be_bytes());
        ihdr.extend_from_slice(&(self.h as u32).to_be_bytes());
        ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(&mut out, b"IDAT", &z);
        chunk(&mut out, b"IEND", &[]);
        out
    }
}

/// Bits written least significant first, as deflate wants.
struct BitWriter {
    out: Vec<u8>,
    acc: u64,
    n: u32,
}

impl BitWriter {
    fn put(&mut self, v: u32, bits: u32) {
        self.acc |= (v as u64) << self.n;
        self.n += bits;
        while self.n >= 8 {
            self.out.push(self.acc as u8);
            self.acc >>= 8;
            self.n -= 8;
        }
    }

    /// A Huffman code, whose bits go most significant first.
    fn code(&mut self, code: u32, bits: u32) {
        self.put(code.reverse_bits() >> (32 - bits), bits);
    }

    /// Literal/length symbol `v` (0..=287) in the fixed code.
    fn sym(&mut self, v: u32) {
        match v {
            0..=143 => self.code(0x30 + v, 8),
            144..=255 => self.code(0x190 + v - 144, 9),
            256..=279 => self.code(v - 256, 7),
            _ => self.code(0xC0 + v - 280, 8),
        }
    }
}

const LEN_BASE: [u32; 29] = [
    3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131,
    163, 195, 227, 258,
];
const LEN_EXTRA: [u32; 29] = [
    0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0,
];

/// One final deflate block with the fixed Huffman code: literals, and runs of the previous byte
/// as matches at distance 1.
pub fn deflate_fixed(data: &[u8]) -> Vec<u8> {
    let mut w = BitWriter {
        out: Vec::new(),
        acc: 0,
        n: 0,
    };
    w.put(1, 1); // final block
    w.put(1, 2); // fixed Huffman
    let mut i = 0;
    while i < data.len() {
        let mut run = 0;
        if i > 0 {
            while run < 258 && i + run < data.len() && data[i + run] == data[i - 1] {
                run += 1;
            }
        }
        if run >= 3 {
            let k = LEN_BASE
                .iter()
                .rposition(|&b| b as usize <= run)
                .unwrap_or(0);
            w.sym(257 + k as u32);
            if LEN_EXTRA[k] > 0 {
                w.put(run as u32 - LEN_BASE[k], LEN_EXTRA[k]);
            }
            w.code(0, 5); // distance 1
            i += run;
        } else {
            w.sym(data[i] as u32);
            i += 1;
        }
    }
    w.sym(256);
    if w.n > 0 {
        w.out.push(w.acc as u8);
    }
    w.out
}

/// The 3×5 bitmap of `c` (rows top to bottom, bit 2 the left column); unknown characters blank.
pub fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        'k' => [4, 5, 6, 5, 5],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '/' => [1, 1, 2, 4, 4],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        ':' => [0, 2, 0, 2, 0],
        '=' => [0, 7, 0, 7, 0],
        ',' => [0, 0, 0, 2, 4],
        '%' => [5, 1, 2, 4, 5],
        '_' => [0, 0, 0, 0, 7],
        // Other letters in capitals (the font has one case; 'k' and 'M' are the tick suffixes).
        c if c.is_ascii_lowercase() => glyph(c.to_ascii_uppercase()),
        _ => [0; 5],
    }
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = out.len();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let crc = crc32(&out[start..]);
    out.extend_from_slice(&crc.to_be_bytes());
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 == 1 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn adler32(data: &[u8]) -> u32 {
    let (mut a, mut b) = (1u32, 0u32);
    for &v in data {
        a = (a + v as u32) % 65521;
        b = (b + a) % 65521;
    }
    (b << 16) | a
}

fn short(v: u64) -> String {
    if v >= 1_000_000 {
        format!("{:.1}M", v as f64 / 1e6)
    } else if v >= 1000 {
        format!("{}k", v / 1000)
    } else {
        v.to_string()
    }
}

/// One line of [`plot_xy`]: (x, y) points and an RGB colour.
pub type XySeries = (Vec<(f64, f64)>, [u8; 3]);

/// Colours for the series of a plot, in order (blue, orange, green, red, purple, brown, grey).
pub const PALETTE: [[u8; 3]; 7] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [127, 127, 127],
];

/// The words of a plot: a title, the axes' names (with units), one legend entry per series.
#[derive(Clone, Copy, Debug, Default)]
pub struct Labels<'a> {
    pub title: &'a str,
    pub x: &'a str,
    pub y: &'a str,
    pub legend: &'a [&'a str],
}

/// Plots lines of (x, y) points, x labelled at `x_ticks`, y from `y.0` to `y.1` with ten grid
/// lines, with a title, axis names and a legend. Points outside the y range are clamped to its
/// edges; a series of one point is a dot.
pub fn plot_xy(series: &[XySeries], x_ticks: &[f64], y: (f64, f64), labels: &Labels) -> Vec<u8> {
    let (w, h) = (800usize, 540usize);
    let (ml, mr, mt, mb) = (70i64, 30i64, 40i64, 60i64);
    let mut c = Canvas::new(w, h);
    let xs = series
        .iter()
        .flat_map(|(p, _)| p.iter().map(|q| q.0))
        .chain(x_ticks.iter().copied());
    let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in xs.filter(|x| x.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
    }
    if x0 >= x1 {
        (x0, x1) = (x0.min(0.0), x0.max(0.0) + 1.0);
    }
    let pad = (x1 - x0) * 0.04;
    let (x0, x1) = (x0 - pad, x1 + pad);
    let (y0, y1) = if y.0 < y.1 { y } else { (0.0, 1.0) };
    let (pw, ph) = (w as i64 - ml - mr, h as i64 - mt - mb);
    let px = |x: f64| ml + ((x - x0) / (x1 - x0) * pw as f64) as i64;
    let py = |v: f64| mt + ph - (((v - y0) / (y1 - y0)).clamp(0.0, 1.0) * ph as f64) as i64;
    for k in 0..=10 {
        let v = y0 + (y1 - y0) * k as f64 / 10.0;
        let yy = py(v);
        let col = if k % 5 == 0 { [170; 3] } else { [225; 3] };
        c.line((ml, yy), (ml + pw, yy), col, 1);
        c.text(8, yy - 5, &format!("{v:.3}"), [0; 3], 2);
    }
    c.line((ml, mt), (ml, mt + ph), [0; 3], 2);
    c.line((ml, mt + ph), (ml + pw, mt + ph), [0; 3], 2);
    for &t in x_ticks {
        let x = px(t);
        c.line((x, mt + ph), (x, mt + ph + 6), [0; 3], 1);
        let label = if t.fract() == 0.0 && t >= 1000.0 {
            short(t as u64)
        } else if t.fract() == 0.0 {
            format!("{t:.0}")
        } else {
            // Three decimals at most, without trailing zeros (0.30000000000000004 reads 0.3).
            let l = format!("{t:.3}");
            l.trim_end_matches('0').trim_end_matches('.').to_string()
        };
        c.text(x - 4 * label.len() as i64, mt + ph + 12, &label, [0; 3], 2);
    }
    for (pts, col) in series {
        let pts: Vec<&(f64, f64)> = pts
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        for win in pts.windows(2) {
            c.line(
                (px(win[0].0), py(win[0].1)),
                (px(win[1].0), py(win[1].1)),
                *col,
                3,
            );
        }
        for p in &pts {
            c.line((px(p.0), py(p.1)), (px(p.0), py(p.1)), *col, 7);
        }
    }
    c.text(ml, 10, labels.title, [0; 3], 3);
    let xw = 8 * labels.x.chars().count() as i64;
    c.text(ml + (pw - xw) / 2, mt + ph + 36, labels.x, [0; 3], 2);
    c.text(ml + 6, mt + 6, labels.y, [0; 3], 2);
    // The legend, top right inside the plot: a short line of the series' colour, then its name.
    let widest = labels
        .legend
        .iter()
        .map(|l| l.chars().count())
        .max()
        .unwrap_or(0) as i64;
    let lx = ml + pw - 36 - 8 * widest;
    let shown = labels.legend.len().min(series.len()) as i64;
    if shown > 0 {
        // A white box with a grey frame under the legend, so lines behind it do not cross it.
        let (bx0, by0, bx1, by1) = (lx - 6, mt + 24, ml + pw - 2, mt + 32 + 16 * shown);
        for yy in by0..by1 {
            for xx in bx0..bx1 {
                c.set(xx, yy, [255; 3]);
            }
        }
        c.line((bx0, by0), (bx1, by0), [170; 3], 1);
        c.line((bx0, by1), (bx1, by1), [170; 3], 1);
        c.line((bx0, by0), (bx0, by1), [170; 3], 1);
        c.line((bx1, by0), (bx1, by1), [170; 3], 1);
    }
    for (k, (name, (_, col))) in labels.legend.iter().zip(series).enumerate() {
        let ly = mt + 30 + 16 * k as i64;
        c.line((lx, ly + 4), (lx + 22, ly + 4), *col, 3);
        c.text(lx + 28, ly, name, [0; 3], 2);
    }
    c.to_png()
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
    fn checksums_match_known_values() {
        assert_eq!(crc32(b"IEND"), 0xae42_6082);
        assert_eq!(adler32(b"Wikipedia"), 0x11e6_0398);
    }

    /// zlib (Python's, an independent decoder) inflates what [`deflate_fixed`] wrote: runs of
    /// every length class, literals of all four code ranges, and the start of the data.
    #[test]
    fn deflate_output_inflates_to_the_input() {
        let mut data = Vec::new();
        for k in 0..600u32 {
            data.extend(std::iter::repeat_n(
                (k * 37 % 256) as u8,
                (k % 300) as usize,
            ));
            data.push((k * 101 % 256) as u8);
        }
        let mut z = vec![0x78, 0x01];
        z.extend_from_slice(&deflate_fixed(&data));
        z.extend_from_slice(&adler32(&data).to_be_bytes());
        let mut child = std::process::Command::new("python3")
            .args([
                "-c",
                "import sys,zlib; sys.stdout.buffer.write(zlib.decompress(sys.stdin.buffer.read()))",
            ])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("python3 (a documented requirement of the test suite)");
        let mut stdin = child.stdin.take().unwrap();
        let writer = std::thread::spawn(move || {
            std::io::Write::write_all(&mut stdin, &z).unwrap();
        });
        let out = child.wait_with_output().unwrap();
        writer.join().unwrap();
        assert!(out.status.success(), "zlib refused the stream");
        assert_eq!(out.stdout, data);
        // A plot compresses to a small fraction of its 1.2 MB of pixels.
        let png = sample_plot();
        assert!(png.len() < 100_000, "{} bytes", png.len());
    }

    /// A labelled plot of one three-point series.
    fn sample_plot() -> Vec<u8> {
        plot_xy(
            &[(vec![(0.0, 0.2), (100.0, 0.5), (200.0, 0.6)], [0, 0, 255])],
            &[0.0, 100.0, 200.0],
            (0.0, 1.0),
            &Labels {
                title: "A title",
                x: "steps",
                y: "utilization",
                legend: &["one series"],
            },
        )
    }

    #[test]
    fn the_font_draws_letters_and_lower_case_as_capitals() {
        assert_ne!(glyph('A'), [0; 5]);
        assert_eq!(glyph('a'), glyph('A'));
        assert_eq!(glyph('z'), glyph('Z'));
        assert_ne!(glyph('W'), glyph('M'));
        assert_eq!(
            glyph('k'),
            [4, 5, 6, 5, 5],
            "the thousands suffix keeps its shape"
        );
        // Labels change the picture.
        let bare = plot_xy(
            &[(vec![(0.0, 0.5)], [0; 3])],
            &[0.0],
            (0.0, 1.0),
            &Labels::default(),
        );
        let named = plot_xy(
            &[(vec![(0.0, 0.5)], [0; 3])],
            &[0.0],
            (0.0, 1.0),
            &Labels {
                title: "T",
                ..Labels::default()
            },
        );
        assert_ne!(bare, named);
    }

    #[test]
    fn png_has_signature_and_chunks() {
        let png = sample_plot();
        assert_eq!(&png[..8], &[0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a]);
        assert_eq!(&png[12..16], b"IHDR");
        assert_eq!(&png[png.len() - 8..png.len() - 4], b"IEND");
    }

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
