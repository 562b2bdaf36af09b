//! # farhand-server
//!
//! The only crate with I/O besides the client: the hub between operators and robots,
//! its transports (WebSocket, UDP), the REST API and metrics, the robot agent, and the
//! `farhand` command line.
//!
//! ```text
//!   browser/headset --WS /ws/operator--> conn task --> pipeline (hand -> target,
//!                                           |            speech -> instruction)
//!                                           v
//!                                          hub --MOTION/COMMAND--> conn task --WS|UDP--> robot agent
//!   dashboard <--WS /ws/dashboard (JSON)--  hub <--STATE------------ conn task <--------- (SimArm)
//!   curl -----> /api/* , /metrics ------->  hub, link (per-leg impairment), metrics
//! ```
//!
//! - [`cli`], [`cmd`]: the `farhand` command line (`serve`, `robot`, `frame`).
//! - [`config`]: server configuration (defaults, TOML file, env, flags).
//! - [`server`]: `app(hub) -> Router` and the run loop with graceful shutdown.
//! - [`http`]: the HTTP accept loop (header deadline, connection caps).
//! - [`hub`]: sessions, claims, routing, fan-out, dashboard events.
//! - [`conn`]: one task per connection: handshake, limits, impairment, routing by role.
//! - [`ws`], [`udp`]: the transports; Origin/token checks on upgrade.
//! - [`api`]: REST handlers and `/metrics`; errors as `{"error": ...}`.
//! - [`pipeline`]: the per-operator stages (hand -> motion target, speech -> instruction).
//! - [`agent`]: the robot agent driving `farhand_robot::SimArm` (WebSocket or sealed UDP).
//! - [`udp_client`]: the robot's end of a sealed UDP link (handshake, hello, welcome).
//! - [`link`]: per-leg simulated impairment.
//! - [`metrics`]: Prometheus counters and histogram.

pub mod agent;
pub mod api;
pub mod cli;
pub mod cmd;
pub mod config;
pub mod conn;
pub mod http;
pub mod hub;
pub mod link;
pub mod metrics;
pub mod perceive;
pub mod pipeline;
pub mod seal;
pub mod server;
pub mod tls;
pub mod udp;
pub mod udp_client;
pub mod wire;
pub mod ws;
