"""Shared fixtures of the CAN backend tests: the DBC, unique virtual channels, CanParams."""

from __future__ import annotations

import dataclasses
import itertools
import os
from pathlib import Path

import pytest

from hal.can.params import PREVIEW_SIGNAL, CanParams, CanSignalsParams

DBC = str(Path(__file__).resolve().parents[3] / "config" / "seat.dbc")
_counter = itertools.count()


def unique_channel(tag: str = "t") -> str:
    """A python-can virtual channel name no other test (or process) uses."""
    return f"regenctl-{tag}-{os.getpid()}-{next(_counter)}"


def make_params(**overrides: object) -> CanParams:
    """CanParams on a fresh virtual channel, the repository's DBC."""
    base = CanParams(interface="virtual", channel=unique_channel(), bitrate=0, dbc=DBC)
    return dataclasses.replace(base, **overrides)


def make_preview_params(**overrides: object) -> CanParams:
    """:func:`make_params` with the preview channel on (``hal.can.signals.preview``)."""
    return make_params(signals=CanSignalsParams(preview=PREVIEW_SIGNAL), **overrides)


@pytest.fixture
def params() -> CanParams:
    return make_params()
