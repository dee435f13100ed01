#!/bin/bash
# The GPU measurements in one call, on a machine with an NVIDIA GPU (docs/speed.md, "On a
# GPU"): il and 2observe at 1e3, 1e4, 1e5 and 1e6 lanes (useful steps a second, compile, the
# device's peak memory) and the paper grid's wall time, into results/benchmark_gpu.json.
#
#   bash scripts/gpu_check.sh [PYTHON]
#
# PYTHON (default python3) is used as it is if its JAX sees a GPU; otherwise the package and
# its `cuda` extra (jax[cuda12], pinned in pyproject.toml) are installed into .gpu-venv first,
# which needs the package index.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-python3}
sees_gpu() { "$1" -c "import jax, sys; sys.exit(jax.default_backend() != 'gpu')" 2>/dev/null; }
if ! sees_gpu "$python"; then
  python3 -m venv .gpu-venv
  .gpu-venv/bin/pip install -q -e ".[cuda,benchmark]"
  python=.gpu-venv/bin/python
  sees_gpu "$python" || { echo "gpu_check.sh: JAX sees no GPU here" >&2; exit 1; }
fi
"$python" -c "import twoobserve_jax" 2>/dev/null || "$python" -m pip install -q -e .
"$python" scripts/benchmark.py --parts gpu --json results/benchmark_gpu.json
