"""`labd export frames MCAP -o DIR`: a trial's camera frames as PNG files, for the vision and
calibration commands (`labd vision extract DIR/*.png`) and for eyes.

Each file is named `frame_<id>_t<seconds>s.png`: the camera frame id (gaps in the ids are the
drops) and the time since the file's first frame (s), so the names sort in time order.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2

from drivers.ids.replay import mcap_frames
from labd.cli.exits import EPILOG
from labd.recorder.topics import CAMERA_IMAGE


def register(commands: argparse._SubParsersAction) -> None:
    group = commands.add_parser("export", help="export data from trial files")
    sub = group.add_subparsers(dest="export_command", required=True, metavar="WHAT")
    frames = sub.add_parser(
        "frames", help="a trial's camera frames as PNG files", epilog=EPILOG,
        description="Write the frames of an MCAP trial file as PNG files named "
                    "frame_<id>_t<seconds>s.png (time from the file's first frame).")
    frames.add_argument("mcap", type=Path, metavar="MCAP", help="trial file (.mcap)")
    frames.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                        help="folder for the PNG files (created if need be)")
    frames.add_argument("--every", type=positive_int, default=1, metavar="N",
                        help="keep every N-th frame (default: all)")
    frames.add_argument("--range", type=time_range, metavar="T0:T1",
                        help="only frames from T0 to T1 s after the first (either may be empty)")
    frames.add_argument("--json", action="store_true", help="print the files written as JSON")
    frames.set_defaults(handler=frames_command)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def time_range(text: str) -> tuple[float, float]:
    """`T0:T1` in seconds; an empty side is open (`:0.5`, `1.2:`)."""
    start, colon, end = text.partition(":")
    if not colon:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds, got {text!r}")
    try:
        t0 = float(start) if start.strip() else 0.0
        t1 = float(end) if end.strip() else float("inf")
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds, got {text!r}") from None
    if not t0 <= t1 or t0 < 0:
        raise argparse.ArgumentTypeError(f"need 0 ≤ T0 ≤ T1, got {text!r}")
    return t0, t1


def frame_name(frame_id: int, t_s: float) -> str:
    return f"frame_{frame_id:06d}_t{t_s:08.4f}s.png"


def export_frames(mcap: Path, output: Path, *, every: int = 1,
                  window_s: tuple[float, float] = (0.0, float("inf"))) -> list[Path]:
    """Write every `every`-th frame of `mcap` inside `window_s` (s from the first frame) as PNG
    into `output`; returns the files written, in time order."""
    if not mcap.is_file():
        raise FileNotFoundError(2, "No such file", str(mcap))
    output.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    first_ns: int | None = None
    kept = 0
    for frame in mcap_frames(mcap, CAMERA_IMAGE):
        first_ns = frame.time_ns if first_ns is None else first_ns
        t_s = (frame.time_ns - first_ns) / 1e9
        if t_s > window_s[1]:
            break
        if t_s < window_s[0]:
            continue
        kept += 1
        if (kept - 1) % every:
            continue
        path = output / frame_name(frame.frame_id, t_s)
        if not cv2.imwrite(str(path), frame.image):
            raise OSError(f"{path.resolve()}: could not write the PNG")
        written.append(path)
    if first_ns is None:
        raise ValueError(f"{mcap.resolve()} holds no {CAMERA_IMAGE} frames")
    return written


def frames_command(args: argparse.Namespace) -> int:
    window = args.range or (0.0, float("inf"))
    written = export_frames(args.mcap, args.output, every=args.every, window_s=window)
    if args.json:
        print(json.dumps([str(p.resolve()) for p in written], indent=2))
    else:
        print(f"wrote {len(written)} frame{'s' * (len(written) != 1)} to {args.output}")
    return 0
