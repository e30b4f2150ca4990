#!/usr/bin/env bash
# Installs what only the tests need (the main job's scripts/run.sh never runs
# this): clang-15 and libFuzzer for the fuzz targets, python3-jsonschema and
# python3-yaml for validating responses against api/openapi.yaml, Chromium for
# the report's browser tests, PostgreSQL 15 for the throwaway clusters the
# PostgreSQL store's tests run against (scripts/pg-cluster.sh), and the pinned
# npm tools (Redocly CLI, the OpenAPI linter; puppeteer-core, which drives
# Chromium) into tests/.node/.
# Node 20 and npm come with the machine; Debian's npm is not installed over them.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh clang-15 libfuzzer-15-dev python3-jsonschema python3-yaml python3-scipy procps \
  chromium fonts-dejavu-core postgresql-15

# npm tools, pinned; installed once into tests/.node (ignored by git), in one
# npm call (a later --no-save install would prune the other).
redocly_version=2.77.0
puppeteer_version=24.10.0
node_dir=tests/.node
version_of() {
  node -e "try{console.log(require('./$node_dir/node_modules/$1/package.json').version)}catch(e){}" 2>/dev/null || true
}
if [ "$(version_of @redocly/cli)" != "$redocly_version" ] || [ "$(version_of puppeteer-core)" != "$puppeteer_version" ]; then
  if command -v npm >/dev/null 2>&1; then
    echo "installing @redocly/cli@$redocly_version and puppeteer-core@$puppeteer_version into $node_dir"
    mkdir -p "$node_dir"
    npm install --prefix "$node_dir" --no-audit --no-fund --no-save --loglevel=error \
      "@redocly/cli@$redocly_version" "puppeteer-core@$puppeteer_version"
  else
    echo "npm not found: the OpenAPI lint and browser tests will fail (they need Node 20 and npm)" >&2
  fi
else
  echo "@redocly/cli $redocly_version and puppeteer-core $puppeteer_version present"
fi
