#!/usr/bin/env bash
# Every figure and table of the README's results section, from the shipped models and the
# recordings in ../shared/data. Run from the repository root.
set -euo pipefail
D=../shared/data
A=target/debug/anticipate
cargo build --quiet
$A eval mpe     --data $D/nite-interaction $D/zed-handover $D/msr-action3d --models models/cvae       --out docs/results/mpe
$A eval mpe     --data $D/nite-interaction $D/zed-handover $D/msr-action3d --models models/cvae-paper --out docs/results/mpe-paper
$A eval reach   --data $D/kinect2-card-reach --split valid --models models/right_hand --out docs/results/reach
$A eval samples --data $D/nite-interaction $D/zed-handover $D/msr-action3d --models models/cvae       --out docs/results/samples
$A eval occupancy --data $D/nite-interaction $D/zed-handover $D/msr-action3d --models models/cvae     --out docs/results/occupancy
$A latent       --data $D/nite-interaction --label action      --models models/cvae --out docs/results/latent-nite
$A latent       --data $D/msr-action3d     --label action_name --models models/cvae --out docs/results/latent-msr
$A bench --models models/cvae --iterations 5000 | tee docs/results/bench.txt
