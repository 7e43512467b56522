#!/usr/bin/env bash
# The project's tests on a fresh machine: installs what they need that cargo cannot
# (ffmpeg and GStreamer: scripts/system-deps.sh; the Python package's build and test
# tools, in target/py-package), then runs every Rust test and the Python package's tests. The Python checkers the Rust tests call
# (pyarrow, mcap, openpi-client, lcm) install themselves into target/py-* on first use
# (testkit::python). Extra arguments go to `cargo test` (e.g. `scripts/test.sh -p record`).
set -euo pipefail
cd "$(dirname "$0")/.."

say() { printf '\n==== %s\n' "$*"; }

say "system packages (ffmpeg, GStreamer): scripts/system-deps.sh"
scripts/system-deps.sh

say "python3 with venv (the tests make their own environments under target/)"
python3 -c "import venv, ensurepip" || { echo "error: python3 with the venv module is needed" >&2; exit 1; }

say "cargo test --workspace $*"
cargo test --workspace "$@"

# With arguments the caller picked what to test; the rest runs on a full run only.
[ "$#" -gt 0 ] && exit 0

say "the control core's tests against its no_std build (a separate build: the workspace's turns std on)"
cargo test -p control --no-default-features

say "the embodirsi Python package (pyo3 + maturin): pip install into target/py-package, then pytest"
[ -x target/py-package/bin/python ] || python3 -m venv target/py-package
# The dev profile, as the tests: a release build of the extension and its dependencies
# would be a second full build. A user's `pip install ./policy-bridge/python` builds release.
# With the `ray` extra: tests/test_ray.py runs a stage's shards on a local Ray instance.
target/py-package/bin/pip install --quiet --disable-pip-version-check pytest \
  --config-settings=build-args="--profile dev" "./policy-bridge/python[ray]"
# The package's tests start the workspace's binaries (the policy process).
cargo build --workspace --bins
target/py-package/bin/python -m pytest -q policy-bridge/python/tests
