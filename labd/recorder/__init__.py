"""The MCAP recorder: one file per trial, written off the event loop (docs/architecture.md,
"Trial file (MCAP)").

    recorder = Recorder(data_dir)
    recorder.recover()                      # at start-up: `.part` files → `….recovered.mcap`
    rec = recorder.open_trial("demo", 3, "trap-1200ms", recipe_json=text,
                              config=settings.model_dump(mode="json"), calibration=None)
    rec.image(frame.host_time_ns, frame.frame_id, frame.image)
    rec.setpoint(t_ns, {"seq": k, "s": s, "v": v, "a": a, "pose": {...}})
    path = await asyncio.wrap_future(rec.finish(trial_row, "completed"))
"""

from labd.recorder.clock import TrialClock
from labd.recorder.recorder import Recorder
from labd.recorder.recovery import recover, recover_part
from labd.recorder.trial import (
    RecorderError,
    RecordingClosedError,
    RecordingStats,
    TrialRecording,
)

__all__ = [
    "Recorder",
    "RecorderError",
    "RecordingClosedError",
    "RecordingStats",
    "TrialClock",
    "TrialRecording",
    "recover",
    "recover_part",
]
