"""Fixtures of the virtual_gimbal tests."""

from __future__ import annotations

import pytest
from vg_harness import Harness


@pytest.fixture
def harness() -> Harness:
    return Harness()
