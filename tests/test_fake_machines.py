"""The VM scenarios' fake hardware stays a subset of the one strict emulation of `machine`.

host_emulator/machine.py is the strict stand-in for the ESP32 port's `machine` (CPython only:
it lives in the emulator's world of boards, clocks and devices). The scenarios in tests/vm run
in the genuine MicroPython VM as well, which can import none of that, and their fakes must not
allocate on the control path (their heap is measured): tests/vm/fakehw.py (Pin, PWM) and
tests/vm/mp/machine.py (the VM's `machine`: fakehw's Pin and PWM, a WDT) are their own. What
they offer, the strict one offers too, with the same constants and the same argument names,
so a scenario cannot lean on a call the board does not have."""

import importlib.util
import inspect
import pathlib
import sys

import pytest

from host_emulator import machine as strict

VM_DIR = str(pathlib.Path(__file__).resolve().parent / "vm")


def _vm_modules():
    """tests/vm/fakehw.py and tests/vm/mp/machine.py, imported as the scenarios import them
    (`fakehw` by name, from tests/vm on the path)."""
    sys.path.insert(0, VM_DIR)
    try:
        hw = importlib.import_module("fakehw")
        spec = importlib.util.spec_from_file_location("vm_machine", VM_DIR + "/mp/machine.py")
        machine = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(machine)
        return hw, machine
    finally:
        sys.path.remove(VM_DIR)


fakehw, vm_machine = _vm_modules()


def _public(cls):
    return {name: getattr(cls, name) for name in vars(cls) if not name.startswith("_")}


FAKES = [("fakehw.Pin", fakehw.Pin, strict.Pin), ("fakehw.PWM", fakehw.PWM, strict.PWM)]


@pytest.mark.parametrize("name, fake, real", FAKES, ids=[f[0] for f in FAKES])
def test_the_fakes_offer_only_what_the_strict_machine_offers(name, fake, real):
    for attr, value in _public(fake).items():
        assert hasattr(real, attr), "%s.%s: not in host_emulator.machine" % (name, attr)
        if isinstance(value, int):
            assert getattr(real, attr) == value, "%s.%s differs" % (name, attr)
        elif callable(value):
            fake_args = [p for p in inspect.signature(value).parameters if p != "self"]
            real_params = inspect.signature(getattr(real, attr)).parameters
            if any(p.kind == p.VAR_POSITIONAL for p in real_params.values()):
                continue  # value(*args): any positional arguments (it counts them itself)
            assert set(fake_args) <= set(real_params), "%s.%s%s: the board has %s" % (
                name,
                attr,
                tuple(fake_args),
                tuple(real_params),
            )


@pytest.mark.parametrize("name, fake, real", FAKES, ids=[f[0] for f in FAKES])
def test_the_fakes_are_made_as_the_boards_are(name, fake, real):
    fake_args = list(inspect.signature(fake).parameters)[1:]  # the first: the id / the pin
    real_args = list(inspect.signature(real).parameters)[1:]
    assert set(fake_args) <= set(real_args), "%s%s: the board has %s" % (
        name,
        tuple(fake_args),
        tuple(real_args),
    )


def test_the_vm_machine_builds_on_fakehw():
    vm = vm_machine
    assert vm.Pin is fakehw.Pin and vm.PWM is fakehw.PWM
    assert set(inspect.signature(vm.WDT).parameters) <= set(
        inspect.signature(strict.WDT).parameters
    )
    assert {n for n in _public(vm.WDT)} <= {n for n in _public(strict.WDT)}


def test_the_fake_pwm_rejects_what_the_board_rejects():
    with pytest.raises(ValueError, match="duty_u16 must be from 0 to 65535"):
        fakehw.PWM(fakehw.Pin(14)).duty_u16(65536)
