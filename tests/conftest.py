"""Shared fixtures. Tests talk only to loopback, on free ports, and end every process they start."""
from __future__ import annotations

import socket

import pytest

from tests.support.ports import free_port


@pytest.fixture
def udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


@pytest.fixture
def tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)
