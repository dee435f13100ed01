"""loc: COORDINATE is learned where the agents meet, and perceives only in sight."""

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax.api import run_experiment
from twoobserve_jax.learners import make_learner
from twoobserve_jax.learners.loc import COORDINATE, LocState
from twoobserve_jax.world.env import EnvState, reset, step
from twoobserve_jax.world.mapfile import parse_map
from twoobserve_jax.world.tables import EnvTables, build_tables

from helpers import hparams

# Two rooms joined by one doorway (the middle row's gap between columns 2 and 3): agent 1
# goes from the left room's top corner to the right room's, agent 2 the other way below.
DOOR = """\
+---+---+---+---+---+---+---+
| 1   .   . | .   .   .   a |
+   +   +   +   +   +   +   +
| .   .   .   .   .   .   . |
+   +   +   +   +   +   +   +
| b   .   . | .   .   .   2 |
+---+---+---+---+---+---+---+
"""
DOORWAY = ((1, 2), (1, 3))
SEEDS, EPISODES, STEPS = 10, 3000, 60


def greedy_coordinate_cells(grid, final_q, final_qc):
    """Per seed whose greedy episode arrives, the cells where the greedy policy (epsilon 0)
    picks COORDINATE along its episode."""
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    learner = make_learner("loc", tables, dtype="float32")
    hp = hparams(epsilon=0.0)
    act, advance = jax.jit(learner.act), jax.jit(step)
    words = jnp.asarray(np.random.default_rng(0).integers(0, 2 ** 32, (STEPS, 1, 4)), jnp.uint32)
    cells, out = grid.free_cells, []
    for seed in range(final_q.shape[0]):
        state = LocState(q=jnp.asarray(final_q[seed:seed + 1], jnp.float32),
                         coordinated_q=jnp.asarray(final_qc[seed:seed + 1], jnp.float32))
        env, chosen = reset(tables, (1,)), set()
        for t in range(STEPS):
            actions, decision = act(state, tables, env, words[t], hp)
            for k in range(2):
                if bool(env.active[0, k]) and int(decision.extra.choice[0, k]) == COORDINATE:
                    chosen.add(cells[int(env.pos[0, k])])
            env, _ = advance(tables, env, actions)
            if not bool(env.active.any()):
                out.append(chosen)
                break
    return out


def test_coordinate_is_learned_next_to_the_doorway_and_nowhere_far():
    grid = parse_map(DOOR, "door")
    # epsilon 0.2: more exploration shortens the first episodes, in which loc is trapped
    # for up to millions of steps at the default 0.1.
    result = run_experiment(grid, "loc", seeds=SEEDS, episodes=EPISODES, save_tables=True,
                            params={"epsilon": 0.2}, evaluation_episodes=0)
    assert result.metrics["coordinations"][0].sum() > 0
    per_seed = greedy_coordinate_cells(grid, result.learned["q"][0],
                                       result.learned["coordinated_q"][0])
    assert len(per_seed) >= SEEDS // 2  # most greedy policies arrive
    distance = lambda c: min(abs(c[0] - d[0]) + abs(c[1] - d[1]) for d in DOORWAY)  # noqa: E731
    near = [any(distance(c) <= 1 for c in cells) for cells in per_seed]
    assert sum(near) >= len(per_seed) // 2, per_seed
    assert all(distance(c) <= 2 for cells in per_seed for c in cells), per_seed


SIGHT = """\
+---+---+---+
| 1 | .   a |
+   +   +   +
| b   .   2 |
+---+---+---+
"""


def test_perception_fails_out_of_sight():
    grid = parse_map(SIGHT, "sight")
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    learner = make_learner("loc", tables, dtype="float32")
    cell = grid.cell_number
    state = learner.init(jnp.zeros((1, 2), jnp.uint32), tables, hparams())
    # COORDINATE is each agent's greedy action; agent 1's best move is south (1).
    q = state.q.at[..., COORDINATE].set(5.0).at[0, 0, cell((0, 0)), 2].set(1.0)
    state = LocState(q=q, coordinated_q=state.coordinated_q)
    words = jnp.zeros((1, 4), jnp.uint32)
    hp = hparams(epsilon=0.0)
    placements = {"out of sight": ((0, 0), (0, 1)), "in sight": ((0, 0), (1, 0))}
    sight = np.asarray(tables.sight)
    for label, (first, second) in placements.items():
        env = EnvState(pos=jnp.asarray([[cell(first), cell(second)]], jnp.int32),
                       active=jnp.ones((1, 2), bool))
        actions, decision = learner.act(state, tables, env, words, hp)
        seen = bool(sight[cell(first), cell(second)])
        assert seen == (label == "in sight")
        assert decision.extra.choice[0].tolist() == [COORDINATE, COORDINATE]
        assert decision.extra.perceived[0].tolist() == [seen, seen]
        assert bool(decision.coordinated[0]) == seen
        if not seen:  # the best of its own four moves
            assert int(actions[0, 0]) == 2
    # An absorbed other agent is not perceived either, in sight or not.
    env = EnvState(pos=jnp.asarray([[cell((0, 0)), cell((1, 0))]], jnp.int32),
                   active=jnp.asarray([[True, False]]))
    _, decision = learner.act(state, tables, env, words, hp)
    assert not bool(decision.extra.perceived[0, 0])
