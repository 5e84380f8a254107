//! Convex hull (Andrew's monotone chain) and the minimum-area enclosing rectangle (rotating
//! calipers), in place on caller-owned buffers so item measurement allocates nothing per frame.

/// Computes the convex hull of `points` (which is reordered) into `hull`, counter-clockwise,
/// without repeating the first point. `hull` must have room for `points.len() + 1` entries
/// to avoid growing.
pub fn convex_hull(points: &mut [[f32; 2]], hull: &mut Vec<[f32; 2]>) {
    hull.clear();
    if points.len() < 3 {
        hull.extend_from_slice(points);
        return;
    }
    points.sort_unstable_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    for &p in points.iter() {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in points.iter().rev().skip(1) {
        while hull.len() >= lower && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
}

/// A rectangle: centre, half extents along its own axes, and the angle of its first axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub centre: [f32; 2],
    /// Extents along the axis at `angle` and perpendicular to it.
    pub size: [f32; 2],
    /// Angle of the first axis, radians.
    pub angle: f32,
}

impl Rect {
    pub fn area(&self) -> f32 {
        self.size[0] * self.size[1]
    }
}

/// Minimum-area rectangle enclosing a convex polygon (counter-clockwise, as from
/// [`convex_hull`]). One side of the optimum is collinear with a hull edge; rotating calipers
/// walk the three other support points around the hull once, so the whole search is O(n).
pub fn min_area_rect(hull: &[[f32; 2]]) -> Option<Rect> {
    let n = hull.len();
    if n < 3 {
        return None;
    }
    let dot = |a: [f32; 2], b: [f32; 2]| a[0] * b[0] + a[1] * b[1];
    let sub = |a: [f32; 2], b: [f32; 2]| [a[0] - b[0], a[1] - b[1]];
    let mut best: Option<Rect> = None;
    // Support indices: farthest along the edge (right), farthest from it (top), least along it.
    let (mut r, mut t, mut l) = (1usize, 1usize, 1usize);
    for i in 0..n {
        let p = hull[i];
        let e = sub(hull[(i + 1) % n], p);
        let len = dot(e, e).sqrt();
        if len <= 0.0 {
            continue;
        }
        let u = [e[0] / len, e[1] / len];
        let nrm = [-u[1], u[0]];
        if i == 0 {
            r = 0;
            t = 0;
        }
        while dot(sub(hull[(r + 1) % n], p), u) >= dot(sub(hull[r], p), u) && (r + 1) % n != i {
            r = (r + 1) % n;
        }
        if i == 0 {
            t = r;
        }
        while dot(sub(hull[(t + 1) % n], p), nrm) >= dot(sub(hull[t], p), nrm) && (t + 1) % n != i {
            t = (t + 1) % n;
        }
        if i == 0 {
            l = t;
        }
        while l != i && dot(sub(hull[(l + 1) % n], p), u) <= dot(sub(hull[l], p), u) {
            l = (l + 1) % n;
        }
        let max_u = dot(sub(hull[r], p), u);
        let min_u = dot(sub(hull[l], p), u);
        let max_n = dot(sub(hull[t], p), nrm);
        let rect = Rect {
            centre: [
                p[0] + u[0] * (max_u + min_u) / 2.0 + nrm[0] * max_n / 2.0,
                p[1] + u[1] * (max_u + min_u) / 2.0 + nrm[1] * max_n / 2.0,
            ],
            size: [max_u - min_u, max_n],
            angle: u[1].atan2(u[0]),
        };
        if best.is_none_or(|b| rect.area() < b.area()) {
            best = Some(rect);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(hull: &[[f32; 2]]) -> f32 {
        let mut best = f32::INFINITY;
        for k in 0..3600 {
            let a = (k as f32 / 10.0).to_radians();
            let (c, s) = (a.cos(), a.sin());
            let (mut lo0, mut hi0, mut lo1, mut hi1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
            for p in hull {
                let x = p[0] * c + p[1] * s;
                let y = -p[0] * s + p[1] * c;
                lo0 = lo0.min(x);
                hi0 = hi0.max(x);
                lo1 = lo1.min(y);
                hi1 = hi1.max(y);
            }
            best = best.min((hi0 - lo0) * (hi1 - lo1));
        }
        best
    }

    #[test]
    fn rotated_rectangle_is_recovered() {
        let (c, s) = (0.6f32.cos(), 0.6f32.sin());
        let mut pts = Vec::new();
        for i in 0..=20 {
            for j in 0..=10 {
                let (x, y) = (i as f32 * 0.01 - 0.1, j as f32 * 0.01 - 0.05);
                pts.push([0.3 + x * c - y * s, -0.2 + x * s + y * c]);
            }
        }
        let mut hull = Vec::with_capacity(pts.len() + 1);
        convex_hull(&mut pts, &mut hull);
        assert!(hull.len() >= 4 && hull.len() <= 60);
        let r = min_area_rect(&hull).unwrap();
        let (a, b) = (r.size[0].max(r.size[1]), r.size[0].min(r.size[1]));
        assert!((a - 0.2).abs() < 1e-5 && (b - 0.1).abs() < 1e-5, "{r:?}");
        assert!((r.centre[0] - 0.3).abs() < 1e-5 && (r.centre[1] + 0.2).abs() < 1e-5);
    }

    #[test]
    fn calipers_match_brute_force_on_random_polygons() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..50 {
            let mut pts: Vec<[f32; 2]> = (0..40)
                .map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-0.3..0.3)])
                .collect();
            let mut hull = Vec::new();
            convex_hull(&mut pts, &mut hull);
            let r = min_area_rect(&hull).unwrap();
            let bf = brute_force(&hull);
            assert!(r.area() <= bf * 1.0001 + 1e-6, "{} vs {}", r.area(), bf);
            assert!(r.area() >= bf * 0.99, "{} vs {}", r.area(), bf);
        }
    }
}
