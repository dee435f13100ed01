"""Maps of any size a user can write: the tables are built by array operations (equal, on
every bundled map, to the rules' cell-by-cell definition), only where a learner reads them;
limits are checked when the map loads; large requests are refused at once."""

import subprocess
import sys
import time

import numpy as np
import pytest

from twoobserve_jax.world.dynamics import N_ACTIONS, motion, pair_collides
from twoobserve_jax.world.gridmap import ACTION_OFFSETS, BUNDLED_MAPS, MapError
from twoobserve_jax.world.mapfile import load_map, parse_map
from twoobserve_jax.world.search import joint_optimum
from twoobserve_jax.world.tables import build_tables


def reference_line_of_sight(grid, a, b):
    """The rules' line of sight, cell by cell: a Bresenham line from the lower-numbered cell
    to the higher, through no blocked cell and across no wall; a diagonal step is blocked
    only if both two-edge paths around it are."""
    if grid.cell_number(a) > grid.cell_number(b):
        a, b = b, a
    (r0, c0), (r1, c1) = a, b
    dc, dr = abs(c1 - c0), -abs(r1 - r0)
    sc, sr = (1 if c0 < c1 else -1), (1 if r0 < r1 else -1)
    err, cells = dc + dr, []
    while True:
        cells.append((r0, c0))
        if (r0, c0) == (r1, c1):
            break
        e2 = 2 * err
        if e2 >= dr:
            err += dr
            c0 += sc
        if e2 <= dc:
            err += dc
            r0 += sr

    def edge(p, q):
        return grid.is_wall(p, ACTION_OFFSETS.index((q[0] - p[0], q[1] - p[1])))

    def path(p, mid, q):
        return grid.blocked[mid] or edge(p, mid) or edge(mid, q)

    for (ra, ca), (rb, cb) in zip(cells, cells[1:]):
        if grid.blocked[rb, cb]:
            return False
        if ra == rb or ca == cb:
            if edge((ra, ca), (rb, cb)):
                return False
        elif path((ra, ca), (rb, ca), (rb, cb)) and path((ra, ca), (ra, cb), (rb, cb)):
            return False
    return True


def open_map(height, width, agents=2):
    """An open height x width map, agents in the top-left corner, goals bottom-right."""
    rows = ["+" + "---+" * width]
    for r in range(height):
        cells = []
        for c in range(width):
            mark = "."
            if r == 0 and c < agents:
                mark = str(c + 1)
            if r == height - 1 and c >= width - agents:
                mark = chr(ord("a") + c - (width - agents))
            cells.append(f" {mark} " if len(mark) == 1 else mark)
        rows.append("|" + " ".join(cells) + "|")
        rows.append("+" + ("---+" if r == height - 1 else "   +") * width)
    return "\n".join(rows) + "\n"


@pytest.mark.parametrize("name", BUNDLED_MAPS)
def test_the_tables_equal_the_rules_cell_by_cell(name):
    grid = load_map(name)
    tables = build_tables(grid)
    cells = grid.free_cells
    sight = np.array([[reference_line_of_sight(grid, a, b) for b in cells] for a in cells])
    assert np.array_equal(tables.sight, sight)
    n = len(cells)
    for c1 in range(0, n, 7):
        for c2 in range(n):
            expected = any(pair_collides(tables.is_goal, c1, c2, tables.next_cell[c1, a1],
                                         tables.next_cell[c2, a2], True, True)
                           for a1 in range(N_ACTIONS) for a2 in range(N_ACTIONS))
            assert tables.collision_possible[c1, c2] == expected
    rows, cols = np.array(cells).T
    manhattan = np.abs(rows[:, None] - rows) + np.abs(cols[:, None] - cols)
    assert np.array_equal(tables.distance, manhattan)
    for i, cell in enumerate(cells):
        for action in range(N_ACTIONS):
            nxt, bumped = grid.move(cell, action)
            assert (tables.next_cell[i, action], tables.bump[i, action]) == (
                grid.cell_number(nxt), bumped)


def test_a_learner_that_reads_no_pair_tables_gets_none():
    tables = build_tables(load_map("isr"), pairs=False)
    assert tables.sight.shape == tables.distance.shape == (0, 0)
    assert tables.n_cells == 43


def test_the_joint_optimum_search_is_bounded():
    grid = parse_map(open_map(40, 40))
    assert joint_optimum(motion(grid)) is None  # too many joint states: unknown
    assert joint_optimum(motion(load_map("cmu"))) == 33


def test_a_map_with_too_many_cells_is_refused_when_it_loads(tmp_path):
    path = tmp_path / "huge.txt"
    path.write_text(open_map(300, 300))
    begin = time.perf_counter()
    with pytest.raises(MapError, match=r"huge.txt:1:1: 90,000 free cells; a map has at most "
                                       r"65,535"):
        load_map(str(path))
    assert time.perf_counter() - begin < 5


def _run(*args, timeout=60):
    begin = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "twoobserve_jax", *args], capture_output=True,
                          text=True, timeout=timeout)
    return done, time.perf_counter() - begin


def test_a_100x100_map_starts_il_at_once_and_refuses_js_at_once(tmp_path):
    path = tmp_path / "open100.txt"
    path.write_text(open_map(100, 100))
    done, seconds = _run("run", "--map", str(path), "--learner", "js",
                         "--out", str(tmp_path / "js"))
    assert done.returncode == 2 and "an estimated 256.0 GB" in done.stderr, done.stderr
    assert seconds < 15  # about 3 s of work; the margin is for a loaded machine
    done, seconds = _run("run", "--map", str(path), "--learner", "il", "--seeds", "1",
                         "--episodes", "1", "--max-steps", "50", "--eval", "0",
                         "--out", str(tmp_path / "il"))
    assert done.returncode == 0, done.stderr
    assert seconds < 30



def test_pair_tables_too_large_are_refused_before_they_are_built():
    from twoobserve_jax.run import memory

    memory.check_map_tables(60_000, "il", host_available=10 ** 9)  # il reads none
    with pytest.raises(memory.InsufficientMemory, match=r"learner='2observe' reads the map's "
                                                        r"distance, sight and danger tables"):
        memory.check_map_tables(60_000, "2observe", host_available=24 * 10 ** 9)


def test_show_aligns_numbers_of_any_width(tmp_path):
    path = tmp_path / "wide.txt"
    path.write_text(open_map(40, 40))
    done, seconds = _run("show", str(path))
    assert done.returncode == 0 and seconds < 10
    numbered = done.stdout.split("cell numbers:\n")[1].splitlines()[:81]
    assert numbered[-2].endswith(" 1598 1599|") and numbered[1].startswith("| 0    1    2  ")
    assert len({len(line) for line in numbered}) == 1  # every line equally long


def test_a_byte_order_mark_is_ignored_and_a_goal_without_its_start_is_named(tmp_path):
    path = tmp_path / "bom.txt"
    path.write_text("\ufeff" + open_map(3, 3), encoding="utf-8")
    assert load_map(str(path)).n_free == 9
    text = open_map(3, 3).replace(" 2 ", " . ", 1)  # agent 2's goal 'b' stays, its start goes
    with pytest.raises(MapError, match=r"agent 2 has no start \(digit 2\), but its goal 'b' is "
                                       r"here"):
        parse_map(text, "nostart")


def test_report_sorts_by_a_columns_header_and_plots_zero_curves_linearly():
    from twoobserve_jax.analysis.plots import _spans_decades
    from twoobserve_jax.analysis.report import SORT_NAMES

    assert SORT_NAMES["settles"] == "settle_episode"
    assert not _spans_decades(np.array([0.0, 0.5, 40.0]))  # a zero curve would vanish on log
    assert _spans_decades(np.array([1.0, 40.0]))


def test_the_fewest_own_steps_search_follows_the_steps_rules():
    from twoobserve_jax.world.dynamics import motion
    from twoobserve_jax.world.search import fewest_own_steps

    # TunnelToGoal: one agent waits a step at the tunnel's mouth; CIT: the rules' 11.5.
    assert fewest_own_steps(motion(load_map("tunnel_to_goal"))) == 10.5
    assert fewest_own_steps(motion(load_map("cit"))) == 11.5


NINE_AGENTS = "\n".join([
    "+" + "---+" * 9,
    "| " + "   ".join(str(k) for k in range(1, 10)) + " |",
    *(["+" + "   +" * 9, "| " + "   ".join("." * 9) + " |"] * 3),
    "+" + "   +" * 9,
    "| " + "   ".join("abcdefghi") + " |",
    "+" + "---+" * 9]) + "\n"


def test_a_joint_learner_on_nine_agents_is_refused_before_its_program_is_traced(monkeypatch):
    """mmdp on nine agents learns 45^9 x 4^9 values a lane: refused from the table shapes,
    before the program (whose choice unrolls over 4^9 joint actions) is traced."""
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.engine.program import Program
    from twoobserve_jax.run.memory import InsufficientMemory

    def traced(self):
        raise AssertionError("the program was traced before the refusal")

    monkeypatch.setattr(Program, "state_shape", traced)
    grid = parse_map(NINE_AGENTS, name="nine")
    assert grid.n_agents == 9
    with pytest.raises(InsufficientMemory) as refused:
        run_experiment(grid, "mmdp", seeds=2, episodes=5)
    assert "198,359,290,368,000,000,000 values a lane" in str(refused.value)
    assert "e+" in refused.value.needed  # past a thousand petabytes: a power of ten
