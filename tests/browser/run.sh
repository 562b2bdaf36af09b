#!/usr/bin/env bash
# Runs the browser end-to-end tests: builds the server and the client, starts
# `farhand serve` on a free port with a fixed token, runs run-tests.mjs in headless Chromium,
# stops the server. Everything is bounded in time. Screenshots land in artifacts/.
# Usage: tests/browser/run.sh [--only desktop,typed,vr,ar,reconnect,calibration,game,dashboard]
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
"$FARHAND_BIN" serve --addr 127.0.0.1:0 --token "$TOKEN" --web-dir "$ROOT/web" \
  --allow-origin "http://127.0.0.1:$PROXY_PORT" >"$LOG" 2>&1 &
SERVER=$!
cleanup() { kill "$SERVER" 2>/dev/null || true; wait "$SERVER" 2>/dev/null || true; rm -f "$LOG"; }
trap cleanup EXIT
BASE=""
for _ in $(seq 1 150); do
  BASE=$(grep -o 'http://127\.0\.0\.1:[0-9]*' "$LOG" | head -1 || true)
  [ -n "$BASE" ] && break
  kill -0 "$SERVER" 2>/dev/null || { cat "$LOG" >&2; log "server exited"; exit 1; }
  sleep 0.2
done
[ -n "$BASE" ] || { cat "$LOG" >&2; log "server did not print its address"; exit 1; }
log "server at $BASE"
for _ in $(seq 1 50); do curl -sf "$BASE/api/health" >/dev/null && break; sleep 0.2; done
cd "$HERE"
timeout 600 node run-tests.mjs --base "$BASE" --token "$TOKEN" --proxy-port "$PROXY_PORT" "$@"
