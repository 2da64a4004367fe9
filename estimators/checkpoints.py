"""Checkpoints of the learned estimators: weights plus everything needed to use them safely.

A checkpoint is a ``torch.save`` of a plain dict (tensors, dicts, lists, str, int, float, bool,
None only), so it loads with ``torch.load(..., weights_only=True)`` (no pickled code runs):

* ``format_version`` (:data:`FORMAT_VERSION`), ``package_version``;
* ``network``: ``kind``, ``head``, ``num_nodes``, ``hyperparameters`` (rebuilds the module);
* ``model_state``: the ``state_dict``;
* ``config``: the training configuration (JSON-safe dict);
* ``normalization``: :meth:`estimators.normalization.Normalization.to_dict`;
* ``layout``: :meth:`fbg_env.sensing.fiber_layout.FiberLayout.to_dict` of the sensor it was
  trained for;
* ``metrics``: validation metrics (JSON-safe dict);
* optionally ``optimizer_state`` and ``epoch`` (and any ``extra`` entries, e.g. training state for
  resuming).

Writes are atomic (temp file in the same folder, then ``os.replace``). :func:`load_checkpoint`
raises ``ValueError`` naming the problem for a corrupt or truncated file, missing entries, another
format version or a sensor layout different from the expected one.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from estimators.networks import resolve_hyperparameters
from fbg_env import __version__
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.utils.atomic_files import atomic_write

#: Version of the checkpoint format; :func:`load_checkpoint` refuses any other.
FORMAT_VERSION = 1

#: Entries every checkpoint has.
REQUIRED_KEYS = (
    "format_version",
    "package_version",
    "network",
    "model_state",
    "config",
    "normalization",
    "layout",
    "metrics",
)
_NETWORK_KEYS = ("kind", "head", "num_nodes", "hyperparameters")


def _package_version() -> str:
    return str(__version__)


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> Path:
    """``torch.save(obj)`` to ``path`` atomically
    (:func:`fbg_env.utils.atomic_files.atomic_write`)."""
    return atomic_write(path, lambda stream: torch.save(obj, stream))


def save_checkpoint(
    path: str | os.PathLike[str],
    model_state: Mapping[str, torch.Tensor],
    config: Mapping[str, Any],
    normalization: Mapping[str, Any],
    layout: FiberLayout | Mapping[str, Any],
    metrics: Mapping[str, Any],
    optimizer_state: Mapping[str, Any] | None = None,
    epoch: int | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically; returns the path.

    Args:
        path: output file (``.pt``); folders are created.
        model_state: the network's ``state_dict()`` (tensors are stored detached, on CPU).
        config: training configuration; must hold ``kind`` and ``head`` and may hold
            ``hyperparameters`` (encoder sizes, default the paper's).
        normalization: ``Normalization.to_dict()``.
        layout: the sensor's :class:`FiberLayout` (or its ``to_dict()``).
        metrics: validation metrics (JSON-safe).
        optimizer_state: ``optimizer.state_dict()`` to resume training (omit for a release).
        epoch: number of completed epochs.
        extra: further plain entries (e.g. training state); may not override the standard keys.
    """
    config = dict(config)
    for key in ("kind", "head"):
        if key not in config:
            raise ValueError(f"save_checkpoint: config needs {key!r}, got keys {sorted(config)}")
    layout_dict = layout.to_dict() if isinstance(layout, FiberLayout) else dict(layout)
    FiberLayout.from_dict(layout_dict)  # validate
    hyperparameters = resolve_hyperparameters(config["kind"], config.get("hyperparameters"))
    content: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "package_version": _package_version(),
        "network": {
            "kind": str(config["kind"]),
            "head": str(config["head"]),
            "num_nodes": int(layout_dict.get("num_samples", FiberLayout().num_samples)),
            "hyperparameters": hyperparameters,
        },
        "model_state": {k: v.detach().cpu().clone() for k, v in model_state.items()},
        "config": config,
        "normalization": dict(normalization),
        "layout": layout_dict,
        "metrics": dict(metrics),
    }
    if optimizer_state is not None:
        content["optimizer_state"] = optimizer_state
    if epoch is not None:
        content["epoch"] = int(epoch)
    for key, value in dict(extra or {}).items():
        if key in content:
            raise ValueError(f"save_checkpoint: extra entry {key!r} clashes with a standard key")
        content[key] = value
    return atomic_torch_save(content, path)


def layout_differences(expected: Mapping[str, Any], found: Mapping[str, Any]) -> list[str]:
    """``"field: expected X, checkpoint Y"`` for every differing FiberLayout field."""
    defaults = FiberLayout().to_dict()
    lines = []
    for name in defaults:
        want = expected.get(name, defaults[name])
        got = found.get(name, defaults[name])
        if want != got:
            lines.append(f"{name}: expected {want!r}, checkpoint has {got!r}")
    return lines


def load_checkpoint(
    path: str | os.PathLike[str], expected_layout: FiberLayout | None = None
) -> dict[str, Any]:
    """Read and validate a checkpoint written by :func:`save_checkpoint`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is corrupt or truncated, misses entries, has another
            ``format_version``, or (with ``expected_layout``) was trained for another sensor
            layout; the message names the differing layout fields.
    """
    source = Path(path)
    if not source.is_file():
        raise FileNotFoundError(f"load_checkpoint: no such file {source}")
    where = f"load_checkpoint({source})"
    try:
        content = torch.load(source, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for bad bytes (pickle, zip, runtime)
        raise ValueError(
            f"{where}: corrupt, truncated or not a checkpoint ({type(error).__name__}: "
            f"{str(error).splitlines()[0] if str(error) else ''})"
        ) from error
    if not isinstance(content, dict):
        raise ValueError(f"{where}: not a checkpoint (a {type(content).__name__}, not a dict)")
    version = content.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{where}: format_version {version!r}, this package reads {FORMAT_VERSION}; "
            "retrain or convert the checkpoint"
        )
    missing = [k for k in REQUIRED_KEYS if k not in content]
    if missing:
        raise ValueError(f"{where}: missing entries {missing}")
    network = content["network"]
    if not isinstance(network, dict) or any(k not in network for k in _NETWORK_KEYS):
        raise ValueError(f"{where}: 'network' must hold {list(_NETWORK_KEYS)}")
    if not isinstance(content["model_state"], dict) or not all(
        isinstance(v, torch.Tensor) for v in content["model_state"].values()
    ):
        raise ValueError(f"{where}: 'model_state' is not a dict of tensors")
    try:
        layout = FiberLayout.from_dict(content["layout"])
    except (ValueError, TypeError) as error:
        raise ValueError(f"{where}: invalid sensor layout ({error})") from error
    if int(network["num_nodes"]) != layout.num_samples:
        raise ValueError(
            f"{where}: network has {network['num_nodes']} nodes but the layout "
            f"{layout.num_samples} gratings"
        )
    if expected_layout is not None:
        differences = layout_differences(expected_layout.to_dict(), layout.to_dict())
        if differences:
            raise ValueError(
                f"{where}: trained for another sensor layout; " + "; ".join(differences)
            )
    return content


__all__ = [
    "FORMAT_VERSION",
    "REQUIRED_KEYS",
    "atomic_torch_save",
    "layout_differences",
    "load_checkpoint",
    "save_checkpoint",
]
