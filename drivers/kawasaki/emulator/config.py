"""Settings of the controller emulator, validated at the boundary (CLI, daemon config, tests)."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from drivers.kawasaki.kinematics import HOME_JOINTS


class EmulatorConfig(BaseModel):
    """How the emulated F60 behaves. Angles in rad, times in s."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    cycle: float = Field(default=0.004, gt=0.0005, le=0.1, description="RTC cycle (s)")
    drift_ppm: float = Field(default=30.0, ge=-5000, le=5000,
                             description="controller clock rate error against the host (ppm)")
    fifo_capacity: int = Field(default=16, ge=1, le=1024,
                               description="RTC compensation FIFO slots; overflow is an error")
    substeps: int = Field(default=4, ge=1, le=64,
                          description="servo steps per cycle (linear interpolation between them)")
    servo_bandwidth_hz: float = Field(default=12.0, gt=0, le=500, description="servo bandwidth")
    servo_damping: float = Field(default=1.0, gt=0, le=10, description="servo damping ratio")
    comp_step_limit: float = Field(default=0.03, gt=0, le=1.0,
                                   description="largest compensation change per cycle (rad)")
    comp_range: float = Field(default=math.pi, gt=0, le=2 * math.pi,
                              description="largest |compensation| from the RTC start (rad)")
    joint_limit: float = Field(default=math.radians(170), gt=0, le=2 * math.pi,
                               description="|joint| software limit, every axis (rad)")
    home_joints: tuple[float, float, float, float, float, float] = HOME_JOINTS
    home_speed: float = Field(default=1.0, gt=0, le=10, description="HOME joint speed (rad/s)")
    realtime_priority: int | None = Field(
        default=40, ge=1, le=99,
        description="SCHED_FIFO priority of the tick thread (it stands in for a real-time"
                    " controller); None, or no CAP_SYS_NICE: normal scheduling")
    # A loaded host blocks the tick thread (CPU, the GIL) for a few hundred ms now and then,
    # and a clean-clone CI run once saw 3.2 s; the controller it stands for would have applied
    # the samples that arrived meanwhile, so the cycle catches up. Restarting the clock drops
    # those ticks and overflows the FIFO.
    max_lag: float = Field(default=5.0, gt=0, le=10,
                           description="behind its schedule by more than this (s), the controller"
                                       " restarts its clock instead of catching up")
    robot_name: str = Field(default="MC004N-A001", pattern=r"^[A-Z0-9-]{1,15}$",
                            description="what krnx_GetRobotName answers")
    hold_before_kill: float = Field(default=0.2, ge=0, le=2,
                                    description="RESET and RTC STOP: wait between MC HOLD and"
                                                " MC KILL, as labd_srv.as does (s)")
    heartbeat_timeout: float = Field(default=2.0, gt=0, le=600,
                                     description="hold the robot after this long without a"
                                                 " command-channel message (s)")
