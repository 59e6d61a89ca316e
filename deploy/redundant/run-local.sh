#!/usr/bin/env bash
# The redundant layout on one machine: routers A (7447) and B (7448) linked to each other, every
# stage a client of both. Kill router A (its pid is printed) to watch the stages fail over.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --quiet
BIN=target/debug/anticipate
CFG=deploy/redundant/lab.toml
A=tcp/127.0.0.1:7447
B=tcp/127.0.0.1:7448
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
$BIN run router --config "$CFG" --listen "$A" --connect "$B" & pids+=($!); echo "router A: pid $!"
$BIN run router --config "$CFG" --listen "$B" --connect "$A" & pids+=($!); echo "router B: pid $!"
for stage in safety intent occupancy predict normalise capture; do
  $BIN run "$stage" --config "$CFG" --instance "$stage" --connect "$A" --connect "$B" & pids+=($!)
done
$BIN watch --config "$CFG" --connect "$A" --connect "$B"
