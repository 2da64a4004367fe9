"""The ``fbg`` command line and the example scripts, run as a user would."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.cli import SUBCOMMANDS, main

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env
    )


def test_help_lists_every_subcommand(capsys) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in SUBCOMMANDS:
        assert name in out


def test_unknown_subcommand_fails_clearly(capsys) -> None:
    assert main(["fly"]) == 2
    assert "unknown subcommand 'fly'" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_every_subcommand_has_help(name: str) -> None:
    result = _run("-m", "agents.cli", name, "--help", timeout=120)
    assert result.returncode == 0, result.stderr
    assert "usage" in result.stdout.lower()


def test_render_rejects_an_impossible_bend() -> None:
    result = _run("-m", "agents.cli", "render", "--bend-deg", "400")
    assert result.returncode != 0 and "bend-deg" in result.stderr


def test_render_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "k.png"
    result = _run(
        "-m", "agents.cli", "render", "--out", str(out), "--width", "160", "--height", "120"
    )
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_random_agent_example_runs() -> None:
    result = _run("examples/random_agent.py", "--steps", "20")
    assert result.returncode == 0, result.stderr
    assert "return" in result.stdout


def test_record_episode_example_writes_a_gif(tmp_path: Path) -> None:
    out = tmp_path / "ep.gif"
    result = _run("examples/record_episode.py", "--out", str(out), "--steps", "6", "--every", "3")
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:6] in (b"GIF89a", b"GIF87a")


def test_plot_strains_example_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "s.png"
    result = _run("examples/plot_strains.py", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reachability_table_example_prints_every_group(tmp_path: Path) -> None:
    csv_path, plot = tmp_path / "r.csv", tmp_path / "r.png"
    result = _run(
        "examples/reachability_table.py", "--anatomies", "1", "--workers", "1",
        "--csv", str(csv_path), "--plot", str(plot),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    rows = [line for line in result.stdout.splitlines() if line.startswith("| ")][1:]
    assert [row.split("|")[1].strip() for row in rows] == ["upper", "middle", "lower", "all"]
    # seed 0: all three upper calyces reached under the limit
    assert "| upper | 3 | 100 % | 100 % | 100.0 % |" in result.stdout
    assert len(csv_path.read_text().splitlines()) == 1 + 9  # header and one row per target
    assert plot.stat().st_size > 0


def test_compare_learning_curves_example_writes_a_png(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "learning_curve.csv").write_text(
        "source,timesteps,episodes,mean_return,success_rate,cost_rate,lagrange_lambda\n"
        "eval,100,5,1.0,0.2,0.1,\neval,200,5,2.0,0.4,0.0,\n"
    )
    out = tmp_path / "c.png"
    result = _run("examples/compare_learning_curves.py", f"mine={run}", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    missing = _run("examples/compare_learning_curves.py", str(tmp_path / "nope"))
    assert missing.returncode != 0 and "learning_curve.csv" in missing.stderr


def test_cli_backend_flags_are_checked(capsys, monkeypatch, tmp_path) -> None:
    from agents.ablation import main_ablate
    from agents.sb3 import main_train_agent
    from estimators.data import main_dataset

    out = ["--out", str(tmp_path / "x")]
    for entry, argv in (
        (main_ablate, ["--ray-address", "10.0.0.5:6379", *out]),
        (main_dataset, ["static", "--ray-address", "10.0.0.5:6379", *out]),
        (main_train_agent, ["--seeds", "0", "--ray-address", "10.0.0.5:6379", *out]),
    ):
        with pytest.raises(SystemExit):
            entry(argv)
        assert "needs backend 'ray'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_train_agent(["--backend", "ray", *out])
    assert "give --seeds" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_train_agent(["--seeds", "1", "1", "--timesteps", "64", *out])
    assert "distinct" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_train_agent(["--seed", "1", "--seeds", "2", *out])
    assert "not allowed with" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(SystemExit):
        main_ablate(["--backend", "ray", *out])
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing ran


def test_errors_by_contact_count_example_scores_the_oracle_at_zero() -> None:
    import importlib.util

    path = ROOT / "examples" / "errors_by_contact_count.py"
    spec = importlib.util.spec_from_file_location("errors_by_contact_count", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    steps = example.contact_steps("oracle", episodes=1, seed=0, max_steps=60, progress=False)
    count, located = steps["count"], ~np.isnan(steps["to_dominant_mm"])
    assert len(count) == 60 and (count >= 2).any() and located.any()
    # The oracle reports the dominant contact's force and place: its errors are zero, on every
    # step it should report (a dominant contact above the 20 mN threshold) and only those.
    np.testing.assert_array_equal(steps["force_error_mn"], 0.0)
    np.testing.assert_array_equal(steps["to_dominant_mm"][located], 0.0)
    np.testing.assert_array_equal(located, steps["dominant_n"] > 0.02)
    assert np.all(steps["to_nearest_mm"][located] <= steps["to_dominant_mm"][located])
    assert np.all(steps["dominant_n"] <= steps["total_n"] + 1e-12)
    assert np.all(steps["dominant_n"][count == 0] == 0.0)
    lines = example.table(steps).splitlines()
    assert [line.split()[0] for line in lines[1:]] == ["0", "1", "2", ">=", "in"]
    assert int(lines[-1].split()[2]) == int((count > 0).sum())
    result = _run("examples/errors_by_contact_count.py", "--estimator", "nope")
    assert result.returncode == 2 and "--estimator must be one of" in result.stderr
