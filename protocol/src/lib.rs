//! # farhand-protocol
//!
//! The wire layer of Farhand: frames with a CRC32, the message types and their compact
//! encodings. Pure and sans-IO: no sockets, no clock, no threads; it builds for
//! `wasm32-unknown-unknown` so the browser client runs the same code as the server.
//!
//! ```text
//!   Message (plain Rust value, serde JSON form for dashboards and logs)
//!      |  Frame::emit                         ^  Frame::parse
//!      v                                      |
//!   [ 24-byte header | payload <= 1200 B | CRC32 ]   <- FrameView::new_checked(&[u8])
//!        magic version kind channel ack-channel seq timestamp ack ack-bits len
//! ```
//!
//! - [`frame`]: the header layout ([`frame::field`]), [`FrameView`] (checked view over
//!   untrusted bytes), [`Frame`] (plain representation), [`FrameError`] (every way a frame
//!   can be wrong).
//! - [`message`]: [`Message`] and its kinds: hand frames, motion targets, instructions,
//!   transcripts, gestures, robot state, feedback and session control.
//! - [`channel`]: the well-known channel ids and their delivery policies.
//! - [`session`]: the sans-IO [`Session`] (reliable, gap-fitted and latest-wins channels,
//!   acks, NACKs, retransmission, sample bundles); its module docs state the calling
//!   contract: `handle_input(now, bytes)`, `send`, drain `poll_transmit(now)` and
//!   `poll_event()`, arm `poll_timeout()`, call `handle_timeout(now)`.
//! - [`fit`]: gap fitting behind [`fit::GapFitter`] (hold-last, linear, cubic Hermite,
//!   AR(2); slerp / squad for orientations).
//! - [`netsim`]: the seeded link simulator ([`netsim::Link`], [`netsim::LinkParams`], presets).
//! - [`pair`]: two sessions and a simulated link driven in virtual time (tests, benches).
//! - [`linkbench`]: `farhand bench link` and the corruption / reliability soaks.
//!
//! ```text
//!   app --send--> Session --poll_transmit--> bytes ==(socket or netsim::Link)==> bytes
//!   app <--poll_event-- Session <--handle_input-- ...        (time always an argument)
//! ```
//!
//! The byte-level specification another team can implement from is `docs/PROTOCOL.md`.
#![warn(missing_docs)]

pub mod channel;
pub mod fit;
pub mod frame;
pub mod lateness;
pub mod linkbench;
pub mod message;
pub mod netsim;
pub mod pacer;
pub mod pair;
pub mod session;
mod wire;

pub use frame::{AckFields, FRAME_OVERHEAD, Frame, FrameError, FrameView, MAX_PAYLOAD, VERSION};
pub use message::{Kind, Message};
pub use session::{
    ConfigError, Event, FitConfig, LongGap, Policy, ReliableConfig, SendError, Session,
    SessionConfig, Stats, Time,
};
pub use wire::{LENGTH_QUANTUM_M, Malformed, normalize_quat, truncate_utf8};
