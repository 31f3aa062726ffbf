#!/bin/sh
# OASIS BlueOS extension entrypoint: persistent data, first-start config, then the supervisor.
#
# PID 1 is tini (Dockerfile ENTRYPOINT), which forwards SIGTERM/SIGINT and reaps orphans; this
# script `exec`s `oasis run`, so the supervisor itself gets the signal, stops its workers
# (SIGTERM, SIGKILL after run.stop_timeout_s) and exits. Runs outside a container too (tests):
#   OASIS_DATA_DIR   persistent data (default /app: the extension's bind)
#   OASIS_BIN        the oasis executable (default: oasis on PATH)
#   OASIS_PROFILE    the default config copied on first start (default: next to this script)
# Extra arguments go to `oasis run`.
set -eu

data="${OASIS_DATA_DIR:-/app}"
oasis="${OASIS_BIN:-oasis}"
profile="${OASIS_PROFILE:-$(dirname "$0")/oasis.toml}"

mkdir -p "$data/config" "$data/state" "$data/recordings" "$data/pki"
config="$data/config/oasis.toml"
if [ ! -f "$config" ]; then
  cp "$profile" "$config"
  echo "[oasis] first start: wrote $config from the BlueOS profile"
fi

export OASIS_CONFIG="$config"
export STATE_DIRECTORY="$data/state"      # dive identity and checkpoints (run.state_dir empty)
cd "$data/recordings"                      # relative recording paths land in the bind

if ! "$oasis" config check "$config" >/dev/null; then
  echo "[oasis] $config is not valid (above); fix it in /usr/blueos/extensions/oasis/config/" >&2
  exit 78
fi
exec "$oasis" run --config "$config" "$@"
