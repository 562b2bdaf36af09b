//! HTTPS and `wss://` served by `farhand serve` itself, and the certificates for it.
//!
//! A headset's browser offers WebXR only in a secure context: a page from `https://` or
//! from `localhost`. Given a certificate and its key (`--tls-cert`, `--tls-key`), the
//! server speaks TLS on its one listener (pages, API, WebSockets), so a headset on the
//! same network opens `https://<this machine>:8080/` without a reverse proxy. `farhand
//! cert` makes a self-signed pair for that ([`self_signed`]); the headset's browser asks
//! once to accept it, and robots trust it with `farhand robot --ca cert.pem`.
//!
//! TLS 1.2 and 1.3 by rustls with its ring provider (as the robot agent's client side),
//! ALPN `http/1.1`. The handshake has the request-head deadline of [`crate::http`]: a
//! connection that opens and never finishes it is closed like a slow request head. The
//! built-in simulated robot connects to its own server over TLS too, accepting exactly
//! the certificate the server serves ([`pinned_client`]), whatever names it holds.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use rustls::DigitallySignedStruct;
use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::crypto::WebPkiSupportedAlgorithms;
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer, ServerName, UnixTime};

/// Largest certificate or key file read, bytes.
pub(crate) const MAX_PEM_BYTES: u64 = 256 * 1024;

/// What the listener needs to speak TLS.
#[derive(Clone)]
pub struct Tls {
    /// Accepts TLS on an accepted TCP connection.
    pub acceptor: tokio_rustls::TlsAcceptor,
    /// The end-entity certificate served (what the built-in robot accepts).
    pub cert: CertificateDer<'static>,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tls")
            .field("cert_sha256", &fingerprint(&self.cert))
            .finish_non_exhaustive()
    }
}

/// rustls's ring provider. rustls deprecates it for lacking post-quantum key exchange;
/// its classical X25519/P-256 TLS still encrypts and authenticates, and ring builds
/// without cmake in a fraction of aws-lc-rs's time (the default provider).
#[allow(deprecated)]
pub fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn read_pem(path: &Path, what: &str) -> Result<Vec<u8>> {
    crate::config::read_limited(path, MAX_PEM_BYTES).map_err(|e| {
        if e.kind() == std::io::ErrorKind::FileTooLarge {
            anyhow::anyhow!(
                "the TLS {what} {} is over the {MAX_PEM_BYTES}-byte limit",
                path.display()
            )
        } else {
            anyhow::Error::new(e).context(format!("cannot read the TLS {what} {}", path.display()))
        }
    })
}

/// Loads a PEM certificate chain (the server's certificate first) and its PEM private key
/// (PKCS#8, PKCS#1 or SEC1). Fails with the file and the reason: unreadable or too large,
/// no certificate, no key, or a key that is not the certificate's.
pub fn load(cert_file: &Path, key_file: &Path) -> Result<Tls> {
    let pem = read_pem(cert_file, "certificate")?;
    let chain = CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("TLS certificate {}", cert_file.display()))?;
    let Some(cert) = chain.first().cloned() else {
        bail!(
            "TLS certificate {} holds no certificate",
            cert_file.display()
        );
    };
    let pem = read_pem(key_file, "key")?;
    let key = PrivateKeyDer::from_pem_slice(&pem).map_err(|e| {
        anyhow::anyhow!("TLS key {}: no private key found ({e})", key_file.display())
    })?;
    let mut config = rustls::ServerConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .context("TLS settings")?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .with_context(|| {
            format!(
                "TLS key {} does not fit the certificate {}",
                key_file.display(),
                cert_file.display()
            )
        })?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Tls {
        acceptor: tokio_rustls::TlsAcceptor::from(Arc::new(config)),
        cert,
    })
}

/// A self-signed certificate and its key, both PEM.
#[derive(Debug)]
pub struct SelfSigned {
    /// The certificate (PEM).
    pub cert_pem: String,
    /// The private key (PKCS#8 PEM).
    pub key_pem: String,
    /// SHA-256 of the certificate's DER, hex pairs joined by `:` (what browsers show).
    pub sha256: String,
}

/// Makes a self-signed server certificate (ECDSA P-256) for `names` (host names, IPv4 and
/// IPv6 addresses), valid from a day before `now_unix_s` for `days` days.
pub fn self_signed(names: &[String], now_unix_s: i64, days: u32) -> Result<SelfSigned> {
    if names.is_empty() {
        bail!("a certificate needs at least one name");
    }
    if !(1..=825).contains(&days) {
        // Apple platforms refuse server certificates valid for longer, even trusted by hand.
        bail!("days must be in 1..=825, got {days}");
    }
    for n in names {
        if ServerName::try_from(n.as_str()).is_err() {
            bail!("{n:?} is neither a host name nor an IP address");
        }
    }
    let mut params = rcgen::CertificateParams::new(names.to_vec())
        .context("a name the certificate cannot hold")?;
    let now = time::OffsetDateTime::from_unix_timestamp(now_unix_s).context("the time")?;
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(i64::from(days));
    params.distinguished_name = rcgen::DistinguishedName::new();
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, format!("farhand {}", names[0]));
    params.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth];
    let key = rcgen::KeyPair::generate().context("cannot generate a key")?;
    let cert = params
        .self_signed(&key)
        .context("cannot sign the certificate")?;
    Ok(SelfSigned {
        sha256: fingerprint(cert.der()),
        cert_pem: cert.pem(),
        key_pem: key.serialize_pem(),
    })
}

/// SHA-256 of a certificate, upper-case hex pairs joined by `:`.
pub fn fingerprint(cert: &CertificateDer<'_>) -> String {
    let d = ring::digest::digest(&ring::digest::SHA256, cert.as_ref());
    d.as_ref()
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(":")
}

/// The validity period of a certificate: X.509 `notBefore` and `notAfter`, read from its
/// DER with `yasna` (the DER reader `rcgen` builds on; rustls checks validity only in a
/// client's handshake and does not expose it).
pub fn validity(cert: &CertificateDer<'_>) -> Result<(time::OffsetDateTime, time::OffsetDateTime)> {
    use yasna::{BERReader, Tag, tags};
    fn read_time(r: BERReader<'_, '_>) -> yasna::ASN1Result<time::OffsetDateTime> {
        if r.lookahead_tag()? == tags::TAG_UTCTIME {
            r.read_utctime().map(|t| *t.datetime())
        } else {
            r.read_generalized_time().map(|t| *t.datetime())
        }
    }
    yasna::parse_der(cert.as_ref(), |r| {
        r.read_sequence(|r| {
            let tbs = r.next().read_sequence(|r| {
                r.read_optional(|r| r.read_tagged(Tag::context(0), |r| r.read_i64()))?;
                r.next().read_bigint_bytes()?; // serial number
                r.next().read_der()?; // signature algorithm
                r.next().read_der()?; // issuer
                let v = r
                    .next()
                    .read_sequence(|r| Ok((read_time(r.next())?, read_time(r.next())?)))?;
                // subject, key, and the optional unique ids and extensions
                while r.read_optional(|r| r.read_der())?.is_some() {}
                Ok(v)
            })?;
            r.next().read_der()?; // signature algorithm
            r.next().read_der()?; // signature
            Ok(tbs)
        })
    })
    .map_err(|e| anyhow::anyhow!("the certificate's DER does not parse: {e}"))
}

/// Days before its end from which a certificate's coming expiry is warned of.
pub const EXPIRY_WARNING_DAYS: i64 = 14;

/// What to say about a certificate valid from `not_before` to `not_after` at `now`: a
/// line for the banner, and a warning when browsers refuse it (not yet valid, expired)
/// or will within [`EXPIRY_WARNING_DAYS`].
pub fn validity_note(
    not_before: time::OffsetDateTime,
    not_after: time::OffsetDateTime,
    now: time::OffsetDateTime,
) -> (String, Option<String>) {
    let date = |t: time::OffsetDateTime| t.date().to_string();
    let remaining = not_after - now;
    // Days begun: a certificate made for 5 days has 5 left, not 4 and some hours.
    let left = (remaining.whole_seconds() + 86_399).div_euclid(86_400);
    let line = format!("valid until {} ({left} days)", date(not_after));
    let renew = "make a new one with `farhand cert` (browsers and robots refuse it)";
    let warning = if now < not_before {
        Some(format!(
            "the TLS certificate is not valid before {}: check this machine's clock, or {renew}",
            date(not_before)
        ))
    } else if now > not_after {
        Some(format!(
            "the TLS certificate expired on {}: {renew}",
            date(not_after)
        ))
    } else if remaining < time::Duration::days(EXPIRY_WARNING_DAYS) {
        Some(format!(
            "the TLS certificate expires on {} (in {left} days): make a new one with `farhand cert`",
            date(not_after)
        ))
    } else {
        None
    };
    (line, warning)
}

/// TLS client settings that accept exactly `cert` as the server's certificate, whatever
/// names it holds and whoever signed it (the handshake's signatures are still checked, so
/// only the holder of its key can be the server). The built-in robot uses it to reach its
/// own server at `127.0.0.1`, a name the certificate need not list.
pub fn pinned_client(cert: CertificateDer<'static>) -> Result<Arc<rustls::ClientConfig>> {
    let provider = provider();
    let verifier = Pinned {
        cert,
        algorithms: provider.signature_verification_algorithms,
    };
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("TLS settings")?
        .dangerous()
        .with_custom_certificate_verifier(Arc::new(verifier))
        .with_no_client_auth();
    Ok(Arc::new(config))
}

/// The verifier of [`pinned_client`].
#[derive(Debug)]
struct Pinned {
    cert: CertificateDer<'static>,
    algorithms: WebPkiSupportedAlgorithms,
}

impl ServerCertVerifier for Pinned {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        if end_entity.as_ref() == self.cert.as_ref() {
            Ok(ServerCertVerified::assertion())
        } else {
            Err(rustls::Error::InvalidCertificate(
                rustls::CertificateError::ApplicationVerificationFailure,
            ))
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(message, cert, dss, &self.algorithms)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(message, cert, dss, &self.algorithms)
    }

    fn supported_verify_schemes(&self) -> Vec<rustls::SignatureScheme> {
        self.algorithms.supported_schemes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(dir: &Path, names: &[&str]) -> (std::path::PathBuf, std::path::PathBuf, SelfSigned) {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let s = self_signed(&names, 1_800_000_000, 30).unwrap();
        let (c, k) = (dir.join("cert.pem"), dir.join("key.pem"));
        std::fs::write(&c, &s.cert_pem).unwrap();
        std::fs::write(&k, &s.key_pem).unwrap();
        (c, k, s)
    }

    #[test]
    fn a_certificates_validity_is_read_and_its_expiry_told() {
        let now = 1_800_000_000;
        let s = self_signed(&["robot.example".to_string()], now, 30).unwrap();
        let der = CertificateDer::from_pem_slice(s.cert_pem.as_bytes()).unwrap();
        let (from, until) = validity(&der).unwrap();
        assert_eq!(from.unix_timestamp(), now - 86_400);
        assert_eq!(until.unix_timestamp(), now + 30 * 86_400);
        let at =
            |days: i64| time::OffsetDateTime::from_unix_timestamp(now + days * 86_400).unwrap();
        let (line, warning) = validity_note(from, until, at(0));
        assert_eq!(line, format!("valid until {} (30 days)", until.date()));
        let minute_later = time::OffsetDateTime::from_unix_timestamp(now + 60).unwrap();
        assert_eq!(validity_note(from, until, minute_later).0, line);
        assert_eq!(warning, None);
        let soon = validity_note(from, until, at(25)).1.unwrap();
        assert!(
            soon.contains("expires on") && soon.contains("in 5 days"),
            "{soon}"
        );
        let expired = validity_note(from, until, at(31)).1.unwrap();
        assert!(expired.contains("expired on"), "{expired}");
        let early = validity_note(from, until, at(-2)).1.unwrap();
        assert!(early.contains("not valid before"), "{early}");
        // Past 2049 the dates are GeneralizedTime, not UTCTime.
        let later = 2_600_000_000;
        let s = self_signed(&["robot.example".to_string()], later, 10).unwrap();
        let der2050 = CertificateDer::from_pem_slice(s.cert_pem.as_bytes()).unwrap();
        let (_, until) = validity(&der2050).unwrap();
        assert_eq!(until.unix_timestamp(), later + 10 * 86_400);
        // Not a certificate, or a cut one: an error, never a panic.
        for bad in [
            &b""[..],
            b"\x30\x03\x02\x01\x01",
            &der.as_ref()[..der.len() / 2],
        ] {
            assert!(validity(&CertificateDer::from(bad.to_vec())).is_err());
        }
    }

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("farhand-tls-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_self_signed_pair_loads_and_its_fingerprint_is_the_served_certificate_s() {
        let d = tmp("ok");
        let (c, k, s) = pair(&d, &["localhost", "192.168.1.20", "::1"]);
        let tls = load(&c, &k).unwrap();
        assert_eq!(fingerprint(&tls.cert), s.sha256);
        assert_eq!(s.sha256.len(), 32 * 3 - 1);
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn bad_files_are_named_with_the_reason() {
        let d = tmp("bad");
        let (c, k, _) = pair(&d, &["localhost"]);
        let (_, other_key, _) = pair(&tmp("other"), &["localhost"]);
        let e = |c: &Path, k: &Path| format!("{:#}", load(c, k).unwrap_err());
        assert!(e(&d.join("none.pem"), &k).contains("cannot read the TLS certificate"));
        assert!(e(&c, &d.join("none.pem")).contains("cannot read the TLS key"));
        // a key where the certificate should be, and the other way round
        assert!(e(&k, &k).contains("holds no certificate"), "{}", e(&k, &k));
        assert!(e(&c, &c).contains("no private key"), "{}", e(&c, &c));
        assert!(e(&c, &other_key).contains("does not fit the certificate"));
        let big = d.join("big.pem");
        std::fs::write(&big, vec![b'a'; MAX_PEM_BYTES as usize + 1]).unwrap();
        assert!(e(&big, &k).contains("limit"));
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn certificate_settings_out_of_range_are_refused() {
        assert!(self_signed(&[], 1_800_000_000, 30).is_err());
        assert!(self_signed(&["localhost".into()], 1_800_000_000, 0).is_err());
        assert!(self_signed(&["localhost".into()], 1_800_000_000, 826).is_err());
        assert!(self_signed(&["not a name".into()], 1_800_000_000, 30).is_err());
    }
}
