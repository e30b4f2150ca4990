#!/usr/bin/env bash
# Installs what only the tests need (the main job's scripts/run.sh never runs
# this): clang-15 and libFuzzer for the fuzz targets, python3-jsonschema and
# python3-yaml for validating responses against api/openapi.yaml, and the
# pinned npm tools (Redocly CLI, the OpenAPI linter) into tests/.node/.
# Node 20 and npm come with the machine; Debian's npm is not installed over them.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh clang-15 libfuzzer-15-dev python3-jsonschema python3-yaml python3-scipy procps

# npm tools, pinned; installed once into tests/.node (ignored by git).
redocly_version=2.77.0
node_dir=tests/.node
have=$(node -e "try{console.log(require('./$node_dir/node_modules/@redocly/cli/package.json').version)}catch(e){}" 2>/dev/null || true)
if [ "$have" != "$redocly_version" ]; then
  if command -v npm >/dev/null 2>&1; then
    echo "installing @redocly/cli@$redocly_version into $node_dir"
    mkdir -p "$node_dir"
    npm install --prefix "$node_dir" --no-audit --no-fund --no-save --loglevel=error "@redocly/cli@$redocly_version"
  else
    echo "npm not found: the OpenAPI lint test will fail (it needs Node 20 and npm)" >&2
  fi
else
  echo "@redocly/cli $redocly_version present"
fi
