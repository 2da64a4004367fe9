"""Policies that ship with the package (``agents/pretrained/``), and where their files live.

Each shipped policy is an SB3 model zip trained by ``fbg train-agent`` and listed in
``agents/pretrained/policies.json`` with the estimator it was trained on (a policy only makes
sense under the observations it learned from), the command that made it and the number of env
steps it saw. ``fbg ablate`` runs every shipped policy under its own estimator beside the scripted
controller (``--no-shipped-policies`` leaves them out), and ``fbg ablate --policy NAME`` takes a
shipped name as well as a path.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

#: The folder of the shipped policy zips and their index.
PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
_INDEX = PRETRAINED_DIR / "policies.json"


@dataclass(frozen=True)
class PretrainedPolicy:
    """One shipped policy.

    Attributes:
        name: its name (the zip's stem; the ablation's row reads ``policy:<name>``).
        path: the SB3 model zip.
        estimator: the env estimator it was trained on and is evaluated under.
        algo: ``"ppo"`` or ``"sac"``.
        timesteps: env steps it was trained for.
        command: the command that trained it (run from the repository root).
    """

    name: str
    path: Path
    estimator: str
    algo: str
    timesteps: int
    command: str


def pretrained_policies() -> dict[str, PretrainedPolicy]:
    """The shipped policies by name, in the index's order (empty if none ship)."""
    if not _INDEX.exists():
        return {}
    entries = json.loads(_INDEX.read_text())
    policies = {}
    for name, entry in entries.items():
        path = PRETRAINED_DIR / entry["file"]
        if path.exists():
            policies[name] = PretrainedPolicy(
                name=name,
                path=path,
                estimator=str(entry["estimator"]),
                algo=str(entry["algo"]),
                timesteps=int(entry["timesteps"]),
                command=str(entry["command"]),
            )
    return policies


def resolve_policy(name_or_path: str) -> Path:
    """A shipped policy's zip by name, else ``name_or_path`` as a file path (``ValueError`` if it
    is neither, naming the shipped ones)."""
    shipped = pretrained_policies()
    if name_or_path in shipped:
        return shipped[name_or_path].path
    path = Path(name_or_path)
    if path.is_file():
        return path
    names = ", ".join(shipped) or "none"
    raise ValueError(
        f"policy {name_or_path!r} is neither a file nor a shipped policy (shipped: {names})"
    )


__all__ = ["PRETRAINED_DIR", "PretrainedPolicy", "pretrained_policies", "resolve_policy"]
