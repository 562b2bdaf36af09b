//! `farhand cert`: a self-signed certificate and key for `farhand serve --tls-cert`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;

/// Arguments of `farhand cert`.
#[derive(Debug, Args)]
pub struct CertArgs {
    /// Directory to write `cert.pem` and `key.pem` to (created if missing).
    #[arg(long, default_value = "farhand-tls")]
    pub out: PathBuf,
    /// A host name or IP address the certificate is for (repeatable): the one the headset
    /// opens, e.g. --name 192.168.1.20. Always added: localhost, 127.0.0.1 and ::1.
    #[arg(long = "name")]
    pub names: Vec<String>,
    /// Days the certificate is valid (1..=825).
    #[arg(long, default_value_t = 365)]
    pub days: u32,
    /// Replace existing files.
    #[arg(long)]
    pub force: bool,
}

/// Runs `farhand cert`.
pub fn run(args: CertArgs) -> Result<ExitCode> {
    let mut names = args.names.clone();
    for n in ["localhost", "127.0.0.1", "::1"] {
        if !names.iter().any(|m| m.eq_ignore_ascii_case(n)) {
            names.push(n.to_string());
        }
    }
    let (pair, cert, key) = write_self_signed(&args.out, &names, args.days, args.force)?;
    println!(
        "wrote {} and {} (valid {} days for {})\n\
         certificate SHA-256 {}\n\
         serve with: farhand serve --addr 0.0.0.0:8080 --tls-cert {} --tls-key {}\n\
         robots:     farhand robot --connect wss://HOST:8080 --ca {} --token T",
        cert.display(),
        key.display(),
        args.days,
        names.join(", "),
        pair.sha256,
        cert.display(),
        key.display(),
        cert.display(),
    );
    Ok(ExitCode::SUCCESS)
}

/// Makes a self-signed pair for `names` valid from now for `days` ([`crate::tls::self_signed`])
/// and writes it to `out/cert.pem` and `out/key.pem` (the key private to its owner),
/// creating `out`; existing files are replaced only with `force`. Returns the pair and the
/// two paths.
pub fn write_self_signed(
    out: &Path,
    names: &[String],
    days: u32,
    force: bool,
) -> Result<(crate::tls::SelfSigned, PathBuf, PathBuf)> {
    #[allow(clippy::disallowed_methods)] // the certificate's validity starts now
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .context("the system clock is before 1970")?
        .as_secs();
    let now = i64::try_from(now).context("the system clock")?;
    let pair = crate::tls::self_signed(names, now, days)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let (cert, key) = (out.join("cert.pem"), out.join("key.pem"));
    if !force {
        for f in [&cert, &key] {
            if f.exists() {
                bail!("{} exists; --force replaces it", f.display());
            }
        }
    }
    write(&key, &pair.key_pem, true)?;
    write(&cert, &pair.cert_pem, false)?;
    Ok((pair, cert, key))
}

/// Writes `text` to `path`; a private file (mode 0600 on Unix) for the key.
fn write(path: &Path, text: &str, private: bool) -> Result<()> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    #[cfg(unix)]
    if private {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    #[cfg(not(unix))]
    let _ = private;
    let mut f = o
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    // The mode applies only to a new file: an old key file replaced with --force too.
    #[cfg(unix)]
    if private {
        use std::os::unix::fs::PermissionsExt;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("cannot make {} private", path.display()))?;
    }
    f.write_all(text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}
