"""The start-up checks the ROS driver makes: robot name, axis count, ZDBLREFFLT_MODSTABLE."""

from __future__ import annotations

import pytest

from drivers.kawasaki.emulator import Emulator, EmulatorConfig
from drivers.kawasaki.emulator_client import EmulatorKrnx
from drivers.kawasaki.faults import KrnxError, NotReadyError
from drivers.kawasaki.robot import Robot, RobotConfig
from drivers.kawasaki.startup import MODSTABLE, check_controller, restore


async def test_connect_turns_modstable_off_and_close_turns_it_back_on() -> None:
    with Emulator() as emulator:
        assert emulator.model.switches[MODSTABLE] is True
        robot = Robot.for_emulator(emulator)
        await robot.connect()
        try:
            assert robot.controller is not None
            assert robot.controller.robot_name == "MC004N-A001" and robot.controller.axes == 6
            assert emulator.model.switches[MODSTABLE] is False
        finally:
            await robot.close()
        assert emulator.model.switches[MODSTABLE] is True


async def test_a_switch_already_off_is_left_off() -> None:
    with Emulator() as emulator:
        emulator.model.switches[MODSTABLE] = False
        async with Robot.for_emulator(emulator):
            pass
        assert emulator.model.switches[MODSTABLE] is False


async def test_the_wrong_arm_is_refused_before_anything_changes() -> None:
    with Emulator(EmulatorConfig(robot_name="RS007N-A001")) as emulator:
        robot = Robot.for_emulator(emulator, RobotConfig(robot_model="MC004N"))
        with pytest.raises(NotReadyError, match=r"reports robot 'RS007N-A001', not a MC004N"):
            await robot.connect()
        await robot.close()
        assert emulator.model.switches[MODSTABLE] is True


def test_monitor_commands_round_trip_and_unknown_ones_are_as_errors() -> None:
    with Emulator() as emulator:
        krnx = EmulatorKrnx(*emulator.rtc_address)
        krnx.open()
        try:
            assert krnx.exec_mon(f"TYPE SWITCH({MODSTABLE})").split() == ["-1"]
            check = check_controller(krnx)
            assert check.modstable_was_on
            assert krnx.exec_mon(f"TYPE SWITCH({MODSTABLE})").split() == ["0"]
            restore(krnx, check)
            assert krnx.exec_mon(f"TYPE SWITCH({MODSTABLE})").split() == ["-1"]
            with pytest.raises(KrnxError, match="KRNX_E_ASERROR"):
                krnx.exec_mon("SW NO_SUCH_SWITCH=ON")
        finally:
            krnx.close()
