//! Message types and their compact binary encodings.
//!
//! Each message has a [`Kind`] byte in the frame header and a payload encoding
//! documented byte by byte in `docs/PROTOCOL.md`. Every message also has a serde form
//! (JSON for the dashboard, the REST API and logs); the binary form is the wire form.

mod control;
mod hand;
mod instruction;
mod state;
mod text;

pub use control::{
    ByeReason, CalibrationResult, CalibrationSample, Claim, ClaimResult, Hello, LinkStats, Nack,
    Role, Welcome,
};
pub use control::{MAX_NACKS, MAX_NAME, MAX_TOKEN};
pub use hand::{HAND_JOINTS, Hand, HandFrame, JOINT_NAMES, MotionTarget, Pose, ViewerPose};
pub use instruction::MAX_PATH;
pub use instruction::{Direction, Instruction, NamedDir, Op, ParseNameError, Source, Unit};
pub use state::{JOINT_QUANTUM_RAD, MAX_JOINTS};
pub use state::{RobotState, StatusFlags};
pub use text::{Feedback, GestureText, SpeechText, TranscriptSource};
pub use text::{MAX_LABEL, MAX_REASON, MAX_TEXT};

use crate::wire::{Malformed, Reader, Writer};

/// Message kinds: the header's kind byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Kind {
    /// Acks only (empty payload; the header's ack fields carry them).
    Ack = 0x00,
    /// Opens a session.
    Hello = 0x01,
    /// Accepts a session.
    Welcome = 0x02,
    /// Keeps an idle session alive (empty payload).
    Heartbeat = 0x03,
    /// Asks for retransmission of specific sequences.
    Nack = 0x04,
    /// Closes a session with a reason.
    Bye = 0x05,
    /// One tracked hand.
    HandFrame = 0x10,
    /// End-effector target for a robot.
    MotionTarget = 0x11,
    /// A structured instruction `[op, dir, val, unit]`.
    Instruction = 0x12,
    /// What the client heard or the operator typed.
    SpeechText = 0x13,
    /// What the gesture recognizer saw.
    GestureText = 0x14,
    /// Robot joint and status snapshot.
    RobotState = 0x15,
    /// What the server understood from speech and gesture.
    Feedback = 0x16,
    /// An operator claims (or watches) a robot.
    Claim = 0x17,
    /// The answer to a claim.
    ClaimResult = 0x18,
    /// One calibration point touched by the operator.
    CalibrationSample = 0x19,
    /// The registration solved from calibration samples.
    CalibrationResult = 0x1A,
    /// Link quality as one side sees it.
    LinkStats = 0x1B,
    /// The operator's headset pose.
    ViewerPose = 0x1C,
}

impl Kind {
    /// All kinds, in byte order.
    pub const ALL: [Kind; 19] = [
        Kind::Ack,
        Kind::Hello,
        Kind::Welcome,
        Kind::Heartbeat,
        Kind::Nack,
        Kind::Bye,
        Kind::HandFrame,
        Kind::MotionTarget,
        Kind::Instruction,
        Kind::SpeechText,
        Kind::GestureText,
        Kind::RobotState,
        Kind::Feedback,
        Kind::Claim,
        Kind::ClaimResult,
        Kind::CalibrationSample,
        Kind::CalibrationResult,
        Kind::LinkStats,
        Kind::ViewerPose,
    ];

    /// The kind for a header byte, if any.
    pub fn from_u8(b: u8) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| *k as u8 == b)
    }
}

/// Every message of the protocol.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Message {
    /// See [`Kind::Ack`].
    Ack,
    /// See [`Hello`].
    Hello(Hello),
    /// See [`Welcome`].
    Welcome(Welcome),
    /// See [`Kind::Heartbeat`].
    Heartbeat,
    /// See [`Nack`].
    Nack(Nack),
    /// Closes the session.
    Bye {
        /// Why.
        reason: ByeReason,
        /// Human-readable detail (at most 200 bytes on the wire).
        text: String,
    },
    /// See [`HandFrame`].
    HandFrame(HandFrame),
    /// See [`MotionTarget`].
    MotionTarget(MotionTarget),
    /// See [`Instruction`].
    Instruction(Instruction),
    /// See [`SpeechText`].
    SpeechText(SpeechText),
    /// See [`GestureText`].
    GestureText(GestureText),
    /// See [`RobotState`].
    RobotState(RobotState),
    /// See [`Feedback`].
    Feedback(Feedback),
    /// See [`Claim`].
    Claim(Claim),
    /// See [`ClaimResult`].
    ClaimResult(ClaimResult),
    /// See [`CalibrationSample`].
    CalibrationSample(CalibrationSample),
    /// See [`CalibrationResult`].
    CalibrationResult(CalibrationResult),
    /// See [`LinkStats`].
    LinkStats(LinkStats),
    /// See [`ViewerPose`].
    ViewerPose(ViewerPose),
}

/// Longest text in a `Bye`.
pub const MAX_BYE_TEXT: usize = 200;

impl Message {
    /// The header kind of this message.
    pub fn kind(&self) -> Kind {
        match self {
            Message::Ack => Kind::Ack,
            Message::Hello(_) => Kind::Hello,
            Message::Welcome(_) => Kind::Welcome,
            Message::Heartbeat => Kind::Heartbeat,
            Message::Nack(_) => Kind::Nack,
            Message::Bye { .. } => Kind::Bye,
            Message::HandFrame(_) => Kind::HandFrame,
            Message::MotionTarget(_) => Kind::MotionTarget,
            Message::Instruction(_) => Kind::Instruction,
            Message::SpeechText(_) => Kind::SpeechText,
            Message::GestureText(_) => Kind::GestureText,
            Message::RobotState(_) => Kind::RobotState,
            Message::Feedback(_) => Kind::Feedback,
            Message::Claim(_) => Kind::Claim,
            Message::ClaimResult(_) => Kind::ClaimResult,
            Message::CalibrationSample(_) => Kind::CalibrationSample,
            Message::CalibrationResult(_) => Kind::CalibrationResult,
            Message::LinkStats(_) => Kind::LinkStats,
            Message::ViewerPose(_) => Kind::ViewerPose,
        }
    }

    /// Appends the payload encoding to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = Writer::new(out);
        match self {
            Message::Ack | Message::Heartbeat => {}
            Message::Hello(m) => m.encode(&mut w),
            Message::Welcome(m) => m.encode(&mut w),
            Message::Nack(m) => m.encode(&mut w),
            Message::Bye { reason, text } => {
                w.u8(*reason as u8);
                w.str8(text, MAX_BYE_TEXT);
            }
            Message::HandFrame(m) => m.encode(&mut w),
            Message::MotionTarget(m) => m.encode(&mut w),
            Message::Instruction(m) => m.encode(&mut w),
            Message::SpeechText(m) => m.encode(&mut w),
            Message::GestureText(m) => m.encode(&mut w),
            Message::RobotState(m) => m.encode(&mut w),
            Message::Feedback(m) => m.encode(&mut w),
            Message::Claim(m) => m.encode(&mut w),
            Message::ClaimResult(m) => m.encode(&mut w),
            Message::CalibrationSample(m) => m.encode(&mut w),
            Message::CalibrationResult(m) => m.encode(&mut w),
            Message::LinkStats(m) => m.encode(&mut w),
            Message::ViewerPose(m) => m.encode(&mut w),
        }
    }

    /// Decodes a payload of the given kind. Consumes the payload exactly.
    pub fn decode(kind: Kind, payload: &[u8]) -> Result<Message, Malformed> {
        let mut r = Reader::new(payload);
        let m = match kind {
            Kind::Ack => Message::Ack,
            Kind::Heartbeat => Message::Heartbeat,
            Kind::Hello => Message::Hello(Hello::decode(&mut r)?),
            Kind::Welcome => Message::Welcome(Welcome::decode(&mut r)?),
            Kind::Nack => Message::Nack(Nack::decode(&mut r)?),
            Kind::Bye => {
                let reason = ByeReason::from_u8(r.u8()?).ok_or(Malformed::BadEnum)?;
                let text = r.str8(MAX_BYE_TEXT)?;
                Message::Bye { reason, text }
            }
            Kind::HandFrame => Message::HandFrame(HandFrame::decode(&mut r)?),
            Kind::MotionTarget => Message::MotionTarget(MotionTarget::decode(&mut r)?),
            Kind::Instruction => Message::Instruction(Instruction::decode(&mut r)?),
            Kind::SpeechText => Message::SpeechText(SpeechText::decode(&mut r)?),
            Kind::GestureText => Message::GestureText(GestureText::decode(&mut r)?),
            Kind::RobotState => Message::RobotState(RobotState::decode(&mut r)?),
            Kind::Feedback => Message::Feedback(Feedback::decode(&mut r)?),
            Kind::Claim => Message::Claim(Claim::decode(&mut r)?),
            Kind::ClaimResult => Message::ClaimResult(ClaimResult::decode(&mut r)?),
            Kind::CalibrationSample => {
                Message::CalibrationSample(CalibrationSample::decode(&mut r)?)
            }
            Kind::CalibrationResult => {
                Message::CalibrationResult(CalibrationResult::decode(&mut r)?)
            }
            Kind::LinkStats => Message::LinkStats(LinkStats::decode(&mut r)?),
            Kind::ViewerPose => Message::ViewerPose(ViewerPose::decode(&mut r)?),
        };
        r.finish()?;
        Ok(m)
    }
}
