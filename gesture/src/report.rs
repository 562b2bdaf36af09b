//! The paper's evaluations as library functions returning serialisable results:
//! accuracy per feature set and combination on held-out synthetic players (Figs 10-11),
//! accuracy versus the fraction of the transition seen, and the MediaPipe keypoint evaluation.
//!
//! ```text
//! SynthExperiment ─ players 0..P (train) ─ windows ─ fit ─ model ─┐
//!                 └ players P..P+Q (held out) ─ trials ───────────┴─> completion accuracy,
//!                                                                     early-prediction curve
//! keypoint.csv text ─ parse ─ block split ─ fit (T = 1) ─> MethodReport {"method": "lstm", ...}
//! ```

use crate::dataset::{WindowParams, trial_features, windows_from_trials};
use crate::features::FeatureSet;
use crate::keypoint::{KEYPOINT_CLASSES, keypoint_set, parse_keypoint_csv, split_held_out};
use crate::lstm::{InputKind, LstmModel, LstmParams, ModelSpec, TrainMetrics, fit, fit_resampled};
use crate::metrics::Confusion;
use crate::synth::{Speed, Stage, SynthParams, Trial};
use crate::{GestureError, Shape};
use serde::{Deserialize, Serialize};

/// One method's scores, the row format of `farhand eval gesture --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodReport {
    /// Method name (`lstm`).
    pub method: String,
    /// Fraction correct.
    pub accuracy: f64,
    /// Macro-averaged F1.
    pub macro_f1: f64,
    /// `confusion[true][predicted]`, classes in label order.
    pub confusion: Vec<Vec<u32>>,
}

impl MethodReport {
    /// The row of a confusion matrix.
    pub fn from_confusion(method: &str, c: &Confusion) -> MethodReport {
        MethodReport {
            method: method.to_string(),
            accuracy: c.accuracy(),
            macro_f1: c.macro_f1(),
            confusion: c.counts.clone(),
        }
    }
}

/// A synthetic train / held-out experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthExperiment {
    /// Seed of the players, the throws and the training.
    pub seed: u64,
    /// Training players (indices `0..train_players`).
    pub train_players: u32,
    /// Held-out players (the next indices).
    pub test_players: u32,
    /// Training throws per player, class and speed.
    pub train_repeats: u32,
    /// Held-out throws per player, class and speed.
    pub test_repeats: u32,
    /// Window length, convention and frame interval (the feature set is chosen per run).
    pub window: WindowParams,
    /// LSTM training parameters (its seed is replaced by `seed`).
    pub lstm: LstmParams,
    /// Draw new throws of the training players for every epoch (`SynthParams::draw` = epoch)
    /// instead of repeating the first draw: more data from the generator at the same cost.
    #[serde(default)]
    pub fresh_throws: bool,
}

impl Default for SynthExperiment {
    fn default() -> Self {
        SynthExperiment {
            seed: 0,
            train_players: 24,
            test_players: 5,
            train_repeats: 8,
            test_repeats: 4,
            window: WindowParams::default(),
            lstm: LstmParams {
                epochs: 20,
                ..LstmParams::default()
            },
            fresh_throws: true,
        }
    }
}

impl SynthExperiment {
    fn synth(&self, first: u32, players: u32, repeats: u32, draw: u64) -> SynthParams {
        SynthParams {
            seed: self.seed,
            first_player: first,
            players,
            repeats,
            draw,
            ..SynthParams::default()
        }
    }

    /// The training trials (of the first epoch when `fresh_throws`).
    pub fn train_trials(&self) -> Result<Vec<Trial>, GestureError> {
        self.train_trials_of(0)
    }

    /// The training trials of draw `draw` (the throws of epoch `draw` when `fresh_throws`).
    pub fn train_trials_of(&self, draw: u64) -> Result<Vec<Trial>, GestureError> {
        self.synth(0, self.train_players, self.train_repeats, draw)
            .generate()
    }

    /// The held-out trials (players the training never saw).
    pub fn test_trials(&self) -> Result<Vec<Trial>, GestureError> {
        self.synth(self.train_players, self.test_players, self.test_repeats, 0)
            .generate()
    }

    /// Trains one model on the training players with `feature_set`.
    pub fn train(
        &self,
        feature_set: FeatureSet,
    ) -> Result<(LstmModel, TrainMetrics), GestureError> {
        let window = WindowParams {
            feature_set,
            ..self.window
        };
        let data = windows_from_trials(&self.train_trials()?, &window)?;
        let spec = ModelSpec {
            classes: Shape::ALL.iter().map(|s| s.name().to_string()).collect(),
            input: InputKind::Hand3d {
                feature_set,
                convention: window.convention,
            },
            frame_interval: window.frame_interval,
        };
        let params = LstmParams {
            seed: self.seed,
            ..self.lstm.clone()
        };
        if !self.fresh_throws {
            return fit(&params, &data, &spec);
        }
        fit_resampled(&params, &data, &spec, |epoch| {
            windows_from_trials(&self.train_trials_of(epoch as u64)?, &window).map(Some)
        })
    }
}

/// One bin of the early-prediction curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurveBin {
    /// Upper edge of the bin of "fraction of the transition seen" (bins are `(upto - 0.2, upto]`).
    pub upto: f32,
    /// Accuracy of the windows ending in the bin.
    pub accuracy: f64,
    /// Windows in the bin.
    pub windows: usize,
}

/// Accuracy versus how much of the transition has been seen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EarlyCurve {
    /// Five bins of 20 %.
    pub bins: Vec<CurveBin>,
    /// Mean over transitions of the earliest fraction from which the prediction is right through
    /// completion (a transition never right at completion counts as 1).
    pub mean_first_correct_fraction: f64,
    /// Transitions wrong at completion.
    pub never_correct: usize,
    /// Transitions evaluated.
    pub transitions: usize,
    /// Confusion matrix of the windows ending at completion (classes in [`Shape`] order).
    pub completion: MethodReport,
}

fn model_window(model: &LstmModel) -> Result<WindowParams, GestureError> {
    match model.meta().input {
        InputKind::Hand3d {
            feature_set,
            convention,
        } => Ok(WindowParams {
            seq_len: model.meta().seq_len,
            feature_set,
            convention,
            frame_interval: model.meta().frame_interval,
        }),
        InputKind::Keypoint2d => Err(GestureError::Model("not a 3-D hand model".into())),
    }
}

/// Evaluates a 3-D model on trials: completion accuracy and the early-prediction curve.
pub fn early_curve(model: &LstmModel, trials: &[Trial]) -> Result<EarlyCurve, GestureError> {
    let wp = model_window(model)?;
    let t = wp.seq_len;
    let mut bins = [(0usize, 0usize); 5];
    let mut conf = Confusion::new(Shape::ALL.len());
    let (mut sum_first, mut never, mut count) = (0.0f64, 0usize, 0usize);
    let mut window = Vec::new();
    for trial in trials {
        let feats = trial_features(trial, &wp)?;
        let first = trial.transition_start;
        if first < t {
            return Err(GestureError::InvalidParam(
                "trials need at least T frames before the transition".into(),
            ));
        }
        let mut first_right: Option<f32> = None;
        let mut pred = 0;
        for end in first..=trial.completion_frame() {
            window.clear();
            for f in &feats[end + 1 - t..=end] {
                window.extend_from_slice(f);
            }
            pred = model.predict(&window)?.0;
            let right = pred == trial.target.index();
            let frac = trial.progress_at(end);
            let b = (((frac * 5.0).ceil() as usize).max(1) - 1).min(4);
            bins[b].0 += usize::from(right);
            bins[b].1 += 1;
            if right {
                first_right.get_or_insert(frac);
            } else {
                first_right = None;
            }
        }
        conf.add(trial.target.index(), pred);
        count += 1;
        match first_right {
            Some(f) => sum_first += f64::from(f),
            None => {
                never += 1;
                sum_first += 1.0;
            }
        }
    }
    Ok(EarlyCurve {
        bins: bins
            .iter()
            .enumerate()
            .map(|(i, &(r, n))| CurveBin {
                upto: (i + 1) as f32 * 0.2,
                accuracy: if n == 0 { 0.0 } else { r as f64 / n as f64 },
                windows: n,
            })
            .collect(),
        mean_first_correct_fraction: if count == 0 {
            0.0
        } else {
            sum_first / count as f64
        },
        never_correct: never,
        transitions: count,
        completion: MethodReport::from_confusion("lstm", &conf),
    })
}

/// One window's prediction in [`MissedThrow`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WindowPrediction {
    /// Frame the window ends at.
    pub end: usize,
    /// The paper's stage at that frame.
    pub stage: Stage,
    /// The class the window is trained with ([`Trial::label_at`]).
    pub label: Shape,
    /// The model's class.
    pub predicted: Shape,
    /// Its probability.
    pub confidence: f32,
}

/// A transition the model gets wrong at completion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissedThrow {
    /// Player index.
    pub player: u32,
    /// Shape of the original stage.
    pub start: Shape,
    /// Shape completed.
    pub target: Shape,
    /// Speed class.
    pub speed: Speed,
    /// Frames of the transition.
    pub transition_len: usize,
    /// The prediction at completion.
    pub predicted: Shape,
    /// Every window of the trial.
    pub windows: Vec<WindowPrediction>,
}

/// Completion errors of one group of transitions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorGroup {
    /// Group name, e.g. `rock->none` or `fast`.
    pub group: String,
    /// Transitions in the group.
    pub transitions: usize,
    /// Transitions wrong at completion.
    pub wrong: usize,
}

/// Predictions of the windows ending in one stage, against the completed gesture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRow {
    /// The stage of the window's last frame.
    pub stage: Stage,
    /// Windows (transitions whose start shape differs from the target only).
    pub windows: usize,
    /// Share predicted as the target.
    pub target: f64,
    /// Share predicted as the start shape.
    pub start: f64,
}

/// Where a model's errors on synthetic throws are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReport {
    /// Completion scores.
    pub completion: MethodReport,
    /// Errors by start and target shape.
    pub by_start_target: Vec<ErrorGroup>,
    /// Errors by speed.
    pub by_speed: Vec<ErrorGroup>,
    /// Window predictions by stage.
    pub by_stage: Vec<StageRow>,
    /// The transitions wrong at completion.
    pub missed: Vec<MissedThrow>,
}

/// Lists where `model` goes wrong on `trials`: completion errors by start/target and speed,
/// predictions by stage, and every window of each transition missed at completion.
pub fn error_report(model: &LstmModel, trials: &[Trial]) -> Result<ErrorReport, GestureError> {
    let wp = model_window(model)?;
    let t = wp.seq_len;
    let mut conf = Confusion::new(Shape::ALL.len());
    let mut pairs: Vec<ErrorGroup> = Vec::new();
    let mut speeds: Vec<ErrorGroup> = Speed::ALL
        .iter()
        .map(|s| ErrorGroup {
            group: format!("{s:?}").to_lowercase(),
            transitions: 0,
            wrong: 0,
        })
        .collect();
    let stages = [Stage::Original, Stage::Intermediate, Stage::Completion];
    let mut stage_counts = [(0usize, 0usize, 0usize); 3];
    let mut missed = Vec::new();
    let mut window = Vec::new();
    for trial in trials {
        let feats = trial_features(trial, &wp)?;
        if trial.transition_start < t || trial.completion_frame() >= feats.len() {
            return Err(GestureError::InvalidParam(
                "trials need at least T frames before the transition".into(),
            ));
        }
        let mut windows = Vec::new();
        for end in t..feats.len() {
            window.clear();
            for f in &feats[end + 1 - t..=end] {
                window.extend_from_slice(f);
            }
            let (k, p) = model.predict(&window)?;
            let predicted = Shape::from_index(k).unwrap_or(Shape::None);
            let stage = trial.stage_at(end);
            if trial.start != trial.target && end >= trial.transition_start {
                let c = &mut stage_counts[stages.iter().position(|&s| s == stage).unwrap_or(0)];
                c.0 += 1;
                c.1 += usize::from(predicted == trial.target);
                c.2 += usize::from(predicted == trial.start);
            }
            windows.push(WindowPrediction {
                end,
                stage,
                label: trial.label_at(end),
                predicted,
                confidence: p,
            });
        }
        let at = windows
            .iter()
            .find(|w| w.end == trial.completion_frame())
            .map_or(Shape::None, |w| w.predicted);
        conf.add(trial.target.index(), at.index());
        let wrong = at != trial.target;
        let name = format!("{}->{}", trial.start.name(), trial.target.name());
        match pairs.iter_mut().find(|g| g.group == name) {
            Some(g) => {
                g.transitions += 1;
                g.wrong += usize::from(wrong);
            }
            None => pairs.push(ErrorGroup {
                group: name,
                transitions: 1,
                wrong: usize::from(wrong),
            }),
        }
        if let Some(g) = Speed::ALL
            .iter()
            .position(|&s| s == trial.speed)
            .and_then(|i| speeds.get_mut(i))
        {
            g.transitions += 1;
            g.wrong += usize::from(wrong);
        }
        if wrong {
            missed.push(MissedThrow {
                player: trial.player,
                start: trial.start,
                target: trial.target,
                speed: trial.speed,
                transition_len: trial.transition_len,
                predicted: at,
                windows,
            });
        }
    }
    let share = |a: usize, n: usize| if n == 0 { 0.0 } else { a as f64 / n as f64 };
    Ok(ErrorReport {
        completion: MethodReport::from_confusion("lstm", &conf),
        by_start_target: pairs,
        by_speed: speeds,
        by_stage: stages
            .iter()
            .zip(stage_counts)
            .map(|(&stage, (n, tgt, st))| StageRow {
                stage,
                windows: n,
                target: share(tgt, n),
                start: share(st, n),
            })
            .collect(),
        missed,
    })
}

/// One row of the feature-set comparison (Figs 10-11).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureSetRow {
    /// Feature set name, e.g. `coordinate+length+angle`.
    pub feature_set: String,
    /// Features per frame.
    pub dim: usize,
    /// Held-out accuracy at completion of the transition.
    pub accuracy: f64,
    /// Held-out macro F1 at completion.
    pub macro_f1: f64,
    /// Held-out accuracy at completion over the paper's three classes only (rock, paper and
    /// scissors throws; a prediction of any of the five classes counts).
    pub rps_accuracy: f64,
    /// Mean earliest fraction of the transition from which the prediction stays right.
    pub mean_first_correct_fraction: f64,
    /// Accuracy on the training windows.
    pub train_accuracy: f64,
    /// Held-out confusion at completion, `[true][predicted]` in [`Shape`] order.
    pub confusion: Vec<Vec<u32>>,
}

/// The feature-set comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureSetReport {
    /// The experiment.
    pub experiment: SynthExperiment,
    /// Held-out transitions per row.
    pub test_transitions: usize,
    /// One row per feature set.
    pub rows: Vec<FeatureSetRow>,
}

/// Accuracy over the rows of rock, paper and scissors of a [`Shape`]-ordered confusion matrix.
pub fn rps_accuracy(confusion: &[Vec<u32>]) -> f64 {
    let rows = [Shape::Rock, Shape::Paper, Shape::Scissors].map(Shape::index);
    let total: u32 = rows
        .iter()
        .filter_map(|&r| confusion.get(r))
        .flatten()
        .sum();
    let right: u32 = rows
        .iter()
        .filter_map(|&r| confusion.get(r).and_then(|row| row.get(r)))
        .sum();
    if total == 0 {
        0.0
    } else {
        f64::from(right) / f64::from(total)
    }
}

/// Trains and evaluates one model per feature set (deterministic given the experiment).
pub fn feature_set_report(
    experiment: &SynthExperiment,
    sets: &[FeatureSet],
) -> Result<FeatureSetReport, GestureError> {
    if sets.is_empty() || sets.iter().any(FeatureSet::is_empty) {
        return Err(GestureError::InvalidParam(
            "need non-empty feature sets".into(),
        ));
    }
    let test = experiment.test_trials()?;
    let mut rows = Vec::new();
    for &set in sets {
        let (model, metrics) = experiment.train(set)?;
        let curve = early_curve(&model, &test)?;
        rows.push(FeatureSetRow {
            feature_set: set.name(),
            dim: set.dim(),
            accuracy: curve.completion.accuracy,
            macro_f1: curve.completion.macro_f1,
            rps_accuracy: rps_accuracy(&curve.completion.confusion),
            mean_first_correct_fraction: curve.mean_first_correct_fraction,
            train_accuracy: metrics.train_accuracy,
            confusion: curve.completion.confusion,
        });
    }
    Ok(FeatureSetReport {
        experiment: experiment.clone(),
        test_transitions: test.len(),
        rows,
    })
}

/// The MediaPipe keypoint experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeypointExperiment {
    /// Seed of the split and the training.
    pub seed: u64,
    /// Contiguous blocks per class.
    pub blocks: usize,
    /// Blocks held out per class.
    pub test_blocks: usize,
    /// LSTM parameters (its seed is replaced by `seed`).
    pub lstm: LstmParams,
}

impl Default for KeypointExperiment {
    fn default() -> Self {
        KeypointExperiment {
            seed: 0,
            blocks: 10,
            test_blocks: 2,
            lstm: LstmParams {
                epochs: 30,
                ..LstmParams::default()
            },
        }
    }
}

/// A trained keypoint model with its held-out scores.
#[derive(Debug, Clone)]
pub struct KeypointResult {
    /// The model.
    pub model: LstmModel,
    /// Training summary.
    pub metrics: TrainMetrics,
    /// Held-out scores.
    pub report: MethodReport,
    /// Training rows.
    pub train_rows: usize,
    /// Held-out rows.
    pub test_rows: usize,
}

/// Parses `keypoint.csv` text, splits it, trains the 2-D model and scores the held-out rows.
pub fn train_keypoint(
    csv: &str,
    experiment: &KeypointExperiment,
) -> Result<KeypointResult, GestureError> {
    let rows = parse_keypoint_csv(csv)?;
    let classes = rows
        .iter()
        .map(|r| r.label)
        .max()
        .map_or(0, |m| m as usize + 1)
        .max(2);
    let (tr, te) = split_held_out(
        &rows,
        experiment.blocks,
        experiment.test_blocks,
        experiment.seed,
    )?;
    let train = keypoint_set(&rows, &tr)?;
    let test = keypoint_set(&rows, &te)?;
    let names = (0..classes)
        .map(|i| {
            KEYPOINT_CLASSES
                .get(i)
                .map_or_else(|| format!("class_{i}"), |s| s.to_string())
        })
        .collect();
    let spec = ModelSpec {
        classes: names,
        input: InputKind::Keypoint2d,
        frame_interval: 0.0,
    };
    let params = LstmParams {
        seed: experiment.seed,
        ..experiment.lstm.clone()
    };
    let (model, metrics) = fit(&params, &train, &spec)?;
    let conf = model.evaluate(&test)?;
    Ok(KeypointResult {
        model,
        metrics,
        report: MethodReport::from_confusion("lstm", &conf),
        train_rows: tr.len(),
        test_rows: te.len(),
    })
}

/// `farhand eval gesture --format mediapipe-keypoint`: the rows this crate contributes.
pub fn eval_mediapipe_keypoint(
    csv: &str,
    experiment: &KeypointExperiment,
) -> Result<Vec<MethodReport>, GestureError> {
    Ok(vec![train_keypoint(csv, experiment)?.report])
}

/// Rounds of the finger-guessing game played by synthetic players against a model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GameReport {
    /// Rounds played (one per throw).
    pub rounds: usize,
    /// Rounds the robot won.
    pub robot_wins: usize,
    /// Rounds the operator won.
    pub operator_wins: usize,
    /// Draws.
    pub draws: usize,
    /// Void rounds (no settled rock, paper or scissors).
    pub void: usize,
    /// Rounds the game itself flagged `early` (committed before the classifier was sure of the
    /// operator's final shape).
    pub early: usize,
    /// Paper and scissors throws the robot committed on before the frame that completes the
    /// transition (ground truth from the generator).
    pub committed_before_completion: usize,
    /// Paper and scissors throws committed on, and the mean fraction of their transition seen
    /// at the commit (rock throws are answered at the shoot beat instead).
    pub moving_throws: usize,
    /// Mean fraction of the transition seen when the robot committed on a paper or scissors throw.
    pub mean_commit_fraction: f64,
}

/// Plays one round per throw of held-out synthetic players (rock, paper and scissors targets,
/// starting from a fist held through the countdown) through [`crate::stream::HandStream`] and
/// [`crate::game::Game`], with the model's frame interval as the frame rate.
pub fn game_report(
    model: &LstmModel,
    experiment: &SynthExperiment,
    params: &crate::game::GameParams,
) -> Result<GameReport, GestureError> {
    use crate::game::{Game, GameEvent, Outcome};
    let interval = f64::from(model.meta().frame_interval);
    if interval.is_nan() || interval <= 0.0 {
        return Err(GestureError::Model("not a streaming model".into()));
    }
    // the fist is held through the countdown; the throw starts about on the shoot beat
    let lead = (params.countdown / interval).ceil() as usize + 6;
    let synth = SynthParams {
        seed: experiment.seed,
        first_player: experiment.train_players,
        players: experiment.test_players,
        repeats: experiment.test_repeats,
        targets: vec![Shape::Rock, Shape::Paper, Shape::Scissors],
        pre_frames: lead.clamp(2, 64),
        post_frames: 12,
        relaxed_start: 0.0,
        ..SynthParams::default()
    };
    let trials = synth.generate()?;
    let mut r = GameReport {
        rounds: 0,
        robot_wins: 0,
        operator_wins: 0,
        draws: 0,
        void: 0,
        early: 0,
        committed_before_completion: 0,
        moving_throws: 0,
        mean_commit_fraction: 0.0,
    };
    let mut frac_sum = 0.0;
    for trial in &trials {
        let mut game = Game::new(params.clone())?;
        let mut stream = crate::stream::HandStream::new(trial.handedness);
        let mut commit_frame = None;
        let mut round = None;
        for (i, joints) in trial.frames.iter().enumerate() {
            let t = i as f64 * interval;
            let Some(p) = stream.push(model, t, joints)? else {
                continue;
            };
            match game.update(t, &p.probs)? {
                Some(GameEvent::Committed { .. }) => commit_frame = Some(i),
                Some(GameEvent::RoundOver(done)) => {
                    round = Some(done);
                    break;
                }
                _ => {}
            }
        }
        r.rounds += 1;
        let Some(done) = round else {
            r.void += 1;
            continue;
        };
        match done.outcome {
            Outcome::RobotWins => r.robot_wins += 1,
            Outcome::OperatorWins => r.operator_wins += 1,
            Outcome::Draw => r.draws += 1,
            Outcome::Void => r.void += 1,
        }
        r.early += usize::from(done.early);
        if let Some(i) = commit_frame
            && trial.target != Shape::Rock
            && done.predicted != Shape::Rock
        {
            r.moving_throws += 1;
            r.committed_before_completion += usize::from(i < trial.completion_frame());
            frac_sum += f64::from(trial.progress_at(i));
        }
    }
    if r.moving_throws > 0 {
        r.mean_commit_fraction = frac_sum / r.moving_throws as f64;
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keypoint::tests::synthetic_csv;

    fn tiny() -> SynthExperiment {
        SynthExperiment {
            seed: 3,
            train_players: 2,
            test_players: 1,
            train_repeats: 1,
            test_repeats: 1,
            lstm: LstmParams {
                hidden: 12,
                epochs: 4,
                batch_size: 32,
                learning_rate: 0.01,
                ..LstmParams::default()
            },
            ..SynthExperiment::default()
        }
    }

    #[test]
    fn feature_report_has_a_row_per_set_and_sane_numbers() {
        let sets = [FeatureSet::COORD_LENGTH_ANGLE, FeatureSet::from_mask(4)];
        let r = feature_set_report(&tiny(), &sets).unwrap();
        assert_eq!(r.rows.len(), 2);
        assert_eq!(r.test_transitions, 15);
        for row in &r.rows {
            assert!((0.0..=1.0).contains(&row.accuracy));
            assert!((0.0..=1.0).contains(&row.mean_first_correct_fraction));
        }
        // even a tiny model beats chance (0.2) on the angle features
        assert!(r.rows[1].train_accuracy > 0.4, "{:?}", r.rows[1]);
        assert!(feature_set_report(&tiny(), &[]).is_err());
        let c = vec![
            vec![9, 1, 0, 0, 0],
            vec![0, 10, 0, 0, 0],
            vec![0, 0, 10, 0, 0],
            vec![0, 0, 0, 1, 9],
            vec![5; 5],
        ];
        assert!((rps_accuracy(&c) - 29.0 / 30.0).abs() < 1e-12);
    }

    #[test]
    fn early_curve_bins_cover_every_transition_window() {
        let exp = tiny();
        let (model, _) = exp.train(FeatureSet::from_mask(6)).unwrap();
        let test = exp.test_trials().unwrap();
        let c = early_curve(&model, &test).unwrap();
        let windows: usize = c.bins.iter().map(|b| b.windows).sum();
        let expected: usize = test.iter().map(|t| t.transition_len).sum();
        assert_eq!(windows, expected);
        assert_eq!(c.transitions, test.len());
        assert_eq!(
            c.completion.confusion.iter().flatten().sum::<u32>() as usize,
            test.len()
        );
    }

    #[test]
    fn error_report_accounts_for_every_transition() {
        let exp = tiny();
        let (model, _) = exp.train(FeatureSet::from_mask(6)).unwrap();
        let test = exp.test_trials().unwrap();
        let r = error_report(&model, &test).unwrap();
        let curve = early_curve(&model, &test).unwrap();
        assert_eq!(r.completion, curve.completion);
        let n: usize = r.by_start_target.iter().map(|g| g.transitions).sum();
        assert_eq!(n, test.len());
        let wrong: usize = r.by_speed.iter().map(|g| g.wrong).sum();
        assert_eq!(wrong, r.missed.len());
        let right: u32 = (0..5).map(|i| r.completion.confusion[i][i]).sum();
        assert_eq!(r.missed.len(), test.len() - right as usize);
        assert_eq!(r.by_stage.len(), 3);
        for m in &r.missed {
            assert_ne!(m.predicted, m.target);
            assert!(m.windows.iter().any(|w| w.stage == Stage::Completion));
        }
    }

    #[test]
    fn keypoint_eval_on_a_synthetic_csv() {
        let csv = synthetic_csv(30, 1);
        let exp = KeypointExperiment {
            lstm: LstmParams {
                hidden: 8,
                epochs: 20,
                batch_size: 16,
                learning_rate: 0.02,
                ..LstmParams::default()
            },
            ..KeypointExperiment::default()
        };
        let rows = eval_mediapipe_keypoint(&csv, &exp).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].method, "lstm");
        assert_eq!(rows[0].confusion.len(), 3);
        assert!(rows[0].accuracy > 0.9, "{:?}", rows[0]);
        let json = serde_json::to_value(&rows).unwrap();
        assert!(json[0].get("macro_f1").is_some());
        assert!(eval_mediapipe_keypoint("0,1", &exp).is_err());
    }

    /// The committed model against the held-out players of the experiment that trained it:
    /// the goal of at least 99 % at completion and a correct prediction on average before 60 %
    /// of the transition (fails when the generator or labels change without retraining).
    #[test]
    fn bundled_model_meets_the_held_out_goal() {
        let model = crate::train::bundled_hand_model().unwrap();
        let test = SynthExperiment::default().test_trials().unwrap();
        let c = early_curve(&model, &test).unwrap();
        assert_eq!(c.transitions, 300);
        assert!(c.completion.accuracy >= 0.99, "{:?}", c.completion);
        assert!(c.mean_first_correct_fraction < 0.6, "{c:?}");
        // windows still in the original stage are called the start shape, not a guess
        let r = error_report(&model, &test).unwrap();
        let original = &r.by_stage[0];
        assert_eq!(original.stage, Stage::Original);
        assert!(original.start > 0.9, "{original:?}");
    }

    #[test]
    fn game_report_plays_one_round_per_throw_with_the_bundled_model() {
        let model = crate::train::bundled_hand_model().unwrap();
        let exp = SynthExperiment {
            test_players: 1,
            test_repeats: 1,
            ..SynthExperiment::default()
        };
        let r = game_report(&model, &exp, &crate::game::GameParams::default()).unwrap();
        assert_eq!(r.rounds, 9);
        assert_eq!(r.robot_wins + r.operator_wins + r.draws + r.void, 9);
        // the committed model wins most rounds against an unseen player
        assert!(r.robot_wins >= 6, "{r:?}");
        assert!((0.0..=1.0).contains(&r.mean_commit_fraction));
        assert!(r.committed_before_completion <= r.moving_throws);
    }
}
