#!/usr/bin/env bash
# Every model, figure and table of the README's results section, from the recordings in
# ../shared/data. Run from the repository root. Training the shipped models takes about 6 min on
# two cores; the evaluations a few minutes more.
#   docs/results/make.sh          evaluate the shipped models
#   docs/results/make.sh train    retrain them first (deterministic for a seed)
set -euo pipefail
D=../shared/data
A=target/release/anticipate
cargo build --release --quiet
BODY="$D/nite-interaction $D/zed-handover $D/msr-action3d"
if [[ "${1:-}" == train ]]; then
  $A train --data $BODY --out models/cvae --config improved --balance 0.5
  $A train --data $BODY --out models/cvae-paper --config paper --no-calibration
  $A train --data $D/kinect2-card-reach --out models/right_hand --config right_hand --point WRIST_RIGHT --split train \
    --augment yaw,scale --yaw-deg 25 --stride 3 --up y
fi
# Held-out people, per dataset (the model cards list them).
$A eval mpe       --data $BODY --models models/cvae       --out docs/results/mpe
$A eval mpe       --data $BODY --models models/cvae-paper --out docs/results/mpe-paper
# Leave one dataset out: trained on two, tested on every person of the third (what a new lab sees).
for held in nite-interaction zed-handover msr-action3d; do
  others=""
  for d in nite-interaction zed-handover msr-action3d; do
    if [[ $d != "$held" ]]; then others+="$D/$d "; fi
  done
  [[ -f target/lodo-$held/model.json && "${1:-}" != train ]] || \
    $A train --data $others --out target/lodo-$held --config improved --balance 0.5
  $A eval mpe --data $D/$held --split valid --models target/lodo-$held --out docs/results/lodo-$held
done
$A eval reach     --data $D/kinect2-card-reach --split valid --models models/right_hand --out docs/results/reach --stream
$A eval samples   --data $BODY --models models/cvae --out docs/results/samples
$A eval occupancy --data $BODY --models models/cvae --out docs/results/occupancy
$A latent         --data $D/nite-interaction --label action      --models models/cvae --out docs/results/latent-nite
$A latent         --data $D/msr-action3d     --label action_name --models models/cvae --out docs/results/latent-msr
$A bench --models models/cvae --iterations 5000 | tee docs/results/bench.txt
