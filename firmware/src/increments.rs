//! IMU increments on board: the MTi's rates integrated at their full rate into coning- and
//! sculling-corrected Δθ and Δv, and Δp, over a fixed interval, as a strapdown IMU's own
//! increment output does, so that the link carries 100 increments a second instead of 400
//! samples.
//!
//! Savage's recursive high-rate algorithms (P. G. Savage, "Strapdown inertial navigation
//! integration algorithm design", parts 1 and 2, J. Guidance, Control, and Dynamics 21, 1998).
//! Each sample gives an angle increment dα = ω dt and a velocity increment dν = a dt, its
//! rates holding until the next sample (as the host integrates raw samples). With α and ν
//! their sums so far in the interval:
//!
//! - coning: β += ½ α × dα, and Δθ = α + β;
//! - sculling: δv += ½ (α × dν + ν × dα), and Δv = ν + ½ α × ν + δv, the middle term the
//!   rotation of the frame over the interval.
//!
//! The position increment Δp integrates the running Δv by the trapezoid, so that the host
//! knows when within the interval the force acted (a cart braking in the interval's first
//! half goes less far than one braking in its second, at the same Δv).
//!
//! All three are in the IMU frame at the interval's start, which is what a preintegration
//! takes, and exact to second order for rates held between samples. Savage's dα₋/6 terms
//! model a rate that varies linearly across samples from a sensor that outputs increments;
//! for held rate samples they would be an error of their own.

use groundenc_protocol::ImuIncrement;
use nalgebra::Vector3;

use crate::imu::ImuReading;

/// Sums of one interval so far.
#[derive(Debug, Clone, Copy, Default)]
struct Interval {
    start_tick: u64,
    orientation_wxyz: Option<[f32; 4]>,
    alpha: Vector3<f32>,
    nu: Vector3<f32>,
    coning: Vector3<f32>,
    sculling: Vector3<f32>,
    velocity: Vector3<f32>,
    position: Vector3<f32>,
    samples: u16,
    status: u32,
}

impl Interval {
    fn starting_at(sample: &ImuReading) -> Self {
        Self {
            start_tick: sample.tick,
            orientation_wxyz: sample.orientation_wxyz,
            alpha: Vector3::zeros(),
            nu: Vector3::zeros(),
            coning: Vector3::zeros(),
            sculling: Vector3::zeros(),
            velocity: Vector3::zeros(),
            position: Vector3::zeros(),
            samples: 0,
            status: 0,
        }
    }
}

/// Integrates IMU samples into [`ImuIncrement`]s at a fixed rate.
pub struct IncrementIntegrator {
    interval_ticks: u64,
    sample_ticks: u64,
    clock_hz: f32,
    held: Option<ImuReading>,
    interval: Interval,
}

impl IncrementIntegrator {
    /// Increments at `rate_hz` from samples at `imu_rate_hz`, on a `clock_hz` board clock.
    pub fn new(rate_hz: u16, imu_rate_hz: u16, clock_hz: u32) -> Self {
        let hz = u64::from(clock_hz);
        Self {
            interval_ticks: hz / u64::from(rate_hz.max(1)),
            sample_ticks: hz / u64::from(imu_rate_hz.max(1)),
            clock_hz: clock_hz as f32,
            held: None,
            interval: Interval::default(),
        }
    }

    /// Takes the next sample; returns the increment it closes, if any.
    ///
    /// An increment closes at the first sample within half a sample of its interval's end.
    /// When the IMU falls silent for longer than an interval, the last sample's rates are not
    /// stretched over the silence: the increment ends at that sample and the next starts
    /// after the silence, so the host sees the gap.
    pub fn push(&mut self, sample: ImuReading) -> Option<ImuIncrement> {
        let Some(held) = self.held.replace(sample) else {
            self.interval = Interval::starting_at(&sample);
            return None;
        };
        let dt_ticks = sample.tick.saturating_sub(held.tick);
        if dt_ticks > self.interval_ticks {
            let closed = self.close(held.tick);
            self.interval = Interval::starting_at(&sample);
            return closed;
        }
        self.integrate(&held, dt_ticks as f32 / self.clock_hz);
        let elapsed = sample.tick - self.interval.start_tick;
        if elapsed + self.sample_ticks / 2 < self.interval_ticks {
            return None;
        }
        let closed = self.close(sample.tick);
        self.interval = Interval::starting_at(&sample);
        closed
    }

    /// Closes the running increment, its last sample's rates held for one sample period as
    /// they would be until the next: at `Stop`, so that the stream's last samples are sent.
    pub fn finish(&mut self) -> Option<ImuIncrement> {
        let held = self.held.take()?;
        self.integrate(&held, self.sample_ticks as f32 / self.clock_hz);
        let closed = self.close(held.tick + self.sample_ticks);
        self.interval = Interval::default();
        closed
    }

    /// Adds one sample's rates held for `dt_s`.
    fn integrate(&mut self, sample: &ImuReading, dt_s: f32) {
        let dalpha = Vector3::from(sample.gyro_radps) * dt_s;
        let dnu = Vector3::from(sample.accel_mps2) * dt_s;
        let i = &mut self.interval;
        i.coning += i.alpha.cross(&dalpha) * 0.5;
        i.sculling += (i.alpha.cross(&dnu) + i.nu.cross(&dalpha)) * 0.5;
        i.alpha += dalpha;
        i.nu += dnu;
        let velocity = i.nu + i.alpha.cross(&i.nu) * 0.5 + i.sculling;
        i.position += (i.velocity + velocity) * (0.5 * dt_s);
        i.velocity = velocity;
        i.samples = i.samples.saturating_add(1);
        i.status |= sample.status;
    }

    /// The increment of the interval so far, ending at `end_tick`; `None` when it is empty.
    fn close(&self, end_tick: u64) -> Option<ImuIncrement> {
        let i = &self.interval;
        if i.samples == 0 {
            return None;
        }
        let delta_theta = i.alpha + i.coning;
        Some(ImuIncrement {
            start_tick: i.start_tick,
            interval_ticks: u32::try_from(end_tick - i.start_tick).unwrap_or(u32::MAX),
            delta_theta_rad: delta_theta.into(),
            delta_v_mps: i.velocity.into(),
            delta_p_m: i.position.into(),
            samples: i.samples,
            orientation_wxyz: i.orientation_wxyz,
            status: i.status,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CLOCK_HZ: u32 = 25_000_000;
    const SAMPLE_TICKS: u64 = CLOCK_HZ as u64 / 400;

    fn reading(tick: u64, accel_mps2: [f32; 3], gyro_radps: [f32; 3]) -> ImuReading {
        ImuReading {
            tick,
            accel_mps2,
            gyro_radps,
            orientation_wxyz: None,
            sample_time_fine: None,
            status: 0,
        }
    }

    fn increments(samples: impl IntoIterator<Item = ImuReading>) -> Vec<ImuIncrement> {
        let mut integrator = IncrementIntegrator::new(100, 400, CLOCK_HZ);
        samples
            .into_iter()
            .filter_map(|s| integrator.push(s))
            .collect()
    }

    /// Rotates `v` by the rotation vector `phi` (Rodrigues), in f64.
    fn rotate(phi: [f64; 3], v: [f64; 3]) -> [f64; 3] {
        let angle = (phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]).sqrt();
        if angle == 0.0 {
            return v;
        }
        let k = phi.map(|p| p / angle);
        let (s, c) = angle.sin_cos();
        let dot = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
        let cross = [
            k[1] * v[2] - k[2] * v[1],
            k[2] * v[0] - k[0] * v[2],
            k[0] * v[1] - k[1] * v[0],
        ];
        [0, 1, 2].map(|i| v[i] * c + cross[i] * s + k[i] * dot * (1.0 - c))
    }

    #[test]
    fn a_constant_rate_gives_its_rate_times_the_interval_from_four_samples() {
        let got = increments(
            (0..=8).map(|k| reading(k * SAMPLE_TICKS, [0.1, 0.2, 9.8], [0.01, -0.02, 0.5])),
        );
        assert_eq!(got.len(), 2);
        let first = &got[0];
        assert_eq!(first.samples, 4);
        assert_eq!(first.start_tick, 0);
        assert_eq!(u64::from(first.interval_ticks), 4 * SAMPLE_TICKS);
        assert_eq!(
            got[1].start_tick,
            4 * SAMPLE_TICKS,
            "increments are contiguous"
        );
        // About one axis the rotation vector is the rate times the time, with no coning.
        for (got, rate) in first.delta_theta_rad.iter().zip([0.01, -0.02, 0.5]) {
            assert!((got - rate * 0.01).abs() < 1e-6, "{got} vs {}", rate * 0.01);
        }
    }

    #[test]
    fn velocity_under_rotation_is_the_rotated_specific_force_integrated() {
        // A constant body acceleration while yawing at 2 rad/s: in the start frame the velocity
        // change is ∫ R(t) a dt, which the plain sum misses by the frame's rotation.
        let (accel, yaw_rate) = ([1.0, 0.0, 0.0], 2.0);
        let got =
            increments((0..=4).map(|k| reading(k * SAMPLE_TICKS, accel, [0.0, 0.0, yaw_rate])));
        let dv = got[0].delta_v_mps;
        let (t, n) = (0.01, 10_000);
        let mut truth = [0.0; 3];
        for k in 0..n {
            let tk = (k as f64 + 0.5) * t / n as f64;
            let r = rotate([0.0, 0.0, f64::from(yaw_rate) * tk], accel.map(f64::from));
            (0..3).for_each(|i| truth[i] += r[i] * t / n as f64);
        }
        let plain_sum_error = (truth[1] - 0.0).abs();
        let error = (f64::from(dv[1]) - truth[1]).abs();
        assert!(
            plain_sum_error > 5e-5,
            "the frame rotation matters here: {truth:?}"
        );
        assert!(error < plain_sum_error / 20.0, "{dv:?} vs {truth:?}");
        assert!((f64::from(dv[0]) - truth[0]).abs() < 1e-6);
    }

    #[test]
    fn the_position_increment_says_when_in_the_interval_the_force_acted() {
        // The same Δv from a force in the interval's second half or in its first: from rest
        // the cart goes 2 a dt² or 6 a dt² (held samples, dt apart).
        let (a, dt) = (2.0f32, 1.0 / 400.0);
        let with = |forces: [f32; 4]| {
            let mut samples: Vec<_> = forces
                .iter()
                .enumerate()
                .map(|(k, &f)| reading(k as u64 * SAMPLE_TICKS, [f, 0.0, 0.0], [0.0; 3]))
                .collect();
            samples.push(reading(4 * SAMPLE_TICKS, [0.0; 3], [0.0; 3]));
            increments(samples)[0].clone()
        };
        let (late, early) = (with([0.0, 0.0, a, a]), with([a, a, 0.0, 0.0]));
        for (got, dp) in [(&late, 2.0 * a * dt * dt), (&early, 6.0 * a * dt * dt)] {
            assert!((got.delta_v_mps[0] - 2.0 * a * dt).abs() < 1e-7, "{got:?}");
            assert!((got.delta_p_m[0] - dp).abs() < 1e-3 * dp, "{got:?} vs {dp}");
        }
    }

    #[test]
    fn coning_motion_gives_the_rotation_the_rates_compose_to() {
        // Coning: the rate vector turns about z, so the frame drifts about z although the
        // mean of the rates about z is zero. The truth composes the 4 samples' rotations.
        let (amplitude, omega) = (2.0f64, 200.0f64);
        let sample = |k: u64| {
            let t = (k * SAMPLE_TICKS) as f64 / f64::from(CLOCK_HZ);
            let g = [
                amplitude * (omega * t).cos(),
                amplitude * (omega * t).sin(),
                0.0,
            ];
            reading(k * SAMPLE_TICKS, [0.0, 0.0, 9.81], g.map(|v| v as f32))
        };
        let got = increments((0..=4).map(sample));
        let theta = got[0].delta_theta_rad.map(f64::from);
        // Compose the held rates with many sub-steps: R = Π exp(ω_k dt).
        let dt = 1.0 / 400.0;
        let mut axis_z = [0.0, 0.0, 1.0];
        let mut axis_x = [1.0, 0.0, 0.0];
        for k in (0..4).rev() {
            let g = sample(k).gyro_radps.map(|v| f64::from(v) * dt);
            axis_z = rotate(g, axis_z);
            axis_x = rotate(g, axis_x);
        }
        let truth_x = rotate(theta, [1.0, 0.0, 0.0]);
        let truth_z = rotate(theta, [0.0, 0.0, 1.0]);
        let error: f64 = (0..3)
            .map(|i| (truth_x[i] - axis_x[i]).abs() + (truth_z[i] - axis_z[i]).abs())
            .sum();
        let coning = f64::from(got[0].delta_theta_rad[2].abs());
        assert!(coning > 2e-5, "coning turns the frame about z: {theta:?}");
        assert!(error < coning / 50.0, "{error} for {theta:?}");
    }

    #[test]
    fn a_silence_longer_than_an_interval_ends_the_increment_and_shows_as_a_gap() {
        let mut samples: Vec<_> = (0..3)
            .map(|k| reading(k * SAMPLE_TICKS, [0.0; 3], [0.1; 3]))
            .collect();
        // 30 ms of silence, then samples again.
        samples.extend((14..=22).map(|k| reading(k * SAMPLE_TICKS, [0.0; 3], [0.1; 3])));
        let got = increments(samples);
        assert_eq!(got[0].start_tick, 0);
        assert_eq!(u64::from(got[0].interval_ticks), 2 * SAMPLE_TICKS);
        assert_eq!(
            got[0].samples, 2,
            "the last sample before the silence is not stretched"
        );
        assert_eq!(got[1].start_tick, 14 * SAMPLE_TICKS);
        assert_eq!(got[1].samples, 4);
    }

    #[test]
    fn finishing_sends_the_running_increment_its_last_sample_held_one_period() {
        let mut integrator = IncrementIntegrator::new(100, 400, CLOCK_HZ);
        for k in 0..3 {
            let sample = reading(k * SAMPLE_TICKS, [0.0; 3], [0.0, 0.0, 0.5]);
            assert_eq!(integrator.push(sample), None);
        }
        let last = integrator.finish().expect("the running increment");
        assert_eq!(last.samples, 3);
        assert_eq!(u64::from(last.interval_ticks), 3 * SAMPLE_TICKS);
        assert!(
            (last.delta_theta_rad[2] - 0.5 * 3.0 / 400.0).abs() < 1e-7,
            "{last:?}"
        );
        assert_eq!(integrator.finish(), None, "nothing runs after");
    }

    #[test]
    fn statuses_are_or_ed_and_the_orientation_is_the_first_samples() {
        let mut samples: Vec<_> = (0..=4)
            .map(|k| reading(k * SAMPLE_TICKS, [0.0; 3], [0.0; 3]))
            .collect();
        samples[1].status = 0b01;
        samples[2].status = 0b10;
        samples[0].orientation_wxyz = Some([0.0, 1.0, 0.0, 0.0]);
        samples[4].orientation_wxyz = Some([0.0, 0.0, 1.0, 0.0]);
        let got = increments(samples);
        assert_eq!(got[0].status, 0b11);
        assert_eq!(got[0].orientation_wxyz, Some([0.0, 1.0, 0.0, 0.0]));
    }
}
