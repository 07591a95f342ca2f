//! The pairs a model is trained and judged on: every revisit and negative of a set of
//! sequences, split by sequence ([`crate::splits`]), so that no ground is shared.

use std::borrow::Cow;
use std::collections::BTreeMap;

use std::path::{Path, PathBuf};

use groundenc_dataset::{BadRows, DatasetError, RadarSettings, Sequence};
use groundenc_gpr::submap::SubmapConfig;
use groundenc_sim::sequence::{simulate, SequenceConfig, Simulated};

use crate::pairs::{
    ground_submaps, pairs, GroundSubmap, PairError, PairRules, SubmapImage, SubmapPair,
};
use crate::splits::{splits, Split};

/// How the model's submaps are cut: 2 m of travel on a 2 cm grid.
pub const SUBMAP: SubmapConfig = SubmapConfig {
    length_m: 2.0,
    resolution_m: 0.02,
    min_length_m: 1.6,
    max_gap_m: 0.1,
    max_angular_rate_radps: 0.5,
    saliency_pool_rows: 8,
};

/// Staggered sets of submaps per sequence (a new one every half metre of travel).
pub const STAGGER: usize = 4;

/// One recorded sequence and what it is.
pub struct NamedSequence {
    /// Its name (a suite entry's, or its folder's).
    pub name: String,
    /// The site's kind.
    pub environment: String,
    /// The recording.
    pub sequence: Sequence,
    /// The radar's timing.
    pub radar: RadarSettings,
    /// The ground it drives over: sequences of one ground share its scene and frame (the
    /// same floor on other days), and their passes pair across them.
    pub ground: String,
}

/// The name of a simulated ground: its site, path (the scene's bounds follow it) and seed.
fn ground_of(environment: &str, path: &str, scene_seed: u64) -> String {
    format!("{environment}-{path}-{scene_seed}")
}

impl NamedSequence {
    /// A sequence simulated in memory, under `name`.
    pub fn simulated(name: &str, config: &SequenceConfig) -> Self {
        Self::recorded(name, config, simulate(config).sequence)
    }

    /// The recording of a simulated world, under `name`.
    pub fn of_simulated(name: &str, world: &Simulated) -> Self {
        Self::recorded(name, &world.metadata.config, world.sequence.clone())
    }

    /// `sequence`, simulated by `config`, under `name`.
    fn recorded(name: &str, config: &SequenceConfig, sequence: Sequence) -> Self {
        let environment = config.environment.name();
        Self {
            name: name.to_owned(),
            environment: environment.to_owned(),
            sequence,
            radar: RadarSettings::NOGGIN_500,
            ground: ground_of(
                environment,
                config.path.name(),
                config.scene_seed.unwrap_or(config.seed),
            ),
        }
    }

    /// Reads a sequence folder: the site's kind and its ground from its `metadata.json`,
    /// else the first word of its name and the folder itself; the radar's timing from the
    /// metadata, else the rig's Noggin 500. A bad row is an error.
    pub fn read(dir: &Path) -> Result<Self, DatasetError> {
        Ok(Self::read_with(dir, BadRows::Refuse)?.0)
    }

    /// The same, doing `bad_rows` with rows it cannot take; returns the rows it skipped.
    pub fn read_with(
        dir: &Path,
        bad_rows: BadRows,
    ) -> Result<(Self, Vec<DatasetError>), DatasetError> {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (sequence, skipped) = Sequence::read_with(dir, bad_rows)?;
        let radar = RadarSettings::read(dir)?.unwrap_or(RadarSettings::NOGGIN_500);
        let config = std::fs::read_to_string(dir.join(groundenc_dataset::METADATA_FILE))
            .ok()
            .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
            .map(|v| v["config"].clone())
            .unwrap_or_default();
        let environment = config["environment"]
            .as_str()
            .unwrap_or_else(|| name.split('-').next().unwrap_or(&name))
            .to_owned();
        let scene_seed = config["scene_seed"].as_u64().or(config["seed"].as_u64());
        let ground = match (config["path"].as_str(), scene_seed) {
            (Some(path), Some(seed)) => ground_of(&environment, path, seed),
            _ => name.clone(),
        };
        let named = Self {
            name,
            environment,
            sequence,
            radar,
            ground,
        };
        Ok((named, skipped))
    }

    /// Every sequence folder in `dir` (a folder holding a GPR file), by name; empty when
    /// there is none. A bad row is an error.
    pub fn read_all(dir: &Path) -> Result<Vec<Self>, DatasetError> {
        Self::folders(dir)?.iter().map(|f| Self::read(f)).collect()
    }

    /// The sequence folders in `dir`, by name.
    pub fn folders(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
        let mut folders: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| DatasetError::Io {
                path: dir.to_path_buf(),
                message: e.to_string(),
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(groundenc_dataset::GPR_FILE).is_file())
            .collect();
        folders.sort();
        Ok(folders)
    }
}

/// The submaps of some sequences and every pair among them.
pub struct PairSet {
    /// The submaps.
    pub submaps: Vec<GroundSubmap>,
    /// The revisits and negatives, indexing `submaps`.
    pub pairs: Vec<SubmapPair>,
    /// Each sequence's split, by name.
    pub splits: BTreeMap<String, Split>,
}

impl PairSet {
    /// Cuts every sequence into submaps and pairs them, each sequence in the split the
    /// shipped splits give its name.
    pub fn mine(sequences: &[NamedSequence]) -> Result<Self, PairError> {
        let split: Vec<(Split, &NamedSequence)> = sequences
            .iter()
            .map(|s| (splits().of(&s.name), s))
            .collect();
        Self::mine_as(&split)
    }

    /// The same, each sequence in the split given with it (names must differ).
    pub fn mine_as(sequences: &[(Split, &NamedSequence)]) -> Result<Self, PairError> {
        let mut submaps = Vec::new();
        for (_, s) in sequences {
            submaps.extend(ground_submaps(s, &SUBMAP, STAGGER)?);
        }
        let splits = sequences
            .iter()
            .map(|(split, s)| (s.name.clone(), *split))
            .collect();
        Ok(Self::from_submaps(submaps, splits))
    }

    /// Pairs submaps already cut (each sequence's split named in `splits`).
    pub fn from_submaps(submaps: Vec<GroundSubmap>, splits: BTreeMap<String, Split>) -> Self {
        let pairs = pairs(&submaps, &PairRules::default());
        Self {
            submaps,
            pairs,
            splits,
        }
    }

    /// The split a submap's sequence is in.
    pub fn split_of(&self, submap: &GroundSubmap) -> Split {
        self.splits
            .get(&submap.sequence)
            .copied()
            .unwrap_or(Split::Training)
    }

    /// The pairs of one split (a pair's is its first submap's sequence's; the splits keep
    /// a ground within one split).
    pub fn split(&self, split: Split) -> impl Iterator<Item = &SubmapPair> {
        self.pairs
            .iter()
            .filter(move |p| self.split_of(&self.submaps[p.a]) == split)
    }

    /// A pair's images, B's in A's direction of travel.
    pub fn images(&self, pair: &SubmapPair) -> (&SubmapImage, Cow<'_, SubmapImage>) {
        let b = &self.submaps[pair.b].image;
        let b = if pair.reversed {
            Cow::Owned(b.reversed())
        } else {
            Cow::Borrowed(b)
        };
        (&self.submaps[pair.a].image, b)
    }

    /// The environment a pair was recorded in.
    pub fn environment(&self, pair: &SubmapPair) -> &str {
        &self.submaps[pair.a].environment
    }
}
