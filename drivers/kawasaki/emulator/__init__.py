"""The controller emulator: a loopback F60 (AS command channel, RTC endpoint, servo model)."""

from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.kawasaki.emulator.controller import EmulatorError, StatusBit
from drivers.kawasaki.emulator.emulator import Emulator, MotionSample

__all__ = ["Emulator", "EmulatorConfig", "EmulatorError", "MotionSample", "StatusBit"]
