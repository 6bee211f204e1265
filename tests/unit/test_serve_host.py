"""Which bind addresses keep the service on this machine (serve.is_loopback; the log line
and docs/dashboard.md)."""

from __future__ import annotations

import pytest

from hd2ctl.serve import is_loopback


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.0.0.2", True),  # issue 19: was logged as "reachable from the network"
        ("127.255.255.254", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("192.168.1.50", False),
        ("10.0.0.2", False),
    ],
)
def test_loopback_addresses_are_told_from_network_ones(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_a_host_name_other_than_localhost_counts_as_the_network() -> None:
    # it could resolve to anything, and later to something else
    assert is_loopback("hd2ctl-laptop.local") is False
