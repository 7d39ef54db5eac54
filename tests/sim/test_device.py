"""Reading Debian's mesa-vulkan-drivers version, compared as numbers and not as strings."""

import pytest

from advae_hub.sim import device


@pytest.mark.parametrize(
    "version, parsed, too_old",
    [
        ("9.0", (9, 0), True),  # as strings "9" > "23": the old comparison called this new enough
        ("22.3.6", (22, 3, 6), True),
        ("22.3.6-1+deb12u1", (22, 3, 6), True),
        ("23.0.4", (23, 0, 4), False),
        ("24.2.8-1~bpo12+1", (24, 2, 8), False),
        ("1:25.0.7-2~bpo12+1", (25, 0, 7), False),  # an epoch is not the major version
        ("100.1", (100, 1), False),  # as strings "100" < "23"
    ],
)
def test_mesa_versions_compare_as_numbers(version, parsed, too_old):
    assert device.debian_upstream_version(version) == parsed
    assert device.mesa_too_old(version) is too_old


def test_unreadable_version_is_not_called_too_old():
    assert device.debian_upstream_version("unknown") is None
    assert not device.mesa_too_old("unknown")


@pytest.mark.parametrize("version, flagged", [("9.0", True), ("22.3.6-1+deb12u1", True), ("24.2.8-1~bpo12+1", False)])
def test_no_device_message_flags_only_old_mesa(monkeypatch, version, flagged):
    monkeypatch.setattr(device, "mesa_version", lambda: version)
    msg = device.no_device_message()
    assert f"mesa-vulkan-drivers: {version}" in msg
    assert ("too old: SAPIEN needs Mesa >= 23" in msg) is flagged
