#!/usr/bin/env bash
# Runs the browser end-to-end tests: builds the server and the client, starts
# `farhand serve` on a free port with a fixed token (and a second one serving HTTPS with a
# certificate from `farhand cert`), runs run-tests.mjs in headless Chromium, stops them.
# Everything is bounded in time. Screenshots land in artifacts/.
# Usage: tests/browser/run.sh [--only desktop,typed,vr,ar,narrow,reconnect,calibration,game,dashboard,https]
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
CACHE=${FARHAND_CACHE:-/var/cache/farhand}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$CACHE/target-client}
TOKEN=farhand-browser-test
log() { echo "browser-tests: $*" >&2; }

if [ ! -x "${CHROMIUM:-/usr/bin/chromium}" ]; then
  log "installing Debian chromium"
  apt-get update -qq && apt-get install -y -qq chromium
fi
if [ -n "${FARHAND_BIN:-}" ]; then
  log "using server binary $FARHAND_BIN"
else
  log "building the server"
  (cd "$ROOT" && timeout 1800 cargo build --release -p farhand-server)
  FARHAND_BIN="$CARGO_TARGET_DIR/release/farhand"
fi
log "building the client"
timeout 1800 "$ROOT/scripts/build-client.sh"
[ -d "$HERE/node_modules/playwright-core" ] || (cd "$HERE" && npm ci --no-audit --no-fund)

# The page is loaded through the tests' TCP proxy, so its origin is the proxy's address.
PROXY_PORT=$(node -e "const s=require('net').createServer().listen(0,'127.0.0.1',()=>{console.log(s.address().port);s.close()})")
LOG=$(mktemp)
TLS_DIR=$(mktemp -d)
TLS_LOG=$(mktemp)
TLS_SERVER=""
"$FARHAND_BIN" serve --addr 127.0.0.1:0 --token "$TOKEN" --web-dir "$ROOT/web" \
  --allow-origin "http://127.0.0.1:$PROXY_PORT" >"$LOG" 2>&1 &
SERVER=$!
cleanup() {
  for p in "$SERVER" $TLS_SERVER; do kill "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true; done
  rm -rf "$LOG" "$TLS_LOG" "$TLS_DIR"
}
trap cleanup EXIT
# Prints the first URL with scheme $2 in log $1 once server $3 has printed it (30 s at most).
url_in_log() {
  local u=""
  for _ in $(seq 1 150); do
    u=$(grep -o "$2://127\.0\.0\.1:[0-9]*" "$1" | head -1 || true)
    [ -n "$u" ] && { echo "$u"; return 0; }
    kill -0 "$3" 2>/dev/null || { cat "$1" >&2; log "server exited"; return 1; }
    sleep 0.2
  done
  cat "$1" >&2; log "server did not print its address"; return 1
}
BASE=$(url_in_log "$LOG" http "$SERVER")
log "server at $BASE"
for _ in $(seq 1 50); do curl -sf "$BASE/api/health" >/dev/null && break; sleep 0.2; done
# A second server speaking HTTPS itself, as a headset on the network reaches it, with a
# certificate from `farhand cert` for the name the browser maps to 127.0.0.1.
"$FARHAND_BIN" cert --out "$TLS_DIR" --name farhand.test --days 2 >&2
"$FARHAND_BIN" serve --addr 127.0.0.1:0 --token "$TOKEN" --web-dir "$ROOT/web" \
  --tls-cert "$TLS_DIR/cert.pem" --tls-key "$TLS_DIR/key.pem" >"$TLS_LOG" 2>&1 &
TLS_SERVER=$!
TLS_BASE=$(url_in_log "$TLS_LOG" https "$TLS_SERVER")
log "HTTPS server at $TLS_BASE"
for _ in $(seq 1 50); do curl -sf --cacert "$TLS_DIR/cert.pem" "$TLS_BASE/api/health" >/dev/null && break; sleep 0.2; done
cd "$HERE"
timeout 600 node run-tests.mjs --base "$BASE" --token "$TOKEN" --proxy-port "$PROXY_PORT" \
  --tls-port "${TLS_BASE##*:}" "$@"
