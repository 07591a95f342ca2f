//! The trained sensor model: the autoencoder, the heads and the numbers fitted beside them,
//! saved together in one safetensors checkpoint; training, resumable; and prediction.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::dataset::{PairSet, SUBMAP};
use crate::learned::{
    correlation_loss, fit, input, warped_input, Autoencoder, CorrelationFeatures, Heads, Warp,
    FEATURES, OVERLAP_INPUTS,
};
use crate::pairs::{SubmapImage, SubmapPair};
use crate::splits::Split;

/// Why a model could not be trained, saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// libtorch refused something.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A checkpoint lacks a tensor or has one of the wrong shape.
    #[error("checkpoint {path}: {what}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong.
        what: String,
    },
    /// There is nothing to train on.
    #[error("no training data: {0}")]
    NoData(&'static str),
}

/// How close to the truth a revisit must be registered to count as registered, m: its
/// maps' median for the overlap classifier's training labels, its linear head's shift for
/// the operating point.
const REGISTERED_M: f64 = 0.05;

/// Numbers fitted beside the networks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// The zeroth model: the mean shift of the training revisits, m.
    pub zeroth_shift_m: f64,
    /// The saliency gate: submaps less salient than this are not registered.
    pub min_saliency: f64,
    /// The overlap classifier's operating point: pairs it gives less are not registered.
    pub min_overlap: f64,
    /// Predicted variance `c0 + c1 · spread²` (m², spread in m).
    pub variance: [f64; 2],
    /// Epochs done, of both stages (for resuming).
    pub epochs_done: usize,
}

/// How to train.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainConfig {
    /// Seed of every random choice (weights, shuffling, crops, warps).
    pub seed: u64,
    /// Autoencoder epochs (L1 reconstruction).
    pub epochs: usize,
    /// Then epochs of the encoder alone on the training revisits, teaching every feature
    /// map's cost curve to peak at the true shift. Without augmentation it learns the
    /// training ground by heart (docs/model.md, *Augmentation*).
    pub correlation_epochs: usize,
    /// Scale of the cost curves into logits in that stage.
    pub sharpness: f64,
    /// Images per autoencoder batch.
    pub batch: usize,
    /// Columns of each training crop.
    pub crop_columns: i64,
    /// Autoencoder learning rate.
    pub learning_rate: f64,
    /// Full-batch epochs of each head.
    pub head_epochs: usize,
    /// Huber loss threshold of the heads, m.
    pub huber_delta_m: f64,
    /// Weight of the nonlinear head's squared weights in its loss.
    pub head_weight_decay: f64,
    /// Standard deviation of the white noise added to the autoencoder's z-scored inputs,
    /// which it learns to reconstruct clean (a denoising autoencoder; 0: none).
    pub input_noise: f64,
    /// Random warps of every training view, drawn anew each epoch.
    pub augmentation: Augmentation,
    /// The share of the calibration pairs the gates accept that must be revisits
    /// registered within 5 cm: the overlap classifier's operating point.
    pub target_precision: f64,
}

/// How far the training views' warps ([`Warp`]) reach: each is drawn uniformly within
/// ± these of none, independently for each view and epoch (A and B of a revisit apart).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Augmentation {
    /// Time zero, ns.
    pub time_zero_ns: f64,
    /// Relative stretch of the time axis.
    pub stretch: f64,
    /// Gain tilt over the window, natural log.
    pub gain_tilt: f64,
}

impl Augmentation {
    /// No warp.
    pub const NONE: Self = Self {
        time_zero_ns: 0.0,
        stretch: 0.0,
        gain_tilt: 0.0,
    };
    /// About another day on site: the simulator's moisture (permittivity × 0.97–1.05, so
    /// echoes 1.5 % earlier to 2.5 % later; drawn ± 2.5 %), a time zero that moves up to half
    /// a Noggin sample interval (0.1 ns), and the depth gain's slope up to 0.3 of a log unit
    /// either way.
    pub const DAYS: Self = Self {
        time_zero_ns: 0.1,
        stretch: 0.025,
        gain_tilt: 0.3,
    };

    /// One view's warp (none, without drawing, when nothing reaches).
    fn draw(&self, rng: &mut ChaCha8Rng) -> Warp {
        if *self == Self::NONE {
            return Warp::NONE;
        }
        let mut within = |reach: f64| reach * rng.random_range(-1.0..=1.0);
        Warp {
            time_zero_ns: within(self.time_zero_ns),
            stretch: 1.0 + within(self.stretch),
            gain_tilt: within(self.gain_tilt),
        }
    }

    /// One image's network input through a warp of its own.
    fn view(&self, image: &SubmapImage, rng: &mut ChaCha8Rng) -> Tensor {
        warped_input(image, &self.draw(rng))
    }

    /// Every image's network input, each through its own warp.
    fn views<'a>(
        &self,
        images: impl IntoIterator<Item = &'a SubmapImage>,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Tensor> {
        images
            .into_iter()
            .map(|image| self.view(image, rng))
            .collect()
    }
}

/// The random source of one epoch's warps: its own seed, so that a resumed run draws what
/// the epoch drew the first time.
fn epoch_rng(seed: u64, epoch: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ ((epoch as u64) << 32))
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 7,
            epochs: 30,
            correlation_epochs: 10,
            sharpness: 20.0,
            batch: 16,
            crop_columns: 96,
            learning_rate: 2e-3,
            head_epochs: 3000,
            huber_delta_m: 0.05,
            head_weight_decay: 1e-3,
            input_noise: 0.0,
            augmentation: Augmentation::DAYS,
            target_precision: TARGET_PRECISION,
        }
    }
}

/// What training reports as it goes.
pub enum Progress {
    /// An epoch ended with this mean loss (L1 in the first stage, cross-entropy in the
    /// second).
    Epoch {
        /// Epochs done, of both stages.
        done: usize,
        /// Of.
        total: usize,
        /// Mean loss.
        loss: f64,
    },
    /// A later stage began.
    Stage(&'static str),
}

/// Feature maps per submap, as driven and reversed.
pub struct FeatureCache(Vec<[Vec<SubmapImage>; 2]>);

/// The learned model.
pub struct Model {
    device: Device,
    ae_vs: nn::VarStore,
    ae: Autoencoder,
    heads_vs: nn::VarStore,
    heads: Heads,
    /// The fitted numbers.
    pub calibration: Calibration,
}

/// One pair's prediction by the learned model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Linear head, m.
    pub linear_m: f64,
    /// Nonlinear head, m.
    pub nonlinear_m: f64,
    /// Probability that the pair shares ground.
    pub overlap: f64,
    /// Both submaps pass the saliency gate.
    pub salient: bool,
    /// The gates let it through: both submaps salient, and the overlap classifier at or
    /// above its operating point.
    pub accepted: bool,
    /// Standard deviation of the prediction, m (the GPR factor's noise).
    pub sigma_m: f64,
}

impl Prediction {
    /// Whether the gates let it through with the overlap classifier at `min_overlap`
    /// instead of the model's own operating point.
    pub fn accepted_at(&self, min_overlap: f64) -> bool {
        passes(self.salient, self.overlap, min_overlap)
    }
}

/// The gates: both submaps salient, and the overlap classifier at or above `min_overlap`.
fn passes(salient: bool, overlap: f64, min_overlap: f64) -> bool {
    salient && overlap >= min_overlap
}

/// An operating point above every probability (a sigmoid in f32 can round to 1).
pub const NONE_ACCEPTED: f64 = 2.0;

/// How many of the calibration pairs the gates accept must be registered right (revisits
/// whose linear shift is within 5 cm of the truth), by default: the operating point.
pub const TARGET_PRECISION: f64 = 0.98;

/// The lowest probability that keeps the pairs at or above it at least `precision` good:
/// the operating point accepting the most pairs (`(probability, good)`); `NONE_ACCEPTED`
/// if none does.
pub fn operating_point(scored: &[(f64, bool)], precision: f64) -> f64 {
    let mut sorted = scored.to_vec();
    sorted.sort_by(|x, y| y.0.total_cmp(&x.0));
    let mut good = 0usize;
    let mut threshold = NONE_ACCEPTED;
    for (i, &(p, ok)) in sorted.iter().enumerate() {
        good += usize::from(ok);
        let next_differs = sorted.get(i + 1).is_none_or(|n| n.0 < p);
        if next_differs && good as f64 >= precision * (i + 1) as f64 {
            threshold = p;
        }
    }
    threshold
}

impl Model {
    /// A new, untrained model on `device`, weights drawn from `seed`.
    pub fn new(device: Device, seed: u64) -> Self {
        tch::manual_seed(seed as i64);
        let ae_vs = nn::VarStore::new(device);
        let ae = Autoencoder::new(&ae_vs.root());
        let heads_vs = nn::VarStore::new(device);
        let heads = Heads::new(&heads_vs.root());
        Self {
            device,
            ae_vs,
            ae,
            heads_vs,
            heads,
            calibration: Calibration {
                zeroth_shift_m: 0.0,
                min_saliency: 0.0,
                min_overlap: 0.5,
                variance: [0.0, 1.0],
                epochs_done: 0,
            },
        }
    }

    /// The device it runs on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Parameters in the networks.
    pub fn parameters(&self) -> i64 {
        [&self.ae_vs, &self.heads_vs]
            .iter()
            .flat_map(|vs| vs.trainable_variables())
            .map(|t| t.numel() as i64)
            .sum()
    }

    /// Every tensor of the checkpoint, by name.
    fn tensors(&self) -> Vec<(String, Tensor)> {
        let c = &self.calibration;
        let mut out: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in [("ae", &self.ae_vs), ("heads", &self.heads_vs)] {
            for (name, t) in vs.variables() {
                out.push((format!("{prefix}.{name}"), t.to_device(Device::Cpu)));
            }
        }
        let meta = [
            c.zeroth_shift_m,
            c.min_saliency,
            c.min_overlap,
            c.variance[0],
            c.variance[1],
            c.epochs_done as f64,
        ];
        out.push(("meta.calibration".into(), Tensor::from_slice(&meta)));
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    /// Writes the checkpoint (safetensors).
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        Ok(Tensor::write_safetensors(&self.tensors(), path)?)
    }

    /// Reads a checkpoint into a new model on `device`.
    pub fn load(path: &Path, device: Device) -> Result<Self, ModelError> {
        let bad = |what: String| ModelError::Checkpoint {
            path: path.display().to_string(),
            what,
        };
        let stored: HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(|e| bad(e.to_string()))?
            .into_iter()
            .collect();
        let mut model = Self::new(device, 0);
        for (prefix, vs) in [("ae", &model.ae_vs), ("heads", &model.heads_vs)] {
            for (name, mut t) in vs.variables() {
                let key = format!("{prefix}.{name}");
                let src = stored
                    .get(&key)
                    .ok_or_else(|| bad(format!("no tensor {key}")))?;
                if src.size() != t.size() {
                    return Err(bad(format!(
                        "{key} is {:?}, the network needs {:?}",
                        src.size(),
                        t.size()
                    )));
                }
                tch::no_grad(|| t.copy_(src));
            }
        }
        let meta = stored
            .get("meta.calibration")
            .ok_or_else(|| bad("no tensor meta.calibration".into()))?;
        let meta =
            Vec::<f64>::try_from(meta.to_kind(Kind::Double)).map_err(|e| bad(e.to_string()))?;
        let [zeroth, saliency, min_overlap, c0, c1, epochs] = meta[..] else {
            return Err(bad(format!(
                "meta.calibration has {} numbers, not 6",
                meta.len()
            )));
        };
        if meta.iter().any(|v| !v.is_finite()) {
            return Err(bad("meta.calibration is not finite".into()));
        }
        model.calibration = Calibration {
            zeroth_shift_m: zeroth,
            min_saliency: saliency,
            min_overlap,
            variance: [c0, c1],
            epochs_done: epochs as usize,
        };
        Ok(model)
    }

    /// The feature maps of one submap image.
    pub fn features(&self, image: &SubmapImage) -> Vec<SubmapImage> {
        let x = input(image).unsqueeze(0).to_device(self.device);
        let f = tch::no_grad(|| self.ae.encode(&x, false));
        crate::learned::feature_maps(&f.get(0))
    }

    /// The feature maps of every submap of `set`, as driven and reversed (the network is
    /// not symmetric along track, so a reversed submap is encoded again).
    pub fn feature_cache(&self, set: &PairSet) -> FeatureCache {
        FeatureCache(
            set.submaps
                .iter()
                .map(|s| [self.features(&s.image), self.features(&s.image.reversed())])
                .collect(),
        )
    }

    /// The correlation features of a pair of `set`, from the cache of its feature maps.
    pub fn correlate_pair(&self, cache: &FeatureCache, pair: &SubmapPair) -> CorrelationFeatures {
        let b = &cache.0[pair.b][usize::from(pair.reversed)];
        self.correlate(&cache.0[pair.a][0], b)
    }

    /// The correlation features of a pair, from their feature maps.
    pub fn correlate(&self, a: &[SubmapImage], b: &[SubmapImage]) -> CorrelationFeatures {
        self.correlate_within(a, b, None)
    }

    /// The correlation features of a pair over the shifts in `window` (columns), when one
    /// is given: where a localizer's estimate says B can be.
    pub fn correlate_within(
        &self,
        a: &[SubmapImage],
        b: &[SubmapImage],
        window: Option<(isize, isize)>,
    ) -> CorrelationFeatures {
        CorrelationFeatures::new(a, b, SUBMAP.resolution_m, 0.5, window)
    }

    /// Predicts from a pair's correlation features and their submaps' saliency.
    pub fn predict(&self, features: &CorrelationFeatures, saliency: [f64; 2]) -> Prediction {
        let x = Tensor::from_slice(&features.shifts_m)
            .to_kind(Kind::Float)
            .view([1, FEATURES])
            .to_device(self.device);
        let o = Tensor::from_slice(&features.overlap_inputs())
            .view([1, OVERLAP_INPUTS])
            .to_device(self.device);
        let (linear, nonlinear, overlap) = tch::no_grad(|| {
            (
                x.apply(&self.heads.linear).double_value(&[0, 0]),
                self.heads.nonlinear(&x).double_value(&[0, 0]),
                o.apply(&self.heads.overlap).sigmoid().double_value(&[0, 0]),
            )
        });
        let [c0, c1] = self.calibration.variance;
        let spread = features.spread_m();
        let salient = saliency.iter().all(|&s| s >= self.calibration.min_saliency);
        Prediction {
            linear_m: linear,
            nonlinear_m: nonlinear,
            overlap,
            salient,
            accepted: passes(salient, overlap, self.calibration.min_overlap),
            sigma_m: (c0 + c1 * spread * spread).max(1e-6).sqrt(),
        }
    }

    /// One autoencoder epoch over `images` (random crops, shuffled); the mean L1 loss.
    fn epoch(&self, images: &[Tensor], config: &TrainConfig, opt: &mut nn::Optimizer) -> f64 {
        let n = images.len() as i64;
        let order = Tensor::randperm(n, (Kind::Int64, Device::Cpu));
        let order = Vec::<i64>::try_from(&order).expect("an index tensor");
        let (mut sum, mut batches) = (0.0, 0);
        for chunk in order.chunks(config.batch) {
            let crops: Vec<Tensor> = chunk
                .iter()
                .map(|&i| {
                    let x = &images[i as usize];
                    let columns = x.size()[2];
                    let width = config.crop_columns.min(columns);
                    let start = if columns > width {
                        Tensor::randint(columns - width + 1, [1], (Kind::Int64, Device::Cpu))
                            .int64_value(&[0])
                    } else {
                        0
                    };
                    x.narrow(2, start, width)
                })
                .collect();
            let width = crops.iter().map(|c| c.size()[2]).min().unwrap_or(0);
            let batch = Tensor::stack(
                &crops
                    .iter()
                    .map(|c| c.narrow(2, 0, width))
                    .collect::<Vec<_>>(),
                0,
            )
            .to_device(self.device);
            let noisy = if config.input_noise > 0.0 {
                &batch + batch.randn_like() * config.input_noise
            } else {
                batch.shallow_clone()
            };
            let loss = self
                .ae
                .reconstruct(&noisy, true)
                .l1_loss(&batch, tch::Reduction::Mean);
            opt.backward_step(&loss);
            sum += loss.double_value(&[]);
            batches += 1;
        }
        sum / f64::from(batches.max(1))
    }

    /// One epoch of the encoder on revisits `(A, B, true shift in columns)`; the mean loss.
    fn correlation_epoch(
        &self,
        examples: &[(Tensor, Tensor, i64)],
        config: &TrainConfig,
        opt: &mut nn::Optimizer,
    ) -> f64 {
        let order = Tensor::randperm(examples.len() as i64, (Kind::Int64, Device::Cpu));
        let order = Vec::<i64>::try_from(&order).expect("an index tensor");
        let (mut sum, mut batches) = (0.0, 0);
        for chunk in order.chunks(config.batch) {
            let pick = |f: fn(&(Tensor, Tensor, i64)) -> Tensor| {
                let parts: Vec<Tensor> = chunk.iter().map(|&i| f(&examples[i as usize])).collect();
                Tensor::stack(&parts, 0).to_device(self.device)
            };
            let (a, b) = (pick(|e| e.0.shallow_clone()), pick(|e| e.1.shallow_clone()));
            let columns: Vec<i64> = chunk.iter().map(|&i| examples[i as usize].2).collect();
            let columns = Tensor::from_slice(&columns).to_device(self.device);
            let loss = correlation_loss(
                &self.ae.encode(&a, true),
                &self.ae.encode(&b, true),
                &columns,
                config.sharpness,
                0.5,
            );
            opt.backward_step(&loss);
            sum += loss.double_value(&[]);
            batches += 1;
        }
        sum / f64::from(batches.max(1))
    }

    /// Trains on the training side of `set`: the autoencoder, then the encoder on the
    /// revisits' cost curves (from `epochs_done` on, saving `checkpoint` after every epoch
    /// when given), then the heads, the overlap classifier, the saliency gate and the
    /// zeroth model; last the operating point and the variance, on the calibration split.
    pub fn train(
        &mut self,
        set: &PairSet,
        config: &TrainConfig,
        checkpoint: Option<&Path>,
        mut progress: impl FnMut(Progress),
    ) -> Result<(), ModelError> {
        use tch::nn::OptimizerConfig;
        let train_pairs: Vec<&SubmapPair> = set.split(Split::Training).collect();
        let revisits: Vec<&SubmapPair> =
            train_pairs.iter().copied().filter(|p| p.overlap).collect();
        if revisits.is_empty() {
            return Err(ModelError::NoData("no training revisit"));
        }
        // Said before the epochs, not after them.
        if !set.split(Split::Calibration).any(|p| p.overlap) {
            return Err(ModelError::NoData("no calibration revisit"));
        }
        // Autoencoder on every training submap, both ways along track.
        let mut images = Vec::new();
        for s in &set.submaps {
            if set.split_of(s) == Split::Training {
                images.push(Cow::Borrowed(&s.image));
                images.push(Cow::Owned(s.image.reversed()));
            }
        }
        let mut opt = nn::Adam::default().build(&self.ae_vs, config.learning_rate)?;
        tch::manual_seed(config.seed as i64 + self.calibration.epochs_done as i64);
        while self.calibration.epochs_done < config.epochs {
            if self.calibration.epochs_done == config.epochs * 2 / 3 {
                opt.set_lr(config.learning_rate / 10.0);
            }
            let mut rng = epoch_rng(config.seed, self.calibration.epochs_done);
            let views = config
                .augmentation
                .views(images.iter().map(AsRef::as_ref), &mut rng);
            let loss = self.epoch(&views, config, &mut opt);
            self.calibration.epochs_done += 1;
            progress(Progress::Epoch {
                done: self.calibration.epochs_done,
                total: config.epochs,
                loss,
            });
            if let Some(path) = checkpoint {
                self.save(path)?;
            }
        }
        // Then the encoder alone, on the revisits: every map's cost curve should peak at the
        // true shift (both submaps cropped to a common width; B reversed where driven back).
        let total = config.epochs + config.correlation_epochs;
        if self.calibration.epochs_done < total {
            let width = set
                .submaps
                .iter()
                .map(|s| s.image.columns as i64)
                .min()
                .unwrap_or(0)
                .min(config.crop_columns + 4);
            let mut opt = nn::Adam::default().build(&self.ae_vs, config.learning_rate / 2.0)?;
            while self.calibration.epochs_done < total {
                let mut rng = epoch_rng(config.seed, self.calibration.epochs_done);
                let mut view = |image: &SubmapImage| {
                    config
                        .augmentation
                        .view(image, &mut rng)
                        .narrow(2, 0, width)
                };
                let examples: Vec<(Tensor, Tensor, i64)> = revisits
                    .iter()
                    .map(|p| {
                        let (a, b) = set.images(p);
                        let column = (p.shift_m / SUBMAP.resolution_m).round() as i64;
                        // A before B, each its own warp.
                        let a = view(a);
                        (a, view(&b), column)
                    })
                    .collect();
                let loss = self.correlation_epoch(&examples, config, &mut opt);
                self.calibration.epochs_done += 1;
                progress(Progress::Epoch {
                    done: self.calibration.epochs_done,
                    total,
                    loss,
                });
                if let Some(path) = checkpoint {
                    self.save(path)?;
                }
            }
        }
        // Correlation features of the training pairs.
        progress(Progress::Stage("correlating feature maps"));
        // The same features `eval-model` uses: a reversed submap is encoded reversed.
        let cache = self.feature_cache(set);
        let pair_features = |p: &SubmapPair| self.correlate_pair(&cache, p);
        let revisit_features: Vec<CorrelationFeatures> =
            revisits.iter().map(|p| pair_features(p)).collect();
        // Every negative too, so that the classifier learns how rarely an unrelated pair
        // matches as well as a revisit: a GPR factor must rather be missed than wrong.
        let negatives: Vec<&SubmapPair> =
            train_pairs.iter().copied().filter(|p| !p.overlap).collect();
        let negative_features: Vec<CorrelationFeatures> =
            negatives.iter().map(|p| pair_features(p)).collect();
        progress(Progress::Stage("fitting the heads"));
        let rows = |f: &[CorrelationFeatures]| {
            let flat: Vec<f32> = f
                .iter()
                .flat_map(|c| c.shifts_m.iter().map(|&v| v as f32))
                .collect();
            Tensor::from_slice(&flat)
                .view([f.len() as i64, FEATURES])
                .to_device(self.device)
        };
        let x = rows(&revisit_features);
        let truth: Vec<f32> = revisits.iter().map(|p| p.shift_m as f32).collect();
        let y = Tensor::from_slice(&truth).to_device(self.device);
        let delta = config.huber_delta_m;
        let heads = &self.heads;
        fit(&self.heads_vs, config.head_epochs, 1e-2, || {
            x.apply(&heads.linear)
                .squeeze_dim(1)
                .huber_loss(&y, tch::Reduction::Mean, delta)
        })?;
        // The nonlinear head's weights are kept small: it corrects the median only where
        // the training revisits agree on how (with a few hundred, it learns them by heart).
        let nonlinear_weights: Vec<Tensor> = self
            .heads_vs
            .variables()
            .into_iter()
            .filter(|(name, _)| name.starts_with("nonlinear") && name.ends_with("weight"))
            .map(|(_, t)| t)
            .collect();
        fit(&self.heads_vs, config.head_epochs, 1e-2, || {
            let penalty: Tensor = nonlinear_weights
                .iter()
                .map(|w| w.square().sum(Kind::Float))
                .sum();
            heads
                .nonlinear(&x)
                .squeeze_dim(1)
                .huber_loss(&y, tch::Reduction::Mean, delta)
                + penalty * config.head_weight_decay
        })?;
        let overlap_rows: Vec<f32> = revisit_features
            .iter()
            .chain(&negative_features)
            .flat_map(|c| c.overlap_inputs())
            .collect();
        let n = (revisit_features.len() + negative_features.len()) as i64;
        let o = Tensor::from_slice(&overlap_rows)
            .view([n, OVERLAP_INPUTS])
            .to_device(self.device);
        // A revisit counts as shared features where the maps' median lands on the truth; a
        // revisit over repeating ground whose maps agree on an alias does not.
        let registered: Vec<f32> = revisit_features
            .iter()
            .zip(&revisits)
            .map(|(f, p)| f32::from(u8::from((f.median_m() - p.shift_m).abs() <= REGISTERED_M)))
            .chain(negative_features.iter().map(|_| 0.0))
            .collect();
        let labels = Tensor::from_slice(&registered)
            .view([n, 1])
            .to_device(self.device);
        let overlap = &self.heads.overlap;
        fit(&self.heads_vs, config.head_epochs, 1e-2, || {
            o.apply(overlap).binary_cross_entropy_with_logits::<Tensor>(
                &labels,
                None,
                None,
                tch::Reduction::Mean,
            )
        })?;
        // The numbers beside the networks.
        let zeroth = truth.iter().map(|&v| f64::from(v)).sum::<f64>() / truth.len() as f64;
        let mut saliency: Vec<f64> = revisits
            .iter()
            .flat_map(|p| [set.submaps[p.a].saliency, set.submaps[p.b].saliency])
            .collect();
        saliency.sort_by(f64::total_cmp);
        let min_saliency = 0.5 * saliency[saliency.len() / 20];
        self.calibration = Calibration {
            zeroth_shift_m: zeroth,
            min_saliency,
            ..self.calibration
        };
        progress(Progress::Stage(
            "fitting the operating point and sigma on the calibration split",
        ));
        self.calibrate(set, &cache, config.target_precision)?;
        if let Some(path) = checkpoint {
            self.save(path)?;
        }
        Ok(())
    }
}

impl Model {
    /// Fits the overlap classifier's operating point and the variance on the calibration
    /// split, which training never saw (so neither is judged on pairs the network learned).
    ///
    /// The operating point is the lowest probability at which `precision` of the salient
    /// calibration pairs accepted, negatives included, are revisits registered within
    /// `REGISTERED_M`; the variance is [`scaled_variance`] of the linear head's errors on
    /// the revisits then accepted (every calibration revisit when none is).
    fn calibrate(
        &mut self,
        set: &PairSet,
        cache: &FeatureCache,
        precision: f64,
    ) -> Result<(), ModelError> {
        let predicted: Vec<(&SubmapPair, Prediction, f64)> = set
            .split(Split::Calibration)
            .map(|p| {
                let features = self.correlate_pair(cache, p);
                let saliency = [set.submaps[p.a].saliency, set.submaps[p.b].saliency];
                (p, self.predict(&features, saliency), features.spread_m())
            })
            .collect();
        if !predicted.iter().any(|(p, _, _)| p.overlap) {
            return Err(ModelError::NoData("no calibration revisit"));
        }
        let registered = |p: &SubmapPair, r: &Prediction| {
            p.overlap && (r.linear_m - p.shift_m).abs() <= REGISTERED_M
        };
        let scored: Vec<(f64, bool)> = predicted
            .iter()
            .filter(|(_, r, _)| r.salient && r.overlap.is_finite())
            .map(|(p, r, _)| (r.overlap, registered(p, r)))
            .collect();
        let min_overlap = operating_point(&scored, precision);
        if min_overlap == NONE_ACCEPTED {
            tracing::warn!(
                "no operating point keeps {precision} of the calibration pairs registered: the gates accept nothing"
            );
        }
        let passes = |r: &Prediction| r.accepted_at(min_overlap);
        let negatives = predicted.iter().filter(|(p, _, _)| !p.overlap);
        tracing::info!(
            "operating point {min_overlap:.3}: {} of {} calibration revisits and {} of {} negatives accepted",
            predicted.iter().filter(|(p, r, _)| p.overlap && passes(r)).count(),
            predicted.iter().filter(|(p, _, _)| p.overlap).count(),
            negatives.clone().filter(|(_, r, _)| passes(r)).count(),
            negatives.count(),
        );
        let samples = |gated: bool| -> Vec<(f64, f64)> {
            predicted
                .iter()
                .filter(|(p, r, _)| p.overlap && (!gated || passes(r)))
                .map(|(p, r, spread)| (spread * spread, r.linear_m - p.shift_m))
                .collect()
        };
        let accepted = samples(true);
        let samples = if accepted.is_empty() {
            samples(false)
        } else {
            accepted
        };
        self.calibration.min_overlap = min_overlap;
        self.calibration.variance = scaled_variance(&samples);
        Ok(())
    }
}

/// The variance of a shift known to one column of the grid, m²: uniform over it (K² / 12).
/// No sigma is smaller.
pub const QUANTISATION_VARIANCE_M2: f64 = SUBMAP.resolution_m * SUBMAP.resolution_m / 12.0;

/// The share of errors one sigma covers (a Gaussian's).
const ONE_SIGMA_SHARE: f64 = 0.683;

/// The variance `max(k · c0, Q) + k · c1 · s²` from `(s², error)` samples, `Q` being
/// [`QUANTISATION_VARIANCE_M2`]: its shape `c0 + c1 · s²` by least squares on the squared
/// errors, then the smallest scale `k` that brings [`ONE_SIGMA_SHARE`] of the errors within
/// one sigma, floor included (a few aliases would otherwise set the sigma of every pair).
fn scaled_variance(samples: &[(f64, f64)]) -> [f64; 2] {
    let squared: Vec<(f64, f64)> = samples.iter().map(|&(s2, e)| (s2, e * e)).collect();
    let [c0, c1] = fit_variance(&squared);
    let q = QUANTISATION_VARIANCE_M2;
    // Each error's own scale: where the sigma, floored until k · c0 passes Q, reaches it.
    let floor_ends = q / c0;
    let mut scales: Vec<f64> = squared
        .iter()
        .map(|&(s2, e2)| {
            let slope = c1 * s2;
            if e2 > q + floor_ends * slope {
                e2 / (c0 + slope)
            } else if slope > 0.0 {
                ((e2 - q) / slope).max(0.0)
            } else {
                0.0
            }
        })
        .collect();
    scales.sort_by(f64::total_cmp);
    let rank = ((ONE_SIGMA_SHARE * scales.len() as f64).ceil() as usize).max(1);
    let scale = scales.get(rank - 1).copied().unwrap_or(1.0);
    [(scale * c0).max(q), scale * c1]
}

/// The smallest `c0` the least-squares shape keeps, m² (a micrometre: positive, so that
/// errors can be measured against it, and no floor of its own).
const MIN_SHAPE_VARIANCE_M2: f64 = 1e-12;

/// `r² ≈ c0 + c1 · s²` by least squares over `(s², r²)`, both coefficients kept positive.
fn fit_variance(samples: &[(f64, f64)]) -> [f64; 2] {
    let n = samples.len().max(1) as f64;
    let (mx, my) = samples
        .iter()
        .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x / n, b + y / n));
    let (sxx, sxy) = samples.iter().fold((0.0, 0.0), |(a, b), &(x, y)| {
        (a + (x - mx) * (x - mx), b + (x - mx) * (y - my))
    });
    let c1 = if sxx > 0.0 { (sxy / sxx).max(0.0) } else { 0.0 };
    let c0 = (my - c1 * mx).max(MIN_SHAPE_VARIANCE_M2);
    [c0, c1]
}

#[cfg(test)]
mod tests {
    use super::{
        epoch_rng, operating_point, scaled_variance, Augmentation, NONE_ACCEPTED,
        QUANTISATION_VARIANCE_M2,
    };
    use crate::learned::Warp;
    use crate::pairs::SubmapImage;

    #[test]
    fn augmentation_draws_each_view_its_own_warp_within_reach_and_none_draws_nothing() {
        let reach = Augmentation::DAYS;
        let draw = |epoch: usize| -> Vec<Warp> {
            let mut rng = epoch_rng(7, epoch);
            (0..200).map(|_| reach.draw(&mut rng)).collect()
        };
        let warps = draw(3);
        // Each part within its own reach, and spread over most of it.
        let part = |f: fn(&Warp) -> f64| warps.iter().map(f).collect::<Vec<f64>>();
        let parts = [
            (part(|w| w.time_zero_ns), reach.time_zero_ns),
            (part(|w| w.stretch - 1.0), reach.stretch),
            (part(|w| w.gain_tilt), reach.gain_tilt),
        ];
        for (values, within) in parts {
            assert!(values.iter().all(|v| v.abs() <= within), "{values:?}");
            let widest = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(widest > 0.9 * within, "{widest} of {within}");
        }
        // An epoch draws what it drew before (a resumed run), another epoch something else.
        assert_eq!(draw(3), warps);
        assert_ne!(draw(4), warps);
        // Two views of one image, each through its own warp.
        let image = SubmapImage {
            rows: 201,
            sample_interval_ns: 0.2,
            columns: 2,
            data: (0..402).map(|k| ((k % 201) as f32 * 0.3).sin()).collect(),
        };
        let views = reach.views([&image, &image], &mut epoch_rng(7, 0));
        assert!(!views[0].allclose(&views[1], 1e-6, 1e-6, false));
        // No reach draws nothing and warps nothing.
        let mut rng = epoch_rng(7, 0);
        let before = rng.clone();
        let views = Augmentation::NONE.views([&image, &image], &mut rng);
        assert!(views[0].equal(&views[1]) && views[0].equal(&super::input(&image)));
        assert_eq!(rng, before, "nothing drawn");
    }

    /// The share of `(s², error)` samples within one sigma of `c0 + c1 · s²` (the one on
    /// the boundary counted, whatever the rounding).
    fn share_within(samples: &[(f64, f64)], [c0, c1]: [f64; 2]) -> f64 {
        let within = samples
            .iter()
            .filter(|(s2, e)| e.abs() <= (c0 + c1 * s2).sqrt() * (1.0 + 1e-9))
            .count();
        within as f64 / samples.len() as f64
    }

    #[test]
    fn the_sigma_covers_a_gaussians_share_of_the_errors_and_never_less_than_the_grid() {
        // Errors growing with the spread, every tenth an alias 40 cm off.
        let samples: Vec<(f64, f64)> = (0..200)
            .map(|k| {
                let spread = 0.01 + 0.0005 * (k % 40) as f64;
                let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
                let error = if k % 10 == 3 {
                    0.4
                } else {
                    spread * (k % 7) as f64 / 4.0
                };
                (spread * spread, sign * error)
            })
            .collect();
        let share = share_within(&samples, scaled_variance(&samples));
        assert!((0.68..0.70).contains(&share), "{share}");
        // Errors far below a column: the sigma is the grid's quantisation.
        let tiny: Vec<(f64, f64)> = (0..50).map(|k| (1e-6, 1e-4 * (k % 3) as f64)).collect();
        let [c0, c1] = scaled_variance(&tiny);
        assert!(
            (c0 + c1 * 1e-6 - QUANTISATION_VARIANCE_M2).abs() < 1e-9,
            "{c0} {c1}"
        );
        // Errors that grow with the spread from nothing: the floor is the grid's, and the
        // share is a Gaussian's with the floor in.
        let growing: Vec<(f64, f64)> = (1..100)
            .map(|k| {
                (
                    1e-4 * k as f64,
                    0.3 * (1e-4 * k as f64).sqrt() * (k % 5) as f64,
                )
            })
            .collect();
        let [c0, c1] = scaled_variance(&growing);
        assert!(c1 > 0.0);
        assert!((c0 - QUANTISATION_VARIANCE_M2).abs() < 1e-12, "{c0}");
        let share = share_within(&growing, [c0, c1]);
        assert!((0.68..0.70).contains(&share), "{share}");
    }

    #[test]
    fn the_operating_point_accepts_the_most_pairs_at_the_precision() {
        let scored = [
            (0.9, true),
            (0.8, true),
            (0.7, false),
            (0.6, true),
            (0.5, true),
            (0.4, false),
            (0.3, false),
        ];
        // From the top: 1, 1, 2/3, 3/4, 4/5, 4/6, 4/7 good.
        assert_eq!(operating_point(&scored, 0.8), 0.5);
        assert_eq!(operating_point(&scored, 0.95), 0.8);
        assert_eq!(operating_point(&[(0.9, false)], 0.95), NONE_ACCEPTED);
        // Ties are accepted or refused together.
        assert_eq!(
            operating_point(&[(0.9, true), (0.9, false)], 0.95),
            NONE_ACCEPTED
        );
    }
}
