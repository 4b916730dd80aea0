"""`labd calibrate camera|mtf`: Zhang checkerboard calibration and the slanted-edge MTF."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from labd.cli.vision import read_mono8, roi_argument
from labd.vision import calibrate_camera
from labd.vision.calibration import DEFAULT_MIN_VIEWS
from labd.vision.frames import crop
from labd.vision.mtf import slanted_edge_mtf


def parse_board(text: str) -> tuple[int, int]:
    """Inner-corner counts from `"COLSxROWS"`, e.g. `9x6`."""
    parts = text.lower().split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"board must be COLSxROWS inner corners, e.g. 9x6, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"board needs ≥ 2 inner corners each way, got {text!r}")
    return cols, rows


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def register(commands: argparse._SubParsersAction) -> None:
    group = commands.add_parser("calibrate", help="camera calibration and optics MTF")
    sub = group.add_subparsers(dest="calibrate_command", required=True, metavar="ACTION")

    camera = sub.add_parser("camera", help="Zhang checkerboard calibration (k3 fixed)")
    camera.add_argument("images", nargs="+", type=Path, help="Mono8 views of the board")
    camera.add_argument("--board", type=parse_board, required=True, metavar="COLSxROWS",
                        help="inner corners of the checkerboard, e.g. 9x6")
    camera.add_argument("--square", type=_positive, required=True, metavar="MM",
                        help="square size (mm)")
    camera.add_argument("-o", "--output", type=Path, default=Path("calibration.json"),
                        help="calibration JSON to write (default: calibration.json)")
    camera.add_argument("--min-views", type=int, default=DEFAULT_MIN_VIEWS,
                        help=f"usable views required (default {DEFAULT_MIN_VIEWS})")
    camera.add_argument("--reference-view", type=int, default=0, metavar="INDEX",
                        help="the view with the board in the surface plane, for px → mm "
                             "(default: the first)")
    camera.set_defaults(handler=camera_command)

    mtf = sub.add_parser("mtf", help="slanted-edge MTF (ISO 12233 style)")
    mtf.add_argument("image", type=Path, help="Mono8 image of one slanted edge")
    mtf.add_argument("--pixel-pitch", type=_positive, default=4.8e-6, metavar="M",
                     help="sensor pixel pitch (m; default 4.8e-6, the PYTHON 2000)")
    mtf.add_argument("--magnification", type=_positive, metavar="M",
                     help="optical magnification (image/object) for object-plane figures")
    mtf.add_argument("--roi", type=roi_argument, metavar="X,Y,W,H",
                     help="region holding the edge (default: the whole image)")
    mtf.add_argument("--csv", type=Path, metavar="FILE",
                     help="also write the curve: frequency (cycles/px), MTF")
    mtf.set_defaults(handler=mtf_command)


def camera_command(args: argparse.Namespace) -> int:
    views = [read_mono8(path) for path in args.images]
    calibration = calibrate_camera(views, args.board, args.square * 1e-3,
                                   min_views=args.min_views, reference_view=args.reference_view)
    calibration.save(args.output)
    k = calibration.matrix
    print(json.dumps({
        "output": str(args.output),
        "rms_px": calibration.rms_px,
        "views_used": calibration.views_used,
        "views_total": calibration.views_total,
        "fx_px": k[0, 0], "fy_px": k[1, 1], "cx_px": k[0, 2], "cy_px": k[1, 2],
        "dist_coeffs": list(calibration.dist_coeffs),
        "pixel_size_mm": calibration.pixel_size_m * 1e3,
    }, indent=2))
    return 0


def mtf_command(args: argparse.Namespace) -> int:
    image = crop(read_mono8(args.image), args.roi)
    result = slanted_edge_mtf(image, pixel_pitch_m=args.pixel_pitch,
                              magnification=args.magnification)
    print(json.dumps({"image": str(args.image), **result.summary()}, indent=2))
    if args.csv is not None:
        rows = "\n".join(f"{f:.6f},{m:.6f}" for f, m in
                         zip(result.frequencies_cy_px, result.mtf, strict=True))
        args.csv.write_text("frequency_cy_px,mtf\n" + rows + "\n")
    return 0
