#!/usr/bin/env bash
# Run a command inside the UML guest with a real SocketCAN vcan0 (see tools/uml/uml.py).
#   bash tools/uml/run-in-guest.sh [uml.py run options] -- CMD [ARGS...]
# e.g. bash tools/uml/run-in-guest.sh -- candump -n 1 vcan0
# Exits with the command's exit status (125: the guest could not run it).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
py="${CANRIG_UML_HOST_PYTHON:-}"
if [ -z "$py" ]; then
    if [ -x "$repo/.venv/bin/python" ]; then py="$repo/.venv/bin/python"; else py="$(command -v python3)"; fi
fi
exec "$py" "$here/uml.py" run "$@"
