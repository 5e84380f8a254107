//! The simulated UR5's forward kinematics (`sim_hw::ur5::kinematics`, standard DH parameters)
//! against an independent formulation: the product of exponentials with the UR5's screw axes as
//! Lynch and Park lay them out from the arm's geometry ("Modern Robotics", 2017, Example 4.5),
//! with UR's published link lengths. That frame's base is UR's base turned by π about z.

use nalgebra::{Matrix3, Matrix4, Vector3};
use sim_hw::ur5::kinematics::{forward, inverse_nearest};

// UR's published UR5 dimensions (metres), written out here rather than taken from the module
// under test: d1, a2, a3, d4, d5, d6 of its DH table.
const D1: f64 = 0.089159;
const A2: f64 = -0.425;
const A3: f64 = -0.39225;
const D4: f64 = 0.10915;
const D5: f64 = 0.09465;
const D6: f64 = 0.0823;

fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// e^([S]θ) of a unit-rotation screw S = (ω, v) (Rodrigues' formula and its translation part).
fn exp_screw(w: Vector3<f64>, v: Vector3<f64>, th: f64) -> Matrix4<f64> {
    let k = skew(&w);
    let r = Matrix3::identity() + k * th.sin() + k * k * (1.0 - th.cos());
    let g = Matrix3::identity() * th + k * (1.0 - th.cos()) + k * k * (th - th.sin());
    let p = g * v;
    let mut t = Matrix4::identity();
    t.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    t.fixed_view_mut::<3, 1>(0, 3).copy_from(&p);
    t
}

fn poe(q: &[f64; 6]) -> Matrix4<f64> {
    let (w1, w2, l1, l2, h1, h2) = (D4, D6, -A2, -A3, D1, D5);
    let axes = [
        (Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.0, 0.0, 0.0)),
        (Vector3::new(0.0, 1.0, 0.0), Vector3::new(-h1, 0.0, 0.0)),
        (Vector3::new(0.0, 1.0, 0.0), Vector3::new(-h1, 0.0, l1)),
        (Vector3::new(0.0, 1.0, 0.0), Vector3::new(-h1, 0.0, l1 + l2)),
        (
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(-w1, l1 + l2, 0.0),
        ),
        (
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(h2 - h1, 0.0, l1 + l2),
        ),
    ];
    let m = Matrix4::new(
        -1.0,
        0.0,
        0.0,
        l1 + l2, //
        0.0,
        0.0,
        1.0,
        w1 + w2, //
        0.0,
        1.0,
        0.0,
        h1 - h2, //
        0.0,
        0.0,
        0.0,
        1.0,
    );
    let t = axes
        .iter()
        .zip(q)
        .fold(Matrix4::<f64>::identity(), |t, ((w, v), &th)| {
            t * exp_screw(*w, *v, th)
        });
    t * m
}

/// The product of exponentials in UR's base frame (Lynch and Park's base turned by π about z).
fn poe_in_ur_base(q: &[f64; 6]) -> Matrix4<f64> {
    let turn = Matrix4::new(
        -1.0, 0.0, 0.0, 0.0, //
        0.0, -1.0, 0.0, 0.0, //
        0.0, 0.0, 1.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    );
    turn * poe(q)
}

fn lcg(s: &mut u64) -> f64 {
    *s = s
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*s >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn forward_kinematics_agrees_with_the_product_of_exponentials() {
    // UR's zero pose, as its DH page gives it: x = a2 + a3, y = −(d4 + d6), z = d1 − d5.
    let z = forward(&[0.0; 6]);
    assert!((z[(0, 3)] - (A2 + A3)).abs() < 1e-12);
    assert!((z[(1, 3)] + (D4 + D6)).abs() < 1e-12);
    assert!((z[(2, 3)] - (D1 - D5)).abs() < 1e-12);
    let mut s = 11u64;
    let mut worst = 0.0f64;
    for _ in 0..500 {
        let q: [f64; 6] = std::array::from_fn(|_| (lcg(&mut s) * 2.0 - 1.0) * std::f64::consts::PI);
        let a = forward(&q);
        let b = poe_in_ur_base(&q);
        worst = worst.max((a - b).abs().max());
    }
    assert!(worst < 1e-9, "largest |DH − PoE| = {worst:e}");
}

#[test]
fn the_inverse_lands_on_the_pose_the_independent_forward_gives() {
    let mut s = 5u64;
    let mut solved = 0;
    for _ in 0..200 {
        let q: [f64; 6] = std::array::from_fn(|_| (lcg(&mut s) * 2.0 - 1.0) * 2.5);
        let target = poe_in_ur_base(&q);
        if let Some(sol) = inverse_nearest(&target, &q) {
            let back = poe_in_ur_base(&sol);
            assert!((back - target).abs().max() < 1e-6, "{q:?} -> {sol:?}");
            solved += 1;
        }
    }
    assert!(solved > 180, "{solved}/200 poses solved");
}
