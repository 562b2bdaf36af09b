//! Well-known channel ids.
//!
//! A frame's channel selects the delivery policy its receiver applies. Ids below 255 are
//! usable; 255 is reserved (it marks "no ack" in the header's ack-channel field).

/// Session control (hello, welcome, claims, bye): reliable, in order.
pub const CONTROL: u8 = 0;
/// Instructions, transcripts, gestures, feedback, calibration: reliable, in order.
pub const COMMAND: u8 = 1;
/// Motion targets to a robot: gap-fitted (Rule 1).
pub const MOTION: u8 = 2;
/// Hand frames of the operator's right (steering) hand: gap-fitted (Rule 1).
pub const HAND: u8 = 3;
/// Robot state: latest wins.
pub const STATE: u8 = 4;
/// Link statistics: latest wins. Live peers send one every second, which also keeps an
/// otherwise idle session alive.
pub const STATS: u8 = 5;
/// Hand frames of the operator's left hand: gap-fitted, on a channel of its own so that a
/// gap is never fitted between samples of two different hands.
pub const HAND_LEFT: u8 = 6;
/// The operator's headset pose (viewer pose) with its hand frames: latest wins.
pub const VIEWER: u8 = 7;

/// A human name for a well-known channel id.
pub fn name(id: u8) -> &'static str {
    match id {
        CONTROL => "control",
        COMMAND => "command",
        MOTION => "motion",
        HAND => "hand",
        STATE => "state",
        STATS => "stats",
        HAND_LEFT => "hand_left",
        VIEWER => "viewer",
        _ => "other",
    }
}
