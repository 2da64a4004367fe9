"""Training of the learned estimators: settings (:mod:`.config`), scaled targets and losses
(:mod:`.targets`), the resumable loop (:mod:`.loop`), the Kalman residual statistics of the
shipped estimators (:mod:`.residuals`) and ``fbg train-estimator`` (:mod:`.cli`)."""

from estimators.training.cli import build_parser, main_train
from estimators.training.config import TrainConfig, TrainResult
from estimators.training.loop import latest_path, train_estimator
from estimators.training.targets import dataset_fingerprint, dataset_layout, make_targets

__all__ = [
    "TrainConfig",
    "TrainResult",
    "build_parser",
    "dataset_fingerprint",
    "dataset_layout",
    "latest_path",
    "main_train",
    "make_targets",
    "train_estimator",
]
