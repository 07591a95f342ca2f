//! A synthetic long drive: a cart laps a stadium (two 60 m straights joined by turns of
//! 10 m radius, 182.8 m a lap) at 1 m/s on flat ground. Its IMU (100 Hz, the localizer's
//! noise and a constant bias) and wheel give a keyframe every 0.5 s with the factors the
//! localizer makes: combined IMU, the wheel's travel along track, the body velocity. Each
//! later lap closes a loop to the first at eight spots, as a GPR match would.

use groundenc_smoother::factors::{
    AlongTrackFactor, BodyVelocityFactor, CombinedImuFactor, Factor, PriorFactor,
};
use groundenc_smoother::imu::{
    ImuBias, NavState, PreintegratedCombinedMeasurements, PreintegrationParams,
};
use groundenc_smoother::isam2::Isam2;
use groundenc_smoother::noise::NoiseModel;
use groundenc_smoother::{FactorGraph, Key, Pose3, Values, Variable};
use nalgebra::{Matrix6, Rotation3, UnitQuaternion, Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const SPEED_MPS: f64 = 1.0;
const STRAIGHT_M: f64 = 60.0;
const RADIUS_M: f64 = 10.0;
const IMU_DT_S: f64 = 0.01;
/// IMU samples per keyframe.
const PER_KEYFRAME: usize = 50;
/// Keyframes apart.
pub const KEYFRAME_INTERVAL_S: f64 = IMU_DT_S * PER_KEYFRAME as f64;
/// One lap: both straights and both turns.
const LAP_M: f64 = 2.0 * STRAIGHT_M + 2.0 * std::f64::consts::PI * RADIUS_M;
const SPOTS_PER_LAP: usize = 8;
const GRAVITY_MPS2: f64 = 9.81;
/// The localizer's IMU densities (the MTi-30's): accel, gyro, integration, bias walks.
const ACCEL: f64 = 8.27e-3;
const GYRO: f64 = 2.28e-3;
const INTEGRATION: f64 = 1e-4;
const ACCEL_WALK: f64 = 1.33e-4;
const GYRO_WALK: f64 = 5.02e-5;
const WHEEL_SIGMA_M: f64 = 0.002;
/// A closure's sigmas: rotation (rad), translation (m).
const CLOSURE_SIGMAS: [f64; 2] = [0.005, 0.02];

/// Keyframe `k`'s pose, velocity and bias.
pub fn x(k: u64) -> Key {
    Key::symbol('x', k)
}
fn v(k: u64) -> Key {
    Key::symbol('v', k)
}
fn b(k: u64) -> Key {
    Key::symbol('b', k)
}

/// Keyframe `k`'s estimate in `smoother`: pose, velocity and bias, from which the next
/// keyframe is predicted. Panics when the smoother does not hold them.
pub fn state(smoother: &Isam2, k: u64) -> (Pose3, Vector3<f64>, ImuBias) {
    match (
        smoother.estimate(x(k)),
        smoother.estimate(v(k)),
        smoother.estimate(b(k)),
    ) {
        (Some(p), Some(v), Some(b)) => (p, v, b),
        other => panic!("keyframe {k} is not in the smoother: {other:?}"),
    }
}

/// A loop closure: keyframe `to`'s pose relative to an earlier keyframe `from`'s.
pub struct Closure {
    /// The first lap's keyframe at the spot.
    pub from: u64,
    /// The new keyframe.
    pub to: u64,
    /// The measured `from⁻¹ · to`.
    pub z: Pose3,
    /// Its covariance (rotation first).
    pub covariance: Matrix6<f64>,
}

impl Closure {
    /// As a factor between the two poses.
    pub fn factor(&self) -> impl Factor {
        let noise = NoiseModel::from_covariance(nalgebra::DMatrix::from_iterator(
            6,
            6,
            self.covariance.iter().copied(),
        ))
        .expect("a closure's covariance is positive definite");
        groundenc_smoother::factors::BetweenFactor::new(x(self.from), x(self.to), self.z, noise)
    }
}

/// One keyframe of the drive.
pub struct Keyframe {
    /// Its index.
    pub k: u64,
    /// Its time, s.
    pub time_s: f64,
    /// Its factors (the closure apart).
    pub factors: FactorGraph,
    /// The initial values of its pose, velocity and bias.
    pub values: Values,
    /// A loop closure to the first lap, when it is at a spot after the first lap.
    pub closure: Option<Closure>,
    /// True when it is the first lap's keyframe at a spot (a later closure's anchor).
    pub anchor: bool,
    /// Its true pose.
    pub truth: Pose3,
}

/// The drive: the cart's true state and what its sensors measure.
pub struct Drive {
    rng: ChaCha8Rng,
    params: PreintegrationParams,
    bias: ImuBias,
    /// True attitude, position, velocity, and the distance driven.
    rot: Rotation3<f64>,
    p: Vector3<f64>,
    vel: Vector3<f64>,
    s_m: f64,
    k: u64,
    /// The first lap's keyframe and true pose at each spot.
    spots: Vec<(u64, Pose3)>,
    truth_previous: Pose3,
}

fn pose(rot: &Rotation3<f64>, p: &Vector3<f64>) -> Pose3 {
    Pose3::new(UnitQuaternion::from_rotation_matrix(rot), *p)
}

impl Drive {
    /// The drive from the start of the first straight, noise drawn from `seed`.
    pub fn new(seed: u64) -> Self {
        let rot = Rotation3::identity();
        let p = Vector3::zeros();
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            params: PreintegrationParams::z_up(GRAVITY_MPS2).with_sigmas(
                ACCEL,
                GYRO,
                INTEGRATION,
                ACCEL_WALK,
                GYRO_WALK,
            ),
            bias: ImuBias {
                accel: Vector3::new(0.02, -0.01, 0.03),
                gyro: Vector3::new(1e-3, -5e-4, 2e-4),
            },
            rot,
            p,
            vel: Vector3::new(SPEED_MPS, 0.0, 0.0),
            s_m: 0.0,
            k: 0,
            spots: Vec::new(),
            truth_previous: pose(&rot, &p),
        }
    }

    /// The yaw rate where the cart is on the lap, rad/s.
    fn yaw_rate(&self) -> f64 {
        let s = self.s_m.rem_euclid(LAP_M);
        let half = STRAIGHT_M + std::f64::consts::PI * RADIUS_M;
        let on_turn = (STRAIGHT_M..half).contains(&s) || s >= half + STRAIGHT_M;
        if on_turn {
            SPEED_MPS / RADIUS_M
        } else {
            0.0
        }
    }

    fn gaussian(&mut self, sigma: f64) -> f64 {
        Normal::new(0.0, sigma)
            .expect("a finite sigma")
            .sample(&mut self.rng)
    }

    fn noisy(&mut self, value: Vector3<f64>, sigma: f64) -> Vector3<f64> {
        value
            + Vector3::new(
                self.gaussian(sigma),
                self.gaussian(sigma),
                self.gaussian(sigma),
            )
    }

    /// The next keyframe; `previous` is the smoother's estimate of the last one's pose,
    /// velocity and bias, from which the new one is predicted.
    pub fn next(&mut self, previous: Option<(Pose3, Vector3<f64>, ImuBias)>) -> Keyframe {
        let k = self.k;
        let (mut graph, mut values) = (FactorGraph::new(), Values::new());
        let zero = ImuBias {
            accel: Vector3::zeros(),
            gyro: Vector3::zeros(),
        };
        let sigmas = |s: &[f64]| NoiseModel::diagonal(s).expect("positive sigmas");
        if k == 0 {
            let start = pose(&self.rot, &self.p);
            graph
                .add(PriorFactor::new(
                    x(0),
                    start,
                    sigmas(&[1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2]),
                ))
                .expect("a prior");
            graph
                .add(PriorFactor::new(v(0), self.vel, sigmas(&[0.1; 3])))
                .expect("a prior");
            graph
                .add(PriorFactor::new(
                    b(0),
                    zero,
                    sigmas(&[0.05, 0.05, 0.05, 0.005, 0.005, 0.005]),
                ))
                .expect("a prior");
            values.insert(x(0), start);
            values.insert(v(0), self.vel);
            values.insert(b(0), zero);
        } else {
            let (pose_i, vel_i, bias_i) = previous.expect("the previous keyframe's estimate");
            let mut pim = PreintegratedCombinedMeasurements::new(self.params.clone(), bias_i);
            for _ in 0..PER_KEYFRAME {
                let (accel, gyro) = self.imu_sample();
                pim.integrate(accel, gyro, IMU_DT_S)
                    .expect("a finite sample");
                self.advance();
            }
            let nav = NavState {
                rot: pose_i.rot.to_rotation_matrix(),
                p: pose_i.t,
                v: vel_i,
            };
            let predicted = pim.predict(&nav, &bias_i);
            let truth = pose(&self.rot, &self.p);
            let travel = self.truth_previous.between(&truth).t.x + self.gaussian(WHEEL_SIGMA_M);
            graph
                .add(
                    CombinedImuFactor::new([x(k - 1), v(k - 1), x(k), v(k), b(k - 1), b(k)], pim)
                        .expect("a preintegrated covariance"),
                )
                .expect("an IMU factor");
            graph
                .add(AlongTrackFactor::new(
                    x(k - 1),
                    x(k),
                    travel,
                    sigmas(&[WHEEL_SIGMA_M]),
                ))
                .expect("a wheel factor");
            values.insert(
                x(k),
                Pose3::new(
                    UnitQuaternion::from_rotation_matrix(&predicted.rot),
                    predicted.p,
                ),
            );
            values.insert(v(k), predicted.v);
            values.insert(b(k), bias_i);
        }
        let speed = self.vel.norm() + self.gaussian(0.02);
        graph
            .add(BodyVelocityFactor::new(
                x(k),
                v(k),
                Vector3::new(speed, 0.0, 0.0),
                sigmas(&[0.05, 0.04 + 0.06 * speed.abs(), 0.01]),
            ))
            .expect("a velocity factor");
        let truth = pose(&self.rot, &self.p);
        let (closure, anchor) = self.at_a_spot(k, &truth);
        self.truth_previous = truth;
        self.k += 1;
        Keyframe {
            k,
            time_s: k as f64 * KEYFRAME_INTERVAL_S,
            factors: graph,
            values,
            closure,
            anchor,
            truth,
        }
    }

    /// The true rate and acceleration (navigation frame): constant speed, the velocity
    /// turning with the body.
    fn motion(&self) -> (Vector3<f64>, Vector3<f64>) {
        let omega = Vector3::new(0.0, 0.0, self.yaw_rate());
        (omega, omega.cross(&self.vel))
    }

    /// A sample of the IMU: the true specific force and rate in the body frame, with the
    /// bias and white noise at the sample rate.
    fn imu_sample(&mut self) -> (Vector3<f64>, Vector3<f64>) {
        let (omega, accel_n) = self.motion();
        let specific = self.rot.inverse() * (accel_n - self.params.gravity_n);
        let per_sample = 1.0 / IMU_DT_S.sqrt();
        let accel = self.noisy(specific + self.bias.accel, ACCEL * per_sample);
        let gyro = self.noisy(omega + self.bias.gyro, GYRO * per_sample);
        (accel, gyro)
    }

    /// Moves the truth on by one sample, integrated as the preintegration integrates.
    fn advance(&mut self) {
        let (omega, a) = self.motion();
        self.p += self.vel * IMU_DT_S + 0.5 * a * IMU_DT_S * IMU_DT_S;
        self.vel += a * IMU_DT_S;
        self.rot *= Rotation3::new(omega * IMU_DT_S);
        self.s_m += SPEED_MPS * IMU_DT_S;
    }

    /// A closure when keyframe `k` is the first past a spot on a later lap; whether it is
    /// the first lap's keyframe at a spot.
    fn at_a_spot(&mut self, k: u64, truth: &Pose3) -> (Option<Closure>, bool) {
        let spacing = LAP_M / SPOTS_PER_LAP as f64;
        let before = self.s_m - SPEED_MPS * KEYFRAME_INTERVAL_S;
        let spot = (self.s_m / spacing).floor();
        if k == 0 {
            self.spots.push((0, *truth));
            return (None, true);
        }
        if (before / spacing).floor() == spot {
            return (None, false);
        }
        let index = spot as usize;
        if index < SPOTS_PER_LAP {
            self.spots.push((k, *truth));
            return (None, true);
        }
        let (from, anchor) = self.spots[index % SPOTS_PER_LAP];
        let [rot_sigma, t_sigma] = CLOSURE_SIGMAS;
        let sigmas = Vector6::from_fn(|i, _| if i < 3 { rot_sigma } else { t_sigma });
        let noise = sigmas.map(|sigma| self.gaussian(sigma));
        let z = anchor.between(truth).retract(&noise);
        let covariance = Matrix6::from_diagonal(&sigmas.component_mul(&sigmas));
        (
            Some(Closure {
                from,
                to: k,
                z,
                covariance,
            }),
            false,
        )
    }
}
