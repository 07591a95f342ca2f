//! The learned model end to end on a little of the simulated suite: training, the
//! checkpoint, resuming, predicting, and a bad checkpoint refused by name.

use groundenc_model::dataset::{NamedSequence, PairSet};
use groundenc_model::model::{Model, ModelError, Progress, TrainConfig};
use groundenc_model::splits::Split;
use groundenc_sim::sequence::SUITE;
use tch::Device;

/// One training loop, one validation loop and one calibration loop.
fn small_set() -> PairSet {
    let sequences: Vec<NamedSequence> = ["garage-01-loop", "garage-07-loop", "garage-03-loop"]
        .iter()
        .map(|name| {
            let entry = SUITE.iter().find(|e| e.name == *name).unwrap();
            NamedSequence::simulated(entry.name, &entry.config())
        })
        .collect();
    let splits = [Split::Training, Split::Validation, Split::Calibration];
    let named: Vec<(Split, &NamedSequence)> = splits.into_iter().zip(&sequences).collect();
    PairSet::mine_as(&named).unwrap()
}

fn quick() -> TrainConfig {
    TrainConfig {
        epochs: 1,
        correlation_epochs: 1,
        head_epochs: 200,
        ..TrainConfig::default()
    }
}

#[test]
fn a_trained_model_round_trips_through_its_checkpoint_and_resumes() {
    let set = small_set();
    assert!(
        set.split(Split::Validation).any(|p| p.overlap),
        "validation revisits"
    );
    let dir = std::env::temp_dir().join(format!("groundenc-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("m.safetensors");
    let mut model = Model::new(Device::Cpu, 3);
    let mut epochs = Vec::new();
    model
        .train(&set, &quick(), Some(&path), |p| {
            if let Progress::Epoch { done, loss, .. } = p {
                epochs.push((done, loss));
            }
        })
        .unwrap();
    // One epoch of each stage.
    assert_eq!(epochs.iter().map(|e| e.0).collect::<Vec<_>>(), vec![1, 2]);
    assert!(epochs.iter().all(|e| e.1.is_finite() && e.1 > 0.0));
    let pair = *set.split(Split::Validation).find(|p| p.overlap).unwrap();
    let predict = |m: &Model| {
        let (a, b) = set.images(&pair);
        let f = m.correlate(&m.features(a), &m.features(&b));
        m.predict(&f, [1.0, 1.0])
    };
    let before = predict(&model);
    // The sigma is fitted on the calibration loop, and never below the grid's quantisation.
    assert!(before.linear_m.is_finite());
    assert!(before.sigma_m >= groundenc_model::model::QUANTISATION_VARIANCE_M2.sqrt());
    assert!((0.0..=1.0).contains(&before.overlap));
    // The operating point keeps its precision on the calibration pairs it was fitted on:
    // of the salient ones it accepts, revisits registered within 5 cm.
    let cache = model.feature_cache(&set);
    let verdicts: Vec<bool> = set
        .split(Split::Calibration)
        .filter_map(|p| {
            let saliency = [set.submaps[p.a].saliency, set.submaps[p.b].saliency];
            let r = model.predict(&model.correlate_pair(&cache, p), saliency);
            r.accepted
                .then_some(p.overlap && (r.linear_m - p.shift_m).abs() <= 0.05)
        })
        .collect();
    let good = verdicts.iter().filter(|&&g| g).count();
    assert!(
        good as f64 >= quick().target_precision * verdicts.len() as f64,
        "{good} of {} accepted calibration pairs registered",
        verdicts.len()
    );
    assert_eq!(
        verdicts.is_empty(),
        model.calibration.min_overlap == groundenc_model::model::NONE_ACCEPTED,
        "an operating point accepts some pair"
    );
    // The checkpoint gives the same model.
    let loaded = Model::load(&path, Device::Cpu).unwrap();
    assert_eq!(loaded.calibration, model.calibration);
    assert_eq!(predict(&loaded), before);
    // Resuming goes on from the epochs done: one more of the second stage.
    let mut resumed = Model::load(&path, Device::Cpu).unwrap();
    let mut more = Vec::new();
    let config = TrainConfig {
        epochs: 2,
        ..quick()
    };
    resumed
        .train(&set, &config, None, |p| {
            if let Progress::Epoch { done, .. } = p {
                more.push(done);
            }
        })
        .unwrap();
    assert_eq!(more, vec![3]);
    // A file that is not a checkpoint is refused with its name.
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not a checkpoint").unwrap();
    let err = Model::load(&bad, Device::Cpu).err().unwrap();
    assert!(matches!(err, ModelError::Checkpoint { .. }));
    assert!(err.to_string().contains("bad.safetensors"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
