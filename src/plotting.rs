//! Plots for the operator and the model card: lines of (x, y) points with a title, named axes
//! and a legend, in a 3×5 pixel font of capitals, written as PNG by tiny-skia.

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

    /// The canvas as a PNG file (tiny-skia's encoder).
    pub fn to_png(&self) -> anyhow::Result<Vec<u8>> {
        let (w, h) = (self.w as u32, self.h as u32);
        let mut pm = tiny_skia::Pixmap::new(w, h)
            .ok_or_else(|| anyhow::anyhow!("a plot of {w} x {h} pixels"))?;
        for (d, s) in pm
            .data_mut()
            .chunks_exact_mut(4)
            .zip(self.px.chunks_exact(3))
        {
            d.copy_from_slice(&[s[0], s[1], s[2], 255]);
        }
        pm.encode_png()
            .map_err(|e| anyhow::anyhow!("encoding a PNG: {e}"))
    }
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
pub fn plot_xy(
    series: &[XySeries],
    x_ticks: &[f64],
    y: (f64, f64),
    labels: &Labels,
) -> anyhow::Result<Vec<u8>> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
        .unwrap()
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
        )
        .unwrap();
        let named = plot_xy(
            &[(vec![(0.0, 0.5)], [0; 3])],
            &[0.0],
            (0.0, 1.0),
            &Labels {
                title: "T",
                ..Labels::default()
            },
        )
        .unwrap();
        assert_ne!(bare, named);
    }

    #[test]
    fn png_has_signature_and_chunks() {
        let png = sample_plot();
        assert_eq!(&png[..8], &[0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a]);
        assert_eq!(&png[12..16], b"IHDR");
        assert_eq!(&png[png.len() - 8..png.len() - 4], b"IEND");
        // Decoded again, the plot is white with the series' blue in it, and small.
        let back = tiny_skia::Pixmap::decode_png(&png).unwrap();
        assert_eq!((back.width(), back.height()), (800, 540));
        let px = back.pixels();
        assert_eq!(px[0].red(), 255);
        assert!(px
            .iter()
            .any(|p| (p.red(), p.green(), p.blue()) == (0, 0, 255)));
        assert!(png.len() < 100_000, "{} bytes", png.len());
    }
}
