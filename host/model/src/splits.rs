//! Which sequences a model learns from, is chosen on, is calibrated on and is judged on:
//! `splits.toml`, as data. Training is every suite sequence not held out; validation takes
//! every choice; the calibration split (new ground, never learned from) fits the model's
//! sigma; the test split (new ground, new seeds, and passes over the same ground on another
//! day) is only ever reported on.

use std::sync::LazyLock;

use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::{SequenceConfig, SUITE};
use groundenc_sim::trajectory::PathKind;
use serde::Deserialize;

use crate::dataset::NamedSequence;

/// The splits file as shipped.
const SHIPPED: &str = include_str!("../splits.toml");

/// One side of the splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Learned from.
    Training,
    /// Chosen on.
    Validation,
    /// The sigma is fitted on it, after training.
    Calibration,
    /// Reported on only.
    Test,
}

impl std::fmt::Display for Split {
    /// Its name as `splits.toml` and the reports spell it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Split::Training => "training",
            Split::Validation => "validation",
            Split::Calibration => "calibration",
            Split::Test => "test",
        })
    }
}

/// A simulated sequence of the calibration or the test split.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulatedSequence {
    /// Its name.
    pub name: String,
    /// The site (`garage`, `basement`, `factory`).
    pub environment: String,
    /// The path (`loop`, `forward-back`, `l-shape`, `lawnmower`).
    pub path: String,
    /// The seed of the drive.
    pub seed: u64,
    /// The seed of the ground, when it is another sequence's of the same split (another
    /// day over it).
    pub scene_seed: Option<u64>,
}

/// The splits.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    /// The suite's sequences held out for the choices.
    pub validation: Vec<String>,
    /// Validation ground driven again on another day.
    #[serde(default)]
    pub validation_days: Vec<SimulatedSequence>,
    /// The sequences the sigma is fitted on.
    pub calibration: Vec<SimulatedSequence>,
    /// The test sequences.
    pub test: Vec<SimulatedSequence>,
}

/// Why a splits file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SplitsError {
    /// It is not valid TOML of the splits' shape.
    #[error("splits: {0}")]
    Parse(#[from] toml::de::Error),
    /// A sequence it names is not what it says.
    #[error("splits: {0}")]
    Invalid(String),
}

impl Splits {
    /// Parses and checks a splits file: validation names suite sequences; the simulated
    /// ones (validation days, calibration, test) name known sites and paths, are new (no
    /// suite seed, no name or seed twice) and drive again only over their own split's
    /// ground, at its site and on its path (the scene's bounds follow the path).
    pub fn parse(text: &str) -> Result<Self, SplitsError> {
        let splits: Splits = toml::from_str(text)?;
        for name in &splits.validation {
            if !SUITE.iter().any(|e| e.name == name) {
                return Err(SplitsError::Invalid(format!("{name} is no suite sequence")));
            }
        }
        let validation_grounds: Vec<(&str, &str, u64)> = SUITE
            .iter()
            .filter(|e| splits.validation.iter().any(|v| v == e.name))
            .map(|e| (e.environment.name(), e.path.name(), e.seed))
            .collect();
        fn grounds_of(list: &[SimulatedSequence]) -> Vec<(&str, &str, u64)> {
            list.iter()
                .map(|o| (o.environment.as_str(), o.path.as_str(), o.seed))
                .collect()
        }
        // Each list, the grounds its scene seeds may name, and whether it must name one.
        let lists = [
            (&splits.validation_days, validation_grounds, true),
            (&splits.calibration, grounds_of(&splits.calibration), false),
            (&splits.test, grounds_of(&splits.test), false),
        ];
        for (k, (own, grounds, another_day)) in lists.iter().enumerate() {
            for t in own.iter() {
                t.config()?;
                let bad = |why: String| Err(SplitsError::Invalid(format!("{}: {why}", t.name)));
                if SUITE.iter().any(|e| e.seed == t.seed || e.name == t.name) {
                    return bad("is a suite sequence's name or seed".into());
                }
                let same = |o: &&SimulatedSequence| o.name == t.name || o.seed == t.seed;
                if own.iter().filter(same).count() > 1 {
                    return bad("is named twice, or its seed is".into());
                }
                let elsewhere = lists.iter().enumerate().filter(|&(j, _)| j != k);
                if elsewhere
                    .flat_map(|(_, (l, _, _))| l.iter())
                    .any(|o| same(&o))
                {
                    return bad("is in two splits".into());
                }
                if *another_day && t.scene_seed.is_none() {
                    return bad(
                        "is another day over validation ground: it needs a scene seed".into(),
                    );
                }
                if let Some(ground) = t.scene_seed {
                    let here = (t.environment.as_str(), t.path.as_str(), ground);
                    if !grounds.contains(&here) {
                        return bad(format!(
                            "scene seed {ground} is no seed of its split at its site and path"
                        ));
                    }
                }
            }
        }
        Ok(splits)
    }

    /// Which split a sequence of this name is in: validation, calibration and test by the
    /// file, every other (the suite's training sequences) training.
    pub fn of(&self, name: &str) -> Split {
        let named = |list: &[SimulatedSequence]| list.iter().any(|t| t.name == name);
        if self.validation.iter().any(|v| v == name) || named(&self.validation_days) {
            Split::Validation
        } else if named(&self.calibration) {
            Split::Calibration
        } else if named(&self.test) {
            Split::Test
        } else {
            Split::Training
        }
    }

    /// Whether the sequence of this name is one of `split`'s: as [`Splits::of`] says, but a
    /// training sequence must be the suite's (a sequence the file does not name and the
    /// suite does not hold, simulated with another seed say, was never learned from).
    pub fn holds(&self, name: &str, split: Split) -> bool {
        self.of(name) == split && (split != Split::Training || SUITE.iter().any(|e| e.name == name))
    }
}

impl SimulatedSequence {
    /// What simulates it.
    pub fn config(&self) -> Result<SequenceConfig, SplitsError> {
        let bad = |what: &str| SplitsError::Invalid(format!("{}: unknown {what}", self.name));
        let environment = Environment::from_name(&self.environment).ok_or_else(|| bad("site"))?;
        let path = PathKind::from_name(&self.path).ok_or_else(|| bad("path"))?;
        Ok(SequenceConfig {
            scene_seed: self.scene_seed,
            ..SequenceConfig::new(environment, path, self.seed)
        })
    }
}

/// The shipped splits (`host/model/splits.toml`, checked by this crate's tests).
pub fn splits() -> &'static Splits {
    static SPLITS: LazyLock<Splits> = LazyLock::new(|| {
        Splits::parse(SHIPPED).expect("host/model/splits.toml is checked by a test")
    });
    &SPLITS
}

/// The suite, simulated in memory: the same sequences as `groundenc simulate suite` writes.
pub fn suite() -> Vec<NamedSequence> {
    SUITE
        .iter()
        .map(|entry| NamedSequence::simulated(entry.name, &entry.config()))
        .collect()
}

/// The simulated sequences of a split, in memory: the validation days, the calibration or
/// the test split (none for training, which is the suite's).
pub fn simulated(split: Split) -> Vec<NamedSequence> {
    let list = match split {
        Split::Validation => &splits().validation_days,
        Split::Calibration => &splits().calibration,
        Split::Test => &splits().test,
        Split::Training => return Vec::new(),
    };
    list.iter()
        .map(|t| {
            let config = t.config().expect("checked when parsed");
            NamedSequence::simulated(&t.name, &config)
        })
        .collect()
}

/// Seeds of extra drives are their suite sequence's plus a multiple of this, above every
/// held-out seed.
pub const EXTRA_DRIVE_SEED_STEP: u64 = 100_000;

/// `count` extra drives per training sequence of the suite, each over new ground (the same
/// site kind and path, another seed): more ground to learn from, none of it shared with the
/// other splits.
pub fn extra_drives(count: usize) -> Vec<NamedSequence> {
    SUITE
        .iter()
        .filter(|e| splits().of(e.name) == Split::Training)
        .flat_map(|e| (1..=count as u64).map(move |k| (e, k)))
        .map(|(e, k)| {
            let seed = e.seed + EXTRA_DRIVE_SEED_STEP * k;
            let config = SequenceConfig::new(e.environment, e.path, seed);
            NamedSequence::simulated(&format!("{}-extra-{k}", e.name), &config)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_splits_parse_and_name_new_ground() {
        let s = Splits::parse(SHIPPED).unwrap();
        assert_eq!(s.validation.len(), 5);
        assert_eq!(s.validation_days.len(), 3);
        assert_eq!(s.calibration.len(), 6);
        assert_eq!(s.test.len(), 9);
        for env in ["garage", "basement", "factory"] {
            assert!(
                s.test.iter().filter(|t| t.environment == env).count() >= 3,
                "{env}"
            );
        }
        for env in ["garage", "basement", "factory"] {
            let calibrating = s.calibration.iter().filter(|t| t.environment == env);
            assert_eq!(calibrating.count(), 2, "{env}");
        }
        // No extra training drive is held out.
        for t in s
            .test
            .iter()
            .chain(&s.calibration)
            .chain(&s.validation_days)
        {
            assert!(t.seed < EXTRA_DRIVE_SEED_STEP, "{}", t.name);
        }
        assert_eq!(s.of("garage-07-loop"), Split::Validation);
        assert_eq!(s.of("garage-loop-9701-over-07"), Split::Validation);
        assert_eq!(s.of("garage-loop-9401"), Split::Calibration);
        assert_eq!(s.of("factory-l-shape-9302"), Split::Test);
        assert_eq!(s.of("garage-01-loop"), Split::Training);
        assert!(s.holds("garage-01-loop", Split::Training));
        assert!(s.holds("garage-07-loop", Split::Validation));
        assert!(!s.holds("garage-07-loop", Split::Training));
        assert!(!s.holds("garage-loop-4242", Split::Training));
    }

    #[test]
    fn a_bad_splits_file_is_refused_by_name() {
        let err = |text: &str| Splits::parse(text).unwrap_err().to_string();
        let empty = "calibration = []\ntest = []";
        assert!(err(&format!("validation = [\"nowhere\"]\n{empty}"))
            .contains("nowhere is no suite sequence"));
        let sequence = |split: &str, name: &str, env: &str, seed: &str| {
            format!("[[{split}]]\nname = \"{name}\"\nenvironment = \"{env}\"\npath = \"loop\"\n{seed}\n")
        };
        let only = |split: &str, name: &str, env: &str, seed: &str| {
            let other = if split == "test" {
                "calibration"
            } else {
                "test"
            };
            format!(
                "validation = []\n{other} = []\n{}",
                sequence(split, name, env, seed)
            )
        };
        assert!(err(&only("test", "x", "moon", "seed = 1")).contains("x: unknown site"));
        assert!(err(&format!("validation = []\n{empty}\nextra = 1")).contains("extra"));
        // A file of these entries, after an empty validation split.
        let file = |entries: &[String]| format!("validation = []\n{}", entries.concat());
        let no_calibration = || "calibration = []\n".to_string();
        // One ground in two splits: the same seed, or a scene seed of the other split.
        let both = file(&[
            sequence("calibration", "a", "garage", "seed = 1"),
            sequence("test", "b", "garage", "seed = 1"),
        ]);
        assert!(err(&both).contains("a: is in two splits"));
        let across = file(&[
            sequence("calibration", "a", "garage", "seed = 1"),
            sequence("test", "b", "garage", "seed = 2\nscene_seed = 1"),
        ]);
        assert!(err(&across).contains("b: scene seed 1 is no seed of its split"));
        let other_site = file(&[
            no_calibration(),
            sequence("test", "a", "garage", "seed = 1"),
            sequence("test", "b", "factory", "seed = 2\nscene_seed = 1"),
        ]);
        assert!(err(&other_site).contains("b: scene seed 1 is no seed of its split at its site"));
        // Another day over a validation sequence: on its site and path only.
        let over_validation = |path: &str| {
            let day = sequence(
                "validation_days",
                "d",
                "garage",
                "seed = 3\nscene_seed = 107",
            );
            format!(
                "validation = [\"garage-07-loop\"]\n{}test = []\n{}",
                no_calibration(),
                day.replace("\"loop\"", &format!("\"{path}\""))
            )
        };
        assert!(Splits::parse(&over_validation("loop")).is_ok());
        let new_ground = over_validation("loop").replace("scene_seed = 107\n", "");
        assert!(err(&new_ground).contains("d: is another day over validation ground"));
        assert!(err(&over_validation("l-shape")).contains("d: scene seed 107 is no seed"));
        let twice = file(&[
            no_calibration(),
            sequence("test", "a", "garage", "seed = 1"),
            sequence("test", "a", "garage", "seed = 2"),
        ]);
        assert!(err(&twice).contains("a: is named twice"));
        let suite_name = only("calibration", "garage-01-loop", "garage", "seed = 1");
        assert!(err(&suite_name).contains("garage-01-loop: is a suite sequence's name or seed"));
    }
}
