"""Three and four agents: the step's collisions cascade to a fixed point; for two agents the
step is the pair rule, once."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twoobserve_jax.world.dynamics import REWARD_COLLISION, REWARD_GOAL, REWARD_WALL
from twoobserve_jax.world.env import EnvState, step
from twoobserve_jax.world.gridmap import N_AGENT_MAPS
from twoobserve_jax.world.mapfile import load_map, parse_map
from twoobserve_jax.world.tables import EnvTables, build_tables

N, E, S, W = range(4)


def tables_of(grid):
    return EnvTables(*map(jnp.asarray, build_tables(grid, pairs=False)))


def one_step(grid, cells, actions, active=None):
    """The step from agents on ``cells`` ((row, column) each) taking ``actions``."""
    tables = tables_of(grid)
    pos = jnp.asarray([[grid.cell_number(c) for c in cells]], jnp.int32)
    active = jnp.ones_like(pos, bool) if active is None else jnp.asarray([active])
    new, result = step(tables, EnvState(pos, active), jnp.asarray([actions], jnp.int32))
    cells_after = [grid.free_cells[int(c)] for c in np.asarray(new.pos)[0]]
    return cells_after, jax.tree.map(lambda x: np.asarray(x)[0], result)


def reference_step(tables, pos, active, actions):
    """The rules' cascade, one pair at a time, in plain Python (docs/rules.md)."""
    n = len(pos)
    prop = [int(tables.next_cell[p, a]) if alive else p
            for p, a, alive in zip(pos, actions, active)]
    bumped = [bool(tables.bump[p, a]) and alive for p, a, alive in zip(pos, actions, active)]
    goal = np.asarray(tables.is_goal)
    colliding = set()
    while True:  # rounds: every pair colliding on the current proposals is sent back at once
        fresh = {(i, j) for i, j in itertools.combinations(range(n), 2)
                 if active[i] and active[j] and (
                     (prop[i] == prop[j] and not goal[prop[i]])
                     or (prop[i] == pos[j] and prop[j] == pos[i] and not goal[pos[i]]
                         and not goal[pos[j]]))} - colliding
        if not fresh:
            break
        colliding |= fresh
        for i, j in fresh:
            prop[i], prop[j] = pos[i], pos[j]
    hits = [sum(k in pair for pair in colliding) for k in range(n)]
    reached = [active[k] and hits[k] == 0 and prop[k] == int(tables.goal[k]) for k in range(n)]
    reward = [REWARD_WALL * bumped[k] + REWARD_COLLISION * hits[k] + REWARD_GOAL * reached[k]
              for k in range(n)]
    return prop, reward, len(colliding), reached


CORRIDOR = """
+---+---+---+
| 1   2   3 |
+   +   +   +
| a   b   c |
+---+---+---+
"""


def test_a_chain_behind_a_wall_bump_cascades():
    grid = parse_map(CORRIDOR, "corridor")
    cells, result = one_step(grid, [(0, 0), (0, 1), (0, 2)], [E, E, E])
    assert cells == [(0, 0), (0, 1), (0, 2)]  # 3 bumps; 2 is sent back, then 1
    assert result.collisions == 2
    assert list(result.reward) == [REWARD_COLLISION, 2 * REWARD_COLLISION,
                                   REWARD_WALL + REWARD_COLLISION]


def test_a_follower_into_a_vacated_cell_moves():
    grid = parse_map(CORRIDOR, "corridor")
    cells, result = one_step(grid, [(0, 0), (0, 1), (1, 0)], [E, E, S])
    assert cells == [(0, 1), (0, 2), (1, 0)]  # 1 follows 2; 3 bumps the edge
    assert result.collisions == 0 and list(result.reward) == [0, 0, REWARD_WALL]


def test_three_agents_into_one_cell_all_collide():
    grid = parse_map("""
+---+---+---+
| 1   .   2 |
+   +   +   +
| a   3   b |
+   +   +   +
| .   c   . |
+---+---+---+
""", "three")
    cells, result = one_step(grid, [(0, 0), (0, 2), (1, 1)], [E, W, N])
    assert cells == [(0, 0), (0, 2), (1, 1)] and result.collisions == 3
    assert list(result.reward) == [2 * REWARD_COLLISION] * 3


def test_four_agents_rotating_around_a_block_move():
    grid = parse_map("""
+---+---+---+
| 1   2   ac|
+   +   +   +
| 4   3   bd|
+---+---+---+
""", "rotation")
    cells, result = one_step(grid, [(0, 0), (0, 1), (1, 1), (1, 0)], [E, S, W, N])
    assert cells == [(0, 1), (1, 1), (1, 0), (0, 0)]
    assert result.collisions == 0 and not result.collided.any()


def test_agents_entering_a_shared_goal_never_collide():
    grid = parse_map("""
+---+---+---+
| 1   G   2 |
+   +   +   +
| .   3   . |
+---+---+---+
""", "shared")
    cells, result = one_step(grid, [(0, 0), (0, 2), (1, 1)], [E, W, N])
    assert result.collisions == 0 and result.reached.all() and result.done
    assert list(result.reward) == [REWARD_GOAL] * 3


@pytest.mark.parametrize("name", N_AGENT_MAPS)
def test_random_play_never_leaves_two_active_agents_in_one_cell(name):
    grid = load_map(name)
    tables = tables_of(grid)
    n, lanes, steps = grid.n_agents, 10, 1_000
    goal = np.asarray(tables.is_goal)

    def body(state, key):
        actions = jax.random.randint(key, (lanes, n), 0, 4, jnp.int32)
        new, result = step(tables, state, actions)
        start = EnvState(jnp.broadcast_to(tables.start, new.pos.shape),
                         jnp.ones_like(new.active))
        reset = jax.tree.map(lambda a, b: jnp.where(result.done[:, None], a, b), start, new)
        return reset, (new.pos, new.active, result.collisions)

    start = EnvState(jnp.broadcast_to(tables.start, (lanes, n)).astype(jnp.int32),
                     jnp.ones((lanes, n), bool))
    _, (pos, active, collisions) = jax.lax.scan(
        body, start, jax.random.split(jax.random.PRNGKey(0), steps))
    pos, active = np.asarray(pos), np.asarray(active)
    for i, j in itertools.combinations(range(n), 2):
        shared = (pos[..., i] == pos[..., j]) & active[..., i] & active[..., j]
        assert not (shared & ~goal[pos[..., i]]).any(), (i, j)
    assert np.asarray(collisions).sum() > 0  # the maps make them collide


@pytest.mark.parametrize("name", ["tunnel_to_goal_3", "four_robot"])
def test_the_step_equals_the_rules_cascade_on_random_states(name):
    grid = load_map(name)
    tables = tables_of(grid)
    rng = np.random.default_rng(1)
    n, count = grid.n_agents, 4_000
    pos = np.stack([rng.permutation(grid.n_free)[:n] for _ in range(count)]).astype(np.int32)
    active = rng.random((count, n)) < 0.9
    actions = rng.integers(0, 4, (count, n)).astype(np.int32)
    new, result = step(tables, EnvState(jnp.asarray(pos), jnp.asarray(active)),
                       jnp.asarray(actions))
    for k in range(count):
        cells, reward, collisions, reached = reference_step(tables, list(pos[k]),
                                                            list(active[k]), list(actions[k]))
        assert list(np.asarray(new.pos)[k]) == cells, k
        assert list(np.asarray(result.reward)[k]) == reward, k
        assert int(result.collisions[k]) == collisions, k
        assert list(np.asarray(result.reached)[k]) == reached, k


def test_two_agents_step_by_the_pair_rule_on_every_cell_pair_and_joint_action():
    grid = load_map("tunnel_to_goal")
    tables = tables_of(grid)
    cells = range(grid.n_free)
    cases = [(p, q, a, b) for p in cells for q in cells if p != q
             for a in range(4) for b in range(4)]
    pos = jnp.asarray([c[:2] for c in cases], jnp.int32)
    actions = jnp.asarray([c[2:] for c in cases], jnp.int32)
    new, result = step(tables, EnvState(pos, jnp.ones_like(pos, bool)), actions)
    for k, (p, q, a, b) in enumerate(cases):
        cells_after, reward, collisions, _ = reference_step(tables, [p, q], [True, True], [a, b])
        assert list(np.asarray(new.pos)[k]) == cells_after
        assert list(np.asarray(result.reward)[k]) == reward and result.collisions[k] == collisions


def test_every_learner_runs_on_three_agents_and_js_mmdp_on_four_are_refused_at_once():
    import time

    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.options import ConfigError

    # every learner runs on three agents in test_suite.py's three-agent suite; here the two
    # with per-pair state, through the API, with the arrays' shapes
    for learner in ("cq", "2observe"):
        result = run_experiment("tunnel_to_goal_3", learner, seeds=2, episodes=3,
                                max_steps=500, evaluation_episodes=1)
        assert result.metrics["returns"].shape == (1, 2, 3, 3)
        assert result.evaluation["own_steps"].shape == (1, 2, 1, 3)
    # 55^4 states x 4 actions x 4 agents (js) or x 4^4 joint actions (mmdp), 8 bytes each,
    # four copies, at 100 and 10 lanes: more than any machine here has
    for learner, seeds in (("js", 100), ("mmdp", 10)):
        begin = time.perf_counter()
        with pytest.raises(ConfigError, match=r"need at least an estimated \d+\.\d GB"):
            run_experiment("tunnel_to_goal_4", learner, seeds=seeds, episodes=1, max_steps=10,
                           workers=2)
        assert time.perf_counter() - begin < 5


def test_show_lists_every_agent_of_a_four_agent_map(capsys):
    from twoobserve_jax.cli import main

    assert main(["show", "four_robot"]) == 0
    out = capsys.readouterr().out
    assert "4 agents" in out and all(f"agent {k}: start" in out for k in range(1, 5))


def test_loc_perceives_the_nearest_agent_in_sight_ties_at_random():
    from twoobserve_jax.learners.loc import partners

    grid = parse_map("""
+---+---+---+---+---+
| 1   .   2   .   3 |
+   +   +   +   +   +
| a   .   b   .   c |
+---+---+---+---+---+
""", "row")
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    cell = grid.cell_number
    pos = jnp.asarray([[cell((0, 0)), cell((0, 2)), cell((0, 3))]] * 256, jnp.int32)
    words = jnp.asarray(np.random.default_rng(0).integers(0, 2**16, (256, 3)), jnp.uint32)
    partner, seen = partners(tables, EnvState(pos, jnp.ones_like(pos, bool)), words)
    partner, seen = np.asarray(partner), np.asarray(seen)
    assert seen.all() and (partner[:, 0] == 1).all()  # 2 is nearer to 1 than 3 is
    assert (partner[:, 1] == 2).all() and (partner[:, 2] == 1).all()
    pos = jnp.asarray([[cell((0, 0)), cell((0, 2)), cell((0, 4))]] * 256, jnp.int32)
    partner, _ = partners(tables, EnvState(pos, jnp.ones_like(pos, bool)), words)
    middle = np.asarray(partner)[:, 1]  # 1 and 3 are both 2 cells from 2: either, at random
    assert set(middle) == {0, 2} and 0.35 < (middle == 0).mean() < 0.65
    active = jnp.asarray([[True, False, True]] * 256)
    partner, seen = partners(tables, EnvState(pos, active), words)
    assert (np.asarray(partner)[:, 0] == 2).all()  # an absorbed agent is no partner


def test_loc_learns_on_three_agents():
    from twoobserve_jax.api import run_experiment

    result = run_experiment("tunnel_to_goal_3", "loc", seeds=2, episodes=40, max_steps=2_000,
                            evaluation_episodes=1)
    steps = result.metrics["steps"][0]
    assert steps[:, -10:].mean() < steps[:, :10].mean()
    assert result.metrics["coordinations"].sum() > 0


def test_cq_acts_on_the_elementwise_minimum_of_the_matching_rows():
    from helpers import hparams
    from twoobserve_jax.learners import make_learner

    grid = parse_map(CORRIDOR, "corridor")
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    learner = make_learner("cq", tables, dtype="float32", gamma=0.9)
    hp = hparams(epsilon=0.0)
    state = learner.init(jnp.zeros((1, 2), jnp.uint32), tables, hp)
    cells = [grid.cell_number(c) for c in ((0, 0), (0, 1), (0, 2))]
    rows = state.row_of.at[0, 0, cells[0], cells[1]].set(0)
    augmented = state.augmented.at[0, 0, 0].set(jnp.asarray([0.0, 5.0, 3.0, 0.0]))
    augmented = augmented.at[0, 0, 1].set(jnp.asarray([0.0, 1.0, 4.0, 0.0]))
    env_state = EnvState(jnp.asarray([cells], jnp.int32), jnp.ones((1, 3), bool))
    words = jnp.zeros((1, learner.n_words), jnp.uint32)
    one = state._replace(row_of=rows, augmented=augmented)
    actions, decision = learner.act(one, tables, env_state, words, hp)
    assert int(actions[0, 0]) == E and bool(decision.coordinated[0])  # one match: its row
    both = one._replace(row_of=rows.at[0, 0, cells[0], cells[2]].set(1))
    actions, _ = learner.act(both, tables, env_state, words, hp)
    assert int(actions[0, 0]) == S  # min([0, 5, 3, 0], [0, 1, 4, 0]) = [0, 1, 3, 0]


def test_cq_learns_on_three_agents():
    from twoobserve_jax.api import run_experiment

    result = run_experiment("tunnel_to_goal_3", "cq", seeds=2, episodes=40, max_steps=2_000,
                            evaluation_episodes=1)
    assert result.metrics["augmented"].shape == (1, 2, 40, 3)
    assert np.isfinite(result.metrics["steps"]).all() and result.evaluation is not None


@pytest.mark.parametrize("cell, where, message", [
    ("1 ", "3:11", "agent 3 has no goal"),        # three starts, two goals
    ("12", "3:4", "two agents start in one cell"),
    ("10", "3:4", "'10': agents are the digits 1-9"),  # at most 9 agents
])
def test_a_map_with_bad_agents_is_refused_where_it_is_wrong(cell, where, message):
    from twoobserve_jax.world.gridmap import MapError

    text = f"""
+---+---+---+
| {cell}  2   3 |
+   +   +   +
| a   b   . |
+---+---+---+
"""
    if cell != "1 ":
        text = text.replace("  2   3 |", "  .   . |")
    with pytest.raises(MapError, match=rf"bad:{where}: {message}"):
        parse_map(text, "bad")
