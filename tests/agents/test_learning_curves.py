"""Learning-curve rows (wall time across resumes) and the median-over-seeds summary."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agents.sb3.curve import LearningCurve, plot_seed_curves, seed_curve_summary


def _run(tmp_path: Path, name: str, rows: list[tuple[int, float, float]]) -> Path:
    run = tmp_path / name
    run.mkdir()
    lines = [
        "source,timesteps,episodes,mean_return,success_rate,cost_rate,lagrange_lambda,wall_time_s"
    ]
    lines += [f"eval,{t},10,1.0,{s},0.0,,{w}" for t, s, w in rows]
    lines += ["train,100,3,9.0,1.0,0.5,0.1,1.0"]  # a train row: not part of the eval summary
    (run / "learning_curve.csv").write_text("\n".join(lines) + "\n")
    return run


def test_wall_time_grows_and_continues_after_a_resume(tmp_path: Path) -> None:
    path = tmp_path / "learning_curve.csv"
    curve = LearningCurve(path, resume=False)
    curve.drop_after(-1)
    curve.append({"source": "train", "timesteps": 10})
    curve.append({"source": "train", "timesteps": 20})
    first, second = (float(r["wall_time_s"]) for r in curve.rows)
    assert 0.0 <= first <= second
    curve.rows[-1]["wall_time_s"] = 500.0  # as if the first run trained for 500 s
    curve.append({"source": "train", "timesteps": 30})
    resumed = LearningCurve(path, resume=True)
    resumed.drop_after(20)  # the checkpoint was at step 20
    resumed.append({"source": "train", "timesteps": 30})
    assert [float(r["timesteps"]) for r in resumed.rows] == [10, 20, 30]
    assert float(resumed.rows[-1]["wall_time_s"]) >= 500.0


def test_seed_summary_is_the_median_and_range_at_common_steps(tmp_path: Path) -> None:
    runs = [
        _run(tmp_path, "a", [(100, 0.2, 10.0), (200, 0.6, 20.0), (300, 0.9, 30.0)]),
        _run(tmp_path, "b", [(100, 0.4, 12.0), (200, 0.8, 22.0)]),
        _run(tmp_path, "c", [(100, 0.0, 14.0), (200, 0.7, 30.0)]),
    ]
    summary = seed_curve_summary(runs, "success_rate")
    assert summary["timesteps"] == [100.0, 200.0]  # 300 is missing from b and c
    assert summary["median"] == pytest.approx([0.2, 0.7])
    assert summary["low"] == pytest.approx([0.0, 0.6])
    assert summary["high"] == pytest.approx([0.4, 0.8])
    assert summary["wall_time_s"] == pytest.approx([12.0, 22.0])
    two = seed_curve_summary(runs[:2], "success_rate")
    assert two["median"] == pytest.approx([0.3, 0.7])
    out = plot_seed_curves({"PPO": runs, "one": runs[:1]}, tmp_path / "c.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match=r"learning_curve\.csv"):
        seed_curve_summary([tmp_path / "missing"], "success_rate")
    assert math.isnan(seed_curve_summary([runs[0]], "lagrange_lambda")["median"][0])
