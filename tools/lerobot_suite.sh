#!/bin/sh
# This project's test suite on LeRobot's torch (docs/lerobot.md §One venv for both).
#
#   tools/lerobot_suite.sh VENV [pytest arguments]
#
# Makes VENV if it has no python (lerobot 0.4.4, torch 2.9.1, this project with its test
# extra), then runs the README's test command there: the suite passes on torch < 2.11, and
# tests/test_lerobot_peer.py's LeRobot round trip runs (it is skipped without lerobot).
set -eu
venv=${1:?usage: tools/lerobot_suite.sh VENV [pytest arguments]}
shift
root=$(cd "$(dirname "$0")/.." && pwd)
if [ ! -x "$venv/bin/python" ]; then
    python3.11 -m venv "$venv"
    "$venv/bin/pip" install -q 'lerobot==0.4.4' 'torch==2.9.1' 'torchvision==0.24.1'
fi
"$venv/bin/pip" install -q -e "$root[test]"
"$venv/bin/python" -c 'import lerobot, torch; print("lerobot", lerobot.__version__, "torch", torch.__version__)'
cd "$root" && exec "$venv/bin/python" -m pytest "$@"
