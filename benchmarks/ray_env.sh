#!/usr/bin/env bash
# Builds the Ray environment that hydra/launcher=ray_cluster and tests/cluster/test_ray.py use:
# its own venv, since hydra-ray-launcher pins cloudpickle, which the joblib launcher of the main
# environment refuses.
#   bash benchmarks/ray_env.sh [VENV]        # default .venv-ray (git ignores it)
#   SACPIPE_RAY_VENV=.venv-ray python -m pytest -n 0 tests/cluster/test_ray.py
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-${SACPIPE_RAY_VENV:-.venv-ray}}"

python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/pip" install --quiet torch==2.13.0      # the CPU build; on a GPU machine, a CUDA build first
"$venv/bin/pip" install --quiet -e ".[ray]" pytest
"$venv/bin/python" -c "import ray, cloudpickle, hydra_plugins.hydra_ray_launcher; print('ray', ray.__version__, 'cloudpickle', cloudpickle.__version__)"
