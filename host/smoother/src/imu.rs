//! IMU preintegration: GTSAM 4.3.0's `PreintegratedCombinedMeasurements` (tangent-space
//! preintegration, the wheel's default), number for number, and the `CombinedImuFactor`
//! error in its default `Logmap` mode.
//!
//! The preintegrated measurement is `ζ = (θ, p, v)` in the frame of the first sample, with
//! `ΔR = exp(θ)`. Each sample updates it exactly, its first-order Jacobians with respect to
//! the accelerometer and gyroscope biases, and a 15×15 covariance ordered
//! `(θ, p, v, b_acc, b_gyro)` (Forster et al., with the bias random walks kept correlated).

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3};

use crate::variables::so3;

/// A 9×9 matrix over a [`NavTangent`].
pub type Matrix9 = SMatrix<f64, 9, 9>;
/// A 9×3 Jacobian of `ζ`.
pub type Matrix93 = SMatrix<f64, 9, 3>;
/// A 15×15 covariance of `(θ, p, v, b_acc, b_gyro)`.
pub type Matrix15 = SMatrix<f64, 15, 15>;
/// The preintegrated vector `ζ = (θ, p, v)`.
pub type Vector9 = SVector<f64, 9>;
/// The combined IMU factor's error: `(rotation, position, velocity, b_acc, b_gyro)`.
pub type Vector15 = SVector<f64, 15>;

/// Why a sample cannot be integrated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImuError {
    /// The time step is not finite and positive.
    #[error("IMU time step {0} s must be finite and positive")]
    BadTimeStep(f64),
    /// A measurement is NaN or infinite.
    #[error("IMU sample is not finite: accel {accel:?}, gyro {gyro:?}")]
    NotFinite {
        /// Specific force, m/s².
        accel: [f64; 3],
        /// Angular rate, rad/s.
        gyro: [f64; 3],
    },
}

/// Noise and gravity of the preintegration (continuous-time densities, as GTSAM's).
#[derive(Debug, Clone, PartialEq)]
pub struct PreintegrationParams {
    /// Gravity in the navigation frame, m/s² (Z up: `(0, 0, -9.81)`).
    pub gravity_n: Vector3<f64>,
    /// Accelerometer white-noise covariance, (m/s²)²·s.
    pub accel_covariance: Matrix3<f64>,
    /// Gyroscope white-noise covariance, (rad/s)²·s.
    pub gyro_covariance: Matrix3<f64>,
    /// Integration (position) noise covariance, m²/s.
    pub integration_covariance: Matrix3<f64>,
    /// Accelerometer bias random-walk covariance, (m/s²)²/s.
    pub bias_accel_covariance: Matrix3<f64>,
    /// Gyroscope bias random-walk covariance, (rad/s)²/s.
    pub bias_gyro_covariance: Matrix3<f64>,
}

impl PreintegrationParams {
    /// A Z-up navigation frame with gravity `g` m/s² and no noise (set the covariances).
    pub fn z_up(g: f64) -> Self {
        Self {
            gravity_n: Vector3::new(0.0, 0.0, -g),
            accel_covariance: Matrix3::zeros(),
            gyro_covariance: Matrix3::zeros(),
            integration_covariance: Matrix3::zeros(),
            bias_accel_covariance: Matrix3::zeros(),
            bias_gyro_covariance: Matrix3::zeros(),
        }
    }

    /// Isotropic noise from standard deviations: accelerometer, gyroscope, integration,
    /// accelerometer bias random walk, gyroscope bias random walk.
    pub fn with_sigmas(
        mut self,
        accel: f64,
        gyro: f64,
        integration: f64,
        bias_accel: f64,
        bias_gyro: f64,
    ) -> Self {
        let iso = |s: f64| Matrix3::identity() * (s * s);
        self.accel_covariance = iso(accel);
        self.gyro_covariance = iso(gyro);
        self.integration_covariance = iso(integration);
        self.bias_accel_covariance = iso(bias_accel);
        self.bias_gyro_covariance = iso(bias_gyro);
        self
    }
}

/// Accelerometer and gyroscope biases.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuBias {
    /// Accelerometer bias, m/s².
    pub accel: Vector3<f64>,
    /// Gyroscope bias, rad/s.
    pub gyro: Vector3<f64>,
}

/// Attitude, position and velocity in the navigation frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavState {
    /// Body to navigation rotation.
    pub rot: Rotation3<f64>,
    /// Position, m.
    pub p: Vector3<f64>,
    /// Velocity, m/s.
    pub v: Vector3<f64>,
}

/// Tangent of a [`NavState`]: `(ω, ρ, ν)`, rotation first, position and velocity
/// increments in the body frame.
pub type NavTangent = SVector<f64, 9>;

impl NavState {
    /// `self · other` on SE₂(3).
    pub fn compose(&self, other: &NavState) -> NavState {
        NavState {
            rot: self.rot * other.rot,
            p: self.p + self.rot * other.p,
            v: self.v + self.rot * other.v,
        }
    }

    /// `self⁻¹`.
    pub fn inverse(&self) -> NavState {
        let rt = self.rot.transpose();
        NavState {
            rot: rt,
            p: -(rt * self.p),
            v: -(rt * self.v),
        }
    }

    /// The logarithm map: `(ω, J_l⁻¹(ω) p, J_l⁻¹(ω) v)`.
    pub fn log(&self) -> NavTangent {
        let w = so3::log(&nalgebra::UnitQuaternion::from_rotation_matrix(&self.rot));
        let jl_inv = so3::left_jacobian_inverse(&w);
        let mut out = NavTangent::zeros();
        out.fixed_rows_mut::<3>(0).copy_from(&w);
        out.fixed_rows_mut::<3>(3).copy_from(&(jl_inv * self.p));
        out.fixed_rows_mut::<3>(6).copy_from(&(jl_inv * self.v));
        out
    }

    /// Adjoint in `(ω, ρ, ν)` order: `[[R, 0, 0], [p^ R, R, 0], [v^ R, 0, R]]`.
    pub fn adjoint(&self) -> Matrix9 {
        let r = self.rot.into_inner();
        let mut ad = Matrix9::zeros();
        for k in 0..3 {
            ad.fixed_view_mut::<3, 3>(3 * k, 3 * k).copy_from(&r);
        }
        ad.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(so3::hat(&self.p) * r));
        ad.fixed_view_mut::<3, 3>(6, 0)
            .copy_from(&(so3::hat(&self.v) * r));
        ad
    }

    /// Inverse right Jacobian of SE₂(3) at `xi`: SE(3)'s, once for position and once for velocity.
    pub fn right_jacobian_inverse(xi: &NavTangent) -> Matrix9 {
        let w: Vector3<f64> = xi.fixed_rows::<3>(0).into();
        let jinv = so3::right_jacobian_inverse(&w);
        let mut out = Matrix9::zeros();
        for k in 0..3 {
            out.fixed_view_mut::<3, 3>(3 * k, 3 * k).copy_from(&jinv);
        }
        for k in 1..3 {
            let part: Vector3<f64> = xi.fixed_rows::<3>(3 * k).into();
            let q = crate::variables::pose3::q_block(&w, &part);
            out.fixed_view_mut::<3, 3>(3 * k, 0)
                .copy_from(&(-jinv * q * jinv));
        }
        out
    }
}

/// Two halves of held rates, `(accel, gyro)` each held for `interval_s / 2`, that
/// [`PreintegratedCombinedMeasurements::integrate_held`] takes to the increment `delta_theta`
/// (coning-corrected, rad), `delta_v` (sculling-corrected, m/s) and `delta_p` (m, from rest),
/// to second order: a strapdown increment as held samples, its position included, which one
/// held mean rate would move to the interval's middle.
pub fn held_halves_of_increment(
    delta_theta: Vector3<f64>,
    delta_v: Vector3<f64>,
    delta_p: Vector3<f64>,
    interval_s: f64,
) -> [(Vector3<f64>, Vector3<f64>); 2] {
    let h = 0.5 * interval_s;
    let gyro = delta_theta / interval_s;
    // Held halves a₁, a₂ give Δv = h (a₁ + a₂) + h² ω × (a₁ + 3a₂) / 2 and
    // Δp = h² (3a₁ + a₂) / 2 + 3h³ ω × (a₁ + a₂) / 4, the ω terms the frame's turn (Δp's
    // is in the board's too, a trapezoid of its running Δv); solved for the sum first.
    let sum = delta_v / h - gyro.cross(&(2.0 * delta_v - delta_p / h));
    let first = delta_p / (h * h) - 0.75 * gyro.cross(&delta_v) - 0.5 * sum;
    [(first, gyro), (sum - first, gyro)]
}

/// Preintegrated IMU samples between two states, with biases in the state.
#[derive(Debug, Clone)]
pub struct PreintegratedCombinedMeasurements {
    params: PreintegrationParams,
    bias_hat: ImuBias,
    delta_t: f64,
    zeta: Vector9,
    zeta_h_bias_accel: Matrix93,
    zeta_h_bias_gyro: Matrix93,
    covariance: Matrix15,
}

fn rotation_of(theta: &Vector3<f64>) -> Rotation3<f64> {
    Rotation3::new(*theta)
}

impl PreintegratedCombinedMeasurements {
    /// Nothing integrated yet, linearised at the bias estimate `bias_hat`.
    pub fn new(params: PreintegrationParams, bias_hat: ImuBias) -> Self {
        Self {
            params,
            bias_hat,
            delta_t: 0.0,
            zeta: Vector9::zeros(),
            zeta_h_bias_accel: Matrix93::zeros(),
            zeta_h_bias_gyro: Matrix93::zeros(),
            covariance: Matrix15::zeros(),
        }
    }

    /// Adds one sample: specific force `accel` (m/s²) and rate `gyro` (rad/s) held for `dt` s.
    pub fn integrate(
        &mut self,
        accel: Vector3<f64>,
        gyro: Vector3<f64>,
        dt: f64,
    ) -> Result<(), ImuError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ImuError::BadTimeStep(dt));
        }
        if !(accel.iter().chain(gyro.iter()).all(|v| v.is_finite())) {
            return Err(ImuError::NotFinite {
                accel: accel.into(),
                gyro: gyro.into(),
            });
        }
        let a = accel - self.bias_hat.accel;
        let w = gyro - self.bias_hat.gyro;
        let theta: Vector3<f64> = self.zeta.fixed_rows::<3>(0).into();
        let position: Vector3<f64> = self.zeta.fixed_rows::<3>(3).into();
        let velocity: Vector3<f64> = self.zeta.fixed_rows::<3>(6).into();

        // The rate mapped into the tangent space at θ, and its derivative in θ.
        let jr = so3::right_jacobian(&theta);
        let jr_inv = so3::right_jacobian_inverse(&theta);
        let w_tangent = jr_inv * w;
        let w_tangent_h_theta = -jr_inv * so3::right_jacobian_action_derivative(&theta, &w_tangent);
        let r = rotation_of(&theta).into_inner();
        let a_nav = r * a;
        let dt22 = 0.5 * dt * dt;

        let mut zeta = Vector9::zeros();
        zeta.fixed_rows_mut::<3>(0)
            .copy_from(&(theta + w_tangent * dt));
        zeta.fixed_rows_mut::<3>(3)
            .copy_from(&(position + velocity * dt + a_nav * dt22));
        zeta.fixed_rows_mut::<3>(6)
            .copy_from(&(velocity + a_nav * dt));

        // Jacobians of the new ζ in the old ζ (A), the accelerometer (B) and the gyroscope (C).
        let a_nav_h_theta = r * so3::hat(&-a) * jr;
        let mut big_a = Matrix9::identity();
        let mut theta_block = big_a.fixed_view_mut::<3, 3>(0, 0);
        theta_block += w_tangent_h_theta * dt;
        big_a
            .fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(a_nav_h_theta * dt22));
        big_a
            .fixed_view_mut::<3, 3>(3, 6)
            .copy_from(&(Matrix3::identity() * dt));
        big_a
            .fixed_view_mut::<3, 3>(6, 0)
            .copy_from(&(a_nav_h_theta * dt));
        let mut big_b = Matrix93::zeros();
        big_b.fixed_view_mut::<3, 3>(3, 0).copy_from(&(r * dt22));
        big_b.fixed_view_mut::<3, 3>(6, 0).copy_from(&(r * dt));
        let mut big_c = Matrix93::zeros();
        big_c.fixed_view_mut::<3, 3>(0, 0).copy_from(&(jr_inv * dt));

        self.zeta = zeta;
        self.delta_t += dt;
        self.zeta_h_bias_accel = big_a * self.zeta_h_bias_accel - big_b;
        self.zeta_h_bias_gyro = big_a * self.zeta_h_bias_gyro - big_c;

        let mut f = Matrix15::zeros();
        f.fixed_view_mut::<9, 9>(0, 0).copy_from(&big_a);
        f.fixed_view_mut::<3, 3>(0, 12)
            .copy_from(&big_c.fixed_view::<3, 3>(0, 0));
        f.fixed_view_mut::<3, 3>(3, 9)
            .copy_from(&big_b.fixed_view::<3, 3>(3, 0));
        f.fixed_view_mut::<3, 3>(6, 9)
            .copy_from(&big_b.fixed_view::<3, 3>(6, 0));
        f.fixed_view_mut::<6, 6>(9, 9).fill_with_identity();
        let p = &self.params;
        let mut q = Matrix15::zeros();
        let measurement = big_b * (p.accel_covariance / dt) * big_b.transpose()
            + big_c * (p.gyro_covariance / dt) * big_c.transpose();
        q.fixed_view_mut::<9, 9>(0, 0).copy_from(&measurement);
        let mut position_block = q.fixed_view_mut::<3, 3>(3, 3);
        position_block += p.integration_covariance * dt;
        q.fixed_view_mut::<3, 3>(9, 9)
            .copy_from(&(p.bias_accel_covariance * dt));
        q.fixed_view_mut::<3, 3>(12, 12)
            .copy_from(&(p.bias_gyro_covariance * dt));
        self.covariance = f * self.covariance * f.transpose() + q;
        Ok(())
    }

    /// Adds one sample held for `dt` s, to second order in the turn during the step.
    ///
    /// [`integrate`](Self::integrate) (GTSAM's step) takes the specific force at the step's
    /// first attitude; here it is taken at its mean attitude (`a + ½ dt ω × a`, the
    /// one-sample sculling term). So a held sample split anywhere integrates the same to
    /// second order, and a coning- and sculling-corrected increment, held as the halves
    /// [`held_halves_of_increment`] gives, integrates as itself. The bias Jacobians and the
    /// covariance leave out how that turn term depends on the biases, a share of about
    /// `dt` over the interval in the gyro bias's Jacobian of Δv.
    pub fn integrate_held(
        &mut self,
        accel: Vector3<f64>,
        gyro: Vector3<f64>,
        dt: f64,
    ) -> Result<(), ImuError> {
        let bias = self.bias_hat;
        let turn = (gyro - bias.gyro) * (0.5 * dt);
        self.integrate(accel + turn.cross(&(accel - bias.accel)), gyro, dt)
    }

    /// The bias estimate the measurements were integrated at.
    pub fn bias_hat(&self) -> &ImuBias {
        &self.bias_hat
    }

    /// Jacobians of `ζ` in the accelerometer and gyroscope biases (9×3 each).
    pub fn bias_jacobians(&self) -> (&Matrix93, &Matrix93) {
        (&self.zeta_h_bias_accel, &self.zeta_h_bias_gyro)
    }

    /// The parameters integrated with.
    pub fn params(&self) -> &PreintegrationParams {
        &self.params
    }

    /// Seconds integrated.
    pub fn delta_t(&self) -> f64 {
        self.delta_t
    }

    /// Preintegrated rotation `ΔR`.
    pub fn delta_rotation(&self) -> Rotation3<f64> {
        rotation_of(&self.zeta.fixed_rows::<3>(0).into())
    }

    /// Preintegrated position `Δp`, m.
    pub fn delta_position(&self) -> Vector3<f64> {
        self.zeta.fixed_rows::<3>(3).into()
    }

    /// Preintegrated velocity `Δv`, m/s.
    pub fn delta_velocity(&self) -> Vector3<f64> {
        self.zeta.fixed_rows::<3>(6).into()
    }

    /// Covariance of `(θ, p, v, b_acc, b_gyro)` (GTSAM's `preintMeasCov`).
    pub fn covariance(&self) -> &Matrix15 {
        &self.covariance
    }

    /// Covariance of the factor's error (GTSAM's `residualCovariance`): the preintegration
    /// covariance moved to the chart of the error, `(J_r(θ), ΔRᵀ, ΔRᵀ, -I₆)`.
    pub fn residual_covariance(&self) -> Matrix15 {
        let theta: Vector3<f64> = self.zeta.fixed_rows::<3>(0).into();
        let rt = self.delta_rotation().transpose().into_inner();
        let mut h = Matrix15::zeros();
        h.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&so3::right_jacobian(&theta));
        h.fixed_view_mut::<3, 3>(3, 3).copy_from(&rt);
        h.fixed_view_mut::<3, 3>(6, 6).copy_from(&rt);
        h.fixed_view_mut::<6, 6>(9, 9)
            .copy_from(&-SMatrix::<f64, 6, 6>::identity());
        h * self.covariance * h.transpose()
    }

    /// `ζ` corrected to first order for a bias other than the one integrated with.
    pub fn bias_corrected_delta(&self, bias: &ImuBias) -> SVector<f64, 9> {
        self.zeta
            + self.zeta_h_bias_accel * (bias.accel - self.bias_hat.accel)
            + self.zeta_h_bias_gyro * (bias.gyro - self.bias_hat.gyro)
    }

    /// The motion `D` from `state_i` to the end of the samples, in `state_i`'s frame, with
    /// biases `bias_i`, gravity and the initial velocity included: `predict = state_i · D`.
    pub fn delta_state(&self, state_i: &NavState, bias_i: &ImuBias) -> NavState {
        let zeta = self.bias_corrected_delta(bias_i);
        let (t, g) = (self.delta_t, self.params.gravity_n);
        let rt = state_i.rot.transpose();
        let d_theta: Vector3<f64> = zeta.fixed_rows::<3>(0).into();
        NavState {
            rot: rotation_of(&d_theta),
            p: Vector3::from(zeta.fixed_rows::<3>(3))
                + t * (rt * state_i.v)
                + 0.5 * t * t * (rt * g),
            v: Vector3::from(zeta.fixed_rows::<3>(6)) + t * (rt * g),
        }
    }

    /// The state at the end of the samples, from `state_i` with biases `bias_i`.
    pub fn predict(&self, state_i: &NavState, bias_i: &ImuBias) -> NavState {
        state_i.compose(&self.delta_state(state_i, bias_i))
    }

    /// The combined IMU factor's unwhitened error in GTSAM's `Logmap` mode:
    /// `(log_{SE₂(3)}(X_j⁻¹ · predict(X_i, b_i)), b_i − b_j)`.
    pub fn combined_error(
        &self,
        state_i: &NavState,
        bias_i: &ImuBias,
        state_j: &NavState,
        bias_j: &ImuBias,
    ) -> Vector15 {
        let nav = state_j
            .inverse()
            .compose(&self.predict(state_i, bias_i))
            .log();
        let mut e = Vector15::zeros();
        e.fixed_rows_mut::<9>(0).copy_from(&nav);
        e.fixed_rows_mut::<3>(9)
            .copy_from(&(bias_i.accel - bias_j.accel));
        e.fixed_rows_mut::<3>(12)
            .copy_from(&(bias_i.gyro - bias_j.gyro));
        e
    }
}
