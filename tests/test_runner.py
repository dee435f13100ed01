"""The batched runner and the `run` command: determinism, seed independence, grid order,
result files, bad input, learning, lane independence."""

import json
import subprocess
import sys

import numpy as np
import pytest

from helpers import small_program, td
from twoobserve_jax import load_map
from twoobserve_jax.api import run_experiment
from twoobserve_jax.cli import main
from twoobserve_jax.results import load_result
from twoobserve_jax.runner import METRIC_NAMES, bucket_for, bucket_sizes

E = 1  # action East


def metrics_equal(a, b):
    return all(np.array_equal(a[k], b[k]) for k in a)


def test_same_command_gives_identical_metrics_and_seeds_are_independent():
    kwargs = dict(episodes=60, max_steps=5_000)
    ten = run_experiment("tunnel_to_goal", "2observe", seeds=10, **kwargs)
    again = run_experiment("tunnel_to_goal", "2observe", seeds=10, **kwargs)
    assert metrics_equal(ten.metrics, again.metrics)
    alone = run_experiment("tunnel_to_goal", "2observe", seeds=[3], **kwargs)
    grid = run_experiment("tunnel_to_goal", "2observe", seeds=[1, 3], grid={"alpha": [0.05, 0.2]},
                          **kwargs)
    for name in ten.metrics:
        assert np.array_equal(alone.metrics[name][0, 0], ten.metrics[name][0, 3]), name
        assert np.array_equal(grid.metrics[name][0, 1], ten.metrics[name][0, 3]), name
    # The other grid point really is different.
    assert not np.array_equal(grid.metrics["steps"][1, 1], ten.metrics["steps"][0, 3])


def test_grid_order_and_config(tmp_path):
    out = tmp_path / "run"
    code = main(["run", "--map", "isr", "--learner", "2observe", "--seeds", "2", "--episodes", "20",
                 "--grid", "epsilon=0.05,0.2", "--grid", "danger=possible,imminent",
                 "--set", "lam=0.02", "--quiet", "--no-cache", "--out", str(out)])
    assert code == 0
    metrics, config = load_result(out)
    for name in METRIC_NAMES:
        assert metrics[name].shape == (4, 2, 20), name
    assert metrics["returns"].shape == (4, 2, 20, 2)
    points = [(p["epsilon"], p["danger"]) for p in config["points"]]
    assert points == [(0.05, "possible"), (0.05, "imminent"), (0.2, "possible"), (0.2, "imminent")]
    assert all(p["lam"] == 0.02 and p["alpha"] == 0.05 for p in config["points"])
    for key in ["seeds", "episodes", "wall_seconds", "compile_seconds", "useful_steps",
                "executed_lane_steps", "utilisation", "versions", "max_steps", "grid"]:
        assert key in config, key
    assert config["map"]["name"] == "isr" and config["map"]["text"] == load_map("isr").text
    assert {"twoobserve_jax", "jax", "python"} <= set(config["versions"])
    assert config["useful_steps"] == int(metrics["steps"].sum())
    assert 0 < config["utilisation"] <= 1
    assert config["seeds"] == [0, 1] and config["episodes"] == 20
    # Each grid point equals the same point run on its own.
    single = run_experiment("isr", "2observe", seeds=2, episodes=20,
                            params={"epsilon": 0.2, "danger": "imminent", "lam": 0.02})
    assert np.array_equal(single.metrics["steps"][0], metrics["steps"][3])


@pytest.mark.parametrize("args, message", [
    (["--learner", "nope"], "invalid choice"),
    (["--set", "epsilon=1.5"], "epsilon"),
    (["--set", "epsilon=-0.1"], "epsilon"),
    (["--set", "alpha=0"], "alpha"),
    (["--set", "lam=-1"], "lam"),
    (["--set", "gamma=2"], "gamma"),
    (["--set", "bogus=1"], "unknown hyperparameter 'bogus'"),
    (["--set", "danger=sometimes"], "danger"),
    (["--grid", "alpha="], "empty"),
    (["--grid", "alpha=0.1,x"], "alpha"),
    (["--seeds", "0"], "seeds"),
    (["--episodes", "0"], "episodes"),
    (["--max-steps", "0"], "max_steps"),
    (["--map", "missing_map"], "no map"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    # A later --map or --learner overrides the default ones (argparse keeps the last).
    argv = ["run", "--map", "tunnel_to_goal", "--learner", "il", *args, "--quiet", "--no-cache",
            "--out", str(out)]
    if args[0] == "--learner":  # argparse's own choice check
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
    else:
        assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_malformed_map_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("+---+---+\n| 1   a |\n+---+\n")
    assert main(["show", str(bad)]) == 2
    assert "bad.txt:3:" in capsys.readouterr().err
    assert main(["run", "--map", str(bad), "--learner", "il", "--out", str(tmp_path / "o")]) == 2


def test_existing_output_is_refused_unless_forced(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    argv = ["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "1", "--episodes", "2",
            "--quiet", "--no-cache", "--out", str(out)]
    assert main(argv) == 2 and "not empty" in capsys.readouterr().err
    assert (out / "keep.txt").exists()
    assert main(argv + ["--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metrics.npz"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary left behind


def test_cli_entry_point_runs_as_module(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "twoobserve_jax", "run", "--map", "isr",
                           "--learner", "il", "--set", "epsilon=7", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "epsilon" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "twoobserve_jax", "maps", "--json"],
                          capture_output=True, text=True)
    rows = json.loads(proc.stdout)
    # The paper's maps first (every map's figures: tests/test_maps.py)
    assert [(r["name"], r["free_cells"], r["joint_optimum"], r["shortest_paths"])
            for r in rows][:3] == [("tunnel_to_goal", 25, 11, [10, 10]),
                                   ("two_robot", 36, 10, [10, 10]), ("isr", 43, 6, [4, 4])]
    assert all(r["agents"] == 2 for r in rows)


def test_short_training_run_learns():
    # A cap keeps a rare trapped seed from making this test slow; it does not change learning.
    il = run_experiment("tunnel_to_goal", "il", seeds=4, episodes=1000, max_steps=20_000)
    two = run_experiment("tunnel_to_goal", "2observe", seeds=4, episodes=1000, max_steps=20_000)
    for result in (il, two):
        steps = result.metrics["steps"][0]
        assert steps[:, -200:].mean() < 0.25 * steps[:, :200].mean()
    assert two.metrics["collisions"][0][:, -200:].mean() < il.metrics["collisions"][0][:, -200:].mean()
    assert two.metrics["coordinations"][0][:, -200:].mean() > 0
    assert il.metrics["coordinations"].sum() == 0


def test_capped_lanes_do_not_change_other_lanes():
    kwargs = dict(seeds=2, episodes=40, max_steps=150)
    both = run_experiment("tunnel_to_goal", "il", grid={"epsilon": [0.1, 1.0]}, **kwargs)
    assert both.metrics["truncated"][1].mean() > 0.5  # the random walkers hit the cap
    alone = run_experiment("tunnel_to_goal", "il", params={"epsilon": 0.1}, **kwargs)
    assert metrics_equal({k: v[0] for k, v in both.metrics.items()},
                         {k: v[0] for k, v in alone.metrics.items()})
    assert (both.metrics["steps"] <= 150).all()


def test_truncated_step_bootstraps():
    grid = load_map("tunnel_to_goal")
    s, nxt = grid.cell_number((0, 0)), grid.cell_number((0, 1))
    q = np.zeros((2, 25, 4), np.float32)
    q[0, s] = [0.0, 5.0, 0.0, 0.0]       # agent 1 greedily moves E
    q[0, nxt] = [1.0, 2.0, 3.0, 4.0]
    result = run_experiment(grid, "il", seeds=1, episodes=1, max_steps=1, save_tables=True,
                            params={"epsilon": 0.0}, init_state={"q": q}, dtype="float32")
    assert result.metrics["truncated"][0, 0, 0] == 1 and result.metrics["steps"][0, 0, 0] == 1
    final = result.final_state["q"][0, 0]
    assert final[0, s, E] == td(5.0, 0, 4.0, terminal=False)


def test_buckets_shrink_and_cover():
    sizes = bucket_sizes(1000)
    assert sizes[0] == 1000 and sizes[-1] == 1 and list(sizes) == sorted(sizes, reverse=True)
    assert len(set(sizes)) == len(sizes)
    for live in [1, 2, 4, 5, 15, 16, 17, 300, 999, 1000]:
        assert sizes[bucket_for(live, sizes)] >= live
    assert sizes[bucket_for(1, sizes)] == 1  # a last trapped lane runs alone
    assert sizes[-2:] == (4, 1)  # a sweep's few capped lanes get a bucket of their own
    assert bucket_sizes(10) == (10, 1)  # a paper program's tail is one lane
    assert bucket_sizes(1) == (1,)


def test_chunk_plans_cover_the_live_lanes_and_shrink():
    from twoobserve_jax.runner import chunk_sizes, plan_chunks

    # The CPU: serial chunks only; their width at most the run's lanes (a paper program's ten).
    assert chunk_sizes(1000) == (32,) and chunk_sizes(32) == (32,)
    assert chunk_sizes(10) == (10,) and chunk_sizes(1) == (1,)
    # Elsewhere: wide chunks, and single lanes for the last few.
    assert chunk_sizes(1000, "gpu") == (256, 1) and chunk_sizes(256, "gpu") == (256, 1)
    assert chunk_sizes(40, "gpu") == (1,) and chunk_sizes(10, "gpu") == (1,)
    for platform in ("cpu", "gpu"):
        for n in (1000, 300, 40):
            sizes, previous = chunk_sizes(n, platform), n + 256
            for live in range(n, -1, -1):
                plan = plan_chunks(live, sizes)
                assert sum(plan) >= live and set(plan) <= set(sizes)
                assert list(plan) == sorted(plan, reverse=True)
                if plan:  # no chunk is all padding
                    assert sum(plan) - plan[-1] < live
                assert sum(plan) <= previous  # plans only shrink as lanes finish
                previous = sum(plan)
    assert plan_chunks(500, chunk_sizes(1000)) == (32,) * 16  # the last one padded
    assert plan_chunks(1, chunk_sizes(1000)) == (32,)  # a finished lane costs nothing there
    gpu = chunk_sizes(1000, "gpu")
    assert plan_chunks(1, gpu) == (1,)  # a last trapped lane runs alone
    assert plan_chunks(500, gpu) == (256, 256)
    assert plan_chunks(300, gpu) == (256,) + (1,) * 44
    assert plan_chunks(200, gpu) == (256,)  # over half a chunk: padded
    assert plan_chunks(128, gpu) == (1,) * 128
    assert plan_chunks(0, gpu) == ()


# Menus whose wide chunk 40 lanes fill (a GPU's is 256), padded as lanes finish, beside
# serial chunks of one lane and of four (which run 16 blocks a call beside a wide chunk
# called once a block); and the CPU's serial chunks only (40 lanes in two of 32).
@pytest.mark.parametrize("menu,first", [((16, 1), (16, 16) + (1,) * 8),
                                        ((16, 4), (16, 16, 4, 4)), (None, (32, 32))])
def test_lanes_dealt_into_chunks_give_each_lane_its_own_run(menu, first, monkeypatch):
    from twoobserve_jax import runner

    deals = []
    deal = runner._Chunks._deal
    monkeypatch.setattr(runner._Chunks, "_deal",
                        lambda self, layout: (deals.append(layout), deal(self, layout))[1])
    if menu is not None:
        monkeypatch.setattr(runner, "CHUNK_SIZES", {"cpu": menu})
    epsilons = [0.05, 0.4]
    kwargs = dict(episodes=60, max_steps=2_000, save_tables=True)
    many = run_experiment("tunnel_to_goal", "il", seeds=20, grid={"epsilon": epsilons},
                          **kwargs)
    # dealt anew as they finish
    assert deals[0] == first and len(deals) >= 2, deals
    if menu is not None:
        assert len(deals) >= 3 and 16 not in deals[-1], deals
    for point, seed in [(0, 0), (0, 13), (1, 19)]:
        alone = run_experiment("tunnel_to_goal", "il", seeds=[seed],
                               params={"epsilon": epsilons[point]}, **kwargs)
        for name in alone.metrics:
            assert np.array_equal(alone.metrics[name][0, 0], many.metrics[name][point, seed])
        for field, value in alone.final_state.items():
            assert np.asarray(value[0, 0]).tobytes() == \
                np.asarray(many.final_state[field][point, seed]).tobytes(), field


def test_workers_split_the_buckets_they_compile_ahead():
    from twoobserve_jax.runner import next_to_compile

    n_buckets = len(bucket_sizes(1000))
    for count in (1, 2, 3):
        owned = {}
        for index in range(count):
            bucket = 0
            while (bucket := next_to_compile(bucket, n_buckets, (index, count))) != -1:
                owned.setdefault(bucket, []).append(index)
        # every bucket after the first (which each process needs at once) has one owner
        assert sorted(owned) == list(range(1, n_buckets))
        assert all(len(v) == 1 for v in owned.values())
    assert next_to_compile(n_buckets - 1, n_buckets) == -1


# Kernels per step of a 16-lane chunk on the thunk runtime (its scatters kept; by default it
# runs as one kernel, below), as compiled now (jax 0.10.2, XLA:CPU; the same at 64 lanes); the
# speed issue's targets are 8 (il, js, mmdp) and 16 (2observe). A change that adds kernels to
# the step fails here, whatever the machine's noise. 2observe's count rose from 52 to 58 when each step began choosing the next
# step's actions (the choice carried, not fused into its consumers): 1.7-2x faster at every
# batch size measured, so the count is not the only cost.
STEP_KERNELS = {"il": 19, "js": 19, "mmdp": 19, "2observe": 58}


# The paper's smallest map and the suite's largest (133 cells, 17,689 joint states): the
# step's kernels do not depend on the map's size.
@pytest.mark.parametrize("map_name", ["tunnel_to_goal", "cmu"])
@pytest.mark.parametrize("name", sorted(STEP_KERNELS))
def test_step_kernel_count_does_not_grow(name, map_name, monkeypatch):
    import jax

    from twoobserve_jax import writes
    from twoobserve_jax.runner import step_kernels

    monkeypatch.setattr(writes, "SEQUENTIAL_MAX_LANES", 0)  # the 16-lane chunk's thunk runtime
    with jax.enable_x64(True):
        kernels = step_kernels(small_program(name, map_name, 16, chunks=(16, 1)))
    assert kernels.get("fusion", 0) > 0
    assert sum(kernels.values()) <= STEP_KERNELS[name], kernels


@pytest.mark.parametrize("name", sorted(STEP_KERNELS))
def test_small_buckets_run_their_block_as_one_kernel(name):
    import jax

    from twoobserve_jax import backend, writes
    from twoobserve_jax.runner import block_in_one_kernel, step_kernels

    if not backend.small_loops_enabled():
        pytest.skip("XLA_FLAGS set by the user: small loops stay on the thunk runtime")
    with jax.enable_x64(True):
        program = small_program(name, "tunnel_to_goal", 300,
                                chunks=(256, writes.SEQUENTIAL_MAX_LANES, 1))
        assert not block_in_one_kernel(program, 0)
        for bucket in (1, 2):  # 16 lanes, one block a call; one lane, several
            assert block_in_one_kernel(program, bucket), program.sizes[bucket]
            assert step_kernels(program, bucket) == {}
        # the CPU's default: serial chunks of 32 lanes, one after another in one kernel
        program = small_program(name, "tunnel_to_goal", 300)
        assert program.sizes == (32,) and block_in_one_kernel(program, 0)
        assert step_kernels(program, 0) == {}


@pytest.mark.parametrize("name,params", [("il", {}), ("js", {}), ("mmdp", {}),
                                         ("2observe", {}), ("2observe", {"danger": "imminent"})])
def test_one_kernel_blocks_give_the_thunk_runtimes_results_bit_for_bit(name, params, monkeypatch):
    from twoobserve_jax import writes

    # (a run where a fused multiply-add once made mmdp's table one ulp off)
    kwargs = dict(seeds=4, episodes=150, max_steps=3_000, params=params, save_tables=True)
    one_kernel = run_experiment("tunnel_to_goal", name, **kwargs)
    monkeypatch.setattr(writes, "SEQUENTIAL_MAX_LANES", 0)  # scatters: the thunk runtime
    scattered = run_experiment("tunnel_to_goal", name, **kwargs)
    assert metrics_equal(one_kernel.metrics, scattered.metrics)
    for field, value in scattered.final_state.items():
        # bit for bit, the sign of zero included
        assert np.asarray(one_kernel.final_state[field]).tobytes() == \
            np.asarray(value).tobytes(), field


@pytest.mark.parametrize("params", [{}, {"gla_feedback": "return_baseline"},
                                    {"gla_network": "4-1", "gla_optimizer": "adam"}])
def test_a_single_lanes_branches_give_the_batched_results_bit_for_bit(params, monkeypatch):
    import jax

    from twoobserve_jax import runner

    # A single lane's chunk skips the GLA and the coordination where they are not needed
    # (twoobserve.only_where); a batch computes them and masks them. Here the lanes start
    # in chunks of four, then finish alone; by default each runs alone throughout (a
    # serial chunk's lanes run one after another).
    kwargs = dict(seeds=8, episodes=120, max_steps=3_000, params=params, save_tables=True)
    alone = run_experiment("two_robot", "2observe", **kwargs)
    monkeypatch.setattr(runner, "CHUNK_SIZES", {"cpu": (4, 1)})
    batched = run_experiment("two_robot", "2observe", **kwargs)
    assert metrics_equal(alone.metrics, batched.metrics)
    assert alone.metrics["coordinations"].sum() > 0
    for field, value in batched.final_state.items():
        for mine, theirs in zip(jax.tree.leaves(alone.final_state[field]),
                                jax.tree.leaves(value)):
            assert np.asarray(mine).tobytes() == np.asarray(theirs).tobytes(), field


def test_a_serial_chunks_blocks_a_call_leave_its_results_alone(monkeypatch):
    from twoobserve_jax import runner

    # A lane of large tables runs more blocks a call (here forced on a small map: 128).
    kwargs = dict(seeds=5, episodes=80, max_steps=3_000, save_tables=True)
    default = run_experiment("tunnel_to_goal", "mmdp", **kwargs)
    monkeypatch.setattr(runner, "SERIAL_BYTES_PER_BLOCK", 1)
    assert runner.serial_blocks_per_call(1000) == runner.SERIAL_MAX_BLOCKS == 128
    longer = run_experiment("tunnel_to_goal", "mmdp", **kwargs)
    # rounds of 128 blocks; each lane still stops at the block that ends its last episode
    assert longer.programs[0].blocks % 128 == 0
    assert longer.programs[0].blocks > default.programs[0].blocks
    assert longer.programs[0].executed_lane_steps == default.programs[0].executed_lane_steps
    assert metrics_equal(default.metrics, longer.metrics)
    for field, value in default.final_state.items():
        assert np.asarray(longer.final_state[field]).tobytes() == np.asarray(value).tobytes()
