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
# openssl: the TLS fleet test makes its certificates with ops/tls/make-certs.sh.
if ! command -v openssl >/dev/null; then
    apt-get update -qq && apt-get install -y -qq openssl
fi

step "python packages for the foreign-peer tests"
python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore -r tests/python/requirements.txt

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy"
cargo clippy --release --workspace --all-targets -- -D warnings

step "cargo test"
cargo test --release --workspace

step "the wgpu feature compiles"
cargo check --release -p planloc-model --features wgpu

step "done"
