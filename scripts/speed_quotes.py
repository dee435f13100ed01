"""docs/speed.md's quotes of results/benchmark.json (scripts/doc_numbers.py's QUOTES): the
targets table and the per-map step table, each figure its file's."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LEARNERS = ("il", "js", "mmdp", "2observe")


def _benchmark() -> dict:
    return json.loads((ROOT / "results" / "benchmark.json").read_text())


def _sweep(learner: str) -> dict:
    return next(s for s in _benchmark()["sweep"] if s["learner"] == learner)


def _us(value: float, decimals: int | None = None) -> str:
    """A step's microseconds as the tables show them: 2 decimals below 1, 1 below 10."""
    if decimals is None:
        decimals = 2 if value < 1 else 1 if value < 10 else 0
    return f"{value:.{decimals}f}"


def targets_table() -> str:
    """The speed issue's targets (its own figures in the second column) against the file."""
    bench = _benchmark()
    latency = " / ".join(_us(bench["latency"][f"{k} float64"]["us_per_step"]) for k in LEARNERS)
    latency32 = " / ".join(_us(bench["latency"][f"{k} float32"]["us_per_step"])
                           for k in LEARNERS)
    il, two = _sweep("il"), _sweep("2observe")
    kernels = " / ".join(str(sum(bench["kernels"][k]["step_kernels_16"].values()))
                         for k in LEARNERS)
    one_kernel = all(bench["kernels"][k]["one_kernel_16"] for k in LEARNERS)

    def sweep(s):
        return (f"{s['useful_steps_per_second'] / 1e6:.1f}M, compile {s['compile_seconds']:.1f} s "
                f"({s['useful_steps_per_second_with_compile'] / 1e6:.1f}M counting it), "
                f"utilisation {s['utilisation']:.2f}")
    rows = [
        ("one lane's step (1 seed x 3,000 episodes, cap 10,000, float64, `--parts latency`): il "
         "<= 0.6 us, js and mmdp <= 1, 2observe <= 2", "4.3 us il, 8.1 us 2observe",
         f"{latency} us (float32 {latency32})"),
        ("1000-lane sweep (10 alphas x 10 epsilons x 10 seeds, 300 episodes, cap 10,000, 2 "
         "workers, a new compile cache), useful steps/s past the compile wait: il >= 11M",
         "5.7M, utilisation 0.69", sweep(il)),
        ("the same, 2observe >= 4.5M", "0.93M, 0.65", sweep(two)),
        ("compile <= 5 s cold per program at 1000 lanes (the slowest worker's wait)",
         "6.1 s il, 13.4 s 2observe",
         f"il {il['compile_seconds']:.1f} s, 2observe {two['compile_seconds']:.1f} s"),
        ("kernels a step at 16 lanes: <= 8 (il, js, mmdp), <= 16 (2observe)",
         "32 il, 63 2observe",
         ("every CPU block is one kernel" if one_kernel else "not every block is one kernel")
         + f" (the thunk runtime's count of a 16-lane step with its scatters kept: {kernels})"),
        ("the paper grid (`--parts grid`, one process) <= 10 minutes", "2,453 s",
         f"{bench['grid_cold']['wall_seconds']:.0f} s cold, "
         f"{bench['grid_warm']['wall_seconds']:.0f} s warm")]
    lines = ["| target | when the issue was filed | results/benchmark.json |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def maps_table() -> str:
    """One step per map: per learner the range over the bundled maps of the file's maps part."""
    maps = _benchmark()["maps"]
    rows = (("1 lane alone", "us_per_step_1", 2),
            ("per lane in a serial chunk of 32", "us_per_step_serial_32", 3),
            ("16 lanes (one kernel)", "us_per_step_16", None),
            ("256 lanes (thunk runtime; a GPU's chunk)", "us_per_step_256", None))
    lines = ["| | " + " | ".join(LEARNERS) + " |", "|---" * (len(LEARNERS) + 1) + "|"]
    for label, key, decimals in rows:
        cells = []
        for learner in LEARNERS:
            values = [row[key] for name, row in maps.items() if name.split()[1] == learner]
            cells.append(f"{_us(min(values), decimals)}-{_us(max(values), decimals)}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def serial_il_range() -> str:
    values = [row["us_per_step_serial_32"] for name, row in _benchmark()["maps"].items()
              if name.split()[1] == "il"]
    return f"{min(values):.3f}-{max(values):.3f} us"


def serial_range() -> str:
    """Per lane in a serial chunk, from il's fastest map to 2observe's slowest."""
    maps = _benchmark()["maps"]
    values = [row["us_per_step_serial_32"] for row in maps.values()]
    return f"{min(values):.2f}-{max(values):.2f} us"


def _agents() -> dict:
    return json.loads((ROOT / "results" / "benchmark_agents.json").read_text())


def agents_step(learner: str, agents: int) -> str:
    return f"{_agents()['agents_one_lane'][f'{learner} {agents}']['us_per_step']:.2f} us"


def env_rate_two_agents() -> str:
    """The JaxMARL environment's steps a second on the two-agent maps, lowest to highest."""
    rates = [e["env_steps_per_second"] for e in _agents()["marl"]["env"] if e["agents"] == 2]
    return f"{min(rates) / 1e6:.0f}-{max(rates) / 1e6:.0f}M"
