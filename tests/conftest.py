"""Shared fixtures: an in-process Zenoh router on a free loopback port, and client sessions."""

from __future__ import annotations

import pytest
from _support import free_port

from handover.router import open_router
from protocol.session import ZenohSettings, open_session


@pytest.fixture
def router_endpoint():
    """A router in this process on a fresh loopback port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_router([endpoint]):
        yield endpoint


@pytest.fixture
def client_settings(router_endpoint) -> ZenohSettings:
    return ZenohSettings(connect=(router_endpoint,), connect_timeout_s=5.0)


@pytest.fixture
def session(client_settings):
    with open_session(client_settings) as s:
        yield s


def pytest_collection_modifyitems(items):
    """The Docker tests run last: scripts/test.sh builds their images in the background while
    the other tests run (scripts/docker_images.sh)."""
    items.sort(key=lambda item: item.get_closest_marker("docker") is not None)
