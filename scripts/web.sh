#!/usr/bin/env bash
# Build the dashboard's vendor/ directory from npm packages (chart.js, three)
# and the project's own JS client. The daemon serves web/ as static files.
#   scripts/web.sh          -- npm ci (npm install if there is no lock file yet), copy
#   scripts/web.sh --check  -- exit non-zero if web/vendor is missing or stale
set -eu
cd "$(dirname "$0")/../web"
files=(
  "node_modules/chart.js/dist/chart.umd.js:chart.umd.js"
  "node_modules/three/build/three.module.js:three.module.js"
  "node_modules/three/build/three.core.js:three.core.js"
  "node_modules/three/examples/jsm/controls/OrbitControls.js:OrbitControls.js"
  "../clients/js/stratum.js:stratum.js"
)
if [ "${1:-}" = --check ]; then
  for f in "${files[@]}"; do
    dst=vendor/${f#*:}
    [ -f "$dst" ] && [ ! "${f%%:*}" -nt "$dst" ] || { echo "web: $dst missing or stale; run scripts/web.sh" >&2; exit 1; }
  done
  exit 0
fi
command -v npm >/dev/null || { echo "web: npm not found (scripts/deps.sh test installs it)" >&2; exit 1; }
stamp=node_modules/.stratum-lock
if [ -f package-lock.json ]; then
  # Skip the reinstall when node_modules already matches the lock file.
  if [ ! -f "$stamp" ] || ! cmp -s package-lock.json "$stamp"; then
    npm ci --no-audit --no-fund --loglevel=error
    cp package-lock.json "$stamp"
  fi
else
  npm install --no-audit --no-fund --loglevel=error
fi
mkdir -p vendor
for f in "${files[@]}"; do
  cp "${f%%:*}" "vendor/${f#*:}"
done
echo "web: vendor/ ready ($(ls vendor | tr '\n' ' '))" >&2
