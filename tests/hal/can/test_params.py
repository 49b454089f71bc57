"""The hal.can config section: declared fields, validation messages, a light import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hal.can.params import CanParams
from hal.params import ConfigError, build, iter_params

ROOT = Path(__file__).resolve().parents[3]


def test_importing_the_section_loads_neither_python_can_nor_cantools() -> None:
    code = (
        "import sys, hal.can.params; "
        "print(sorted(m for m in ('can', 'cantools', 'numba') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout
    assert out.strip() == "[]"


def test_every_field_has_a_description() -> None:
    for key, _, meta in iter_params(CanParams()):
        assert meta.get("doc"), key


def test_a_bench_section_builds() -> None:
    p = build(
        CanParams,
        {
            "interface": "udp_multicast",
            "channel": "239.74.163.2",
            "bus_options": ["port=43163", "hop_limit=1", "fd=false"],
            "bitrate": 0,
            "receive_ids": [0x110, 0x120],
            "absent": ["voltage"],
            "timeouts": {"deflection": 0.05},
            "record_path": "runs/drive.blf",
        },
        prefix="hal.can",
    )
    assert p.bus_kwargs() == {"port": 43163, "hop_limit": 1, "fd": False}
    assert p.receive_ids == (0x110, 0x120)
    assert p.timeouts.deflection == 0.05 and p.timeouts.seat_acc == 0.03


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"record_path": "x.mf4"}, "record_path must end in"),
        ({"absent": ["speed"]}, "not a channel"),
        ({"bus_options": ["port"]}, "key=value"),
        ({"bus_options": ["channel=can1"]}, "has its own option"),
        ({"receive_ids": [0x800]}, "above the maximum"),
        ({"timeouts": {"current": 0.0}}, "below the minimum"),
        ({"signals": {"deflection": "Deflection"}}, "FRAME.Signal"),
        ({"interface": " "}, "python-can interface"),
        ({"bitrat": 1}, "unknown option"),
        ({"signals": {"preview": "PreviewFloorVel"}}, "FRAME.Signal"),
        ({"signals": {"preview_lead": "PreviewLead"}}, "FRAME.Signal"),
        (
            {
                "signals": {
                    "preview": "PREVIEW.PreviewFloorVel",
                    "preview_lead": "IMU_ACCEL.SeatAcc",
                }
            },
            "preview_lead must be a signal of",
        ),
        ({"timeouts": {"preview": 11.0}}, "above the maximum"),
    ],
)
def test_bad_values_are_config_errors_naming_the_key(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as err:
        build(CanParams, data, prefix="hal.can")
    assert str(err.value).startswith("hal.can")
