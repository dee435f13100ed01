"""The engine: chunk plans, lanes dealt into chunks, one-kernel blocks, a single lane's
branches and a serial chunk's blocks a call, each against the plain run bit for bit."""

import numpy as np
import pytest

from helpers import small_program
from kernels import block_in_one_kernel, step_kernels
from twoobserve_jax.api import run_experiment


def metrics_equal(a, b):
    return all(np.array_equal(a[k], b[k]) for k in a)


def test_chunk_plans_cover_the_live_lanes_and_shrink():
    from twoobserve_jax.engine import chunk_sizes, plan_chunks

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
    from twoobserve_jax.engine import program
    from twoobserve_jax.run import host

    deals = []
    deal = host.LaneSet._deal
    monkeypatch.setattr(host.LaneSet, "_deal",
                        lambda self, layout: (deals.append(layout), deal(self, layout))[1])
    if menu is not None:
        monkeypatch.setattr(program, "CHUNK_SIZES", {"cpu": menu})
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
        for field, value in alone.learned.items():
            assert np.asarray(value[0, 0]).tobytes() == \
                np.asarray(many.learned[field][point, seed]).tobytes(), field


# Kernels per step of a 16-lane chunk on the thunk runtime (its scatters kept; by default it
# runs as one kernel, below), as compiled now (jax 0.10.2, XLA:CPU; the same at 64 lanes); the
# speed issue's targets are 8 (il, js, mmdp) and 16 (2observe). A change that adds kernels to
# the step fails here, whatever the machine's noise. 2observe's count rose from 52 to 58 when each step began choosing the next
# step's actions (the choice carried, not fused into its consumers): 1.7-2x faster at every
# batch size measured, so the count is not the only cost. It rose to 59 with the agents' pair
# axis (n agents), one lane's step level with before in alternating runs (docs/speed.md).
STEP_KERNELS = {"il": 19, "js": 19, "mmdp": 19, "2observe": 59}


# The paper's smallest map and the suite's largest (133 cells, 17,689 joint states): the
# step's kernels do not depend on the map's size.
@pytest.mark.parametrize("map_name", ["tunnel_to_goal", "cmu"])
@pytest.mark.parametrize("name", sorted(STEP_KERNELS))
def test_step_kernel_count_does_not_grow(name, map_name, monkeypatch):
    import jax

    from twoobserve_jax.primitives import writes

    monkeypatch.setattr(writes, "SEQUENTIAL_MAX_LANES", 0)  # the 16-lane chunk's thunk runtime
    with jax.enable_x64(True):
        kernels = step_kernels(small_program(name, map_name, 16, chunks=(16, 1)), 16)
    assert kernels.get("fusion", 0) > 0
    assert sum(kernels.values()) <= STEP_KERNELS[name], kernels


@pytest.mark.parametrize("name", sorted(STEP_KERNELS))
def test_small_chunks_run_their_block_as_one_kernel(name):
    import jax

    from twoobserve_jax.primitives import backend
    from twoobserve_jax.primitives import writes

    if not backend.SMALL_LOOPS:
        pytest.skip("XLA_FLAGS set by the user: small loops stay on the thunk runtime")
    with jax.enable_x64(True):
        program = small_program(name, "tunnel_to_goal", 300,
                                chunks=(256, writes.SEQUENTIAL_MAX_LANES, 1))
        assert not block_in_one_kernel(program, 256)
        for size in (writes.SEQUENTIAL_MAX_LANES, 1):  # one block a call; one lane, several
            assert block_in_one_kernel(program, size), size
            assert step_kernels(program, size) == {}
        # the CPU's default: serial chunks of 32 lanes, one after another in one kernel
        program = small_program(name, "tunnel_to_goal", 300)
        assert program.sizes == (32,) and block_in_one_kernel(program, 32)
        assert step_kernels(program, 32) == {}


# js's table writes are il's and mmdp's (learners.qlearning): il and mmdp stand for the three.
@pytest.mark.parametrize("name,params", [("il", {}), ("mmdp", {}), ("2observe", {}),
                                         ("2observe", {"danger": "imminent"})])
def test_one_kernel_blocks_give_the_thunk_runtimes_results_bit_for_bit(name, params, monkeypatch):
    from twoobserve_jax.primitives import writes

    # (a run where a fused multiply-add once made mmdp's table one ulp off)
    kwargs = dict(seeds=4, episodes=150, max_steps=3_000, params=params, save_tables=True)
    one_kernel = run_experiment("tunnel_to_goal", name, **kwargs)
    monkeypatch.setattr(writes, "SEQUENTIAL_MAX_LANES", 0)  # scatters: the thunk runtime
    scattered = run_experiment("tunnel_to_goal", name, **kwargs)
    assert metrics_equal(one_kernel.metrics, scattered.metrics)
    for field, value in scattered.learned.items():
        # bit for bit, the sign of zero included
        assert np.asarray(one_kernel.learned[field]).tobytes() == \
            np.asarray(value).tobytes(), field


# The default feedback runs in the network case; the golden hashes run it alone throughout.
@pytest.mark.parametrize("map_name,params", [
    ("two_robot", {"gla_feedback": "return_baseline"}),
    ("two_robot", {"gla_network": "4-1", "gla_optimizer": "adam"}), ("tunnel_to_goal_3", {})])
def test_a_single_lanes_branches_give_the_batched_results_bit_for_bit(map_name, params,
                                                                      monkeypatch):
    import jax

    from twoobserve_jax.engine import program

    # A single lane's chunk skips the GLA and the coordination where they are not needed
    # (only_where; with more than two agents also swap's fallback where no agent is stuck,
    # pairs.visiting_in_order); a batch computes them and masks them. Here the lanes start
    # in chunks of four, then finish alone; by default each runs alone throughout (a
    # serial chunk's lanes run one after another).
    kwargs = dict(seeds=8, episodes=120, max_steps=3_000, params=params, save_tables=True)
    alone = run_experiment(map_name, "2observe", **kwargs)
    monkeypatch.setattr(program, "CHUNK_SIZES", {"cpu": (4, 1)})
    batched = run_experiment(map_name, "2observe", **kwargs)
    assert metrics_equal(alone.metrics, batched.metrics)
    assert alone.metrics["coordinations"].sum() > 0
    for field, value in batched.learned.items():
        for mine, theirs in zip(jax.tree.leaves(alone.learned[field]),
                                jax.tree.leaves(value)):
            assert np.asarray(mine).tobytes() == np.asarray(theirs).tobytes(), field


def test_a_serial_chunks_blocks_a_call_leave_its_results_alone(monkeypatch):
    from twoobserve_jax.engine import program

    # A lane of large tables runs more blocks a call (here forced on a small map: 128).
    kwargs = dict(seeds=5, episodes=80, max_steps=3_000, save_tables=True)
    default = run_experiment("tunnel_to_goal", "mmdp", **kwargs)
    monkeypatch.setattr(program, "SERIAL_BYTES_PER_BLOCK", 1)
    assert program.serial_blocks_per_call(1000) == program.SERIAL_MAX_BLOCKS == 128
    longer = run_experiment("tunnel_to_goal", "mmdp", **kwargs)
    # rounds of 128 blocks; each lane still stops at the block that ends its last episode
    assert longer.programs[0].blocks % 128 == 0
    assert longer.programs[0].blocks > default.programs[0].blocks
    assert longer.programs[0].executed_lane_steps == default.programs[0].executed_lane_steps
    assert metrics_equal(default.metrics, longer.metrics)
    for field, value in default.learned.items():
        assert np.asarray(longer.learned[field]).tobytes() == np.asarray(value).tobytes()
