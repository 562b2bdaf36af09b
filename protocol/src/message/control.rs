//! Session control and operator-side control messages.

use super::instruction::named_enum;
use super::text::MAX_REASON;
use crate::wire::{Malformed, Reader, Writer};

/// Longest token on the wire, in bytes.
pub const MAX_TOKEN: usize = 128;
/// Longest peer or robot name on the wire, in bytes.
pub const MAX_NAME: usize = 64;
/// Most sequences one NACK names.
pub const MAX_NACKS: usize = 64;

named_enum! {
    /// What a peer is.
    Role {
        /// A headset or desktop client.
        Operator = 1 => "operator",
        /// A robot agent.
        Robot = 2 => "robot",
        /// A dashboard.
        Dashboard = 3 => "dashboard",
    }
}

named_enum! {
    /// Why a session ends.
    ByeReason {
        /// Normal close.
        Normal = 0 => "normal",
        /// The server is shutting down.
        Shutdown = 1 => "shutdown",
        /// The token was missing or wrong.
        BadToken = 2 => "bad_token",
        /// The peer speaks another protocol version.
        BadVersion = 3 => "bad_version",
        /// The peer sent frames that violate the protocol.
        ProtocolError = 4 => "protocol_error",
        /// Nothing was heard for too long.
        Timeout = 5 => "timeout",
        /// The peer exceeded its message or byte rate.
        Flood = 6 => "flood",
        /// Too many connections.
        TooMany = 7 => "too_many",
        /// A newer connection of the same peer took over.
        Replaced = 8 => "replaced",
        /// The robot named does not exist.
        UnknownRobot = 9 => "unknown_robot",
    }
}

/// Opens a session. Wire layout: `version u8`, `role u8`, `resume tag u8` (+ `u64`),
/// `token` (u8 length, at most 128), `name` (u8 length, at most 64).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Hello {
    /// Highest protocol version the sender speaks.
    pub version: u8,
    /// What the sender is.
    pub role: Role,
    /// Access token.
    pub token: String,
    /// Peer name (a robot's id, an operator's display name).
    pub name: String,
    /// Session id to resume after a reconnect.
    pub resume: Option<u64>,
}

impl Hello {
    /// A hello of this protocol version opening a new session (no resume).
    pub fn new(role: Role, token: &str, name: &str) -> Hello {
        Hello {
            version: crate::VERSION,
            role,
            token: token.to_owned(),
            name: name.to_owned(),
            resume: None,
        }
    }

    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u8(self.version);
        w.u8(self.role as u8);
        match self.resume {
            None => w.u8(0),
            Some(id) => {
                w.u8(1);
                w.u64(id);
            }
        }
        w.str8(&self.token, MAX_TOKEN);
        w.str8(&self.name, MAX_NAME);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let version = r.u8()?;
        let role = Role::from_u8(r.u8()?).ok_or(Malformed::BadEnum)?;
        let resume = match r.u8()? {
            0 => None,
            1 => Some(r.u64()?),
            _ => return Err(Malformed::BadEnum),
        };
        let token = r.str8(MAX_TOKEN)?;
        let name = r.str8(MAX_NAME)?;
        Ok(Hello {
            version,
            role,
            token,
            name,
            resume,
        })
    }
}

/// Accepts a session. Wire layout: `version u8`, `session_id u64`, `server_time_us u48`,
/// `robot tag u8` + name (u8 length, at most 64).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Welcome {
    /// Protocol version in use.
    pub version: u8,
    /// Session id (for resuming).
    pub session_id: u64,
    /// Server clock, microseconds.
    pub server_time_us: u64,
    /// The robot this operator controls after a resume, if any.
    pub robot: Option<String>,
}

impl Welcome {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u8(self.version);
        w.u64(self.session_id);
        w.u48(self.server_time_us);
        match &self.robot {
            None => w.u8(0),
            Some(r) => {
                w.u8(1);
                w.str8(r, MAX_NAME);
            }
        }
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let version = r.u8()?;
        let session_id = r.u64()?;
        let server_time_us = r.u48()?;
        let robot = match r.u8()? {
            0 => None,
            1 => Some(r.str8(MAX_NAME)?),
            _ => return Err(Malformed::BadEnum),
        };
        Ok(Welcome {
            version,
            session_id,
            server_time_us,
            robot,
        })
    }
}

/// Asks the peer to resend specific sequences of a channel.
/// Wire layout: `channel u8`, `count u8` (at most 64), `count × u32`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Nack {
    /// The channel.
    pub channel: u8,
    /// Missing or corrupt sequences.
    pub seqs: Vec<u32>,
}

impl Nack {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u8(self.channel);
        let n = self.seqs.len().min(MAX_NACKS);
        w.u8(n as u8);
        for s in &self.seqs[..n] {
            w.u32(*s);
        }
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let channel = r.u8()?;
        let n = usize::from(r.u8()?);
        if n > MAX_NACKS {
            return Err(Malformed::TooLong);
        }
        let mut seqs = Vec::with_capacity(n);
        for _ in 0..n {
            seqs.push(r.u32()?);
        }
        Ok(Nack { channel, seqs })
    }
}

/// An operator claims a robot (to control it) or watches it.
/// Wire layout: `watch u8` (0/1), `robot_id` (u8 length, at most 64).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Claim {
    /// The robot.
    pub robot_id: String,
    /// Watch only (no control).
    pub watch: bool,
}

impl Claim {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.bool(self.watch);
        w.str8(&self.robot_id, MAX_NAME);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let watch = r.bool()?;
        let robot_id = r.str8(MAX_NAME)?;
        Ok(Claim { robot_id, watch })
    }
}

/// The answer to a claim.
/// Wire layout: `granted u8`, `controller u8`, `robot_id` (u8 length, at most 64),
/// `reason` (u8 length, at most 200).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ClaimResult {
    /// The robot.
    pub robot_id: String,
    /// Whether the claim succeeded (as controller or watcher as asked).
    pub granted: bool,
    /// Whether this operator now controls the robot.
    pub controller: bool,
    /// Why not, or who controls it.
    pub reason: String,
}

impl ClaimResult {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.bool(self.granted);
        w.bool(self.controller);
        w.str8(&self.robot_id, MAX_NAME);
        w.str8(&self.reason, MAX_REASON);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let granted = r.bool()?;
        let controller = r.bool()?;
        let robot_id = r.str8(MAX_NAME)?;
        let reason = r.str8(MAX_REASON)?;
        Ok(ClaimResult {
            robot_id,
            granted,
            controller,
            reason,
        })
    }
}

/// One calibration correspondence: the fingertip position measured in the client's
/// reference space and the known position of the touched mark in the robot base frame.
/// Wire layout: `index u8`, `total u8`, `measured 3 × f32`, `target 3 × f32`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationSample {
    /// Which mark (0-based).
    pub index: u8,
    /// How many marks the flow has.
    pub total: u8,
    /// Fingertip in the client's space, metres.
    pub measured: [f32; 3],
    /// The mark in the robot base frame, metres.
    pub target: [f32; 3],
}

impl CalibrationSample {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u8(self.index);
        w.u8(self.total);
        w.vec3_f32(self.measured);
        w.vec3_f32(self.target);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        Ok(CalibrationSample {
            index: r.u8()?,
            total: r.u8()?,
            measured: r.vec3_f32()?,
            target: r.vec3_f32()?,
        })
    }
}

/// The rigid transform client space -> robot base solved from calibration samples.
/// Wire layout: `ok u8`, `points u8`, `residual_mm f32`, `rotation 4 × f32`,
/// `translation 3 × f32`, `reason` (u8 length, at most 200).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationResult {
    /// Whether a transform was solved.
    pub ok: bool,
    /// Correspondences used.
    pub points: u8,
    /// RMS residual in millimetres.
    pub residual_mm: f32,
    /// Rotation as a unit quaternion `[x, y, z, w]`.
    pub rotation: [f32; 4],
    /// Translation in metres.
    pub translation: [f32; 3],
    /// Why it failed, or empty.
    pub reason: String,
}

impl CalibrationResult {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.bool(self.ok);
        w.u8(self.points);
        w.f32(self.residual_mm);
        for c in self.rotation {
            w.f32(c);
        }
        w.vec3_f32(self.translation);
        w.str8(&self.reason, MAX_REASON);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let ok = r.bool()?;
        let points = r.u8()?;
        let residual_mm = r.f32()?;
        let rotation = [r.f32()?, r.f32()?, r.f32()?, r.f32()?];
        let translation = r.vec3_f32()?;
        let reason = r.str8(MAX_REASON)?;
        Ok(CalibrationResult {
            ok,
            points,
            residual_mm,
            rotation,
            translation,
            reason,
        })
    }
}

/// Link quality as one side measures it.
/// Wire layout: `rtt_ms f32`, `loss f32`, `wire_bps f32`, `fitted u32`,
/// `retransmitted u32`, `corrupt u32`, `host_delay_ms f32` (absent in the 24-byte form of
/// earlier peers: read as 0).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct LinkStats {
    /// Smoothed round-trip time, milliseconds.
    pub rtt_ms: f32,
    /// Estimated loss fraction in `[0, 1]`.
    pub loss: f32,
    /// Bits per second on the wire, headers included.
    pub wire_bps: f32,
    /// Samples filled by gap fitting.
    pub fitted: u32,
    /// Frames retransmitted.
    pub retransmitted: u32,
    /// Frames dropped for a bad CRC.
    pub corrupt: u32,
    /// How late the sender itself has been handling what it receives, at most over its
    /// last few seconds (a browser page busy rendering runs its timers and socket events
    /// late), milliseconds; 0 when it does not measure it. Every RTT measured against the
    /// sender includes this delay, which no queue in the path explains; the frame header
    /// has no ack-delay field, so it travels here.
    #[serde(default)]
    pub host_delay_ms: f32,
}

impl LinkStats {
    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.f32(self.rtt_ms);
        w.f32(self.loss);
        w.f32(self.wire_bps);
        w.u32(self.fitted);
        w.u32(self.retransmitted);
        w.u32(self.corrupt);
        w.f32(self.host_delay_ms);
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        Ok(LinkStats {
            rtt_ms: r.f32()?,
            loss: r.f32()?,
            wire_bps: r.f32()?,
            fitted: r.u32()?,
            retransmitted: r.u32()?,
            corrupt: r.u32()?,
            host_delay_ms: if r.is_empty() { 0.0 } else { r.f32()? },
        })
    }
}
