//! A minimal HTTP/1.1 client for the tests: one request per connection
//! (`Connection: close`), body read to the end, bounded in size and time.
//!
//! Written here because the suite needs only `GET`/`POST`/`PUT` with small JSON bodies
//! against the server under test; a full client crate would add a TLS stack and a
//! connection pool to the build for nothing.

use std::net::SocketAddr;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Largest response read, bytes.
pub const MAX_RESPONSE: usize = 4 * 1024 * 1024;
/// Time allowed for one request.
pub const TIMEOUT: Duration = Duration::from_secs(5);

/// A failed request.
#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    /// Socket error.
    #[error("http i/o: {0}")]
    Io(#[from] std::io::Error),
    /// No answer in [`TIMEOUT`].
    #[error("http request timed out")]
    Timeout,
    /// The answer is not HTTP/1.x or is too large.
    #[error("bad http response: {0}")]
    Bad(String),
}

/// A response: status code and body text.
#[derive(Debug, Clone)]
pub struct Response {
    /// Status code.
    pub status: u16,
    /// Body (lossy UTF-8).
    pub body: String,
}

/// Sends one request; `token` goes in `Authorization: Bearer`.
pub async fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> Result<Response, HttpError> {
    tokio::time::timeout(TIMEOUT, request_inner(addr, method, path, token, body))
        .await
        .map_err(|_| HttpError::Timeout)?
}

async fn request_inner(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> Result<Response, HttpError> {
    let mut s = TcpStream::connect(addr).await?;
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    if let Some(t) = token {
        req.push_str(&format!("Authorization: Bearer {t}\r\n"));
    }
    let b = body.unwrap_or("");
    if body.is_some() {
        req.push_str("Content-Type: application/json\r\n");
    }
    req.push_str(&format!("Content-Length: {}\r\n\r\n{b}", b.len()));
    s.write_all(req.as_bytes()).await?;
    let mut out = Vec::new();
    let mut buf = [0u8; 8192];
    loop {
        let n = s.read(&mut buf).await?;
        if n == 0 {
            break;
        }
        out.extend_from_slice(&buf[..n]);
        if out.len() > MAX_RESPONSE {
            return Err(HttpError::Bad(format!("larger than {MAX_RESPONSE} bytes")));
        }
    }
    let text = String::from_utf8_lossy(&out);
    let (head, body) = text
        .split_once("\r\n\r\n")
        .ok_or_else(|| HttpError::Bad("no header end".into()))?;
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| HttpError::Bad(format!("no status in {head:?}")))?;
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        dechunk(body)?
    } else {
        body.to_string()
    };
    Ok(Response { status, body })
}

fn dechunk(mut s: &str) -> Result<String, HttpError> {
    let mut out = String::new();
    loop {
        let (size, rest) = s
            .split_once("\r\n")
            .ok_or_else(|| HttpError::Bad("bad chunk".into()))?;
        let n = usize::from_str_radix(size.trim(), 16)
            .map_err(|_| HttpError::Bad(format!("bad chunk size {size:?}")))?;
        if n == 0 {
            return Ok(out);
        }
        let chunk = rest
            .get(..n)
            .ok_or_else(|| HttpError::Bad("short chunk".into()))?;
        out.push_str(chunk);
        s = rest.get(n + 2..).unwrap_or("");
    }
}

/// The value of an unlabelled Prometheus series (`name value`) in `/metrics` text, or the
/// sum over its labelled series (`name{...} value`).
pub fn metric(text: &str, name: &str) -> Option<f64> {
    let mut found = None;
    for line in text.lines() {
        if line.starts_with('#') {
            continue;
        }
        let Some(rest) = line.strip_prefix(name) else {
            continue;
        };
        let value = if let Some(r) = rest.strip_prefix(' ') {
            r
        } else if rest.starts_with('{') {
            match rest.rsplit_once(' ') {
                Some((_, v)) => v,
                None => continue,
            }
        } else {
            continue;
        };
        if let Ok(v) = value.trim().parse::<f64>() {
            *found.get_or_insert(0.0) += v;
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metric_reads_plain_and_labelled_series() {
        let t = "# HELP x\nfarhand_crc_failures_total 3\nfarhand_frames_in_total{channel=\"a\"} 2\nfarhand_frames_in_total{channel=\"b\"} 5\n";
        assert_eq!(metric(t, "farhand_crc_failures_total"), Some(3.0));
        assert_eq!(metric(t, "farhand_frames_in_total"), Some(7.0));
        assert_eq!(metric(t, "farhand_frames"), None);
    }

    #[test]
    fn dechunk_joins_chunks() {
        assert_eq!(
            dechunk("3\r\nabc\r\n2\r\nde\r\n0\r\n\r\n").unwrap(),
            "abcde"
        );
        assert!(dechunk("zz\r\n").is_err());
    }
}
