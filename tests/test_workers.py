"""Runs split over worker processes equal the one-process run bit for bit."""

import numpy as np
import pytest

from twoobserve_jax.api import prepare, resolve_workers, run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.files.results import load_result
from twoobserve_jax.learners.features import FeatureMap


def test_workers_give_the_one_process_result():
    kwargs = dict(seeds=3, episodes=30, grid={"alpha": [0.05, 0.2]}, max_steps=2_000,
                  save_tables=True)
    one = run_experiment("isr", "2observe", **kwargs)
    two = run_experiment("isr", "2observe", workers=2, **kwargs)
    assert len(two.programs) == 2  # one per worker
    for name in one.metrics:
        assert np.array_equal(one.metrics[name], two.metrics[name]), name
    for field in one.learned:
        assert np.array_equal(one.learned[field], two.learned[field]), field
    assert two.lane_mask.all() and two.shard is None


def test_a_split_run_is_estimated_once_and_its_shards_run_under_that_plan(monkeypatch):
    """The parent estimates the whole run before the workers start; shard 0, which runs in
    this process, builds its programs without a second estimate, and the result reports the
    whole run's figure."""
    from twoobserve_jax.run import memory

    estimates = []
    original = memory.estimate

    def counted(*args, **kwargs):
        estimates.append(original(*args, **kwargs))
        return estimates[-1]

    monkeypatch.setattr(memory, "estimate", counted)
    two = run_experiment("isr", "il", seeds=4, episodes=5, max_steps=500, workers=2)
    assert len(estimates) == 1 and two.memory == estimates[0]


def test_workers_that_each_hold_whole_grid_points_merge_to_arrays():
    kwargs = dict(seeds=1, episodes=5, grid={"alpha": [0.05, 0.2]}, max_steps=500,
                  save_tables=True)
    one = run_experiment("isr", "il", **kwargs)
    two = run_experiment("isr", "il", workers=2, **kwargs)
    assert isinstance(two.learned["q"], np.ndarray)
    assert np.array_equal(one.learned["q"], two.learned["q"])


def test_worker_count_rules():
    def experiment(seeds, **params):
        return prepare("isr", "2observe", seeds=seeds, episodes=5, params=params)

    assert resolve_workers(1, experiment(1000)) == 1
    from twoobserve_jax.processes import cores
    assert resolve_workers(4, experiment(3)) == min(3, cores.count())  # one per lane and core
    assert resolve_workers(999, experiment(100)) == cores.count()
    assert resolve_workers(2, experiment(100), shard=(0, 2)) == 1
    assert resolve_workers("auto", experiment(10)) == 1  # too few lanes to pay for a process
    near = FeatureMap("near", lambda t, a, b: None, 2)
    assert resolve_workers(2, experiment(100, features=near)) == 1  # cannot be pickled


def test_cli_workers(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "4",
                 "--episodes", "20", "--workers", "2", "--quiet", "--no-cache",
                 "--out", str(out)]) == 0
    metrics, _ = load_result(out)
    alone = run_experiment("tunnel_to_goal", "il", seeds=4, episodes=20)
    assert np.array_equal(metrics["steps"], alone.metrics["steps"])
    assert main(["run", "--map", "isr", "--learner", "il", "--workers", "0", "--quiet",
                 "--out", str(tmp_path / "bad")]) == 2
    assert "workers" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_main_called_from_python_leaves_the_callers_cores_alone(tmp_path):
    import os

    before = os.sched_getaffinity(0)
    assert main(["run", "--map", "isr", "--learner", "il", "--seeds", "1", "--episodes", "3",
                 "--workers", "1", "--quiet", "--no-cache", "--out", str(tmp_path / "o")]) == 0
    assert os.sched_getaffinity(0) == before


@pytest.fixture
def fresh_persistent_cache(tmp_path):
    """A new persistent compilation cache for the test, the caller's setting restored."""
    import jax

    before = (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir)
    from twoobserve_jax.run.compile_cache import enable_compilation_cache
    enable_compilation_cache(tmp_path / "cache")
    jax.config.update("jax_enable_compilation_cache", True)
    yield
    jax.config.update("jax_enable_compilation_cache", before[0])
    jax.config.update("jax_compilation_cache_dir", before[1])


def test_a_block_another_worker_compiled_is_a_cache_hit(tmp_path, fresh_persistent_cache):
    import jax
    import jax.monitoring

    from helpers import small_program
    from twoobserve_jax.processes.claims import CompileClaims

    hits = []
    jax.monitoring.register_event_listener(
        lambda event, **kwargs: hits.append(event) if event.endswith("/cache_hits") else None)
    with jax.enable_x64(True):
        first, second = (small_program("il", "tunnel_to_goal", 20, chunks=(16, 1))
                         for _ in range(2))
        claims = first.compiler = second.compiler = CompileClaims(tmp_path, "program0")
        assert claims.active
        state = first.initial_state()  # claimed and compiled: the cache holds it
        assert claims.compiled("chunk16")  # the first chunk's, taken before the initial state
        first.executable(16)
        assert claims.compiled("init") and claims.compiled("chunk16")
        assert not hits
        second_state = second.initial_state()
        second.executable(16)
        assert len(hits) == 2  # neither compiled again
        for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(second_state)):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
        # a worker that finds a block claimed but not compiled yet compiles another one
        third = small_program("il", "tunnel_to_goal", 20, chunks=(16, 1))
        third.compiler = CompileClaims(tmp_path, "program1")
        assert third.compiler.claim("chunk16")  # another worker compiles it
        assert third.compiler._compile_spare(third._spare())
        assert 16 not in third._compiled and 1 in third._compiled


def test_lanes_handed_to_an_idle_worker_give_the_one_process_result():
    # With one seed, shard (g + s) % 2: worker 0 gets grid points 0 and 2 (greedy, quickly
    # done), worker 1 points 1 and 3 (random walkers at the cap): worker 0 runs out first and
    # takes one of worker 1's.
    # Whether worker 0 is idle while worker 1 still runs depends on what else runs on the
    # machine (the other test process compiles beside them), so worker 1's work grows until a
    # hand-off happens; the bits never depend on it.
    for episodes in (300, 1_200, 4_800):
        kwargs = dict(seeds=1, episodes=episodes, grid={"epsilon": [0.05, 1.0, 0.04, 0.999]},
                      max_steps=3_000, save_tables=True)
        two = run_experiment("tunnel_to_goal", "il", workers=2, **kwargs)
        if sum(p.lanes_handed_off for p in two.programs) >= 1:
            break
    assert sum(p.lanes_handed_off for p in two.programs) >= 1
    one = run_experiment("tunnel_to_goal", "il", **kwargs)
    assert two.useful_steps == one.useful_steps
    for name in one.metrics:
        assert np.array_equal(one.metrics[name], two.metrics[name]), name
    for field in one.learned:
        assert np.asarray(one.learned[field]).tobytes() == \
            np.asarray(two.learned[field]).tobytes(), field
