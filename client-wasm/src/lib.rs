//! # farhand-client
//!
//! The operator's page: a wgpu renderer of the virtual robot, WebXR hand input, speech and
//! typed commands, and the connection to the server, compiled to wasm32. Everything that is
//! not a browser binding is plain Rust, tested natively with `cargo test -p farhand-client`.
//!
//! ```text
//!          web/client.js (the shim: WebSocket, WebXR session, Web Speech, DOM)
//!             |  bytes / joint arrays / transcripts / view matrices      ^ frames to send, status JSON
//!             v                                                           |
//!   +-------------------------------- web::Client (wasm32 only) -----------------------------+
//!   |  link::Link (a protocol Session per socket: Hello/Welcome/Claim, resume, backoff)      |
//!   |  hand (XR joints / desktop / replay -> HandFrame, RateGate)   transcript (one path)     |
//!   |  calib (4-corner registration flow)   camera (orbit, mouse ray)                         |
//!   |  scene (arm FK + plate + hands + paths + ghost + contacts -> instances) -> web::render  |
//!   +-----------------------------------------------------------------------------------------+
//!                                         | arm: URDF subset parser + forward kinematics
//! ```
//!
//! Modes: `desktop` (orbit camera, mouse/keyboard hand on a plane, replay of recordings),
//! `immersive-vr` and `immersive-ar` (per-eye viewports; hands hidden and room not drawn in
//! AR). The page API (`window.farhand`) is defined in `web/client.js`.
#![warn(missing_docs)]

pub mod app;
pub mod arm;
pub mod calib;
pub mod camera;
pub mod hand;
pub mod link;
pub mod scene;
pub mod transcript;

#[cfg(target_arch = "wasm32")]
mod web;
