#!/usr/bin/env python
"""The results README and docs quote, written from the committed files.

    python scripts/doc_numbers.py            # check: exit 1, naming each quote that differs
    python scripts/doc_numbers.py --write    # rewrite every quote from its file

A quote is Markdown between two comments, a block (a table):

    <!-- from: paper -->
    | map | learner | ...
    <!-- end -->

or a number inside a sentence: ``<!-- n: paper_wall -->91 s<!-- /n -->``. The name says
which function of QUOTES writes it, and each function reads the files under results/ and
rounds the raw values (18.446 reads 18.4, never 18.5 by way of 18.45). So a result re-made
and written again shows in every quote, and a quote edited by hand fails the check.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))  # the quotes' modules beside this script
import pilot_table  # noqa: E402
import speed_quotes  # noqa: E402
DOCUMENTS = ("README.md", "docs/*.md")
BLOCK = re.compile(r"^(?P<indent>[ \t]*)(?P<head><!-- from: (?P<name>[\w.]+) -->\n)"
                   r"(?P<text>.*?)^(?P=indent)<!-- end -->", re.S | re.M)
INLINE = re.compile(r"(<!-- n: (?P<name>[\w.]+) -->)(?P<text>.*?)(<!-- /n -->)")
PAPER_LEARNERS = ("il", "js", "mmdp", "2observe")
SUITE_COLUMNS = ("il", "js", "mmdp", "2observe", "2observe (features=onehot)", "cq", "loc")
SUITE_HEADER = "| il | js | mmdp | 2observe | 2observe, onehot | cq | loc |"


def load(name: str) -> dict:
    return json.loads((ROOT / "results" / name).read_text())


def steps_text(value: float) -> str:
    """Steps as the tables show them: one decimal below 100, whole (with commas) above."""
    return f"{value:.1f}" if value < 100 else f"{value:,.0f}"


def share_text(arrived: float) -> str:
    return f"{100 * arrived:.0f}%"


def bold_least(cells: list[str], values: list[float | None]) -> list[str]:
    """``cells`` with the least value's cell in bold (every cell that shows the same text)."""
    shown = [(v, c) for v, c in zip(values, cells) if v is not None]
    best = min(shown)[1] if shown else None
    return [f"**{c}**" if c == best else c for c in cells]


def paper_table() -> str:
    """README's table of the paper's protocol: results/paper.json."""
    summary = load("paper.json")
    lines = ["| map | learner | steps | collisions | coordinations | longest episode of the run |",
             "|---|---|---|---|---|---|"]
    rows = {(r["map"], r["learner"]): r for r in summary["rows"]}
    for name in summary["maps"]:
        for i, learner in enumerate(PAPER_LEARNERS):
            r = rows[(name, learner)]
            steps = (f"{r['steps_iqm']:.1f} [{r['steps_iqm_low']:.1f}, "
                     f"{r['steps_iqm_high']:.1f}]")
            if r["steps"] > 1.5 * r["steps_iqm"]:
                steps += f" (mean {r['steps']:.1f}; the worst seed {r['steps_max']:.0f})"
            collisions = f"{r['collisions_iqm']:.2f}"
            if learner == "2observe":
                learner, collisions = f"**{learner}**", f"**{collisions}**"
                steps = steps.replace(f"{r['steps_iqm']:.1f}", f"**{r['steps_iqm']:.1f}**", 1)
            coordinations = ("0" if r["coordinations_iqm"] == 0
                             else f"{r['coordinations_iqm']:.1f}")
            head = f"{name} (optimum {summary['joint_optima'][name]})" if i == 0 else " "
            lines.append(f"|{head.center(len(head) + 2) if i == 0 else head}| {learner} | "
                         f"{steps} | {collisions} | {coordinations} | "
                         f"{r['longest_episode']:,} |")
    return "\n".join(lines)


def _suite_rows(folder: str) -> tuple[dict, dict]:
    summary = load(f"{folder}/suite.json")
    return summary, {(r["map"], r["learner"]): r for r in summary["rows"]}


def suite_table() -> str:
    """The suite's steps, IQM over seeds: results/suite/suite.json."""
    summary, rows = _suite_rows("suite")
    lines = ["| map (cells, joint optimum) " + SUITE_HEADER, "|---" * 8 + "|"]
    for name in summary["maps"]:
        cells, values = [], []
        for label in SUITE_COLUMNS:
            r = rows[(name, label)]
            capped = r["max_steps"] is not None
            cells.append(steps_text(r["steps_iqm"]) + (" (cap)" if capped else ""))
            values.append(None if capped else r["steps_iqm"])
        some = rows[(name, "il")]
        lines.append(f"| {name} ({some['cells']}, {some['joint_optimum']}) | "
                     + " | ".join(bold_least(cells, values)) + " |")
    return "\n".join(lines)


def suite_greedy_table() -> str:
    """The suite's greedy own steps, mean over seeds (the share arrived where not all):
    results/suite/suite.json."""
    summary, rows = _suite_rows("suite")
    lines = ["| map " + SUITE_HEADER, "|---" * 8 + "|"]
    for name in summary["maps"]:
        cells, values = [], []
        for label in SUITE_COLUMNS:
            r = rows[(name, label)]
            cells.append(f"{r['greedy_own_steps']:.1f}" + (
                f" ({share_text(r['greedy_arrived'])})" if r["greedy_arrived"] < 1 else ""))
            values.append(r["greedy_own_steps"])
        lines.append(f"| {name} | " + " | ".join(bold_least(cells, values)) + " |")
    return "\n".join(lines)


def values_text(n: int) -> str:
    if n < 1_000_000:
        return f"{n:,}"
    return f"{n / 1e6:.0f}M" if n < 1_000_000_000 else f"{n / 1e9:.1f}G"


def n_agents_table() -> str:
    """README's three- and four-agent table: results/n_agents.json (its suite's rows and the
    learners' sizes). * marks a capped program."""
    summary = load("n_agents.json")
    rows = {(r["map"], r["learner"]): r for r in summary["rows"]}
    maps = list(dict.fromkeys(r["map"] for r in summary["rows"]))
    lines = ["| map (optimum) " + SUITE_HEADER, "|---" * 8 + "|"]
    for name in maps:
        cells = []
        for label in SUITE_COLUMNS:
            r = rows[(name, label)]
            if r["refused"]:
                cells.append(f"refused: {r['refused']}")
            else:
                cells.append(steps_text(r["steps_iqm"])
                             + ("*" if r["max_steps"] is not None else ""))
        lines.append(f"| {name} ({rows[(name, 'il')]['joint_optimum']}) | "
                     + " | ".join(cells) + " |")
    four = next(s for s in summary["sizes"].values() if s["agents"] == 4)
    lines.append("| values a lane, 4 agents | "
                 + " | ".join(values_text(four[label]) for label in SUITE_COLUMNS) + " |")
    return "\n".join(lines)


def deep_table() -> str:
    """README's deep table: greedy steps (share arrived) of 2observe and cq after training and
    of each deep learner at its run's largest budget, results/deep_baselines.json."""
    table = load("deep_baselines.json")
    deep = {(r["map"], r["learner"]): r for r in table["deep"]}
    tabular = {(r["map"], r["learner"]): r for r in table["tabular"]}
    learners = list(dict.fromkeys(learner for _, learner in deep))
    maps = list(dict.fromkeys(name for name, _ in deep))

    def cell(steps, arrived):
        return f"{steps:.1f} ({share_text(arrived)})"

    def at_largest(r):
        budget = max((k for k in r if k.startswith("at_")), key=lambda k: int(k[3:]))
        return r[budget]["greedy_steps"], r[budget]["arrived"]

    lines = ["| map (optimum) | 2observe | cq | " + " | ".join(learners) + " |",
             "|---" * (3 + len(learners)) + "|"]
    for name in maps:
        cells = [cell(tabular[(name, t)]["greedy_steps"], tabular[(name, t)]["arrived"])
                 for t in ("2observe", "cq")]
        cells += [cell(*at_largest(deep[(name, learner)])) for learner in learners]
        lines.append(f"| {name} ({deep[(name, learners[0])]['optimum']}) | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def cq_table() -> str:
    """README's CQ Table 1: greedy own steps per agent, results/cq_table1.json."""
    table = load("cq_table1.json")
    rows = {(r["map"], r["learner"]): r for r in table["rows"]}
    lines = ["| map (best possible) | il | js | cq | cq, paper | cq states per agent (paper) |",
             "|---|---|---|---|---|---|"]

    def cell(r):
        if r["greedy_arrived"] == 0:
            return "never arrives" if r["cap"] is None else (
                f"{steps_text(r['greedy_own_steps'])} (0%, capped)")
        notes = [share_text(r["greedy_arrived"])] if r["greedy_arrived"] < 1 else []
        notes += ["capped"] if r["cap"] is not None else []
        return steps_text(r["greedy_own_steps"]) + (f" ({', '.join(notes)})" if notes else "")

    for name in table["paper"]:
        cq = rows[(name, "cq")]
        best = f"**{cell(cq)}**" + (
            f"; {cq['greedy_own_steps_arrived']:.1f} when it arrives"
            if cq["greedy_arrived"] < 1 else "")
        lines.append(f"| {name} ({cq['best_own_steps']:.1f}) | {cell(rows[(name, 'il')])} | "
                     f"{cell(rows[(name, 'js')])} | {best} | {cq['paper']} | "
                     f"{cq['states']:.1f} ({cq['paper_states']}) |")
    return "\n".join(lines)


def traps_table() -> str:
    """docs/results.md's table of il's traps with and without a cap:
    results/traps_float64.json."""
    lines = ["| step cap | seeds trapped for good (capped in >= 99% of episodes) | seeds with "
             ">= 1,000 capped episodes | last-500 mean steps, median / worst seed | longest "
             "episode | most steps of one seed | all steps |",
             "|---|---|---|---|---|---|---|"]
    study = load("traps_float64.json")
    for r in study["rows"]:
        cap = "none (the paper)" if r["cap"] is None else f"{r['cap']:,}"
        trapped = str(r["trapped_seeds"])
        if r["trapped_seeds"]:
            capped = sorted(r["per_seed"]["capped_episodes"], reverse=True)
            stuck = capped[:r["trapped_seeds"]]
            trapped += (f" ({min(stuck):,}-{max(stuck):,} capped episodes; the next seed: "
                        f"{capped[r['trapped_seeds']]:,})")
        lines.append(f"| {cap} | {trapped} | {r['seeds_with_1000_capped']} | "
                     f"{r['median_last_mean']:.1f} / {steps_text(r['worst_last_mean'])} | "
                     f"{r['longest_episode']:,} | {r['most_steps_one_seed']:,} | "
                     f"{r['total_steps'] / 1e6:.1f}M |")
    return "\n".join(lines)


def _loops() -> dict:
    return load("benchmark_loops.json")


def _sweep_rate(learner: str) -> float:
    return next(s for s in _loops()["loops_sweep"]
                if s["learner"] == learner)["useful_steps_per_second"]


def loop_ratio(learner: str) -> float:
    """The engine's best one-lane step over the loop's best: < 1 is faster than the loop."""
    return _loops()["loops"][learner]["ratio_best"]


def sweep_over_loop(learner: str) -> float:
    """The 1000-lane sweep's useful steps a second over one loop core's steps a second."""
    return _sweep_rate(learner) * min(_loops()["loops"][learner]["loop_ns"]) / 1e9


def rounds_text(values) -> str:
    """The best round, and every round in brackets."""
    return f"{min(values):.0f} ({', '.join(f'{v:.0f}' for v in values)})"


def loops_table() -> str:
    """docs/speed.md's table of the engine against the numba loops:
    results/benchmark_loops.json."""
    loops = _loops()["loops"]
    lines = ["| learner | engine, one lane: ns a step | numba loop: ns a step | engine / loop "
             "| 1000-lane sweep, both cores / one loop core | last 100 episodes a seed: "
             "engine / loop, mean (median) | Mann-Whitney p |",
             "|---|---|---|---|---|---|---|"]
    for learner in ("il", "2observe"):
        r, v = loops[learner], loops[learner]["validation"]
        lines.append(f"| {learner} | {rounds_text(r['engine_ns'])} | {rounds_text(r['loop_ns'])} "
                     f"| {loop_ratio(learner):.2f}x | "
                     f"{sweep_over_loop(learner):.2f}x | {v['engine_mean']:.1f} "
                     f"({v['engine_median']:.1f}) / {v['loop_mean']:.1f} ({v['loop_median']:.1f}) "
                     f"| {v['mann_whitney_p']:.2f} |")
    return "\n".join(lines)


def _paper_row(name: str, learner: str) -> dict:
    return next(r for r in load("paper.json")["rows"]
                if (r["map"], r["learner"]) == (name, learner))


def _trap_row(cap) -> dict:
    return next(r for r in load("traps_float64.json")["rows"] if r["cap"] == cap)


# Numbers quoted inside sentences.
NUMBERS = {
    "paper_wall": lambda: f"{load('paper_run.json')['wall_seconds']:.0f} s",
    "paper_longest_2observe": lambda: f"{_paper_row('two_robot', '2observe')['longest_episode'] / 1e6:.0f}-million",
    "trap_longest": lambda: f"{_trap_row(None)['longest_episode'] / 1e6:.1f} million",
    "trap_cost": lambda: f"{_trap_row(10000)['total_steps'] / _trap_row(None)['total_steps']:.1f}x",
    "n_agents_longest_2observe": lambda: f"{_longest_pilot('2observe') / 1e6:.0f} million",
    "loop_il": lambda: f"{loop_ratio('il'):.2f}x",
    "loop_2observe": lambda: f"{loop_ratio('2observe'):.2f}x",
    "sweep_loop_il": lambda: f"{sweep_over_loop('il'):.2f}x",
    "sweep_loop_2observe": lambda: f"{sweep_over_loop('2observe'):.2f}x",
    "loop_il_ns": lambda: f"{min(_loops()['loops']['il']['loop_ns']):.0f} ns",
    "serial_il_maps": speed_quotes.serial_il_range,
    "serial_maps": speed_quotes.serial_range,
    "agents_il_3": lambda: speed_quotes.agents_step("il", 3),
    "agents_2observe_3": lambda: speed_quotes.agents_step("2observe", 3),
    "agents_il_4": lambda: speed_quotes.agents_step("il", 4),
    "agents_2observe_4": lambda: speed_quotes.agents_step("2observe", 4),
    "env_rate": speed_quotes.env_rate_two_agents,
}


def _longest_pilot(program: str) -> int:
    """The longest episode an unfinished n-agent pilot of ``program`` reached."""
    pilots = load("n_agents/pilots.json")["programs"]
    return max(p["longest_episode"] for p in pilots
               if p["learner"] == program and not p["finished"])


def suite_pilots_table() -> str:
    """docs/suite.md's table of the suite's pilots that took at least 10 s: results/suite/
    pilots.json (scripts/pilot_table.py)."""
    summary = load("suite/suite.json")
    return pilot_table.markdown(load("suite/pilots.json"), summary["maps"], min_seconds=10.0)


def marl_learners_table() -> str:
    """docs/speed.md's table of the deep learners' throughput and compile times:
    results/benchmark_marl.json (scripts/benchmark.py --parts marl)."""
    rows = load("benchmark_marl.json")["marl"]["learners"]
    lines = ["| learner | environment steps a second | compile s |", "|---|---|---|"]
    lines += [f"| {r['learner'].upper()} | {r['env_steps_per_second'] / 1e3:,.0f}k | "
              f"{r['compile_seconds']:.1f} |" for r in rows]
    return "\n".join(lines)


QUOTES = {"speed_targets": speed_quotes.targets_table, "speed_maps": speed_quotes.maps_table,
          "paper": paper_table, "suite": suite_table, "suite_greedy": suite_greedy_table,
          "n_agents": n_agents_table, "deep": deep_table, "cq_table1": cq_table,
          "traps": traps_table, "loops": loops_table, "suite_pilots": suite_pilots_table,
          "marl_learners": marl_learners_table,
          **NUMBERS}


def documents(root: Path = ROOT) -> list[Path]:
    return sorted({p for pattern in DOCUMENTS for p in root.glob(pattern)})


def rewrite(text: str) -> tuple[str, list[str]]:
    """``text`` with every quote written from its file, and the names of those that changed
    (an unknown name raises KeyError)."""
    changed = []

    def block(match):
        indent = match["indent"]
        fresh = "".join(f"{indent}{line}\n" for line in QUOTES[match["name"]]().split("\n"))
        if fresh != match["text"]:
            changed.append(match["name"])
        return f"{indent}{match['head']}{fresh}{indent}<!-- end -->"

    def inline(match):
        fresh = QUOTES[match["name"]]()
        if fresh != match["text"]:
            changed.append(match["name"])
        return match.group(1) + fresh + match.group(4)

    return INLINE.sub(inline, BLOCK.sub(block, text)), changed


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="rewrite the quotes in place")
    args = parser.parse_args(argv)
    stale = []
    for path in documents():
        text = path.read_text()
        fresh, changed = rewrite(text)
        stale += [f"{path.relative_to(ROOT)}: {name}" for name in changed]
        if args.write and fresh != text:
            path.write_text(fresh)
    verb = "rewritten" if args.write else "differ from their files"
    for line in stale:
        print(f"{line} {verb}", file=sys.stderr)
    return 1 if stale and not args.write else 0


if __name__ == "__main__":
    sys.exit(main())
