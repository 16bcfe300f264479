#!/usr/bin/env bash
# The CUDA paths in one run (under 10 minutes on one GPU), ending with a summary to paste into
# docs/BENCHMARKS.md:
#   1. a short default HalfCheetah run (10k random prefill steps, then training) in each mode:
#      eager, compile=true, cudagraphs=true;
#   2. stop-and-resume exactness per mode: the same run stopped before the end and resumed
#      (resume=RUN total_steps=...) against the uninterrupted one: every checkpoint tensor
#      (networks, targets, alpha, Adam, replay buffer, RNGs) and every non-timing metrics row;
#   3. the speed table against Stable-Baselines3 and SBX (benchmarks/speed.py) on the GPU.
#
#   pip install -e ".[dev,bench]"              # after a CUDA build of torch (README, GPU)
#   bash benchmarks/gpu_check.sh               # on a GPU machine
#   bash benchmarks/gpu_check.sh --cpu-smoke   # anywhere: the CPU-safe steps with tiny budgets
#
# Without a CUDA device it runs as --cpu-smoke and says so: cudagraphs=true and the GPU speed
# table are skipped, and none of its figures are GPU figures. GPU_CHECK_DIR keeps the runs
# (default: a new folder under /tmp); GPU_CHECK_MODES picks modes (e.g. "eager"); GPU_CHECK_SPEED=0
# skips the speed table.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1 WANDB_SILENT=true
export CUBLAS_WORKSPACE_CONFIG=:4096:8 # one cuBLAS workspace layout: the same kernels in both runs
PY=${PYTHON:-python}
DIR=${GPU_CHECK_DIR:-$(mktemp -d /tmp/gpu_check.XXXXXX)}
mkdir -p "$DIR"
SUMMARY="$DIR/summary.md"
START=$SECONDS

smoke=0
[[ "${1:-}" == "--cpu-smoke" ]] && smoke=1
if ! "$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    [[ $smoke == 1 ]] || echo "gpu_check: torch sees no CUDA device: running the CPU-safe parts only (--cpu-smoke)"
    smoke=1
fi

if [[ $smoke == 1 ]]; then
    device=cpu
    # HalfCheetah with 100-step episodes and small networks: every part runs, in seconds.
    total=600
    budget=(env=halfcheetah env.max_episode_steps=100 total_steps=$total prefill.episodes=1 prefill.steps=200
        buffer.batch_size=64 network.hidden_sizes=[64,64] eval.every=300 eval.episodes=1
        checkpoint.every=100 logger.every=100 threads=1)
    stop_at=300
    modes=${GPU_CHECK_MODES:-eager compile}
    speed_args=(--steps 200 --prefill 200 --repeats 1 --impls sacpipe,sb3,sbx) # compile=true ran above
else
    device=cuda
    # The defaults (10 random episodes of 1000 steps, batch 256, 2x256 networks), 3000 training steps.
    total=13000
    budget=(env=halfcheetah total_steps=$total eval.every=4000 eval.episodes=2 checkpoint.every=1000
        logger.every=500)
    stop_at=12000
    modes=${GPU_CHECK_MODES:-eager compile cudagraphs}
    speed_args=(--steps 2000 --repeats 2 --impls sacpipe,sacpipe-compile,sb3,sbx)
fi

train() { # train RUN_DIR OVERRIDES...: one run, its log kept beside it
    local run=$1
    shift
    "$PY" -m sacpipe.main "$@" device=$device progress=false "hydra.run.dir=$run" >"$run.log" 2>&1 ||
        {
            echo "gpu_check: run $run failed:"
            tail -20 "$run.log"
            exit 1
        }
}

{
    echo "### GPU check, $(date -u '+%Y-%m-%d %H:%M') UTC"
    echo
    "$PY" - <<'EOF'
import platform, torch
gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none (CPU smoke: no GPU figures)"
print(f"- device: {gpu}; torch {torch.__version__}, CUDA {torch.version.cuda}; {platform.processor() or platform.machine()}")
EOF
    echo "- budget: ${budget[*]} (device=$device)"
    echo
    echo "| mode | env steps/s (training) | updates/s | wall s | final eval return | resumed at $stop_at = uninterrupted |"
    echo "|---|---|---|---|---|---|"
} >"$SUMMARY"

# The stop falls on an evaluation step: a run's final evaluation is then one the uninterrupted run
# makes at the same step too, and every metrics row can be compared.
declare -A mode_overrides=([eager]="" [compile]="compile=true" [cudagraphs]="cudagraphs=true")
for name in $modes; do
    read -r -a extra <<<"${mode_overrides[$name]}"
    echo "gpu_check: $name: uninterrupted run, stopped run, resume ($((SECONDS - START)) s so far)"
    train "$DIR/$name-straight" "${budget[@]}" "${extra[@]}"
    train "$DIR/$name-stopped" "${budget[@]}" "${extra[@]}" total_steps=$stop_at
    "$PY" -m sacpipe.main "resume=$DIR/$name-stopped" total_steps=$total \
        device=$device progress=false >"$DIR/$name-resume.log" 2>&1 ||
        {
            echo "gpu_check: resume of $name failed:"
            tail -20 "$DIR/$name-resume.log"
            exit 1
        }
    "$PY" - "$DIR/$name-straight" "$DIR/$name-stopped" "$name" >>"$SUMMARY" <<'EOF'
import json, sys
from pathlib import Path

import torch

from sacpipe.checkpoint import checkpoints_in, read_tensors
from sacpipe.loggers import csv_texts

straight, resumed, name = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
a = read_tensors(checkpoints_in(straight / "checkpoints")[-1])
b = read_tensors(checkpoints_in(resumed / "checkpoints")[-1])
differ = []
for component in sorted(set(a) | set(b)):
    if component not in a or component not in b:
        differ.append(f"{component} missing")
        continue
    for key, x in a[component].items(True, True):
        y = b[component].get(key)
        if x.shape != y.shape:
            differ.append(f"{component}.{key} shape")
        elif not torch.equal(x, y):
            gap = (x.double() - y.double()).abs().max().item() if x.is_floating_point() else "int"
            differ.append(f"{component}.{'.'.join(key) if isinstance(key, tuple) else key} (max |diff| {gap})")
rows_a, rows_b = csv_texts(straight), csv_texts(resumed)
metrics = "metrics rows equal" if rows_a == rows_b else "metrics rows differ: " + ", ".join(
    k for k in sorted(set(rows_a) | set(rows_b)) if rows_a.get(k) != rows_b.get(k))
exact = f"bitwise, {len(a)} components; {metrics}" if not differ else f"NO: {len(differ)} tensors differ ({', '.join(differ[:4])}); {metrics}"
s = json.loads((straight / "summary.json").read_text())
print(f"| {name} | {s['env_steps_per_s']} | {s['updates_per_s']} | {s['wall_time_s']:.0f} | {s['final_eval_return']:.1f} | {exact} |")
EOF
done

{
    echo
    if [[ $smoke == 1 ]]; then
        echo "cudagraphs=true: skipped (no CUDA device). The speed table below is the CPU's, with a smoke budget."
    fi
} >>"$SUMMARY"

if [[ "${GPU_CHECK_SPEED:-1}" == 1 ]]; then
    if "$PY" -c "import stable_baselines3, sbx" 2>/dev/null; then
        echo "gpu_check: speed table ($((SECONDS - START)) s so far)"
        "$PY" benchmarks/speed.py "${speed_args[@]}" -- device=$device >"$DIR/speed.log" 2>&1 ||
            {
                echo "gpu_check: benchmarks/speed.py failed:"
                tail -20 "$DIR/speed.log"
                exit 1
            }
        {
            echo '```'
            cat "$DIR/speed.log"
            echo '```'
            "$PY" -c "import jax; print(f'SBX ran on JAX {jax.__version__}, backend {jax.default_backend()}' \
                + ('' if jax.default_backend() == 'gpu' else ' (for a GPU figure install a CUDA jaxlib: pip install \"jax[cuda12]\")'))"
        } >>"$SUMMARY"
    else
        echo "Speed table: skipped (stable-baselines3 / sbx not installed: pip install -e \".[bench]\")." >>"$SUMMARY"
    fi
fi

echo "- gpu_check took $((SECONDS - START)) s; runs and logs in $DIR" >>"$SUMMARY"
echo
cat "$SUMMARY"
