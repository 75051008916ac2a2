#!/usr/bin/env bash
# Creates (once) the Python environment of the interoperability tests: third-party readers
# and clients that our files and streams must satisfy, never our own code.
#   mcap        the MCAP project's Python reader (PyPI `mcap`), with `zstandard` and `lz4`
#               for compressed chunks;
#   jsonschema  validates every message against the JSON schema its channel embeds;
#   websockets  a WebSocket client library, on which tests/interop/foxglove_ws_client.py
#               implements the Foxglove WebSocket protocol v1 from its public spec.
# Prints the interpreter's path. The environment lives in <repo>/.venv-interop (gitignored).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
venv="$PWD/.venv-interop"
want="mcap==1.6.0 websockets==17.4 zstandard==0.25.0 lz4==4.4.5 jsonschema==4.26.0"
stamp="$venv/.installed"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    rm -rf -- "$venv"
    python3 -m venv "$venv" >&2
    # shellcheck disable=SC2086
    "$venv/bin/pip" install --quiet --disable-pip-version-check $want >&2
    printf '%s' "$want" > "$stamp"
fi
echo "$venv/bin/python"
