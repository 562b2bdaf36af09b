//! Evaluation over JSON Lines and the `farhand intent --jsonl` line format, as pure functions
//! over text.
//!
//! ```text
//!  {"speech": "...", "gesture": {"kind": "point", "dir": [x, y, z]} | null, "expect": {...}}
//!      │ speech + point  -> IntentParser::parse(text, Some(dir))
//!      │ gesture only    -> fusion::gesture_command (open_palm -> pause, fist -> close)
//!      ▼
//!  IntentResult ── compare with expect {understood, op, dir, val, unit} ──> EvalReport
//!     op accuracy, slot accuracy, exact match (in-domain lines), refusals, OOD rejection,
//!     confusion matrix (rows: expected op or "rejected", columns: output op or "rejected")
//! ```

use farhand_protocol::message::{Direction, GestureText, Op, Unit};
use serde::{Deserialize, Serialize};

use crate::IntentError;
use crate::fusion::{FusionParams, gesture_command};
use crate::parser::{IntentParser, IntentResult};

/// Most lines accepted by [`eval_jsonl`] and [`intent_jsonl`].
pub const MAX_LINES: usize = 100_000;

/// A gesture in a JSON Lines input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureInput {
    /// `point`, `open_palm`, `fist`, ...
    pub kind: String,
    /// Pointing direction (robot base frame), for `point`.
    #[serde(default)]
    pub dir: Option<[f32; 3]>,
}

/// What a line expects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Expect {
    /// Whether it must be understood.
    pub understood: bool,
    /// The op (for understood lines; for refused in-domain lines optionally).
    #[serde(default)]
    pub op: Option<Op>,
    /// Direction.
    #[serde(default)]
    pub dir: Option<Direction>,
    /// Value in `unit`.
    #[serde(default)]
    pub val: Option<f32>,
    /// Unit.
    #[serde(default)]
    pub unit: Option<Unit>,
}

/// One input line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputLine {
    /// The transcript (absent or empty for a gesture-only command).
    #[serde(default)]
    pub speech: Option<String>,
    /// A simultaneous gesture.
    #[serde(default)]
    pub gesture: Option<GestureInput>,
    /// The expected result (evaluation files only).
    #[serde(default)]
    pub expect: Option<Expect>,
}

/// Interprets one input line (speech with an optional simultaneous gesture, or a gesture alone).
pub fn run_line(parser: &IntentParser, line: &InputLine) -> IntentResult {
    let speech = line.speech.as_deref().unwrap_or("").trim();
    if speech.is_empty() {
        if let Some(g) = &line.gesture {
            let fp = FusionParams::default();
            let gt = GestureText {
                start_us: 0,
                end_us: fp.palm_hold_us,
                label: g.kind.clone(),
                confidence: 1.0,
                dir: g.dir,
            };
            if let Some(op) = gesture_command(&fp, &gt) {
                return IntentResult {
                    understood: true,
                    op: Some(op),
                    dir: None,
                    val: None,
                    unit: None,
                    confidence: 1.0,
                    reason: None,
                };
            }
            return IntentResult::rejected(
                None,
                0.0,
                format!("gesture {:?} alone is no command", g.kind),
            );
        }
        return IntentResult::rejected(None, 0.0, "nothing heard");
    }
    let pointing = line
        .gesture
        .as_ref()
        .filter(|g| FusionParams::default().point_labels.contains(&g.kind))
        .and_then(|g| g.dir);
    parser.parse(speech, pointing)
}

/// `farhand intent --jsonl`: one output line (an [`IntentResult`] as JSON) per non-blank input
/// line; a malformed line gives `understood: false` with the parse error as the reason.
pub fn intent_jsonl(parser: &IntentParser, input: &str) -> String {
    let mut out = String::new();
    for line in input
        .lines()
        .filter(|l| !l.trim().is_empty())
        .take(MAX_LINES)
    {
        let r = match serde_json::from_str::<InputLine>(line) {
            Ok(l) => run_line(parser, &l),
            Err(e) => IntentResult::rejected(None, 0.0, format!("bad input line: {e}")),
        };
        out.push_str(&serde_json::to_string(&r).unwrap_or_default());
        out.push('\n');
    }
    out
}

/// A line the parser got wrong.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Failure {
    /// 1-based line number.
    pub line: usize,
    /// The transcript.
    pub speech: String,
    /// What was expected.
    pub expected: Expect,
    /// What came out.
    pub got: IntentResult,
}

/// Result of [`eval_jsonl`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    /// Lines evaluated.
    pub lines: usize,
    /// Lines expected understood.
    pub in_domain: usize,
    /// Lines expected refused although in the domain (an op given: over a limit, no gesture...).
    pub refusals: usize,
    /// Lines expected rejected as out of domain (no op given).
    pub out_of_domain: usize,
    /// In-domain lines with the right op.
    pub op_accuracy: f64,
    /// In-domain lines with the right op whose dir, val and unit are right too.
    pub slot_accuracy: f64,
    /// In-domain lines understood with exactly the expected op, dir, val and unit.
    pub exact_match: f64,
    /// Refusal lines refused.
    pub refusal_rate: f64,
    /// Out-of-domain lines rejected.
    pub ood_rejection: f64,
    /// Lines expected not understood that were understood (would have moved the robot).
    pub false_accepts: usize,
    /// Row and column labels of the confusion matrix: the ops, then `rejected`.
    pub labels: Vec<String>,
    /// `confusion[expected][got]`.
    pub confusion: Vec<Vec<u32>>,
    /// The lines that did not match (at most 200).
    pub failures: Vec<Failure>,
}

fn dir_eq(a: Option<Direction>, b: Option<Direction>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(Direction::Named(x)), Some(Direction::Named(y))) => x == y,
        (Some(Direction::Vector(x)), Some(Direction::Vector(y))) => {
            let n = |v: [f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let (nx, ny) = (n(x), n(y));
            nx > 0.0 && ny > 0.0 && (x[0] * y[0] + x[1] * y[1] + x[2] * y[2]) / (nx * ny) > 0.9995
        }
        _ => false,
    }
}

fn val_eq(a: Option<f32>, b: Option<f32>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(x), Some(y)) => (x - y).abs() <= 1e-3 * y.abs().max(1.0),
        _ => false,
    }
}

/// `farhand eval intent --data FILE.jsonl`: evaluates every line with an `expect` object.
pub fn eval_jsonl(parser: &IntentParser, data: &str) -> Result<EvalReport, IntentError> {
    let mut labels: Vec<String> = Op::ALL.iter().map(|o| o.name().to_string()).collect();
    labels.push("rejected".into());
    let rej = labels.len() - 1;
    let idx = |op: Option<Op>| op.and_then(|o| Op::ALL.iter().position(|x| *x == o));
    let mut confusion = vec![vec![0u32; labels.len()]; labels.len()];
    let mut rep = EvalReport {
        lines: 0,
        in_domain: 0,
        refusals: 0,
        out_of_domain: 0,
        op_accuracy: 0.0,
        slot_accuracy: 0.0,
        exact_match: 0.0,
        refusal_rate: 0.0,
        ood_rejection: 0.0,
        false_accepts: 0,
        labels: Vec::new(),
        confusion: Vec::new(),
        failures: Vec::new(),
    };
    let (mut op_ok, mut slot_ok, mut exact, mut refused, mut ood_rej) = (0, 0, 0, 0, 0);
    for (i, raw) in data.lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        if rep.lines >= MAX_LINES {
            return Err(IntentError::Data(format!("more than {MAX_LINES} lines")));
        }
        let line: InputLine = serde_json::from_str(raw)
            .map_err(|e| IntentError::Data(format!("line {}: {e}", i + 1)))?;
        let Some(exp) = line.expect.clone() else {
            return Err(IntentError::Data(format!(
                "line {}: no \"expect\" object",
                i + 1
            )));
        };
        if exp.understood && exp.op.is_none() {
            return Err(IntentError::Data(format!(
                "line {}: understood without an op",
                i + 1
            )));
        }
        rep.lines += 1;
        let got = run_line(parser, &line);
        let got_col = if got.understood {
            idx(got.op).unwrap_or(rej)
        } else {
            rej
        };
        let row = if exp.understood {
            idx(exp.op).unwrap_or(rej)
        } else {
            rej
        };
        confusion[row][got_col] += 1;
        let ok = if exp.understood {
            rep.in_domain += 1;
            let op_right = got.op == exp.op;
            let slots_right =
                dir_eq(got.dir, exp.dir) && val_eq(got.val, exp.val) && got.unit == exp.unit;
            op_ok += usize::from(op_right);
            slot_ok += usize::from(op_right && slots_right);
            let e = got.understood && op_right && slots_right;
            exact += usize::from(e);
            e
        } else {
            if got.understood {
                rep.false_accepts += 1;
            }
            if exp.op.is_some() {
                rep.refusals += 1;
                refused += usize::from(!got.understood);
            } else {
                rep.out_of_domain += 1;
                ood_rej += usize::from(!got.understood);
            }
            !got.understood
        };
        if !ok && rep.failures.len() < 200 {
            rep.failures.push(Failure {
                line: i + 1,
                speech: line.speech.clone().unwrap_or_default(),
                expected: exp,
                got,
            });
        }
    }
    let frac = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    rep.op_accuracy = frac(op_ok, rep.in_domain);
    rep.slot_accuracy = frac(slot_ok, op_ok);
    rep.exact_match = frac(exact, rep.in_domain);
    rep.refusal_rate = frac(refused, rep.refusals);
    rep.ood_rejection = frac(ood_rej, rep.out_of_domain);
    rep.labels = labels;
    rep.confusion = confusion;
    Ok(rep)
}

impl EvalReport {
    /// A human-readable table (what `farhand eval intent` prints without `--json`).
    pub fn to_table(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "lines {}  in-domain {}  refusals {}  out-of-domain {}\n",
            self.lines, self.in_domain, self.refusals, self.out_of_domain
        ));
        s.push_str(&format!(
            "op accuracy    {:6.2} %\nslot accuracy  {:6.2} %\nexact match    {:6.2} %\nrefusals kept  {:6.2} %\nOOD rejected   {:6.2} %\nfalse accepts  {}\n",
            self.op_accuracy * 100.0,
            self.slot_accuracy * 100.0,
            self.exact_match * 100.0,
            self.refusal_rate * 100.0,
            self.ood_rejection * 100.0,
            self.false_accepts
        ));
        s.push_str("\nconfusion (rows expected, columns output)\n");
        let short: Vec<String> = self
            .labels
            .iter()
            .map(|l| l.chars().take(5).collect())
            .collect();
        s.push_str(&format!("{:>12}", ""));
        for l in &short {
            s.push_str(&format!("{l:>6}"));
        }
        s.push('\n');
        for (r, row) in self.confusion.iter().enumerate() {
            s.push_str(&format!("{:>12}", self.labels[r]));
            for c in row {
                s.push_str(&format!("{c:>6}"));
            }
            s.push('\n');
        }
        if !self.failures.is_empty() {
            s.push_str("\nfailures\n");
            for f in &self.failures {
                s.push_str(&format!(
                    "  line {}: {:?} -> {}\n",
                    f.line,
                    f.speech,
                    f.got.describe()
                ));
            }
        }
        s
    }
}
