#!/usr/bin/env bash
# The prepared GPU check: run it on a machine with one CUDA GPU (about 8 minutes on one
# H100), from the repository root, after `make setup` (with a CUDA build of torch):
#
#   bash benchmarks/device_check.sh
#
# 1. the `gpu`-marked tests;
# 2. CPU-vs-CUDA parity of the full MinkUNeXt-VINE forward and backward (float32
#    tolerances; benchmarks/gpu_parity.py);
# 3. the sparse engine's network figures on CUDA (benchmarks/bench_sparse.py
#    --network-only --device cuda: the network against its bare-products floor);
# 4. one epoch of `vinelpr train` on the simulator's tiny preset on CUDA;
# 5. a one-GPU `torchrun` (nccl) smoke run of the same training.
#
# On a machine without CUDA it prints what it skipped and exits 0. Each step's failure is
# reported and the others still run; the exit status is 1 when any step failed.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
VINELPR=${VINELPR:-.venv/bin/vinelpr}
TORCHRUN=${TORCHRUN:-.venv/bin/torchrun}

steps="gpu-marked tests; CPU-vs-CUDA parity; CUDA network timing; one tiny epoch on CUDA; torchrun (nccl) smoke run"
if ! "$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "device check: no CUDA device visible to torch; skipped: $steps"
    exit 0
fi

status=0
step() {
    local title=$1
    shift
    echo
    echo "== $title"
    local start=$SECONDS
    if "$@"; then
        echo "-- ok ($((SECONDS - start)) s)"
    else
        echo "-- FAILED ($((SECONDS - start)) s): $*"
        status=1
    fi
}

"$PY" -c "import torch; print('torch', torch.__version__, 'CUDA', torch.version.cuda, 'on', torch.cuda.get_device_name(0))"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

step "gpu-marked tests" "$PY" -m pytest -m gpu -q
step "CPU vs CUDA: full MinkUNeXt-VINE forward and backward" \
    "$PY" benchmarks/gpu_parity.py --device cuda --scans 8
step "sparse engine on CUDA: the network against its floor" \
    "$PY" benchmarks/bench_sparse.py --network-only --device cuda
step "simulate and fuse the tiny preset" \
    bash -c "'$VINELPR' simulate --preset tiny --out '$work/tiny' --workers 2 && '$VINELPR' fuse '$work/tiny' --workers 2"
train=(--config configs/minkunext_vine_demo.yaml --set "data.root=$work/tiny"
    --set "run.runs_dir=$work/runs" --set train.epochs=1 --set train.device=cuda
    --set validation.enabled=false --set train.tensorboard=false)
step "one epoch of vinelpr train on CUDA" "$VINELPR" train "${train[@]}" --set run.name=cuda
step "torchrun, one GPU (nccl)" \
    "$TORCHRUN" --standalone --nproc_per_node 1 -m vinelpr train "${train[@]}" --set run.name=ddp

echo
if [ "$status" -eq 0 ]; then echo "device check: every step passed"; else echo "device check: some steps FAILED"; fi
exit "$status"
