#!/usr/bin/env bash
# Every stage as its own process on this machine, through one router: the multi-machine layout
# of deploy/lab.toml, on loopback. Ctrl-C stops them all.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --quiet
BIN=target/debug/anticipate
CFG=${1:-deploy/lab.toml}
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
$BIN run router --config "$CFG" & pids+=($!)
# Stages wait for the router (zenoh.connect_timeout_ms = -1): no sleep needed.
for stage in safety intent occupancy predict normalise capture; do
  $BIN run "$stage" --config "$CFG" --instance "$stage" & pids+=($!)
done
$BIN watch --config "$CFG"
