//! Revisits mined from simulated sequences, and the engineered model on them.

use groundenc_gpr::submap::SubmapConfig;
use groundenc_model::dataset::NamedSequence;
use groundenc_model::engineered::Engineered;
use groundenc_model::pairs::{ground_submaps, pairs, PairRules};
use groundenc_sim::sequence::SUITE;

#[test]
fn a_loop_driven_twice_gives_revisits_that_the_correlation_finds() {
    let entry = SUITE.iter().find(|e| e.name == "garage-01-loop").unwrap();
    let named = NamedSequence::simulated(entry.name, &entry.config());
    let config = SubmapConfig {
        length_m: 2.0,
        resolution_m: 0.02,
        min_length_m: 1.6,
        ..SubmapConfig::default()
    };
    let submaps = ground_submaps(&named, &config, 4).unwrap();
    assert!(submaps.len() >= 8, "{} submaps", submaps.len());
    let found = pairs(&submaps, &PairRules::default());
    let revisits: Vec<_> = found.iter().filter(|p| p.overlap).collect();
    let negatives = found.len() - revisits.len();
    assert!(revisits.len() >= 3, "{} revisits", revisits.len());
    assert!(negatives > revisits.len());
    for p in &revisits {
        assert!(p.shift_m.abs() <= 1.0 && p.lateral_m < 0.05, "{p:?}");
    }
    let model = Engineered::default();
    let errors: Vec<f64> = revisits
        .iter()
        .map(|p| {
            let (a, b) = (&submaps[p.a], &submaps[p.b]);
            let image_b = if p.reversed {
                b.image.reversed()
            } else {
                b.image.clone()
            };
            let r = model.register(&a.image, &image_b, a.resolution_m).unwrap();
            (r.shift_m - p.shift_m).abs()
        })
        .collect();
    let median = {
        let mut e = errors.clone();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    };
    assert!(median < 0.1, "median error {median} m: {errors:?}");
}
