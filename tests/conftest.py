"""Shared fixtures: the paper's bundled models, loaded once per session."""

from __future__ import annotations

import os

import pytest

from confaudit.model.file import bundled_model_path, load_model
from confaudit.model.records import Model

# The suite runs its kernels compiled (numba's JIT, cached in __pycache__): interpreted
# they would cost half a millisecond a sample. tests/test_jit.py holds the interpreted way,
# and the default one a fresh installation takes, to the same bits.
os.environ.setdefault("CONFAUDIT_KERNELS", "jit")


def _load(which: str) -> Model:
    return load_model(bundled_model_path(f"three-tank-{which}.toml"))


@pytest.fixture(scope="session")
def model_ks() -> Model:
    return _load("KS")


@pytest.fixture(scope="session")
def model_ku() -> Model:
    return _load("KU")


@pytest.fixture(scope="session")
def model_ki() -> Model:
    return _load("KI")
