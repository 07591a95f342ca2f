//! The factors a keyframe brings: the first one's priors, then the IMU (or, across a
//! gap, the bridge that stands in for it), the wheel and the body velocity.

use super::*;

impl Localizer<'_> {
    /// The factors and initial values a keyframe brings (closures apart).
    pub(super) fn keyframe_factors(
        &self,
        k: usize,
        time_s: f64,
        distance_m: f64,
    ) -> (FactorGraph, Values) {
        let (mut graph, mut values) = (FactorGraph::new(), Values::new());
        let (x, v, b) = (pose_key(k), velocity_key(k), bias_key(k));
        let speed = self.wheel_speed(time_s, distance_m);
        let sigmas = |s: &[f64]| NoiseModel::diagonal(s).expect("positive sigmas");
        if k == 0 {
            let pose = Pose3::new(self.initial_attitude(time_s), Vector3::zeros());
            let velocity = pose.rot * Vector3::new(speed, 0.0, 0.0);
            let bias = ImuBias {
                accel: Vector3::zeros(),
                gyro: Vector3::zeros(),
            };
            // Yaw and position are the gauge; roll and pitch come from gravity.
            add(
                &mut graph,
                PriorFactor::new(x, pose, sigmas(&[0.02, 0.02, 1e-4, 1e-4, 1e-4, 1e-4])),
            );
            add(&mut graph, PriorFactor::new(v, velocity, sigmas(&[0.1; 3])));
            let n = self.config.imu;
            add(
                &mut graph,
                PriorFactor::new(
                    b,
                    bias,
                    sigmas(&[
                        n.accel_bias_prior,
                        n.accel_bias_prior,
                        n.accel_bias_prior,
                        n.gyro_bias_prior,
                        n.gyro_bias_prior,
                        n.gyro_bias_prior,
                    ]),
                ),
            );
            values.insert(x, pose);
            values.insert(v, velocity);
            values.insert(b, bias);
        } else {
            let previous = &self.keyframes[k - 1];
            let pim = self.pim.clone().unwrap_or_else(|| {
                PreintegratedCombinedMeasurements::new(self.params.clone(), zero_bias())
            });
            let (pose_i, vel_i, bias_i) = (
                self.pose(k - 1).unwrap_or_else(Pose3::identity),
                self.velocity(k - 1).unwrap_or_else(Vector3::zeros),
                self.bias(k - 1).unwrap_or_else(zero_bias),
            );
            let travel = (distance_m - previous.distance_m).abs();
            let predicted =
                if pim.delta_t() > 0.0 && pim.delta_t() >= time_s - previous.time_s - 1e-6 {
                    let nav = NavState {
                        rot: pose_i.rot.to_rotation_matrix(),
                        p: pose_i.t,
                        v: vel_i,
                    };
                    let p = pim.predict(&nav, &bias_i);
                    (
                        Pose3::new(UnitQuaternion::from_rotation_matrix(&p.rot), p.p),
                        p.v,
                    )
                } else {
                    let dead_reckoned = Pose3::new(
                        UnitQuaternion::from_rotation_matrix(&self.heading_since_keyframe),
                        self.travel_since_keyframe,
                    );
                    (pose_i.compose(&dead_reckoned), vel_i)
                };
            let interval_s = time_s - previous.time_s;
            let wheel_sigma = self.config.wheel_sigma_m
                + self.config.wheel_sigma_per_m * travel
                + self.uncounted_since_keyframe_m;
            if pim.delta_t() < interval_s - 1e-6 {
                // The IMU was silent for part of this interval: tie the two states by the
                // wheel's dead reckoning (the last turn rate held), loosely, and the biases
                // by their random walk, instead of inventing the samples.
                graph.extend(self.bridge(k, interval_s, wheel_sigma));
            } else {
                if pim.delta_t() > 0.0 {
                    match CombinedImuFactor::new(
                        [
                            pose_key(k - 1),
                            velocity_key(k - 1),
                            x,
                            v,
                            bias_key(k - 1),
                            b,
                        ],
                        pim,
                    ) {
                        Ok(f) => add(&mut graph, f),
                        Err(e) => tracing::warn!("keyframe {k}: no IMU factor: {e}"),
                    }
                }
                add(
                    &mut graph,
                    AlongTrackFactor::new(
                        pose_key(k - 1),
                        x,
                        self.travel_since_keyframe.x,
                        sigmas(&[wheel_sigma]),
                    ),
                );
            }
            values.insert(x, predicted.0);
            values.insert(v, predicted.1);
            values.insert(b, bias_i);
        }
        add(
            &mut graph,
            BodyVelocityFactor::new(
                x,
                v,
                Vector3::new(speed, 0.0, 0.0),
                sigmas(&{
                    let mut s = self.config.body_velocity_sigmas_mps;
                    s[1] += self.config.body_velocity_across_per_speed * speed.abs();
                    s
                }),
            ),
        );
        graph.extend(factors_of(&self.pending_turns));
        (graph, values)
    }

    /// The factors that stand in for the IMU (and carry the wheel) over an interval the IMU
    /// was silent in: the wheel's dead reckoning with the last turn rate held, its travel
    /// with the wheel's own sigma and the rest loosely, and the biases by their random walk.
    fn bridge(&self, k: usize, interval_s: f64, wheel_sigma_m: f64) -> FactorGraph {
        let mut graph = FactorGraph::new();
        let n = self.config.imu;
        let sigmas = |s: &[f64]| NoiseModel::diagonal(s).expect("positive sigmas");
        let d = self.travel_since_keyframe.norm();
        let turn = 0.02 + 0.1 * interval_s;
        let dead_reckoned = Pose3::new(
            UnitQuaternion::from_rotation_matrix(&self.heading_since_keyframe),
            self.travel_since_keyframe,
        );
        add(
            &mut graph,
            BetweenFactor::new(
                pose_key(k - 1),
                pose_key(k),
                dead_reckoned,
                sigmas(&[
                    turn,
                    turn,
                    turn,
                    wheel_sigma_m,
                    0.01 + turn * d,
                    0.01 + turn * d,
                ]),
            ),
        );
        let walk = |density: f64| density * interval_s.sqrt() + 1e-6;
        let (a, g) = (walk(n.accel_random_walk), walk(n.gyro_random_walk));
        add(
            &mut graph,
            BetweenFactor::new(
                bias_key(k - 1),
                bias_key(k),
                zero_bias(),
                sigmas(&[a, a, a, g, g, g]),
            ),
        );
        tracing::warn!("keyframe {k}: no IMU over part of its {interval_s:.2} s: bridged");
        graph
    }

    /// Roll and pitch from the IMU's own orientation (its filter's) at the first keyframe,
    /// `time_s`, else from the mean specific force before it (gravity only at rest: a cart
    /// that starts at speed reads an impulse); yaw zero.
    fn initial_attitude(&self, time_s: f64) -> UnitQuaternion<f64> {
        if let Some(q) = self.reported_orientation_at(time_s) {
            let (roll, pitch, _) = q.euler_angles();
            return UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        }
        let f = self.gravity_sum;
        if f.norm() < 1e-6 {
            return UnitQuaternion::identity();
        }
        let roll = f.y.atan2(f.z);
        let pitch = (-f.x).atan2(f.y.hypot(f.z));
        UnitQuaternion::from_euler_angles(roll, pitch, 0.0)
    }

    /// The wheel's speed about `time_s`, m/s (over the last quarter second of readings).
    fn wheel_speed(&self, time_s: f64, distance_m: f64) -> f64 {
        match self.wheel_history.front() {
            Some(&(t0, d0)) if time_s - t0 > 0.02 => (distance_m - d0) / (time_s - t0),
            _ => 0.0,
        }
    }
}

/// The sigma of the turn between two of the IMU's own orientations a gap apart, per axis,
/// rad: the MTi-30's filter holds roll and pitch to 0.2-0.5 degrees and yaw to about 1
/// (its datasheet), and over a gap of a second or two most of that error is common to both.
const REPORTED_TURN_SIGMA_RAD: f64 = 0.01;

/// The IMU's own turn across a gap, between the keyframes on either side: its orientations
/// `before` at keyframe `a` and `after` at `b`. It goes in with the next keyframe's own
/// factors, so that a loop closure the smoother refuses does not take it along.
#[derive(Debug, Clone, Copy)]
pub(super) struct GapTurn {
    pub a: usize,
    pub b: usize,
    pub before: UnitQuaternion<f64>,
    pub after: UnitQuaternion<f64>,
}

/// The turns as factors; the travel is left to the bridge (a sigma of a kilometre).
pub(super) fn factors_of(turns: &[GapTurn]) -> FactorGraph {
    let mut graph = FactorGraph::new();
    let s = REPORTED_TURN_SIGMA_RAD;
    for turn in turns {
        add(
            &mut graph,
            BetweenFactor::new(
                pose_key(turn.a),
                pose_key(turn.b),
                Pose3::new(turn.before.inverse() * turn.after, Vector3::zeros()),
                NoiseModel::diagonal(&[s, s, s, 1e3, 1e3, 1e3]).expect("positive sigmas"),
            ),
        );
    }
    graph
}

/// Adds a factor the keyframe logic built: its keys are distinct and its noise has its
/// error's dimension by construction.
fn add(graph: &mut FactorGraph, factor: impl Factor + 'static) {
    graph
        .add(factor)
        .expect("a keyframe factor has distinct keys and a noise of its dimension");
}
