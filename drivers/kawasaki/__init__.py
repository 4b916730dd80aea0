"""The Kawasaki MC004N / F60 driver: AS command channel, KRNX RTC stream and its emulator.

    robot.Robot            the async facade the scheduler uses (connect, status, pose, home,
                           reset, run(recipe, start_pose))
    pose.Pose              SI pose (m, rad); XYZOAT conversions at the boundary
    command_client         asyncio client of the AS command channel (PROTOCOL.md §1)
    protocol               that channel's line codec
    krnx.KrnxApi           the KRNX calls, with two implementations:
      krnx_ctypes            libkrnx through ctypes (lab)
      emulator_client        the *client* side of the emulator's RTC endpoint (simulation,
                             tests); the server side is emulator/rtc_server.py
    rt_process.ProcessKrnx KRNX and the streamer in a child process of their own
    streaming.Streaming    where a stream runs (in a thread, or ProcessKrnx's child)
    startup                robot name, axis count and ZDBLREFFLT_MODSTABLE at connect
    planning               recipe check and IK planning before a trial
    streamer.Streamer      the 4 ms loop (PROTOCOL.md §2)
    emulator.Emulator      the loopback F60, the *server* side (PROTOCOL.md §3)
    faults                 typed exceptions
"""
