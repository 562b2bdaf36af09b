//! One transcript path for speech, typed text and scripted tests.
//!
//! ```text
//!   Web Speech result --+
//!   text box ----------+--> Transcript {text, final, source} --accept--> SpeechText (COMMAND)
//!   farhand.say(text) -+                                      \-> heard line on the page
//! ```
//!
//! [`Transcripts::accept`] normalises whitespace, refuses empty text, truncates at the
//! protocol's [`MAX_TEXT`] on a character boundary, drops an interim hypothesis identical to
//! the previous one (recognisers repeat them), and keeps a short history for display.

use std::collections::VecDeque;

use farhand_protocol::message::{MAX_TEXT, SpeechText, TranscriptSource};
use farhand_protocol::truncate_utf8;

/// History lines kept for display.
pub const HISTORY: usize = 8;

/// A transcript as the page hands it over.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
pub struct Transcript {
    /// What was said or typed.
    pub text: String,
    /// A final result (interim results are shown but the server acts on finals).
    #[serde(rename = "final")]
    pub is_final: bool,
    /// `speech`, `typed` or `test`.
    pub source: TranscriptSource,
    /// Recogniser confidence; typed text is 1.
    #[serde(default = "one")]
    pub confidence: f32,
}

fn one() -> f32 {
    1.0
}

/// Why a transcript was not sent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TranscriptError {
    /// Nothing but whitespace.
    #[error("empty transcript")]
    Empty,
    /// The same interim hypothesis as the previous one.
    #[error("repeated interim transcript")]
    Repeated,
}

/// The transcript path's state.
#[derive(Debug, Default)]
pub struct Transcripts {
    last_interim: Option<String>,
    history: VecDeque<Transcript>,
}

impl Transcripts {
    /// Empty history.
    pub fn new() -> Self {
        Self::default()
    }

    /// Normalises a transcript and turns it into the message to send.
    pub fn accept(&mut self, t: Transcript, now_us: u64) -> Result<SpeechText, TranscriptError> {
        let joined = t.text.split_whitespace().collect::<Vec<_>>().join(" ");
        if joined.is_empty() {
            return Err(TranscriptError::Empty);
        }
        let text = truncate_utf8(&joined, MAX_TEXT).to_owned();
        if !t.is_final {
            if self.last_interim.as_deref() == Some(text.as_str()) {
                return Err(TranscriptError::Repeated);
            }
            self.last_interim = Some(text.clone());
        } else {
            self.last_interim = None;
        }
        let confidence = if t.confidence.is_finite() {
            t.confidence.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let msg = SpeechText {
            time_us: now_us,
            text: text.clone(),
            is_final: t.is_final,
            source: t.source,
            confidence,
        };
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back(Transcript {
            text,
            is_final: t.is_final,
            source: t.source,
            confidence,
        });
        Ok(msg)
    }

    /// Recent transcripts, oldest first.
    pub fn history(&self) -> impl Iterator<Item = &Transcript> {
        self.history.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(text: &str, is_final: bool, source: TranscriptSource) -> Transcript {
        Transcript {
            text: text.into(),
            is_final,
            source,
            confidence: 1.0,
        }
    }

    #[test]
    fn typed_text_becomes_a_final_speech_text() {
        let mut p = Transcripts::new();
        let m = p
            .accept(
                t("  move 10   cm\tleft ", true, TranscriptSource::Typed),
                99,
            )
            .unwrap();
        assert_eq!(m.text, "move 10 cm left");
        assert!(m.is_final);
        assert_eq!(m.source, TranscriptSource::Typed);
        assert_eq!(m.time_us, 99);
        assert_eq!(p.history().count(), 1);
    }

    #[test]
    fn empty_and_repeated_interims_are_refused() {
        let mut p = Transcripts::new();
        assert_eq!(
            p.accept(t(" \n ", true, TranscriptSource::Typed), 0),
            Err(TranscriptError::Empty)
        );
        assert!(
            p.accept(t("move", false, TranscriptSource::Speech), 0)
                .is_ok()
        );
        assert_eq!(
            p.accept(t("move", false, TranscriptSource::Speech), 1),
            Err(TranscriptError::Repeated)
        );
        assert!(
            p.accept(t("move left", false, TranscriptSource::Speech), 2)
                .is_ok()
        );
        // A final with the same words is always sent.
        assert!(
            p.accept(t("move left", true, TranscriptSource::Speech), 3)
                .is_ok()
        );
        assert!(
            p.accept(t("move left", false, TranscriptSource::Speech), 4)
                .is_ok()
        );
    }

    #[test]
    fn long_text_is_truncated_on_a_char_boundary() {
        let mut p = Transcripts::new();
        let long = "é".repeat(MAX_TEXT);
        let m = p.accept(t(&long, true, TranscriptSource::Test), 0).unwrap();
        assert!(m.text.len() <= MAX_TEXT);
        assert!(m.text.chars().all(|c| c == 'é'));
    }

    #[test]
    fn confidence_is_clamped_and_history_bounded() {
        let mut p = Transcripts::new();
        for i in 0..(HISTORY + 3) {
            let mut x = t(&format!("c{i}"), true, TranscriptSource::Speech);
            x.confidence = f32::NAN;
            assert_eq!(p.accept(x, 0).unwrap().confidence, 0.0);
        }
        assert_eq!(p.history().count(), HISTORY);
        assert_eq!(p.history().next().unwrap().text, "c3");
    }

    #[test]
    fn parses_the_page_form() {
        let x: Transcript =
            serde_json::from_str(r#"{"text":"stop","final":true,"source":"test"}"#).unwrap();
        assert_eq!(x.source, TranscriptSource::Test);
        assert_eq!(x.confidence, 1.0);
    }
}
