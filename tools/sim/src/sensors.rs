//! What the rig's sensors measure of a [`Trajectory`]: the wheel encoder, the IMU and the
//! total station, with the rig's errors and noise.

use groundenc_dataset::{GroundTruthRecord, ImuRecord, OdometryRecord};
use nalgebra::{UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::trajectory::Trajectory;

/// Gravity, m/s², Z up.
pub const GRAVITY_MPS2: f64 = 9.81;

/// The wheel encoder: 1024 lines (×4 counts), a wheel whose true size differs from the
/// nominal, and slip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EncoderModel {
    /// Lines per revolution.
    pub ppr: u32,
    /// Nominal circumference (what the software assumes), m.
    pub circumference_m: f64,
    /// True circumference over nominal, less 1 (e.g. 0.005: the wheel is 0.5 % larger).
    pub radius_error: f64,
    /// Standard deviation of the slip, as a fraction of each step's travel.
    pub slip_sigma: f64,
    /// Samples per second.
    pub rate_hz: f64,
}

impl Default for EncoderModel {
    fn default() -> Self {
        Self {
            ppr: 1024,
            circumference_m: 0.5,
            radius_error: 0.003,
            slip_sigma: 0.01,
            rate_hz: 200.0,
        }
    }
}

/// The XSENS MTi-30, from a 2 h Allan variance: continuous-time noise densities and random
/// walks, and a turn-on bias drawn once.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ImuModel {
    /// Gyro noise density, rad/s/√Hz.
    pub gyro_noise: f64,
    /// Gyro bias random walk, rad/s²/√Hz.
    pub gyro_random_walk: f64,
    /// Accelerometer noise density, m/s²/√Hz.
    pub accel_noise: f64,
    /// Accelerometer bias random walk, m/s³/√Hz.
    pub accel_random_walk: f64,
    /// Standard deviation of the turn-on gyro bias, rad/s.
    pub gyro_turn_on: f64,
    /// Standard deviation of the turn-on accelerometer bias, m/s².
    pub accel_turn_on: f64,
    /// Samples per second.
    pub rate_hz: f64,
}

impl Default for ImuModel {
    fn default() -> Self {
        Self {
            gyro_noise: 2.28e-3,
            gyro_random_walk: 5.02e-5,
            accel_noise: 8.27e-3,
            accel_random_walk: 1.33e-4,
            gyro_turn_on: 2e-3,
            accel_turn_on: 2e-2,
            rate_hz: 200.0,
        }
    }
}

/// The Leica TS15 total station tracking a prism on the cart.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TotalStationModel {
    /// Standard deviation per axis, m.
    pub sigma_m: f64,
    /// Samples per second.
    pub rate_hz: f64,
}

impl Default for TotalStationModel {
    fn default() -> Self {
        Self {
            sigma_m: 0.002,
            rate_hz: 10.0,
        }
    }
}

fn normal(sigma: f64) -> Normal<f64> {
    // Cannot fail: sigma is finite and non-negative for every model here.
    Normal::new(0.0, sigma.max(0.0)).unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("zero sigma"))
}

fn times(duration_s: f64, rate_hz: f64) -> impl Iterator<Item = f64> {
    let n = (duration_s * rate_hz).floor() as usize;
    (0..=n).map(move |k| k as f64 / rate_hz)
}

impl EncoderModel {
    /// ×4 counts per metre that the software assumes.
    pub fn counts_per_m(&self) -> f64 {
        4.0 * f64::from(self.ppr) / self.circumference_m
    }

    /// The encoder's readings over `trajectory`, as distances the software computes from
    /// the counts (with the nominal wheel): what a CMU-GPR `we_odom_meas.csv` holds.
    pub fn measure(&self, trajectory: &Trajectory, rng: &mut ChaCha8Rng) -> Vec<OdometryRecord> {
        let slip = normal(self.slip_sigma);
        let true_counts_per_m = self.counts_per_m() / (1.0 + self.radius_error);
        let mut wheel_turned_m = 0.0;
        let mut last = 0.0;
        times(trajectory.duration_s(), self.rate_hz)
            .map(|t| {
                let travel = trajectory.state(t).wheel_m;
                let step = travel - last;
                last = travel;
                wheel_turned_m += step * (1.0 + slip.sample(rng));
                let counts = (wheel_turned_m * true_counts_per_m).floor();
                OdometryRecord {
                    time_s: t,
                    distance_m: counts / self.counts_per_m(),
                }
            })
            .collect()
    }
}

impl ImuModel {
    /// The IMU's samples over `trajectory`: specific force (the mean over each sample
    /// period) and angular rate in the body frame with white noise, a random-walk bias from a turn-on value, and the true
    /// orientation (as the MTi-30's filter reports it).
    pub fn measure(&self, trajectory: &Trajectory, rng: &mut ChaCha8Rng) -> Vec<ImuRecord> {
        let dt = 1.0 / self.rate_hz;
        let draw3 = |d: &Normal<f64>, rng: &mut ChaCha8Rng| {
            Vector3::new(d.sample(rng), d.sample(rng), d.sample(rng))
        };
        let mut gyro_bias = draw3(&normal(self.gyro_turn_on), rng);
        let mut accel_bias = draw3(&normal(self.accel_turn_on), rng);
        let (gyro_white, accel_white) = (
            normal(self.gyro_noise / dt.sqrt()),
            normal(self.accel_noise / dt.sqrt()),
        );
        let (gyro_walk, accel_walk) = (
            normal(self.gyro_random_walk * dt.sqrt()),
            normal(self.accel_random_walk * dt.sqrt()),
        );
        let g = Vector3::new(0.0, 0.0, -GRAVITY_MPS2);
        times(trajectory.duration_s(), self.rate_hz)
            .map(|t| {
                let s = trajectory.state(t);
                // The accelerometer reports the mean acceleration over its sample period
                // (its anti-aliasing filter), not an instant's: a step in speed is an
                // impulse that an instantaneous sample would miss or blow up.
                let mean_accel = (trajectory.state(t + dt / 2.0).velocity_mps
                    - trajectory.state(t - dt / 2.0).velocity_mps)
                    / dt;
                let specific_force = s.rot.transpose() * (mean_accel - g);
                let accel = specific_force + accel_bias + draw3(&accel_white, rng);
                let gyro = s.gyro_radps + gyro_bias + draw3(&gyro_white, rng);
                gyro_bias += draw3(&gyro_walk, rng);
                accel_bias += draw3(&accel_walk, rng);
                let q = UnitQuaternion::from_rotation_matrix(&s.rot);
                ImuRecord {
                    time_s: t,
                    accel_mps2: accel.into(),
                    gyro_radps: gyro.into(),
                    orientation_wxyz: [q.w, q.i, q.j, q.k],
                }
            })
            .collect()
    }
}

impl TotalStationModel {
    /// The total station's positions of the cart over `trajectory`.
    pub fn measure(&self, trajectory: &Trajectory, rng: &mut ChaCha8Rng) -> Vec<GroundTruthRecord> {
        let noise = normal(self.sigma_m);
        times(trajectory.duration_s(), self.rate_hz)
            .map(|t| {
                let p = trajectory.state(t).position_m;
                let jitter = Vector3::new(noise.sample(rng), noise.sample(rng), noise.sample(rng));
                GroundTruthRecord {
                    time_s: t,
                    position_m: (p + jitter).into(),
                }
            })
            .collect()
    }
}

/// A seeded generator: the same seed gives the same world, bit for bit.
pub fn seeded(seed: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    ChaCha8Rng::seed_from_u64(seed)
}
