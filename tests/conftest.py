"""Shared fixtures: the paper's bundled models, loaded once per session."""

from __future__ import annotations

import pytest

from confaudit.model.file import bundled_model_path, load_model
from confaudit.model.records import Model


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
