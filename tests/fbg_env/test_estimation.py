"""fbg_env.estimation: the env owns the estimator seam and resolves names through entry points."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import estimators.interface
from fbg_env.estimation import RAW, Estimate, Estimator, registry


def test_estimators_interface_re_exports_the_seam() -> None:
    assert estimators.interface.Estimate is Estimate
    assert estimators.interface.Estimator is Estimator


def test_entry_points_resolve_like_gymnasium() -> None:
    assert registry.load_entry_point("numpy:zeros") is np.zeros
    assert registry.load_entry_point("numpy.linalg:norm") is np.linalg.norm
    assert registry.load_entry_point(len) is len
    with pytest.raises(ValueError, match=r"look like 'package\.module:factory'"):
        registry.load_entry_point("numpy.zeros")
    with pytest.raises(ValueError, match="cannot import 'no_such_module'"):
        registry.load_entry_point("no_such_module:factory")
    with pytest.raises(ValueError, match="has no 'nothing'"):
        registry.load_entry_point("numpy:nothing")
    with pytest.raises(TypeError, match="'module:attribute' string or a callable"):
        registry.load_entry_point(3)


def test_make_resolves_the_estimators_package_names() -> None:
    oracle = registry.make("oracle", num_nodes=12)
    assert isinstance(oracle, Estimator) and oracle.num_nodes == 12 and oracle.name == "oracle"
    assert "oracle" in registry.registered_names()
    with pytest.raises(ValueError, match="not an estimator"):
        registry.make(RAW, num_nodes=12)
    with pytest.raises(TypeError, match="names are strings"):
        registry.make(None, num_nodes=12)
    with pytest.raises(ValueError, match="unknown estimator 'nope'"):
        registry.make("nope", num_nodes=12)


def test_registration_is_checked_and_the_factory_must_return_an_estimator(monkeypatch) -> None:
    monkeypatch.setattr(registry, "_ENTRY_POINTS", dict(registry._ENTRY_POINTS))
    with pytest.raises(ValueError, match="not 'raw'"):
        registry.register(RAW, "estimators.registry:make_estimator")
    with pytest.raises(ValueError, match="look like"):
        registry.register("mine", "estimators.registry.make_estimator")
    registry.register("mine", lambda name, num_nodes, **_: object())
    with pytest.raises(TypeError, match="returned a object, not an Estimator"):
        registry.make("mine", num_nodes=12)


def test_the_env_package_does_not_import_estimators_or_agents() -> None:
    code = (
        "import sys, fbg_env, fbg_env.envs.ureteroscope_v0, fbg_env.rendering, "
        "fbg_env.utils.benchmark; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('estimators', 'agents')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_estimators_check_their_node_count() -> None:
    oracle = registry.make("oracle", num_nodes=12)
    with pytest.raises(ValueError, match="needs one GroundTruth per strain row"):
        oracle.estimate(np.zeros(12), truth=None)
    with pytest.raises(TypeError, match="num_nodes must be an int"):
        type(oracle)(12.0)
    with pytest.raises(ValueError, match="num_nodes must be an int >= 3"):
        type(oracle)(2)
