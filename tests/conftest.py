"""Shared test set-up: offline hub, headless rendering, deterministic small thread pool.

Under pytest-xdist (``make test`` runs one worker per core) the cores are split between the
workers: each worker's torch, and every subprocess a test starts, gets ``cores // workers``
threads, so two workers on two cores do not oversubscribe them.
"""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _workers > 1:
    _threads = max(1, (os.cpu_count() or 1) // _workers)
    os.environ["OMP_NUM_THREADS"] = str(_threads)  # inherited by the subprocesses tests start
    torch.set_num_threads(_threads)
else:
    torch.set_num_threads(2)


@pytest.fixture
def rng() -> torch.Generator:
    return torch.Generator().manual_seed(0)
