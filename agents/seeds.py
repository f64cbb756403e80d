"""The seeds of a training run: its training trials, the imitation warm start, the validation and the tests.

Training trial ``k`` of run seed ``s`` draws from seed ``TRAIN_SEED_BASE + s * 10**4 + k``, far
from every evaluation seed: periodic evaluations use ``VALIDATION_SEED`` onwards, the published
results ``TEST_SEED`` onwards (the seeds the baseline's results use).
"""

from __future__ import annotations

__all__ = ["TRAIN_SEED_BASE", "IMITATION_TRIAL_OFFSET", "VALIDATION_SEED", "TEST_SEED", "MAX_RUN_SEED", "train_seed"]

TRAIN_SEED_BASE = 10**9
IMITATION_TRIAL_OFFSET = 5000
"""The imitation warm start's trials of run seed s start at ``train_seed(s) + IMITATION_TRIAL_OFFSET``."""
VALIDATION_SEED = 5000
TEST_SEED = 1000
MAX_RUN_SEED = 10**5
"""Run seeds are in ``[0, MAX_RUN_SEED)``, so that runs' training trials never meet."""


def train_seed(seed: int) -> int:
    """The seed of training trial 0 of run seed ``seed`` (trial k: this + k)."""
    return TRAIN_SEED_BASE + int(seed) * 10**4
