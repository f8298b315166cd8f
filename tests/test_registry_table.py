"""The registry's built-in table and the transport table as they are, against the README.

No test file registers a plugin or a scheme itself: a line deleted from ``devices.registry``
or ``devices.transport`` fails here (and in the plugin's own tests).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from devices import registry
from devices.base import Device
from devices.errors import TransportURLError
from devices.urls import parse_url

README = Path(__file__).resolve().parents[1] / "README.md"

#: The nine plugins the README's device table documents, written out here by hand.
DOCUMENTED_PLUGINS = {
    "sim-signal", "kinect-recording", "can", "ild1402", "tactarray", "trakstar", "truth",
    "azure-kinect", "oak",
}

#: One URL per scheme of the README's transport table, with an option it documents.
DOCUMENTED_URLS = {
    "serial": "serial:///dev/ttyUSB0?baudrate=115200&parity=N&stopbits=1&bytesize=8&rtscts=0",
    "tcp": "tcp://127.0.0.1:5000?connect_timeout_s=3",
    "usb": "usb://04b4:1005?interface=0&ep_out=0x02&ep_in=0x86&serial=X",
    "sim": "sim://sim-signal?seed=1",
    "can": "can://socketcan/can0?bitrate=500000&fd=0",
    "udp": "udp://0.0.0.0:5005?rcvbuf_bytes=262144",
    "replay": "replay://s.mcap?topic=/sig/signal&speed=1&loop=0",
}


def _readme_section(title: str) -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index(title)
    end = text.find("\n#", start + len(title))
    return text[start:end]


def test_the_readme_device_table_lists_the_documented_plugins() -> None:
    rows = re.findall(r"^\| `([a-z0-9-]+)` \|", _readme_section("## Devices"), re.MULTILINE)
    assert set(rows) == DOCUMENTED_PLUGINS


@pytest.mark.parametrize("name", sorted(DOCUMENTED_PLUGINS))
def test_every_documented_plugin_is_a_builtin_that_resolves(name: str) -> None:
    assert name in registry.plugin_names()
    info = {p.name: p for p in registry.iter_plugins()}[name]
    assert info.origin == "built-in", info
    cls = registry.get_plugin(name)
    assert issubclass(cls, Device) and cls.plugin == name


def test_the_readme_transport_table_lists_the_schemes() -> None:
    section = _readme_section("### Transports")
    schemes = set(re.findall(r"^\| `([a-z]+)://", section, re.MULTILINE))
    assert schemes == set(DOCUMENTED_URLS)


@pytest.mark.parametrize("scheme", sorted(DOCUMENTED_URLS))
def test_every_documented_scheme_parses_with_its_documented_options(scheme: str) -> None:
    parsed = parse_url(DOCUMENTED_URLS[scheme])
    assert parsed.scheme == scheme and parsed.target


@pytest.mark.parametrize("scheme", ["serial", "tcp", "usb", "udp", "replay"])
def test_a_scheme_refuses_an_option_it_does_not_know(scheme: str) -> None:
    url = DOCUMENTED_URLS[scheme]
    with pytest.raises(TransportURLError, match="not_an_option"):
        parse_url(url + "&not_an_option=1")


def test_an_unknown_scheme_is_refused_with_the_list() -> None:
    with pytest.raises(TransportURLError) as info:
        parse_url("ftp://x/y")
    for scheme in DOCUMENTED_URLS:
        assert f"{scheme}://" in str(info.value)
