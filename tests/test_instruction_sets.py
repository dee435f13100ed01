"""Across instruction-set levels the bits differ and the science does not
(docs/reproducibility.md): a few configurations run at this machine's level and at one
without FMA (``--xla_cpu_max_isa=AVX``), and their per-seed means of the last episodes agree
within their spread. Golden cases run at emulated levels give the hashes recorded for those
levels. Also: how a level is read from the CPU's flags and ``XLA_FLAGS``."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from twoobserve_jax.primitives.backend import X86_LEVELS, cpu_level, instruction_set

TESTS = os.path.dirname(os.path.abspath(__file__))
# Golden cases run again at an emulated level: il and 2observe without FMA, on two and three
# agents; and AVX2's one case that differs from AVX-512. (`scripts/golden_hashes.py --levels
# AVX,AVX2` runs every case at both.)
GOLDEN_AT = {
    "AVX": ["test_golden.py::test_golden_hash[il]", "test_golden.py::test_golden_hash[2observe]",
            "test_golden_n_agents.py::test_golden_hash[2observe 3 agents]"],
    "AVX2": ["test_golden_n_agents.py::test_golden_hash[2observe 3 agents baseline network]"],
}

SEEDS, EPISODES, TAIL = 24, 150, 50
CONFIGS = (("tunnel_to_goal", "il"), ("isr", "2observe"))

RUN = """
import hashlib, json, sys
import numpy as np
from twoobserve_jax.api import run_experiment
from twoobserve_jax.primitives.backend import instruction_set
out = {"level": instruction_set()}
for map_name, learner in json.loads(sys.argv[1]):
    result = run_experiment(map_name, learner, seeds=%d, episodes=%d, save_tables=True)
    steps = np.asarray(result.metrics["steps"]).reshape(%d, %d)
    sha = hashlib.sha256(steps.tobytes())
    for name in sorted(result.learned):
        sha.update(np.ascontiguousarray(result.learned[name]).tobytes())
    out[learner] = {"tail": steps[:, -%d:].mean(1).tolist(), "sha": sha.hexdigest()}
print(json.dumps(out))
""" % (SEEDS, EPISODES, SEEDS, EPISODES, TAIL)


def test_levels_from_cpu_flags_and_xla_flags():
    assert cpu_level({"sse4_2", "avx", "avx2", "fma"}) == "AVX2"
    assert cpu_level({"sse4_2", "avx", "avx2"}) == "AVX"  # AVX2 without FMA is not AVX2
    assert cpu_level({"sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512dq",
                      "avx512vl"}) == "AVX512"
    assert cpu_level({"sse4_2", "avx", "avx512f"}) == "AVX"
    native = instruction_set("")
    if native in X86_LEVELS:
        assert instruction_set("--xla_cpu_max_isa=avx") == min(native, "AVX",
                                                               key=X86_LEVELS.index)
        assert instruction_set("--xla_cpu_max_isa=AVX512") == native


def at_level(flags: str | None, *args: str) -> subprocess.Popen:
    """A Python process with ``XLA_FLAGS=flags`` (none: the native level) running ``args``,
    by default the RUN script over CONFIGS."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if flags:
        env["XLA_FLAGS"] = flags
    return subprocess.Popen([sys.executable, *(args or ("-c", RUN, json.dumps(CONFIGS)))],
                            env=env, stdout=subprocess.PIPE, text=True, cwd=TESTS,
                            stderr=subprocess.STDOUT if args else subprocess.PIPE)


def test_golden_cases_give_each_emulated_levels_recorded_hash():
    if instruction_set("") != "AVX512":
        pytest.skip(f"this CPU ({instruction_set('')}) cannot emulate AVX2 and AVX both")
    runs = {level: at_level(f"--xla_cpu_max_isa={level}", "-m", "pytest", "-q", "-n", "0",
                            "-p", "no:cacheprovider", *cases)
            for level, cases in GOLDEN_AT.items()}
    for level, run in runs.items():
        output, _ = run.communicate(timeout=600)
        assert run.returncode == 0, f"at {level}:\n{output[-3000:]}"
        assert f"{len(GOLDEN_AT[level])} passed" in output and "skipped" not in output, output


def test_the_metrics_agree_without_fma():
    if instruction_set("") not in ("AVX2", "AVX512"):
        pytest.skip(f"this CPU ({instruction_set('')}) cannot emulate a level without FMA "
                    f"that differs from its own")
    runs = [at_level(None), at_level("--xla_cpu_max_isa=AVX")]
    outs = []
    for run in runs:
        stdout, stderr = run.communicate(timeout=600)
        assert run.returncode == 0, stderr[-2000:]
        outs.append(json.loads(stdout.strip().splitlines()[-1]))
    native, no_fma = outs
    assert no_fma["level"] == "AVX" and native["level"] != "AVX"
    for _, learner in CONFIGS:
        a, b = np.asarray(native[learner]["tail"]), np.asarray(no_fma[learner]["tail"])
        # the learned values differ (the steps may not: a value one rounding apart seldom
        # changes a greedy choice within a short run)
        assert native[learner]["sha"] != no_fma[learner]["sha"]
        spread = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
        assert abs(a.mean() - b.mean()) <= 4 * spread, (learner, a.mean(), b.mean(), spread)
