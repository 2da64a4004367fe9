"""Strain data sets of the estimators: the container and its ``.npz`` format
(:mod:`.container`), the simulated protocols (:mod:`.protocols`), the parallel generators
(:mod:`.generation`) and ``fbg dataset`` (:mod:`.cli`)."""

from estimators.data.cli import build_parser, main_dataset
from estimators.data.container import (
    DEFAULT_CONTACT_THRESHOLD_N,
    FORMAT_VERSION,
    KINDS,
    PAPER_INITIAL_BENDS_DEG,
    StrainDataset,
    summarize,
)
from estimators.data.generation import generate_dynamic, generate_kidney, generate_static

__all__ = [
    "DEFAULT_CONTACT_THRESHOLD_N",
    "FORMAT_VERSION",
    "KINDS",
    "PAPER_INITIAL_BENDS_DEG",
    "StrainDataset",
    "build_parser",
    "generate_dynamic",
    "generate_kidney",
    "generate_static",
    "main_dataset",
    "summarize",
]
