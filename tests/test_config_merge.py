"""firmware/common/config.merge: board.json over a board kind's defaults; an unknown key or a
value of the wrong kind stops the boot with a message naming it. Under CPython and in the
genuine MicroPython VM (the ESP32's own rules for bool/int/float)."""

import json
import pathlib
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "firmware"))
from common import config  # noqa: E402

sys.path.remove(str(REPO / "firmware"))

DEFAULTS = {
    "node": "m",
    "legs": [1, 2],
    "mqtt": {"port": 1883, "connect_timeout": 0.4},
    "motion": {"v_max_mm_s": 112.0, "lag_ms": 30, "antiwindup": True},
    "imu": {"placement": "P1"},
}

GOOD = [
    {"motion": {"v_max_mm_s": 72}},  # JSON 72 for a float default
    {"motion": {"v_max_mm_s": 72.1, "lag_ms": 20, "antiwindup": False}},
    {"imu": {"placement": [0x24, 0x00]}},  # a name or the raw values
    {"legs": [3, 4], "mqtt": {"connect_timeout": 1}},
]
BAD = [
    (
        {"motion": {"v_max_mm_s": "fast"}},
        "board.json.motion.v_max_mm_s must be a number, not a string",
    ),
    ({"motion": {"lag_ms": 30.5}}, "board.json.motion.lag_ms must be an integer, not a number"),
    (
        {"motion": {"lag_ms": True}},
        "board.json.motion.lag_ms must be an integer, not true or false",
    ),
    (
        {"motion": {"antiwindup": 1}},
        "board.json.motion.antiwindup must be true or false, not an integer",
    ),
    ({"legs": "1,2"}, "board.json.legs must be a list, not a string"),
    ({"mqtt": {"port": None}}, "board.json.mqtt.port must be an integer, not null"),
    ({"motion": 5}, "board.json.motion must be an object"),
    ({"motion": {"v_max": 1}}, "board.json.motion: unknown key 'v_max'"),
]


@pytest.mark.parametrize("override", GOOD)
def test_values_of_the_defaults_kind_are_taken(override):
    out = config.merge(DEFAULTS, override)
    for k, v in override.items():
        if isinstance(v, dict):
            assert {kk: out[k][kk] for kk in v} == v
        else:
            assert out[k] == v


@pytest.mark.parametrize("override, message", BAD)
def test_a_wrong_kind_is_refused_with_its_name(override, message):
    with pytest.raises(ValueError) as e:
        config.merge(DEFAULTS, override)
    assert str(e.value) == message


def test_the_same_in_the_micropython_vm():
    from tools.dev import mpvm

    if mpvm.shutil.which("node") is None:
        pytest.skip("node is not installed (developer set)")
    code = "\n".join(
        [
            "import json",
            "from common import config",
            "D = json.loads(%r)" % json.dumps(DEFAULTS),
            "for o in json.loads(%r):" % json.dumps(GOOD),
            "    config.merge(D, o)",
            "for o, m in json.loads(%r):" % json.dumps(BAD),
            "    try:",
            "        config.merge(D, o)",
            "        print('ACCEPTED', o)",
            "    except ValueError as e:",
            "        print('OK' if str(e) == m else 'WRONG ' + str(e))",
        ]
    )
    out = mpvm.run(code, paths={"/lib": "firmware"})
    assert out.split() == ["OK"] * len(BAD), out
