"""Shared fixtures: the project's FMUs, built once per test session into a temporary folder."""

import pytest

from cosim.runtime.build import build_all


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """Folder holding ``<Name>.fmu`` for every script in components/fmus."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out, verbose=False)
    return out
