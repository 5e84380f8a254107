//! Scene primitives the simulated cameras render: boxes with a yaw, standing on the z = 0
//! plane of a world frame (the bin frame or the conveyor frame).

/// A box in a world frame: centre, half extents along its own axes, yaw about the world z axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    pub centre: [f64; 3],
    pub half: [f64; 3],
    pub yaw: f64,
}

impl SceneBox {
    /// An axis-aligned box from its min and max corners.
    pub fn from_min_max(min: [f64; 3], max: [f64; 3]) -> Self {
        SceneBox {
            centre: [0, 1, 2].map(|i| (min[i] + max[i]) / 2.0),
            half: [0, 1, 2].map(|i| (max[i] - min[i]).abs() / 2.0),
            yaw: 0.0,
        }
    }

    /// A box of `size` (`[l, w, h]`, metres) resting on z = 0, centred at `xy`, rotated by `yaw`.
    pub fn standing(xy: [f64; 2], size: [f64; 3], yaw: f64) -> Self {
        SceneBox {
            centre: [xy[0], xy[1], size[2] / 2.0],
            half: size.map(|s| s / 2.0),
            yaw,
        }
    }

    /// The eight corners in the world frame.
    pub fn corners(&self) -> [[f64; 3]; 8] {
        let (s, c) = self.yaw.sin_cos();
        let mut out = [[0.0; 3]; 8];
        for (k, o) in out.iter_mut().enumerate() {
            let lx = if k & 1 == 0 {
                -self.half[0]
            } else {
                self.half[0]
            };
            let ly = if k & 2 == 0 {
                -self.half[1]
            } else {
                self.half[1]
            };
            let lz = if k & 4 == 0 {
                -self.half[2]
            } else {
                self.half[2]
            };
            *o = [
                self.centre[0] + c * lx - s * ly,
                self.centre[1] + s * lx + c * ly,
                self.centre[2] + lz,
            ];
        }
        out
    }

    /// Ray parameter of the first hit of `o + t d` (t > 0), if any (slab test in box axes).
    pub fn intersect(&self, o: &[f64; 3], d: &[f64; 3]) -> Option<f64> {
        let (s, c) = self.yaw.sin_cos();
        let rel = [
            o[0] - self.centre[0],
            o[1] - self.centre[1],
            o[2] - self.centre[2],
        ];
        let lo = [c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]];
        let ld = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for i in 0..3 {
            if ld[i].abs() < 1e-15 {
                if lo[i].abs() > self.half[i] {
                    return None;
                }
            } else {
                let inv = 1.0 / ld[i];
                let (a, b) = ((-self.half[i] - lo[i]) * inv, (self.half[i] - lo[i]) * inv);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
                if t0 > t1 {
                    return None;
                }
            }
        }
        (t0 > 0.0).then_some(t0)
    }
}

/// The bin with its packed boxes, in the bin frame (origin at the inner floor corner, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct BinScene {
    /// `[L, W, H]` grid cells.
    pub size_cells: [u16; 3],
    pub grid_unit_m: f64,
    /// Packed boxes as `(min, max)` corners, axis-aligned in the bin frame.
    pub boxes: Vec<([f64; 3], [f64; 3])>,
}

/// Thickness of the simulated bin walls, metres.
pub const BIN_WALL_M: f64 = 0.01;

impl BinScene {
    pub fn empty(size_cells: [u16; 3], grid_unit_m: f64) -> Self {
        BinScene {
            size_cells,
            grid_unit_m,
            boxes: Vec::new(),
        }
    }

    /// Adds a box occupying grid cells `[x, x + l) × [y, y + w) × [z, z + h)`.
    pub fn add_cells(&mut self, at: [u16; 3], size: [u16; 3]) {
        let u = self.grid_unit_m;
        let min = at.map(|c| f64::from(c) * u);
        let max = [0, 1, 2].map(|i| f64::from(at[i] + size[i]) * u);
        self.boxes.push((min, max));
    }

    /// Ground-truth heightmap (grid units, x major: index `x * W + y`) of boxes on grid cells:
    /// the top of the highest box over each cell.
    pub fn heightmap(&self) -> Vec<u16> {
        let [l, w, _] = self.size_cells.map(usize::from);
        let u = self.grid_unit_m;
        let mut hm = vec![0u16; l * w];
        for (min, max) in &self.boxes {
            let cells = |a: f64, b: f64, n: usize| {
                let lo = ((a / u) + 1e-6).floor().max(0.0) as usize;
                let hi = (((b / u) - 1e-6).ceil().max(0.0) as usize).min(n);
                lo..hi
            };
            let top = ((max[2] / u) - 1e-6).ceil().max(0.0) as u16;
            for x in cells(min[0], max[0], l) {
                for y in cells(min[1], max[1], w) {
                    hm[x * w + y] = hm[x * w + y].max(top);
                }
            }
        }
        hm
    }

    /// A random packed bin: up to `max_boxes` boxes of 1–4 × 1–4 × 1–3 cells dropped at random
    /// grid positions, each resting on the highest cell under it (as a packer would place
    /// them); boxes that would stick out of the bin are skipped. Deterministic for a seed.
    pub fn random(size_cells: [u16; 3], grid_unit_m: f64, max_boxes: usize, seed: u64) -> Self {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut scene = BinScene::empty(size_cells, grid_unit_m);
        let [l, w, h] = size_cells;
        let mut hm = vec![0u16; usize::from(l) * usize::from(w)];
        let count = rng.random_range(0..=max_boxes);
        for _ in 0..count {
            let sx = rng.random_range(1..=4u16).min(l);
            let sy = rng.random_range(1..=4u16).min(w);
            let sz = rng.random_range(1..=3u16);
            let x = rng.random_range(0..=l - sx);
            let y = rng.random_range(0..=w - sy);
            let mut base = 0;
            for i in x..x + sx {
                for j in y..y + sy {
                    base = base.max(hm[usize::from(i) * usize::from(w) + usize::from(j)]);
                }
            }
            if base + sz > h {
                continue;
            }
            for i in x..x + sx {
                for j in y..y + sy {
                    hm[usize::from(i) * usize::from(w) + usize::from(j)] = base + sz;
                }
            }
            scene.add_cells([x, y, base], [sx, sy, sz]);
        }
        scene
    }

    /// Cells whose top face a camera at `eye` (bin frame, metres) sees whole: rays from the
    /// eye to nine points spread over the face (a 3 × 3 grid at 1/6, 1/2 and 5/6 of the cell)
    /// all reach it before any other box or wall. Pure geometry, for tests: it bounds how many
    /// cells a fusion of this view may flag as unseen (x major, like [`Self::heightmap`]).
    pub fn cells_in_plain_view(&self, eye: [f64; 3]) -> Vec<bool> {
        let [l, w, _] = self.size_cells.map(usize::from);
        let u = self.grid_unit_m;
        let hm = self.heightmap();
        let prims = self.primitives();
        let mut out = vec![false; l * w];
        for x in 0..l {
            for y in 0..w {
                let z = f64::from(hm[x * w + y]) * u;
                out[x * w + y] = [1.0, 3.0, 5.0].iter().all(|fx| {
                    [1.0, 3.0, 5.0].iter().all(|fy| {
                        let p = [(x as f64 + fx / 6.0) * u, (y as f64 + fy / 6.0) * u, z];
                        let d = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
                        // The face itself is hit at t = 1; anything nearer hides the point.
                        prims
                            .iter()
                            .all(|b| b.intersect(&eye, &d).is_none_or(|t| t >= 1.0 - 1e-9))
                    })
                });
            }
        }
        out
    }

    /// The packed boxes and the four walls, for rendering.
    pub fn primitives(&self) -> Vec<SceneBox> {
        let [l, w, h] = self.size_cells.map(|c| f64::from(c) * self.grid_unit_m);
        let t = BIN_WALL_M;
        let mut out: Vec<SceneBox> = self
            .boxes
            .iter()
            .map(|(a, b)| SceneBox::from_min_max(*a, *b))
            .collect();
        out.push(SceneBox::from_min_max([-t, -t, 0.0], [l + t, 0.0, h]));
        out.push(SceneBox::from_min_max([-t, w, 0.0], [l + t, w + t, h]));
        out.push(SceneBox::from_min_max([-t, 0.0, 0.0], [0.0, w, h]));
        out.push(SceneBox::from_min_max([l, 0.0, 0.0], [l + t, w, h]));
        out
    }
}

/// An item on the conveyor, in the conveyor frame (belt surface z = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConveyorScene {
    /// Centre of the item's footprint on the belt, metres.
    pub centre: [f64; 2],
    /// `[l, w, h]`, metres.
    pub size_m: [f64; 3],
    /// Yaw of the item's l side about the belt normal, radians.
    pub yaw: f64,
}

impl ConveyorScene {
    pub fn primitives(&self) -> Vec<SceneBox> {
        vec![SceneBox::standing(self.centre, self.size_m, self.yaw)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_the_top_of_a_box() {
        let b = SceneBox::standing([0.0, 0.0], [0.2, 0.1, 0.3], 0.5);
        let t = b.intersect(&[0.0, 0.0, 1.0], &[0.0, 0.0, -1.0]).unwrap();
        assert!((t - 0.7).abs() < 1e-12);
        assert!(b.intersect(&[0.5, 0.0, 1.0], &[0.0, 0.0, -1.0]).is_none());
    }

    #[test]
    fn a_tall_box_hides_the_floor_behind_it() {
        // Eye 1 m above the middle of a 4 x 1 bin of 0.1 m cells, 1 m high walls.
        let mut s = BinScene::empty([4, 1, 10], 0.1);
        let eye = [0.2, 0.05, 1.0];
        assert_eq!(s.cells_in_plain_view(eye), vec![true; 4]);
        // A 0.9 m column on cell 1: the floor cell 0 beyond it is out of sight, the column's
        // top and the cells on the eye's side are not.
        s.add_cells([1, 0, 0], [1, 1, 9]);
        assert_eq!(s.cells_in_plain_view(eye), vec![false, true, true, true]);
        // Seen from straight above cell 0, it is in view again.
        assert!(s.cells_in_plain_view([0.05, 0.05, 2.0])[0]);
    }

    #[test]
    fn heightmap_of_stacked_boxes() {
        let mut s = BinScene::empty([4, 3, 5], 0.05);
        s.add_cells([0, 0, 0], [2, 1, 2]);
        s.add_cells([1, 0, 2], [2, 2, 1]);
        assert_eq!(s.heightmap(), vec![2, 0, 0, 3, 3, 0, 3, 3, 0, 0, 0, 0]);
        assert_eq!(s.primitives().len(), 6);
    }
}
