"""Port discovery with injected ListPortInfo-like objects (no USB device exists here)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace

import pytest

from firmware_bridge import ports
from firmware_bridge.errors import PortError


def fake_port(device: str, vid: int | None = None, pid: int | None = None, **kw: object) -> SimpleNamespace:
    """What serial.tools.list_ports.comports() yields, attribute for attribute."""
    info = {
        "device": device,
        "name": os.path.basename(device),
        "description": "n/a",
        "hwid": "n/a",
        "vid": vid,
        "pid": pid,
        "serial_number": None,
        "location": None,
        "manufacturer": None,
        "product": None,
        "interface": None,
    }
    info.update(kw)
    return SimpleNamespace(**info)


CP2102 = fake_port(
    "/dev/ttyUSB0", 0x10C4, 0xEA60, serial_number="0001", description="CP2102 USB to UART Bridge Controller",
    manufacturer="Silicon Labs", location="1-1.2",
)
CH340 = fake_port("/dev/ttyUSB1", 0x1A86, 0x7523, description="USB Serial", location="1-1.3")
BUILTIN = fake_port("/dev/ttyS0", description="ttyS0")
PHONE = fake_port("/dev/ttyACM0", 0x2341, 0x0043, description="Arduino Uno")


def no_by_id(tmp_path: Path) -> Path:
    return tmp_path / "no-such-folder"


def test_likely_bikes_are_marked_for_every_known_bridge(tmp_path: Path) -> None:
    fakes = [fake_port(f"/dev/ttyUSB{i}", vid, pid) for i, (vid, pid) in enumerate(ports.BIKE_BRIDGES)]
    listed = ports.list_ports([*fakes, BUILTIN, PHONE], by_id_dir=no_by_id(tmp_path))
    assert [p.likely_bike for p in listed] == [True] * 5 + [False, False]
    assert {p.bridge for p in listed if p.likely_bike} == {"CP210x", "CH340", "FT232", "PL2303", "MCP2200"}
    assert listed[0].usb_id == "10C4:EA60"
    assert listed[-1].usb_id == ""  # ttyS0 has no USB information, sorted last


def test_na_fields_become_none(tmp_path: Path) -> None:
    (p,) = ports.list_ports([BUILTIN], by_id_dir=no_by_id(tmp_path))
    assert p.serial_number is None and p.manufacturer is None and p.by_id is None


def test_by_id_links_are_resolved(tmp_path: Path) -> None:
    dev = tmp_path / "dev"
    dev.mkdir()
    (dev / "ttyUSB0").touch()
    (dev / "ttyUSB1").touch()
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    link = by_id / "usb-Silicon_Labs_CP2102_USB_to_UART_Bridge_Controller_0001-if00-port0"
    link.symlink_to("../dev/ttyUSB0")
    fakes = [fake_port(str(dev / "ttyUSB0"), 0x10C4, 0xEA60), fake_port(str(dev / "ttyUSB1"), 0x1A86, 0x7523)]
    listed = {p.device: p for p in ports.list_ports(fakes, by_id_dir=by_id)}
    assert listed[str(dev / "ttyUSB0")].by_id == str(link)
    assert listed[str(dev / "ttyUSB1")].by_id is None


def test_resolve_auto_picks_the_single_bike(tmp_path: Path) -> None:
    listed = ports.list_ports([BUILTIN, CP2102, PHONE], by_id_dir=no_by_id(tmp_path))
    assert ports.resolve_port("auto", ports=listed) == "/dev/ttyUSB0"
    assert ports.resolve_port("AUTO", ports=listed) == "/dev/ttyUSB0"


def test_resolve_passes_explicit_ports_through() -> None:
    for spec in ("/dev/ttyUSB3", "COM3", "socket://127.0.0.1:7777", "rfc2217://host:2217", "loop://"):
        assert ports.resolve_port(spec, ports=[]) == spec


def test_resolve_auto_without_any_port_says_what_to_check() -> None:
    with pytest.raises(PortError) as err:
        ports.resolve_port("auto", ports=[])
    msg = str(err.value)
    assert "\n" not in msg
    assert "no serial ports found" in msg and "cable" in msg and "driver" in msg and "ebike-viz ports" in msg


def test_resolve_auto_without_a_bike_lists_what_there_is(tmp_path: Path) -> None:
    listed = ports.list_ports([BUILTIN, PHONE], by_id_dir=no_by_id(tmp_path))
    with pytest.raises(PortError) as err:
        ports.resolve_port("auto", ports=listed)
    msg = str(err.value)
    assert "\n" not in msg
    assert "/dev/ttyS0" in msg and "/dev/ttyACM0" in msg and "--port" in msg and "ebike-viz ports" in msg


def test_resolve_auto_with_several_bikes_asks_for_port(tmp_path: Path) -> None:
    listed = ports.list_ports([CP2102, CH340], by_id_dir=no_by_id(tmp_path))
    with pytest.raises(PortError) as err:
        ports.resolve_port("auto", ports=listed)
    msg = str(err.value)
    assert "\n" not in msg
    assert "several" in msg and "/dev/ttyUSB0" in msg and "/dev/ttyUSB1" in msg and "--port" in msg


def test_report_is_a_table_with_every_port(tmp_path: Path) -> None:
    dev = tmp_path / "ttyUSB0"
    dev.touch()
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    (by_id / "usb-Silicon_Labs_CP2102-if00-port0").symlink_to(dev)
    fakes = [fake_port(str(dev), 0x10C4, 0xEA60, serial_number="0001", description="CP2102"), BUILTIN]
    text = ports.ports_report(ports.list_ports(fakes, by_id_dir=by_id))
    lines = text.splitlines()
    assert lines[0].split() == ["DEVICE", "VID:PID", "CHIP", "SERIAL", "DESCRIPTION"]
    assert lines[1].startswith("*") and str(dev) in lines[1] and "10C4:EA60" in lines[1] and "CP210x" in lines[1]
    assert "usb-Silicon_Labs_CP2102-if00-port0" in lines[2]
    assert "/dev/ttyS0" in text and "--port auto" in text


def test_report_without_ports() -> None:
    assert "No serial ports found" in ports.ports_report([])


def test_machine_readable_list_is_json(tmp_path: Path) -> None:
    listed = ports.list_ports([CP2102, BUILTIN], by_id_dir=no_by_id(tmp_path))
    rows = json.loads(json.dumps([p.as_dict() for p in listed]))
    assert rows[0]["device"] == "/dev/ttyUSB0"
    assert rows[0]["usb_id"] == "10C4:EA60" and rows[0]["likely_bike"] is True
    assert rows[0]["vid"] == 0x10C4 and rows[0]["serial_number"] == "0001"
    assert rows[1]["likely_bike"] is False


def test_replugged_adapter_is_found_under_its_new_name(tmp_path: Path) -> None:
    before = ports.list_ports([CP2102, BUILTIN], by_id_dir=no_by_id(tmp_path))
    identity = ports.identity_of("/dev/ttyUSB0", before)
    assert identity == ports.UsbIdentity(0x10C4, 0xEA60, "0001", "1-1.2")
    moved = fake_port("/dev/ttyUSB1", 0x10C4, 0xEA60, serial_number="0001", location="1-1.4")
    other = fake_port("/dev/ttyUSB0", 0x10C4, 0xEA60, serial_number="0002", location="1-1.2")
    after = ports.list_ports([other, moved], by_id_dir=no_by_id(tmp_path))
    found = ports.find_port(identity, after, previous_device="/dev/ttyUSB0")
    assert found is not None and found.device == "/dev/ttyUSB1"
    assert ports.find_port(identity, ports.list_ports([other], by_id_dir=no_by_id(tmp_path))) is None


def test_adapters_without_serial_number_are_told_apart_by_location_or_not_at_all(tmp_path: Path) -> None:
    identity = ports.UsbIdentity(0x1A86, 0x7523, None, "1-1.3")
    a = fake_port("/dev/ttyUSB2", 0x1A86, 0x7523, location="1-1.3")
    b = fake_port("/dev/ttyUSB3", 0x1A86, 0x7523, location="1-1.5")
    listed = ports.list_ports([a, b], by_id_dir=no_by_id(tmp_path))
    assert ports.find_port(identity, listed).device == "/dev/ttyUSB2"
    unplaced = ports.UsbIdentity(0x1A86, 0x7523, None, None)
    assert ports.find_port(unplaced, listed) is None  # two look-alikes: no guess
    assert ports.find_port(unplaced, listed, previous_device="/dev/ttyUSB3").device == "/dev/ttyUSB3"


def test_real_comports_runs() -> None:
    # No USB device here; this only checks the default source works on this machine.
    assert isinstance(ports.ports_report(), str)
