//! # groundenc-model: the GPR sensor model
//!
//! The paper's learned model and its baselines predict, from the radar data alone, how far
//! apart along track two submaps of the same ground were recorded. [`pairs`] cuts sequences
//! into submaps tied to the ground by the total station and pairs the revisits; the
//! [`engineered`] model is the paper's correlation baseline (Eq. 7–8); [`evaluation`] is
//! the paper's Table I over [`dataset`]'s training and validation pairs; [`fdtd`] cuts
//! revisits from an FDTD (gprMax) line, to judge the models on electromagnetics.
//!
//! The learned corr-feat model (`learned`: the networks; `model`: training, checkpoints,
//! prediction with its gates and sigma) is behind the default cargo feature `learned`,
//! which links libtorch through `tch`. With `default-features = false` the rest builds
//! without it.

pub mod dataset;
pub mod engineered;
pub mod evaluation;
pub mod fdtd;
#[cfg(feature = "learned")]
pub mod learned;
#[cfg(feature = "learned")]
pub mod model;
pub mod pairs;
pub mod splits;

#[cfg(all(test, feature = "learned"))]
mod tests {
    #[test]
    fn libtorch_links_and_computes() {
        let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        assert_eq!(f64::try_from(t.sum(tch::Kind::Float)).unwrap(), 6.0);
    }
}
