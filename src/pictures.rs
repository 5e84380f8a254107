//! Pictures for the operator: packed bins in 3-D (an isometric view, shaded so that heights
//! read), drawn with tiny-skia and written as PNG, and the frames of `cell replay --animate`.
//!
//! Boxes are drawn as unit voxels in painter's order (farthest first: ascending x + y + z, the
//! view direction being (1, 1, 1)); a voxel face is drawn only where nothing is in front of it,
//! and outlined only where it borders another box, so each box reads as one solid.
//!
//! Why one long file (700 lines): one renderer for every picture; 125 lines are tests.

use controller::io::{BinSpot, Decision, DecisionKind};
use planner::geometry::BinDims;
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

/// A box to draw, in grid cells (x along the bin's length, y along its width, z up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Box3 {
    pub at: [u8; 3],
    pub size: [u8; 3],
    pub colour: [u8; 3],
    /// Outline: `None` dark, or this colour, drawn thicker (re-packed items, the item in hand).
    pub outline: Option<[u8; 3]>,
}

/// One picture: the bin, what the buffer holds, a caption, and a colour key.
pub struct Picture<'a> {
    pub dims: BinDims,
    pub boxes: &'a [Box3],
    /// Items in the buffer (drawn beside the bin, one slot each); `None`: not known, not drawn.
    pub buffer: Option<&'a [Box3]>,
    /// Lines above the picture.
    pub caption: &'a [String],
    /// Colour key below it: a gradient with its two end labels, and extra swatches.
    pub key: Option<(&'a str, &'a str, &'a str)>,
    pub swatches: &'a [([u8; 3], &'a str)],
    /// A warning line (a safe stop), drawn in red.
    pub alert: Option<&'a str>,
}

/// Pixels per grid cell along an axis.
const U: f32 = 22.0;
const COS30: f32 = 0.866_025_4;
const TEXT: f32 = 2.0;

/// Colour of `t` in 0..=1 on a perceptually ordered map (viridis's end points and three
/// between, linearly interpolated).
pub fn ramp(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * 4.0;
    let k = (t.floor() as usize).min(3);
    let f = t - k as f64;
    std::array::from_fn(|i| (STOPS[k][i] + (STOPS[k + 1][i] - STOPS[k][i]) * f).round() as u8)
}

fn paint(c: [u8; 3], alpha: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(c[0], c[1], c[2], alpha));
    p.anti_alias = true;
    p
}

fn shade(c: [u8; 3], f: f32) -> [u8; 3] {
    c.map(|v| (f32::from(v) * f).round().clamp(0.0, 255.0) as u8)
}

/// Text in the 3×5 font of `crate::plotting`, each font pixel `TEXT`² screen pixels.
fn text(pm: &mut Pixmap, x: f32, y: f32, s: &str, c: [u8; 3]) {
    let p = paint(c, 255);
    for (k, ch) in s.chars().enumerate() {
        let g = crate::plotting::glyph(ch);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits >> (2 - col) & 1 == 1 {
                    let px = x + (k as f32 * 4.0 + col as f32) * TEXT;
                    let py = y + row as f32 * TEXT;
                    if let Some(r) = Rect::from_xywh(px, py, TEXT, TEXT) {
                        pm.fill_rect(r, &p, Transform::identity(), None);
                    }
                }
            }
        }
    }
}

fn text_width(s: &str) -> f32 {
    s.chars().count() as f32 * 4.0 * TEXT
}

/// The isometric projection of grid point `p` about the screen origin `o`.
fn project(o: (f32, f32), p: [f32; 3]) -> (f32, f32) {
    (
        o.0 + (p[0] - p[1]) * U * COS30,
        o.1 + (p[0] + p[1]) * U * 0.5 - p[2] * U,
    )
}

fn quad(pm: &mut Pixmap, o: (f32, f32), pts: [[f32; 3]; 4], fill: Option<Paint>) {
    let mut pb = PathBuilder::new();
    for (k, p) in pts.iter().enumerate() {
        let (x, y) = project(o, *p);
        if k == 0 {
            pb.move_to(x, y);
        } else {
            pb.line_to(x, y);
        }
    }
    pb.close();
    if let (Some(path), Some(mut f)) = (pb.finish(), fill) {
        // Hard edges: anti-aliased neighbours would leave seams between the voxel faces of
        // one box (the outlines are anti-aliased).
        f.anti_alias = false;
        pm.fill_path(&path, &f, FillRule::Winding, Transform::identity(), None);
    }
}

fn line(pm: &mut Pixmap, o: (f32, f32), a: [f32; 3], b: [f32; 3], c: [u8; 3], width: f32) {
    let mut pb = PathBuilder::new();
    let (x0, y0) = project(o, a);
    let (x1, y1) = project(o, b);
    pb.move_to(x0, y0);
    pb.line_to(x1, y1);
    if let Some(path) = pb.finish() {
        let stroke = Stroke {
            width,
            ..Stroke::default()
        };
        pm.stroke_path(&path, &paint(c, 255), &stroke, Transform::identity(), None);
    }
}

/// A voxel face: drawn or not, its corners, its shade, and for each edge (corners k, k + 1)
/// the in-plane neighbour that decides whether the edge is a box's outline.
type Face = (bool, [[f32; 3]; 4], f32, [(i64, i64, i64); 4]);

/// Draws `boxes` in a space of `dims` cells with its origin projected at `o`.
fn draw_boxes(pm: &mut Pixmap, o: (f32, f32), dims: [usize; 3], boxes: &[Box3]) {
    let [l, w, h] = dims;
    // Voxel owner: index into `boxes` + 1 (0 empty).
    let mut owner = vec![0usize; l * w * h];
    let idx = |x: usize, y: usize, z: usize| (x * w + y) * h + z;
    for (k, b) in boxes.iter().enumerate() {
        for x in b.at[0] as usize..(b.at[0] as usize + b.size[0] as usize).min(l) {
            for y in b.at[1] as usize..(b.at[1] as usize + b.size[1] as usize).min(w) {
                for z in b.at[2] as usize..(b.at[2] as usize + b.size[2] as usize).min(h) {
                    owner[idx(x, y, z)] = k + 1;
                }
            }
        }
    }
    let at = |x: i64, y: i64, z: i64| -> usize {
        if x < 0 || y < 0 || z < 0 || x >= l as i64 || y >= w as i64 || z >= h as i64 {
            0
        } else {
            owner[idx(x as usize, y as usize, z as usize)]
        }
    };
    let mut order: Vec<(usize, usize, usize)> = (0..l)
        .flat_map(|x| (0..w).flat_map(move |y| (0..h).map(move |z| (x, y, z))))
        .filter(|&(x, y, z)| owner[idx(x, y, z)] != 0)
        .collect();
    order.sort_by_key(|&(x, y, z)| x + y + z);
    for (x, y, z) in order {
        let me = owner[idx(x, y, z)];
        let b = boxes[me - 1];
        let (xi, yi, zi) = (x as i64, y as i64, z as i64);
        let (xf, yf, zf) = (x as f32, y as f32, z as f32);
        let (edge_c, edge_w) = match b.outline {
            Some(c) => (c, 2.5),
            None => (shade(b.colour, 0.35), 1.0),
        };
        let faces: [Face; 3] = [
            (
                at(xi, yi, zi + 1) == 0,
                [
                    [xf, yf, zf + 1.0],
                    [xf + 1.0, yf, zf + 1.0],
                    [xf + 1.0, yf + 1.0, zf + 1.0],
                    [xf, yf + 1.0, zf + 1.0],
                ],
                1.0,
                [(0, -1, 0), (1, 0, 0), (0, 1, 0), (-1, 0, 0)],
            ),
            (
                at(xi + 1, yi, zi) == 0,
                [
                    [xf + 1.0, yf, zf],
                    [xf + 1.0, yf + 1.0, zf],
                    [xf + 1.0, yf + 1.0, zf + 1.0],
                    [xf + 1.0, yf, zf + 1.0],
                ],
                0.78,
                [(0, 0, -1), (0, 1, 0), (0, 0, 1), (0, -1, 0)],
            ),
            (
                at(xi, yi + 1, zi) == 0,
                [
                    [xf, yf + 1.0, zf],
                    [xf + 1.0, yf + 1.0, zf],
                    [xf + 1.0, yf + 1.0, zf + 1.0],
                    [xf, yf + 1.0, zf + 1.0],
                ],
                0.6,
                [(0, 0, -1), (1, 0, 0), (0, 0, 1), (-1, 0, 0)],
            ),
        ];
        for (visible, pts, f, nbrs) in faces {
            if !visible {
                continue;
            }
            quad(pm, o, pts, Some(paint(shade(b.colour, f), 255)));
            for (k, (dx, dy, dz)) in nbrs.iter().enumerate() {
                if at(xi + dx, yi + dy, zi + dz) != me {
                    line(pm, o, pts[k], pts[(k + 1) % 4], edge_c, edge_w);
                }
            }
        }
    }
}

/// The picture as pixels.
pub fn render(p: &Picture) -> anyhow::Result<Pixmap> {
    let (l, w, h) = (p.dims.l as usize, p.dims.w as usize, p.dims.h as usize);
    let (lf, wf, hf) = (l as f32, w as f32, h as f32);
    // The alert line is always reserved: frames of one animation keep one size.
    let top = 28.0 + p.caption.len() as f32 * 14.0;
    let bin_w = (lf + wf) * U * COS30;
    let bin_h = (lf + wf) * U * 0.5 + hf * U;
    let slots = p.buffer.map_or(1, |b| b.len().max(1));
    // Room for the widest item the buffer could hold (no side beyond half the bin's), so every
    // frame of an animation keeps one size.
    let side = ((lf + wf) * 0.5 * U * COS30).max(5.0 * U) + 10.0;
    let width = (bin_w + 60.0 + side + 20.0).max(420.0);
    let height = top + bin_h + 30.0 + 60.0;
    let mut pm = Pixmap::new(width as u32, height as u32)
        .ok_or_else(|| anyhow::anyhow!("a picture of {width} x {height} pixels"))?;
    pm.fill(Color::from_rgba8(250, 250, 247, 255));
    let mut y = 10.0;
    for c in p.caption {
        text(&mut pm, 12.0, y, c, [30, 30, 30]);
        y += 14.0;
    }
    if let Some(a) = p.alert {
        text(&mut pm, 12.0, y, a, [200, 20, 20]);
    }
    // The bin: its origin (x = y = z = 0 corner) projects to the top of the drawing.
    let o = (20.0 + wf * U * COS30, top + hf * U + 6.0);
    let wall = paint([205, 208, 214], 255);
    let grid = [175, 178, 186];
    quad(
        &mut pm,
        o,
        [
            [0.0, 0.0, 0.0],
            [lf, 0.0, 0.0],
            [lf, wf, 0.0],
            [0.0, wf, 0.0],
        ],
        Some(paint([225, 227, 231], 255)),
    );
    quad(
        &mut pm,
        o,
        [
            [0.0, 0.0, 0.0],
            [lf, 0.0, 0.0],
            [lf, 0.0, hf],
            [0.0, 0.0, hf],
        ],
        Some(wall.clone()),
    );
    quad(
        &mut pm,
        o,
        [
            [0.0, 0.0, 0.0],
            [0.0, wf, 0.0],
            [0.0, wf, hf],
            [0.0, 0.0, hf],
        ],
        Some(paint([190, 194, 201], 255)),
    );
    for i in 0..=l {
        let x = i as f32;
        line(&mut pm, o, [x, 0.0, 0.0], [x, wf, 0.0], grid, 0.6);
        line(&mut pm, o, [x, 0.0, 0.0], [x, 0.0, hf], grid, 0.6);
    }
    for j in 0..=w {
        let y = j as f32;
        line(&mut pm, o, [0.0, y, 0.0], [lf, y, 0.0], grid, 0.6);
        line(&mut pm, o, [0.0, y, 0.0], [0.0, y, hf], grid, 0.6);
    }
    for k in 0..=h {
        let z = k as f32;
        line(&mut pm, o, [0.0, 0.0, z], [lf, 0.0, z], grid, 0.6);
        line(&mut pm, o, [0.0, 0.0, z], [0.0, wf, z], grid, 0.6);
    }
    draw_boxes(&mut pm, o, [l, w, h], p.boxes);
    // The rim in front, so the bin's extent reads.
    let rim = [150, 155, 165];
    for (a, b) in [
        ([lf, 0.0, hf], [lf, wf, hf]),
        ([0.0, wf, hf], [lf, wf, hf]),
        ([lf, wf, 0.0], [lf, wf, hf]),
        ([lf, 0.0, 0.0], [lf, 0.0, hf]),
        ([0.0, wf, 0.0], [0.0, wf, hf]),
        ([0.0, 0.0, hf], [lf, 0.0, hf]),
        ([0.0, 0.0, hf], [0.0, wf, hf]),
    ] {
        line(&mut pm, o, a, b, rim, 1.0);
    }
    // The buffer: one slot per item, stacked down the right side.
    if let Some(buffer) = p.buffer {
        let bx = 20.0 + bin_w + 40.0;
        text(&mut pm, bx, top, "BUFFER", [30, 30, 30]);
        let slot_h = (bin_h - 20.0) / slots as f32;
        for (k, b) in buffer.iter().enumerate() {
            let s = b.size.map(|v| v.max(1) as usize);
            // The box's leftmost corner is w·cos30 left of its origin, its top h above it.
            let o = (
                bx + s[1] as f32 * U * COS30,
                top + 20.0 + slot_h * k as f32 + s[2] as f32 * U,
            );
            let mut one = *b;
            one.at = [0, 0, 0];
            draw_boxes(&mut pm, o, s, std::slice::from_ref(&one));
        }
        if buffer.is_empty() {
            text(&mut pm, bx, top + 16.0, "EMPTY", [120, 120, 120]);
        }
    }
    // Key.
    let ky = top + bin_h + 24.0;
    if let Some((name, lo, hi)) = p.key {
        text(&mut pm, 12.0, ky, name, [30, 30, 30]);
        let x0 = 12.0 + text_width(name) + 10.0;
        let lo_w = text_width(lo);
        text(&mut pm, x0, ky, lo, [30, 30, 30]);
        let gx = x0 + lo_w + 6.0;
        for i in 0..120 {
            if let Some(r) = Rect::from_xywh(gx + i as f32, ky - 2.0, 1.0, 14.0) {
                pm.fill_rect(
                    r,
                    &paint(ramp(f64::from(i) / 119.0), 255),
                    Transform::identity(),
                    None,
                );
            }
        }
        text(&mut pm, gx + 126.0, ky, hi, [30, 30, 30]);
    }
    let mut sx = 12.0;
    for (c, label) in p.swatches {
        let sy = ky + 22.0;
        if let Some(r) = Rect::from_xywh(sx, sy - 2.0, 14.0, 14.0) {
            pm.fill_rect(r, &paint(*c, 255), Transform::identity(), None);
        }
        text(&mut pm, sx + 20.0, sy, label, [30, 30, 30]);
        sx += 20.0 + text_width(label) + 24.0;
    }
    Ok(pm)
}

/// The picture as a PNG file.
pub fn png(p: &Picture) -> anyhow::Result<Vec<u8>> {
    render(p)?
        .encode_png()
        .map_err(|e| anyhow::anyhow!("encoding a PNG: {e}"))
}

/// An animation of `frames` (each shown `delay_cs` hundredths of a second, the last 3 s),
/// looped, as a GIF (each frame quantised to its own 256-colour palette).
pub fn gif(frames: &[Pixmap], delay_cs: u16) -> anyhow::Result<Vec<u8>> {
    let Some(first) = frames.first() else {
        anyhow::bail!("no frame to animate");
    };
    let (w, h) = (first.width(), first.height());
    let (w16, h16) = (
        u16::try_from(w).map_err(|_| anyhow::anyhow!("frame too wide"))?,
        u16::try_from(h).map_err(|_| anyhow::anyhow!("frame too high"))?,
    );
    let mut out = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut out, w16, h16, &[])?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        let mut prev: Option<&[u8]> = None;
        for (k, f) in frames.iter().enumerate() {
            anyhow::ensure!(f.width() == w && f.height() == h, "frames differ in size");
            let data = f.data();
            // After the first frame only the rectangle that changed is stored (it is drawn
            // over the previous frame, which stays).
            let (x0, y0, x1, y1) = match prev {
                None => (0, 0, w as usize, h as usize),
                Some(p) => changed(p, data, w as usize, h as usize),
            };
            let (cw, ch) = (x1 - x0, y1 - y0);
            let mut rgba = Vec::with_capacity(cw * ch * 4);
            for y in y0..y1 {
                let row = (y * w as usize + x0) * 4;
                rgba.extend_from_slice(&data[row..row + cw * 4]);
            }
            let mut frame = gif::Frame::from_rgba_speed(cw as u16, ch as u16, &mut rgba, 10);
            frame.left = x0 as u16;
            frame.top = y0 as u16;
            frame.dispose = gif::DisposalMethod::Keep;
            frame.delay = if k + 1 == frames.len() { 300 } else { delay_cs };
            enc.write_frame(&frame)?;
            prev = Some(data);
        }
    }
    Ok(out)
}

/// The smallest rectangle `(x0, y0, x1, y1)` (ends exclusive) outside which RGBA images `a`
/// and `b` of `w` × `h` agree; one pixel when they are equal.
fn changed(a: &[u8], b: &[u8], w: usize, h: usize) -> (usize, usize, usize, usize) {
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 4;
            if a[i..i + 4] != b[i..i + 4] {
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x + 1);
                y1 = y1.max(y + 1);
            }
        }
    }
    if x1 == 0 {
        (0, 0, 1, 1)
    } else {
        (x0, y0, x1, y1)
    }
}

/// The bin as the decisions of a log built it (the planner's model, which the controller
/// checks against the bin camera), with the buffer.
#[derive(Clone, Default)]
pub struct BinModel {
    /// Bins started before this one.
    pub bin: u32,
    /// Items of this bin's order.
    pub items: u16,
    /// (item, where, packed again after an unpack).
    pub boxes: Vec<(u32, BinSpot, bool)>,
    /// The buffer, first in first (the last is taken first).
    pub buffer: Vec<(u32, BinSpot)>,
    pub packed: u32,
    pub unpacked: u32,
}

impl BinModel {
    /// Applies a decision; what it did, for a caption, if it moved an item.
    pub fn apply(&mut self, d: &Decision) -> Option<String> {
        match d.kind {
            DecisionKind::BinStarted { items } => {
                *self = BinModel {
                    bin: self.bin + u32::from(self.items > 0 || !self.boxes.is_empty()),
                    items,
                    ..BinModel::default()
                };
                None
            }
            DecisionKind::Pack => {
                let from_buffer = self.buffer.iter().position(|(s, _)| *s == d.seq);
                let again = from_buffer.is_some();
                if let Some(k) = from_buffer {
                    self.buffer.remove(k);
                }
                self.boxes.push((d.seq, d.spot, again));
                self.packed += 1;
                Some(format!(
                    "PACK ITEM {}{} AT {},{},{}",
                    d.seq + 1,
                    if again { " FROM THE BUFFER" } else { "" },
                    d.spot.x,
                    d.spot.y,
                    d.spot.z
                ))
            }
            DecisionKind::Unpack => {
                if let Some(k) = self.boxes.iter().position(|(s, _, _)| *s == d.seq) {
                    let (s, spot, _) = self.boxes.remove(k);
                    self.buffer.push((s, spot));
                }
                self.unpacked += 1;
                Some(format!("UNPACK ITEM {} TO THE BUFFER", d.seq + 1))
            }
            DecisionKind::Reconciled { moved: true } => {
                if let Some(b) = self.boxes.iter_mut().find(|(s, _, _)| *s == d.seq) {
                    b.1 = d.spot;
                }
                Some(format!("ITEM {} FOUND MOVED: MODEL CORRECTED", d.seq + 1))
            }
            _ => None,
        }
    }

    /// The bin and buffer drawn, with `moved` outlined in red.
    pub fn frame(
        &self,
        dims: BinDims,
        moved: Option<u32>,
        what: &str,
        alert: Option<&str>,
        tick: u64,
        period_s: f64,
    ) -> anyhow::Result<tiny_skia::Pixmap> {
        let last = f64::from(self.items.saturating_sub(1).max(1));
        let to_box = |seq: u32, s: &BinSpot, again: bool| Box3 {
            at: [s.x, s.y, s.z],
            size: [s.size.l, s.size.w, s.size.h],
            colour: ramp(f64::from(seq) / last),
            outline: if moved == Some(seq) {
                Some([230, 30, 30])
            } else {
                again.then_some([255, 255, 255])
            },
        };
        let boxes: Vec<Box3> = self
            .boxes
            .iter()
            .map(|(q, s, a)| to_box(*q, s, *a))
            .collect();
        let buffer: Vec<Box3> = self
            .buffer
            .iter()
            .rev()
            .map(|(q, s)| to_box(*q, s, false))
            .collect();
        let caption = [
            format!(
                "BIN {}  T {:.1} S  PACKED {}  UNPACKED {}",
                self.bin,
                tick as f64 * period_s,
                self.packed,
                self.unpacked
            ),
            what.to_string(),
        ];
        let hi = format!("{}", self.items.max(1));
        render(&Picture {
            dims,
            boxes: &boxes,
            buffer: Some(&buffer),
            caption: &caption,
            key: Some(("ARRIVAL", "1", &hi)),
            swatches: &[
                ([230, 30, 30], "MOVED NOW"),
                ([255, 255, 255], "PACKED AGAIN"),
            ],
            alert,
        })
    }
}

impl BinModel {
    /// Packed volume over the bin's.
    pub fn utilization(&self, dims: BinDims) -> f64 {
        let v: u32 = self
            .boxes
            .iter()
            .map(|(_, s, _)| u32::from(s.size.l) * u32::from(s.size.w) * u32::from(s.size.h))
            .sum();
        f64::from(v) / f64::from(u32::from(dims.l) * u32::from(dims.w) * u32::from(dims.h)).max(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(pm: &Pixmap, x: f32, y: f32) -> [u8; 3] {
        let c = pm.pixel(x as u32, y as u32).expect("inside").demultiply();
        [c.red(), c.green(), c.blue()]
    }

    /// `boxes` in a 4 × 4 × 4 bin, nothing else; its origin projects to `ORIGIN`.
    fn bare(boxes: &[Box3]) -> Pixmap {
        render(&Picture {
            dims: BinDims { l: 4, w: 4, h: 4 },
            boxes,
            buffer: None,
            caption: &[],
            key: None,
            swatches: &[],
            alert: None,
        })
        .unwrap()
    }

    /// Where [`bare`]'s bin origin lands: no caption lines, only the reserved alert line.
    const ORIGIN: (f32, f32) = (20.0 + 4.0 * U * COS30, 28.0 + 4.0 * U + 6.0);

    #[test]
    fn a_box_is_drawn_where_it_projects_with_its_top_lighter_than_its_sides() {
        let red = [200, 40, 40];
        let b = [Box3 {
            at: [1, 1, 0],
            size: [2, 2, 2],
            colour: red,
            outline: None,
        }];
        let pm = bare(&b);
        let o = ORIGIN;
        // Points inside the top face, the +x face and the +y face (off the screen's centre
        // line, where the bin's front edge is drawn over everything).
        let (tx, ty) = project(o, [1.5, 2.5, 2.0]);
        let (xx, xy) = project(o, [3.0, 1.5, 1.0]);
        let (yx, yy) = project(o, [1.5, 3.0, 1.0]);
        let (t, fx, fy) = (pixel(&pm, tx, ty), pixel(&pm, xx, xy), pixel(&pm, yx, yy));
        assert_eq!(t, red);
        assert_eq!(fx, shade(red, 0.78));
        assert_eq!(fy, shade(red, 0.6));
        // An empty cell of the floor is not red.
        let (ex, ey) = project(o, [0.5, 3.5, 0.0]);
        assert_ne!(pixel(&pm, ex, ey), red);
    }

    #[test]
    fn a_box_in_front_hides_the_one_behind() {
        let (back, front) = ([40, 40, 200], [40, 200, 40]);
        let b = [
            Box3 {
                at: [0, 0, 0],
                size: [1, 1, 1],
                colour: back,
                outline: None,
            },
            Box3 {
                at: [1, 1, 1],
                size: [1, 1, 1],
                colour: front,
                outline: None,
            },
        ];
        let pm = bare(&b);
        let o = ORIGIN;
        // (1, 1, 1) is where the back box's top-front corner and the front box's bottom
        // corner project alike; just above-left of it the front box's +y face shows.
        let (x, y) = project(o, [1.5, 2.0, 1.5]);
        assert_eq!(pixel(&pm, x, y), shade(front, 0.6));
    }

    #[test]
    fn the_ramp_runs_from_dark_violet_to_yellow() {
        assert_eq!(ramp(0.0), [68, 1, 84]);
        assert_eq!(ramp(1.0), [253, 231, 37]);
        assert_eq!(ramp(f64::NAN), [68, 1, 84]);
        assert_eq!(ramp(0.5), [33, 145, 140]);
    }

    #[test]
    fn frames_make_a_looping_gif() {
        let a = Pixmap::new(30, 20).unwrap();
        let mut b = Pixmap::new(30, 20).unwrap();
        b.fill(Color::from_rgba8(200, 0, 0, 255));
        let mut c = b.clone();
        c.fill_rect(
            Rect::from_xywh(5.0, 6.0, 3.0, 2.0).unwrap(),
            &paint([0, 0, 200], 255),
            Transform::identity(),
            None,
        );
        let g = gif(&[a, b.clone(), c.clone(), c.clone()], 50).unwrap();
        assert_eq!(&g[..6], b"GIF89a");
        assert_eq!(u16::from_le_bytes([g[6], g[7]]), 30);
        assert!(gif(&[], 50).is_err());
        // Decoded, each frame is the picture it was made from (only changes were stored).
        let mut opts = ::gif::DecodeOptions::new();
        opts.set_color_output(::gif::ColorOutput::RGBA);
        let mut dec = opts.read_info(&g[..]).unwrap();
        let mut canvas = vec![0u8; 30 * 20 * 4];
        let mut rects = Vec::new();
        for want in [&Pixmap::new(30, 20).unwrap(), &b, &c, &c] {
            let f = dec.read_next_frame().unwrap().unwrap();
            rects.push((f.left, f.top, f.width, f.height));
            for y in 0..f.height as usize {
                for x in 0..f.width as usize {
                    let (cx, cy) = (x + f.left as usize, y + f.top as usize);
                    let src = (y * f.width as usize + x) * 4;
                    canvas[(cy * 30 + cx) * 4..(cy * 30 + cx) * 4 + 4]
                        .copy_from_slice(&f.buffer[src..src + 4]);
                }
            }
            for (got, px) in canvas.chunks(4).zip(want.pixels()) {
                let px = px.demultiply();
                assert_eq!(got[..3], [px.red(), px.green(), px.blue()]);
            }
        }
        assert_eq!(rects[2], (5, 6, 3, 2), "only the change");
        assert_eq!((rects[3].2, rects[3].3), (1, 1), "nothing changed");
    }
}
