//! `Intrinsics::project` / `deproject` against librealsense's own `rs2_project_point_to_pixel`
//! and `rs2_deproject_pixel_to_point` (2.56.5, through the pyrealsense2 wheel the set-up step
//! `30-realsense.sh` installs), with Brown-Conrady distortion: an oracle that shares no code
//! with ours (the simulated camera and the fusion both use `Intrinsics`, so testing one against
//! the other could not find a wrong formula).
//!
//! librealsense computes in f32; the tolerances are a few f32 roundings at these magnitudes.
//! Both models a D435i reports are compared both ways, with radial and tangential terms. This
//! test found that our inverse Brown-Conrady was the other way round from librealsense's
//! (our deprojection applied the polynomial; librealsense 2.56 applies it, in its modified form,
//! when projecting).

#[path = "../../tests/support/python.rs"]
mod support;

use std::io::Write;
use std::process::{Command, Stdio};

use calibration::camera::{DistortionModel, Intrinsics};
use nalgebra::{Point2, Point3};

const SCRIPT: &str = r#"
import sys
import pyrealsense2 as rs
models = {"bc": rs.distortion.brown_conrady, "ibc": rs.distortion.inverse_brown_conrady}
for line in sys.stdin:
    f = line.split()
    if not f:
        continue
    i = rs.intrinsics()
    i.width, i.height = 848, 480
    i.model = models[f[0]]
    i.fx, i.fy, i.ppx, i.ppy = (float(v) for v in f[2:6])
    i.coeffs = [float(v) for v in f[6:11]]
    a = [float(v) for v in f[11:14]]
    if f[1] == "p":
        out = rs.rs2_project_point_to_pixel(i, a)
    else:
        out = rs.rs2_deproject_pixel_to_point(i, a[:2], a[2])
    print(" ".join(repr(float(v)) for v in out))
"#;

struct Case {
    k: Intrinsics,
    /// "p": project the point; "d": deproject (x, y) pixel at depth z.
    op: char,
    arg: [f64; 3],
}

fn intrinsics(model: DistortionModel, coeffs: [f64; 5]) -> Intrinsics {
    Intrinsics {
        width: 848,
        height: 480,
        fx: 426.3,
        fy: 425.1,
        ppx: 421.7,
        ppy: 243.9,
        model,
        coeffs,
    }
}

/// librealsense's answers, one line per case.
fn librealsense(py: &str, cases: &[Case]) -> Vec<[f64; 3]> {
    let mut child = Command::new(py)
        .args(["-c", SCRIPT])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python runs");
    {
        let mut stdin = child.stdin.take().expect("stdin");
        for c in cases {
            let m = match c.k.model {
                DistortionModel::InverseBrownConrady => "ibc",
                _ => "bc",
            };
            let k = &c.k;
            let cf = k.coeffs;
            writeln!(
                stdin,
                "{m} {} {} {} {} {} {} {} {} {} {} {} {} {}",
                c.op,
                k.fx,
                k.fy,
                k.ppx,
                k.ppy,
                cf[0],
                cf[1],
                cf[2],
                cf[3],
                cf[4],
                c.arg[0],
                c.arg[1],
                c.arg[2]
            )
            .expect("write case");
        }
    }
    let out = child.wait_with_output().expect("python ends");
    assert!(
        out.status.success(),
        "pyrealsense2 failed (scripts/setup.d/30-realsense.sh installs it): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let rows: Vec<[f64; 3]> = text
        .lines()
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().expect("a number"))
                .collect();
            [v[0], v[1], v.get(2).copied().unwrap_or(0.0)]
        })
        .collect();
    assert_eq!(rows.len(), cases.len(), "{text}");
    rows
}

/// Points across the field of view (x/z and y/z up to about ±0.9 and ±0.5) and depths.
fn points() -> Vec<[f64; 3]> {
    let mut v = Vec::new();
    for a in 0..9 {
        for b in 0..5 {
            let z = 0.3 + 0.2 * ((a * 5 + b) % 7) as f64;
            let x = (-0.9 + 0.225 * a as f64) * z;
            let y = (-0.5 + 0.25 * b as f64) * z;
            v.push([x, y, z]);
        }
    }
    v
}

#[test]
fn projection_and_deprojection_agree_with_librealsense() {
    let Some(py) = support::python("30-realsense.sh") else {
        return;
    };
    // Radial and tangential, of the size RealSense colour streams report; and radial only.
    let full = [0.1, -0.25, 0.0012, -0.0009, 0.09];
    let radial = [0.1, -0.25, 0.0, 0.0, 0.09];
    let mut cases = Vec::new();
    for p in points() {
        for (model, c) in [
            (DistortionModel::BrownConrady, full),
            (DistortionModel::BrownConrady, radial),
            (DistortionModel::InverseBrownConrady, full),
        ] {
            cases.push(Case {
                k: intrinsics(model, c),
                op: 'p',
                arg: p,
            });
            // Deprojection of the pixel the point projects to (under the forward model, so
            // the pixels spread over the image as a real distorted frame's do).
            let k = intrinsics(model, c);
            let px = intrinsics(DistortionModel::BrownConrady, c)
                .project(&Point3::new(p[0], p[1], p[2]))
                .expect("in front");
            cases.push(Case {
                k,
                op: 'd',
                arg: [px.x, px.y, p[2]],
            });
        }
    }
    let theirs = librealsense(&py, &cases);
    let (mut worst_px, mut worst_m) = (0.0f64, 0.0f64);
    for (c, t) in cases.iter().zip(&theirs) {
        match c.op {
            'p' => {
                let ours =
                    c.k.project(&Point3::new(c.arg[0], c.arg[1], c.arg[2]))
                        .expect("in front");
                let d = (ours.x - t[0]).abs().max((ours.y - t[1]).abs());
                worst_px = worst_px.max(d);
                assert!(
                    d < 1e-3,
                    "project {:?} {:?}: ours {ours:?}, librealsense {t:?}",
                    c.k.coeffs,
                    c.arg
                );
            }
            _ => {
                let ours = c.k.deproject(Point2::new(c.arg[0], c.arg[1]), c.arg[2]);
                let d = (ours.x - t[0])
                    .abs()
                    .max((ours.y - t[1]).abs())
                    .max((ours.z - t[2]).abs());
                worst_m = worst_m.max(d);
                assert!(
                    d < 2e-5 * c.arg[2].max(1.0),
                    "deproject {:?} {:?} {:?}: ours {ours:?}, librealsense {t:?}",
                    c.k.model,
                    c.k.coeffs,
                    c.arg
                );
            }
        }
    }
    eprintln!(
        "{} cases: largest difference {worst_px:.2e} px (projection), {worst_m:.2e} m (deprojection)",
        cases.len()
    );
    // The distortion is large enough to matter: it moves the field's corners by pixels.
    let plain = intrinsics(DistortionModel::None, [0.0; 5]);
    let corner = Point3::new(0.8, 0.45, 1.0);
    let moved = (plain.project(&corner).expect("front")
        - intrinsics(DistortionModel::BrownConrady, full)
            .project(&corner)
            .expect("front"))
    .norm();
    assert!(moved > 5.0, "{moved} px");
}

/// The D435-like intrinsics our simulated cameras use have the 87° horizontal field of view
/// Intel's datasheet gives for the depth stream, as librealsense's own `rs2_fov` measures it
/// (an independent formula: `atan2` of the principal point's pixel edges over `fx`).
#[test]
fn d435_like_intrinsics_have_the_datasheets_87_degrees_by_librealsense() {
    let Some(py) = support::python("30-realsense.sh") else {
        return;
    };
    for (w, h) in [(848u32, 480u32), (1280, 720), (640, 480)] {
        let k = Intrinsics::d435_like(w, h);
        let script = format!(
            "import pyrealsense2 as rs\n\
             i = rs.intrinsics()\n\
             i.width, i.height = {w}, {h}\n\
             i.fx, i.fy, i.ppx, i.ppy = {}, {}, {}, {}\n\
             i.model = rs.distortion.brown_conrady\n\
             i.coeffs = [0.0] * 5\n\
             print(' '.join(repr(float(v)) for v in rs.rs2_fov(i)))\n",
            k.fx, k.fy, k.ppx, k.ppy
        );
        let out = Command::new(&py)
            .args(["-c", &script])
            .output()
            .expect("python runs");
        assert!(
            out.status.success(),
            "pyrealsense2 failed (scripts/setup.d/30-realsense.sh installs it): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let fov: Vec<f64> = text
            .split_whitespace()
            .map(|x| x.parse().expect("a number"))
            .collect();
        assert_eq!(fov.len(), 2, "{text}");
        assert!(
            (fov[0] - 87.0).abs() < 1e-3,
            "{w}×{h}: horizontal {}",
            fov[0]
        );
        // Square pixels: the vertical field follows from the aspect ratio.
        let v = 2.0 * (f64::from(h) / 2.0 / k.fy).atan().to_degrees();
        assert!(
            (fov[1] - v).abs() < 1e-3,
            "{w}×{h}: vertical {} against {v}",
            fov[1]
        );
    }
}
