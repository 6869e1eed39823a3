"""Backends declare what they can do (``hardware.backends``); checks read the declaration, not the name."""

from __future__ import annotations

import dataclasses
from types import MappingProxyType

import pytest

from hardware import backends
from hardware.arenas import Arena
from hardware.backends import BACKENDS, traits, with_trait
from kinematics import GaitParams, RobotGeometry
from server.core import Rejected
from server.core.commands import SetArena
from server.core.validate import Context, validate
from server.settings import load_settings

pytestmark = pytest.mark.unit


def _context(backend: str) -> Context:
    return Context(motion="idle", safety="ok", target=GaitParams(), geometry=RobotGeometry(),
                   speed_margin=0.5, motor_ids=frozenset(), backend=backend)


def test_each_backend_declares_its_traits() -> None:
    assert tuple(BACKENDS) == ("emulator", "dynamixel", "sim", "fake")
    assert with_trait("real_hardware") == ("dynamixel",)
    assert with_trait("arenas") == with_trait("world_truth") == with_trait("seeded") == ("sim",)
    assert with_trait("lockstep_setting") == ("emulator", "fake")
    assert all(t.name == name for name, t in BACKENDS.items())


def test_an_unknown_backend_is_refused_naming_the_known_ones() -> None:
    with pytest.raises(ValueError,
                       match="backend must be one of emulator, dynamixel, sim, fake, got 'mujoco'"):
        traits("mujoco")


def test_the_arena_gate_reads_the_trait_not_the_name(monkeypatch: pytest.MonkeyPatch) -> None:
    command = SetArena(Arena(kind="lattice"))
    with pytest.raises(Rejected, match="only the physics twin has one"):
        validate(command, _context("emulator"))
    assert validate(command, _context("sim")) is command
    # An emulator that declared an arena would pass the same gate: nothing checks the name.
    declared = {**BACKENDS, "emulator": dataclasses.replace(BACKENDS["emulator"], arenas=True)}
    monkeypatch.setattr(backends, "BACKENDS", MappingProxyType(declared))
    assert validate(command, _context("emulator")) is command


def test_settings_ask_the_traits_for_the_device_and_lockstep(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="needs --device"):
        load_settings(overrides={"backend": "dynamixel"})
    lockstep = {"lockstep": True, "pacing": False, "emulator_process": False}
    assert load_settings(overrides=lockstep).lockstep
    declared = {**BACKENDS, "emulator": dataclasses.replace(BACKENDS["emulator"], lockstep_setting=False,
                                                            real_hardware=True)}
    monkeypatch.setattr(backends, "BACKENDS", MappingProxyType(declared))
    with pytest.raises(ValueError, match="only the emulator runs in lockstep"):
        load_settings(overrides=lockstep)
    with pytest.raises(ValueError, match="needs --device"):
        load_settings(overrides={"backend": "emulator"})
