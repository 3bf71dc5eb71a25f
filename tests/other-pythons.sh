#!/bin/sh
# The supported Pythons beside the image's default (pyproject.toml: requires-python and its
# classifiers): for each, hil installed as a user installs it (pip, not editable, into a fresh
# venv, the C plant extension built for that interpreter), then a smoke run outside the
# checkout and the fast unit tests against that install, never against the checkout's source
# (the tests are reached through a directory of their own that holds only a link to tests/).
# HIL_OTHER_PYTHONS: the interpreters (default the image's 3.12 and 3.13). .ci/run runs it.
set -eu
cd "$(dirname "$0")/.."
root=$(pwd)
pythons=${HIL_OTHER_PYTHONS:-"/root/.pyenv/versions/3.12.1/bin/python3 /root/.pyenv/versions/3.13.0/bin/python3"}
# Fast, deterministic and without a network namespace: the firmware model, the codecs and the
# E2E checks, the native plant against the Python one, the paper's figures, the config checks.
fast="tests/test_firmware_model.py tests/test_native_plant.py tests/test_codec.py tests/test_codec_crc16.py
tests/test_compiled_codec.py tests/test_e2e.py tests/test_faults_and_plant.py tests/test_paper_scenarios.py
tests/test_config_errors.py tests/test_mavcodec.py tests/test_watchdog.py tests/test_recorder.py"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for py in $pythons; do
  if [ ! -x "$py" ]; then
    echo "== error: $py not found (HIL_OTHER_PYTHONS)" >&2
    exit 1
  fi
  version=$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
  echo "== Python $version: hil installed into a fresh venv, a smoke run and the fast unit tests"
  venv="$work/venv-$version"
  "$py" -m venv "$venv"
  "$venv/bin/pip" install -q --disable-pip-version-check "$root[test]"
  (cd "$work" && "$venv/bin/python" -c 'import hil.sim._native as n; print("   native plant:", n.__file__)')
  (cd "$work" && "$venv/bin/hil" run paper_sec5_2 --bus virtual --lockstep --no-log >"$work/smoke-$version.txt") || {
    cat "$work/smoke-$version.txt"; exit 1; }
  grep -c "^  PASS  " "$work/smoke-$version.txt" | sed 's/^/   smoke run: criteria passed: /'
  mkdir -p "$work/t-$version"
  ln -s "$root/tests" "$work/t-$version/tests"
  # shellcheck disable=SC2086
  (cd "$work/t-$version" && "$venv/bin/python" -m pytest -q -p no:cacheprovider -c "$root/pyproject.toml" \
    --rootdir "$work/t-$version" $fast)
done
