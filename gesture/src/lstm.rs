//! Early hand-shape prediction with an LSTM (paper eq 36-43): train with candle, infer without it.
//!
//! ```text
//!  window (T x D raw features) ─> (x - mean) / std ─> LSTM (H hidden, gates i f g o) ─> h_T
//!                                                     ─> linear (C x H) ─> softmax over classes
//! ```
//!
//! * [`fit`] trains with `candle-nn`'s LSTM and AdamW on the CPU. The initial weights
//!   (PyTorch's `U(-1/sqrt(H), 1/sqrt(H))`) and the batch order come from a `ChaCha8Rng` seeded by
//!   [`LstmParams::seed`]; candle's own initialisers use an unseeded generator, so every variable
//!   is overwritten before the first step. Same seed and data, same model bytes. The learning
//!   rate follows [`LrSchedule`] (a cosine decay by default), optional dropout on the last
//!   hidden state draws its masks from the same generator, and [`fit_resampled`] takes fresh
//!   windows for each epoch (new throws from the generator).
//! * [`LstmModel`] runs inference in plain `f32` loops over the trained weights: one step is
//!   `4H x (D + H)` multiply-adds over `[W_ih | W_hh]` rows (the recurrent half skipped on the
//!   first step, where h = 0), and this avoids candle's per-operation allocations in the
//!   per-frame path. A unit test checks it against candle's `LSTM::step` on the same weights.
//! * [`LstmModel::to_bytes`] writes a safetensors file (tensors `input_mean`, `input_std`,
//!   `lstm.weight_ih` `[4H, D]`, `lstm.weight_hh` `[4H, H]`, `lstm.bias` `[4H]` (= b_ih + b_hh),
//!   `head.weight` `[C, H]`, `head.bias` `[C]`, all F32, gate order i, f, g, o as in PyTorch) with
//!   one metadata entry, `farhand_gesture`, holding [`ModelMeta`] as JSON.

use crate::GestureError;
use crate::dataset::SequenceSet;
use crate::features::{FeatureSet, FrameConvention};
use candle_core::{DType, Device, Tensor};
use candle_nn::{LSTMConfig, Module, Optimizer, RNN, VarBuilder, VarMap};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Largest hidden size accepted (by [`LstmParams::check`] and when loading).
pub const MAX_HIDDEN: usize = 1024;
/// Largest per-frame input accepted.
pub const MAX_DIM: usize = 4096;
/// Largest number of classes accepted.
pub const MAX_CLASSES: usize = 64;
/// Longest window accepted.
pub const MAX_SEQ_LEN: usize = 64;
const META_KEY: &str = "farhand_gesture";

/// Training hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LstmParams {
    /// Hidden units (the paper's 100).
    pub hidden: usize,
    /// Passes over the training windows.
    pub epochs: usize,
    /// Windows per AdamW step.
    pub batch_size: usize,
    /// AdamW learning rate.
    pub learning_rate: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// Seed of the initial weights and batch order.
    pub seed: u64,
    /// How the learning rate changes over the steps (files written before the field existed
    /// were trained at a constant rate).
    #[serde(default)]
    pub schedule: LrSchedule,
    /// Dropout rate on the last hidden state during training (inverted dropout: kept units are
    /// scaled by `1 / (1 - p)`; inference uses every unit). The masks come from the seeded
    /// generator, so training stays deterministic. Files without the field were trained without.
    #[serde(default)]
    pub dropout: f32,
}

/// Learning-rate schedule of [`fit`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// `learning_rate` at every step.
    #[default]
    Constant,
    /// Half a cosine from `learning_rate` at the first step down to zero after the last
    /// (`lr_k = lr * (1 + cos(pi * k / steps)) / 2`): large steps early, and small ones at the
    /// end so that the final weights are not taken from the middle of a noisy step.
    Cosine,
}

impl LrSchedule {
    /// Learning rate at step `k` of `steps` for a base rate `lr`.
    pub fn rate(self, lr: f64, k: usize, steps: usize) -> f64 {
        match self {
            LrSchedule::Constant => lr,
            LrSchedule::Cosine => {
                let x = k as f64 / steps.max(1) as f64;
                lr * 0.5 * (1.0 + (std::f64::consts::PI * x.min(1.0)).cos())
            }
        }
    }
}

impl Default for LstmParams {
    fn default() -> Self {
        LstmParams {
            hidden: 100,
            epochs: 12,
            batch_size: 64,
            learning_rate: 3e-3,
            weight_decay: 1e-4,
            seed: 0,
            schedule: LrSchedule::Cosine,
            dropout: 0.0,
        }
    }
}

impl LstmParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<(), GestureError> {
        if !(1..=MAX_HIDDEN).contains(&self.hidden) {
            return Err(GestureError::InvalidParam(format!(
                "hidden must be in 1..={MAX_HIDDEN}"
            )));
        }
        if !(1..=10_000).contains(&self.epochs) || !(1..=65_536).contains(&self.batch_size) {
            return Err(GestureError::InvalidParam(
                "epochs must be in 1..=10000 and batch_size in 1..=65536".into(),
            ));
        }
        let lr_ok = self.learning_rate.is_finite() && self.learning_rate > 0.0;
        let wd_ok = self.weight_decay.is_finite() && self.weight_decay >= 0.0;
        if !(0.0..0.95).contains(&self.dropout) {
            return Err(GestureError::InvalidParam(
                "dropout must be in [0, 0.95)".into(),
            ));
        }
        if !(lr_ok && wd_ok) {
            return Err(GestureError::InvalidParam(
                "learning_rate must be positive and weight_decay non-negative".into(),
            ));
        }
        Ok(())
    }
}

/// What a model's input vectors are.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum InputKind {
    /// WebXR hand features ([`crate::features`]).
    Hand3d {
        /// Selected features.
        feature_set: FeatureSet,
        /// Palm-frame convention.
        convention: FrameConvention,
    },
    /// 2-D MediaPipe landmark features ([`crate::keypoint`]).
    Keypoint2d,
}

/// Description stored with the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Class names in output order.
    pub classes: Vec<String>,
    /// Input description.
    pub input: InputKind,
    /// Frames per window the model was trained on.
    pub seq_len: usize,
    /// Features per frame.
    pub dim: usize,
    /// Hidden units.
    pub hidden: usize,
    /// Seconds between frames the model expects (0 for static samples).
    pub frame_interval: f32,
    /// The training parameters.
    pub params: LstmParams,
}

/// What [`fit`] needs besides the data.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    /// Class names in output order (labels index them).
    pub classes: Vec<String>,
    /// Input description.
    pub input: InputKind,
    /// Seconds between frames.
    pub frame_interval: f32,
}

/// Training summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainMetrics {
    /// Training windows (of the first epoch when later epochs are resampled).
    pub samples: usize,
    /// Windows trained on over all epochs (`samples x epochs` without resampling).
    #[serde(default)]
    pub windows_seen: usize,
    /// AdamW steps taken.
    pub steps: usize,
    /// Mean cross-entropy of each epoch.
    pub loss_per_epoch: Vec<f32>,
    /// Accuracy of the final model on the training windows.
    pub train_accuracy: f64,
}

/// A trained LSTM classifier.
#[derive(Debug, Clone, PartialEq)]
pub struct LstmModel {
    meta: ModelMeta,
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    std: Vec<f32>,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    /// `[W_ih | W_hh]` row by row (`4H x (D + H)`), the layout the step reads.
    w_cat: Vec<f32>,
    bias: Vec<f32>,
    w_out: Vec<f32>,
    b_out: Vec<f32>,
}

/// Recurrent state of [`LstmModel::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct LstmState {
    /// Hidden output `h`.
    pub h: Vec<f32>,
    /// Cell `c`.
    pub c: Vec<f32>,
    gates: Vec<f32>,
    /// `[normalised x | h_{t-1}]`.
    xh: Vec<f32>,
    /// No step taken yet (h = 0, so the recurrent product is skipped).
    fresh: bool,
}

#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = (acc[0] + acc[4]) + (acc[1] + acc[5]) + (acc[2] + acc[6]) + (acc[3] + acc[7]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `tanh` through one `exp` (faster than `f32::tanh`; within 1e-6 of it).
#[inline]
fn tanh(x: f32) -> f32 {
    2.0 * sigmoid(2.0 * x) - 1.0
}

fn concat_rows(w_ih: &[f32], w_hh: &[f32], d: usize, h: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(w_ih.len() + w_hh.len());
    for (a, b) in w_ih.chunks_exact(d).zip(w_hh.chunks_exact(h)) {
        out.extend_from_slice(a);
        out.extend_from_slice(b);
    }
    out
}

fn softmax(logits: &mut [f32]) {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for v in logits.iter_mut() {
        *v = (*v - m).exp();
        sum += *v;
    }
    for v in logits.iter_mut() {
        *v /= sum;
    }
}

impl LstmModel {
    /// The stored description.
    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.b_out.len()
    }

    /// A zero state.
    pub fn zero_state(&self) -> LstmState {
        let h = self.meta.hidden;
        LstmState {
            h: vec![0.0; h],
            c: vec![0.0; h],
            gates: vec![0.0; 4 * h],
            xh: vec![0.0; self.meta.dim + h],
            fresh: true,
        }
    }

    /// One LSTM step (eq 38-43) on a raw (unnormalised) frame vector of length `dim`.
    pub fn step(&self, state: &mut LstmState, frame: &[f32]) -> Result<(), GestureError> {
        let d = self.meta.dim;
        let h = self.meta.hidden;
        if frame.len() != d {
            return Err(GestureError::Data(format!(
                "frame has {} features, the model expects {d}",
                frame.len()
            )));
        }
        if frame.iter().any(|v| !v.is_finite()) {
            return Err(GestureError::Data("non-finite feature".into()));
        }
        if state.h.len() != h
            || state.c.len() != h
            || state.gates.len() != 4 * h
            || state.xh.len() != d + h
        {
            return Err(GestureError::Data(
                "state does not belong to this model".into(),
            ));
        }
        for ((x, f), (m, s)) in state.xh[..d]
            .iter_mut()
            .zip(frame)
            .zip(self.mean.iter().zip(&self.inv_std))
        {
            *x = (f - m) * s;
        }
        state.xh[d..].copy_from_slice(&state.h);
        let row = d + h;
        let used = if state.fresh { d } else { row };
        for (r, g) in state.gates.iter_mut().enumerate() {
            *g = self.bias[r] + dot(&self.w_cat[r * row..r * row + used], &state.xh[..used]);
        }
        for k in 0..h {
            let i = sigmoid(state.gates[k]);
            let f = sigmoid(state.gates[h + k]);
            let g = tanh(state.gates[2 * h + k]);
            let o = sigmoid(state.gates[3 * h + k]);
            state.c[k] = f * state.c[k] + i * g;
            state.h[k] = o * tanh(state.c[k]);
        }
        state.fresh = false;
        Ok(())
    }

    /// Class probabilities from a state (the softmax head).
    pub fn head(&self, state: &LstmState) -> Vec<f32> {
        let h = self.meta.hidden;
        let mut logits: Vec<f32> = (0..self.classes())
            .map(|c| self.b_out[c] + dot(&self.w_out[c * h..(c + 1) * h], &state.h))
            .collect();
        softmax(&mut logits);
        logits
    }

    /// Class probabilities of a window of `k * dim` floats (`1 <= k <= 64`, normally `seq_len`).
    pub fn predict_proba(&self, window: &[f32]) -> Result<Vec<f32>, GestureError> {
        let d = self.meta.dim;
        if window.is_empty() || !window.len().is_multiple_of(d) || window.len() / d > MAX_SEQ_LEN {
            return Err(GestureError::Data(format!(
                "window of {} floats is not 1..={MAX_SEQ_LEN} frames of {d}",
                window.len()
            )));
        }
        let mut state = self.zero_state();
        for frame in window.chunks_exact(d) {
            self.step(&mut state, frame)?;
        }
        Ok(self.head(&state))
    }

    /// Most likely class index and its probability.
    pub fn predict(&self, window: &[f32]) -> Result<(usize, f32), GestureError> {
        let p = self.predict_proba(window)?;
        Ok(argmax(&p))
    }

    /// Confusion matrix on a labelled set.
    pub fn evaluate(&self, data: &SequenceSet) -> Result<crate::metrics::Confusion, GestureError> {
        data.check()?;
        let mut conf = crate::metrics::Confusion::new(self.classes());
        for i in 0..data.len() {
            let (p, _) = self.predict(data.window(i))?;
            conf.add(data.labels[i] as usize, p);
        }
        Ok(conf)
    }

    /// Serialises to safetensors bytes (see the module docs for the layout).
    pub fn to_bytes(&self) -> Result<Vec<u8>, GestureError> {
        let h = self.meta.hidden;
        let d = self.meta.dim;
        let c = self.classes();
        let le = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let blobs: Vec<(&str, Vec<usize>, Vec<u8>)> = vec![
            ("input_mean", vec![d], le(&self.mean)),
            ("input_std", vec![d], le(&self.std)),
            ("lstm.weight_ih", vec![4 * h, d], le(&self.w_ih)),
            ("lstm.weight_hh", vec![4 * h, h], le(&self.w_hh)),
            ("lstm.bias", vec![4 * h], le(&self.bias)),
            ("head.weight", vec![c, h], le(&self.w_out)),
            ("head.bias", vec![c], le(&self.b_out)),
        ];
        let mut views = Vec::new();
        for (name, shape, bytes) in &blobs {
            let v = TensorView::new(Dtype::F32, shape.clone(), bytes)
                .map_err(|e| GestureError::Model(e.to_string()))?;
            views.push((name.to_string(), v));
        }
        let meta =
            serde_json::to_string(&self.meta).map_err(|e| GestureError::Model(e.to_string()))?;
        let info = HashMap::from([(META_KEY.to_string(), meta)]);
        safetensors::serialize(views, Some(info)).map_err(|e| GestureError::Model(e.to_string()))
    }

    /// Reads [`LstmModel::to_bytes`]'s format, checking every shape.
    pub fn from_bytes(bytes: &[u8]) -> Result<LstmModel, GestureError> {
        let bad = |m: String| GestureError::Model(m);
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
        let meta_json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(META_KEY))
            .ok_or_else(|| bad(format!("no `{META_KEY}` metadata")))?;
        let meta: ModelMeta = serde_json::from_str(meta_json).map_err(|e| bad(e.to_string()))?;
        let (h, d, c) = (meta.hidden, meta.dim, meta.classes.len());
        if !(1..=MAX_HIDDEN).contains(&h)
            || !(1..=MAX_DIM).contains(&d)
            || !(2..=MAX_CLASSES).contains(&c)
            || !(1..=MAX_SEQ_LEN).contains(&meta.seq_len)
        {
            return Err(bad("sizes out of range".into()));
        }
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        let get = |name: &str, shape: &[usize]| -> Result<Vec<f32>, GestureError> {
            let t = st.tensor(name).map_err(|e| bad(format!("{name}: {e}")))?;
            if t.dtype() != Dtype::F32 || t.shape() != shape {
                return Err(bad(format!(
                    "{name}: expected F32 {shape:?}, got {:?} {:?}",
                    t.dtype(),
                    t.shape()
                )));
            }
            let v: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if v.iter().any(|x| !x.is_finite()) {
                return Err(bad(format!("{name}: non-finite value")));
            }
            Ok(v)
        };
        let std = get("input_std", &[d])?;
        if std.iter().any(|&s| s <= 0.0) {
            return Err(bad("input_std must be positive".into()));
        }
        let w_ih = get("lstm.weight_ih", &[4 * h, d])?;
        let w_hh = get("lstm.weight_hh", &[4 * h, h])?;
        Ok(LstmModel {
            mean: get("input_mean", &[d])?,
            inv_std: std.iter().map(|s| 1.0 / s).collect(),
            std,
            w_cat: concat_rows(&w_ih, &w_hh, d, h),
            w_ih,
            w_hh,
            bias: get("lstm.bias", &[4 * h])?,
            w_out: get("head.weight", &[c, h])?,
            b_out: get("head.bias", &[c])?,
            meta,
        })
    }
}

/// Index and value of the largest entry (first on ties; `(0, NaN)` never happens for softmax).
pub fn argmax(p: &[f32]) -> (usize, f32) {
    let mut best = (0, f32::NEG_INFINITY);
    for (i, &v) in p.iter().enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best
}

fn normalisation(data: &SequenceSet) -> (Vec<f32>, Vec<f32>) {
    let d = data.dim;
    let frames = data.inputs.len() / d;
    let mut mean = vec![0f64; d];
    let mut sq = vec![0f64; d];
    for f in data.inputs.chunks_exact(d) {
        for k in 0..d {
            mean[k] += f64::from(f[k]);
            sq[k] += f64::from(f[k]) * f64::from(f[k]);
        }
    }
    let n = frames.max(1) as f64;
    let mut std = vec![1f32; d];
    let mut mu = vec![0f32; d];
    for k in 0..d {
        let m = mean[k] / n;
        let var = (sq[k] / n - m * m).max(0.0);
        mu[k] = m as f32;
        let s = var.sqrt() as f32;
        std[k] = if s > 1e-6 { s } else { 1.0 };
    }
    (mu, std)
}

fn uniform(rng: &mut ChaCha8Rng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-bound..bound)).collect()
}

/// Trains an LSTM classifier on `data` (labels index `spec.classes`).
pub fn fit(
    params: &LstmParams,
    data: &SequenceSet,
    spec: &ModelSpec,
) -> Result<(LstmModel, TrainMetrics), GestureError> {
    fit_resampled(params, data, spec, |_| Ok(None))
}

fn check_set(data: &SequenceSet, c: usize) -> Result<(), GestureError> {
    data.check()?;
    if data.is_empty() {
        return Err(GestureError::Data("no training windows".into()));
    }
    if data.labels.iter().any(|&l| l as usize >= c) {
        return Err(GestureError::Data("a label is not a class index".into()));
    }
    if data.inputs.iter().any(|v| !v.is_finite()) {
        return Err(GestureError::Data("non-finite training feature".into()));
    }
    Ok(())
}

fn normalise(data: &SequenceSet, mean: &[f32], std: &[f32]) -> Vec<f32> {
    data.inputs
        .chunks_exact(data.dim)
        .flat_map(|f| {
            f.iter()
                .zip(mean.iter().zip(std))
                .map(|(x, (m, s))| (x - m) / s)
        })
        .collect()
}

/// [`fit`] with fresh windows for later epochs: before each epoch `e >= 1`, `resample(e)` may
/// return a new set (same window length and features) that replaces the current one, or `None`
/// to keep it. The input normalisation and the reported training accuracy come from `first`.
/// With a generator behind `resample`, every epoch sees new throws at the same cost per step,
/// so the network cannot memorise the noise of a fixed sample.
pub fn fit_resampled<F>(
    params: &LstmParams,
    first: &SequenceSet,
    spec: &ModelSpec,
    mut resample: F,
) -> Result<(LstmModel, TrainMetrics), GestureError>
where
    F: FnMut(usize) -> Result<Option<SequenceSet>, GestureError>,
{
    params.check()?;
    let data = first;
    let (t, d, h, c) = (data.seq_len, data.dim, params.hidden, spec.classes.len());
    if !(1..=MAX_SEQ_LEN).contains(&t)
        || !(1..=MAX_DIM).contains(&d)
        || !(2..=MAX_CLASSES).contains(&c)
    {
        return Err(GestureError::InvalidParam(
            "window, feature or class count out of range".into(),
        ));
    }
    check_set(data, c)?;
    let (mean, std) = normalisation(data);
    let mut normed = normalise(data, &mean, &std);
    let mut labels = data.labels.clone();

    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let lstm = candle_nn::lstm(d, h, LSTMConfig::default(), vb.pp("lstm"))?;
    let head = candle_nn::linear(h, c, vb.pp("head"))?;
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let k = 1.0 / (h as f32).sqrt();
    let init: [(&str, Vec<usize>); 6] = [
        ("lstm.weight_ih_l0", vec![4 * h, d]),
        ("lstm.weight_hh_l0", vec![4 * h, h]),
        ("lstm.bias_ih_l0", vec![4 * h]),
        ("lstm.bias_hh_l0", vec![4 * h]),
        ("head.weight", vec![c, h]),
        ("head.bias", vec![c]),
    ];
    let mut varmap = varmap;
    for (name, shape) in init {
        let n = shape.iter().product();
        let v = Tensor::from_vec(uniform(&mut rng, n, k), shape, &dev)?;
        varmap.set_one(name, &v)?;
    }
    let mut opt = candle_nn::AdamW::new(
        varmap.all_vars(),
        candle_nn::ParamsAdamW {
            lr: params.learning_rate,
            weight_decay: params.weight_decay,
            ..candle_nn::ParamsAdamW::default()
        },
    )?;

    let total_steps = params.epochs * data.len().div_ceil(params.batch_size);
    let mut loss_per_epoch = Vec::with_capacity(params.epochs);
    let mut steps = 0;
    let mut samples = 0;
    let w = t * d;
    let mut buf = Vec::with_capacity(params.batch_size * w);
    let mut lab = Vec::with_capacity(params.batch_size);
    for epoch in 0..params.epochs {
        if epoch > 0
            && let Some(next) = resample(epoch)?
        {
            if next.seq_len != t || next.dim != d {
                return Err(GestureError::Data(format!(
                    "resampled windows are {} x {}, expected {t} x {d}",
                    next.seq_len, next.dim
                )));
            }
            check_set(&next, c)?;
            normed = normalise(&next, &mean, &std);
            labels = next.labels;
        }
        let n = labels.len();
        samples += n;
        let mut order: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        let mut total = 0f64;
        for batch in order.chunks(params.batch_size) {
            buf.clear();
            lab.clear();
            for &i in batch {
                buf.extend_from_slice(&normed[i * w..(i + 1) * w]);
                lab.push(labels[i]);
            }
            let x = Tensor::from_slice(&buf, (batch.len(), t, d), &dev)?;
            let y = Tensor::from_slice(&lab, batch.len(), &dev)?;
            let states = lstm.seq(&x)?;
            let last = states
                .last()
                .ok_or_else(|| GestureError::Backend("empty sequence".into()))?;
            let hidden = if params.dropout > 0.0 {
                let keep = 1.0 - params.dropout;
                let mask: Vec<f32> = (0..batch.len() * h)
                    .map(|_| {
                        if rng.random::<f32>() < keep {
                            1.0 / keep
                        } else {
                            0.0
                        }
                    })
                    .collect();
                last.h()
                    .mul(&Tensor::from_vec(mask, (batch.len(), h), &dev)?)?
            } else {
                last.h().clone()
            };
            let logits = head.forward(&hidden)?;
            let loss = candle_nn::loss::cross_entropy(&logits, &y)?;
            opt.set_learning_rate(
                params
                    .schedule
                    .rate(params.learning_rate, steps, total_steps),
            );
            opt.backward_step(&loss)?;
            total += f64::from(loss.to_scalar::<f32>()?) * batch.len() as f64;
            steps += 1;
        }
        loss_per_epoch.push((total / n as f64) as f32);
    }

    let take = |name: &str| -> Result<Vec<f32>, GestureError> {
        let vars = varmap
            .data()
            .lock()
            .map_err(|_| GestureError::Backend("variable map poisoned".into()))?;
        let v = vars
            .get(name)
            .ok_or_else(|| GestureError::Backend(format!("missing variable {name}")))?;
        Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?)
    };
    let b_ih = take("lstm.bias_ih_l0")?;
    let w_ih = take("lstm.weight_ih_l0")?;
    let w_hh = take("lstm.weight_hh_l0")?;
    let b_hh = take("lstm.bias_hh_l0")?;
    let model = LstmModel {
        meta: ModelMeta {
            classes: spec.classes.clone(),
            input: spec.input,
            seq_len: t,
            dim: d,
            hidden: h,
            frame_interval: spec.frame_interval,
            params: params.clone(),
        },
        inv_std: std.iter().map(|s| 1.0 / s).collect(),
        mean,
        std,
        w_cat: concat_rows(&w_ih, &w_hh, d, h),
        w_ih,
        w_hh,
        bias: b_ih.iter().zip(&b_hh).map(|(a, b)| a + b).collect(),
        w_out: take("head.weight")?,
        b_out: take("head.bias")?,
    };
    if model
        .w_ih
        .iter()
        .chain(&model.w_hh)
        .chain(&model.w_out)
        .any(|v| !v.is_finite())
    {
        return Err(GestureError::Backend(
            "training diverged (non-finite weights)".into(),
        ));
    }
    // accuracy on the first epoch's windows (also the fixed set of a plain `fit`)
    let train_accuracy = model.evaluate(data)?.accuracy();
    Ok((
        model,
        TrainMetrics {
            samples: data.len(),
            windows_seen: samples,
            steps,
            loss_per_epoch,
            train_accuracy,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two classes: a ramp up or a ramp down in feature 0, plus a noise feature.
    fn toy(n: usize, seed: u64) -> SequenceSet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut set = SequenceSet::new(4, 2);
        for i in 0..n {
            let label = (i % 2) as u32;
            let sign = if label == 0 { 1.0 } else { -1.0 };
            let w: Vec<f32> = (0..4)
                .flat_map(|t| {
                    [
                        sign * t as f32 * 0.5 + rng.random_range(-0.3f32..0.3),
                        rng.random_range(-1f32..1.0),
                    ]
                })
                .collect();
            set.push(&w, label, 1.0, i as u32).unwrap();
        }
        set
    }

    fn spec() -> ModelSpec {
        ModelSpec {
            classes: vec!["up".into(), "down".into()],
            input: InputKind::Keypoint2d,
            frame_interval: 0.05,
        }
    }

    fn tiny(seed: u64) -> LstmParams {
        LstmParams {
            hidden: 8,
            epochs: 15,
            batch_size: 16,
            learning_rate: 0.02,
            weight_decay: 0.0,
            seed,
            schedule: LrSchedule::Cosine,
            dropout: 0.0,
        }
    }

    #[test]
    fn learns_a_separable_toy_problem() {
        let (model, m) = fit(&tiny(1), &toy(96, 1), &spec()).unwrap();
        assert!(m.loss_per_epoch.last().unwrap() < &m.loss_per_epoch[0]);
        let acc = model.evaluate(&toy(64, 2)).unwrap().accuracy();
        assert!(acc > 0.95, "held-out accuracy {acc}");
    }

    #[test]
    fn cosine_schedule_decays_from_the_rate_to_zero() {
        let s = LrSchedule::Cosine;
        assert!((s.rate(0.01, 0, 100) - 0.01).abs() < 1e-15);
        assert!((s.rate(0.01, 50, 100) - 0.005).abs() < 1e-12);
        assert!(s.rate(0.01, 100, 100).abs() < 1e-15);
        let rates: Vec<f64> = (0..=100).map(|k| s.rate(0.01, k, 100)).collect();
        assert!(rates.windows(2).all(|w| w[1] <= w[0]));
        assert_eq!(LrSchedule::Constant.rate(0.01, 99, 100), 0.01);
    }

    #[test]
    fn dropout_training_is_deterministic_and_checked() {
        let data = toy(48, 3);
        let p = LstmParams {
            dropout: 0.3,
            ..tiny(7)
        };
        let a = fit(&p, &data, &spec()).unwrap().0.to_bytes().unwrap();
        let b = fit(&p, &data, &spec()).unwrap().0.to_bytes().unwrap();
        let c = fit(&tiny(7), &data, &spec()).unwrap().0.to_bytes().unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let bad = LstmParams {
            dropout: 1.0,
            ..tiny(7)
        };
        assert!(bad.check().is_err());
    }

    #[test]
    fn meta_without_the_newer_fields_reads_as_constant_rate_without_dropout() {
        let old = r#"{"hidden":100,"epochs":20,"batch_size":64,"learning_rate":0.003,"weight_decay":0.0001,"seed":0}"#;
        let p: LstmParams = serde_json::from_str(old).unwrap();
        assert_eq!(p.schedule, LrSchedule::Constant);
        assert_eq!(p.dropout, 0.0);
    }

    #[test]
    fn same_seed_same_bytes_other_seed_other_bytes() {
        let data = toy(48, 3);
        let a = fit(&tiny(7), &data, &spec()).unwrap().0.to_bytes().unwrap();
        let b = fit(&tiny(7), &data, &spec()).unwrap().0.to_bytes().unwrap();
        let c = fit(&tiny(8), &data, &spec()).unwrap().0.to_bytes().unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn bytes_round_trip_and_bad_bytes_are_errors() {
        let (model, _) = fit(&tiny(1), &toy(32, 1), &spec()).unwrap();
        let bytes = model.to_bytes().unwrap();
        let back = LstmModel::from_bytes(&bytes).unwrap();
        assert_eq!(back, model);
        assert!(LstmModel::from_bytes(&bytes[..bytes.len() / 2]).is_err());
        assert!(LstmModel::from_bytes(b"not a model").is_err());
        assert!(model.predict_proba(&[0.0; 3]).is_err());
        assert!(model.predict_proba(&[f32::NAN; 8]).is_err());
    }

    #[test]
    fn plain_inference_matches_candle_lstm() {
        let (model, _) = fit(&tiny(5), &toy(32, 5), &spec()).unwrap();
        let window: Vec<f32> = toy(1, 9).inputs;
        let ours = model.predict_proba(&window).unwrap();
        // candle on the same weights
        let dev = Device::Cpu;
        let (h, d) = (model.meta.hidden, model.meta.dim);
        let mk = |v: &Vec<f32>, s: Vec<usize>| Tensor::from_vec(v.clone(), s, &dev).unwrap();
        let ts = HashMap::from([
            ("weight_ih_l0".to_string(), mk(&model.w_ih, vec![4 * h, d])),
            ("weight_hh_l0".to_string(), mk(&model.w_hh, vec![4 * h, h])),
            ("bias_ih_l0".to_string(), mk(&model.bias, vec![4 * h])),
            ("bias_hh_l0".to_string(), mk(&vec![0.0; 4 * h], vec![4 * h])),
        ]);
        let vb = VarBuilder::from_tensors(ts, DType::F32, &dev);
        let lstm = candle_nn::lstm(d, h, LSTMConfig::default(), vb).unwrap();
        let normed: Vec<f32> = window
            .chunks_exact(d)
            .flat_map(|f| {
                (0..d)
                    .map(|k| (f[k] - model.mean[k]) / model.std[k])
                    .collect::<Vec<_>>()
            })
            .collect();
        let x = Tensor::from_vec(normed, (1, 4, d), &dev).unwrap();
        let states = lstm.seq(&x).unwrap();
        let hs = states
            .last()
            .unwrap()
            .h()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let mut logits: Vec<f32> = (0..2)
            .map(|c| {
                model.b_out[c]
                    + hs.iter()
                        .zip(&model.w_out[c * h..(c + 1) * h])
                        .map(|(a, b)| a * b)
                        .sum::<f32>()
            })
            .collect();
        softmax(&mut logits);
        for (a, b) in ours.iter().zip(&logits) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn bad_params_and_labels_are_rejected() {
        let mut p = tiny(0);
        p.hidden = 0;
        assert!(fit(&p, &toy(8, 0), &spec()).is_err());
        let mut data = toy(8, 0);
        data.labels[0] = 5;
        assert!(fit(&tiny(0), &data, &spec()).is_err());
        assert!(fit(&tiny(0), &SequenceSet::new(4, 2), &spec()).is_err());
    }

    #[test]
    fn a_set_whose_fields_disagree_is_refused() {
        // a set is plain data (and serde): one more label than windows of inputs made `fit`
        // and `evaluate` slice past the inputs' end, a panic
        let mut data = toy(8, 0);
        data.labels.push(0);
        data.progress.push(1.0);
        data.group.push(8);
        assert!(matches!(
            fit(&tiny(0), &data, &spec()),
            Err(GestureError::Data(m)) if m.contains("disagree")
        ));
        let (model, _) = fit(&tiny(0), &toy(8, 0), &spec()).unwrap();
        assert!(matches!(model.evaluate(&data), Err(GestureError::Data(_))));
        // sizes whose product overflows (`push` multiplied them)
        let mut huge = SequenceSet::new(usize::MAX, 2);
        assert!(huge.push(&[0.0; 4], 0, 1.0, 0).is_err());
        assert!(huge.check().is_err());
    }
}
