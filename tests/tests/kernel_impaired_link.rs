//! (e) Exactly once over a kernel-impaired link. The server and the UDP robot run as two
//! processes (`farhand-netns-peer`) in two network namespaces this test creates, joined by a
//! veth pair. After the handshake, in each direction, nftables drops 20 % of the datagrams at
//! random, duplicates every tenth datagram it sends and rewrites a byte (frame byte 10, in the timestamp) of every fifth
//! of the rest (veth does not verify UDP checksums, so these reach the receiver like corruption
//! a checksum missed), and tbf limits the rate to 128 kb/s. Twelve instructions sent through the server's REST path are executed exactly
//! once and in order, the arm ends at their exact sum, and every rewritten datagram that
//! reached a peer was counted as a bad frame and never executed. Then a scripted operator
//! traces the semicircle (r = 100 mm, 3 s, 60 Hz hand frames) through the same impairments at
//! 1 Mb/s and at 45 kb/s each way (the paper's link: less than one target per frame needs);
//! both times the arm follows within 2 mm RMS, 8 mm at most, ends within 2 mm of the end, and
//! the dead-man never trips; at 1 Mb/s every target is sent, at 45 kb/s the server's motion
//! pacer sends fewer. Each target's delay from capture to arrival, where the largest error
//! was and the longest wait between two arriving targets are printed, not asserted.
//!
//! Needs root, iproute2 and nftables (`scripts/setup` installs nftables). Run as another user
//! it says so and returns without testing; as root any failure to build the namespaces fails.
//! The namespaces (`fht<pid>s`, `fht<pid>r`) are deleted when the test ends, also on failure.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use farhand_protocol::message::{Direction, Instruction};
use farhand_tests::rig::{MOVES, moves_executed, moves_sum};
use serde_json::Value;

const PEER: &str = env!("CARGO_BIN_EXE_farhand-netns-peer");

/// Runs a command; its stdout, or an error with its stderr.
fn run(args: &[&str]) -> Result<String, String> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| format!("{}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!(
            "{}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn must(args: &[&str]) -> String {
    run(args).unwrap_or_else(|e| panic!("{e}"))
}

/// Two namespaces joined by a veth pair; deleted on drop.
struct Net {
    server_ns: String,
    robot_ns: String,
    server_if: String,
    robot_if: String,
    server_ip: String,
    robot_ip: String,
}

impl Net {
    fn create() -> Net {
        let pid = std::process::id();
        let net = Net {
            server_ns: format!("fht{pid}s"),
            robot_ns: format!("fht{pid}r"),
            server_if: format!("fht{pid}vs"),
            robot_if: format!("fht{pid}vr"),
            server_ip: format!("10.231.{}.1", pid % 250),
            robot_ip: format!("10.231.{}.2", pid % 250),
        };
        must(&["ip", "netns", "add", &net.server_ns]);
        must(&["ip", "netns", "add", &net.robot_ns]);
        must(&[
            "ip",
            "link",
            "add",
            &net.server_if,
            "type",
            "veth",
            "peer",
            "name",
            &net.robot_if,
        ]);
        for (ns, ifname, ip) in [
            (&net.server_ns, &net.server_if, &net.server_ip),
            (&net.robot_ns, &net.robot_if, &net.robot_ip),
        ] {
            must(&["ip", "link", "set", ifname, "netns", ns]);
            let cidr = format!("{ip}/24");
            must(&["ip", "-n", ns, "addr", "add", &cidr, "dev", ifname]);
            must(&["ip", "-n", ns, "link", "set", ifname, "up"]);
            must(&["ip", "-n", ns, "link", "set", "lo", "up"]);
        }
        net
    }

    /// nftables in `ns`: loss and corruption of what arrives on `ifname`, duplication of what
    /// leaves it towards `peer_ip`; tbf on its egress.
    fn impair(ns: &str, ifname: &str, peer_ip: &str) {
        let rules = format!(
            r#"table ip farhand_impair {{
  chain arrive {{
    type filter hook prerouting priority -300; policy accept;
    iifname "{ifname}" meta l4proto udp numgen random mod 100 < 20 counter drop comment "lost"
    iifname "{ifname}" meta l4proto udp numgen inc mod 5 == 0 counter @th,144,8 set 0x5a comment "corrupted"
  }}
  chain leave {{
    type filter hook output priority 0; policy accept;
    oifname "{ifname}" meta l4proto udp numgen inc mod 10 == 0 counter dup to {peer_ip} device "{ifname}" comment "duplicated"
  }}
}}
"#
        );
        let mut nft = Command::new("ip")
            .args(["netns", "exec", ns, "nft", "-f", "-"])
            .stdin(Stdio::piped())
            .spawn()
            .expect("nft");
        nft.stdin
            .take()
            .expect("stdin")
            .write_all(rules.as_bytes())
            .expect("rules");
        assert!(nft.wait().expect("nft").success(), "nft rules in {ns}");
        Net::rate(ns, ifname, "add", "128kbit");
    }

    /// tbf on the egress of `ifname` (`op`: add or change).
    fn rate(ns: &str, ifname: &str, op: &str, rate: &str) {
        must(&[
            "ip", "netns", "exec", ns, "tc", "qdisc", op, "dev", ifname, "root", "tbf", "rate",
            rate, "burst", "1600", "latency", "100ms",
        ]);
    }

    /// Packets tbf dropped on the egress of `ifname`.
    fn rate_dropped(ns: &str, ifname: &str) -> u64 {
        let out = must(&[
            "ip", "netns", "exec", ns, "tc", "-s", "qdisc", "show", "dev", ifname,
        ]);
        out.split("dropped ")
            .nth(1)
            .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no drop count in {out:?}"))
    }

    /// Packets counted by the rule with `comment` in `ns`.
    fn counter(ns: &str, comment: &str) -> u64 {
        let v: Value = serde_json::from_str(&must(&[
            "ip",
            "netns",
            "exec",
            ns,
            "nft",
            "-j",
            "list",
            "table",
            "ip",
            "farhand_impair",
        ]))
        .expect("nft json");
        v["nftables"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|o| o.get("rule"))
            .filter(|r| r["comment"] == comment)
            .flat_map(|r| r["expr"].as_array().into_iter().flatten())
            .filter_map(|e| e.get("counter"))
            .filter_map(|c| c["packets"].as_u64())
            .sum()
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        let _ = run(&["ip", "netns", "del", &self.server_ns]);
        let _ = run(&["ip", "netns", "del", &self.robot_ns]);
    }
}

/// A `farhand-netns-peer` process in a namespace, driven line by line.
struct Peer {
    child: Child,
    stdin: ChildStdin,
    lines: mpsc::Receiver<String>,
    name: &'static str,
}

impl Peer {
    fn start(name: &'static str, ns: &str, args: &[&str]) -> (Peer, Value) {
        let mut child = Command::new("ip")
            .args(["netns", "exec", ns, PEER, "--max-s", "90"])
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("peer");
        let stdin = child.stdin.take().expect("stdin");
        let out = child.stdout.take().expect("stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let mut p = Peer {
            child,
            stdin,
            lines,
            name,
        };
        let ready = p.next();
        (p, ready)
    }

    fn next(&mut self) -> Value {
        let l = self
            .lines
            .recv_timeout(Duration::from_secs(20))
            .unwrap_or_else(|e| panic!("{}: no answer ({e})", self.name));
        let v: Value =
            serde_json::from_str(&l).unwrap_or_else(|e| panic!("{}: {l}: {e}", self.name));
        assert!(v.get("error").is_none(), "{}: {v}", self.name);
        v
    }

    fn ask(&mut self, cmd: &str) -> Value {
        writeln!(self.stdin, "{cmd}").expect("peer stdin");
        self.next()
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "quit");
        // up to 3 s to exit by itself
        for _ in 0..60 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn ee(v: &Value) -> [f64; 3] {
    let a: Vec<f64> = serde_json::from_value(v["ee"].clone()).expect("ee");
    [a[0], a[1], a[2]]
}

#[test]
fn instructions_execute_exactly_once_over_a_kernel_impaired_link() {
    if run(&["id", "-u"]).map(|s| s.trim() == "0") != Ok(true) {
        eprintln!("not run: creating network namespaces needs root");
        return;
    }
    run(&["nft", "--version"])
        .unwrap_or_else(|e| panic!("nftables is missing ({e}); scripts/setup installs it"));
    let net = Net::create();
    let (mut server, ready) = Peer::start(
        "server",
        &net.server_ns,
        &["server", "--bind", &net.server_ip],
    );
    let udp = ready["udp"].as_str().expect("udp address").to_owned();
    let (mut robot, _) = Peer::start("robot", &net.robot_ns, &["robot", "--server", &udp]);
    server.ask("wait-robot");
    let start = ee(&robot.ask("settled"));

    Net::impair(&net.server_ns, &net.server_if, &net.robot_ip);
    Net::impair(&net.robot_ns, &net.robot_if, &net.server_ip);
    for (text, _, _) in MOVES {
        server.ask(&format!("instruct {text}"));
        std::thread::sleep(Duration::from_millis(30));
    }
    // At most 15 s for all twelve; the settle after it would show a late duplicate.
    for _ in 0..75 {
        if robot.ask("log")["executed"].as_array().map_or(0, Vec::len) >= MOVES.len() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let end = ee(&robot.ask("settled"));
    // The peers keep sending (states, stats) while the counters are read: the kernel's
    // count of rewrites is read before and after the peers' counts, which must lie between.
    let rewritten_before = (
        Net::counter(&net.robot_ns, "corrupted"),
        Net::counter(&net.server_ns, "corrupted"),
    );
    let log = robot.ask("log");
    let metrics = server.ask("metrics");
    let (lost_r, corrupt_r, dup_s) = (
        Net::counter(&net.robot_ns, "lost"),
        Net::counter(&net.robot_ns, "corrupted"),
        Net::counter(&net.server_ns, "duplicated"),
    );
    let (lost_s, corrupt_s, dup_r) = (
        Net::counter(&net.server_ns, "lost"),
        Net::counter(&net.server_ns, "corrupted"),
        Net::counter(&net.robot_ns, "duplicated"),
    );
    let bad = log["bad_frames"].as_u64().expect("bad_frames");
    let crc = metrics["farhand_crc_failures_total"].as_f64().expect("crc");
    eprintln!(
        "to the robot: lost {lost_r}, duplicated {dup_s}, corrupted {corrupt_r} (robot counted {bad} bad frames); \
         to the server: lost {lost_s}, duplicated {dup_r}, corrupted {corrupt_s} (server counted {crc} CRC failures); \
         retransmissions {}; datagrams at the robot {}",
        metrics["farhand_retransmissions_total"], log["datagrams"]
    );

    let executed: Vec<(Option<Direction>, Option<f32>)> = log["executed"]
        .as_array()
        .expect("executed")
        .iter()
        .map(|e| {
            let i: Instruction =
                serde_json::from_value(e["instruction"].clone()).expect("instruction");
            (i.dir, i.val)
        })
        .collect();
    let want = moves_executed();
    assert_eq!(
        executed, want,
        "executed sequence differs from the sent one"
    );
    for (k, want) in moves_sum().iter().enumerate() {
        let moved = end[k] - start[k];
        assert!(
            (moved - want).abs() < 0.5e-3,
            "axis {k}: moved {moved:.4} m, expected {want:.4} m"
        );
    }
    // The kernel did impair both directions, and every rewritten datagram that reached a
    // peer was caught there (a rewrite finds the byte already 0x5a once in 256: one allowed;
    // rewrites between the two readings of the kernel's counter may or may not be counted).
    assert!(
        lost_r + lost_s > 0 && dup_s + dup_r > 0,
        "impairment inactive"
    );
    assert!(corrupt_r > 0 && corrupt_s > 0, "no datagram was rewritten");
    assert!(
        bad <= corrupt_r && bad + 1 >= rewritten_before.0,
        "robot: {bad} of {} to {corrupt_r}",
        rewritten_before.0
    );
    let crc = crc as u64;
    assert!(
        crc <= corrupt_s && crc + 1 >= rewritten_before.1,
        "server: {crc} of {} to {corrupt_s}",
        rewritten_before.1
    );

    // The semicircle (r = 100 mm in 3 s) from 60 Hz hand frames, through the same loss,
    // duplication and rewrites, first at 1 Mb/s each way, then at the paper's 45 kb/s: less
    // than a stream of one target per frame needs, so the bottleneck's buffer (2.2 kB, 0.4 s
    // at that rate) would fill and hold every target; the server's motion pacer sees the RTT
    // rise and sends fewer targets, and the robot interpolates between them.
    let mut targets = Vec::new();
    for rate in ["1mbit", "45kbit"] {
        Net::rate(&net.server_ns, &net.server_if, "change", rate);
        Net::rate(&net.robot_ns, &net.robot_if, "change", rate);
        let before = Net::rate_dropped(&net.server_ns, &net.server_if);
        let lead = server.ask("lead-in");
        robot.ask("mark");
        server.ask("trace 3");
        robot.ask("settled");
        let e = robot.ask("path-error");
        let dropped = Net::rate_dropped(&net.server_ns, &net.server_if) - before;
        let paced = server.ask("metrics")["farhand_paced_motion_targets_total"].clone();
        eprintln!(
            "semicircle through {rate} (lead-in {} s, tbf dropped {dropped} datagrams to the \
             robot, {paced} targets paced so far): {e}",
            lead["secs"]
        );
        let m = |k: &str| e[k].as_f64().unwrap_or(f64::NAN);
        assert!(e["samples"].as_u64() > Some(300), "{e}");
        assert!(m("rms_m") <= 2e-3 && m("max_m") <= 8e-3, "path error: {e}");
        assert!(m("end_m") <= 2e-3, "end error: {e}");
        assert_eq!(e["deadman"], false, "dead-man tripped: {e}");
        if rate == "1mbit" {
            assert_eq!(paced.as_f64(), Some(0.0), "paced on a fast path");
        }
        targets.push(e["targets"].as_u64().unwrap_or(0));
    }
    // 3.5 s at 60 Hz: every target on the fast path, far fewer on the slow one
    assert!(targets[0] >= 190, "targets at 1 Mb/s: {}", targets[0]);
    assert!(
        (targets[1] as f64) < 0.8 * targets[0] as f64,
        "the pacer did not slow the stream: {targets:?}"
    );
    drop(robot);
    drop(server);
}
