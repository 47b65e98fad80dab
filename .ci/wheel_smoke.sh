#!/usr/bin/env bash
# The package as a user installs it: a wheel of the checkout's files, a fresh venv outside the checkout
# (the CPU torch first, then the wheel with its dependencies), used from another folder (wheel_smoke.py).
# Run by `make wheel-smoke`, which sets PY (the dev venv's python), PYTHON and TORCH.
set -euo pipefail
checkout="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
start=$SECONDS
mkdir "$work/src"
# the files a fresh clone has (tracked, plus untracked ones git does not ignore), not build leftovers
(cd "$checkout" && git ls-files -z --cached --others --exclude-standard \
  | tar --null --ignore-failed-read -T - -cf - 2>/dev/null) | tar -xf - -C "$work/src"
(cd "$work/src" && "$checkout/$PY" -m pip wheel --no-deps --no-build-isolation -q -w "$work" .)
"$PYTHON" -m venv "$work/venv"
"$work/venv/bin/pip" install -qq "$TORCH"
"$work/venv/bin/pip" install -qq "$work"/torchrl_explore-*.whl
(cd "$work" && OMP_NUM_THREADS=1 "$work/venv/bin/python" "$checkout/.ci/wheel_smoke.py" "$checkout")
echo "wheel smoke: $(du -m "$work"/torchrl_explore-*.whl | cut -f1) MB wheel, $((SECONDS - start)) s"
