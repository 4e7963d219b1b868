"""Fixtures of the interop tests: the FMUs built once per session."""

import pytest

from interop_hosts import build_and_describe


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """Every FMU of fmus/, built and extracted into a session folder, by model name."""
    return build_and_describe(tmp_path_factory.mktemp("interop"))
