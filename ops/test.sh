#!/usr/bin/env bash
# The test command (README.md, .ci/run): installs what the tests need, checks formatting and
# lints, runs every test. Heavy experiments are benches or `--ignored` tests, not run here.
set -euo pipefail
cd "$(dirname "$0")/.."

# One target directory outside the clone, so a repeat run (CI included) is incremental.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/planloc/target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"

step() { printf '\n== %s (%s)\n' "$*" "$(date +%H:%M:%S)"; }

step "system packages"
# openssl: the TLS tests make their certificates with ops/tls/make-certs.sh; ip (iproute2): the
# fault tests give each node a network namespace; python3 with venv: the foreign-peer tests;
# Mesa's Vulkan drivers (lavapipe, a GPU in software): the wgpu training test.
missing=()
command -v openssl >/dev/null || missing+=(openssl)
command -v ip >/dev/null || missing+=(iproute2)
python3 -c 'import venv, ensurepip' 2>/dev/null || missing+=(python3-venv)
ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1 || missing+=(mesa-vulkan-drivers)
if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        apt-get update -qq && apt-get install -y -qq "${missing[@]}"
    else
        echo "missing system packages; install them with: sudo apt-get install ${missing[*]}" >&2
        exit 1
    fi
fi
if [ "$(id -u)" != 0 ]; then
    # Network namespaces and a tmpfs need root: those tests say they were skipped.
    echo "not root: the fault tests of ops/tests/fleet_processes.rs will be skipped" >&2
    export PLANLOC_SKIP_ROOT_TESTS=1
fi

step "python packages for the foreign-peer tests (a virtual environment in the target dir)"
venv="$CARGO_TARGET_DIR/python-venv"
[ -x "$venv/bin/python3" ] || python3 -m venv "$venv"
"$venv/bin/python3" -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
export PATH="$venv/bin:$PATH"

step "no path outside the repository, no unused dependency"
# The repository stands on its own: nothing in it may point at a folder beside it or at this
# machine's home or work folders.
if git grep -nE '\.\./shared|/work/|/root/' -- . ':!ops/test.sh'; then
    echo "the lines above point outside the repository" >&2
    exit 1
fi
ops/unused-deps.sh

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy"
cargo clippy --release --workspace --all-targets -- -D warnings

step "cargo test"
cargo test --release --workspace

step "the network on wgpu (lavapipe where there is no GPU): matches the CPU, and learns"
cargo test --release -p planloc-model --features wgpu --test wgpu_device -- --nocapture

step "done"
