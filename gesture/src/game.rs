//! The finger-guessing game (rock-paper-scissors) of the paper's application, as a pure state
//! machine fed with per-frame class probabilities.
//!
//! ```text
//!             fist held `ready_frames`            confident paper/scissors ──> commit beats(it)
//!  Waiting ─────────────────────────> Ready ──┤
//!     ▲      (and `cooldown` after a round)   └ still a fist `rock_grace` after the shoot time
//!     │                                            ──> commit paper (beats rock)
//!     │                                   Committed ── operator's shape stable `settle_frames`
//!     └──────────── round over (score) <──────────┘  (or `max_round` s: void)
//! ```
//!
//! The robot answers with its gripper: rock = closed (0), scissors = half open (0.5), paper =
//! open (1). A round is `early` when the robot committed before the first frame of the
//! operator's final, stable shape, i.e. before the operator's hand had finished.

use crate::{GestureError, Shape};
use serde::{Deserialize, Serialize};

/// The shape that beats `shape` (`None` for shapes outside rock-paper-scissors).
pub fn beats(shape: Shape) -> Option<Shape> {
    match shape {
        Shape::Rock => Some(Shape::Paper),
        Shape::Paper => Some(Shape::Scissors),
        Shape::Scissors => Some(Shape::Rock),
        Shape::Point | Shape::None => None,
    }
}

/// Gripper opening (0 closed .. 1 open) that shows `shape`.
pub fn gripper_opening(shape: Shape) -> Option<f32> {
    match shape {
        Shape::Rock => Some(0.0),
        Shape::Scissors => Some(0.5),
        Shape::Paper => Some(1.0),
        Shape::Point | Shape::None => None,
    }
}

/// Result of a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The robot's shape beats the operator's.
    RobotWins,
    /// The operator's shape beats the robot's.
    OperatorWins,
    /// Same shape.
    Draw,
    /// The operator did not show rock, paper or scissors (or never settled).
    Void,
}

/// Outcome of `robot` against `operator`.
pub fn outcome(robot: Shape, operator: Shape) -> Outcome {
    if beats(operator).is_none() || beats(robot).is_none() {
        Outcome::Void
    } else if robot == operator {
        Outcome::Draw
    } else if beats(operator) == Some(robot) {
        Outcome::RobotWins
    } else {
        Outcome::OperatorWins
    }
}

/// Timing and confidence of the game.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GameParams {
    /// Consecutive fist frames that arm a round.
    pub ready_frames: usize,
    /// Probability of paper or scissors at which the robot commits.
    pub commit_probability: f32,
    /// Consecutive frames of one shape at `settle_probability` or more that end the operator's
    /// throw (the first of them is when the hand finished).
    pub settle_frames: usize,
    /// Probability of the final shape that counts as settled.
    pub settle_probability: f32,
    /// Seconds from arming to the "shoot" beat (the client counts down).
    pub countdown: f64,
    /// Seconds after the shoot beat a fist is taken as a rock throw.
    pub rock_grace: f64,
    /// Seconds a committed round waits for the operator to settle before it is void.
    pub max_round: f64,
    /// Seconds after a round before the next can be armed.
    pub cooldown: f64,
}

impl Default for GameParams {
    fn default() -> Self {
        GameParams {
            ready_frames: 3,
            commit_probability: 0.6,
            settle_frames: 3,
            settle_probability: 0.85,
            countdown: 1.5,
            rock_grace: 0.3,
            max_round: 3.0,
            cooldown: 1.0,
        }
    }
}

impl GameParams {
    /// Validates the parameters.
    pub fn check(&self) -> Result<(), GestureError> {
        let times = [
            self.countdown,
            self.rock_grace,
            self.max_round,
            self.cooldown,
        ];
        if times.iter().any(|t| !(t.is_finite() && *t >= 0.0)) {
            return Err(GestureError::InvalidParam(
                "game times must be finite and >= 0".into(),
            ));
        }
        if !(1..=1000).contains(&self.ready_frames) || !(1..=1000).contains(&self.settle_frames) {
            return Err(GestureError::InvalidParam(
                "frame counts must be in 1..=1000".into(),
            ));
        }
        let probs = [self.commit_probability, self.settle_probability];
        if probs.iter().any(|p| !(*p > 0.0 && *p <= 1.0)) {
            return Err(GestureError::InvalidParam(
                "commit_probability and settle_probability must be in (0, 1]".into(),
            ));
        }
        Ok(())
    }
}

/// Where the game is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "phase")]
pub enum Phase {
    /// Waiting for the operator's fist.
    Waiting,
    /// Armed at `since`; the shoot beat is at `shoot_at`.
    Ready {
        /// Arming time.
        since: f64,
        /// Time of the shoot beat.
        shoot_at: f64,
    },
    /// The robot has answered and waits for the operator's final shape.
    Committed {
        /// The operator's predicted throw.
        predicted: Shape,
        /// The robot's answer.
        robot: Shape,
        /// When the robot committed.
        at: f64,
    },
}

/// A finished round.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Round {
    /// The prediction the robot acted on.
    pub predicted: Shape,
    /// The robot's shape.
    pub robot: Shape,
    /// The operator's final shape.
    pub operator: Shape,
    /// Result.
    pub outcome: Outcome,
    /// When the robot committed, seconds.
    pub committed_at: f64,
    /// First frame of the operator's final shape, seconds.
    pub operator_final_at: f64,
    /// The robot committed before the operator's hand had finished.
    pub early: bool,
}

/// Score so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Score {
    /// Rounds the robot won.
    pub robot: u32,
    /// Rounds the operator won.
    pub operator: u32,
    /// Draws.
    pub draws: u32,
    /// Void rounds.
    pub void: u32,
}

/// What changed on an update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "event")]
pub enum GameEvent {
    /// A round was armed.
    Armed {
        /// Time of the shoot beat.
        shoot_at: f64,
    },
    /// The robot committed to its answer.
    Committed {
        /// Predicted operator throw.
        predicted: Shape,
        /// The robot's shape.
        robot: Shape,
    },
    /// A round finished.
    RoundOver(Round),
}

/// Everything the client shows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GameView {
    /// Current phase.
    pub phase: Phase,
    /// The robot's current shape, if it has answered.
    pub robot_shape: Option<Shape>,
    /// The gripper opening to command (0 closed, 1 open).
    pub gripper_opening: f32,
    /// The operator's current most likely shape.
    pub operator_shape: Option<Shape>,
    /// Score.
    pub score: Score,
    /// The last finished round.
    pub last_round: Option<Round>,
}

/// The game.
#[derive(Debug, Clone)]
pub struct Game {
    params: GameParams,
    phase: Phase,
    score: Score,
    last_round: Option<Round>,
    run_shape: Option<Shape>,
    run_len: usize,
    sure_shape: Option<Shape>,
    sure_len: usize,
    sure_start: f64,
    cooldown_until: f64,
    robot_shape: Option<Shape>,
    last_t: Option<f64>,
}

impl Game {
    /// A new game.
    pub fn new(params: GameParams) -> Result<Game, GestureError> {
        params.check()?;
        Ok(Game {
            params,
            phase: Phase::Waiting,
            score: Score::default(),
            last_round: None,
            run_shape: None,
            run_len: 0,
            sure_shape: None,
            sure_len: 0,
            sure_start: 0.0,
            cooldown_until: f64::NEG_INFINITY,
            robot_shape: None,
            last_t: None,
        })
    }

    /// The client's view.
    pub fn view(&self) -> GameView {
        GameView {
            phase: self.phase,
            robot_shape: self.robot_shape,
            gripper_opening: self.robot_shape.and_then(gripper_opening).unwrap_or(1.0),
            operator_shape: self.run_shape,
            score: self.score,
            last_round: self.last_round,
        }
    }

    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Score.
    pub fn score(&self) -> Score {
        self.score
    }

    /// The hand was lost: an armed round is cancelled (a committed one waits for the hand).
    pub fn hand_lost(&mut self) {
        self.run_shape = None;
        self.run_len = 0;
        self.sure_shape = None;
        self.sure_len = 0;
        if matches!(self.phase, Phase::Ready { .. }) {
            self.phase = Phase::Waiting;
        }
    }

    /// Feeds one prediction: `probs` over [`Shape::ALL`] at time `t` (seconds, increasing).
    pub fn update(&mut self, t: f64, probs: &[f32]) -> Result<Option<GameEvent>, GestureError> {
        if probs.len() != Shape::ALL.len() || probs.iter().any(|p| !p.is_finite()) {
            return Err(GestureError::Data(format!(
                "expected {} finite probabilities, got {}",
                Shape::ALL.len(),
                probs.len()
            )));
        }
        if !t.is_finite() || self.last_t.is_some_and(|l| t < l) {
            return Err(GestureError::Data(
                "time must be finite and non-decreasing".into(),
            ));
        }
        self.last_t = Some(t);
        let (i, p) = crate::lstm::argmax(probs);
        let top = Shape::from_index(i).unwrap_or(Shape::None);
        if self.run_shape == Some(top) {
            self.run_len += 1;
        } else {
            self.run_shape = Some(top);
            self.run_len = 1;
        }
        if p < self.params.settle_probability {
            self.sure_shape = None;
            self.sure_len = 0;
        } else if self.sure_shape == Some(top) {
            self.sure_len += 1;
        } else {
            self.sure_shape = Some(top);
            self.sure_len = 1;
            self.sure_start = t;
        }
        match self.phase {
            Phase::Waiting => {
                if top == Shape::Rock
                    && self.run_len >= self.params.ready_frames
                    && t >= self.cooldown_until
                {
                    let shoot_at = t + self.params.countdown;
                    self.phase = Phase::Ready { since: t, shoot_at };
                    self.robot_shape = None;
                    return Ok(Some(GameEvent::Armed { shoot_at }));
                }
                Ok(None)
            }
            Phase::Ready { shoot_at, .. } => {
                let predicted = if matches!(top, Shape::Paper | Shape::Scissors)
                    && p >= self.params.commit_probability
                {
                    Some(top)
                } else if top == Shape::Rock && t >= shoot_at + self.params.rock_grace {
                    Some(Shape::Rock)
                } else {
                    None
                };
                if let Some(predicted) = predicted {
                    let robot = beats(predicted).unwrap_or(Shape::Paper);
                    self.phase = Phase::Committed {
                        predicted,
                        robot,
                        at: t,
                    };
                    self.robot_shape = Some(robot);
                    return Ok(Some(GameEvent::Committed { predicted, robot }));
                }
                Ok(None)
            }
            Phase::Committed {
                predicted,
                robot,
                at,
            } => {
                let settled = self.sure_len >= self.params.settle_frames;
                let timed_out = t - at > self.params.max_round;
                if !(settled || timed_out) {
                    return Ok(None);
                }
                let operator = if settled { top } else { Shape::None };
                let result = if settled {
                    outcome(robot, operator)
                } else {
                    Outcome::Void
                };
                match result {
                    Outcome::RobotWins => self.score.robot += 1,
                    Outcome::OperatorWins => self.score.operator += 1,
                    Outcome::Draw => self.score.draws += 1,
                    Outcome::Void => self.score.void += 1,
                }
                let operator_final_at = if settled { self.sure_start } else { t };
                let round = Round {
                    predicted,
                    robot,
                    operator,
                    outcome: result,
                    committed_at: at,
                    operator_final_at,
                    early: settled && at < operator_final_at,
                };
                self.last_round = Some(round);
                self.phase = Phase::Waiting;
                self.cooldown_until = t + self.params.cooldown;
                Ok(Some(GameEvent::RoundOver(round)))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_hot(s: Shape, p: f32) -> Vec<f32> {
        let rest = (1.0 - p) / 4.0;
        Shape::ALL
            .iter()
            .map(|&c| if c == s { p } else { rest })
            .collect()
    }

    /// Drives the game with a list of (shape, probability) frames at 20 Hz.
    fn drive(game: &mut Game, t0: f64, frames: &[(Shape, f32)]) -> (f64, Vec<GameEvent>) {
        let mut events = Vec::new();
        let mut t = t0;
        for &(s, p) in frames {
            if let Some(e) = game.update(t, &one_hot(s, p)).unwrap() {
                events.push(e);
            }
            t += 0.05;
        }
        (t, events)
    }

    #[test]
    fn robot_commits_to_the_winning_shape_before_the_hand_settles() {
        let mut g = Game::new(GameParams::default()).unwrap();
        let mut frames = vec![(Shape::Rock, 0.9); 10];
        // transition: the predictor turns to scissors while the hand is still moving (its
        // confidence grows), then the shape holds
        frames.extend([
            (Shape::Scissors, 0.55),
            (Shape::Scissors, 0.7),
            (Shape::Scissors, 0.8),
        ]);
        frames.extend([(Shape::Scissors, 0.95); 4]);
        let (_, ev) = drive(&mut g, 0.0, &frames);
        assert!(matches!(ev[0], GameEvent::Armed { .. }));
        assert_eq!(
            ev[1],
            GameEvent::Committed {
                predicted: Shape::Scissors,
                robot: Shape::Rock
            }
        );
        let GameEvent::RoundOver(r) = ev[2] else {
            panic!("no round over: {ev:?}")
        };
        assert_eq!(r.outcome, Outcome::RobotWins);
        assert_eq!(r.operator, Shape::Scissors);
        assert!(r.early && r.committed_at < r.operator_final_at);
        assert_eq!(g.score().robot, 1);
        assert_eq!(g.view().gripper_opening, 0.0);
        assert_eq!(g.phase(), Phase::Waiting);
    }

    #[test]
    fn a_fist_held_past_the_shoot_beat_is_rock_and_a_wrong_guess_loses() {
        let mut g = Game::new(GameParams::default()).unwrap();
        let (t, ev) = drive(&mut g, 0.0, &[(Shape::Rock, 0.9); 50]);
        assert!(ev.contains(&GameEvent::Committed {
            predicted: Shape::Rock,
            robot: Shape::Paper
        }));
        let GameEvent::RoundOver(r) = ev.last().copied().unwrap() else {
            panic!("{ev:?}")
        };
        assert_eq!(r.outcome, Outcome::RobotWins);
        assert!(!r.early, "a held fist had finished long before");
        // next round after the cooldown: robot predicts paper, operator ends in rock -> paper
        // beats rock? robot plays scissors, operator's rock wins
        let mut frames = vec![(Shape::Rock, 0.9); 25];
        frames.extend([
            (Shape::Paper, 0.7),
            (Shape::Rock, 0.9),
            (Shape::Rock, 0.9),
            (Shape::Rock, 0.9),
            (Shape::Rock, 0.9),
        ]);
        let (_, ev) = drive(&mut g, t, &frames);
        let GameEvent::RoundOver(r) = ev.last().copied().unwrap() else {
            panic!("{ev:?}")
        };
        assert_eq!(
            (r.robot, r.operator, r.outcome),
            (Shape::Scissors, Shape::Rock, Outcome::OperatorWins)
        );
        assert_eq!(
            g.score(),
            Score {
                robot: 1,
                operator: 1,
                draws: 0,
                void: 0
            }
        );
    }

    #[test]
    fn low_confidence_or_point_does_not_commit_and_bad_input_is_an_error() {
        let mut g = Game::new(GameParams::default()).unwrap();
        let mut frames = vec![(Shape::Rock, 0.9); 4];
        frames.extend([(Shape::Paper, 0.4), (Shape::Point, 0.9), (Shape::None, 0.9)]);
        let (t, ev) = drive(&mut g, 0.0, &frames);
        assert_eq!(ev.len(), 1);
        assert!(matches!(g.phase(), Phase::Ready { .. }));
        assert!(g.update(t, &[0.5, 0.5]).is_err());
        assert!(g.update(t - 1.0, &one_hot(Shape::Rock, 0.9)).is_err());
        assert!(g.update(t, &[f32::NAN; 5]).is_err());
        assert!(
            Game::new(GameParams {
                commit_probability: 0.0,
                ..GameParams::default()
            })
            .is_err()
        );
        g.hand_lost();
        assert_eq!(g.phase(), Phase::Waiting);
    }

    #[test]
    fn outcomes_follow_the_rules() {
        use Shape::*;
        assert_eq!(outcome(Paper, Rock), Outcome::RobotWins);
        assert_eq!(outcome(Rock, Paper), Outcome::OperatorWins);
        assert_eq!(outcome(Scissors, Scissors), Outcome::Draw);
        assert_eq!(outcome(Rock, Point), Outcome::Void);
        for s in [Rock, Paper, Scissors] {
            assert_eq!(outcome(beats(s).unwrap(), s), Outcome::RobotWins);
        }
    }
}
