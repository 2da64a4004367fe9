"""The ablation sweep on a tiny grid: reports, resume, paired seeds and argument errors."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

from agents import ablation
from agents.ablation import build_cells, main_ablate, run_ablation

GRID = {"estimators": ["oracle", "model"], "seeds": [3, 4], "max_steps": 5}


def test_tiny_sweep_reports_and_resume(tmp_path: Path) -> None:
    result = run_ablation(out_dir=tmp_path, workers=1, **GRID)
    assert len(result["computed"]) == 4
    rows = {r["estimator"]: r for r in result["rows"]}
    assert set(rows) == {"oracle", "model"} and rows["oracle"]["episodes"] == 2
    assert rows["oracle"]["tip_error_mm"] == pytest.approx(0.0, abs=1e-6)
    # each row is the mean of its episodes; an episode's fraction counts steps of its 5
    model_records = [r for r in result["records"] if r["estimator"] == "model"]
    assert len(model_records) == 2 and all(r["steps"] == 5 for r in model_records)
    for r in model_records:
        assert r["over_limit_fraction"] * 5 == pytest.approx(round(r["over_limit_fraction"] * 5))
    assert rows["model"]["over_limit_fraction"] == pytest.approx(
        sum(r["over_limit_fraction"] for r in model_records) / 2
    )
    # paired: the same anatomy/target per seed for every estimator
    by_seed: dict[int, set] = {}
    for r in result["records"]:
        by_seed.setdefault(r["seed"], set()).add((r["anatomy"], r["target"]))
    assert all(len(v) == 1 for v in by_seed.values())
    md = (tmp_path / "ablation.md").read_text()
    assert "| scripted | oracle | 2 |" in md and "| scripted | model | 2 |" in md
    with open(tmp_path / "ablation.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 2 and "success_lo" in table[0]
    assert (tmp_path / "ablation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    cells = sorted((tmp_path / "cells").glob("*.json"))
    assert len(cells) == 4
    stamps = {p.name: os.stat(p).st_mtime_ns for p in cells}
    removed = cells[1]
    removed.unlink()
    again = run_ablation(out_dir=tmp_path, workers=1, **GRID)
    assert again["computed"] == [removed.stem]
    for p in cells:
        if p != removed:
            assert os.stat(p).st_mtime_ns == stamps[p.name]  # untouched
    assert json.loads(removed.read_text())["seed"] in (3, 4)
    # a corrupt cell file is recomputed, not trusted
    removed.write_text("{not json")
    assert run_ablation(out_dir=tmp_path, workers=1, **GRID)["computed"] == [removed.stem]


def test_target_group_draws_paired_reachable_targets(tmp_path: Path) -> None:
    import numpy as np

    from fbg_env.anatomy.clinical_kidney import sample_kidney
    from fbg_env.anatomy.reachability import reachable_targets

    result = run_ablation(
        ["oracle"], seeds=[0, 1, 2, 5], max_steps=2, anatomies=2, out_dir=tmp_path,
        target_group="reachable",
    )  # fmt: skip
    allowed = {
        a: set(reachable_targets(sample_kidney(np.random.default_rng(a))).tolist())
        for a in range(2)
    }
    for record in result["records"]:
        assert record["target_group"] == "reachable"
        assert record["target"] in allowed[record["anatomy"]]
    assert all("__reachable__" in key for key in result["computed"])
    # "any" is a different cell set (keys without the group) and may draw other calyces
    wider = run_ablation(
        ["oracle"],
        seeds=[0, 1, 2, 5],
        max_steps=2,
        anatomies=2,
        out_dir=tmp_path,
        target_group="any",
    )
    assert len(wider["computed"]) == 4
    with pytest.raises(ValueError, match="target_group"):
        run_ablation(["oracle"], seeds=[0], out_dir=tmp_path, target_group="renal")


def test_report_only_merges_sweeps_and_refuses_mixed_groups(tmp_path: Path, capsys) -> None:
    run_ablation(["model"], seeds=[1], max_steps=2, out_dir=tmp_path)
    run_ablation(["oracle"], seeds=[1, 2], max_steps=2, out_dir=tmp_path)
    assert main_ablate(["--report-only", "--out", str(tmp_path)]) == 0
    table = capsys.readouterr().out
    lines = [line for line in table.splitlines() if line.startswith("| scripted")]
    # both sweeps, in registry order (oracle before model), with their own episode counts
    assert lines[0].startswith("| scripted | oracle | 2 |")
    assert lines[1].startswith("| scripted | model | 1 |")
    assert "| scripted | oracle | 2 |" in (tmp_path / "ablation.md").read_text()
    run_ablation(["oracle"], seeds=[1], max_steps=2, out_dir=tmp_path, target_group="upper")
    with pytest.raises(SystemExit):
        main_ablate(["--report-only", "--out", str(tmp_path)])
    assert "mixes target groups" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_ablate(["--report-only", "--out", str(tmp_path / "empty")])
    assert "no finished cells" in capsys.readouterr().err


def test_anatomy_seed_is_part_of_the_cell(tmp_path: Path) -> None:
    """Unseen anatomies (``anatomy_seed``) are their own cells: different keys, and the
    episode's anatomy comes from that seed."""
    default = run_ablation(["oracle"], seeds=[0], max_steps=1, out_dir=tmp_path)
    unseen = run_ablation(["oracle"], seeds=[0], max_steps=1, out_dir=tmp_path, anatomy_seed=100)
    assert default["computed"] == ["scripted__oracle__seed0"]
    assert unseen["computed"] == ["scripted__oracle__anatomy100__seed0"]
    assert unseen["records"][0]["cell"]["anatomy_seed"] == 100
    with pytest.raises(ValueError, match="anatomy_seed"):
        run_ablation(["oracle"], seeds=[0], out_dir=tmp_path, anatomy_seed=-1)


def test_scripted_skips_raw() -> None:
    cells = build_cells(["raw", "oracle"], ["scripted", "policy.zip"], [0])
    pairs = {(c.controller, c.estimator) for c in cells}
    assert ("scripted", "raw") not in pairs and ("policy.zip", "raw") in pairs


def test_bad_arguments(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        main_ablate(["--estimators", "nope", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert "unknown estimator" in err and "oracle" in err
    with pytest.raises(SystemExit):
        main_ablate(["--episodes", "-1", "--out", str(tmp_path)])
    assert "non-negative" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_ablate(["--policy", str(tmp_path / "missing.zip"), "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main_ablate(["--target-group", "renal", "--out", str(tmp_path)])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(ValueError, match="valid names"):
        run_ablation(["nope"], out_dir=tmp_path)
    with pytest.raises(ValueError, match="episodes"):
        run_ablation(["oracle"], episodes=-1, out_dir=tmp_path)


def test_cli_entry_and_bootstrap(tmp_path: Path, capsys) -> None:
    from agents.cli import SUBCOMMANDS

    assert "ablate" in SUBCOMMANDS
    code = main_ablate(
        [
            "--estimators",
            "oracle",
            "--seeds",
            "0",
            "--max-steps",
            "3",
            "--workers",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0 and "| scripted | oracle | 1 |" in capsys.readouterr().out
    mean, low, high, n = ablation.bootstrap_ci([0.0, 1.0, 1.0, 0.0])
    # resampled means of four 0/1 values are multiples of 1/4, spread on both sides of 0.5
    assert mean == 0.5 and n == 4
    assert low in (0.0, 0.25) and high in (0.75, 1.0)
    assert ablation.bootstrap_ci([0.3, 0.3, 0.3])[:3] == pytest.approx((0.3, 0.3, 0.3))
    assert ablation.bootstrap_ci([float("nan")])[3] == 0


def test_results_do_not_depend_on_the_worker_count(tmp_path: Path) -> None:
    grid = {"estimators": ["oracle"], "seeds": [3, 4], "max_steps": 4}
    one = run_ablation(out_dir=tmp_path / "one", workers=1, **grid)
    two = run_ablation(out_dir=tmp_path / "two", workers=2, **grid)

    def comparable(records):  # NaN-aware; the wall time is the one field allowed to differ
        return [json.dumps({k: v for k, v in r.items() if k != "wall_time_s"}) for r in records]

    assert len(one["records"]) == 2
    assert comparable(one["records"]) == comparable(two["records"])
    assert one["table"] == two["table"]
