//! Whole sequences: a scene, a path driven over it, and what every sensor recorded, in the
//! CMU-GPR layout with a `metadata.json` that holds every parameter; and the benchmark
//! suite of 15 sequences like the paper's (7 garage, 5 basement, 3 factory).

use groundenc_dataset::{DatasetError, GprRecord, OdometryRecord, Sequence};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::gpr::{to_noggin_raw, Antenna, AntennaPose, Conditions};
use crate::scene::{Environment, Scene, Target};
use crate::sensors::{seeded, EncoderModel, ImuModel, TotalStationModel};
use crate::trajectory::{Path, PathKind, Trajectory};

/// When the radar is asked for a trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Trigger {
    /// At a fixed rate, as the rig asks its Noggin (20 Hz).
    Periodic {
        /// Traces per second.
        rate_hz: f64,
    },
    /// Each time the wheel has turned this far, as the sensor-sync board can.
    Distance {
        /// Along-track spacing, m.
        spacing_m: f64,
    },
}

/// Everything a simulated sequence is made from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceConfig {
    /// The site.
    pub environment: Environment,
    /// The path.
    pub path: PathKind,
    /// The seed of all randomness.
    pub seed: u64,
    /// The seed of the ground, when it is not `seed`'s: another pass over the same ground
    /// (same scene, another day's drive and conditions).
    pub scene_seed: Option<u64>,
    /// The radar.
    pub antenna: Antenna,
    /// When it records.
    pub trigger: Trigger,
    /// Between the trigger (the trace's time stamp) and the radar's sampling, s.
    pub radar_latency_s: f64,
    /// The wheel encoder.
    pub encoder: EncoderModel,
    /// The IMU.
    pub imu: ImuModel,
    /// The total station.
    pub total_station: TotalStationModel,
    /// Margin of the mapped scene around the path, m.
    pub margin_m: f64,
}

impl SequenceConfig {
    /// The rig's defaults: a Noggin 500 at 20 Hz, 1024-PPR encoder, MTi-30, TS15.
    pub fn new(environment: Environment, path: PathKind, seed: u64) -> Self {
        Self {
            environment,
            path,
            seed,
            scene_seed: None,
            antenna: Antenna::noggin(),
            trigger: Trigger::Periodic { rate_hz: 20.0 },
            radar_latency_s: 0.004,
            encoder: EncoderModel::default(),
            imu: ImuModel::default(),
            total_station: TotalStationModel::default(),
            margin_m: 1.0,
        }
    }
}

/// How many of each kind of target a scene holds, for the metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct SceneSummary {
    /// Layers.
    pub layers: usize,
    /// Cylinders (rebar, pipes, conduits).
    pub cylinders: usize,
    /// Spheres (stones, clutter).
    pub spheres: usize,
    /// Flat voids.
    pub voids: usize,
    /// Reflectors above the ground (cars).
    pub above_ground: usize,
}

impl SceneSummary {
    fn of(scene: &Scene) -> Self {
        let mut s = Self {
            layers: scene.media.len(),
            above_ground: scene.above_ground.len(),
            ..Self::default()
        };
        for t in &scene.targets {
            match t {
                Target::Cylinder(_) => s.cylinders += 1,
                Target::Sphere(_) => s.spheres += 1,
                Target::Plate(_) => s.voids += 1,
            }
        }
        s
    }
}

/// The contents of `metadata.json`: what made the sequence, and what a reader needs to
/// know of its radar (`radar`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metadata {
    /// What wrote it.
    pub generator: String,
    /// The configuration.
    pub config: SequenceConfig,
    /// The pass's conditions drawn from the seed.
    pub conditions: Conditions,
    /// The mapped area (x_min, x_max, y_min, y_max), m.
    pub scene_bounds_m: [f64; 4],
    /// What the scene holds.
    pub scene: SceneSummary,
    /// What a GPR reader needs.
    pub radar: groundenc_dataset::RadarSettings,
    /// Duration, s.
    pub duration_s: f64,
    /// Traces recorded.
    pub traces: usize,
}

/// A simulated sequence with its truth.
#[derive(Debug, Clone)]
pub struct Simulated {
    /// What the sensors recorded.
    pub sequence: Sequence,
    /// Every parameter.
    pub metadata: Metadata,
    /// The ground it drove over.
    pub scene: Scene,
    /// Where it really went.
    pub trajectory: Trajectory,
}

/// Independent random streams of one seed, so that changing one part (say, the scene)
/// leaves the others as they were.
fn stream(seed: u64, part: u64) -> ChaCha8Rng {
    let mut rng = seeded(seed);
    rng.set_stream(part);
    rng
}

/// Bounds of the path with a margin, m: of the path itself, not of one drive along it, so
/// two drives of the same kind map the same area (the sway is far inside the margin).
fn bounds(kind: PathKind, margin_m: f64) -> [f64; 4] {
    let path = Path::new(kind);
    let mut b = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    let steps = (path.length_m() * 100.0) as usize;
    for k in 0..=steps {
        let (x, y, _) = path.at(k as f64 / 100.0);
        b = [b[0].min(x), b[1].max(x), b[2].min(y), b[3].max(y)];
    }
    [
        b[0] - margin_m,
        b[1] + margin_m,
        b[2] - margin_m,
        b[3] + margin_m,
    ]
}

/// The trigger times: periodic, or when the measured wheel distance has moved on by the
/// spacing (the board counts encoder edges either way).
fn trigger_times(trigger: Trigger, duration_s: f64, odometry: &[OdometryRecord]) -> Vec<f64> {
    match trigger {
        Trigger::Periodic { rate_hz } => {
            let n = (duration_s * rate_hz).floor() as usize;
            (0..=n).map(|k| k as f64 / rate_hz).collect()
        }
        Trigger::Distance { spacing_m } => {
            let mut last: Option<f64> = None;
            odometry
                .iter()
                .filter_map(|o| match last {
                    Some(l) if (o.distance_m - l).abs() < spacing_m => None,
                    _ => {
                        last = Some(o.distance_m);
                        Some(o.time_s)
                    }
                })
                .collect()
        }
    }
}

/// The rig's radar over a simulated world: asked for a trace at a trigger, it samples the
/// ground a latency later (drawn per trace) where the antenna truly is then. The same
/// trigger times give the same traces as the sequence's, draw for draw.
pub struct Radar<'w> {
    scene: &'w Scene,
    trajectory: &'w Trajectory,
    antenna: Antenna,
    latency_s: f64,
    conditions: Conditions,
    rng: ChaCha8Rng,
}

impl<'w> Radar<'w> {
    /// The radar of `config`'s sequence over `scene`, on `trajectory`, in `conditions`.
    pub fn new(
        config: &SequenceConfig,
        scene: &'w Scene,
        trajectory: &'w Trajectory,
        conditions: Conditions,
    ) -> Self {
        Self {
            scene,
            trajectory,
            antenna: config.antenna,
            latency_s: config.radar_latency_s,
            conditions,
            rng: stream(config.seed, 6),
        }
    }

    /// The trace for a trigger at `trigger_s`: when the radar sampled it, s, and its
    /// samples as the Noggin sends them.
    pub fn trace(&mut self, trigger_s: f64) -> (f64, Vec<i16>) {
        // The latency varies a little from trace to trace.
        let sampled = trigger_s + self.latency_s * self.rng.random_range(0.8..1.2);
        let s = self.trajectory.state(sampled);
        let pose = AntennaPose {
            x_m: s.position_m.x,
            y_m: s.position_m.y,
            heading_rad: s.rot.matrix()[(1, 0)].atan2(s.rot.matrix()[(0, 0)]),
        };
        let trace = self
            .antenna
            .trace(self.scene, pose, sampled, &self.conditions, &mut self.rng);
        (sampled, to_noggin_raw(&trace))
    }
}

impl Simulated {
    /// The sequence's radar, for asking it for traces at other times (a board's triggers).
    pub fn radar(&self) -> Radar<'_> {
        Radar::new(
            &self.metadata.config,
            &self.scene,
            &self.trajectory,
            self.metadata.conditions,
        )
    }
}

/// Simulates one sequence.
pub fn simulate(config: &SequenceConfig) -> Simulated {
    let trajectory = Trajectory::new(config.path, &mut stream(config.seed, 0));
    let bounds_m = bounds(config.path, config.margin_m);
    let scene = config.environment.scene(
        bounds_m,
        &mut stream(config.scene_seed.unwrap_or(config.seed), 1),
    );
    let conditions = Conditions::draw(&mut stream(config.seed, 2));
    let odometry = config
        .encoder
        .measure(&trajectory, &mut stream(config.seed, 3));
    let imu = config.imu.measure(&trajectory, &mut stream(config.seed, 4));
    let ground_truth = config
        .total_station
        .measure(&trajectory, &mut stream(config.seed, 5));
    let mut radar = Radar::new(config, &scene, &trajectory, conditions);
    let gpr: Vec<GprRecord> = trigger_times(config.trigger, trajectory.duration_s(), &odometry)
        .into_iter()
        .map(|t| GprRecord {
            time_s: t,
            amplitudes: radar.trace(t).1.into_iter().map(f64::from).collect(),
        })
        .collect();
    let metadata = Metadata {
        generator: format!("groundenc-sim {}", env!("CARGO_PKG_VERSION")),
        config: config.clone(),
        conditions,
        scene_bounds_m: bounds_m,
        scene: SceneSummary::of(&scene),
        radar: groundenc_dataset::RadarSettings {
            sample_interval_ns: config.antenna.dt_ns,
            frequency_mhz: config.antenna.centre_mhz,
            tx_rx_offset_m: config.antenna.offset_m,
        },
        duration_s: trajectory.duration_s(),
        traces: gpr.len(),
    };
    Simulated {
        sequence: Sequence {
            gpr,
            imu,
            odometry,
            ground_truth,
        },
        metadata,
        scene,
        trajectory,
    }
}

impl Simulated {
    /// Writes the sequence folder: the four CSV files and `metadata.json`.
    pub fn write(&self, dir: &std::path::Path) -> Result<(), DatasetError> {
        self.sequence.write(dir)?;
        let json = serde_json::to_string_pretty(&self.metadata)
            .expect("metadata is plain numbers and names");
        let path = dir.join(groundenc_dataset::METADATA_FILE);
        std::fs::write(&path, json + "\n").map_err(|e| DatasetError::Io {
            path,
            message: e.to_string(),
        })
    }
}

/// One sequence of the benchmark suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SuiteEntry {
    /// Its folder's name.
    pub name: &'static str,
    /// The site.
    pub environment: Environment,
    /// The path.
    pub path: PathKind,
    /// The seed.
    pub seed: u64,
}

/// The benchmark suite: 15 sequences as the paper's (7 garage, 5 basement, 3 factory),
/// with fixed seeds; loops and turns are commonest in the garage, as there.
pub const SUITE: [SuiteEntry; 15] = {
    use Environment::*;
    use PathKind::*;
    const fn e(
        name: &'static str,
        environment: Environment,
        path: PathKind,
        seed: u64,
    ) -> SuiteEntry {
        SuiteEntry {
            name,
            environment,
            path,
            seed,
        }
    }
    [
        e("garage-01-loop", Garage, Loop, 101),
        e("garage-02-l-shape", Garage, LShape, 102),
        e("garage-03-loop", Garage, Loop, 103),
        e("garage-04-forward-back", Garage, ForwardBack, 104),
        e("garage-05-l-shape", Garage, LShape, 105),
        e("garage-06-lawnmower", Garage, Lawnmower, 106),
        e("garage-07-loop", Garage, Loop, 107),
        e("basement-01-forward-back", Basement, ForwardBack, 201),
        e("basement-02-l-shape", Basement, LShape, 202),
        e("basement-03-forward-back", Basement, ForwardBack, 203),
        e("basement-04-loop", Basement, Loop, 204),
        e("basement-05-lawnmower", Basement, Lawnmower, 205),
        e("factory-01-forward-back", Factory, ForwardBack, 301),
        e("factory-02-l-shape", Factory, LShape, 302),
        e("factory-03-loop", Factory, Loop, 303),
    ]
};

impl SuiteEntry {
    /// Its configuration: the rig's defaults.
    pub fn config(&self) -> SequenceConfig {
        SequenceConfig::new(self.environment, self.path, self.seed)
    }
}

/// The localizer's validation set: every site and path, three seeds of each (`7EPK`: site
/// E and path P by their place in `ALL`, from 1, and the K-th seed), over ground that no
/// model trained on and apart from the model's splits and the demo. The localizer's own
/// choices (how a closure enters the graph) are made on it.
pub fn localizer_validation() -> Vec<(String, SequenceConfig)> {
    every_site_and_path(7000, 3)
}

/// More of the localizer's validation ground where a search window is widest: 24 garage
/// loops (seeds 7351–7374), whose drift over the loop leaves several rebar spacings in the
/// window of the first revisits.
pub fn localizer_garage_loops() -> Vec<(String, SequenceConfig)> {
    (7351..=7374)
        .map(|seed| named(Environment::Garage, PathKind::Loop, seed))
        .collect()
}

/// More of the localizer's validation ground where neighbouring passes look alike: 60
/// garage lawnmowers (seeds 7401–7460), four passes 1 m apart over a regular mat that
/// never revisit their ground, so every closure accepted on them is a false match.
pub fn localizer_lawnmowers() -> Vec<(String, SequenceConfig)> {
    (7401..=7460)
        .map(|seed| named(Environment::Garage, PathKind::Lawnmower, seed))
        .collect()
}

/// The localizer's test set: every site and path on one seed (`6EP1`) and four more garage
/// loops (6312–6315), new ground that no choice of the localizer's or the model's looked
/// at, made after the model's test split had informed the localizer's windowed gate three
/// times. Reported on once per change.
pub fn localizer_test() -> Vec<(String, SequenceConfig)> {
    let mut sequences = every_site_and_path(6000, 1);
    sequences.extend((6312..=6315).map(|seed| named(Environment::Garage, PathKind::Loop, seed)));
    sequences
}

/// Every site and path, `seeds` seeds of each (`base + 100 E + 10 P + K`).
fn every_site_and_path(base: u64, seeds: u64) -> Vec<(String, SequenceConfig)> {
    let mut sequences = Vec::new();
    for (e, environment) in (1..).zip(Environment::ALL) {
        for (p, path) in (1..).zip(PathKind::ALL) {
            for k in 1..=seeds {
                sequences.push(named(environment, path, base + 100 * e + 10 * p + k));
            }
        }
    }
    sequences
}

/// A sequence named by its site, path and seed, with the rig's defaults.
fn named(environment: Environment, path: PathKind, seed: u64) -> (String, SequenceConfig) {
    let name = format!("{}-{}-{seed}", environment.name(), path.name());
    (name, SequenceConfig::new(environment, path, seed))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_localizer_validation_set_is_every_site_and_path_on_seeds_of_its_own() {
        let set = localizer_validation();
        assert_eq!(set.len(), 3 * 4 * 3);
        let mut seeds: Vec<u64> = set.iter().map(|(_, c)| c.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), set.len());
        assert!(seeds.iter().all(|s| (7111..=7343).contains(s)));
        assert!(SUITE.iter().all(|e| !seeds.contains(&e.seed)));
        assert_eq!(set[0].0, "basement-loop-7111");
    }

    #[test]
    fn the_localizer_lawnmowers_are_garage_lawnmowers_on_seeds_of_their_own() {
        let set = localizer_lawnmowers();
        assert_eq!(set.len(), 60);
        assert_eq!(set[0].0, "garage-lawnmower-7401");
        assert!(set
            .iter()
            .all(|(_, c)| c.environment == Environment::Garage && c.path == PathKind::Lawnmower));
        let others: Vec<u64> = localizer_validation()
            .iter()
            .chain(&localizer_garage_loops())
            .chain(&localizer_test())
            .map(|(_, c)| c.seed)
            .chain(SUITE.iter().map(|e| e.seed))
            .collect();
        let mut seeds: Vec<u64> = set.iter().map(|(_, c)| c.seed).collect();
        seeds.dedup();
        assert_eq!(seeds.len(), 60);
        assert!(seeds.iter().all(|s| !others.contains(s)));
    }

    #[test]
    fn the_localizer_test_set_shares_no_seed_with_any_other() {
        let test = localizer_test();
        assert_eq!(test.len(), 3 * 4 + 4);
        let mut seeds: Vec<u64> = test.iter().map(|(_, c)| c.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), test.len());
        let others: Vec<u64> = localizer_validation()
            .iter()
            .chain(&localizer_garage_loops())
            .map(|(_, c)| c.seed)
            .chain(SUITE.iter().map(|e| e.seed))
            .collect();
        assert!(seeds
            .iter()
            .all(|s| (6111..=6341).contains(s) && !others.contains(s)));
        let garage_loops = test.iter().filter(|(n, _)| n.starts_with("garage-loop-"));
        assert_eq!(garage_loops.count(), 5);
    }

    #[test]
    fn distance_triggering_follows_the_wheel_both_ways() {
        let odometry: Vec<_> = [0.0, 0.004, 0.011, 0.019, 0.03, 0.021, 0.009]
            .iter()
            .enumerate()
            .map(|(i, &d)| OdometryRecord {
                time_s: i as f64,
                distance_m: d,
            })
            .collect();
        let times = trigger_times(Trigger::Distance { spacing_m: 0.01 }, 6.0, &odometry);
        assert_eq!(times, [0.0, 2.0, 4.0, 6.0]);
        let periodic = trigger_times(Trigger::Periodic { rate_hz: 2.0 }, 1.2, &[]);
        assert_eq!(periodic, [0.0, 0.5, 1.0]);
    }

    #[test]
    fn the_suite_is_the_papers_mix() {
        let count = |env| SUITE.iter().filter(|e| e.environment == env).count();
        assert_eq!(
            (
                count(Environment::Garage),
                count(Environment::Basement),
                count(Environment::Factory)
            ),
            (7, 5, 3)
        );
        let mut names: Vec<_> = SUITE.iter().map(|e| e.name).collect();
        names.dedup();
        assert_eq!(names.len(), 15);
    }
}
