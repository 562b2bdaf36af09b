//! One module per subcommand.

pub mod bench;
pub mod cert;
pub mod eval;
pub mod frame;
pub mod intent;
pub mod robot;
pub mod serve;
pub mod train;

/// A future that resolves on Ctrl-C (SIGINT) or, on Unix, SIGTERM (what `kill`, systemd and
/// container runtimes send), so both stop the server or agent gracefully: peers get a Bye
/// instead of a reset connection. The SIGTERM handler is installed here, at the call (call
/// it before announcing the service, inside the runtime), not when the future is first
/// polled: a SIGTERM that came in between would kill the process the default way.
pub fn stop_signal() -> impl std::future::Future<Output = ()> + Send {
    #[cfg(unix)]
    let term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|e| {
            tracing::warn!(error = %e, "cannot watch SIGTERM; only Ctrl-C stops gracefully");
        })
        .ok();
    async move {
        #[cfg(unix)]
        if let Some(mut term) = term {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            return;
        }
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Writes a long-running command's banner to stdout and flushes it; a closed or broken
/// stdout is ignored (`println!` would panic and take the server down with it).
pub fn print_banner(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = out.write_all(text.as_bytes()).and_then(|()| out.flush());
}
