//! Sealed UDP: every datagram between the server and a UDP robot is authenticated with a
//! key derived from the access token and both ends' nonces, and by default encrypted; the
//! token itself never crosses the network.
//!
//! The frame's CRC32 catches line noise, not intent: anyone who can put a datagram on the
//! path with the robot's (or the server's) address could otherwise inject robot states,
//! motion targets or instructions with a correct CRC, or push a channel's sequence far
//! ahead so that the real stream is taken as stale. WebSocket peers get TLS
//! (`--tls-cert`); UDP robots get this, in one of two modes the robot chooses
//! ([`SealMode`], `farhand robot --seal`; a server can refuse the first with
//! `--udp-seal encrypted`):
//!
//! * `authenticated` (version 1): an 8-byte tag, HMAC-SHA256 over the whole datagram. What
//!   the robot streams (joint angles, targets, instructions) is readable on the path, but
//!   nothing on the path can forge, alter or replay it into another session.
//! * `encrypted` (version 2, the robot's default): ChaCha20-Poly1305. The frame's header
//!   (channel, sequence, acks, length: what routing and loss recovery need) stays readable
//!   and is authenticated; the payload and the CRC are encrypted. 20 bytes per datagram:
//!   a 4-byte counter and the 16-byte Poly1305 tag.
//!
//! ```text
//!   robot                                              server
//!   INIT  "FHI" v cn[16] 0[16]            ------>      (stateless) sn = HMAC(secret, window | addr | v | cn)
//!                                          <------      CHALLENGE "FHC" v cn[16] sn[16]
//!   k = HMAC-SHA256(token, "farhand sealed udp v<v>" | cn | sn)
//!   hello frame | cn | sn | seal          ------>      checks sn (this or the last window), derives k,
//!                                                       checks the seal, opens the session
//!                                          <------      frame | seal
//!   frame | seal (once a sealed answer came)  <----->
//!
//!   v = 1, authenticated: seal = HMAC-SHA256(k, direction | everything before the seal)[..8]
//!                         direction: 1 robot -> server, 2 server -> robot
//!   v = 2, encrypted:     k_dir = HMAC-SHA256(k, "to server" | "to robot"), one key each way
//!                         datagram = header | ChaCha20(payload | crc) | [cn | sn] | ctr[4] | tag[16]
//!                         nonce = 0[4] | counter (u64 LE; the datagram carries its low 32 bits)
//!                         associated data = header | [cn | sn] | ctr
//! ```
//!
//! * The init and the challenge are the same size (36 bytes), so a forged source address
//!   draws no amplification; the server keeps no state for an init. The challenge nonce
//!   `sn` is a cookie bound to the address, the mode, the robot's nonce and a 30 s window,
//!   so a captured hello is useless from another address and after a minute.
//! * Each session has its own key (fresh `cn` from the robot, fresh `sn` from the server),
//!   and the key label names the mode, so a datagram of one mode never opens in the other.
//!   Within a session, a replayed datagram is a duplicate to the protocol session (the seal
//!   covers the header's channel and sequence); the direction byte (authenticated) or the
//!   key per direction (encrypted) keeps a datagram from being reflected to its sender.
//! * Encrypted: each direction's counter starts at 0 and counts every datagram sealed, so
//!   no nonce repeats under a key (2^64 datagrams). The receiver takes the full counter
//!   nearest above the highest it has opened with the low 32 bits the datagram carries (as
//!   QUIC expands packet numbers); a wrong guess fails the tag, as a forgery would.
//! * Until the robot has received one authentic datagram, it appends `cn | sn` to every
//!   datagram (so the hello, and its retransmissions, carry what the server needs to check
//!   it); after that only the seal.
//! * Authenticated: a datagram whose tag fails is dropped (counted as `bad_tag`) unless its
//!   frame also fails its CRC: that is line noise, handed to the protocol session as the
//!   corrupt frame it is (counted, NACKed when its claimed sequence is in the window, never
//!   delivered). Encrypted: the CRC is under the cipher, so noise and forgery look alike:
//!   every datagram whose tag fails is dropped and counted as `bad_tag`, and the session
//!   repairs it as a loss (acks, fitting, retransmission). Either way a frame the session
//!   accepts has always passed its seal.
//! * A forgery succeeds with probability 2^-64 (authenticated) or about 2^-100
//!   (Poly1305) per datagram sent, and each one costs the forger a datagram. Overhead per
//!   datagram: 8 bytes authenticated, 20 encrypted (40 and 52 on the datagrams before the
//!   first answer).
//!
//! HMAC-SHA256 and ChaCha20-Poly1305 come from `ring`, already in the build for TLS.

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
/// Length of an init and of a challenge.
pub const HANDSHAKE_LEN: usize = 4 + 2 * NONCE_LEN;
/// Seconds a challenge cookie is issued for (it is accepted in this window and the next).
pub const COOKIE_WINDOW_S: u64 = 30;

const INIT_MAGIC: &[u8; 3] = b"FHI";
const CHALLENGE_MAGIC: &[u8; 3] = b"FHC";
const COOKIE_LABEL: &[u8] = b"farhand udp cookie v1";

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

    /// Bytes the seal adds to a frame: `long` for the datagrams that also carry the nonces.
    pub fn overhead(self, long: bool) -> usize {
        let nonces = if long { 2 * NONCE_LEN } else { 0 };
        nonces
            + match self {
                SealMode::Authenticated => TAG_LEN,
                SealMode::Encrypted => ENCRYPTED_TRAILER,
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

/// The robot's init: asks for a challenge for a session sealed in `mode`.
pub fn init_datagram(mode: SealMode, cn: &Nonce) -> [u8; HANDSHAKE_LEN] {
    let mut d = [0u8; HANDSHAKE_LEN];
    d[..3].copy_from_slice(INIT_MAGIC);
    d[3] = mode.version();
    d[4..4 + NONCE_LEN].copy_from_slice(cn);
    d
}

/// The mode and the robot's nonce, when `d` is an init.
pub fn parse_init(d: &[u8]) -> Option<(SealMode, Nonce)> {
    if d.len() != HANDSHAKE_LEN || &d[..3] != INIT_MAGIC {
        return None;
    }
    Some((
        SealMode::from_version(d[3])?,
        d[4..4 + NONCE_LEN].try_into().ok()?,
    ))
}

/// The server's challenge to the init with `mode` and `cn`.
pub fn challenge_datagram(mode: SealMode, cn: &Nonce, sn: &Nonce) -> [u8; HANDSHAKE_LEN] {
    let mut d = [0u8; HANDSHAKE_LEN];
    d[..3].copy_from_slice(CHALLENGE_MAGIC);
    d[3] = mode.version();
    d[4..4 + NONCE_LEN].copy_from_slice(cn);
    d[4 + NONCE_LEN..].copy_from_slice(sn);
    d
}

/// The server's nonce, when `d` is a challenge to the init with `mode` and `cn`.
pub fn parse_challenge(d: &[u8], mode: SealMode, cn: &Nonce) -> Option<Nonce> {
    if d.len() != HANDSHAKE_LEN
        || &d[..3] != CHALLENGE_MAGIC
        || d[3] != mode.version()
        || &d[4..4 + NONCE_LEN] != cn
    {
        return None;
    }
    d[4 + NONCE_LEN..].try_into().ok()
}

/// Whether `a` and `b` are equal, in time that depends only on their lengths.
pub fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The server's cookie key: challenges are computed, not stored.
pub struct CookieKey(hmac::Key);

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
        Ok(CookieKey(hmac::Key::new(hmac::HMAC_SHA256, &k)))
    }

    fn cookie(&self, window: u64, addr: &SocketAddr, mode: SealMode, cn: &Nonce) -> Nonce {
        let mut c = hmac::Context::with_key(&self.0);
        c.update(COOKIE_LABEL);
        c.update(&window.to_le_bytes());
        match addr {
            SocketAddr::V4(a) => c.update(&a.ip().octets()),
            SocketAddr::V6(a) => c.update(&a.ip().octets()),
        }
        c.update(&addr.port().to_le_bytes());
        c.update(&[mode.version()]);
        c.update(cn);
        let t = c.sign();
        let mut n = [0u8; NONCE_LEN];
        n.copy_from_slice(&t.as_ref()[..NONCE_LEN]);
        n
    }

    /// The challenge nonce for an init from `addr` at server time `now_s`.
    pub fn issue(&self, now_s: u64, addr: &SocketAddr, mode: SealMode, cn: &Nonce) -> Nonce {
        self.cookie(now_s / COOKIE_WINDOW_S, addr, mode, cn)
    }

    /// Whether `sn` was issued to `addr` for `mode` and `cn` in this window or the one
    /// before.
    pub fn check(
        &self,
        now_s: u64,
        addr: &SocketAddr,
        mode: SealMode,
        cn: &Nonce,
        sn: &Nonce,
    ) -> bool {
        let w = now_s / COOKIE_WINDOW_S;
        ct_eq(&self.cookie(w, addr, mode, cn), sn)
            || (w > 0 && ct_eq(&self.cookie(w - 1, addr, mode, cn), sn))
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
}

/// The parts of a long-trailer datagram (the hello): mode, frame and nonces.
pub fn hello_parts(d: &[u8]) -> Option<HelloParts<'_>> {
    let (frame, trailer) = split_frame(d)?;
    let mode = SealMode::ALL
        .into_iter()
        .find(|m| trailer.len() == m.overhead(true))?;
    Some(HelloParts {
        mode,
        frame,
        cn: trailer[..NONCE_LEN].try_into().ok()?,
        sn: trailer[NONCE_LEN..2 * NONCE_LEN].try_into().ok()?,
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
    cn: Nonce,
    sn: Nonce,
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
    /// The key of the session sealed in `mode` with these nonces under `token`.
    pub fn derive(token: &[u8], mode: SealMode, cn: &Nonce, sn: &Nonce) -> SessionKey {
        let mut c = hmac::Context::with_key(&hmac::Key::new(hmac::HMAC_SHA256, token));
        c.update(mode.key_label());
        c.update(cn);
        c.update(sn);
        let k = hmac::Key::new(hmac::HMAC_SHA256, c.sign().as_ref());
        let keys = match mode {
            SealMode::Authenticated => Keys::Mac(k),
            SealMode::Encrypted => Keys::Aead(Box::new(AeadKeys {
                to_server: direction_key(&k, b"to server"),
                to_robot: direction_key(&k, b"to robot"),
            })),
        };
        SessionKey {
            mode,
            keys,
            cn: *cn,
            sn: *sn,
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
            d.extend_from_slice(&self.cn);
            d.extend_from_slice(&self.sn);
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
            Keys::Mac(k) => open_mac(k, &self.cn, &self.sn, dir, d),
            Keys::Aead(keys) => {
                let key = keys.get(dir);
                let Some((frame, trailer)) = split_frame(d) else {
                    return Opened::Forged;
                };
                let nonces_ok = match trailer.len() {
                    ENCRYPTED_TRAILER => true,
                    n if n == SealMode::Encrypted.overhead(true) => {
                        ct_eq(&trailer[..NONCE_LEN], &self.cn)
                            && ct_eq(&trailer[NONCE_LEN..2 * NONCE_LEN], &self.sn)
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

fn open_mac<'a>(k: &hmac::Key, cn: &Nonce, sn: &Nonce, dir: Dir, d: &'a [u8]) -> Opened<'a> {
    let split = split_frame(d);
    let authentic = match split {
        Some((frame, trailer)) if trailer.len() == TAG_LEN || trailer.len() == LONG_TRAILER => {
            let (body, tag) = d.split_at(d.len() - TAG_LEN);
            let nonces_ok = trailer.len() == TAG_LEN
                || (ct_eq(&trailer[..NONCE_LEN], cn)
                    && ct_eq(&trailer[NONCE_LEN..2 * NONCE_LEN], sn));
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
/// until a matching challenge comes, then derives the session key.
pub async fn handshake(
    sock: &tokio::net::UdpSocket,
    token: &str,
    mode: SealMode,
    timeout: Duration,
) -> Result<SealedPeer, HandshakeError> {
    let cn = random_nonce().map_err(|e| HandshakeError::Random(e.to_string()))?;
    let init = init_datagram(mode, &cn);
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
                    if let Some(sn) = parse_challenge(&buf[..n], mode, &cn) {
                        return Ok(SealedPeer::new(SessionKey::derive(
                            token.as_bytes(),
                            mode,
                            &cn,
                            &sn,
                        )));
                    }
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

    #[test]
    fn handshake_datagrams_and_cookies() {
        let cn = [9; NONCE_LEN];
        let cookies = CookieKey::random().unwrap();
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:4001".parse().unwrap();
        for mode in SealMode::ALL {
            let init = init_datagram(mode, &cn);
            assert_eq!(parse_init(&init), Some((mode, cn)));
            assert_eq!(parse_init(&init[..20]), None);
            let sn = cookies.issue(100, &a, mode, &cn);
            let ch = challenge_datagram(mode, &cn, &sn);
            assert_eq!(ch.len(), init.len(), "no amplification");
            assert_eq!(parse_challenge(&ch, mode, &cn), Some(sn));
            assert_eq!(parse_challenge(&ch, mode, &[8; NONCE_LEN]), None);
            assert!(cookies.check(100, &a, mode, &cn, &sn));
            assert!(cookies.check(100 + COOKIE_WINDOW_S, &a, mode, &cn, &sn));
            assert!(!cookies.check(100 + 2 * COOKIE_WINDOW_S, &a, mode, &cn, &sn));
            assert!(!cookies.check(100, &b, mode, &cn, &sn));
            assert!(!cookies.check(100, &a, mode, &[8; NONCE_LEN], &sn));
        }
        // A cookie and a challenge are for one mode.
        let sn = cookies.issue(100, &a, SealMode::Encrypted, &cn);
        assert!(!cookies.check(100, &a, SealMode::Authenticated, &cn, &sn));
        let ch = challenge_datagram(SealMode::Encrypted, &cn, &sn);
        assert_eq!(parse_challenge(&ch, SealMode::Authenticated, &cn), None);
        let mut unknown = init_datagram(SealMode::Encrypted, &cn);
        unknown[3] = 9;
        assert_eq!(parse_init(&unknown), None);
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
