//! Input files of the calibration commands: point pairs and touched corners (TOML).
//!
//! Pairs: `[[pair]]` tables with `camera = [x, y, z]` (camera frame) and `robot = [x, y, z]`
//! (robot base frame), metres. Corners: `corners = [[x, y, z], ×4]` in the base frame, in the
//! order origin, +x end, opposite corner, +y end.

use std::path::Path;

use nalgebra::Point3;
use serde::Deserialize;

use crate::CalibError;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PairsFile {
    pair: Vec<Pair>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Pair {
    camera: [f64; 3],
    robot: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CornersFile {
    corners: [[f64; 3]; 4],
}

fn read(path: &Path) -> Result<String, CalibError> {
    std::fs::read_to_string(path).map_err(|source| CalibError::Io {
        path: path.display().to_string(),
        source,
    })
}

fn point(field: String, p: [f64; 3]) -> Result<Point3<f64>, CalibError> {
    for v in p {
        crate::error::check_finite(&field, v)?;
    }
    Ok(Point3::from(p))
}

/// Camera-frame and base-frame points of a pairs file.
pub type PointPairs = (Vec<Point3<f64>>, Vec<Point3<f64>>);

/// Parses a pairs file's text.
pub fn parse_pairs(text: &str) -> Result<PointPairs, CalibError> {
    let f: PairsFile = toml::from_str(text).map_err(|e| CalibError::Parse(e.message().into()))?;
    let mut cam = Vec::with_capacity(f.pair.len());
    let mut robot = Vec::with_capacity(f.pair.len());
    for (i, p) in f.pair.iter().enumerate() {
        cam.push(point(format!("pair[{i}].camera"), p.camera)?);
        robot.push(point(format!("pair[{i}].robot"), p.robot)?);
    }
    Ok((cam, robot))
}

/// Reads a pairs file.
pub fn load_pairs(path: &Path) -> Result<PointPairs, CalibError> {
    parse_pairs(&read(path)?)
}

/// Writes pairs in the same format.
pub fn pairs_to_toml(camera: &[Point3<f64>], robot: &[Point3<f64>]) -> String {
    let mut s = String::new();
    for (c, r) in camera.iter().zip(robot) {
        s += &format!(
            "[[pair]]\ncamera = [{:?}, {:?}, {:?}]\nrobot = [{:?}, {:?}, {:?}]\n\n",
            c.x, c.y, c.z, r.x, r.y, r.z
        );
    }
    s
}

/// Reads a corners file.
pub fn load_corners(path: &Path) -> Result<[Point3<f64>; 4], CalibError> {
    let f: CornersFile =
        toml::from_str(&read(path)?).map_err(|e| CalibError::Parse(e.message().into()))?;
    let mut out = [Point3::origin(); 4];
    for (i, c) in f.corners.iter().enumerate() {
        out[i] = point(format!("corners[{i}]"), *c)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_round_trip_and_nan_is_named() {
        let c = vec![Point3::new(0.1, 0.2, 0.3), Point3::new(-1.0, 2.0, 1e-3)];
        let r = vec![Point3::new(1.0, 2.0, 3.0), Point3::new(0.0, 0.5, 0.25)];
        let (c2, r2) = parse_pairs(&pairs_to_toml(&c, &r)).unwrap();
        assert_eq!((c2, r2), (c, r));
        let e = parse_pairs("[[pair]]\ncamera = [0.0, nan, 1.0]\nrobot = [0.0, 0.0, 0.0]\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("pair[0].camera"), "{e}");
        let e = parse_pairs("[[pair]]\ncamera = [0.0, 0.0, 1.0]\nrobt = [0.0, 0.0, 0.0]\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("robt"), "{e}");
    }
}
