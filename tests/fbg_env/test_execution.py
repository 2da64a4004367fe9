"""The execution backend's local side and argument errors (the Ray runs are in
tests/agents/test_ray_backend.py, on one shared Ray instance)."""

from __future__ import annotations

import math
import sys

import pytest

from fbg_env.utils.execution import (
    TaskFailures,
    check_backend,
    describe_error,
    import_ray,
    map_unordered,
)


@pytest.mark.parametrize("workers", [1, 2])
def test_local_map_yields_every_item_and_keeps_errors_as_values(workers: int) -> None:
    out = dict(map_unordered(math.sqrt, [4.0, -1.0, 9.0], workers=workers))
    assert out[4.0] == 2.0 and out[9.0] == 3.0
    assert isinstance(out[-1.0], ValueError) and "math domain error" in str(out[-1.0])
    assert list(map_unordered(math.sqrt, [], workers=2)) == []


def test_an_early_close_of_the_local_pool_returns() -> None:
    outcomes = map_unordered(math.sqrt, [float(i) for i in range(20)], workers=2)
    item, result = next(outcomes)
    assert result == math.sqrt(item)
    outcomes.close()  # the queued tasks are dropped, the pool shut down
    assert list(outcomes) == []


def test_bad_backend_arguments_name_what_was_expected() -> None:
    with pytest.raises(ValueError, match="local, ray; got 'slurm'"):
        check_backend("slurm")
    with pytest.raises(ValueError, match=r"needs backend 'ray'.*--backend ray"):
        check_backend("local", "10.0.0.5:6379")
    with pytest.raises(ValueError, match="<host>:<port>"):
        check_backend("ray", " ")
    with pytest.raises(ValueError, match="workers must be an int >= 1 or None"):
        list(map_unordered(math.sqrt, [1.0], workers=0))
    with pytest.raises(ValueError, match="cpus_per_task"):
        list(map_unordered(math.sqrt, [1.0], cpus_per_task=0))


def test_a_missing_ray_says_how_to_install_it(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ImportError, match=r'pip install -e "\.\[ray\]"'):
        import_ray()
    with pytest.raises(ImportError, match="ray"):
        list(map_unordered(math.sqrt, [1.0], backend="ray"))


def test_task_failures_name_every_failed_task() -> None:
    error = TaskFailures([("cell a", ValueError("bad policy\nmore")), ("cell b", KeyError("k"))])
    assert str(error).splitlines() == [
        "2 task(s) failed:",
        "  cell a: ValueError: bad policy",
        "  cell b: KeyError: 'k'",
    ]
    assert [key for key, _ in error.failures] == ["cell a", "cell b"]
    assert describe_error(RuntimeError()) == "RuntimeError"
