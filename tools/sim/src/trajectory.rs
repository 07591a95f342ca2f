//! Trajectories like the paper's, driven by a hand-pulled cart.
//!
//! A [`PathKind`] is a planar path by arc length (straight lines joined by arcs, so heading
//! and curvature are continuous enough for an IMU); a [`SpeedProfile`] says how far along
//! it the cart is at each time (0.3–1.2 m/s, with stops; negative while reversing); a small
//! heading wobble is added, as a person pulling a cart sways. [`Trajectory::state`] gives
//! the ground truth at any time, with its derivatives.

use nalgebra::{Rotation3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The shapes the paper drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PathKind {
    /// A rectangular loop (6 m × 3 m) driven twice.
    Loop,
    /// A 12 m line, driven forward, then back by reversing over the same ground.
    ForwardBack,
    /// An L (8 m, a turn, 5 m), then back along the first leg, revisiting it.
    LShape,
    /// A lawnmower: four 8 m passes 1 m apart.
    Lawnmower,
}

impl PathKind {
    /// Every kind.
    pub const ALL: [PathKind; 4] = [
        PathKind::Loop,
        PathKind::ForwardBack,
        PathKind::LShape,
        PathKind::Lawnmower,
    ];

    /// The kind called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The name used on the command line and in metadata.
    pub fn name(self) -> &'static str {
        match self {
            PathKind::Loop => "loop",
            PathKind::ForwardBack => "forward-back",
            PathKind::LShape => "l-shape",
            PathKind::Lawnmower => "lawnmower",
        }
    }
}

/// A piece of a path.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Piece {
    /// Straight, this long, m.
    Line(f64),
    /// A turn of `angle` rad (left positive) on a circle of `radius` m.
    Arc { radius: f64, angle: f64 },
}

impl Piece {
    fn length(&self) -> f64 {
        match *self {
            Piece::Line(l) => l,
            Piece::Arc { radius, angle } => radius * angle.abs(),
        }
    }
}

/// A planar path by arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    pieces: Vec<Piece>,
    /// Whether travel reverses at the end of `reverse_after_m` (ForwardBack, LShape).
    reverse_after_m: Option<f64>,
}

const TURN_RADIUS_M: f64 = 0.5;

impl Path {
    /// The path of `kind`.
    pub fn new(kind: PathKind) -> Self {
        use std::f64::consts::FRAC_PI_2;
        let quarter = Piece::Arc {
            radius: TURN_RADIUS_M,
            angle: FRAC_PI_2,
        };
        let (pieces, reverse_after_m) = match kind {
            PathKind::Loop => {
                let lap = [
                    Piece::Line(5.0),
                    quarter,
                    Piece::Line(2.0),
                    quarter,
                    Piece::Line(5.0),
                    quarter,
                    Piece::Line(2.0),
                    quarter,
                ];
                ([lap, lap].concat(), None)
            }
            PathKind::ForwardBack => (vec![Piece::Line(12.0)], Some(12.0)),
            PathKind::LShape => (
                vec![Piece::Line(8.0), quarter, Piece::Line(5.0)],
                Some(8.0 + quarter.length() + 5.0),
            ),
            PathKind::Lawnmower => {
                let half = |angle| Piece::Arc {
                    radius: TURN_RADIUS_M,
                    angle,
                };
                let pi = std::f64::consts::PI;
                (
                    vec![
                        Piece::Line(8.0),
                        half(pi),
                        Piece::Line(8.0),
                        half(-pi),
                        Piece::Line(8.0),
                        half(pi),
                        Piece::Line(8.0),
                    ],
                    None,
                )
            }
        };
        Self {
            pieces,
            reverse_after_m,
        }
    }

    /// Length of the path one way, m.
    pub fn length_m(&self) -> f64 {
        self.pieces.iter().map(Piece::length).sum()
    }

    /// Total travel including any way back, m.
    pub fn travel_m(&self) -> f64 {
        self.length_m() + self.reverse_after_m.unwrap_or(0.0)
    }

    /// Position (x, y) and heading at arc length `s` along the path (clamped to it).
    pub fn at(&self, s: f64) -> (f64, f64, f64) {
        let (mut x, mut y, mut heading) = (0.0f64, 0.0f64, 0.0f64);
        let mut left = s.clamp(0.0, self.length_m());
        for piece in &self.pieces {
            let l = piece.length().min(left);
            match *piece {
                Piece::Line(_) => {
                    x += l * heading.cos();
                    y += l * heading.sin();
                }
                Piece::Arc { radius, angle } => {
                    let turn = angle.signum() * l / radius;
                    let r = radius * angle.signum();
                    // Centre to the left (or right) of the heading.
                    let (cx, cy) = (x - r * heading.sin(), y + r * heading.cos());
                    heading += turn;
                    x = cx + r * heading.sin();
                    y = cy - r * heading.cos();
                }
            }
            left -= l;
            if left <= 0.0 {
                break;
            }
        }
        (x, y, heading)
    }
}

/// How far along the path the cart is at each time, tabulated.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedProfile {
    dt_s: f64,
    // Arc length travelled (not signed) at each step.
    travel_m: Vec<f64>,
}

impl SpeedProfile {
    /// A hand-pulled cart over `travel_m`: legs at speeds drawn in 0.3–1.2 m/s joined by
    /// smooth changes, with a stop of 1.5–4 s now and then.
    pub fn hand_pulled(travel_m: f64, rng: &mut ChaCha8Rng) -> Self {
        let dt_s = 0.001;
        let mut travel = vec![0.0];
        let mut speed = 0.0f64;
        let mut target = rng.random_range(0.3..1.2);
        let mut leg_left = rng.random_range(1.0..4.0);
        let mut stop_left = 0.0f64;
        let mut s = 0.0;
        while s < travel_m {
            if stop_left > 0.0 {
                stop_left -= dt_s;
                // Standing still, then off again at a new pace.
                target = if stop_left > 0.0 {
                    0.0
                } else {
                    rng.random_range(0.3..1.2)
                };
            } else if leg_left <= 0.0 {
                leg_left = rng.random_range(1.0..4.0);
                if rng.random_bool(0.25) {
                    stop_left = rng.random_range(1.5..4.0);
                }
                target = rng.random_range(0.3..1.2);
            }
            // First-order approach to the target speed: a person does not jerk the cart,
            // but brakes quicker than they speed up.
            let lag_s = if target < speed { 0.3 } else { 0.6 };
            speed += (target - speed) * (dt_s / lag_s);
            if stop_left <= 0.0 && speed < 0.05 {
                speed = speed.max(0.05);
            }
            s = (s + speed * dt_s).min(travel_m);
            leg_left -= speed * dt_s;
            travel.push(s);
        }
        // A short stand-still at the end, so the last measurements see the cart at rest.
        travel.extend(std::iter::repeat_n(travel_m, 1000));
        Self {
            dt_s,
            travel_m: travel,
        }
    }

    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        (self.travel_m.len() - 1) as f64 * self.dt_s
    }

    /// Travel at `t`, linearly interpolated, m.
    pub fn travel_at(&self, t: f64) -> f64 {
        let x = (t / self.dt_s).clamp(0.0, (self.travel_m.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.travel_m.len() - 2);
        let w = x - i as f64;
        self.travel_m[i] * (1.0 - w) + self.travel_m[i + 1] * w
    }
}

/// The ground truth at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Time, s.
    pub time_s: f64,
    /// Body-to-navigation rotation (Z up; body x forward).
    pub rot: Rotation3<f64>,
    /// Position, m.
    pub position_m: Vector3<f64>,
    /// Velocity, m/s.
    pub velocity_mps: Vector3<f64>,
    /// Acceleration, m/s².
    pub accel_mps2: Vector3<f64>,
    /// Angular rate in the body frame, rad/s.
    pub gyro_radps: Vector3<f64>,
    /// Signed distance along the body's x axis since the start (what the wheel measures), m.
    pub wheel_m: f64,
}

/// A path driven with a speed profile and a sway.
#[derive(Debug, Clone)]
pub struct Trajectory {
    path: Path,
    speed: SpeedProfile,
    wobble_amplitude_rad: f64,
    wobble_hz: f64,
    wobble_phase: f64,
}

impl Trajectory {
    /// `kind` driven by a hand-pulled cart, its randomness from `rng`.
    pub fn new(kind: PathKind, rng: &mut ChaCha8Rng) -> Self {
        let path = Path::new(kind);
        let speed = SpeedProfile::hand_pulled(path.travel_m(), rng);
        Self {
            path,
            speed,
            wobble_amplitude_rad: rng.random_range(0.01..0.04),
            wobble_hz: rng.random_range(0.3..0.8),
            wobble_phase: rng.random_range(0.0..std::f64::consts::TAU),
        }
    }

    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        self.speed.duration_s()
    }

    /// Where the cart is at `t`: position, heading (with sway) and signed wheel distance.
    fn pose(&self, t: f64) -> (Vector3<f64>, f64, f64) {
        let travel = self.speed.travel_at(t);
        let (s, wheel) = match self.path.reverse_after_m {
            Some(turn) if travel > turn => (2.0 * turn - travel, 2.0 * turn - travel),
            _ => (travel, travel),
        };
        let (x, y, heading) = self.path.at(s);
        let sway = self.wobble_amplitude_rad
            * (std::f64::consts::TAU * self.wobble_hz * t + self.wobble_phase).sin();
        // The sway moves the antenna sideways a little (1–4 cm): a revisit is never exact.
        let lateral = 0.5 * sway;
        let position = Vector3::new(
            x - lateral * heading.sin(),
            y + lateral * heading.cos(),
            0.0,
        );
        (position, heading + sway, wheel)
    }

    /// The ground truth at `t`, derivatives by central differences of the smooth motion.
    pub fn state(&self, t: f64) -> State {
        let h = 1e-3;
        let (p0, psi0, wheel) = self.pose(t);
        let (pm, psim, _) = self.pose(t - h);
        let (pp, psip, _) = self.pose(t + h);
        let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), psi0);
        State {
            time_s: t,
            rot,
            position_m: p0,
            velocity_mps: (pp - pm) / (2.0 * h),
            accel_mps2: (pp - 2.0 * p0 + pm) / (h * h),
            gyro_radps: Vector3::new(0.0, 0.0, (psip - psim) / (2.0 * h)),
            wheel_m: wheel,
        }
    }
}
