#!/usr/bin/env bash
# The test suite N times in a row (default 3) beside a CPU-bound process, from a shell that ignores SIGINT
# (issue #25: no test may depend on the machine's load or on the inherited signal state). `make test-load`.
# Not `timeout`: it would reset SIGINT to its default in the suite's process. Exits with the first failing pass's status.
set -u
trap "" INT
cd "$(dirname "$0")/.."
python3 -c "while True: pass" & hog=$!
trap 'kill $hog' EXIT
for i in $(seq 1 "${1:-3}"); do
  start=$(date +%s)
  .venv/bin/python -m pytest -q -p no:cacheprovider
  status=$?
  echo "pass $i: exit status $status in $(( $(date +%s) - start )) s; SigIgn $(grep SigIgn /proc/$$/status | cut -f2)"
  [ "$status" -eq 0 ] || exit "$status"
done
