"""Shared test set-up: offline hub, headless rendering, deterministic small thread pool.

Under pytest-xdist (``make test`` runs one worker per core) the cores are split between the
workers: each worker's torch, and every subprocess a test starts, gets ``cores // workers``
threads, so two workers on two cores do not oversubscribe them.
"""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import importlib.util  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

#: What the suite needs beyond the core (the extras ``scripts/setup.sh`` installs): none of its
#: tests is skipped for a missing package; the run stops at once and names what is missing.
REQUIRED = {
    "mujoco": "sim",
    "gymnasium": "sim",
    "zarr": "sim",
    "imageio": "sim",
    "metaworld": "metaworld",
    "torchvision": "vision",
    "timm": "vision",
    "diffusers": "policy",
    "accelerate": "policy",
    "safetensors": "policy",
    "draccus": "policy",
    "matplotlib": "policy",
    "lerobot": "lerobot",
    "lerobot_policy_geoprop": "lerobot (-e ./lerobot_policy_geoprop)",
    "nbclient": "notebooks",
    "nbformat": "notebooks",
    "pinocchio": "bench (pin)",
    "hypothesis": "dev",
    "xdist": "dev (pytest-xdist)",
}


def pytest_sessionstart(session: pytest.Session) -> None:
    # GEOPROP_TEST_ALSO_REQUIRE=a,b adds names (tests/test_public_api.py checks the refusal with it)
    extra_names = [n for n in os.environ.get("GEOPROP_TEST_ALSO_REQUIRE", "").split(",") if n]
    wanted = {**REQUIRED, **{name: "test" for name in extra_names}}
    missing = {name: extra for name, extra in wanted.items() if importlib.util.find_spec(name) is None}
    if missing:
        listed = ", ".join(f"{name} (extra {extra})" for name, extra in missing.items())
        raise pytest.UsageError(
            f"the test suite needs {listed}; install them with scripts/setup.sh (make test does) or "
            "pip install -e '.[vision,sim,metaworld,policy,lerobot,notebooks,bench,dev]' -e ./lerobot_policy_geoprop"
        )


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
