"""The [mocap] check for source = "zenoh": one plain key (a wildcard would take poses from any publisher)."""

from __future__ import annotations

from common.keys import check_plain_key


def check_key(value: str) -> None:
    try:
        check_plain_key(value, "mocap.zenoh_key")
    except ValueError as e:
        raise ValueError(f"{e}: give the one key the pose bridge publishes on, e.g. zenoh_key = "
                         '"lab/vrpn/dyret/pose" (a wildcard would take poses from any publisher)') from None


def check(m) -> None:
    """Nothing beyond the key's own check."""
