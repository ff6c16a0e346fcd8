"""Loads rdcdrc's pytest plugin when its entry point is not installed (a source checkout
without `pip install -e .`); with the package installed the `pytest11` entry point
`rdcdrc` loads it and this does nothing."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    from gcs import pytest_plugin

    if not config.pluginmanager.is_registered(pytest_plugin) and not config.pluginmanager.has_plugin("rdcdrc"):
        config.pluginmanager.register(pytest_plugin, "rdcdrc")
