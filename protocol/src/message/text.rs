//! Transcripts, recognised gestures and the server's feedback on them.

use super::instruction::{Instruction, named_enum};
use crate::wire::{Malformed, Reader, Writer};

/// Longest transcript text on the wire, in bytes.
pub const MAX_TEXT: usize = 500;
/// Longest gesture label on the wire, in bytes.
pub const MAX_LABEL: usize = 32;
/// Longest reason text on the wire, in bytes.
pub const MAX_REASON: usize = 200;

named_enum! {
    /// Where a transcript came from.
    TranscriptSource {
        /// A speech recogniser.
        Speech = 1 => "speech",
        /// Typed by the operator.
        Typed = 2 => "typed",
        /// Injected by a test or a script.
        Test = 3 => "test",
        /// The REST API.
        Api = 4 => "api",
    }
}

/// What the client heard or the operator typed.
///
/// Wire layout: `time_us u48`, `final u8` (0/1), `source u8`, `confidence f32`,
/// `text` (u16 length + UTF-8, at most 500 bytes).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpeechText {
    /// When the utterance started (sender clock, microseconds).
    pub time_us: u64,
    /// The text.
    pub text: String,
    /// A final transcript (not an interim hypothesis).
    #[serde(rename = "final")]
    pub is_final: bool,
    /// Where it came from.
    pub source: TranscriptSource,
    /// Recogniser confidence in `[0, 1]` (1 for typed text).
    pub confidence: f32,
}

impl SpeechText {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u48(self.time_us);
        w.bool(self.is_final);
        w.u8(self.source as u8);
        w.f32(self.confidence);
        w.str16(&self.text, MAX_TEXT);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let time_us = r.u48()?;
        let is_final = r.bool()?;
        let source = TranscriptSource::from_u8(r.u8()?).ok_or(Malformed::BadEnum)?;
        let confidence = r.f32()?;
        let text = r.str16(MAX_TEXT)?;
        Ok(SpeechText {
            time_us,
            text,
            is_final,
            source,
            confidence,
        })
    }
}

/// What the gesture recognizer saw.
///
/// Wire layout: `start_us u48`, `end_us u48`, `confidence f32`, `dir tag u8` (0/1) +
/// `3 × f32`, `label` (u8 length + UTF-8, at most 32 bytes).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GestureText {
    /// First frame of the gesture (sender clock, microseconds).
    pub start_us: u64,
    /// Last frame of the gesture.
    pub end_us: u64,
    /// Gesture label, e.g. `point`, `open_palm`, `fist`, `swipe_left`.
    pub label: String,
    /// Recogniser confidence (normalised posterior) in `[0, 1]`.
    pub confidence: f32,
    /// Pointing direction (robot base frame) where the gesture has one.
    pub dir: Option<[f32; 3]>,
}

impl GestureText {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u48(self.start_us);
        w.u48(self.end_us);
        w.f32(self.confidence);
        match self.dir {
            None => w.u8(0),
            Some(d) => {
                w.u8(1);
                w.vec3_f32(d);
            }
        }
        w.str8(&self.label, MAX_LABEL);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let start_us = r.u48()?;
        let end_us = r.u48()?;
        let confidence = r.f32()?;
        let dir = match r.u8()? {
            0 => None,
            1 => Some(r.vec3_f32()?),
            _ => return Err(Malformed::BadEnum),
        };
        let label = r.str8(MAX_LABEL)?;
        Ok(GestureText {
            start_us,
            end_us,
            label,
            confidence,
            dir,
        })
    }
}

/// What the server understood from the operator's speech and gestures.
///
/// Wire layout: `time_us u48`, `understood u8`, `confidence f32`, `heard` (u16 length, at
/// most 500 bytes), `gesture tag u8` + label (u8 length, at most 32), `instruction tag u8`
/// + instruction encoding, `reason` (u8 length, at most 200 bytes).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Feedback {
    /// Time of the utterance it answers (sender clock, microseconds).
    pub time_us: u64,
    /// The transcript it was made from.
    pub heard: String,
    /// The gesture bound to it, if any.
    pub gesture: Option<String>,
    /// Whether an instruction was produced and sent.
    pub understood: bool,
    /// The instruction, when understood.
    pub instruction: Option<Instruction>,
    /// Why not, or a short confirmation.
    pub reason: String,
    /// Confidence in `[0, 1]`.
    pub confidence: f32,
}

impl Feedback {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u48(self.time_us);
        w.bool(self.understood);
        w.f32(self.confidence);
        w.str16(&self.heard, MAX_TEXT);
        match &self.gesture {
            None => w.u8(0),
            Some(g) => {
                w.u8(1);
                w.str8(g, MAX_LABEL);
            }
        }
        match &self.instruction {
            None => w.u8(0),
            Some(i) => {
                w.u8(1);
                i.encode(w);
            }
        }
        w.str8(&self.reason, MAX_REASON);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let time_us = r.u48()?;
        let understood = r.bool()?;
        let confidence = r.f32()?;
        let heard = r.str16(MAX_TEXT)?;
        let gesture = match r.u8()? {
            0 => None,
            1 => Some(r.str8(MAX_LABEL)?),
            _ => return Err(Malformed::BadEnum),
        };
        let instruction = match r.u8()? {
            0 => None,
            1 => Some(Instruction::decode(r)?),
            _ => return Err(Malformed::BadEnum),
        };
        let reason = r.str8(MAX_REASON)?;
        Ok(Feedback {
            time_us,
            heard,
            gesture,
            understood,
            instruction,
            reason,
            confidence,
        })
    }
}
