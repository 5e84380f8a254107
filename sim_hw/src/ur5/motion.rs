//! Velocity profiles along a path, the two move kinds the program executes, and braking a move
//! to a stop part way (what `stopj`/`stopl` do after the mover thread is killed).
//!
//! Every constructor checks its numbers: a distance, speed or acceleration that is NaN,
//! infinite or not positive is a [`MotionFault`], never a panic or a NaN joint angle later.

use nalgebra::{Isometry3, Matrix4};

use super::kinematics::{forward, inverse_nearest, isometry};

/// Why a move could not be planned or continued.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MotionFault {
    /// The linear path passed a pose with no inverse solution.
    #[error("the path passes a pose with no inverse kinematics solution")]
    Unreachable,
    /// A start or end point, or the distance between them, is not finite.
    #[error("move start, target or distance is not finite")]
    NotFinite,
    /// A speed or acceleration is not a positive finite number.
    #[error("speed and acceleration must be positive finite numbers")]
    BadRate,
}

/// `t` limited to `0..=end` (`end` is finite and non-negative); NaN counts as 0. Written out
/// because `f64::clamp` panics when a bound is NaN.
fn within(t: f64, end: f64) -> f64 {
    if t > end {
        end
    } else if t > 0.0 {
        t
    } else {
        0.0
    }
}

fn positive(x: f64) -> Result<f64, MotionFault> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(MotionFault::BadRate)
    }
}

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
    pub fn new(distance: f64, v_max: f64, a_max: f64) -> Result<Self, MotionFault> {
        if !distance.is_finite() {
            return Err(MotionFault::NotFinite);
        }
        let distance = distance.abs();
        let a = positive(a_max)?;
        let mut v = positive(v_max)?;
        let mut t_acc = v / a;
        let mut t_flat = (distance - v * t_acc) / v;
        if !(t_acc.is_finite() && t_flat.is_finite()) {
            return Err(MotionFault::BadRate);
        }
        if t_flat < 0.0 {
            // Never reaches v_max: triangular.
            v = (distance * a).sqrt();
            t_acc = v / a;
            t_flat = 0.0;
        }
        Ok(Trapezoid {
            distance,
            v,
            a,
            t_acc,
            t_flat,
        })
    }

    /// Total duration in seconds.
    pub fn duration(&self) -> f64 {
        2.0 * self.t_acc + self.t_flat
    }

    /// The acceleration (and deceleration) of the profile.
    pub fn accel(&self) -> f64 {
        self.a
    }

    /// Distance covered at time `t` and the speed then.
    pub fn at(&self, t: f64) -> (f64, f64) {
        let t = within(t, self.duration());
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
}

/// Constant deceleration from distance `s0` and speed `v0` to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Braking {
    s0: f64,
    v0: f64,
    a: f64,
}

impl Braking {
    pub fn duration(&self) -> f64 {
        self.v0 / self.a
    }

    pub fn accel(&self) -> f64 {
        self.a
    }

    /// Distance along the path at time `t` after braking began, and the speed then.
    pub fn at(&self, t: f64) -> (f64, f64) {
        let t = within(t, self.duration());
        (
            self.s0 + self.v0 * t - 0.5 * self.a * t * t,
            (self.v0 - self.a * t).max(0.0),
        )
    }
}

/// How the path parameter moves in time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Profile {
    /// The planned move to the target.
    Travel(Trapezoid),
    /// Stopping part way (after a Stop or Quit).
    Brake(Braking),
}

impl Profile {
    fn duration(&self) -> f64 {
        match self {
            Profile::Travel(p) => p.duration(),
            Profile::Brake(b) => b.duration(),
        }
    }
    fn at(&self, t: f64) -> (f64, f64) {
        match self {
            Profile::Travel(p) => p.at(t),
            Profile::Brake(b) => b.at(t),
        }
    }
}

/// The geometry of a move: where the path parameter 0..=length leads.
#[derive(Debug, Clone, PartialEq)]
pub enum Path {
    /// Synchronised joint move: all joints on one straight line in joint space.
    Joint { from: [f64; 6], to: [f64; 6] },
    /// Straight line of the flange in Cartesian space, orientation interpolated.
    Linear {
        from: Isometry3<f64>,
        to: Isometry3<f64>,
    },
}

/// A move in progress.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    path: Path,
    /// Path length: the longest joint's travel (rad) or the flange's (m, or rad for a pure
    /// rotation).
    length: f64,
    profile: Profile,
    /// Seconds since the current profile began.
    t: f64,
}

impl Motion {
    /// A joint move from `from` to `to` with joint speed `v` (rad/s) and acceleration `a`.
    pub fn joint(from: [f64; 6], to: [f64; 6], v: f64, a: f64) -> Result<Self, MotionFault> {
        if !from.iter().chain(&to).all(|x| x.is_finite()) {
            return Err(MotionFault::NotFinite);
        }
        let length = from
            .iter()
            .zip(&to)
            .map(|(f, t)| (t - f).abs())
            .fold(0.0, f64::max);
        Ok(Motion {
            path: Path::Joint { from, to },
            length,
            profile: Profile::Travel(Trapezoid::new(length, v, a)?),
            t: 0.0,
        })
    }

    /// A linear move of the flange from pose `from` to `to` (RTDE pose vectors), tool speed `v`
    /// (m/s) and acceleration `a`. Pure rotations use `v` as rad/s.
    pub fn linear(from: &[f64; 6], to: &[f64; 6], v: f64, a: f64) -> Result<Self, MotionFault> {
        if !from.iter().chain(to).all(|x| x.is_finite()) {
            return Err(MotionFault::NotFinite);
        }
        let (from, to) = (isometry(from), isometry(to));
        let dist = (to.translation.vector - from.translation.vector).norm();
        let angle = from.rotation.angle_to(&to.rotation);
        let length = if dist > 1e-6 { dist } else { angle };
        Ok(Motion {
            path: Path::Linear { from, to },
            length,
            profile: Profile::Travel(Trapezoid::new(length, v, a)?),
            t: 0.0,
        })
    }

    /// The path geometry.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the move is braking to a stop short of its target.
    pub fn is_braking(&self) -> bool {
        matches!(self.profile, Profile::Brake(_))
    }

    /// Distance along the path now and the path speed (rad/s of the longest joint, or m/s).
    pub fn progress(&self) -> (f64, f64) {
        self.profile.at(self.t)
    }

    /// The deceleration a brake begun now would use for a requested `a`: `a` itself, raised
    /// where needed so the arm still stops on the path before the target (never above the
    /// move's own acceleration, which reaches the target at rest). No request, or one that is
    /// not a positive finite number, brakes at the move's own rate.
    fn braking_rate(&self, a: Option<f64>) -> f64 {
        let own = match self.profile {
            Profile::Travel(p) => p.accel(),
            Profile::Brake(b) => b.accel(),
        };
        let (s, v) = self.progress();
        let remaining = self.length - s;
        let needed = if remaining > 0.0 {
            v * v / (2.0 * remaining)
        } else {
            own
        };
        let requested = a.and_then(|a| positive(a).ok()).unwrap_or(own);
        // A brake already under way never gets weaker.
        let floor = match self.profile {
            Profile::Brake(b) => b.accel(),
            Profile::Travel(_) => 0.0,
        };
        requested.max(needed.min(own)).max(floor)
    }

    /// Starts braking to rest along the path with deceleration `a` (see
    /// [`Motion::braking_rate`] for how `a` is bounded). Returns the deceleration used.
    pub fn brake(&mut self, a: Option<f64>) -> f64 {
        let rate = self.braking_rate(a);
        let (s0, v0) = self.progress();
        self.profile = Profile::Brake(Braking { s0, v0, a: rate });
        self.t = 0.0;
        rate
    }

    /// Advances by `dt` from joints `q`; returns the new joints and whether the move is over
    /// (the target reached or, when braking, the arm at rest). A `dt` that is not a positive
    /// number advances nothing.
    pub fn step(&mut self, q: &[f64; 6], dt: f64) -> Result<([f64; 6], bool), MotionFault> {
        if dt.is_finite() && dt > 0.0 {
            self.t += dt;
        }
        let (s, _) = self.profile.at(self.t);
        let frac = if self.length > 0.0 {
            (s / self.length).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let done = self.t >= self.profile.duration();
        let q = match &self.path {
            Path::Joint { from, to } => std::array::from_fn(|i| from[i] + (to[i] - from[i]) * frac),
            Path::Linear { from, to } => {
                let pose = from.lerp_slerp(to, frac);
                let m: Matrix4<f64> = pose.to_homogeneous();
                inverse_nearest(&m, q).ok_or(MotionFault::Unreachable)?
            }
        };
        Ok((q, done))
    }
}

/// Flange pose vector of joints `q`.
pub fn tcp_pose(q: &[f64; 6]) -> [f64; 6] {
    super::kinematics::to_pose_vector(&forward(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    const Q0: [f64; 6] = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];

    #[test]
    fn trapezoid_reaches_distance_within_limits() {
        for (d, v, a) in [(1.0, 0.5, 1.0), (0.01, 1.0, 1.0), (2.0, 3.0, 0.5)] {
            let p = Trapezoid::new(d, v, a).unwrap();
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
        let p = Trapezoid::new(1.0, 0.5, 1.0).unwrap();
        assert!((p.duration() - (2.0 * 0.5 + (1.0 - 0.25) / 0.5)).abs() < 1e-12);
    }

    #[test]
    fn bad_profile_numbers_are_faults_not_panics() {
        // Each of these used to reach `f64::clamp(0.0, NaN)` in `at` (a NaN duration) or give
        // NaN positions; now they are refused up front.
        for (d, v, a) in [
            (f64::NAN, 1.0, 1.0),
            (f64::INFINITY, 1.0, 1.0),
            (1.0, f64::NAN, 1.0),
            (1.0, 1.0, f64::NAN),
            (1.0, 0.0, 1.0),
            (1.0, 1.0, -2.0),
            (1.0, 1.0, f64::INFINITY),
            (1.0, f64::INFINITY, 1.0),
        ] {
            assert!(Trapezoid::new(d, v, a).is_err(), "{d} {v} {a}");
        }
        // Zero distance and out-of-range times are fine.
        let p = Trapezoid::new(0.0, 1.0, 1.0).unwrap();
        assert_eq!(p.duration(), 0.0);
        for t in [-1.0, 0.0, 5.0, f64::NAN, f64::INFINITY] {
            assert_eq!(p.at(t), (0.0, 0.0));
        }
        let p = Trapezoid::new(1.0, 0.5, 1.0).unwrap();
        assert_eq!(p.at(f64::NAN), (0.0, 0.0));
        assert!((p.at(f64::INFINITY).0 - 1.0).abs() < 1e-12);
        // A NaN start or target is refused, a NaN step advances nothing.
        let mut nan = Q0;
        nan[2] = f64::NAN;
        assert_eq!(
            Motion::joint(nan, Q0, 1.0, 1.0),
            Err(MotionFault::NotFinite)
        );
        assert_eq!(
            Motion::linear(&tcp_pose(&Q0), &nan, 1.0, 1.0),
            Err(MotionFault::NotFinite)
        );
        let mut to = Q0;
        to[0] = 0.5;
        let mut m = Motion::joint(Q0, to, 1.0, 2.0).unwrap();
        let (q, done) = m.step(&Q0, f64::NAN).unwrap();
        assert_eq!((q, done), (Q0, false));
    }

    #[test]
    fn brake_stops_short_of_the_target_at_the_requested_rate() {
        let mut to = Q0;
        to[0] = 2.0;
        let mut m = Motion::joint(Q0, to, 1.0, 2.0).unwrap();
        let mut q = Q0;
        for _ in 0..500 {
            q = m.step(&q, 0.002).unwrap().0;
        }
        let (s0, v0) = m.progress();
        assert!((v0 - 1.0).abs() < 1e-9, "cruising: {v0}");
        assert_eq!(m.brake(Some(4.0)), 4.0);
        assert!(m.is_braking());
        let mut ticks = 0;
        let mut prev_v = v0;
        loop {
            let (nq, done) = m.step(&q, 0.002).unwrap();
            q = nq;
            ticks += 1;
            let v = m.progress().1;
            assert!(prev_v - v <= 4.0 * 0.002 + 1e-9, "decelerates at 4 rad/s²");
            prev_v = v;
            if done {
                break;
            }
        }
        // v/a = 0.25 s (125 ticks, give or take rounding of the summed steps), distance
        // v²/2a = 0.125 rad.
        assert!((124..=126).contains(&ticks), "{ticks}");
        assert!((q[0] - (s0 + 0.125)).abs() < 1e-9, "{}", q[0]);
        assert!(q[0] < to[0]);
    }

    #[test]
    fn brake_never_overshoots_the_target_and_never_weakens() {
        let mut to = Q0;
        to[0] = 0.3;
        let mut m = Motion::joint(Q0, to, 1.0, 2.0).unwrap();
        let mut q = Q0;
        // Into the profile's own deceleration phase.
        while m.progress().0 < 0.26 {
            q = m.step(&q, 0.002).unwrap().0;
        }
        // A gentle stop would overshoot: the rate is raised to stop at the target at most.
        let rate = m.brake(Some(0.1));
        assert!(rate > 0.1 && rate <= 2.0 + 1e-9, "{rate}");
        loop {
            let (nq, done) = m.step(&q, 0.002).unwrap();
            assert!(nq[0] <= to[0] + 1e-12, "overshoot: {}", nq[0]);
            q = nq;
            if done {
                break;
            }
        }
        assert!(q[0] <= to[0] + 1e-12);
        // A second, weaker stop keeps the stronger rate; a NaN request uses the move's own.
        let mut m = Motion::joint(Q0, [2.0; 6], 1.0, 2.0).unwrap();
        for _ in 0..100 {
            m.step(&Q0, 0.002).unwrap();
        }
        assert_eq!(m.brake(Some(3.0)), 3.0);
        assert_eq!(m.brake(Some(1.0)), 3.0);
        let mut m = Motion::joint(Q0, [2.0; 6], 1.0, 2.0).unwrap();
        m.step(&Q0, 0.1).unwrap();
        assert_eq!(m.brake(Some(f64::NAN)), 2.0);
        let mut m = Motion::joint(Q0, [2.0; 6], 1.0, 2.0).unwrap();
        m.step(&Q0, 0.1).unwrap();
        assert_eq!(m.brake(None), 2.0);
    }

    #[test]
    fn linear_move_keeps_the_flange_on_the_line() {
        let p0 = tcp_pose(&Q0);
        let mut p1 = p0;
        p1[0] += 0.1;
        p1[2] -= 0.05;
        let mut m = Motion::linear(&p0, &p1, 0.25, 1.2).unwrap();
        let mut q = Q0;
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
