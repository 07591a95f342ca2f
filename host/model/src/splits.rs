//! Which sequences a model learns from, is chosen on, and is judged on: `splits.toml`, as
//! data. Training is every suite sequence not held out; validation takes every choice;
//! the test split (new ground, new seeds, and passes over the same ground on another day)
//! is only ever reported on.

use std::sync::LazyLock;

use groundenc_dataset::RadarSettings;
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::{simulate, SequenceConfig, SUITE};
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
    /// Reported on only.
    Test,
}

/// A simulated test sequence.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestSequence {
    /// Its name.
    pub name: String,
    /// The site (`garage`, `basement`, `factory`).
    pub environment: String,
    /// The path (`loop`, `forward-back`, `l-shape`, `lawnmower`).
    pub path: String,
    /// The seed of the drive.
    pub seed: u64,
    /// The seed of the ground, when it is another sequence's (another day over it).
    pub scene_seed: Option<u64>,
}

/// The splits.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    /// The suite's sequences held out for the choices.
    pub validation: Vec<String>,
    /// The test sequences.
    pub test: Vec<TestSequence>,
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
    /// Parses and checks a splits file: validation names suite sequences, test sequences
    /// name known sites and paths and are new (not suite seeds).
    pub fn parse(text: &str) -> Result<Self, SplitsError> {
        let splits: Splits = toml::from_str(text)?;
        for name in &splits.validation {
            if !SUITE.iter().any(|e| e.name == name) {
                return Err(SplitsError::Invalid(format!("{name} is no suite sequence")));
            }
        }
        for t in &splits.test {
            t.config()?;
            if SUITE.iter().any(|e| e.seed == t.seed) {
                return Err(SplitsError::Invalid(format!(
                    "{}: seed {} is a suite seed",
                    t.name, t.seed
                )));
            }
        }
        Ok(splits)
    }

    /// Which split a sequence of this name is in: validation and test by the file, every
    /// other (the suite's training sequences) training.
    pub fn of(&self, name: &str) -> Split {
        if self.validation.iter().any(|v| v == name) {
            Split::Validation
        } else if self.test.iter().any(|t| t.name == name) {
            Split::Test
        } else {
            Split::Training
        }
    }
}

impl TestSequence {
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
        .map(|entry| named(entry.name, entry.environment.name(), &entry.config()))
        .collect()
}

/// The test split, simulated in memory.
pub fn test_sequences() -> Vec<NamedSequence> {
    splits()
        .test
        .iter()
        .map(|t| {
            let config = t.config().expect("checked when parsed");
            named(&t.name, &t.environment, &config)
        })
        .collect()
}

fn named(name: &str, environment: &str, config: &SequenceConfig) -> NamedSequence {
    NamedSequence {
        name: name.to_owned(),
        environment: environment.to_owned(),
        sequence: simulate(config).sequence,
        radar: RadarSettings::NOGGIN_500,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_splits_parse_and_name_new_ground() {
        let s = Splits::parse(SHIPPED).unwrap();
        assert_eq!(s.validation.len(), 5);
        assert_eq!(s.test.len(), 9);
        for env in ["garage", "basement", "factory"] {
            assert!(
                s.test.iter().filter(|t| t.environment == env).count() >= 3,
                "{env}"
            );
        }
        // Cross-day passes drive over another test sequence's ground.
        for t in s.test.iter().filter(|t| t.scene_seed.is_some()) {
            assert!(
                s.test.iter().any(|o| Some(o.seed) == t.scene_seed),
                "{}",
                t.name
            );
        }
        assert_eq!(s.of("garage-07-loop"), Split::Validation);
        assert_eq!(s.of("factory-l-shape-9302"), Split::Test);
        assert_eq!(s.of("garage-01-loop"), Split::Training);
    }

    #[test]
    fn a_bad_splits_file_is_refused_by_name() {
        let err = |text| Splits::parse(text).unwrap_err().to_string();
        assert!(
            err("validation = [\"nowhere\"]\ntest = []").contains("nowhere is no suite sequence")
        );
        let bad_site = "validation = []\n[[test]]\nname = \"x\"\nenvironment = \"moon\"\npath = \"loop\"\nseed = 1";
        assert!(err(bad_site).contains("x: unknown site"));
        assert!(err("validation = []\ntest = []\nextra = 1").contains("extra"));
    }
}
