#!/usr/bin/env bash
# The attack suite (tests/attack/attack.py) against a live server, as .ci/run runs it:
#
#   tests/attack/run.sh TRIGRASP_BINARY [attack.py options, e.g. --only slowloris --fuzz 500]
#
# Needs python3 with venv; Pillow (for the JPEG cases) comes from PyPI into a venv cached at
# ${TRIGRASP_ATTACK_VENV:-$HOME/.cache/trigrasp/attack-venv}.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
if [ $# -lt 1 ]; then
  echo "usage: tests/attack/run.sh TRIGRASP_BINARY [options]" >&2
  exit 2
fi
bin="$1"
shift
venv="${TRIGRASP_ATTACK_VENV:-$HOME/.cache/trigrasp/attack-venv}"
if ! "$venv/bin/python" -c 'import PIL' 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check 'pillow>=10,<13'
fi
exec "$venv/bin/python" "$here/attack.py" --binary "$bin" "$@"
