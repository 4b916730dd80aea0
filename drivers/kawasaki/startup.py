"""Start-up checks of the controller, as Kawasaki's ROS driver makes them before RTC (activate()).

- the robot name (`krnx_GetRobotName`) must start with the configured model, or a wrong arm
  (or a wrong controller address) would take labd's joint-space plan;
- the axis count (`TYPE SYSDATA(ZROB.NOWAXIS,1)`) must be the six the compensation mask covers;
- the AS switch `ZDBLREFFLT_MODSTABLE`, which the ROS driver turns off for RTC and turns back on
  at close, is turned off likewise and restored by `restore()`.

Monitor commands go through `krnx_ExecMon`; AS prints a switch as -1 (ON) or 0 (OFF).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.kawasaki.faults import NotReadyError
from drivers.kawasaki.krnx import KrnxApi
from drivers.kawasaki.krnx_codes import ARM_AXES

MODSTABLE = "ZDBLREFFLT_MODSTABLE"


@dataclass(frozen=True, slots=True)
class ControllerCheck:
    """What the start-up checks found, and what `restore()` must undo."""

    robot_name: str
    axes: int
    modstable_was_on: bool


def _number(krnx: KrnxApi, command: str) -> int:
    text = krnx.exec_mon(command)
    try:
        return int(float(text.split()[0]))
    except (IndexError, ValueError):
        raise NotReadyError(f"the controller answered {text!r} to {command!r}, not a number")\
            from None


def check_controller(krnx: KrnxApi, robot: int = 0, model: str = "MC004N") -> ControllerCheck:
    """Check the arm is the expected one with six axes, and turn ZDBLREFFLT_MODSTABLE off.

    Raises NotReadyError naming what differs; nothing is changed on the controller then."""
    name = krnx.get_robot_name(robot)
    if not name.startswith(model):
        raise NotReadyError(f"the controller reports robot {name!r}, not a {model}: check"
                            " robot.controller_host (and robot.motion.robot_model)")
    axes = _number(krnx, f"TYPE SYSDATA(ZROB.NOWAXIS,{robot + 1})")
    if axes != ARM_AXES:
        raise NotReadyError(f"robot {name} has {axes} axes; labd drives {ARM_AXES}")
    was_on = _number(krnx, f"TYPE SWITCH({MODSTABLE})") == -1
    if was_on:
        krnx.exec_mon(f"SW {MODSTABLE}=OFF")
    return ControllerCheck(name, axes, was_on)


def restore(krnx: KrnxApi, check: ControllerCheck) -> None:
    """Put back what `check_controller` changed (at close)."""
    if check.modstable_was_on:
        krnx.exec_mon(f"SW {MODSTABLE}=ON")
