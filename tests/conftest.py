"""Shared test set-up: DDS discovery stays on this host; paths of the repository."""

import os
from pathlib import Path

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='session')
def repo():
    return REPO
