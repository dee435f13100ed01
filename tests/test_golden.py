"""Golden hashes: the metrics and final tables of a fixed set of runs, bit for bit.

Each case's SHA-256 over its metrics and final tables (names, dtypes, shapes and bytes) was
recorded once; any change of the engine that alters one bit of one run fails here. The set
covers the four learners, float64 and float32, capped and unbounded episodes, 2observe's
feature, danger, fallback, network, optimizer and feedback variants, a grid, a run split
over two worker processes (which must give the one-process hash) and a run killed with
SIGKILL and resumed from its checkpoint (which must give the uninterrupted run's hash).
This file is not edited when the code changes: a hash that changes is a bug or a decision
to change the science, and then it is a new test.

The bits depend on the instruction-set level XLA:CPU compiles for (docs/reproducibility.md):
GOLDEN holds the hashes as recorded on AVX-512, AT_LEVEL the hashes another level gives
where they differ, each recorded with scripts/golden_hashes.py. A level with no record
(another architecture) skips these tests and says so.
"""

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from twoobserve_jax.api import run_experiment
from twoobserve_jax.primitives.backend import instruction_set

SEEDS, EPISODES = 3, 40

# name -> (map, learner, params, max_steps, dtype, grid)
CASES = {
    "il": ("tunnel_to_goal", "il", {}, None, "float64", None),
    "js": ("tunnel_to_goal", "js", {}, None, "float64", None),
    "mmdp": ("tunnel_to_goal", "mmdp", {}, None, "float64", None),
    "2observe": ("isr", "2observe", {}, None, "float64", None),
    "il float32": ("tunnel_to_goal", "il", {}, None, "float32", None),
    "mmdp float32": ("two_robot", "mmdp", {}, None, "float32", None),
    "2observe float32": ("isr", "2observe", {}, None, "float32", None),
    "il capped": ("two_robot", "il", {}, 300, "float64", None),
    "2observe capped": ("two_robot", "2observe", {}, 300, "float64", None),
    "2observe onehot": ("isr", "2observe", {"features": "onehot"}, None, "float64", None),
    "2observe imminent": ("isr", "2observe", {"danger": "imminent"}, 2_000, "float64", None),
    "2observe keep": ("isr", "2observe", {"fallback": "keep"}, None, "float64", None),
    "2observe network": ("isr", "2observe", {"gla_network": "4-1"}, None, "float64", None),
    "2observe adam": ("isr", "2observe", {"gla_optimizer": "adam"}, None, "float64", None),
    "2observe return": ("tunnel_to_goal", "2observe", {"gla_feedback": "return"}, 1_000,
                        "float32", None),
    "il grid": ("isr", "il", {"epsilon": 0.2}, None, "float64", {"alpha": [0.05, 0.2]}),
}

GOLDEN = {
    'il': '64888957e6b83a9f6dda2f5cf5f7057cd6e80d0741747a8e26434f033e599b99',
    'js': '03966bd922c92463020b8df79bac2a7230f921b1879e93019176599dc54ec94d',
    'mmdp': '44dd5816f0876f4202038ca60cc59f2f1b2c1f5592af634a5a7a1e0e32b52d90',
    '2observe': 'aa9d50aa2b22e3f1cf79f9ea5ebf091be137e4edc0fb06551431db1f7ef1c402',
    'il float32': 'd056f1982f3f131dec7c68f50185faa02cb78be4a7caded6f9ec2576dec872db',
    'mmdp float32': 'ae7270c4a185f2bc10e68ebb76f83dc4444514f3101af4ca3554e6340eda3a7d',
    '2observe float32': '782dd321a92e71865d77f2bec49ebe82fdd430b5062a3569ce0ce01619e26ba1',
    'il capped': '54dde3cd4bd875d5a25a3d4a5d17afe62f9d0a4a7595e61199b0f85bcb6d3078',
    '2observe capped': '688412b23ce29aac9b10353a039f2a6dd70139f70ae80b1060d35859ebdafe6d',
    '2observe onehot': '3ee725d1ee08dc20a72e43bcb1068ec6279c741607a3a3643bb1c6c49e0ef742',
    '2observe imminent': 'c42a9f6117c137b09c4cafc6f34a0f738b2513bd7c7e613f179226af3d60a5e0',
    '2observe keep': 'f1bf467160022380008b249589cf3a700eff69295fc7a8cb883e0b1c7b02cf56',
    '2observe network': 'e185bec8cbd341cf62794c51a3ed895e966ce68ace25bc4c79ecd0dc7cb8d88e',
    '2observe adam': '70128a362db1d0b31b76538b5e1b2ef8f71040208eb001f16153500016169cec',
    '2observe return': '42717604c30806ec61661bf7ac51b4283751872af507c6d5cfb89689634d6b49',
    'il grid': 'fd237d461e6a64fc840f1d1c6c01bf035117b59972462042cd4c55ce9e362d92',
}

# Where another level's hashes differ from GOLDEN's (recorded with scripts/golden_hashes.py).
# Without FMA (SSE4_2, AVX) XLA:CPU rounds every multiply and add apart: nearly every case
# differs. With FMA, a sum of two products may fuse either product, and which one depends on
# the vector width: AVX2 differs from AVX-512 in none of these cases (one in
# tests/test_golden_n_agents.py).
NO_FMA = {
    'il': '7dad6bb70a62d4784344a7eecbd223d57de4b2518f68657729d6ae03fa7ff485',
    'js': 'e45e9c5358669013c8f72bbb6968b7e083c756dc473ea69f418c76a230d1317c',
    'mmdp': 'c8de4405217f7fabc24747eebe3cbe8f3a7d322aaa54c52c5ff5a9af775df243',
    '2observe': '8fb737e5c55b1d3e892378a2ebd8d4041050551d46da6c54e3d50f3a411d6dec',
    'il float32': '1fbe79b471ba9650cc5057412a18f2adf00d9d4d5810231b7e66c1cf31617496',
    'mmdp float32': 'acf33d29bc023aadd03b59a20808f95587ddb8315d0a159fb7cc8d1e489e70df',
    '2observe float32': '02a8f54e6ce9e11291b927725cd6849a6e863fff918bc892ff3ae3ef8a28567a',
    'il capped': 'bcda3d69ec2657d6abb4cc0428e19ca535f19a1e02e895a05265f8b39412cce6',
    '2observe capped': 'b94d03a70ea67e58e0439a87687d6d82112e9ef456bda45c61f19b8f35bab047',
    '2observe onehot': '2af1729c158d5198547416d6c9aac4d072b04445c9e2552986f9ec5cafb89be0',
    '2observe imminent': 'f3fb2236e11149bb5fb2de66e062dd97b95b16d9c2f55846d7ce9b3c893cc99f',
    '2observe keep': 'ca11fd4d8a00bd8a4fd9ba123c21327f75c2ec51885b75716f44d42f3640e5e7',
    '2observe network': 'e7f6fefdc24c8d8bd13821833dda773ed9b5e6d0ab7256ddc31af82b69d90b4a',
    '2observe adam': '066d48885456164a2096e7f1e3e1335027b00aaae64ec8d41779123857dd275e',
    '2observe return': '81b95890bc43cde7ee8717297aefc23594d342df57551e37754984f66fa94a39',
    'il grid': 'c30405198c4803b3244c0f74ecaca1eb60bda9ca3189b28963759c45b7526372',
    'killed and resumed': '3bd7be0b8d2b34960a6ebfe14d202c2e5aa485de3524aba1f99afc2ad46021d2',
}
AT_LEVEL = {"AVX512": {}, "AVX2": {}, "AVX": NO_FMA, "SSE4_2": NO_FMA}
LEVEL = instruction_set()


def expected(name: str, golden: dict = GOLDEN, at_level: dict = AT_LEVEL) -> str:
    """The recorded hash of case ``name`` at this process's level; skips where none is."""
    if LEVEL not in at_level:
        pytest.skip(f"no golden hashes are recorded for instruction set {LEVEL}: the bits "
                    f"there are unchecked (docs/reproducibility.md)")
    return at_level[LEVEL].get(name, golden[name])


# A run long enough to be killed after its first checkpoint (about 2 s of stepping).
KILLED = ["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "4", "--episodes",
          "200000", "--set", "epsilon=0.2", "--workers", "1", "--save-tables", "--quiet",
          "--no-cache"]
GOLDEN_KILLED = '3b6917c084bda291f63403d820667042d03601c89d85efdb58be224723035082'


def digest(metrics: dict, tables: dict | None) -> str:
    """SHA-256 over every array's group, name, dtype, shape and bytes, in sorted order."""
    sha = hashlib.sha256()
    for group, arrays in (("metrics", metrics), ("tables", tables or {})):
        for name in sorted(arrays):
            value = np.ascontiguousarray(arrays[name])
            sha.update(f"{group}/{name}/{value.dtype.str}/{value.shape}|".encode())
            sha.update(value.tobytes())
    return sha.hexdigest()


def run_case(name: str, workers: int = 1) -> str:
    map_name, learner, params, max_steps, dtype, grid = CASES[name]
    result = run_experiment(map_name, learner, seeds=SEEDS, episodes=EPISODES, params=params,
                            grid=grid, max_steps=max_steps, dtype=dtype, save_tables=True,
                            workers=workers)
    return digest(result.metrics, result.learned)


@pytest.mark.parametrize("name", list(CASES))
def test_golden_hash(name):
    assert run_case(name) == expected(name)


def test_two_workers_give_the_golden_hash():
    assert run_case("il grid", workers=2) == expected("il grid")
    assert run_case("2observe", workers=2) == expected("2observe")


def saved_digest(directory: Path) -> str:
    """The digest of a result directory's saved metrics and tables."""
    with np.load(directory / "metrics.npz") as data:
        metrics = {k: data[k] for k in data.files}
    with np.load(directory / "tables.npz") as data:
        tables = {k: data[k] for k in data.files}
    return digest(metrics, tables)


def test_killed_and_resumed_run_gives_the_golden_hash(tmp_path):
    out, checkpoint = tmp_path / "run", tmp_path / "run.checkpoint"
    command = [sys.executable, "-m", "twoobserve_jax", *KILLED]
    proc = subprocess.Popen([*command, "--checkpoint-every", "0.2", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 300
    while not list(checkpoint.rglob("program_0.npz")) and proc.poll() is None \
            and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists(), "the run finished before it was killed"
    resumed = subprocess.run([*command, "--resume", str(checkpoint), "--out", str(out)],
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert saved_digest(out) == expected("killed and resumed",
                                         {"killed and resumed": GOLDEN_KILLED})
    config = json.loads((out / "config.json").read_text())
    assert config["episodes"] == 200_000 and not checkpoint.exists()
