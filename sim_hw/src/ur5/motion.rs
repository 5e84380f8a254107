//! Trapezoidal velocity profiles and the two move kinds the program executes.

use nalgebra::{Isometry3, Matrix4};

use super::kinematics::{forward, inverse_nearest, isometry};

/// A trapezoidal (or, for short moves, triangular) profile over a distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    distance: f64,
    v: f64,
    a: f64,
    t_acc: f64,
    t_flat: f64,
}

impl Trapezoid {
    /// A profile covering `distance` with peak speed at most `v_max` and acceleration `a_max`.
    pub fn new(distance: f64, v_max: f64, a_max: f64) -> Self {
        let distance = distance.abs();
        let a = a_max.max(1e-6);
        let mut v = v_max.max(1e-6);
        let mut t_acc = v / a;
        let mut t_flat = (distance - v * t_acc) / v;
        if t_flat < 0.0 {
            // Never reaches v_max: triangular.
            v = (distance * a).sqrt();
            t_acc = v / a;
            t_flat = 0.0;
        }
        Trapezoid {
            distance,
            v,
            a,
            t_acc,
            t_flat,
        }
    }

    /// Total duration in seconds.
    pub fn duration(&self) -> f64 {
        2.0 * self.t_acc + self.t_flat
    }

    /// Distance covered at time `t` and the speed then.
    pub fn at(&self, t: f64) -> (f64, f64) {
        let t = t.clamp(0.0, self.duration());
        if self.distance == 0.0 {
            return (0.0, 0.0);
        }
        let d_acc = 0.5 * self.a * self.t_acc * self.t_acc;
        if t < self.t_acc {
            (0.5 * self.a * t * t, self.a * t)
        } else if t < self.t_acc + self.t_flat {
            (d_acc + self.v * (t - self.t_acc), self.v)
        } else {
            let td = t - self.t_acc - self.t_flat;
            let s = d_acc + self.v * self.t_flat + self.v * td - 0.5 * self.a * td * td;
            (s.min(self.distance), (self.v - self.a * td).max(0.0))
        }
    }

    /// Progress 0..=1 at time `t`.
    pub fn fraction(&self, t: f64) -> f64 {
        if self.distance == 0.0 {
            1.0
        } else {
            (self.at(t).0 / self.distance).clamp(0.0, 1.0)
        }
    }
}

/// Why a motion step could not continue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionFault {
    /// The linear path passed a pose with no inverse solution.
    Unreachable,
}

/// A move in progress.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// Synchronised joint move: all joints follow one profile scaled by the longest joint.
    Joint {
        from: [f64; 6],
        to: [f64; 6],
        profile: Trapezoid,
        t: f64,
    },
    /// Straight line of the flange in Cartesian space, orientation interpolated.
    Linear {
        from: Isometry3<f64>,
        to: Isometry3<f64>,
        profile: Trapezoid,
        t: f64,
    },
}

impl Motion {
    /// A joint move from `from` to `to` with joint speed `v` (rad/s) and acceleration `a`.
    pub fn joint(from: [f64; 6], to: [f64; 6], v: f64, a: f64) -> Self {
        let longest = from
            .iter()
            .zip(&to)
            .map(|(f, t)| (t - f).abs())
            .fold(0.0, f64::max);
        Motion::Joint {
            from,
            to,
            profile: Trapezoid::new(longest, v, a),
            t: 0.0,
        }
    }

    /// A linear move of the flange from pose `from` to `to` (RTDE pose vectors), tool speed `v`
    /// (m/s) and acceleration `a`. Pure rotations use `v` as rad/s.
    pub fn linear(from: &[f64; 6], to: &[f64; 6], v: f64, a: f64) -> Self {
        let (from, to) = (isometry(from), isometry(to));
        let dist = (to.translation.vector - from.translation.vector).norm();
        let angle = from.rotation.angle_to(&to.rotation);
        let length = if dist > 1e-6 { dist } else { angle };
        Motion::Linear {
            from,
            to,
            profile: Trapezoid::new(length, v, a),
            t: 0.0,
        }
    }

    /// Advances by `dt` from joints `q`; returns the new joints and whether the move is over.
    pub fn step(&mut self, q: &[f64; 6], dt: f64) -> Result<([f64; 6], bool), MotionFault> {
        match self {
            Motion::Joint {
                from,
                to,
                profile,
                t,
            } => {
                *t += dt;
                let s = profile.fraction(*t);
                let q = std::array::from_fn(|i| from[i] + (to[i] - from[i]) * s);
                Ok((q, *t >= profile.duration()))
            }
            Motion::Linear {
                from,
                to,
                profile,
                t,
            } => {
                *t += dt;
                let s = profile.fraction(*t);
                let pose = from.lerp_slerp(to, s);
                let m: Matrix4<f64> = pose.to_homogeneous();
                let q = inverse_nearest(&m, q).ok_or(MotionFault::Unreachable)?;
                Ok((q, *t >= profile.duration()))
            }
        }
    }
}

/// Flange pose vector of joints `q`.
pub fn tcp_pose(q: &[f64; 6]) -> [f64; 6] {
    super::kinematics::to_pose_vector(&forward(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_reaches_distance_within_limits() {
        for (d, v, a) in [(1.0, 0.5, 1.0), (0.01, 1.0, 1.0), (2.0, 3.0, 0.5)] {
            let p = Trapezoid::new(d, v, a);
            let end = p.duration();
            assert!((p.at(end).0 - d).abs() < 1e-9, "{d} {v} {a}");
            let mut prev = 0.0;
            let n = 1000;
            for k in 0..=n {
                let (s, sp) = p.at(end * k as f64 / n as f64);
                assert!(sp <= v + 1e-9);
                assert!(s + 1e-12 >= prev);
                prev = s;
            }
        }
        // Long move: accelerate for v/a, cruise, decelerate.
        let p = Trapezoid::new(1.0, 0.5, 1.0);
        assert!((p.duration() - (2.0 * 0.5 + (1.0 - 0.25) / 0.5)).abs() < 1e-12);
    }

    #[test]
    fn linear_move_keeps_the_flange_on_the_line() {
        let q0 = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];
        let p0 = tcp_pose(&q0);
        let mut p1 = p0;
        p1[0] += 0.1;
        p1[2] -= 0.05;
        let mut m = Motion::linear(&p0, &p1, 0.25, 1.2);
        let mut q = q0;
        let mut done = false;
        let mut ticks = 0;
        while !done {
            let (nq, d) = m.step(&q, 0.002).unwrap();
            q = nq;
            done = d;
            ticks += 1;
            let p = tcp_pose(&q);
            // On the segment: y constant and z tied to x.
            assert!((p[1] - p0[1]).abs() < 1e-6);
            assert!(((p[0] - p0[0]) * -0.5 - (p[2] - p0[2])).abs() < 1e-6);
        }
        assert!(ticks > 10);
        let p = tcp_pose(&q);
        assert!((0..3).all(|i| (p[i] - p1[i]).abs() < 1e-6));
    }
}
