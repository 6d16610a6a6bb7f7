"""Observer fixtures: displays and synthetic projector images (``mitsuba``: tests/conftest.py)."""

from __future__ import annotations

import pytest

from ._patterns import gradient_images


@pytest.fixture(scope="session")
def small():
    from lfsim.display_model import Display
    return Display.preset("small")


@pytest.fixture(scope="session")
def small_images(small):
    return gradient_images(small)
