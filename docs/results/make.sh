#!/usr/bin/env bash
# Every model, figure and table of the README's results section, from the recordings in
# ../shared/data. Run from the repository root. Training models/cvae takes about 5.5 min on two
# AVX-512 cores (13 on AVX2 ones before the faster tanh; not yet measured after), its network and
# the calibration's two fold networks; the evaluations a few minutes more.
#   docs/results/make.sh          evaluate the shipped models
#   docs/results/make.sh train    retrain them first (deterministic for a seed)
set -euo pipefail
D=../shared/data
A=target/release/anticipate
cargo build --release --quiet
BODY="$D/nite-interaction $D/zed-handover $D/msr-action3d"
# The shipped recipe: models/cvae, and the leave-one-dataset-out models below.
RECIPE="--config improved --balance 0.5 --half-weights --nll-beta 0.5 --dropout 0.2 --calibration-folds 2 --onset-frames 40"
if [[ "${1:-}" == train ]]; then
  $A train --data $BODY --out models/cvae $RECIPE
  $A train --data $BODY --out models/cvae-paper --config paper --no-calibration
  $A train --data $BODY --out models/cvae-large --config models/configs/authors-sizes.json --balance 0.5
  $A train --data $D/kinect2-card-reach --out models/right_hand --config right_hand --point WRIST_RIGHT --split train \
    --augment yaw,scale --yaw-deg 25 --stride 3 --up y
fi
# Held-out people, per dataset (the model cards list them).
# models/cvae's calibration is fit out of fold on the training people of the interactions and the
# actions (their held-out people are new to it) and on the handovers' held-out block; --cross-fit
# refits the handovers' part on one half of the block and scores the other. models/cvae-large's is
# fit on its held-out people: --cross-fit refits it on half of them (the figure for new people).
$A eval mpe       --data $BODY --models models/cvae       --out docs/results/mpe
$A eval mpe       --data $BODY --models models/cvae       --out docs/results/mpe-crossfit --cross-fit
$A eval mpe       --data $BODY --models models/cvae-paper --out docs/results/mpe-paper
$A eval mpe       --data $BODY --models models/cvae-large --out docs/results/mpe-large
$A eval mpe       --data $BODY --models models/cvae-large --out docs/results/mpe-large-crossfit --cross-fit
# Leave one dataset out: trained on two, tested on every person of the third (what a new lab sees).
for held in nite-interaction zed-handover msr-action3d; do
  others=""
  for d in nite-interaction zed-handover msr-action3d; do
    if [[ $d != "$held" ]]; then others+="$D/$d "; fi
  done
  # The shipped recipe on two folders (20 s to 4 min each on two AVX-512 cores); the
  # calibration out of fold, as models/cvae's: `calibrate --from` its folds repeats it in seconds.
  if [[ -f target/lodo-$held/model.json && "${1:-}" != train ]]; then
    $A calibrate --models target/lodo-$held --data $others --out target/lodo-$held \
      --from target/lodo-$held/folds/fold-1-of-2 target/lodo-$held/folds/fold-2-of-2 --walking-frames 49 --held-pose 0.5
  else
    $A train --data $others --out target/lodo-$held $RECIPE
  fi
  $A eval mpe --data $D/$held --split valid --models target/lodo-$held --out docs/results/lodo-$held
done
$A eval reach     --data $D/kinect2-card-reach --split valid --models models/right_hand --out docs/results/reach --stream
$A eval samples   --data $BODY --models models/cvae --out docs/results/samples
$A eval occupancy --data $BODY --models models/cvae --out docs/results/occupancy
$A latent         --data $D/nite-interaction --label action      --models models/cvae --out docs/results/latent-nite
$A latent         --data $D/msr-action3d     --label action_name --models models/cvae --out docs/results/latent-msr
$A bench --models models/cvae --iterations 5000 | tee docs/results/bench.txt
$A bench --load 1,10,30,60 --config deploy/lab.toml --data $D/nite-interaction --duration 20 --out docs/results/load.md
# A new session: the right-hand model trained without session 0 of actor A (its 49 reaches, all
# to one target no other session reaches), tested on them with the scene's six targets
# (every reach's mean end point, σ 2 cm): with and without the augmentation.
S0=$(python3 -c "
import csv
print(','.join(sorted({r['recording'] for r in csv.DictReader(open('$D/kinect2-card-reach/index.csv')) if int(r['recording'].split('_')[1]) < 1562340000})))")
python3 - "$D/kinect2-card-reach" > target/kinect2-targets.csv <<'PY'
import csv, collections, sys
d = sys.argv[1]
ends = collections.defaultdict(list)
for r in csv.DictReader(open(f"{d}/index.csv")):
    if r["reach_and_take"] == "1":
        rows = list(csv.reader(open(f"{d}/{r['file']}")))
        ix = [rows[0].index(f"WRIST_RIGHT.{a}") for a in "xyz"]
        ends[r["action"]].append([float(rows[-1][i]) for i in ix])
print("id,x_m,y_m,z_m,sigma_m")
for k, v in sorted(ends.items()):
    print(k, *(f"{sum(p[i] for p in v) / len(v):.4f}" for i in range(3)), "0.02", sep=",")
PY
for aug in augmented plain; do
  args=(--augment yaw,scale --yaw-deg 25 --stride 3 --up y); [[ $aug == plain ]] && args=()
  $A train --data $D/kinect2-card-reach --out target/right_hand-without-session0-$aug --config right_hand \
    --point WRIST_RIGHT --split train --exclude-recordings "$S0" "${args[@]}"
  $A eval reach --data $D/kinect2-card-reach --models target/right_hand-without-session0-$aug \
    --recordings "$S0" --targets target/kinect2-targets.csv --out docs/results/reach-new-session-$aug
done

# One moment of the demo, drawn (README "Record, replay, render").
$A replay --out target/demo.mcap
$A render target/demo.mcap --at 8 --out docs/results/render/view.png
