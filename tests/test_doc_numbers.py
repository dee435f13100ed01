"""Every result README and docs quote is its file's number (scripts/doc_numbers.py)."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("doc_numbers", ROOT / "scripts" / "doc_numbers.py")
doc_numbers = importlib.util.module_from_spec(spec)
spec.loader.exec_module(doc_numbers)


@pytest.mark.parametrize("path", doc_numbers.documents(), ids=lambda p: p.name)
def test_every_quote_is_its_files_number(path):
    _, changed = doc_numbers.rewrite(path.read_text())
    assert changed == [], (f"{path.name}: {', '.join(changed)} differ from their files; "
                           f"run python scripts/doc_numbers.py --write")


def test_every_quote_is_used_and_readme_quotes_each_headline_table():
    texts = "".join(p.read_text() for p in doc_numbers.documents())
    used = set(re.findall(r"<!-- (?:from|n): ([\w.]+) -->", texts))
    assert used == set(doc_numbers.QUOTES)
    readme = (ROOT / "README.md").read_text()
    for name in ("paper", "suite", "n_agents", "deep", "cq_table1"):
        assert f"<!-- from: {name} -->" in readme


def test_a_number_edited_by_hand_fails_and_write_restores_it():
    readme = (ROOT / "README.md").read_text()
    block = readme[readme.index("<!-- from: paper -->"):readme.index("<!-- end -->")]
    edited = readme.replace(block, block.replace("[44.7, 52.8]", "[44.7, 52.9]", 1))
    assert edited != readme
    fresh, changed = doc_numbers.rewrite(edited)
    assert changed == ["paper"] and fresh == readme
    inline = readme.replace("<!-- n: trap_longest -->8.7 million", "<!-- n: trap_longest -->9 million")
    assert doc_numbers.rewrite(inline)[1] == ["trap_longest"]


def test_rounding_is_from_the_raw_value():
    # 18.446 is 18.4 at one decimal, not 18.5 by way of a rounded 18.45.
    assert f"{18.446:.1f}" == "18.4"
    assert doc_numbers.steps_text(18.446) == "18.4"
    assert doc_numbers.steps_text(3349.4) == "3,349" and doc_numbers.values_text(146_410_000) == "146M"


def test_the_check_command_exits_zero_on_the_committed_files():
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "doc_numbers.py")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
