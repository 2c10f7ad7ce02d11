#!/usr/bin/env bash
# SO-101 end to end with LeRobot's own tools, in the simulated tabletop (CPU):
#   1. collect scripted press_button demos as a LeRobotDataset   (geoprop-fk collect --format lerobot)
#   2. train the geoprop_diffusion policy plugin on it             (lerobot-train)
#   3. evaluate the trained checkpoint and, for reference, the same policy untrained (fresh
#      weights, same config and processors) at the same seeds     (geoprop-fk evaluate)
#   4. write summary.json: success with its 95% Wilson interval, wall time and `uptime` load
#      of each step, the commands.
#
# Usage (from the repo root):
#   bash examples/so101_lerobot.sh [--out DIR] [--demos N] [--size PX] [--steps S] [--batch B]
#                                  [--episodes E] [--max-steps M] [--envs K] [--wrist]
# --wrist: also record the SO-101's wrist camera (robots/so101.yaml's tabletop.wrist_camera, on
# gripper_link; its calibration and mount go into meta/geoprop.json) and train on front + wrist.
# Defaults are the quick setting (~10-15 min on 2 CPU cores). VENV (default .venv) is the venv
# with lerobot, geoprop-fk and the plugin installed. The hub stays off; LeRobot's caches go to
# DIR/hf unless HF_LEROBOT_HOME / HF_HOME are set. torch runs 1 thread per process unless
# OMP_NUM_THREADS says otherwise: on a shared 2-core machine 2 threads oversubscribed measured
# 0.25-11 s per training step, 1 thread a steady 0.4 s (the data loader takes the other core).
set -euo pipefail

OUT=outputs/so101_lerobot
DEMOS=20
SIZE=64
STEPS=800
BATCH=32
EPISODES=20
MAX_STEPS=""
ENVS=2
WRIST=""
TASK=press_button
while [[ $# -gt 0 ]]; do
  case "$1" in
    --out) OUT=$2; shift 2 ;;
    --demos) DEMOS=$2; shift 2 ;;
    --size) SIZE=$2; shift 2 ;;
    --steps) STEPS=$2; shift 2 ;;
    --batch) BATCH=$2; shift 2 ;;
    --episodes) EPISODES=$2; shift 2 ;;
    --max-steps) MAX_STEPS=$2; shift 2 ;;
    --envs) ENVS=$2; shift 2 ;;
    --wrist) WRIST=1; shift ;;
    -h|--help) sed -n 2,18p "$0"; exit 0 ;;
    *) echo "so101_lerobot.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done

VENV=${VENV:-.venv}
PY="$VENV/bin/python"
for tool in python geoprop-fk lerobot-train; do
  if [[ ! -x "$VENV/bin/$tool" ]]; then
    echo "so101_lerobot.sh: $VENV/bin/$tool not found; set VENV to the venv with lerobot and the plugin" >&2
    exit 1
  fi
done
if [[ -e "$OUT" ]]; then
  echo "so101_lerobot.sh: $OUT exists; remove it or pass another --out" >&2
  exit 1
fi
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1
export HF_LEROBOT_HOME=${HF_LEROBOT_HOME:-$OUT/hf/lerobot} HF_HOME=${HF_HOME:-$OUT/hf/home}
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
REPO_ID=local/so101_press_button
CROP=$((SIZE - SIZE / 8))
CKPT="$OUT/train/checkpoints/last/pretrained_model"
EVAL_ARGS=(--task "$TASK" --episodes "$EPISODES" --envs "$ENVS" --quiet)
if [[ -n "$MAX_STEPS" ]]; then EVAL_ARGS+=(--max-steps "$MAX_STEPS"); fi
TIMES="$OUT/times.tsv"
: >"$TIMES"

# run NAME CMD...: runs CMD, logs it to $OUT/NAME.log, appends NAME, seconds, load, command to times.tsv
run() {
  local name=$1
  shift
  local load start end
  load=$(uptime | sed 's/.*load average: //')
  echo "[$name] $*"
  start=$(date +%s.%N)
  "$@" >"$OUT/$name.log" 2>&1 || { echo "[$name] failed; see $OUT/$name.log" >&2; tail -20 "$OUT/$name.log" >&2; exit 1; }
  end=$(date +%s.%N)
  printf '%s\t%s\t%s\t%s\n' "$name" "$(awk "BEGIN {print $end - $start}")" "$load" "$*" >>"$TIMES"
}

COLLECT_ARGS=()
CAMERA_ARGS=(--policy.camera=front)
if [[ -n "$WRIST" ]]; then
  COLLECT_ARGS=(--wrist-camera)
  CAMERA_ARGS=("--policy.cameras=[front, wrist]")
fi
run collect "$VENV/bin/geoprop-fk" collect --robot so101 --task "$TASK" --n "$DEMOS" --size "$SIZE" \
  --format lerobot --out "$OUT/demos" --quiet "${COLLECT_ARGS[@]}"

VIDEO_BACKEND=$("$PY" -c 'from geoprop_fk.data.lerobot_format import video_backend; print(video_backend())')
run train "$VENV/bin/lerobot-train" --policy.type=geoprop_diffusion --policy.robot=so101 "${CAMERA_ARGS[@]}" \
  "--policy.crop_shape=[$CROP, $CROP]" "--policy.down_dims=[64, 128, 256]" --policy.horizon=16 \
  --policy.n_action_steps=8 --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 \
  --policy.optimizer_lr=1e-3 --policy.scheduler_warmup_steps=50 --policy.device=cpu --policy.push_to_hub=false \
  --dataset.repo_id="$REPO_ID" --dataset.root="$OUT/demos" --dataset.video_backend="$VIDEO_BACKEND" \
  --steps="$STEPS" --batch_size="$BATCH" --num_workers=1 --save_freq="$STEPS" --log_freq=50 --eval_freq=0 \
  --seed=0 --wandb.enable=false --output_dir="$OUT/train"

# The reference: the trained checkpoint's config and processors, fresh weights (LeRobot's make_policy).
run untrained "$PY" - "$CKPT" "$OUT/untrained" "$REPO_ID" "$OUT/demos" <<'EOF'
import shutil
import sys

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy

import lerobot_policy_geoprop  # noqa: F401  registers geoprop_diffusion

checkpoint, out, repo_id, root = sys.argv[1:5]
shutil.copytree(checkpoint, out)  # processors (normalisation stats) as trained
config = PreTrainedConfig.from_pretrained(checkpoint)
torch.manual_seed(0)
make_policy(config, ds_meta=LeRobotDatasetMetadata(repo_id, root=root)).save_pretrained(out)
print(f"untrained policy in {out}")
EOF

run eval_trained "$VENV/bin/geoprop-fk" evaluate --policy "$CKPT" "${EVAL_ARGS[@]}" --out "$OUT/eval_trained.json"
run eval_untrained "$VENV/bin/geoprop-fk" evaluate --policy "$OUT/untrained" "${EVAL_ARGS[@]}" \
  --out "$OUT/eval_untrained.json"

"$PY" - "$OUT" <<'EOF'
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
steps = {}
for line in (out / "times.tsv").read_text().splitlines():
    name, seconds, load, command = line.split("\t")
    steps[name] = {"wall_s": round(float(seconds), 1), "load_before": load, "command": command}
summary = {"steps": steps, "total_wall_s": round(sum(s["wall_s"] for s in steps.values()), 1)}
for name in ("trained", "untrained"):
    result = json.loads((out / f"eval_{name}.json").read_text())
    summary[name] = {key: result[key] for key in ("successes", "n_episodes", "success_rate", "wilson_95", "summary")}
    summary[name]["seeds"] = [e["seed"] for e in result["episodes"]]
(out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
for name, step in steps.items():
    print(f"{name:>15}: {step['wall_s']:7.1f} s  (load before: {step['load_before']})")
print(f"{'trained':>15}: {summary['trained']['summary']}")
print(f"{'untrained':>15}: {summary['untrained']['summary']}")
print(f"summary: {out / 'summary.json'}")
EOF
