#!/usr/bin/env bash
# Builds the browser client into web/pkg/ (wasm + wasm-bindgen JS glue) and copies the IWER
# WebXR emulator into web/vendor/ (both gitignored). Installs what is missing, from the
# registries only (no prebuilt binaries are downloaded):
#   - the rustup target wasm32-unknown-unknown,
#   - wasm-bindgen-cli with exactly the wasm-bindgen version in Cargo.lock (cargo install, once),
#   - the npm packages of tests/browser (npm ci), which provide iwer.
# Usage: scripts/build-client.sh [--debug]     Env: FARHAND_CACHE (default /var/cache/farhand)
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
CACHE=${FARHAND_CACHE:-/var/cache/farhand}
if ! mkdir -p "$CACHE" 2>/dev/null || [ ! -w "$CACHE" ]; then CACHE="$ROOT/target/farhand-cache"; mkdir -p "$CACHE"; fi
TOOLS="$CACHE/tools"
TARGET_DIR=${FARHAND_CLIENT_TARGET_DIR:-$CACHE/target-client}
PROFILE=release
[ "${1:-}" = "--debug" ] && PROFILE=debug
log() { echo "build-client: $*" >&2; }
start=$(date +%s)

WB_VERSION=$(awk '$0 == "name = \"wasm-bindgen\"" { getline; gsub(/version = |"/, ""); print; exit }' "$ROOT/Cargo.lock")
[ -n "$WB_VERSION" ] || { log "no wasm-bindgen in Cargo.lock"; exit 1; }

if ! rustup target list --installed 2>/dev/null | grep -qx wasm32-unknown-unknown; then
  log "adding rustup target wasm32-unknown-unknown"
  rustup target add wasm32-unknown-unknown
fi

WB="$TOOLS/bin/wasm-bindgen"
if ! "$WB" --version 2>/dev/null | grep -q " $WB_VERSION\$"; then
  log "installing wasm-bindgen-cli $WB_VERSION into $TOOLS (a few minutes, once)"
  CARGO_TARGET_DIR="$CACHE/target-tools" cargo install wasm-bindgen-cli --version "$WB_VERSION" --root "$TOOLS"
fi

log "cargo build ($PROFILE) for wasm32"
cd "$ROOT"
flags=()
[ "$PROFILE" = release ] && flags+=(--release)
# Size matters more than speed for a page fetched over slow links: optimise for size, no
# debug info (the workspace's release profile keeps line tables for native profiling).
CARGO_PROFILE_RELEASE_OPT_LEVEL=s CARGO_PROFILE_RELEASE_DEBUG=false \
  CARGO_TARGET_DIR="$TARGET_DIR" cargo build "${flags[@]}" --target wasm32-unknown-unknown -p farhand-client
WASM="$TARGET_DIR/wasm32-unknown-unknown/$PROFILE/farhand_client.wasm"

rm -rf "$ROOT/web/pkg"
"$WB" --target web --no-typescript --remove-name-section --remove-producers-section --out-dir "$ROOT/web/pkg" "$WASM"

if [ ! -f "$ROOT/tests/browser/node_modules/iwer/build/iwer.module.js" ]; then
  log "installing browser test packages (npm ci)"
  (cd "$ROOT/tests/browser" && npm ci --no-audit --no-fund)
fi
mkdir -p "$ROOT/web/vendor"
cp "$ROOT/tests/browser/node_modules/iwer/build/iwer.module.js" "$ROOT/web/vendor/"
# Built files stay out of git (web/pkg is ignored at the root; vendor ignores itself).
printf '*\n' > "$ROOT/web/vendor/.gitignore"

# Precompressed copies of the large built files: `farhand serve` sends them to browsers that
# accept gzip (a third of the bytes over a slow operator link).
for f in "$ROOT"/web/pkg/*.wasm "$ROOT"/web/pkg/*.js "$ROOT"/web/vendor/*.js; do
  gzip -9 -k -f -n "$f"
done

size=$(stat -c %s "$ROOT/web/pkg/farhand_client_bg.wasm")
gz=$(stat -c %s "$ROOT/web/pkg/farhand_client_bg.wasm.gz")
log "done in $(( $(date +%s) - start )) s: web/pkg/farhand_client_bg.wasm $size bytes ($gz gzipped)"
