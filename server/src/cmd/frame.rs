//! `farhand frame inspect`: decode frames given as hex and print them, or the exact error.
//!
//! Input is hex text (whitespace, `0x` prefixes and `:`/`,` separators are ignored), one
//! frame per line, from a file or standard input. `--encode` does the reverse: it reads
//! frames as JSON (the serde form of `Frame`), one per line, and prints their hex.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use farhand_protocol::session::{BUNDLE_KIND, PARITY_KIND, decode_datagram};
use farhand_protocol::{Frame, FrameError, FrameView};
use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;

/// Largest input accepted, in bytes of text.
const MAX_INPUT: u64 = 16 * 1024 * 1024;

/// `farhand frame ...`
#[derive(Debug, Subcommand)]
pub enum FrameCommand {
    /// Decode frames (hex, one per line) and print each as JSON, or its decode error.
    Inspect(InspectArgs),
    /// Encode frames given as JSON (one per line) and print them as hex.
    Encode(EncodeArgs),
}

/// Arguments of `frame inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// File of hex frames, one per line (default: standard input).
    pub file: Option<PathBuf>,
    /// Print compact one-line JSON instead of pretty JSON.
    #[arg(long)]
    pub compact: bool,
}

/// Arguments of `frame encode`.
#[derive(Debug, Args)]
pub struct EncodeArgs {
    /// File of JSON frames, one per line (default: standard input).
    pub file: Option<PathBuf>,
}

/// Runs a `frame` subcommand. Exit code 0 when every frame decoded, 1 otherwise.
pub fn run(cmd: FrameCommand) -> Result<ExitCode> {
    match cmd {
        FrameCommand::Inspect(a) => {
            let text = read_input(a.file.as_deref())?;
            let mut out = std::io::stdout().lock();
            let all_ok = inspect(&text, a.compact, &mut out)?;
            Ok(if all_ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        FrameCommand::Encode(a) => {
            let text = read_input(a.file.as_deref())?;
            let mut out = std::io::stdout().lock();
            for (n, line) in text.lines().enumerate() {
                if line.trim().is_empty() {
                    continue;
                }
                let frame: Frame = serde_json::from_str(line)
                    .with_context(|| format!("line {}: not a frame in JSON form", n + 1))?;
                writeln!(out, "{}", hex::encode(frame.to_bytes()))?;
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn read_input(file: Option<&std::path::Path>) -> Result<String> {
    match file {
        Some(p) => {
            let f =
                std::fs::File::open(p).with_context(|| format!("cannot open {}", p.display()))?;
            read_bounded(f, MAX_INPUT, &p.display().to_string())
        }
        None => read_bounded(std::io::stdin().lock(), MAX_INPUT, "standard input"),
    }
}

/// Reads all of `input` as text, refusing more than `max` bytes (cut at the limit, the frames
/// beyond it went unread and the run still reported every frame decoded).
pub(crate) fn read_bounded(input: impl Read, max: u64, what: &str) -> Result<String> {
    let mut bytes = Vec::new();
    input
        .take(max.saturating_add(1))
        .read_to_end(&mut bytes)
        .with_context(|| format!("cannot read {what}"))?;
    if bytes.len() as u64 > max {
        anyhow::bail!("{what} is over the {max}-byte limit: give it in parts");
    }
    String::from_utf8(bytes).with_context(|| format!("cannot read {what} as UTF-8 text"))
}

/// Parses one line of hex into bytes.
pub fn parse_hex(line: &str) -> Result<Vec<u8>, String> {
    let cleaned: String = line
        .split(|c: char| c.is_whitespace() || c == ':' || c == ',')
        .map(|tok| tok.trim_start_matches("0x").trim_start_matches("0X"))
        .collect();
    hex::decode(&cleaned).map_err(|e| format!("not hex: {e}"))
}

/// Decodes every non-empty line of `text` and writes a report; returns whether all decoded.
pub fn inspect(text: &str, compact: bool, out: &mut impl Write) -> Result<bool> {
    let mut all_ok = true;
    let mut lines = 0usize;
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() || line.trim_start().starts_with('#') {
            continue;
        }
        lines += 1;
        let bytes = match parse_hex(line) {
            Ok(b) => b,
            Err(e) => {
                all_ok = false;
                writeln!(out, "line {}: error: {e}", n + 1)?;
                continue;
            }
        };
        let kind = FrameView::new_checked(&bytes).ok().map(|v| v.kind_byte());
        if matches!(kind, Some(BUNDLE_KIND | PARITY_KIND)) {
            // The session's own frames: a bundle of samples, or the XOR parity of a group.
            match decode_datagram(&bytes) {
                Ok((channel, samples)) if kind == Some(BUNDLE_KIND) => {
                    let first = samples.first().map_or(0, |(s, _)| *s);
                    writeln!(
                        out,
                        "line {}: ok: {} bytes, channel {} ({}), bundle of {} samples from seq {first}",
                        n + 1,
                        bytes.len(),
                        channel,
                        farhand_protocol::channel::name(channel),
                        samples.len()
                    )?;
                    let v: Vec<serde_json::Value> = samples
                        .iter()
                        .map(|(seq, m)| serde_json::json!({"seq": seq, "message": m}))
                        .collect();
                    let json = if compact {
                        serde_json::to_string(&v)?
                    } else {
                        serde_json::to_string_pretty(&v)?
                    };
                    writeln!(out, "{json}")?;
                }
                Ok((channel, _)) => writeln!(
                    out,
                    "line {}: ok: {} bytes, channel {} ({}), parity of a group of bundles (rebuilds one lost)",
                    n + 1,
                    bytes.len(),
                    channel,
                    farhand_protocol::channel::name(channel)
                )?,
                Err(e) => {
                    all_ok = false;
                    writeln!(out, "line {}: error ({}): {e}", n + 1, e.name())?;
                }
            }
            continue;
        }
        match Frame::decode(&bytes) {
            Ok(frame) => {
                let json = if compact {
                    serde_json::to_string(&frame)?
                } else {
                    serde_json::to_string_pretty(&frame)?
                };
                writeln!(
                    out,
                    "line {}: ok: {} bytes, channel {} ({}), seq {}, kind {:?}",
                    n + 1,
                    bytes.len(),
                    frame.channel,
                    farhand_protocol::channel::name(frame.channel),
                    frame.seq,
                    frame.message.kind()
                )?;
                writeln!(out, "{json}")?;
            }
            Err(e) => {
                all_ok = false;
                writeln!(out, "line {}: error ({}): {e}", n + 1, e.name())?;
                if let FrameError::CrcMismatch { .. } = e {
                    // Show what the corrupt header claims, for debugging only.
                    writeln!(out, "  (header fields above are untrusted)")?;
                } else if let Ok(view) = FrameView::new_checked(&bytes) {
                    writeln!(
                        out,
                        "  channel {}, seq {}, kind byte {:#04x}",
                        view.channel(),
                        view.seq(),
                        view.kind_byte()
                    )?;
                }
            }
        }
    }
    if lines == 0 {
        writeln!(out, "no frames in input")?;
        all_ok = false;
    }
    out.flush()?;
    Ok(all_ok)
}

#[cfg(test)]
mod tests {
    use super::*;
    use farhand_protocol::Message;

    #[test]
    fn inspect_decodes_a_frame_and_names_errors() {
        let good = Frame::new(1, 9, Message::Heartbeat).to_bytes();
        let mut bad = good.clone();
        bad[8] ^= 0x10;
        let text = format!(
            "{}\n{}\n{}\nzz\n",
            hex::encode(&good),
            hex::encode(&bad),
            hex::encode(&good[..10])
        );
        let mut out = Vec::new();
        let ok = inspect(&text, true, &mut out).unwrap();
        let out = String::from_utf8(out).unwrap();
        assert!(!ok);
        assert!(
            out.contains("line 1: ok: 28 bytes, channel 1 (command), seq 9, kind Heartbeat"),
            "{out}"
        );
        assert!(out.contains("line 2: error (crc_mismatch)"), "{out}");
        assert!(out.contains("line 3: error (too_short)"), "{out}");
        assert!(out.contains("line 4: error: not hex"), "{out}");
    }

    #[test]
    fn inspect_decodes_the_sessions_bundles() {
        use farhand_protocol::message::{MotionTarget, Pose};
        use farhand_protocol::session::{Session, SessionConfig, Time};
        let mut a = Session::new(SessionConfig::live()).unwrap();
        let mut datagrams = Vec::new();
        for k in 0..3u64 {
            let target = MotionTarget {
                time_us: k * 11_111,
                pose: Pose {
                    position: [0.4, 0.01 * k as f32, 0.3],
                    orientation: [0.0, 1.0, 0.0, 0.0],
                },
                gripper: 1.0,
            };
            a.send(
                farhand_protocol::channel::MOTION,
                Message::MotionTarget(target),
            )
            .unwrap();
            while let Some(b) = a.poll_transmit(Time::from_us(k * 11_111 + 5_000)) {
                datagrams.push(b);
            }
        }
        let last = datagrams.last().expect("a datagram");
        assert_eq!(
            FrameView::new_checked(last).unwrap().kind_byte(),
            BUNDLE_KIND
        );
        let mut out = Vec::new();
        assert!(inspect(&hex::encode(last), true, &mut out).unwrap());
        let out = String::from_utf8(out).unwrap();
        assert!(out.contains("channel 2 (motion), bundle of"), "{out}");
        assert!(out.contains("\"seq\":2"), "{out}");
    }

    #[test]
    fn input_over_the_limit_is_refused_not_cut() {
        // a file of one frame, padding to the 16 MiB limit, and a corrupt frame after it: the
        // corrupt frame went unread and the run exited 0
        let good = "464801120201f00300000800adde4d0000000b0000000f0001010101000020410201ec51783f00f4954b9c\n";
        let mut text = String::from(good);
        let pad = MAX_INPUT as usize - text.len();
        text.push('#');
        text.push_str(&"x".repeat(pad - 2));
        text.push('\n');
        assert_eq!(text.len() as u64, MAX_INPUT);
        assert_eq!(
            read_bounded(text.as_bytes(), MAX_INPUT, "input").unwrap(),
            text
        );
        text.push_str(&good.replace("9c\n", "9d\n"));
        let e = read_bounded(text.as_bytes(), MAX_INPUT, "input").unwrap_err();
        assert!(
            e.to_string().contains("over the 16777216-byte limit"),
            "{e}"
        );
    }

    #[test]
    fn hex_separators_are_ignored() {
        assert_eq!(
            parse_hex("0x46 48:01,ff").unwrap(),
            vec![0x46, 0x48, 0x01, 0xff]
        );
    }
}
