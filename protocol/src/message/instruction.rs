//! Structured instructions `[op, dir, val, unit]` (Du et al., Table 1).
//!
//! JSON form, read by the API and other tools:
//! `{"op": "move", "dir": "left" | [x, y, z] | null, "val": 100, "unit": "mm",
//!   "source": "speech" | "gesture" | "fused" | "api", "confidence": 0.97}`
//! plus `"path": [[x, y, z], ...]` (displacements in metres) for `follow` when present.

use crate::wire::{Malformed, Reader, Writer};

macro_rules! named_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $var:ident = $byte:literal => $text:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
        pub enum $name {
            $($(#[$vmeta])* #[serde(rename = $text)] $var = $byte),+
        }

        impl $name {
            /// Every value, in wire-byte order.
            pub const ALL: &'static [$name] = &[$($name::$var),+];

            /// The canonical name (as in JSON).
            pub fn name(self) -> &'static str {
                match self { $($name::$var => $text),+ }
            }

            /// The value for a wire byte.
            pub fn from_u8(b: u8) -> Option<Self> {
                match b { $($byte => Some($name::$var),)+ _ => None }
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl core::str::FromStr for $name {
            type Err = $crate::message::ParseNameError;
            fn from_str(s: &str) -> Result<Self, $crate::message::ParseNameError> {
                match s {
                    $($text => Ok($name::$var),)+
                    _ => Err($crate::message::ParseNameError { what: stringify!($name), found: s.chars().take(32).collect() }),
                }
            }
        }
    };
}

pub(crate) use named_enum;

/// A canonical name was not recognised.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} name {found:?}")]
pub struct ParseNameError {
    /// Which enumeration.
    pub what: &'static str,
    /// What was given (at most 32 characters).
    pub found: String,
}

named_enum! {
    /// The operation of an instruction.
    Op {
        /// Move by a distance in a direction.
        Move = 1 => "move",
        /// Rotate by an angle about an axis.
        Rotate = 2 => "rotate",
        /// Follow the operator's hand.
        Follow = 3 => "follow",
        /// Stop following the hand.
        StopFollow = 4 => "stop_follow",
        /// Pause motion (resumable).
        Pause = 5 => "pause",
        /// Resume after a pause.
        Resume = 6 => "resume",
        /// Emergency stop.
        Stop = 7 => "stop",
        /// Go to the home pose.
        Home = 8 => "home",
        /// Open the gripper.
        Open = 9 => "open",
        /// Close the gripper.
        Close = 10 => "close",
        /// Half-open the gripper.
        HalfOpen = 11 => "half_open",
        /// Speed up.
        Faster = 12 => "faster",
        /// Slow down.
        Slower = 13 => "slower",
        /// Start coordinate registration.
        Calibrate = 14 => "calibrate",
        /// Undo the last move.
        Undo = 15 => "undo",
    }
}

named_enum! {
    /// A named direction in the robot's base frame (REP 103), or a rotation sense.
    NamedDir {
        /// +y.
        Left = 1 => "left",
        /// -y.
        Right = 2 => "right",
        /// +z.
        Up = 3 => "up",
        /// -z.
        Down = 4 => "down",
        /// +x.
        Forward = 5 => "forward",
        /// -x.
        Back = 6 => "back",
        /// Clockwise about the tool axis.
        Cw = 7 => "cw",
        /// Counter-clockwise about the tool axis.
        Ccw = 8 => "ccw",
    }
}

named_enum! {
    /// Units of an instruction's value.
    Unit {
        /// Millimetres.
        Mm = 1 => "mm",
        /// Centimetres.
        Cm = 2 => "cm",
        /// Metres.
        M = 3 => "m",
        /// Inches.
        In = 4 => "in",
        /// Degrees.
        Deg = 5 => "deg",
    }
}

named_enum! {
    /// Where an instruction came from.
    Source {
        /// Speech (or typed text) alone.
        Speech = 1 => "speech",
        /// A gesture alone.
        Gesture = 2 => "gesture",
        /// Speech fused with a gesture.
        Fused = 3 => "fused",
        /// The REST API or a script.
        Api = 4 => "api",
    }
}

impl NamedDir {
    /// The unit vector of a linear direction in the base frame; `None` for `cw`/`ccw`.
    pub fn vector(self) -> Option<[f32; 3]> {
        match self {
            NamedDir::Left => Some([0.0, 1.0, 0.0]),
            NamedDir::Right => Some([0.0, -1.0, 0.0]),
            NamedDir::Up => Some([0.0, 0.0, 1.0]),
            NamedDir::Down => Some([0.0, 0.0, -1.0]),
            NamedDir::Forward => Some([1.0, 0.0, 0.0]),
            NamedDir::Back => Some([-1.0, 0.0, 0.0]),
            NamedDir::Cw | NamedDir::Ccw => None,
        }
    }
}

impl Unit {
    /// Metres (or radians for `deg`) per unit.
    pub fn to_si(self) -> f64 {
        match self {
            Unit::Mm => 1e-3,
            Unit::Cm => 1e-2,
            Unit::M => 1.0,
            Unit::In => 0.0254,
            Unit::Deg => core::f64::consts::PI / 180.0,
        }
    }

    /// True for length units.
    pub fn is_length(self) -> bool {
        !matches!(self, Unit::Deg)
    }
}

/// A direction: a name, or a vector taken from a gesture (base frame).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum Direction {
    /// A named direction.
    Named(NamedDir),
    /// A 3-D vector (need not be unit length).
    Vector([f32; 3]),
}

impl<'de> serde::Deserialize<'de> for Direction {
    /// A name or `[x, y, z]`; anything else is an error that says what a direction is
    /// (an untagged enum's own says only that no variant matched).
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Name(String),
            Vector([f32; 3]),
        }
        const WHAT: &str =
            "a direction is left, right, up, down, forward, back, cw, ccw or a vector [x, y, z]";
        match Raw::deserialize(d).map_err(|_| serde::de::Error::custom(WHAT))? {
            Raw::Name(n) => n.parse().map(Direction::Named).map_err(|_| {
                let shown: String = n.chars().take(32).collect();
                serde::de::Error::custom(format!("unknown direction {shown:?}: {WHAT}"))
            }),
            Raw::Vector(v) => Ok(Direction::Vector(v)),
        }
    }
}

/// Most displacement vectors a `follow` instruction carries.
pub const MAX_PATH: usize = 32;

/// An instruction `[op, dir, val, unit]` with its source and confidence.
///
/// Wire layout: `op u8`, `dir tag u8` (0 none, 1 named + `u8`, 2 vector `3 × f32`),
/// `val tag u8` (0 none, 1 + `f32`), `unit u8` (0 none), `source u8`, `confidence f32`,
/// `path count u8` (at most 32) + `count × 3 × f32`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Instruction {
    /// The operation.
    pub op: Op,
    /// Direction, where the op takes one.
    pub dir: Option<Direction>,
    /// Value in `unit`, where the op takes one.
    pub val: Option<f32>,
    /// Unit of `val`.
    pub unit: Option<Unit>,
    /// Where it came from.
    pub source: Source,
    /// Calibrated confidence in `[0, 1]`.
    pub confidence: f32,
    /// Displacements (metres) for `follow`; empty otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub path: Vec<[f32; 3]>,
}

impl Instruction {
    /// An instruction with no direction, value or unit, from the API, confidence 1.
    pub fn simple(op: Op) -> Self {
        Instruction {
            op,
            dir: None,
            val: None,
            unit: None,
            source: Source::Api,
            confidence: 1.0,
            path: Vec::new(),
        }
    }

    /// A `move` by `val` `unit` towards `dir`, from the API, confidence 1.
    pub fn move_by(dir: Direction, val: f32, unit: Unit) -> Self {
        Instruction {
            op: Op::Move,
            dir: Some(dir),
            val: Some(val),
            unit: Some(unit),
            source: Source::Api,
            confidence: 1.0,
            path: Vec::new(),
        }
    }

    pub(crate) fn encode(&self, w: &mut Writer<'_>) {
        w.u8(self.op as u8);
        match self.dir {
            None => w.u8(0),
            Some(Direction::Named(d)) => {
                w.u8(1);
                w.u8(d as u8);
            }
            Some(Direction::Vector(v)) => {
                w.u8(2);
                w.vec3_f32(v);
            }
        }
        match self.val {
            None => w.u8(0),
            Some(v) => {
                w.u8(1);
                w.f32(v);
            }
        }
        w.u8(self.unit.map_or(0, |u| u as u8));
        w.u8(self.source as u8);
        w.f32(self.confidence);
        let n = self.path.len().min(MAX_PATH);
        w.u8(n as u8);
        for p in &self.path[..n] {
            w.vec3_f32(*p);
        }
    }

    pub(crate) fn decode(r: &mut Reader<'_>) -> Result<Self, Malformed> {
        let op = Op::from_u8(r.u8()?).ok_or(Malformed::BadEnum)?;
        let dir = match r.u8()? {
            0 => None,
            1 => Some(Direction::Named(
                NamedDir::from_u8(r.u8()?).ok_or(Malformed::BadEnum)?,
            )),
            2 => Some(Direction::Vector(r.vec3_f32()?)),
            _ => return Err(Malformed::BadEnum),
        };
        let val = match r.u8()? {
            0 => None,
            1 => Some(r.f32()?),
            _ => return Err(Malformed::BadEnum),
        };
        let unit = match r.u8()? {
            0 => None,
            b => Some(Unit::from_u8(b).ok_or(Malformed::BadEnum)?),
        };
        let source = Source::from_u8(r.u8()?).ok_or(Malformed::BadEnum)?;
        let confidence = r.f32()?;
        let n = usize::from(r.u8()?);
        if n > MAX_PATH {
            return Err(Malformed::TooLong);
        }
        let mut path = Vec::with_capacity(n);
        for _ in 0..n {
            path.push(r.vec3_f32()?);
        }
        Ok(Instruction {
            op,
            dir,
            val,
            unit,
            source,
            confidence,
            path,
        })
    }
}
