//! The learned model (the paper's "corr-feat"): a ResNet-18 autoencoder compresses a submap
//! into `FEATURES` feature maps; each map of one submap is correlated with the same map of
//! the other over along-track shifts (the engineered model's Eq. 7, in feature space); the
//! argmax shift of every map, as a vector, goes through a fully connected head, linear or
//! nonlinear, that predicts the shift. A saliency gate and an overlap classifier say
//! whether a pair shares features the model can register on, and the spread of the maps'
//! argmaxes gives the prediction's standard deviation.
//!
//! The network keeps every column (strides are in time only), so that features stay at the
//! submap's 2 cm grid; it is fully convolutional along track, so lines of any length go in.

use tch::nn::{self, ModuleT, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use std::ops::Range;

use crate::engineered::Engineered;
use crate::pairs::SubmapImage;

/// The part of every trace the network sees, ns after time zero, whatever the traces'
/// sample interval and time window: the Noggin's samples from 4.0 to 19.8 ns, each standing
/// for the 0.2 ns about it. Before it, the direct and ground waves' residue changes from
/// pass to pass (gain drift, ringing); after it, the SEC gain leaves mostly amplified
/// noise. Over the suite's revisits, rows outside it correlate at under 0.2, and at about 0
/// after 20 ns, yet they hold most of a processed submap's energy.
pub const INPUT_WINDOW_NS: (f64, f64) = (3.9, 19.9);
/// Time bins of the network's input, spread evenly over [`INPUT_WINDOW_NS`] (0.4 ns each).
pub const INPUT_ROWS: i64 = 40;
/// Channels of the four ResNet stages: 1/8 of ResNet-18's 64, 128, 256, 512 for the first,
/// then 16, 24 and 32 (CPU training in minutes).
pub const WIDTHS: [i64; 4] = [8, 16, 24, 32];
/// Feature maps per submap.
pub const FEATURES: i64 = 16;
/// Hidden units of the nonlinear head.
pub const HIDDEN: i64 = 32;

/// Overlaps shorter than this share of a sample interval are rounding, not overlap.
const OVERLAP_SLACK: f64 = 1e-6;

/// The samples of a column of `image` that cover the time span `from_ns..to_ns`, each with
/// the share of the span it covers: sample `r` stands for the `r · dt ± dt / 2` about it
/// (area resampling, so that neither finer nor coarser traces move the span). Empty where
/// the traces end before the span, or have no time axis.
fn covering(image: &SubmapImage, from_ns: f64, to_ns: f64) -> Vec<(usize, f32)> {
    let dt = image.sample_interval_ns;
    if image.rows == 0 || !(dt > 0.0 && dt.is_finite()) {
        return Vec::new();
    }
    let first = ((from_ns / dt + 0.5).floor().max(0.0) as usize).min(image.rows);
    let last = ((to_ns / dt + 0.5).ceil().max(0.0) as usize).min(image.rows);
    let overlap = |r: usize| {
        let cell = ((r as f64 - 0.5) * dt, (r as f64 + 0.5) * dt);
        cell.1.min(to_ns) - cell.0.max(from_ns)
    };
    let weights: Vec<(usize, f64)> = (first..last)
        .map(|r| (r, overlap(r)))
        .filter(|(_, w)| *w > OVERLAP_SLACK * dt)
        .collect();
    let total: f64 = weights.iter().map(|(_, w)| w).sum();
    weights
        .into_iter()
        .map(|(r, w)| (r, (w / total) as f32))
        .collect()
}

/// The rows of `image` that cover [`INPUT_WINDOW_NS`] (empty when its traces end before it).
pub fn window_rows(image: &SubmapImage) -> Range<usize> {
    let rows = covering(image, INPUT_WINDOW_NS.0, INPUT_WINDOW_NS.1);
    rows.first()
        .map_or(0..0, |first| first.0..rows[rows.len() - 1].0 + 1)
}

/// How a training view reads a submap differently from the submap itself, as another day on
/// site would record the same ground (`model::Augmentation` draws one per view).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Warp {
    /// Time zero moved later by this much, ns: every bin is read this much later, so the
    /// view's echoes come this much earlier.
    pub time_zero_ns: f64,
    /// Bin `t` is read at `stretch · t` after time zero (moisture): above 1 the view's
    /// echoes come earlier, as from a drier, faster slab; below 1 later, as from a wetter.
    pub stretch: f64,
    /// Natural log of the gain at the window's end over its start (the depth gain's slope
    /// drifting with the slab's attenuation), spread evenly over the bins.
    pub gain_tilt: f64,
}

impl Warp {
    /// The submap as it is.
    pub const NONE: Self = Self {
        time_zero_ns: 0.0,
        stretch: 1.0,
        gain_tilt: 0.0,
    };
}

/// The samples each input bin is read from, with their weights (`INPUT_ROWS` bins), the
/// window read through `warp`.
fn bins(image: &SubmapImage, warp: &Warp) -> Vec<Vec<(usize, f32)>> {
    let (from, to) = INPUT_WINDOW_NS;
    let width = (to - from) / INPUT_ROWS as f64;
    let at = |t_ns: f64| warp.time_zero_ns + warp.stretch * t_ns;
    (0..INPUT_ROWS)
        .map(|k| {
            covering(
                image,
                at(from + k as f64 * width),
                at(from + (k + 1) as f64 * width),
            )
        })
        .collect()
}

/// The network's input for one image: its columns resampled onto `INPUT_ROWS` bins over
/// [`INPUT_WINDOW_NS`] and z-scored, shaped `[1, INPUT_ROWS, columns]`. A line whose
/// traces end inside the window uses what it has: the bins past their end are the mean (0).
pub fn input(image: &SubmapImage) -> Tensor {
    warped_input(image, &Warp::NONE)
}

/// [`input`], the image read through `warp` (a training view).
pub fn warped_input(image: &SubmapImage, warp: &Warp) -> Tensor {
    let bins = bins(image, warp);
    let count = bins.len();
    let last = count.max(2) - 1;
    let gain = |k: usize| (warp.gain_tilt * (k as f64 / last as f64 - 0.5)).exp() as f32;
    let gains: Vec<f32> = (0..count).map(gain).collect();
    let mut data = vec![0f32; count * image.columns];
    for c in 0..image.columns {
        let column = image.column(c);
        let outs = data[c * count..(c + 1) * count].iter_mut();
        for ((out, bin), g) in outs.zip(&bins).zip(&gains) {
            *out = g * bin.iter().map(|&(r, w)| column[r] * w).sum::<f32>();
        }
    }
    // Z-scored over the bins with data; those past the traces' end stay at 0.
    let covered = |k: usize| !bins[k % count].is_empty();
    let n = (0..data.len()).filter(|&k| covered(k)).count().max(1) as f32;
    let mean = data.iter().sum::<f32>() / n;
    let squares = (0..data.len()).filter(|&k| covered(k));
    let std = (squares.map(|k| (data[k] - mean).powi(2)).sum::<f32>() / n)
        .sqrt()
        .max(1e-6);
    for k in (0..data.len()).filter(|&k| covered(k)) {
        data[k] = (data[k] - mean) / std;
    }
    Tensor::from_slice(&data)
        .view([image.columns as i64, INPUT_ROWS])
        .transpose(0, 1)
        .contiguous()
        .unsqueeze(0)
}

/// 3 × 3 convolution, `stride` in time only, no bias (a batch norm follows).
fn conv3x3(p: nn::Path, cin: i64, cout: i64, stride: i64) -> nn::Conv<[i64; 2]> {
    nn::conv(
        p,
        cin,
        cout,
        [3, 3],
        nn::ConvConfigND::<[i64; 2]> {
            stride: [stride, 1],
            padding: [1, 1],
            bias: false,
            ..Default::default()
        },
    )
}

/// ResNet's basic block: two 3 × 3 convolutions with a shortcut.
#[derive(Debug)]
struct BasicBlock {
    conv1: nn::Conv<[i64; 2]>,
    bn1: nn::BatchNorm,
    conv2: nn::Conv<[i64; 2]>,
    bn2: nn::BatchNorm,
    shortcut: Option<(nn::Conv<[i64; 2]>, nn::BatchNorm)>,
}

impl BasicBlock {
    fn new(p: nn::Path, cin: i64, cout: i64, stride: i64) -> Self {
        let shortcut = (stride != 1 || cin != cout).then(|| {
            let conv = nn::conv(
                &p / "down",
                cin,
                cout,
                [1, 1],
                nn::ConvConfigND::<[i64; 2]> {
                    stride: [stride, 1],
                    bias: false,
                    ..Default::default()
                },
            );
            (
                conv,
                nn::batch_norm2d(&p / "down_bn", cout, Default::default()),
            )
        });
        Self {
            conv1: conv3x3(&p / "conv1", cin, cout, stride),
            bn1: nn::batch_norm2d(&p / "bn1", cout, Default::default()),
            conv2: conv3x3(&p / "conv2", cout, cout, 1),
            bn2: nn::batch_norm2d(&p / "bn2", cout, Default::default()),
            shortcut,
        }
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let ys = xs
            .apply(&self.conv1)
            .apply_t(&self.bn1, train)
            .relu()
            .apply(&self.conv2)
            .apply_t(&self.bn2, train);
        let skip = match &self.shortcut {
            Some((conv, bn)) => xs.apply(conv).apply_t(bn, train),
            None => xs.shallow_clone(),
        };
        (ys + skip).relu()
    }
}

/// The autoencoder: encoder (stem, four stages of two basic blocks, a 1 × 1 projection to
/// the feature maps: 18 weighted layers) and a decoder that mirrors it with upsampling.
#[derive(Debug)]
pub struct Autoencoder {
    encoder: nn::SequentialT,
    decoder: nn::SequentialT,
}

impl Autoencoder {
    /// The network's layers under `p`.
    pub fn new(p: &nn::Path) -> Self {
        let e = p / "encoder";
        let [w0, w1, w2, w3] = WIDTHS;
        let mut encoder = nn::seq_t()
            .add(conv3x3(&e / "stem", 1, w0, 1))
            .add(nn::batch_norm2d(&e / "stem_bn", w0, Default::default()))
            .add_fn(|x| x.relu());
        let stages = [(w0, w0, 1), (w0, w1, 2), (w1, w2, 2), (w2, w3, 2)];
        for (i, &(cin, cout, stride)) in stages.iter().enumerate() {
            encoder = encoder
                .add(BasicBlock::new(&e / format!("s{i}a"), cin, cout, stride))
                .add(BasicBlock::new(&e / format!("s{i}b"), cout, cout, 1));
        }
        let encoder = encoder.add(nn::conv(
            &e / "features",
            w3,
            FEATURES,
            [1, 1],
            Default::default(),
        ));
        let d = p / "decoder";
        let mut decoder = nn::seq_t()
            .add(nn::conv(
                &d / "in",
                FEATURES,
                w3,
                [1, 1],
                Default::default(),
            ))
            .add_fn(|x| x.relu());
        let ups = [(w3, w2), (w2, w1), (w1, w0)];
        for (i, &(cin, cout)) in ups.iter().enumerate() {
            decoder = decoder
                .add_fn(|x| {
                    let (h, w) = (x.size()[2], x.size()[3]);
                    x.upsample_nearest2d([2 * h, w], None, None)
                })
                .add(BasicBlock::new(&d / format!("u{i}"), cin, cout, 1));
        }
        let decoder = decoder.add(nn::conv(
            &d / "out",
            w0,
            1,
            [3, 3],
            nn::ConvConfigND::<[i64; 2]> {
                padding: [1, 1],
                ..Default::default()
            },
        ));
        Self { encoder, decoder }
    }

    /// Feature maps `[n, FEATURES, INPUT_ROWS / 8, columns]` of inputs
    /// `[n, 1, INPUT_ROWS, columns]`.
    pub fn encode(&self, xs: &Tensor, train: bool) -> Tensor {
        xs.apply_t(&self.encoder, train)
    }

    /// The reconstruction of inputs.
    pub fn reconstruct(&self, xs: &Tensor, train: bool) -> Tensor {
        self.encode(xs, train).apply_t(&self.decoder, train)
    }
}

/// Differentiable cost curves: for feature maps `a` `[n, k, h, wa]` and `b` `[n, k, h, wb]`
/// (pair by pair), the correlation of each map of A with the same map of B over every shift
/// `s` of B's first column along A, from `-(wb - 1)` to `wa - 1`: the mean product of the
/// maps (each standardised) over their shared columns, `[n, k, wa + wb - 1]`.
pub fn cost_curves(a: &Tensor, b: &Tensor) -> Tensor {
    let standardise = |x: &Tensor| {
        let mean = x.mean_dim(&[2i64, 3][..], true, Kind::Float);
        let std = x.std_dim(&[2i64, 3][..], false, true) + 1e-5;
        (x - mean) / std
    };
    let (a, b) = (standardise(a), standardise(b));
    let [n, k, h, wa] = a.size()[..] else {
        panic!("feature maps are [n, k, h, w]")
    };
    let wb = b.size()[3];
    let groups = n * k * h;
    // conv1d cross-correlates: out[t] = Σ_j a[t + j - (wb - 1)] · b[j], shift s = t - (wb - 1).
    let sums = a
        .reshape([1, groups, wa])
        .conv1d(
            &b.reshape([groups, 1, wb]),
            None::<Tensor>,
            [1],
            [wb - 1],
            [1],
            groups,
        )
        .reshape([n, k, h, wa + wb - 1])
        .sum_dim_intlist(&[2i64][..], false, Kind::Float);
    sums / (shared_columns(wa, wb, a.device()).clamp_min(1.0) * h as f64)
}

/// How many columns A (`wa` wide) and B (`wb`) share at each shift of `cost_curves`.
fn shared_columns(wa: i64, wb: i64, device: Device) -> Tensor {
    let shifts = Tensor::arange_start(-(wb - 1), wa, (Kind::Float, device));
    (shifts.shallow_clone() + wb as f64).clamp_max(wa as f64) - shifts.clamp_min(0.0)
}

/// The loss that teaches every feature map to peak where B truly lies: the cross-entropy of
/// each map's cost curve (times `sharpness`, over the shifts that share at least
/// `min_shared` of the narrower submap) against the true shift, `true_columns` `[n]`.
pub fn correlation_loss(
    a: &Tensor,
    b: &Tensor,
    true_columns: &Tensor,
    sharpness: f64,
    min_shared: f64,
) -> Tensor {
    let curves = cost_curves(a, b);
    let [n, k, shifts] = curves.size()[..] else {
        panic!("cost curves are [n, k, s]")
    };
    let (wa, wb) = (a.size()[3], b.size()[3]);
    let allowed = shared_columns(wa, wb, a.device()).ge(min_shared * wa.min(wb) as f64);
    let logits = (curves * sharpness).masked_fill(&allowed.logical_not(), -1e4);
    let targets = (true_columns + (wb - 1))
        .clamp(0, shifts - 1)
        .unsqueeze(1)
        .expand([n, k], false)
        .reshape([n * k]);
    logits
        .reshape([n * k, shifts])
        .cross_entropy_for_logits(&targets)
}

/// One submap's feature maps, as images (`rows` = the maps' time bins).
pub fn feature_maps(features: &Tensor) -> Vec<SubmapImage> {
    let f = features.to_device(Device::Cpu).to_kind(Kind::Float);
    let (k, rows, columns) = f
        .size3()
        .expect("features of one submap are [k, rows, columns]");
    (0..k)
        .map(|i| {
            let map = f.get(i).transpose(0, 1).contiguous().flatten(0, -1);
            SubmapImage {
                rows: rows as usize,
                sample_interval_ns: (INPUT_WINDOW_NS.1 - INPUT_WINDOW_NS.0) / rows as f64,
                columns: columns as usize,
                data: Vec::<f32>::try_from(&map).expect("a float tensor"),
            }
        })
        .collect()
}

/// How far from a cost curve's peak another shift must lie to count as a rival, columns:
/// beyond the peak's own width (feature maps vary over a few centimetres along track).
pub const RIVAL_COLUMNS: isize = 5;

/// What the correlation of two submaps' feature maps gives, per map: the shift of best
/// correlation (m), that correlation, and its margin over the best rival shift.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrelationFeatures {
    /// Argmax shift per feature map, m.
    pub shifts_m: Vec<f64>,
    /// The correlation there.
    pub peaks: Vec<f64>,
    /// The peak minus the best correlation more than `RIVAL_COLUMNS` away: small where the
    /// ground repeats (a rebar mat's bars) and the peak could be an alias; 0 where no shift
    /// is that far (as doubtful as an alias).
    pub margins: Vec<f64>,
}

impl CorrelationFeatures {
    /// Correlates map by map over every shift that leaves `min_shared` of A's columns shared
    /// and lies in `window` (columns), when one is given.
    pub fn new(
        a: &[SubmapImage],
        b: &[SubmapImage],
        resolution_m: f64,
        min_shared: f64,
        window: Option<(isize, isize)>,
    ) -> Self {
        let engineered = Engineered { min_shared };
        let mut out = Self {
            shifts_m: Vec::new(),
            peaks: Vec::new(),
            margins: Vec::new(),
        };
        for (fa, fb) in a.iter().zip(b) {
            let curve = engineered.curve_within(fa, fb, window);
            let (k, peak) = crate::engineered::peak(&curve).unwrap_or((0, 0.0));
            let rival = curve
                .iter()
                .filter(|(j, _)| (j - k).abs() > RIVAL_COLUMNS)
                .map(|c| c.1)
                .fold(f64::NEG_INFINITY, f64::max);
            out.shifts_m.push(k as f64 * resolution_m);
            out.peaks.push(peak);
            out.margins
                .push(if rival.is_finite() { peak - rival } else { 0.0 });
        }
        out
    }

    /// The median of the maps' shifts, m: the lower of the middle two for an even count,
    /// as libtorch's `median` takes it in the nonlinear head.
    pub fn median_m(&self) -> f64 {
        let mut s = self.shifts_m.clone();
        s.sort_by(f64::total_cmp);
        s.get(s.len().saturating_sub(1) / 2).copied().unwrap_or(0.0)
    }

    /// Standard deviation of the maps' shifts about their median, m: how much they disagree.
    pub fn spread_m(&self) -> f64 {
        let median = self.median_m();
        let n = self.shifts_m.len().max(1) as f64;
        (self
            .shifts_m
            .iter()
            .map(|x| (x - median).powi(2))
            .sum::<f64>()
            / n)
            .sqrt()
    }

    /// The overlap classifier's inputs: the mean peak correlation, the spread and the mean
    /// margin; then per map its margin, and how far its shift is from the median in tenths
    /// of a metre, at most 1 (so that the classifier can learn which maps lock onto ground
    /// that does not repeat, as the paper's heads learn which maps to trust).
    pub fn overlap_inputs(&self) -> Vec<f32> {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let median = self.median_m();
        let mut out = vec![
            mean(&self.peaks) as f32,
            self.spread_m() as f32,
            mean(&self.margins) as f32,
        ];
        out.extend(self.margins.iter().map(|&m| m as f32));
        out.extend(
            self.shifts_m
                .iter()
                .map(|&s| ((s - median).abs() * 10.0).min(1.0) as f32),
        );
        out
    }
}

/// Inputs of the overlap classifier: three summaries, two numbers per map.
pub const OVERLAP_INPUTS: i64 = 3 + 2 * FEATURES;

/// The heads on the correlation features.
#[derive(Debug)]
pub struct Heads {
    /// Linear: a weighted sum of the maps' shifts.
    pub linear: nn::Linear,
    /// Nonlinear: one hidden ReLU layer on the shifts about their median, which it corrects
    /// (so it moves with the pair, as the shift does, and can learn to outvote aliases).
    nonlinear: nn::Sequential,
    /// Logistic classifier on `CorrelationFeatures::overlap_inputs`: whether the pair
    /// shares features the maps agree on.
    pub overlap: nn::Linear,
}

impl Heads {
    /// The heads' layers under `p`.
    pub fn new(p: &nn::Path) -> Self {
        Self {
            linear: nn::linear(p / "linear", FEATURES, 1, Default::default()),
            nonlinear: nn::seq()
                .add(nn::linear(
                    p / "nonlinear1",
                    FEATURES,
                    HIDDEN,
                    Default::default(),
                ))
                .add_fn(|x| x.relu())
                .add(nn::linear(p / "nonlinear2", HIDDEN, 1, Default::default())),
            overlap: nn::linear(p / "overlap", OVERLAP_INPUTS, 1, Default::default()),
        }
    }

    /// The nonlinear head's shifts `[n, 1]` for argmax shifts `x` `[n, FEATURES]`.
    pub fn nonlinear(&self, x: &Tensor) -> Tensor {
        let (median, _) = x.median_dim(1, true);
        (x - &median).apply(&self.nonlinear) + median
    }
}

/// Fits the variables of `vs` to minimise `loss()` by full-batch Adam, the learning rate
/// dropped tenfold for the last quarter; returns the last loss.
pub fn fit(
    vs: &nn::VarStore,
    epochs: usize,
    lr: f64,
    loss: impl Fn() -> Tensor,
) -> Result<f64, tch::TchError> {
    let mut opt = nn::Adam::default().build(vs, lr)?;
    let mut last = f64::NAN;
    for epoch in 0..epochs {
        if epoch == epochs * 3 / 4 {
            opt.set_lr(lr / 10.0);
        }
        let l = loss();
        opt.backward_step(&l);
        last = l.double_value(&[]);
    }
    Ok(last)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three columns of `signal(t_ns, column)` sampled every `dt_ns` from time zero.
    fn sampled(dt_ns: f64, rows: usize, signal: impl Fn(f64, usize) -> f64) -> SubmapImage {
        let data = (0..3)
            .flat_map(|c| (0..rows).map(move |r| (r as f64 * dt_ns, c)))
            .map(|(t, c)| signal(t, c) as f32)
            .collect();
        SubmapImage {
            rows,
            sample_interval_ns: dt_ns,
            columns: 3,
            data,
        }
    }

    /// A trace-like signal: an oscillation whose phase and decay change along track.
    fn echo(t_ns: f64, column: usize) -> f64 {
        let c = column as f64;
        (t_ns * 1.7 + c).sin() * (-(t_ns - 10.0 - c).powi(2) / 40.0).exp()
    }

    fn values(image: &SubmapImage) -> Vec<f32> {
        Vec::<f32>::try_from(&input(image).flatten(0, -1)).unwrap()
    }

    #[test]
    fn every_bin_of_the_noggins_traces_is_the_mean_of_two_samples() {
        let bins = bins(&sampled(0.2, 201, echo), &Warp::NONE);
        for (k, bin) in bins.iter().enumerate() {
            assert_eq!(*bin, [(20 + 2 * k, 0.5), (21 + 2 * k, 0.5)], "bin {k}");
        }
        assert_eq!(window_rows(&sampled(0.2, 201, echo)), 20..100);
    }

    #[test]
    fn the_window_is_read_at_the_same_depth_whatever_the_sample_interval_and_time_window() {
        let noggin = values(&sampled(0.2, 201, echo));
        // A longer time window at the same interval reads exactly the same bins.
        assert_eq!(values(&sampled(0.2, 301, echo)), noggin);
        // Finer sampling, and coarser than the bins (each bin then mixes one or two
        // samples, held over their intervals: a coarser picture of the same depths).
        for (dt, rows, tolerance) in [(0.1, 401, 0.01), (0.05, 1001, 0.01), (0.5, 81, 0.2)] {
            let other = values(&sampled(dt, rows, echo));
            let worst = noggin.iter().zip(&other).map(|(a, b)| (a - b).abs());
            let worst = worst.fold(0f32, f32::max);
            assert!(worst < tolerance, "{dt} ns: {worst}");
        }
    }

    #[test]
    fn a_warp_reads_the_window_later_stretched_and_tilted() {
        let image = sampled(0.2, 201, echo);
        let plain = bins(&image, &Warp::NONE);
        // One bin (0.4 ns) later: each bin reads what the next one reads unwarped.
        let later = Warp {
            time_zero_ns: 0.4,
            ..Warp::NONE
        };
        for (warped, next) in bins(&image, &later).iter().zip(&plain[1..]) {
            assert_eq!(warped.len(), next.len());
            for (w, n) in warped.iter().zip(next) {
                assert!(
                    w.0 == n.0 && (w.1 - n.1).abs() < 1e-5,
                    "{warped:?} {next:?}"
                );
            }
        }
        // Twice as slow: bin k reads from twice its time, so bin 10 (7.9 ns) from 15.8 ns.
        let slower = Warp {
            stretch: 2.0,
            ..Warp::NONE
        };
        assert_eq!(bins(&image, &slower)[10][0].0, 79);
        // A flat image tilted: the bins follow exp(tilt · (k / 39 − 0.5)), which z-scoring
        // keeps up to an offset and a scale, so their shape is compared.
        let flat = sampled(0.2, 201, |_, _| 1.0);
        let tilted = Warp {
            gain_tilt: 1.0,
            ..Warp::NONE
        };
        let column: Vec<f32> =
            Vec::<f32>::try_from(&warped_input(&flat, &tilted).get(0).select(1, 0)).unwrap();
        let gain = |k: usize| (k as f64 / 39.0 - 0.5).exp();
        for (k, z) in column.iter().enumerate() {
            let expected = (gain(k) - gain(0)) / (gain(39) - gain(0));
            let shape = f64::from((z - column[0]) / (column[39] - column[0]));
            assert!(
                (shape - expected).abs() < 1e-4,
                "bin {k}: {shape} against {expected}"
            );
        }
        assert!(column[39] > column[0]);
        assert!(values(&flat).iter().all(|&v| v == 0.0));
    }

    #[test]
    fn a_line_ending_inside_the_window_uses_what_it_has() {
        // 14 ns of traces at 0.1 ns (the gprMax slab's): the bins past 14 ns are empty.
        let short = sampled(0.1, 141, echo);
        let bins = bins(&short, &Warp::NONE);
        let beyond = bins.iter().filter(|b| b.is_empty()).count();
        assert_eq!(beyond, 14);
        let (short, full) = (values(&short), values(&sampled(0.1, 401, echo)));
        let (mut dot, mut norms) = (0.0, [0.0, 0.0]);
        for (k, (a, b)) in short.iter().zip(&full).enumerate() {
            // Row-major `[bins, columns]`: bin `k / 3`.
            if bins[k / 3].is_empty() {
                assert_eq!(*a, 0.0);
                continue;
            }
            dot += a * b;
            norms[0] += a * a;
            norms[1] += b * b;
        }
        assert!(dot / (norms[0] * norms[1]).sqrt() > 0.99);
        // A line that ends before the window has no input at all, and no NaN.
        assert!(values(&sampled(0.2, 15, echo)).iter().all(|v| *v == 0.0));
        let no_axis = SubmapImage {
            sample_interval_ns: f64::NAN,
            ..sampled(0.2, 201, echo)
        };
        assert!(values(&no_axis).iter().all(|v| *v == 0.0));
    }

    /// Maps `[1, k, h, w]` whose columns follow a pattern that changes along track.
    fn maps(w: i64, offset: i64) -> Tensor {
        let cols = Tensor::arange_start(offset, offset + w, (Kind::Float, Device::Cpu));
        let rows = Tensor::arange(3, (Kind::Float, Device::Cpu)).unsqueeze(1);
        let one = (cols * 0.37).sin() * (rows * 0.5 + 1.0);
        Tensor::stack(&[one.shallow_clone(), -one], 0).unsqueeze(0)
    }

    #[test]
    fn cost_curves_peak_where_b_lies_and_the_loss_prefers_the_truth() {
        let (a, b) = (maps(40, 0), maps(40, 12));
        let curves = cost_curves(&a, &b);
        assert_eq!(curves.size(), [1, 2, 79]);
        // Shift s is at index s + 39. Over the shifts that share at least half (the pattern
        // repeats every 17 columns, so a sliver matches too), both maps peak at B's true
        // place, column 12.
        for k in 0..2 {
            let half = curves.get(0).get(k).narrow(0, 19, 41);
            assert_eq!(half.argmax(0, false).int64_value(&[]) + 19 - 39, 12);
        }
        let at = |c: i64| {
            correlation_loss(&a, &b, &Tensor::from_slice(&[c]), 20.0, 0.5).double_value(&[])
        };
        assert!(at(12) < at(5) && at(12) < at(-10));
    }

    /// One map of `columns` columns, `value(c)` at every row of column `c`.
    fn map(columns: usize, value: impl Fn(usize) -> f32) -> SubmapImage {
        SubmapImage {
            rows: 4,
            sample_interval_ns: 0.4,
            columns,
            data: (0..columns).flat_map(|c| [value(c); 4]).collect(),
        }
    }

    #[test]
    fn repeating_ground_leaves_the_peak_no_margin_over_its_aliases() {
        // Bars every 10 columns, and the same with one stone among them.
        let bars = |c: usize| if c % 10 == 0 { 1.0 } else { 0.0 };
        let stone = |c: usize| bars(c) + if c == 37 { 2.0 } else { 0.0 };
        let (a, b) = (map(60, bars), map(60, |c| bars(c + 4)));
        let periodic = CorrelationFeatures::new(&[a], &[b], 0.02, 0.5, None);
        let (a, b) = (map(60, stone), map(60, |c| stone(c + 4)));
        let unique = CorrelationFeatures::new(&[a], &[b], 0.02, 0.5, None);
        assert!((unique.shifts_m[0] - 0.08).abs() < 1e-12, "{unique:?}");
        assert!(periodic.margins[0] < 0.05, "{periodic:?}");
        assert!(unique.margins[0] > 0.3, "{unique:?}");
        assert_eq!(unique.overlap_inputs()[2], unique.margins[0] as f32);
    }
}
