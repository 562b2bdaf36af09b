//! Sealed UDP: every datagram between the server and a UDP robot carries a message
//! authentication code keyed from the access token, and the token itself never crosses
//! the network.
//!
//! The frame's CRC32 catches line noise, not intent: anyone who can put a datagram on the
//! path with the robot's (or the server's) address could otherwise inject robot states,
//! motion targets or instructions with a correct CRC, or push a channel's sequence far
//! ahead so that the real stream is taken as stale. WebSocket peers get TLS
//! (`--tls-cert`); UDP robots get this. It authenticates (integrity and origin), it does
//! not encrypt: what a robot streams (joint angles, targets) is readable on the path, but
//! nothing on the path can forge, alter or replay it into another session.
//!
//! ```text
//!   robot                                              server
//!   INIT  "FHI\x01" cn[16] 0[16]          ------>      (stateless) sn = HMAC(secret, window | addr | cn)
//!                                          <------      CHALLENGE "FHC\x01" cn[16] sn[16]
//!   k = HMAC-SHA256(token, "farhand sealed udp v1" | cn | sn)
//!   hello frame | cn | sn | tag           ------>      checks sn (this or the last window), derives k,
//!                                                       checks the tag, opens the session
//!                                          <------      frame | tag
//!   frame | tag (once a sealed answer came)  <----->
//!
//!   tag = HMAC-SHA256(k, direction | everything before the tag)[..8]
//!   direction: 1 robot -> server, 2 server -> robot
//! ```
//!
//! * The init and the challenge are the same size (36 bytes), so a forged source address
//!   draws no amplification; the server keeps no state for an init. The challenge nonce
//!   `sn` is a cookie bound to the address, the robot's nonce and a 30 s window, so a
//!   captured hello is useless from another address and after a minute.
//! * Each session has its own key (fresh `cn` from the robot, fresh `sn` from the server).
//!   Within a session, a replayed datagram is a duplicate to the protocol session (the tag
//!   covers the header's channel and sequence); the direction byte keeps a datagram from
//!   being reflected back to its sender.
//! * Until the robot has received one authentic datagram, it appends `cn | sn` to every
//!   datagram (so the hello, and its retransmissions, carry what the server needs to check
//!   it); after that only the tag.
//! * A datagram whose tag fails is dropped (counted as `bad_tag`) unless its frame also
//!   fails its CRC: that is line noise, handed to the protocol session as the corrupt frame
//!   it is (counted, NACKed when its claimed sequence is in the window, never delivered).
//!   So a frame the session accepts has always passed the tag.
//! * 8 bytes of tag: a forgery succeeds with probability 2^-64 per datagram sent, and each
//!   one costs the forger a datagram. The overhead is 8 bytes per datagram (40 on the
//!   hello).
//!
//! HMAC-SHA256 comes from `ring`, already in the build for TLS.

use std::net::SocketAddr;
use std::time::Duration;

use farhand_protocol::FrameView;
use farhand_protocol::frame::field;
use ring::hmac;

/// Length of each nonce.
pub const NONCE_LEN: usize = 16;
/// Length of the tag on every datagram.
pub const TAG_LEN: usize = 8;
/// What the datagrams before the first authentic answer carry after the frame.
pub const LONG_TRAILER: usize = 2 * NONCE_LEN + TAG_LEN;
/// Length of an init and of a challenge.
pub const HANDSHAKE_LEN: usize = 4 + 2 * NONCE_LEN;
/// Seconds a challenge cookie is issued for (it is accepted in this window and the next).
pub const COOKIE_WINDOW_S: u64 = 30;

const INIT_MAGIC: &[u8; 4] = b"FHI\x01";
const CHALLENGE_MAGIC: &[u8; 4] = b"FHC\x01";
const KEY_LABEL: &[u8] = b"farhand sealed udp v1";
const COOKIE_LABEL: &[u8] = b"farhand udp cookie v1";

/// A nonce.
pub type Nonce = [u8; NONCE_LEN];

/// Which way a datagram goes (part of what the tag covers).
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

/// The robot's init: asks for a challenge.
pub fn init_datagram(cn: &Nonce) -> [u8; HANDSHAKE_LEN] {
    let mut d = [0u8; HANDSHAKE_LEN];
    d[..4].copy_from_slice(INIT_MAGIC);
    d[4..4 + NONCE_LEN].copy_from_slice(cn);
    d
}

/// The robot's nonce, when `d` is an init.
pub fn parse_init(d: &[u8]) -> Option<Nonce> {
    if d.len() != HANDSHAKE_LEN || &d[..4] != INIT_MAGIC {
        return None;
    }
    d[4..4 + NONCE_LEN].try_into().ok()
}

/// The server's challenge to the init with `cn`.
pub fn challenge_datagram(cn: &Nonce, sn: &Nonce) -> [u8; HANDSHAKE_LEN] {
    let mut d = [0u8; HANDSHAKE_LEN];
    d[..4].copy_from_slice(CHALLENGE_MAGIC);
    d[4..4 + NONCE_LEN].copy_from_slice(cn);
    d[4 + NONCE_LEN..].copy_from_slice(sn);
    d
}

/// The server's nonce, when `d` is a challenge to the init with `cn`.
pub fn parse_challenge(d: &[u8], cn: &Nonce) -> Option<Nonce> {
    if d.len() != HANDSHAKE_LEN || &d[..4] != CHALLENGE_MAGIC || &d[4..4 + NONCE_LEN] != cn {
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

    fn cookie(&self, window: u64, addr: &SocketAddr, cn: &Nonce) -> Nonce {
        let mut c = hmac::Context::with_key(&self.0);
        c.update(COOKIE_LABEL);
        c.update(&window.to_le_bytes());
        match addr {
            SocketAddr::V4(a) => c.update(&a.ip().octets()),
            SocketAddr::V6(a) => c.update(&a.ip().octets()),
        }
        c.update(&addr.port().to_le_bytes());
        c.update(cn);
        let t = c.sign();
        let mut n = [0u8; NONCE_LEN];
        n.copy_from_slice(&t.as_ref()[..NONCE_LEN]);
        n
    }

    /// The challenge nonce for an init from `addr` at server time `now_s`.
    pub fn issue(&self, now_s: u64, addr: &SocketAddr, cn: &Nonce) -> Nonce {
        self.cookie(now_s / COOKIE_WINDOW_S, addr, cn)
    }

    /// Whether `sn` was issued to `addr` for `cn` in this window or the one before.
    pub fn check(&self, now_s: u64, addr: &SocketAddr, cn: &Nonce, sn: &Nonce) -> bool {
        let w = now_s / COOKIE_WINDOW_S;
        ct_eq(&self.cookie(w, addr, cn), sn) || (w > 0 && ct_eq(&self.cookie(w - 1, addr, cn), sn))
    }
}

/// Splits a datagram into the frame (by the header's length field) and what follows it.
pub fn split_frame(d: &[u8]) -> Option<(&[u8], &[u8])> {
    let len = d.get(field::LEN)?;
    let n = field::HEADER_LEN + usize::from(u16::from_le_bytes([len[0], len[1]])) + field::CRC_LEN;
    (n <= d.len()).then(|| d.split_at(n))
}

/// The nonces a long-trailer datagram (the hello) carries: `(frame, cn, sn)`.
pub fn hello_parts(d: &[u8]) -> Option<(&[u8], Nonce, Nonce)> {
    let (frame, trailer) = split_frame(d)?;
    if trailer.len() != LONG_TRAILER {
        return None;
    }
    let cn = trailer[..NONCE_LEN].try_into().ok()?;
    let sn = trailer[NONCE_LEN..2 * NONCE_LEN].try_into().ok()?;
    Some((frame, cn, sn))
}

/// What [`SessionKey::open`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Opened<'a> {
    /// The tag holds: the frame.
    Authentic(&'a [u8]),
    /// The tag fails and so does the frame's CRC (or it is no frame): line noise, to be
    /// counted as the corrupt frame it is.
    Noise(&'a [u8]),
    /// The frame passes its CRC but the tag fails: forged, or its tag was hit in transit.
    Forged,
}

/// One session's key.
pub struct SessionKey {
    key: hmac::Key,
    cn: Nonce,
    sn: Nonce,
}

impl std::fmt::Debug for SessionKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SessionKey(..)")
    }
}

impl SessionKey {
    /// The key of the session with these nonces under `token`.
    pub fn derive(token: &[u8], cn: &Nonce, sn: &Nonce) -> SessionKey {
        let mut c = hmac::Context::with_key(&hmac::Key::new(hmac::HMAC_SHA256, token));
        c.update(KEY_LABEL);
        c.update(cn);
        c.update(sn);
        SessionKey {
            key: hmac::Key::new(hmac::HMAC_SHA256, c.sign().as_ref()),
            cn: *cn,
            sn: *sn,
        }
    }

    fn tag(&self, dir: Dir, body: &[u8]) -> [u8; TAG_LEN] {
        let mut c = hmac::Context::with_key(&self.key);
        c.update(&[dir.byte()]);
        c.update(body);
        let mut t = [0u8; TAG_LEN];
        t.copy_from_slice(&c.sign().as_ref()[..TAG_LEN]);
        t
    }

    /// `frame` sealed for `dir`; with the nonces when `long` (see the module docs).
    pub fn seal(&self, dir: Dir, frame: &[u8], long: bool) -> Vec<u8> {
        let mut d = Vec::with_capacity(frame.len() + LONG_TRAILER);
        d.extend_from_slice(frame);
        if long {
            d.extend_from_slice(&self.cn);
            d.extend_from_slice(&self.sn);
        }
        let t = self.tag(dir, &d);
        d.extend_from_slice(&t);
        d
    }

    /// Checks a datagram that went `dir`.
    pub fn open<'a>(&self, dir: Dir, d: &'a [u8]) -> Opened<'a> {
        let split = split_frame(d);
        let authentic = match split {
            Some((frame, trailer)) if trailer.len() == TAG_LEN || trailer.len() == LONG_TRAILER => {
                let (body, tag) = d.split_at(d.len() - TAG_LEN);
                let nonces_ok = trailer.len() == TAG_LEN
                    || (ct_eq(&trailer[..NONCE_LEN], &self.cn)
                        && ct_eq(&trailer[NONCE_LEN..2 * NONCE_LEN], &self.sn));
                (nonces_ok && ct_eq(&self.tag(dir, body), tag)).then_some(frame)
            }
            _ => None,
        };
        if let Some(frame) = authentic {
            return Opened::Authentic(frame);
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

    /// A frame sealed for the server.
    pub fn seal(&self, frame: &[u8]) -> Vec<u8> {
        self.key.seal(Dir::ToServer, frame, !self.confirmed)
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

/// The robot's handshake on a connected socket: sends the init every 250 ms until a
/// matching challenge comes, then derives the session key.
pub async fn handshake(
    sock: &tokio::net::UdpSocket,
    token: &str,
    timeout: Duration,
) -> Result<SealedPeer, HandshakeError> {
    let cn = random_nonce().map_err(|e| HandshakeError::Random(e.to_string()))?;
    let init = init_datagram(&cn);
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
                    if let Some(sn) = parse_challenge(&buf[..n], &cn) {
                        return Ok(SealedPeer::new(SessionKey::derive(
                            token.as_bytes(),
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
    use farhand_protocol::message::{Hello, Role};
    use farhand_protocol::{Frame, Message, channel};

    fn frame() -> Vec<u8> {
        Frame::new(channel::STATE, 7, Message::Heartbeat).to_bytes()
    }

    fn key(token: &str) -> SessionKey {
        SessionKey::derive(token.as_bytes(), &[1; NONCE_LEN], &[2; NONCE_LEN])
    }

    #[test]
    fn sealed_frames_open_and_every_changed_bit_is_caught() {
        let k = key("secret");
        let f = frame();
        for long in [false, true] {
            let d = k.seal(Dir::ToServer, &f, long);
            assert_eq!(d.len(), f.len() + if long { LONG_TRAILER } else { TAG_LEN });
            assert_eq!(k.open(Dir::ToServer, &d), Opened::Authentic(&f[..]));
            for bit in 0..d.len() * 8 {
                let mut m = d.clone();
                m[bit / 8] ^= 1 << (bit % 8);
                assert!(
                    !matches!(k.open(Dir::ToServer, &m), Opened::Authentic(_)),
                    "bit {bit} (long {long}) passed"
                );
            }
        }
    }

    #[test]
    fn noise_is_told_from_forgery() {
        let k = key("secret");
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
        let other = key("wrong").seal(Dir::ToServer, &f, false);
        assert_eq!(k.open(Dir::ToServer, &other), Opened::Forged);
        assert_eq!(k.open(Dir::ToRobot, &d), Opened::Forged);
        // A plain frame, garbage, nothing.
        assert_eq!(k.open(Dir::ToServer, &f), Opened::Forged);
        assert!(matches!(k.open(Dir::ToServer, b"junk"), Opened::Noise(_)));
        assert!(matches!(k.open(Dir::ToServer, b""), Opened::Noise(_)));
    }

    #[test]
    fn nonces_of_another_session_do_not_open() {
        let a = key("secret");
        let b = SessionKey::derive(b"secret", &[1; NONCE_LEN], &[3; NONCE_LEN]);
        let d = b.seal(Dir::ToServer, &frame(), true);
        assert_eq!(a.open(Dir::ToServer, &d), Opened::Forged);
    }

    #[test]
    fn the_robot_drops_the_nonces_once_the_server_answered() {
        let mut peer = SealedPeer::new(key("t"));
        let server = key("t");
        let f = frame();
        let first = peer.seal(&f);
        assert_eq!(first.len(), f.len() + LONG_TRAILER);
        assert!(matches!(
            peer.open(&server.seal(Dir::ToRobot, &f, true)),
            Opened::Authentic(_)
        ));
        assert_eq!(peer.seal(&f).len(), f.len() + TAG_LEN);
    }

    #[test]
    fn handshake_datagrams_and_cookies() {
        let cn = [9; NONCE_LEN];
        let init = init_datagram(&cn);
        assert_eq!(parse_init(&init), Some(cn));
        assert_eq!(parse_init(&init[..20]), None);
        let cookies = CookieKey::random().unwrap();
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:4001".parse().unwrap();
        let sn = cookies.issue(100, &a, &cn);
        let ch = challenge_datagram(&cn, &sn);
        assert_eq!(ch.len(), init.len(), "no amplification");
        assert_eq!(parse_challenge(&ch, &cn), Some(sn));
        assert_eq!(parse_challenge(&ch, &[8; NONCE_LEN]), None);
        assert!(cookies.check(100, &a, &cn, &sn));
        assert!(cookies.check(100 + COOKIE_WINDOW_S, &a, &cn, &sn));
        assert!(!cookies.check(100 + 2 * COOKIE_WINDOW_S, &a, &cn, &sn));
        assert!(!cookies.check(100, &b, &cn, &sn));
        assert!(!cookies.check(100, &a, &[8; NONCE_LEN], &sn));
    }

    #[test]
    fn a_sealed_hello_carries_its_nonces() {
        let k = key("t");
        let hello = Frame::new(
            channel::CONTROL,
            0,
            Message::Hello(Hello::new(Role::Robot, "", "r")),
        )
        .to_bytes();
        let d = k.seal(Dir::ToServer, &hello, true);
        let (frame, cn, sn) = hello_parts(&d).unwrap();
        assert_eq!(frame, &hello[..]);
        assert_eq!((cn, sn), ([1; NONCE_LEN], [2; NONCE_LEN]));
        assert!(hello_parts(&k.seal(Dir::ToServer, &hello, false)).is_none());
    }
}
