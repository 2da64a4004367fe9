"""The README's Python snippets run as written (a user copies them first)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_readme_has_python_snippets() -> None:
    assert len(SNIPPETS) >= 3


def run_snippet(index: int, capsys) -> list[str]:
    exec(compile(SNIPPETS[index], f"README.md snippet {index}", "exec"), {"__name__": "__readme__"})
    return capsys.readouterr().out.splitlines()


def test_quick_start_prints_the_reward_terms_cost_and_force_of_each_step(capsys) -> None:
    lines = run_snippet(0, capsys)
    assert len(lines) == 100  # one line per step
    for line in lines:
        terms_text, cost, force = line.rsplit(" ", 2)
        terms = ast.literal_eval(terms_text)
        assert set(terms) == {"progress", "force_penalty", "success", "time"}
        # the documented task: cost 1 exactly when the contact force exceeds 0.5 N
        assert float(cost) == (1.0 if float(force) > 0.5 else 0.0)
        assert terms["time"] == -0.01
        assert terms["force_penalty"] == pytest.approx(-2.0 * max(0.0, float(force) - 0.5))


def test_vector_env_snippet_prints_batched_shapes_and_cost_masks(capsys) -> None:
    (line,) = run_snippet(1, capsys)
    assert line.startswith("(4, 31) (4,) [")  # observations (N, 31), rewards (N,), costs
    assert line.endswith("[ True  True  True  True]")  # every sub-env reported its cost


def test_controller_snippet_prints_the_outcome(capsys) -> None:
    (line,) = run_snippet(2, capsys)
    success, force = line.split(" ")
    assert success in ("True", "False") and float(force) >= 0.0
