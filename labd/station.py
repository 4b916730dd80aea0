"""The station: the arm, the camera and the vision, built from the configuration.

In simulation (`robot.driver = "emulator"`) the controller emulator runs in this process on
loopback ports, the digital twin's liquid follows the emulator's servo motion, and the synthetic
camera films the twin. In the lab the same `Robot` talks to the F60 through libkrnx and the AS
command server, and the camera is the IDS U3-3160CP. Nothing downstream can tell them apart.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import AsyncIterator
from dataclasses import dataclass

import numpy as np
import structlog

from drivers.ids import make_source
from drivers.ids.source import FrameSource
from drivers.kawasaki.command_client import CommandClient
from drivers.kawasaki.emulator import Emulator
from drivers.kawasaki.krnx import KrnxApi
from drivers.kawasaki.krnx_ctypes import CtypesKrnx
from drivers.kawasaki.planning import unit_axis
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.robot import Robot
from drivers.kawasaki.rt_process import ProcessKrnx
from drivers.twin.liquid import LiquidTruth
from drivers.twin.world import TwinWorld
from labd.config import Settings
from labd.scheduler.trial import StationGeometry
from labd.vision.extractor import SurfaceExtractor

log = structlog.get_logger("labd.station")

TWIN_WAIT_FOR_MOTION_S = 1.0
"""How long (s) the twin's camera waits for the emulated arm's motion to cover a frame's exposure
before it draws the liquid from the motion known so far (`drivers.twin.liquid.LiquidTwin`)."""


@dataclass
class Station:
    robot: Robot
    camera: FrameSource | None
    extractor: SurfaceExtractor
    geometry: StationGeometry
    emulator: Emulator | None = None
    twin: TwinWorld | None = None


def _lab_robot(settings: Settings) -> Robot:
    section = settings.robot
    if section.libkrnx is None:
        raise ValueError("robot.libkrnx must name the vendor's libkrnx.so for driver = 'krnx'")
    command = CommandClient(section.controller_host, section.command_port)
    factory = functools.partial(CtypesKrnx, section.libkrnx, section.controller_host)
    krnx: KrnxApi = ProcessKrnx(factory) if section.rt_process else factory()
    return Robot(command, krnx, section.motion)


@contextlib.asynccontextmanager
async def open_station(settings: Settings) -> AsyncIterator[Station]:
    """Start (simulation) or connect to (lab) everything, and take it all down afterwards."""
    section = settings.robot
    emulator = Emulator(section.emulator).start() if settings.simulated else None
    try:
        robot = (Robot.for_emulator(emulator, section.motion, rt_process=section.rt_process)
                 if emulator else _lab_robot(settings))
        await robot.connect()
        try:
            home = (Pose.from_xyzoat_mm_deg(section.home_pose_mm_deg)
                    if section.home_pose_mm_deg is not None else await robot.pose())
            geometry = StationGeometry(
                axis=np.asarray(unit_axis(section.motion.axis)), home=home,
                position_tolerance_m=section.motion.pose_tolerance,
                orientation_tolerance_rad=section.motion.orientation_tolerance)
            twin = None
            if emulator is not None:
                twin = TwinWorld(LiquidTruth(settings.msd_model(), settings.twin),
                                 geometry.axis, cycle_s=emulator.config.cycle,
                                 wait_for_motion_s=TWIN_WAIT_FOR_MOTION_S)
                emulator.add_motion_listener(twin.on_motion)
            camera = make_source(settings.camera, eta_at=twin.eta_at if twin else None,
                                 tank_length_m=settings.tank.length)
            await camera.open()
            try:
                extractor = SurfaceExtractor(settings.vision, settings.tank.length)
                log.info("station.ready", simulated=settings.simulated,
                         home=home.to_xyzoat_mm_deg(), camera=settings.camera.driver)
                yield Station(robot, camera, extractor, geometry, emulator, twin)
            finally:
                await camera.close()
        finally:
            await robot.close()
    finally:
        if emulator is not None:
            emulator.stop()
