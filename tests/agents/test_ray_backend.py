"""``--backend ray``: the same results as the local backend (ablation CSV, data set bitwise,
trained weights), resume across backends, failing cells named. All tests share one private
local Ray instance (2 CPUs, localhost only), started here and shut down after the module."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from agents import ablation
from agents.ablation import main_ablate, run_ablation

# CI installs the ray extra: there a missing Ray is a failure, not a skip.
ray = pytest.importorskip("ray") if not os.environ.get("CI") else __import__("ray")

GRID = {"estimators": ["oracle", "model"], "seeds": [3, 4], "max_steps": 5}
ABLATE = [
    "--quick",
    "--estimators",
    "oracle",
    "model",
    "--no-shipped-policies",
    "--episodes",
    "2",
    "--max-steps",
    "5",
]


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    """One Ray instance for the module; map_unordered uses a connection it finds open."""
    assert not ray.is_initialized()
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        logging_level="warning",
    )
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_ablation(tmp_path_factory) -> Path:
    """The reference: the small ``--quick`` sweep run locally in this process."""
    out = tmp_path_factory.mktemp("local_ablation")
    assert main_ablate([*ABLATE, "--workers", "1", "--no-progress", "--out", str(out)]) == 0
    return out


def _without_wall_time(cell_dir: Path) -> dict[str, dict]:
    records = {p.stem: json.loads(p.read_text()) for p in sorted(cell_dir.glob("*.json"))}
    for record in records.values():
        record.pop("wall_time_s")
    return records


def test_ablate_on_ray_writes_the_local_csv(local_ablation: Path, tmp_path: Path, capsys) -> None:
    assert main_ablate([*ABLATE, "--backend", "ray", "--no-progress", "--out", str(tmp_path)]) == 0
    assert "computed 4 new cell(s)" in capsys.readouterr().out
    for name in ("ablation.csv", "ablation.md"):
        assert (tmp_path / name).read_bytes() == (local_ablation / name).read_bytes(), name
    ray_cells = _without_wall_time(tmp_path / "cells")
    assert len(ray_cells) == 4
    assert json.dumps(ray_cells) == json.dumps(_without_wall_time(local_ablation / "cells"))


def test_an_interrupted_sweep_resumes_with_only_the_unfinished_cells(
    tmp_path: Path, monkeypatch
) -> None:
    """The driver dies after storing k cells (here: KeyboardInterrupt from its k+1-th write);
    a rerun, on either backend, runs exactly the cells without a file."""
    store = ablation._store_cell
    keys = [c.key for c in ablation.build_cells(GRID["estimators"], ["scripted"], GRID["seeds"])]

    def interrupt_after(k: int) -> list[str]:
        stored: list[str] = []

        def store_then_die(path: Path, record: dict) -> None:
            if len(stored) == k:
                raise KeyboardInterrupt
            store(path, record)
            stored.append(path.stem)

        monkeypatch.setattr(ablation, "_store_cell", store_then_die)
        return stored

    def finished() -> set[str]:
        return {p.stem for p in (tmp_path / "cells").glob("*.json")}

    first = interrupt_after(1)
    with pytest.raises(KeyboardInterrupt):
        run_ablation(out_dir=tmp_path, backend="ray", progress=False, **GRID)
    assert finished() == set(first) and len(first) == 1
    assert not list((tmp_path / "cells").glob(".*.tmp"))  # no half-written cell
    second = interrupt_after(1)  # resumed locally, interrupted again
    with pytest.raises(KeyboardInterrupt):
        run_ablation(out_dir=tmp_path, workers=1, progress=False, **GRID)
    assert finished() == set(first + second) and len(second) == 1 and second != first
    monkeypatch.setattr(ablation, "_store_cell", store)
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cells").glob("*.json")}
    done = run_ablation(out_dir=tmp_path, backend="ray", progress=False, **GRID)
    assert sorted(done["computed"]) == sorted(set(keys) - set(first + second))
    assert len(done["computed"]) == 2 and finished() == set(keys)
    for path in (tmp_path / "cells").glob("*.json"):
        if path.name in stamps:
            assert path.stat().st_mtime_ns == stamps[path.name]  # not rerun
    again = run_ablation(out_dir=tmp_path, backend="ray", progress=False, **GRID)
    assert again["computed"] == [] and again["table"] == done["table"]


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_a_failing_cell_is_named_the_others_are_kept_and_the_exit_is_non_zero(
    backend: str, tmp_path: Path, capsys
) -> None:
    broken = tmp_path / "broken.zip"
    broken.write_bytes(b"not a zip")
    out = tmp_path / "sweep"
    argv = ["--estimators", "oracle", "--seeds", "0", "--max-steps", "2", "--no-progress"]
    argv += ["--no-shipped-policies"]
    code = main_ablate(
        [*argv, "--policy", str(broken), "--backend", backend, "--workers", "1", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert "1 cell(s) failed" in err and "policy-broken__oracle__seed0: ValueError" in err
    assert "could not load policy" in err
    assert [p.stem for p in (out / "cells").glob("*.json")] == ["scripted__oracle__seed0"]
    assert not (out / "ablation.csv").exists()  # no report from an incomplete sweep
    assert run_ablation(["oracle"], seeds=[0], max_steps=2, out_dir=out)["computed"] == []


def test_a_task_no_node_can_hold_is_refused_not_left_waiting(capsys, tmp_path: Path) -> None:
    from agents.sb3 import main_train_agent
    from fbg_env.utils.execution import map_unordered

    with pytest.raises(ValueError, match=r"needs 3 CPU.*largest Ray node has 2"):
        list(map_unordered(math.sqrt, [1.0], backend="ray", cpus_per_task=3))
    argv = ["--seeds", "0", "--envs", "3", "--vec-env", "subproc", "--backend", "ray"]
    argv += ["--out", str(tmp_path)]
    with pytest.raises(SystemExit):
        main_train_agent(argv)
    assert "largest Ray node has 2" in capsys.readouterr().err


def test_data_generation_on_ray_is_bitwise_the_local_data_set() -> None:
    from estimators.data import generate_static

    fast = {"settle_s": 0.3, "max_settle_s": 0.8, "progress": False}
    local = generate_static(6, seed=9, workers=1, **fast)
    on_ray = generate_static(6, seed=9, workers=2, chunk_size=2, backend="ray", **fast)
    assert len(local) == 6
    for name, value in local._rows().items():
        other = getattr(on_ray, name)
        assert value.dtype == other.dtype and value.tobytes() == other.tobytes(), name
    np.testing.assert_array_equal(local.node_arc_mm, on_ray.node_arc_mm)
    meta = {k: v for k, v in local.metadata.items() if k != "timing"}
    assert meta == {k: v for k, v in on_ray.metadata.items() if k != "timing"}
    assert on_ray.metadata["timing"]["backend"] == "ray"


def test_train_agent_seeds_on_ray_give_the_local_weights(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import torch
    from stable_baselines3 import PPO

    from agents.sb3 import AgentTrainConfig, main_train_agent, seeds, train_agent, train_seeds

    tiny = ["--estimator", "oracle", "--envs", "1", "--timesteps", "64", "--net", "16"]
    tiny += ["--n-steps", "64", "--batch-size", "32"]
    tiny += ["--eval-every", "0", "--checkpoint-every", "64", "--max-episode-steps", "16"]
    argv = [*tiny, "--seeds", "0", "1", "--backend", "ray", "--no-progress"]
    assert main_train_agent([*argv, "--out", str(tmp_path / "ray")]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((tmp_path / "ray" / "seeds.json").read_text())
    assert [entry["seed"] for entry in summary["seeds"]] == [0, 1]
    for seed in (0, 1):
        assert f"seed {seed}: wrote" in printed
        config = json.loads((tmp_path / "ray" / f"seed{seed}" / "config.json").read_text())
        assert config["seed"] == seed
    reference = AgentTrainConfig(
        estimator="oracle",
        total_timesteps=64,
        n_envs=1,
        seed=1,
        net_arch=[16],
        n_steps=64,
        batch_size=32,
        eval_every=0,
        checkpoint_every=64,
        max_episode_steps=16,
    )
    local = train_agent(reference, tmp_path / "local", progress=False)
    weights = [
        PPO.load(path, device="cpu").policy.state_dict()
        for path in (local, tmp_path / "ray" / "seed1" / "model.zip")
    ]
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    other = PPO.load(tmp_path / "ray" / "seed0" / "model.zip", device="cpu").policy.state_dict()
    assert not all(torch.equal(weights[0][k], other[k]) for k in other)  # seeds do matter

    # a rerun (here locally) sends out no finished seed: a task would fail this one
    def no_training(task):
        raise AssertionError(f"seed {task[0].seed} was trained again")

    monkeypatch.setattr(seeds, "_train_one", no_training)
    again = train_seeds(reference, [0, 1], tmp_path / "ray", progress=False)
    assert [entry["seed"] for entry in again] == [0, 1]
