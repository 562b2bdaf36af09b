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
/// Hand frames from an operator: gap-fitted (Rule 1).
pub const HAND: u8 = 3;
/// Robot state: latest wins.
pub const STATE: u8 = 4;
/// Link statistics: latest wins.
pub const STATS: u8 = 5;

/// A human name for a well-known channel id.
pub fn name(id: u8) -> &'static str {
    match id {
        CONTROL => "control",
        COMMAND => "command",
        MOTION => "motion",
        HAND => "hand",
        STATE => "state",
        STATS => "stats",
        _ => "other",
    }
}
