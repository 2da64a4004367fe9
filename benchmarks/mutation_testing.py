"""Mutation testing of the core modules with mutmut 3: a kill rate per module (not part of CI).

For each module the project is copied to a scratch folder, a ``setup.cfg`` ``[mutmut]`` section
is written that mutates only that module and selects only its fast test files, and
``mutmut run`` is started there (mutmut 3 forks one worker per mutant and runs only the selected
tests that reach the mutated function). The kill rate is

    killed / (killed + survived + no tests + suspicious)

where "killed" includes timeouts (an endless loop is caught) and "no tests" means no selected test
even calls the mutated function. Skipped mutants are left out. Surviving mutants are listed with
their diffs.

Usage (from the repository root, with ``pip install -e .[mutation]``)::

    python benchmarks/mutation_testing.py                   # every module
    python benchmarks/mutation_testing.py task kalman       # some of them
    python benchmarks/mutation_testing.py --show-survivors  # print each survivor's diff

On 2 cores the whole run took 16 minutes here.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("fbg_env", "estimators", "agents", "examples", "tests", "pyproject.toml")


@dataclass(frozen=True)
class Target:
    """One module under mutation: its file, the fast tests that guard it and, optionally, the
    mutmut name patterns of the functions to mutate (default: every function of the file)."""

    source: str
    tests: tuple[str, ...]
    names: tuple[str, ...] = ()


TARGETS: dict[str, Target] = {
    "task": Target("fbg_env/envs/task.py", ("tests/fbg_env/test_task.py",)),
    "observation": Target("fbg_env/envs/observation.py", ("tests/fbg_env/test_observation.py",)),
    "shape_integration": Target(
        "estimators/shape_integration.py", ("tests/estimators/test_shape_integration.py",)
    ),
    "kalman": Target("estimators/kalman.py", ("tests/estimators/test_kalman.py",)),
    "strain_model": Target(
        "fbg_env/sensing/strain_model.py", ("tests/fbg_env/sensing/test_strain_model.py",)
    ),
    "checkpoints": Target("estimators/checkpoints.py", ("tests/estimators/test_checkpoints.py",)),
    # The paper's metrics behind every accuracy table.
    "metrics": Target("estimators/evaluation/metrics.py", ("tests/estimators/test_evaluation.py",)),
    # The cost constraint of the RL recipes (dual ascent on the Lagrange multiplier).
    "constrained": Target(
        "agents/constrained.py",
        ("tests/agents/test_agent_training.py", "tests/agents/test_sb3_vector.py"),
    ),
    # The tissue law's parameters and closed forms (the compiled contact reads its rows).
    "tissue": Target("fbg_env/sim/tissue.py", ("tests/fbg_env/test_contact.py",)),
    "sensor_noise": Target(
        "fbg_env/sensing/sensor_noise.py", ("tests/fbg_env/sensing/test_sensor_noise.py",)
    ),
    # The ablation's baseline controller.
    "scripted": Target("agents/scripted.py", ("tests/agents/test_scripted.py",)),
    # Only the resume logic of agents/sb3/training.py (the rest needs real training runs).
    "resume": Target(
        "agents/sb3/training.py",
        ("tests/agents/test_resume.py",),
        (
            "agents.sb3.training.x_train_agent__mutmut_*",
            "agents.sb3.training.x_latest_checkpoint__mutmut_*",
            "agents.sb3.training.x__load_model__mutmut_*",
            "agents.sb3.training.x__check_same_run__mutmut_*",
            "agents.sb3.training.x__steps__mutmut_*",
        ),
    ),
}

KILLED = {"killed", "timeout", "caught by type check"}
NOT_KILLED = {"survived", "no tests", "suspicious"}


def prepare(workdir: Path, target: Target) -> None:
    for name in COPIED:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(
                source, workdir / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
            )
        else:
            shutil.copy2(source, workdir / name)
    if "[tool.mutmut]" in (workdir / "pyproject.toml").read_text():
        raise SystemExit("pyproject.toml has [tool.mutmut]: it would override the setup.cfg here")
    tests = "\n".join(f"    {t}" for t in target.tests)
    (workdir / "setup.cfg").write_text(
        "[mutmut]\n"
        "source_paths =\n    fbg_env/\n    estimators/\n    agents/\n"
        f"only_mutate = {target.source}\n"
        "also_copy =\n    examples/\n"  # tests run the example scripts
        f"pytest_add_cli_args_test_selection =\n{tests}\n"
        "pytest_add_cli_args =\n    -p\n    no:cacheprovider\n    -q\n"
    )


def mutmut(workdir: Path, *args: str, quiet: bool = True) -> str:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # import the mutants
    result = subprocess.run(
        [sys.executable, "-m", "mutmut", *args],
        cwd=workdir,
        env=env,
        capture_output=quiet,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        raise RuntimeError(f"mutmut {' '.join(args)} failed:\n{result.stdout}\n{result.stderr}")
    return result.stdout or ""


def statuses(workdir: Path, target: Target) -> dict[str, str]:
    out = mutmut(workdir, "results", "--all", "true")
    found = {}
    for line in out.splitlines():
        m = re.match(r"^\s*(\S+__mutmut_\d+): (.+)$", line)
        if m:
            found[m.group(1)] = m.group(2).strip()
    module = target.source.removesuffix(".py").replace("/", ".")
    found = {k: v for k, v in found.items() if k.startswith(module + ".")}
    if target.names:
        patterns = [re.compile(re.escape(p).replace(r"\*", ".*") + "$") for p in target.names]
        found = {k: v for k, v in found.items() if any(p.match(k) for p in patterns)}
    return found


def run_target(name: str, target: Target, max_children: int, show: bool, keep: bool) -> dict:
    workdir = Path(tempfile.mkdtemp(prefix=f"mutation_{name}_"))
    started = time.perf_counter()
    try:
        prepare(workdir, target)
        mutmut(workdir, "run", "--max-children", str(max_children), *target.names)
        found = statuses(workdir, target)
        survivors = sorted(k for k, v in found.items() if v in NOT_KILLED)
        diffs = {k: mutmut(workdir, "show", k) for k in survivors} if show else {}
    finally:
        if not keep:
            shutil.rmtree(workdir, ignore_errors=True)
    killed = sum(v in KILLED for v in found.values())
    counted = killed + sum(v in NOT_KILLED for v in found.values())
    return {
        "module": name,
        "source": target.source,
        "mutants": len(found),
        "counted": counted,
        "killed": killed,
        "rate": killed / counted if counted else float("nan"),
        "survivors": {k: found[k] for k in survivors},
        "diffs": diffs,
        "seconds": time.perf_counter() - started,
        "workdir": str(workdir) if keep else None,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", choices=[[], *TARGETS], default=[], metavar="MODULE")
    parser.add_argument("--max-children", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--show-survivors", action="store_true", help="print survivors' diffs")
    parser.add_argument("--keep", action="store_true", help="keep the scratch folders")
    args = parser.parse_args(argv)
    names = args.modules or list(TARGETS)
    results = []
    for name in names:
        print(f"== {name}: mutating {TARGETS[name].source} ...", flush=True)
        result = run_target(name, TARGETS[name], args.max_children, args.show_survivors, args.keep)
        results.append(result)
        print(
            f"   {result['killed']}/{result['counted']} killed ({100 * result['rate']:.1f} %), "
            f"{result['mutants']} mutants, {result['seconds']:.0f} s",
            flush=True,
        )
        for mutant, status in result["survivors"].items():
            print(f"   {status}: {mutant}")
            if mutant in result["diffs"]:
                print("      " + result["diffs"][mutant].strip().replace("\n", "\n      "))
    print("\nmodule              mutants  counted  killed  kill rate")
    for r in results:
        print(
            f"{r['module']:<20}{r['mutants']:>7}{r['counted']:>9}{r['killed']:>8}"
            f"{100 * r['rate']:>10.1f} %"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
