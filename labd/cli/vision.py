"""`labd vision extract IMAGES…`: the free surface of each image, one JSON line per image."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from labd.config import load_settings
from labd.vision import FrameError, MeasuredRegion, SurfaceExtractor


def roi_argument(text: str) -> MeasuredRegion:
    """`--roi X,Y,W,H` for argparse, with the validator's message on error."""
    try:
        return MeasuredRegion.parse(text)
    except ValueError as exc:  # pydantic's ValidationError is a ValueError too
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(commands: argparse._SubParsersAction) -> None:
    group = commands.add_parser("vision", help="measure the free surface in camera images")
    sub = group.add_subparsers(dest="vision_command", required=True, metavar="ACTION")
    extract = sub.add_parser(
        "extract", help="print the fitted surface of each image as one JSON line",
        description="Exit status: 0 when every image gave a trusted fit, 1 otherwise.")
    extract.add_argument("images", nargs="+", type=Path, help="Mono8 images (PNG, TIFF, …)")
    extract.add_argument("--method", choices=("classic", "subpixel"),
                         help="classic: the seed's pipeline; subpixel: the robust one"
                              " (default: the config's vision.method)")
    extract.add_argument("--tank-length", type=float, metavar="M",
                         help="tank length L (m) for η = slope·L/2 (default: the config's tank)")
    extract.add_argument("--roi", type=roi_argument, metavar="X,Y,W,H",
                         help="measured region in pixels (default: the config's vision.roi,"
                              " else the whole image)")
    extract.add_argument("--axis-sign", type=int, choices=(1, -1),
                         help="+1 when the flask axis s grows with the image column"
                              " (default: the config's vision.axis_sign)")
    extract.add_argument("--calibration", type=Path, metavar="FILE",
                         help="calibration JSON from `labd calibrate camera` (undistorts points)")
    extract.set_defaults(handler=extract_command)


def read_mono8(path: Path) -> NDArray[np.uint8]:
    """An image file as a 2-D uint8 array; anything else is an error naming the file."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise OSError(f"{path}: not a readable image")
    if image.dtype != np.uint8 or image.ndim != 2:
        raise FrameError(f"{path}: expected a Mono8 image (8-bit, one channel), got "
                         f"{image.dtype} with shape {image.shape}")
    return image


def extract_command(args: argparse.Namespace) -> int:
    settings = load_settings(args.config)
    tank_length = args.tank_length if args.tank_length is not None else settings.tank.length
    # The station's own vision settings (the daemon measures its frames with them), with what
    # the command line changes.
    overrides = {key: value for key, value in (
        ("method", args.method), ("roi", args.roi), ("axis_sign", args.axis_sign),
        ("calibration_file", args.calibration)) if value is not None}
    config = settings.vision.model_copy(update=overrides)
    extractor = SurfaceExtractor(config, tank_length=tank_length)
    all_ok = True
    for path in args.images:
        try:
            row = {"image": str(path), **extractor.extract(read_mono8(path)).as_dict()}
        except (OSError, FrameError) as exc:
            row = {"image": str(path), "ok": False, "error": str(exc)}
        all_ok &= bool(row["ok"])
        print(json.dumps(row), flush=True)
    return 0 if all_ok else 1
