"""What XLA made of a block, read from its compiled text: a deterministic measure for tests
and the benchmark, where a time is not. A diagnostic of the engine, not a part of it.

On XLA:CPU's thunk runtime every kernel of a step has a launch cost whatever the
batch, so at small batches their count is the step's cost; a block compiled into one
function (a "small call", ``twoobserve_jax.primitives.backend``) launches none per step.
"""

from __future__ import annotations

import re
from collections import Counter

from twoobserve_jax.engine.lanes import BLOCK_STEPS

# Instructions of a compiled loop body that launch no kernel of their own.
_FREE_OPS = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant"}


def _computations(text: str) -> dict[str, list[str]]:
    """A compiled HLO text's computations: name -> instruction lines."""
    bodies, name, lines = {}, None, []
    for line in text.splitlines():
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) \(.*\{$", line)
        if head:
            name, lines = head.group(1), []
        elif line.startswith("}"):
            if name:
                bodies[name] = lines
            name = None
        elif name:
            lines.append(line)
    return bodies


def _scan_loops(text: str) -> list[str]:
    """The bodies of the scan over a block's steps: the while loops of BLOCK_STEPS trips (the
    random words' generator may have short loops of its own)."""
    loops = re.findall(r"while\(.*?body=%?([\w.\-]+).*?"
                       r"\"known_trip_count\":\{\"n\":\"(\d+)\"", text)
    return [body for body, trips in loops if int(trips) == BLOCK_STEPS] \
        or re.findall(r"while\(.*?body=%?([\w.\-]+)", text)


def _one_kernel(text: str, bodies: dict[str, list[str]], scans: set[str]) -> bool:
    """Whether a compiled block's scan (``scans``, its loop bodies; ``bodies``: the text's
    computations) sits inside a "small call" (one function)."""
    hoisted = set(re.findall(r"to_apply=%?([\w.\-]+)[^\n]*xla_cpu_small_call=\"true\"", text))
    return any(any(f"body=%{scan}" in line or f"body={scan}" in line
                   for line in bodies.get(call, []) for scan in scans) for call in hoisted)


def block_in_one_kernel(program, size: int) -> bool:
    """Whether XLA:CPU compiled the scan of a chunk of ``size`` lanes into one function."""
    text = program.executable(size).as_text()
    return _one_kernel(text, _computations(text), set(_scan_loops(text)))


def step_kernels(program, size: int) -> dict[str, int]:
    """The kernels one step of a chunk of ``size`` lanes launches, by kind ({"fusion": 20,
    "copy": 10, ...}), read from the body of the scan over a block's steps; {} for a block in
    one kernel."""
    text = program.executable(size).as_text()
    bodies, scans = _computations(text), set(_scan_loops(text))
    if _one_kernel(text, bodies, scans):
        return {}
    best: Counter = Counter()
    for body in scans:
        ops = Counter(m.group(1) for m in (
            re.match(r"\s*(?:ROOT )?%?[\w.\-]+ = .*? ([a-z][\w\-]*)\(", line)
            for line in bodies.get(body, [])) if m and m.group(1) not in _FREE_OPS)
        if sum(ops.values()) > sum(best.values()):
            best = ops
    return dict(best)
