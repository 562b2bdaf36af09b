//! # farhand-tests
//!
//! The network-impairment test suite over real sockets, and `farhand-impair`, a UDP
//! impairment proxy to put in front of a real robot.
//!
//! ```text
//!   scripted operator --WS /ws/operator--+
//!   curl-like REST client --HTTP /api/--+--> farhand server (in-process, 127.0.0.1:0)
//!                                               | UDP robot transport
//!                                               v
//!                                        [proxy: netsim::Link per direction,
//!                                         loss, bursts, corruption, delay + jitter,
//!                                         reorder, duplication, rate limit, blackout]
//!                                               |
//!                                               v
//!                                        UDP robot (server's ArmDriver + SimArm), logs
//!                                        every executed instruction, target and step
//! ```
//!
//! - [`proxy`]: the UDP impairment proxy (tokio, bounded queues, live parameters, counters).
//! - [`server`]: the server under test, started through its library API.
//! - [`robot`]: a robot agent over UDP with an execution log.
//! - [`operator`]: a scripted operator over a real WebSocket.
//! - [`http`]: a minimal HTTP/1.1 client and a `/metrics` reader.
//! - [`throttle`]: a TCP relay with a narrow, deep downlink (a slow link to a browser).
//! - [`rig`]: server + proxy + robot wired together for the scenarios in `tests/`.
//! - `farhand-netns-peer` (a binary): the server or the robot as a process, for
//!   `tests/kernel_impaired_link.rs`, which runs them in two network namespaces joined by a
//!   veth pair and impairs the link with nftables and tbf.
//!
//! Run the suite: `cargo test -p farhand-tests`. The proxy alone:
//! `cargo run -p farhand-tests --bin farhand-impair -- --listen 0.0.0.0:9000 --upstream
//! robot:9000 --preset cellular`.

#![warn(missing_docs)]

pub mod http;
pub mod operator;
pub mod proxy;
pub mod rig;
pub mod robot;
pub mod server;
pub mod throttle;
