//! Sealed UDP: every datagram between the server and a UDP robot is authenticated with a
//! per-session key and by default encrypted; the access token keys it but never crosses the
//! network.
//!
//! The frame's CRC32 catches line noise, not intent: anyone who can put a datagram on the
//! path with the robot's (or the server's) address could otherwise inject robot states,
//! motion targets or instructions with a correct CRC, or push a channel's sequence far
//! ahead so that the real stream is taken as stale. WebSocket peers get TLS
//! (`--tls-cert`); UDP robots get this, in one of two modes the robot chooses
//! ([`SealMode`], `farhand robot --seal`; a server can refuse the first with
//! `--udp-seal encrypted`):
//!
//! * `authenticated` (version 1): an 8-byte tag, HMAC-SHA256 over the whole datagram, keyed
//!   from the token and both nonces. What the robot streams (joint angles, targets,
//!   instructions) is readable on the path, but nothing on the path can forge, alter or
//!   replay it into another session.
//! * `encrypted` (version 2, the robot's default): ChaCha20-Poly1305, keyed from the token,
//!   both nonces and an X25519 exchange, so that whoever records a session and learns the
//!   token later still cannot read it. The frame's header (channel, sequence, acks, length:
//!   what routing and loss recovery need) stays readable and is authenticated; the payload
//!   and the CRC are encrypted. 20 bytes per datagram: a 4-byte counter and the 16-byte tag.
//!
//! ```text
//!   robot                                              server
//!   INIT  "FHI" v cn[16] [R] 0[16]        ------>      (stateless) sn = HMAC(secret, window | addr | v | cn | R)
//!                                          <------      CHALLENGE "FHC" v cn[16] sn[16] [S]
//!   v = 1: k = HMAC-SHA256(token, "farhand sealed udp v1" | cn | sn)
//!   v = 2: k = HMAC-SHA256(token, "farhand sealed udp v2" | cn | sn | X25519(r, S) | R | S)
//!          R = the robot's fresh X25519 public key (secret r, one per handshake);
//!          S = the server's for the cookie window: drawn at random when the window's
//!              first challenge goes out, forgotten when its cookies expire (one key pair
//!              per 30 s, not per init: an init still costs the server no state)
//!   hello frame | cn | sn | [R] | seal    ------>      checks sn (this or the last window), derives k
//!                                                       (v2: X25519(s, R)), checks the seal, opens the session
//!                                          <------      frame | seal
//!   frame | seal (once a sealed answer came)  <----->
//!
//!   v = 1, authenticated: seal = HMAC-SHA256(k, direction | everything before the seal)[..8]
//!                         direction: 1 robot -> server, 2 server -> robot
//!   v = 2, encrypted:     k_dir = HMAC-SHA256(k, "to server" | "to robot"), one key each way
//!                         datagram = header | ChaCha20(payload | crc) | [cn | sn | R] | ctr[4] | tag[16]
//!                         nonce = 0[4] | counter (u64 LE; the datagram carries its low 32 bits)
//!                         associated data = header | [cn | sn | R] | ctr
//! ```
//!
//! * The init and the challenge are the same size (36 bytes authenticated, 68 encrypted),
//!   so a forged source address draws no amplification; the server keeps no state for an
//!   init. The challenge nonce `sn` is a cookie bound to the address, the mode, the robot's
//!   nonce and public key and a 30 s window, so a captured hello is useless from another
//!   address and after a minute. The server does the X25519 only for a hello whose cookie
//!   holds, and refuses a public key of small order (an all-zero shared secret).
//! * Forward secrecy: the robot's secret lives for one handshake; the server's for a
//!   window lives for the two windows its cookies are accepted in (at most a minute) and is
//!   wiped from memory when dropped, so a recording of a session is safe from anyone who
//!   learns the token, and, a minute after its handshake, from anyone who reads the server's
//!   memory too (the session's own keys live as long as the session).
//! * Each session has its own key (fresh `cn` and `R` from the robot, fresh `sn` from the
//!   server), and the key label names the mode, so a datagram of one mode never opens in
//!   the other. Within a session, a replayed datagram is a duplicate to the protocol
//!   session (the seal covers the header's channel and sequence); the direction byte
//!   (authenticated) or the key per direction (encrypted) keeps a datagram from being
//!   reflected to its sender.
//! * Encrypted: each direction's counter starts at 0 and counts every datagram sealed, so
//!   no nonce repeats under a key (2^64 datagrams). The receiver takes the full counter
//!   nearest above the highest it has opened with the low 32 bits the datagram carries (as
//!   QUIC expands packet numbers); a wrong guess fails the tag, as a forgery would.
//! * Until the robot has received one authentic datagram, it appends `cn | sn` (and `R`)
//!   to every datagram (so the hello, and its retransmissions, carry what the server needs
//!   to check it); after that only the seal.
//! * Authenticated: a datagram whose tag fails is dropped (counted as `bad_tag`) unless its
//!   frame also fails its CRC: that is line noise, handed to the protocol session as the
//!   corrupt frame it is (counted, NACKed when its claimed sequence is in the window, never
//!   delivered). Encrypted: the CRC is under the cipher, so noise and forgery look alike:
//!   every datagram whose tag fails is dropped and counted as `bad_tag`, and the session
//!   repairs it as a loss (acks, fitting, retransmission). Either way a frame the session
//!   accepts has always passed its seal.
//! * A forgery succeeds with probability 2^-64 (authenticated) or about 2^-100
//!   (Poly1305) per datagram sent, and each one costs the forger a datagram. Overhead per
//!   datagram: 8 bytes authenticated, 20 encrypted (40 and 84 on the robot's datagrams
//!   before the first answer).
//!
//! HMAC-SHA256 and ChaCha20-Poly1305 come from `ring`, already in the build for TLS;
//! X25519 from `x25519-dalek`, because the server's window key answers many handshakes
//! (ring's X25519 private keys are single-use); `zeroize` wipes the X25519 secrets.

use std::borrow::Cow;
use std::net::SocketAddr;
use std::time::Duration;

use farhand_protocol::FrameView;
use farhand_protocol::frame::field;
use ring::{aead, hmac};

/// Length of each nonce.
pub const NONCE_LEN: usize = 16;
/// Length of the tag on every authenticated datagram.
pub const TAG_LEN: usize = 8;
/// What the authenticated datagrams before the first authentic answer carry after the frame.
pub const LONG_TRAILER: usize = 2 * NONCE_LEN + TAG_LEN;
/// Length of the counter on every encrypted datagram.
pub const COUNTER_LEN: usize = 4;
/// Length of the Poly1305 tag on every encrypted datagram.
pub const AEAD_TAG_LEN: usize = 16;
/// What an encrypted datagram carries after the (encrypted) frame.
pub const ENCRYPTED_TRAILER: usize = COUNTER_LEN + AEAD_TAG_LEN;
/// Length of an X25519 public key.
pub const PUBLIC_LEN: usize = 32;
/// Seconds a challenge cookie is issued for (it is accepted in this window and the next).
pub const COOKIE_WINDOW_S: u64 = 30;

const INIT_MAGIC: &[u8; 3] = b"FHI";
const CHALLENGE_MAGIC: &[u8; 3] = b"FHC";
const COOKIE_LABEL: &[u8] = b"farhand udp cookie v1";

/// An X25519 public key.
pub type Public = [u8; PUBLIC_LEN];

/// A nonce.
pub type Nonce = [u8; NONCE_LEN];

/// How a UDP robot link is sealed (the robot chooses; see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SealMode {
    /// An HMAC tag on every datagram: authenticated, readable on the path (8 bytes).
    Authenticated,
    /// ChaCha20-Poly1305: payload and CRC encrypted, the header authenticated (20 bytes).
    #[default]
    Encrypted,
}

impl SealMode {
    /// Both modes.
    pub const ALL: [SealMode; 2] = [SealMode::Authenticated, SealMode::Encrypted];

    /// The mode's version byte in the init and the challenge.
    fn version(self) -> u8 {
        match self {
            SealMode::Authenticated => 1,
            SealMode::Encrypted => 2,
        }
    }

    fn from_version(v: u8) -> Option<SealMode> {
        SealMode::ALL.into_iter().find(|m| m.version() == v)
    }

    fn key_label(self) -> &'static [u8] {
        match self {
            SealMode::Authenticated => b"farhand sealed udp v1",
            SealMode::Encrypted => b"farhand sealed udp v2",
        }
    }

    /// `authenticated` or `encrypted`.
    pub fn name(self) -> &'static str {
        match self {
            SealMode::Authenticated => "authenticated",
            SealMode::Encrypted => "encrypted",
        }
    }

    /// Bytes the seal adds to a frame: `long` for the robot's datagrams that also carry
    /// the nonces (and, encrypted, its public key).
    pub fn overhead(self, long: bool) -> usize {
        let long = if long { self.long_prefix_len() } else { 0 };
        long + match self {
            SealMode::Authenticated => TAG_LEN,
            SealMode::Encrypted => ENCRYPTED_TRAILER,
        }
    }

    fn long_prefix_len(self) -> usize {
        match self {
            SealMode::Authenticated => 2 * NONCE_LEN,
            SealMode::Encrypted => 2 * NONCE_LEN + PUBLIC_LEN,
        }
    }

    /// Length of an init and of a challenge in this mode (the two are the same size).
    pub fn handshake_len(self) -> usize {
        match self {
            SealMode::Authenticated => 4 + 2 * NONCE_LEN,
            SealMode::Encrypted => 4 + 2 * NONCE_LEN + PUBLIC_LEN,
        }
    }
}

impl std::fmt::Display for SealMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which way a datagram goes (part of what the seal covers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dir {
    /// Robot to server.
    ToServer,
    /// Server to robot.
    ToRobot,
}

impl Dir {
    fn byte(self) -> u8 {
        match self {
            Dir::ToServer => 1,
            Dir::ToRobot => 2,
        }
    }
}

/// A fresh random nonce.
pub fn random_nonce() -> Result<Nonce, getrandom::Error> {
    let mut n = [0u8; NONCE_LEN];
    getrandom::fill(&mut n)?;
    Ok(n)
}

/// An X25519 key pair for one handshake: the robot's, or the server's for one cookie window.
pub struct Ephemeral {
    secret: [u8; 32],
    public: Public,
}

impl std::fmt::Debug for Ephemeral {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Ephemeral(..)")
    }
}

impl Drop for Ephemeral {
    fn drop(&mut self) {
        zeroize::Zeroize::zeroize(&mut self.secret);
    }
}

impl Ephemeral {
    /// A fresh key pair from the system's random source.
    pub fn random() -> Result<Ephemeral, getrandom::Error> {
        let mut secret = [0u8; 32];
        getrandom::fill(&mut secret)?;
        Ok(Ephemeral::from_secret(secret))
    }

    /// The key pair of a secret (clamped as X25519 does).
    pub fn from_secret(secret: [u8; 32]) -> Ephemeral {
        let public = x25519_dalek::x25519(secret, x25519_dalek::X25519_BASEPOINT_BYTES);
        Ephemeral { secret, public }
    }

    /// The public key.
    pub fn public(&self) -> Public {
        self.public
    }

    /// The shared secret with `theirs`; `None` for a point of small order, whose result
    /// does not depend on this secret (all zeros).
    pub fn shared(&self, theirs: &Public) -> Option<[u8; 32]> {
        let s = x25519_dalek::x25519(self.secret, *theirs);
        (!ct_eq(&s, &[0u8; 32])).then_some(s)
    }
}

/// What an encrypted session's key is made from besides the token and the nonces: the
/// X25519 exchange of the handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// The shared secret.
    pub shared: [u8; 32],
    /// The robot's public key.
    pub robot: Public,
    /// The server's public key (of the cookie window the challenge came from).
    pub server: Public,
}

/// A robot's init: the mode it asks for, its nonce and (encrypted) its public key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Init {
    /// The seal mode asked for.
    pub mode: SealMode,
    /// The robot's nonce.
    pub cn: Nonce,
    /// The robot's public key ([`SealMode::Encrypted`]).
    pub robot_public: Option<Public>,
}

impl Init {
    /// The init datagram: `"FHI" v | cn | [robot public] | 16 zero bytes`, as long as the
    /// challenge it draws.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut d = Vec::with_capacity(self.mode.handshake_len());
        d.extend_from_slice(INIT_MAGIC);
        d.push(self.mode.version());
        d.extend_from_slice(&self.cn);
        if let (SealMode::Encrypted, Some(p)) = (self.mode, &self.robot_public) {
            d.extend_from_slice(p);
        }
        d.resize(self.mode.handshake_len(), 0);
        d
    }

    /// The init `d` is, if it is one.
    pub fn parse(d: &[u8]) -> Option<Init> {
        if d.len() < 4 || &d[..3] != INIT_MAGIC {
            return None;
        }
        let mode = SealMode::from_version(d[3])?;
        if d.len() != mode.handshake_len() {
            return None;
        }
        let cn = d[4..4 + NONCE_LEN].try_into().ok()?;
        let robot_public = match mode {
            SealMode::Authenticated => None,
            SealMode::Encrypted => Some(
                d[4 + NONCE_LEN..4 + NONCE_LEN + PUBLIC_LEN]
                    .try_into()
                    .ok()?,
            ),
        };
        Some(Init {
            mode,
            cn,
            robot_public,
        })
    }
}

/// The server's challenge to the init with `mode` and `cn`: `"FHC" v | cn | sn | [server
/// public]`.
pub fn challenge_datagram(
    mode: SealMode,
    cn: &Nonce,
    sn: &Nonce,
    server_public: Option<&Public>,
) -> Vec<u8> {
    let mut d = Vec::with_capacity(mode.handshake_len());
    d.extend_from_slice(CHALLENGE_MAGIC);
    d.push(mode.version());
    d.extend_from_slice(cn);
    d.extend_from_slice(sn);
    if let (SealMode::Encrypted, Some(p)) = (mode, server_public) {
        d.extend_from_slice(p);
    }
    d.resize(mode.handshake_len(), 0);
    d
}

/// The server's nonce (and, encrypted, its public key), when `d` is a challenge to the
/// init with `mode` and `cn`.
pub fn parse_challenge(d: &[u8], mode: SealMode, cn: &Nonce) -> Option<(Nonce, Option<Public>)> {
    if d.len() != mode.handshake_len()
        || &d[..3] != CHALLENGE_MAGIC
        || d[3] != mode.version()
        || &d[4..4 + NONCE_LEN] != cn
    {
        return None;
    }
    let sn = d[4 + NONCE_LEN..4 + 2 * NONCE_LEN].try_into().ok()?;
    let public = match mode {
        SealMode::Authenticated => None,
        SealMode::Encrypted => Some(d[4 + 2 * NONCE_LEN..].try_into().ok()?),
    };
    Some((sn, public))
}

/// Whether `d` is an init or a challenge (of either mode).
pub fn is_handshake(d: &[u8]) -> bool {
    Init::parse(d).is_some()
        || SealMode::ALL.into_iter().any(|m| {
            d.len() == m.handshake_len() && d.starts_with(CHALLENGE_MAGIC) && d[3] == m.version()
        })
}

/// Whether `a` and `b` are equal, in time that depends only on their lengths.
pub fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The server's cookie key: challenges are computed, not stored.
pub struct CookieKey {
    key: hmac::Key,
    /// The server's X25519 key pairs of the latest two cookie windows (newest first): made
    /// when a window's first challenge goes out, dropped (and wiped) when a newer window
    /// pushes it out, which is when its cookies are no longer accepted.
    windows: std::sync::Mutex<Vec<(u64, std::sync::Arc<Ephemeral>)>>,
}

impl std::fmt::Debug for CookieKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("CookieKey(..)")
    }
}

impl CookieKey {
    /// A random key (one per server run).
    pub fn random() -> Result<CookieKey, getrandom::Error> {
        let mut k = [0u8; 32];
        getrandom::fill(&mut k)?;
        Ok(CookieKey {
            key: hmac::Key::new(hmac::HMAC_SHA256, &k),
            windows: std::sync::Mutex::new(Vec::new()),
        })
    }

    fn cookie(
        &self,
        window: u64,
        addr: &SocketAddr,
        mode: SealMode,
        cn: &Nonce,
        robot_public: Option<&Public>,
    ) -> Nonce {
        let mut c = hmac::Context::with_key(&self.key);
        c.update(COOKIE_LABEL);
        c.update(&window.to_le_bytes());
        match addr {
            SocketAddr::V4(a) => c.update(&a.ip().octets()),
            SocketAddr::V6(a) => c.update(&a.ip().octets()),
        }
        c.update(&addr.port().to_le_bytes());
        c.update(&[mode.version()]);
        c.update(cn);
        if let Some(p) = robot_public {
            c.update(p);
        }
        let t = c.sign();
        let mut n = [0u8; NONCE_LEN];
        n.copy_from_slice(&t.as_ref()[..NONCE_LEN]);
        n
    }

    /// The server's key pair of cookie window `window`, made (at random) when `create`
    /// and the window has none yet; `None` when it has none (it expired, or was never
    /// asked for) or the system's random source failed.
    fn window_key(&self, window: u64, create: bool) -> Option<std::sync::Arc<Ephemeral>> {
        let mut cache = self.windows.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, e)) = cache.iter().find(|(w, _)| *w == window) {
            return Some(e.clone());
        }
        if !create {
            return None;
        }
        let e = std::sync::Arc::new(Ephemeral::random().ok()?);
        // The two windows a cookie is accepted in; an older one is dropped, and with it
        // that window's secret.
        cache.push((window, e.clone()));
        cache.sort_by_key(|(w, _)| std::cmp::Reverse(*w));
        cache.truncate(2);
        Some(e)
    }

    /// The challenge nonce for `init` from `addr` at server time `now_s`.
    pub fn issue(&self, now_s: u64, addr: &SocketAddr, init: &Init) -> Nonce {
        self.cookie(
            now_s / COOKIE_WINDOW_S,
            addr,
            init.mode,
            &init.cn,
            init.robot_public.as_ref(),
        )
    }

    /// The whole challenge datagram for `init` from `addr` at `now_s`; `None` only if the
    /// system's random source fails when the window's key pair is made.
    pub fn challenge(&self, now_s: u64, addr: &SocketAddr, init: &Init) -> Option<Vec<u8>> {
        let sn = self.issue(now_s, addr, init);
        let public = self.window_key(now_s / COOKIE_WINDOW_S, true)?.public();
        Some(challenge_datagram(init.mode, &init.cn, &sn, Some(&public)))
    }

    /// The cookie window in which `sn` was issued to `addr` for this mode, nonce and
    /// public key: this one or the one before.
    pub fn check(
        &self,
        now_s: u64,
        addr: &SocketAddr,
        mode: SealMode,
        cn: &Nonce,
        robot_public: Option<&Public>,
        sn: &Nonce,
    ) -> Option<u64> {
        let w = now_s / COOKIE_WINDOW_S;
        [Some(w), w.checked_sub(1)]
            .into_iter()
            .flatten()
            .find(|&w| ct_eq(&self.cookie(w, addr, mode, cn, robot_public), sn))
    }

    /// The session key a sealed hello (its parts `p`, from `addr`, at `now_s`) would be
    /// sealed with: `None` unless its cookie was issued to that address in this window or
    /// the last (and, encrypted, its public key makes a contributory exchange).
    pub fn session_key(
        &self,
        now_s: u64,
        addr: &SocketAddr,
        token: &[u8],
        p: &HelloParts<'_>,
    ) -> Option<SessionKey> {
        let window = self.check(now_s, addr, p.mode, &p.cn, p.robot_public.as_ref(), &p.sn)?;
        self.session_key_in(window, token, p)
    }

    /// [`CookieKey::session_key`] for a hello whose cookie [`CookieKey::check`] found
    /// issued in `window`.
    pub fn session_key_in(
        &self,
        window: u64,
        token: &[u8],
        p: &HelloParts<'_>,
    ) -> Option<SessionKey> {
        let exchange = match (p.mode, p.robot_public) {
            (SealMode::Authenticated, _) => None,
            (SealMode::Encrypted, Some(robot)) => {
                let e = self.window_key(window, false)?;
                Some(Exchange {
                    shared: e.shared(&robot)?,
                    robot,
                    server: e.public(),
                })
            }
            (SealMode::Encrypted, None) => return None,
        };
        Some(SessionKey::derive_with(
            token,
            p.mode,
            &p.cn,
            &p.sn,
            exchange.as_ref(),
        ))
    }
}

/// Splits a datagram into the frame (by the header's length field) and what follows it.
pub fn split_frame(d: &[u8]) -> Option<(&[u8], &[u8])> {
    let len = d.get(field::LEN)?;
    let n = field::HEADER_LEN + usize::from(u16::from_le_bytes([len[0], len[1]])) + field::CRC_LEN;
    (n <= d.len()).then(|| d.split_at(n))
}

/// What a datagram carrying the nonces (the hello) holds, if it has the length of one.
#[derive(Debug, PartialEq, Eq)]
pub struct HelloParts<'a> {
    /// The mode its length says (the cookie, checked against it, confirms it).
    pub mode: SealMode,
    /// The frame (its payload and CRC still encrypted in [`SealMode::Encrypted`]).
    pub frame: &'a [u8],
    /// The robot's nonce.
    pub cn: Nonce,
    /// The server's nonce.
    pub sn: Nonce,
    /// The robot's public key ([`SealMode::Encrypted`]).
    pub robot_public: Option<Public>,
}

/// The parts of a long-trailer datagram (the hello): mode, frame, nonces, public key.
pub fn hello_parts(d: &[u8]) -> Option<HelloParts<'_>> {
    let (frame, trailer) = split_frame(d)?;
    let mode = SealMode::ALL
        .into_iter()
        .find(|m| trailer.len() == m.overhead(true))?;
    let robot_public = match mode {
        SealMode::Authenticated => None,
        SealMode::Encrypted => Some(
            trailer[2 * NONCE_LEN..2 * NONCE_LEN + PUBLIC_LEN]
                .try_into()
                .ok()?,
        ),
    };
    Some(HelloParts {
        mode,
        frame,
        cn: trailer[..NONCE_LEN].try_into().ok()?,
        sn: trailer[NONCE_LEN..2 * NONCE_LEN].try_into().ok()?,
        robot_public,
    })
}

/// What [`SessionKey::open`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Opened<'a> {
    /// The seal holds: the frame (decrypted in [`SealMode::Encrypted`]).
    Authentic(Cow<'a, [u8]>),
    /// Authenticated mode: the tag fails and so does the frame's CRC (or it is no frame):
    /// line noise, to be counted as the corrupt frame it is.
    Noise(&'a [u8]),
    /// The seal fails, and (authenticated mode) the frame passes its CRC: forged, or its
    /// tag was hit in transit. In encrypted mode every datagram whose seal fails.
    Forged,
}

enum Keys {
    Mac(hmac::Key),
    /// Boxed: two expanded ChaCha20-Poly1305 keys are large beside an HMAC key.
    Aead(Box<AeadKeys>),
}

struct AeadKeys {
    to_server: aead::LessSafeKey,
    to_robot: aead::LessSafeKey,
}

impl AeadKeys {
    fn get(&self, dir: Dir) -> &aead::LessSafeKey {
        match dir {
            Dir::ToServer => &self.to_server,
            Dir::ToRobot => &self.to_robot,
        }
    }
}

/// One session's key, and in [`SealMode::Encrypted`] its counters.
pub struct SessionKey {
    mode: SealMode,
    keys: Keys,
    /// What the robot's datagrams carry before the seal until the server has answered:
    /// `cn | sn`, and encrypted the robot's public key.
    long: Vec<u8>,
    /// Encrypted: datagrams sealed so far (the next counter).
    sealed: u64,
    /// Encrypted: the highest counter opened.
    highest: Option<u64>,
}

impl std::fmt::Debug for SessionKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SessionKey({}, ..)", self.mode)
    }
}

/// The ChaCha20-Poly1305 key of one direction, from the session key `k`.
fn direction_key(k: &hmac::Key, label: &[u8]) -> aead::LessSafeKey {
    let bytes = hmac::sign(k, label);
    // An invariant, not input: HMAC-SHA256 gives 32 bytes, ChaCha20-Poly1305's key length.
    let unbound = aead::UnboundKey::new(&aead::CHACHA20_POLY1305, bytes.as_ref())
        .expect("HMAC-SHA256 output is a ChaCha20-Poly1305 key");
    aead::LessSafeKey::new(unbound)
}

/// The full counter nearest above `highest` whose low 32 bits are `low` (RFC 9000, A.3).
fn expand_counter(highest: Option<u64>, low: u32) -> u64 {
    let Some(h) = highest else {
        return u64::from(low);
    };
    const WIN: u64 = 1 << 32;
    const HALF: u64 = WIN / 2;
    let expected = h.saturating_add(1);
    let candidate = (expected & !(WIN - 1)) | u64::from(low);
    if candidate.saturating_add(HALF) <= expected && candidate < u64::MAX - WIN {
        candidate + WIN
    } else if candidate > expected.saturating_add(HALF) && candidate >= WIN {
        candidate - WIN
    } else {
        candidate
    }
}

fn aead_nonce(counter: u64) -> aead::Nonce {
    let mut n = [0u8; aead::NONCE_LEN];
    n[4..].copy_from_slice(&counter.to_le_bytes());
    aead::Nonce::assume_unique_for_key(n)
}

impl SessionKey {
    /// The key of the session sealed in `mode` with these nonces under `token` and no key
    /// exchange: every authenticated session's; an encrypted one always has an exchange
    /// ([`SessionKey::derive_with`]), so this makes a key no encrypted session uses.
    pub fn derive(token: &[u8], mode: SealMode, cn: &Nonce, sn: &Nonce) -> SessionKey {
        SessionKey::derive_with(token, mode, cn, sn, None)
    }

    /// The key of the session sealed in `mode` with these nonces under `token`, and (the
    /// encrypted mode) the handshake's X25519 exchange: k = HMAC-SHA256(token, label | cn |
    /// sn | shared | robot public | server public).
    pub fn derive_with(
        token: &[u8],
        mode: SealMode,
        cn: &Nonce,
        sn: &Nonce,
        exchange: Option<&Exchange>,
    ) -> SessionKey {
        let mut c = hmac::Context::with_key(&hmac::Key::new(hmac::HMAC_SHA256, token));
        c.update(mode.key_label());
        c.update(cn);
        c.update(sn);
        if let Some(x) = exchange {
            c.update(&x.shared);
            c.update(&x.robot);
            c.update(&x.server);
        }
        let k = hmac::Key::new(hmac::HMAC_SHA256, c.sign().as_ref());
        let keys = match mode {
            SealMode::Authenticated => Keys::Mac(k),
            SealMode::Encrypted => Keys::Aead(Box::new(AeadKeys {
                to_server: direction_key(&k, b"to server"),
                to_robot: direction_key(&k, b"to robot"),
            })),
        };
        let mut long = Vec::with_capacity(mode.long_prefix_len());
        long.extend_from_slice(cn);
        long.extend_from_slice(sn);
        if mode == SealMode::Encrypted {
            long.extend_from_slice(&exchange.map_or([0u8; PUBLIC_LEN], |x| x.robot));
        }
        SessionKey {
            mode,
            keys,
            long,
            sealed: 0,
            highest: None,
        }
    }

    /// The session's mode.
    pub fn mode(&self) -> SealMode {
        self.mode
    }

    /// `frame` sealed for `dir`; with the nonces when `long` (see the module docs).
    pub fn seal(&mut self, dir: Dir, frame: &[u8], long: bool) -> Vec<u8> {
        let mut d = Vec::with_capacity(frame.len() + self.mode.overhead(true));
        d.extend_from_slice(frame);
        if long {
            d.extend_from_slice(&self.long);
        }
        match &self.keys {
            Keys::Mac(k) => {
                let t = mac_tag(k, dir, &d);
                d.extend_from_slice(&t);
            }
            Keys::Aead(keys) => {
                let key = keys.get(dir);
                let counter = self.sealed;
                self.sealed += 1;
                d.extend_from_slice(&(counter as u32).to_le_bytes());
                let clear = field::HEADER_LEN.min(frame.len());
                let aad = associated_data(&d[..clear], &d[frame.len()..]);
                let (body, _) = d.split_at_mut(frame.len());
                // ring refuses only inputs of hundreds of gigabytes and a frame is at most
                // 1228 bytes, so this seals; were it refused, an empty datagram would go
                // out, which the receiver drops and the session repairs as a loss.
                match key.seal_in_place_separate_tag(
                    aead_nonce(counter),
                    aead::Aad::from(&aad[..]),
                    &mut body[clear..],
                ) {
                    Ok(tag) => d.extend_from_slice(tag.as_ref()),
                    Err(_) => d.clear(),
                }
            }
        }
        d
    }

    /// Checks (and in [`SealMode::Encrypted`] decrypts) a datagram that went `dir`.
    pub fn open<'a>(&mut self, dir: Dir, d: &'a [u8]) -> Opened<'a> {
        match &self.keys {
            Keys::Mac(k) => open_mac(k, &self.long, dir, d),
            Keys::Aead(keys) => {
                let key = keys.get(dir);
                let Some((frame, trailer)) = split_frame(d) else {
                    return Opened::Forged;
                };
                let nonces_ok = match trailer.len() {
                    ENCRYPTED_TRAILER => true,
                    n if n == SealMode::Encrypted.overhead(true) => {
                        ct_eq(&trailer[..self.long.len()], &self.long)
                    }
                    _ => false,
                };
                if !nonces_ok {
                    return Opened::Forged;
                }
                let (sealed, tag) = trailer.split_at(trailer.len() - AEAD_TAG_LEN);
                let low = &sealed[sealed.len() - COUNTER_LEN..];
                let counter = expand_counter(
                    self.highest,
                    u32::from_le_bytes([low[0], low[1], low[2], low[3]]),
                );
                let aad = associated_data(&frame[..field::HEADER_LEN], sealed);
                let mut buf = Vec::with_capacity(frame.len() + AEAD_TAG_LEN);
                buf.extend_from_slice(frame);
                buf.extend_from_slice(tag);
                let opened = key
                    .open_within(
                        aead_nonce(counter),
                        aead::Aad::from(&aad[..]),
                        &mut buf[field::HEADER_LEN..],
                        0..,
                    )
                    .is_ok();
                if !opened {
                    return Opened::Forged;
                }
                buf.truncate(frame.len());
                self.highest = Some(self.highest.map_or(counter, |h| h.max(counter)));
                Opened::Authentic(Cow::Owned(buf))
            }
        }
    }
}

/// The associated data of an encrypted datagram: the clear header, then what follows the
/// ciphertext up to the tag (the nonces, if any, and the counter).
fn associated_data(header: &[u8], trailer: &[u8]) -> Vec<u8> {
    let mut a = Vec::with_capacity(header.len() + trailer.len());
    a.extend_from_slice(header);
    a.extend_from_slice(trailer);
    a
}

fn mac_tag(k: &hmac::Key, dir: Dir, body: &[u8]) -> [u8; TAG_LEN] {
    let mut c = hmac::Context::with_key(k);
    c.update(&[dir.byte()]);
    c.update(body);
    let mut t = [0u8; TAG_LEN];
    t.copy_from_slice(&c.sign().as_ref()[..TAG_LEN]);
    t
}

fn open_mac<'a>(k: &hmac::Key, long: &[u8], dir: Dir, d: &'a [u8]) -> Opened<'a> {
    let split = split_frame(d);
    let authentic = match split {
        Some((frame, trailer)) if trailer.len() == TAG_LEN || trailer.len() == LONG_TRAILER => {
            let (body, tag) = d.split_at(d.len() - TAG_LEN);
            let nonces_ok = trailer.len() == TAG_LEN || ct_eq(&trailer[..long.len()], long);
            (nonces_ok && ct_eq(&mac_tag(k, dir, body), tag)).then_some(frame)
        }
        _ => None,
    };
    if let Some(frame) = authentic {
        return Opened::Authentic(Cow::Borrowed(frame));
    }
    // Not authentic: noise unless the frame part passes its own CRC.
    if let Some((frame, _)) = split
        && FrameView::new_checked(frame).is_ok()
    {
        return Opened::Forged;
    }
    Opened::Noise(match split {
        Some((frame, trailer)) if trailer.len() == TAG_LEN || trailer.len() == LONG_TRAILER => {
            frame
        }
        // The length field itself may have been hit: the bytes before a short tag.
        _ => &d[..d.len().saturating_sub(TAG_LEN)],
    })
}

/// The robot's end of a sealed session.
#[derive(Debug)]
pub struct SealedPeer {
    key: SessionKey,
    confirmed: bool,
}

impl SealedPeer {
    /// The robot's end once the challenge came.
    pub fn new(key: SessionKey) -> SealedPeer {
        SealedPeer {
            key,
            confirmed: false,
        }
    }

    /// The session's mode.
    pub fn mode(&self) -> SealMode {
        self.key.mode()
    }

    /// A frame sealed for the server.
    pub fn seal(&mut self, frame: &[u8]) -> Vec<u8> {
        let long = !self.confirmed;
        self.key.seal(Dir::ToServer, frame, long)
    }

    /// Checks a datagram from the server.
    pub fn open<'a>(&mut self, d: &'a [u8]) -> Opened<'a> {
        let o = self.key.open(Dir::ToRobot, d);
        if matches!(o, Opened::Authentic(_)) {
            self.confirmed = true;
        }
        o
    }
}

/// Why a sealed handshake did not finish.
#[derive(Debug, thiserror::Error)]
pub enum HandshakeError {
    /// No challenge came in time.
    #[error("no challenge from the server within {0:?} (is it a farhand server with UDP on?)")]
    Timeout(Duration),
    /// The system's random source failed.
    #[error("random source: {0}")]
    Random(String),
}

/// The robot's handshake on a connected socket: sends the init for `mode` every 250 ms
/// until a matching challenge comes, then derives the session key (encrypted: from a fresh
/// X25519 exchange with the server's key in the challenge).
pub async fn handshake(
    sock: &tokio::net::UdpSocket,
    token: &str,
    mode: SealMode,
    timeout: Duration,
) -> Result<SealedPeer, HandshakeError> {
    let random = |e: getrandom::Error| HandshakeError::Random(e.to_string());
    let cn = random_nonce().map_err(random)?;
    let ephemeral = match mode {
        SealMode::Authenticated => None,
        SealMode::Encrypted => Some(Ephemeral::random().map_err(random)?),
    };
    let init = Init {
        mode,
        cn,
        robot_public: ephemeral.as_ref().map(Ephemeral::public),
    }
    .to_bytes();
    let deadline = tokio::time::Instant::now() + timeout;
    let mut buf = [0u8; 2048];
    loop {
        // Until the server is up, sends fail with "connection refused" (ICMP): try again.
        let _ = sock.send(&init).await;
        let retry = (tokio::time::Instant::now() + Duration::from_millis(250)).min(deadline);
        loop {
            match tokio::time::timeout_at(retry, sock.recv(&mut buf)).await {
                Err(_) => break,
                Ok(Ok(n)) => {
                    let Some((sn, server)) = parse_challenge(&buf[..n], mode, &cn) else {
                        continue;
                    };
                    let exchange = match (&ephemeral, server) {
                        (None, _) => None,
                        (Some(e), Some(server)) => match e.shared(&server) {
                            Some(shared) => Some(Exchange {
                                shared,
                                robot: e.public(),
                                server,
                            }),
                            // A point of small order: no challenge of a real server.
                            None => continue,
                        },
                        (Some(_), None) => continue,
                    };
                    return Ok(SealedPeer::new(SessionKey::derive_with(
                        token.as_bytes(),
                        mode,
                        &cn,
                        &sn,
                        exchange.as_ref(),
                    )));
                }
                Ok(Err(_)) => {
                    tokio::time::sleep_until(retry).await;
                    break;
                }
            }
        }
        if tokio::time::Instant::now() >= deadline {
            return Err(HandshakeError::Timeout(timeout));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use farhand_protocol::message::{Hello, Role, SpeechText, TranscriptSource};
    use farhand_protocol::{Frame, Message, channel};

    fn frame() -> Vec<u8> {
        Frame::new(channel::STATE, 7, Message::Heartbeat).to_bytes()
    }

    fn speech() -> Vec<u8> {
        Frame::new(
            channel::COMMAND,
            3,
            Message::SpeechText(SpeechText {
                time_us: 1,
                text: "move the gripper five centimetres up".into(),
                is_final: true,
                source: TranscriptSource::Typed,
                confidence: 1.0,
            }),
        )
        .to_bytes()
    }

    fn key(token: &str, mode: SealMode) -> SessionKey {
        SessionKey::derive(token.as_bytes(), mode, &[1; NONCE_LEN], &[2; NONCE_LEN])
    }

    fn opens(o: &Opened<'_>, f: &[u8]) -> bool {
        matches!(o, Opened::Authentic(g) if g.as_ref() == f)
    }

    #[test]
    fn sealed_frames_open_and_every_changed_bit_is_caught() {
        for mode in SealMode::ALL {
            let f = speech();
            for long in [false, true] {
                let mut tx = key("secret", mode);
                let d = tx.seal(Dir::ToServer, &f, long);
                assert_eq!(d.len(), f.len() + mode.overhead(long), "{mode}");
                assert!(
                    opens(&key("secret", mode).open(Dir::ToServer, &d), &f),
                    "{mode}"
                );
                for bit in 0..d.len() * 8 {
                    let mut m = d.clone();
                    m[bit / 8] ^= 1 << (bit % 8);
                    assert!(
                        !matches!(
                            key("secret", mode).open(Dir::ToServer, &m),
                            Opened::Authentic(_)
                        ),
                        "bit {bit} ({mode}, long {long}) passed"
                    );
                }
            }
        }
    }

    #[test]
    fn encrypted_datagrams_hide_the_payload_and_the_crc_but_not_the_header() {
        let f = speech();
        let text = b"five centimetres";
        assert!(f.windows(text.len()).any(|w| w == text));
        let auth = key("t", SealMode::Authenticated).seal(Dir::ToServer, &f, false);
        assert!(
            auth.windows(text.len()).any(|w| w == text),
            "authenticated is readable"
        );
        let mut k = key("t", SealMode::Encrypted);
        let a = k.seal(Dir::ToServer, &f, false);
        let b = k.seal(Dir::ToServer, &f, false);
        for d in [&a, &b] {
            assert!(
                !d.windows(text.len()).any(|w| w == text),
                "the text is on the wire"
            );
            assert_eq!(
                d[..field::HEADER_LEN],
                f[..field::HEADER_LEN],
                "header in the clear"
            );
            assert_ne!(d[field::HEADER_LEN..f.len()], f[field::HEADER_LEN..]);
        }
        // Each datagram has its own nonce: the same frame twice is two ciphertexts.
        assert_ne!(a[field::HEADER_LEN..f.len()], b[field::HEADER_LEN..f.len()]);
        let mut rx = key("t", SealMode::Encrypted);
        // Reordered, and one replayed: each opens (the protocol session drops the duplicate).
        for d in [&b, &a, &b] {
            assert!(opens(&rx.open(Dir::ToServer, d), &f));
        }
    }

    #[test]
    fn noise_is_told_from_forgery() {
        let mut k = key("secret", SealMode::Authenticated);
        let f = frame();
        let d = k.seal(Dir::ToServer, &f, false);
        // A bit in the frame: its CRC fails too, so it is noise.
        let mut m = d.clone();
        m[8] ^= 4;
        assert!(matches!(k.open(Dir::ToServer, &m), Opened::Noise(_)));
        // A bit in the tag: the frame is intact, so the datagram is taken as forged.
        let mut m = d.clone();
        let last = m.len() - 1;
        m[last] ^= 1;
        assert_eq!(k.open(Dir::ToServer, &m), Opened::Forged);
        // A correct frame sealed with another token, or for the other direction.
        let other = key("wrong", SealMode::Authenticated).seal(Dir::ToServer, &f, false);
        assert_eq!(k.open(Dir::ToServer, &other), Opened::Forged);
        assert_eq!(k.open(Dir::ToRobot, &d), Opened::Forged);
        // A plain frame, garbage, nothing.
        assert_eq!(k.open(Dir::ToServer, &f), Opened::Forged);
        assert!(matches!(k.open(Dir::ToServer, b"junk"), Opened::Noise(_)));
        assert!(matches!(k.open(Dir::ToServer, b""), Opened::Noise(_)));
    }

    #[test]
    fn encrypted_datagrams_open_only_under_their_key_direction_and_mode() {
        let f = frame();
        let mut k = key("secret", SealMode::Encrypted);
        let d = k.seal(Dir::ToServer, &f, false);
        let mut rx = key("secret", SealMode::Encrypted);
        assert_eq!(rx.open(Dir::ToRobot, &d), Opened::Forged, "reflected");
        let mut wrong = key("wrong", SealMode::Encrypted);
        assert_eq!(wrong.open(Dir::ToServer, &d), Opened::Forged);
        let mut auth = key("secret", SealMode::Authenticated);
        let a = auth.seal(Dir::ToServer, &f, false);
        assert_eq!(
            rx.open(Dir::ToServer, &a),
            Opened::Forged,
            "authenticated in an encrypted session"
        );
        assert!(!matches!(
            auth.open(Dir::ToServer, &d),
            Opened::Authentic(_)
        ));
        for junk in [&f[..], b"junk", b""] {
            assert_eq!(rx.open(Dir::ToServer, junk), Opened::Forged);
        }
        assert!(opens(&rx.open(Dir::ToServer, &d), &f));
    }

    #[test]
    fn counters_expand_across_the_wrap_of_their_low_bits() {
        assert_eq!(expand_counter(None, 5), 5);
        assert_eq!(expand_counter(Some(9), 10), 10);
        assert_eq!(expand_counter(Some(9), 3), 3, "a late one");
        let w = 1u64 << 32;
        assert_eq!(expand_counter(Some(w - 2), 1), w + 1, "past the wrap");
        assert_eq!(
            expand_counter(Some(w + 1), (w - 3) as u32),
            w - 3,
            "late, from before it"
        );
        assert_eq!(expand_counter(Some(7 * w + 100), 50), 7 * w + 50);
        assert_eq!(expand_counter(Some(u64::MAX - 1), u32::MAX), u64::MAX);
        // Sealing and opening across the wrap.
        let f = frame();
        let mut tx = key("t", SealMode::Encrypted);
        let mut rx = key("t", SealMode::Encrypted);
        tx.sealed = w - 3;
        rx.highest = Some(w - 4);
        for _ in 0..6 {
            let d = tx.seal(Dir::ToRobot, &f, false);
            assert!(opens(&rx.open(Dir::ToRobot, &d), &f));
        }
        assert_eq!(rx.highest, Some(w + 2));
    }

    #[test]
    fn nonces_of_another_session_do_not_open() {
        for mode in SealMode::ALL {
            let mut a = key("secret", mode);
            let mut b = SessionKey::derive(b"secret", mode, &[1; NONCE_LEN], &[3; NONCE_LEN]);
            let d = b.seal(Dir::ToServer, &frame(), true);
            assert_eq!(a.open(Dir::ToServer, &d), Opened::Forged, "{mode}");
        }
    }

    #[test]
    fn the_robot_drops_the_nonces_once_the_server_answered() {
        for mode in SealMode::ALL {
            let mut peer = SealedPeer::new(key("t", mode));
            let mut server = key("t", mode);
            let f = frame();
            let first = peer.seal(&f);
            assert_eq!(first.len(), f.len() + mode.overhead(true));
            assert!(opens(&server.open(Dir::ToServer, &first), &f));
            assert!(matches!(
                peer.open(&server.seal(Dir::ToRobot, &f, false)),
                Opened::Authentic(_)
            ));
            assert_eq!(peer.seal(&f).len(), f.len() + mode.overhead(false));
        }
    }

    fn init(mode: SealMode, cn: Nonce, robot: &Ephemeral) -> Init {
        Init {
            mode,
            cn,
            robot_public: (mode == SealMode::Encrypted).then(|| robot.public()),
        }
    }

    #[test]
    fn handshake_datagrams_and_cookies() {
        let cn = [9; NONCE_LEN];
        let robot = Ephemeral::from_secret([3; 32]);
        let cookies = CookieKey::random().unwrap();
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:4001".parse().unwrap();
        for mode in SealMode::ALL {
            let i = init(mode, cn, &robot);
            let d = i.to_bytes();
            assert_eq!(d.len(), mode.handshake_len());
            assert_eq!(Init::parse(&d), Some(i));
            assert_eq!(Init::parse(&d[..20]), None);
            let ch = cookies.challenge(100, &a, &i).unwrap();
            assert_eq!(ch.len(), d.len(), "no amplification");
            assert!(is_handshake(&d) && is_handshake(&ch));
            let (sn, server) = parse_challenge(&ch, mode, &cn).unwrap();
            assert_eq!(sn, cookies.issue(100, &a, &i));
            assert_eq!(server.is_some(), mode == SealMode::Encrypted);
            assert_eq!(parse_challenge(&ch, mode, &[8; NONCE_LEN]), None);
            let pk = i.robot_public;
            assert_eq!(cookies.check(100, &a, mode, &cn, pk.as_ref(), &sn), Some(3));
            assert_eq!(
                cookies.check(100 + COOKIE_WINDOW_S, &a, mode, &cn, pk.as_ref(), &sn),
                Some(3)
            );
            assert!(
                cookies
                    .check(100 + 2 * COOKIE_WINDOW_S, &a, mode, &cn, pk.as_ref(), &sn)
                    .is_none()
            );
            assert!(
                cookies
                    .check(100, &b, mode, &cn, pk.as_ref(), &sn)
                    .is_none()
            );
            assert!(
                cookies
                    .check(100, &a, mode, &[8; NONCE_LEN], pk.as_ref(), &sn)
                    .is_none()
            );
        }
        // A cookie and a challenge are for one mode, and (encrypted) one public key.
        let i = init(SealMode::Encrypted, cn, &robot);
        let sn = cookies.issue(100, &a, &i);
        assert!(
            cookies
                .check(100, &a, SealMode::Authenticated, &cn, None, &sn)
                .is_none()
        );
        let other = Ephemeral::from_secret([4; 32]).public();
        assert!(
            cookies
                .check(100, &a, SealMode::Encrypted, &cn, Some(&other), &sn)
                .is_none()
        );
        let ch = cookies.challenge(100, &a, &i).unwrap();
        assert_eq!(parse_challenge(&ch, SealMode::Authenticated, &cn), None);
        let mut unknown = i.to_bytes();
        unknown[3] = 9;
        assert_eq!(Init::parse(&unknown), None);
    }

    /// The robot's and the server's ends of one encrypted handshake.
    fn encrypted_pair(token: &str, cookies: &CookieKey) -> (SealedPeer, Vec<u8>, SessionKey) {
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        let robot = Ephemeral::from_secret([7; 32]);
        let i = init(SealMode::Encrypted, [1; NONCE_LEN], &robot);
        let (sn, server) = parse_challenge(
            &cookies.challenge(100, &a, &i).unwrap(),
            SealMode::Encrypted,
            &i.cn,
        )
        .unwrap();
        let server = server.unwrap();
        let exchange = Exchange {
            shared: robot.shared(&server).unwrap(),
            robot: robot.public(),
            server,
        };
        let mut peer = SealedPeer::new(SessionKey::derive_with(
            token.as_bytes(),
            SealMode::Encrypted,
            &i.cn,
            &sn,
            Some(&exchange),
        ));
        let hello = peer.seal(&frame());
        let parts = hello_parts(&hello).unwrap();
        let key = cookies
            .session_key(100, &a, b"secret", &parts)
            .expect("the cookie holds");
        (peer, hello, key)
    }

    #[test]
    fn an_encrypted_session_keys_from_an_x25519_exchange_not_from_the_token_alone() {
        let cookies = CookieKey::random().unwrap();
        let (mut peer, hello, mut server) = encrypted_pair("secret", &cookies);
        assert_eq!(
            hello.len(),
            frame().len() + SealMode::Encrypted.overhead(true)
        );
        assert!(opens(&server.open(Dir::ToServer, &hello), &frame()));
        assert!(opens(
            &peer.open(&server.seal(Dir::ToRobot, &frame(), false)),
            &frame()
        ));
        // What someone who recorded the session and learns the token later can compute
        // from the datagrams: the token, both nonces, both public keys, but no shared secret.
        let parts = hello_parts(&hello).unwrap();
        let mut recorder = SessionKey::derive(b"secret", SealMode::Encrypted, &parts.cn, &parts.sn);
        assert_eq!(recorder.open(Dir::ToServer, &hello), Opened::Forged);
        // A wrong token on the robot's side fails at the server.
        let (_, hello, mut server) = encrypted_pair("wrong", &cookies);
        assert_eq!(server.open(Dir::ToServer, &hello), Opened::Forged);
    }

    #[test]
    fn the_server_window_key_is_random_and_forgotten_when_its_cookies_expire() {
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        let robot = Ephemeral::from_secret([7; 32]);
        let i = init(SealMode::Encrypted, [1; NONCE_LEN], &robot);
        let server_key = |c: &CookieKey, now_s: u64| {
            parse_challenge(
                &c.challenge(now_s, &a, &i).unwrap(),
                SealMode::Encrypted,
                &i.cn,
            )
            .unwrap()
            .1
            .unwrap()
        };
        let (c1, c2) = (CookieKey::random().unwrap(), CookieKey::random().unwrap());
        // one key pair per window, not derived: two runs (or two windows) differ
        assert_eq!(server_key(&c1, 100), server_key(&c1, 101));
        assert_ne!(server_key(&c1, 100), server_key(&c2, 100));
        assert_ne!(server_key(&c1, 100), server_key(&c1, 100 + COOKIE_WINDOW_S));
        // A hello answering a challenge of window 3 (t = 100) keys while its cookie holds...
        let c = CookieKey::random().unwrap();
        let (_, hello, _) = encrypted_pair("secret", &c);
        let parts = hello_parts(&hello).unwrap();
        let later = 100 + COOKIE_WINDOW_S;
        let _ = server_key(&c, later); // the next window's first challenge
        let mut key = c
            .session_key(later, &a, b"secret", &parts)
            .expect("cookie holds");
        assert!(opens(&key.open(Dir::ToServer, &hello), &frame()));
        // ...and once a third window's key is made, window 3's secret is gone: even a
        // cookie check that still passed could not make the session key again.
        let _ = server_key(&c, 100 + 2 * COOKIE_WINDOW_S);
        assert!(c.session_key_in(3, b"secret", &parts).is_none());
        let mut other = c
            .session_key_in(4, b"secret", &parts)
            .expect("window 4 has a key");
        assert_eq!(
            other.open(Dir::ToServer, &hello),
            Opened::Forged,
            "another window's key"
        );
    }

    #[test]
    fn a_public_key_of_small_order_makes_no_session() {
        let cookies = CookieKey::random().unwrap();
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        // 0 and 1 are points of small order: X25519 with them is all zeros for any secret.
        for bad in [[0u8; 32], {
            let mut one = [0u8; 32];
            one[0] = 1;
            one
        }] {
            assert_eq!(Ephemeral::from_secret([5; 32]).shared(&bad), None);
            let i = Init {
                mode: SealMode::Encrypted,
                cn: [2; NONCE_LEN],
                robot_public: Some(bad),
            };
            let sn = cookies.issue(100, &a, &i);
            let mut d = frame();
            d.extend_from_slice(&i.cn);
            d.extend_from_slice(&sn);
            d.extend_from_slice(&bad);
            d.extend_from_slice(&[0; ENCRYPTED_TRAILER]);
            let parts = hello_parts(&d).unwrap();
            assert_eq!(parts.robot_public, Some(bad));
            assert!(cookies.session_key(100, &a, b"secret", &parts).is_none());
        }
    }

    #[test]
    fn a_sealed_hello_carries_its_nonces_and_its_mode() {
        let hello = Frame::new(
            channel::CONTROL,
            0,
            Message::Hello(Hello::new(Role::Robot, "", "r")),
        )
        .to_bytes();
        for mode in SealMode::ALL {
            let mut k = key("t", mode);
            let d = k.seal(Dir::ToServer, &hello, true);
            let parts = hello_parts(&d).unwrap();
            assert_eq!(parts.mode, mode);
            assert_eq!(parts.frame.len(), hello.len());
            assert_eq!((parts.cn, parts.sn), ([1; NONCE_LEN], [2; NONCE_LEN]));
            assert!(hello_parts(&k.seal(Dir::ToServer, &hello, false)).is_none());
        }
    }
}
