#!/usr/bin/env bash
# Rebuild the viewer's vendored three.js bundle from the npm registry (build time only; the page
# never fetches anything): installs the exact versions of package-lock.json, bundles entry.js
# (three + OrbitControls) into one minified ES module, and copies three's licence beside it.
#   tools/viewer/build.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="$here/../../smashg_torch/viewer/static/vendor"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cp "$here/package.json" "$here/entry.js" "$work/"
[ -f "$here/package-lock.json" ] && cp "$here/package-lock.json" "$work/"
cd "$work"
if [ -f package-lock.json ]; then npm ci --no-audit --no-fund --silent; else npm install --no-audit --no-fund --silent; cp package-lock.json "$here/"; fi
version="$(node -p 'JSON.parse(require("fs").readFileSync("node_modules/three/package.json")).version')"
mkdir -p "$out"
npx esbuild entry.js --bundle --minify --format=esm --legal-comments=none \
  --banner:js="/* three.js $version (MIT, see LICENSE-three.txt) with OrbitControls, bundled by tools/viewer/build.sh */" \
  --outfile="$out/three.bundle.min.js"
cp node_modules/three/LICENSE "$out/LICENSE-three.txt"
echo "wrote $out/three.bundle.min.js (three $version)"
