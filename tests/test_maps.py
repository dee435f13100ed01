"""The map format: bundled maps, malformed maps and their error locations."""

import pytest

from twoobserve_jax import BUNDLED_MAPS, MapError, load_map, parse_map
from twoobserve_jax.world.mapfile import bundled_map_path

N, E, S, W = range(4)


@pytest.mark.parametrize("name, free, starts, goals", [
    ("tunnel_to_goal", 25, [(0, 0), (4, 0)], [(2, 0), (2, 0)]),
    ("two_robot", 36, [(0, 1), (0, 5)], [(6, 5), (6, 1)]),
    ("isr", 43, [(6, 3), (7, 0)], [(7, 0), (6, 3)]),
])
def test_bundled_maps(name, free, starts, goals):
    grid = load_map(name)
    assert grid.n_free == free
    assert list(grid.starts) == starts and list(grid.goals) == goals
    assert grid.n_agents == 2


@pytest.mark.parametrize("name, free", [("mit", 49), ("pentagon", 52), ("cit", 70),
                                        ("suny", 74), ("cmu", 133)])
def test_sparse_interaction_maps(name, free):
    """The rules' free cells; each agent's goal is the other's start."""
    grid = load_map(name)
    assert grid.n_free == free and grid.n_agents == 2
    assert list(grid.goals) == list(grid.starts)[::-1]


def test_bundled_maps_are_package_data():
    for name in BUNDLED_MAPS:
        assert bundled_map_path(name).is_file()


def test_tunnel_entrance_walls():
    grid = load_map("tunnel_to_goal")
    for column in range(4):
        assert grid.move((1, column), S) == ((1, column), True), column
        assert grid.move((3, column), N) == ((3, column), True), column
    assert grid.move((1, 4), S) == ((2, 4), False)
    assert grid.move((3, 4), N) == ((2, 4), False)


def test_load_map_from_path(tmp_path):
    path = tmp_path / "mine.txt"
    path.write_text(VALID)
    grid = load_map(path)
    assert grid.name == "mine" and grid.n_free == 6


def test_unknown_map_name():
    with pytest.raises(FileNotFoundError, match="not a bundled map"):
        load_map("no_such_map")


VALID = """; a comment line
+---+---+---+
| 1   .   a |
+   +   +   +
| 2   .   b |
+---+---+---+
"""


def with_line(number: int, text: str) -> str:
    """VALID with file line ``number`` (1-based) replaced."""
    lines = VALID.splitlines()
    lines[number - 1] = text
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("text, line, column, message", [
    (with_line(5, "| 2  .   b |"), 5, 13, "ragged"),
    (with_line(5, "| 2   ?   b |"), 5, 7, "unknown character"),
    (with_line(2, "+---+   +---+"), 2, 6, "outer border is open"),
    (with_line(3, "  1   .   a |"), 3, 1, "outer border is open"),
    (with_line(3, "| 1   .   a"), 3, 13, "outer border is open here: the line ends after 11"),
    (with_line(3, "| 1  10   a |"), 3, 7, "'10': agents are the digits 1-9"),
    (with_line(6, "+---+---+---"), 6, 13, "ragged"),
    (with_line(4, "+   |   +   +"), 4, 5, "corner"),
    (with_line(2, "+-------+---+"), 2, 5, "corner"),
    (with_line(5, "| .   .   b |"), 5, 11, "agent 2 has no start"),
    (with_line(5, "| 2   .   . |"), 5, 3, "agent 2 has no goal"),
    (with_line(5, "| 2   1   b |"), 5, 7, "second start for agent 1"),
    (with_line(5, "| 2  ##b  . |"), 5, 6, "blocked cell"),
    (with_line(5, "| 2   b   1 |"), 5, 11, "second start for agent 1"),
    (with_line(5, "| 2       b |"), 5, 6, "empty cell"),
    (with_line(3, "| 1   .   . |"), 3, 3, "agent 1 has no goal"),
])
def test_malformed_maps(text, line, column, message):
    with pytest.raises(MapError, match=message) as info:
        parse_map(text, name="bad", source="bad.txt")
    assert (info.value.line, info.value.column) == (line, column), str(info.value)
    assert str(info.value).startswith(f"bad.txt:{line}:{column}:")


def test_blocked_cell_is_not_an_error():
    assert parse_map(with_line(5, "| 2  ###  b |"), "ok").n_free == 5


def test_unreachable_goal_is_refused():
    text = VALID.replace("| 1   .   a |", "| 1   .   b |").replace("| 2   .   b |", "| 2   .   a |")
    text = text.replace("+   +   +   +", "+---+---+---+")
    with pytest.raises(MapError, match="unreachable") as info:
        parse_map(text, source="walled.txt")
    assert (info.value.line, info.value.column) == (5, 11)


def test_error_names_the_file(tmp_path):
    path = tmp_path / "broken.txt"
    path.write_text(with_line(5, "| 2   ?   b |"))
    with pytest.raises(MapError, match=r"broken\.txt:5:7:"):
        load_map(path)


def test_shared_goal_and_render_roundtrip():
    grid = load_map("tunnel_to_goal")
    again = parse_map(grid.render(numbering=False), "again")
    assert again.n_free == grid.n_free and again.starts == grid.starts
    assert again.goals == grid.goals
    assert (again.wall_east == grid.wall_east).all() and (again.wall_south == grid.wall_south).all()


# The rules' two map tables: free cells, each agent's shortest path, the joint optimum.
SPEC_MAPS = {"tunnel_to_goal": (25, 10, 11), "two_robot": (36, 10, 10), "isr": (43, 4, 6),
             "mit": (49, 18, 18), "pentagon": (52, 4, 7), "cit": (70, 10, 13),
             "suny": (74, 10, 10), "cmu": (133, 31, 33), "tunnel_to_goal_3": (55, 10, 12),
             "tunnel_to_goal_4": (55, 10, 11), "four_robot": (36, 10, 10)}


def test_maps_command_lists_every_map_with_specs_figures(capsys):
    import json

    from twoobserve_jax.cli.parser import main

    assert main(["maps", "--format", "json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) == set(SPEC_MAPS) == set(BUNDLED_MAPS)
    for name, (free, shortest, joint) in SPEC_MAPS.items():
        row = rows[name]
        assert (row["free_cells"], row["shortest_paths"], row["joint_optimum"]) == \
            (free, [shortest] * row["agents"], joint), name
    assert main(["maps"]) == 0
    assert capsys.readouterr().out.count("\n") == 1 + len(SPEC_MAPS)


@pytest.mark.parametrize("name", BUNDLED_MAPS)
def test_the_search_module_agrees_with_a_cell_by_cell_search(name):
    from collections import deque

    from twoobserve_jax.world.dynamics import motion
    from twoobserve_jax.world.search import distances, fewest_steps, shortest_paths

    grid = load_map(name)
    moves = motion(grid)
    for agent, start in enumerate(grid.starts):
        reference = {start: 0}
        queue = deque([start])
        while queue:  # the rules' moves, one cell at a time
            cell = queue.popleft()
            for action in range(4):
                nxt, bumped = grid.move(cell, action)
                if not bumped and nxt not in reference:
                    reference[nxt] = reference[cell] + 1
                    queue.append(nxt)
        found = distances(moves, grid.cell_number(start))
        for cell in grid.free_cells:
            assert found[grid.cell_number(cell)] == reference.get(cell, -1), (agent, cell)
        assert shortest_paths(moves)[agent] == reference[grid.goals[agent]]
    assert fewest_steps(moves) == max(shortest_paths(moves))


def test_a_run_searches_its_map_once(monkeypatch, tmp_path):
    """The loader's reachability check, the static tables, the engine's rows per block and
    the run's size estimate read one search of the map (``world.facts``)."""
    from twoobserve_jax.api import run_experiment
    from twoobserve_jax.world import dynamics, facts, search

    calls = {"motion": 0, "distances": 0}

    def counted(name, function):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return function(*args, **kwargs)
        return wrapper

    text = bundled_map_path("isr").read_text()
    monkeypatch.setattr(facts, "motion", counted("motion", dynamics.motion))
    monkeypatch.setattr(search, "distances", counted("distances", search.distances))
    grid = parse_map(text, name="isr")
    assert calls == {"motion": 1, "distances": grid.n_agents}
    run_experiment(grid, "il", seeds=2, episodes=3, workers=1)
    assert calls == {"motion": 1, "distances": grid.n_agents}
