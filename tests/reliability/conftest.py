"""Fixtures of the reliability suites."""
from __future__ import annotations

import pytest

import bench.run.rig


@pytest.fixture
def no_rig_opened(monkeypatch):
    """Fail if anything opens a rig (the only way to move an axis); returns the call list."""
    calls = []

    def refuse(*a, **kw):
        calls.append(a)
        raise AssertionError("a rig was opened for bad input")

    monkeypatch.setattr(bench.run.rig, "open_rig", refuse)
    return calls
