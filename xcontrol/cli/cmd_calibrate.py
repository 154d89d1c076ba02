"""``xcontrol calibrate``: compute a frame alignment from measured point pairs and store it.

Example::

    xcontrol calibrate --points marker_points.csv --from camera --to world --out camera_world.yaml

The points file holds the same physical points measured in both frames (YAML ``from``/``to``
lists or ``pairs``, or CSV ``from_x,from_y,from_z,to_x,to_y,to_z``; see
:func:`xcontrol.calibration.store.load_point_pairs`). The fit is Kabsch (rigid) or, with
``--scale``, Umeyama (with a uniform scale); the residual is printed and stored with the
points and the date. An existing output file is kept unless ``--force`` is given. This is the
only place calibration may ask the user anything; drivers only load the files.
"""

from __future__ import annotations

import argparse
import math
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit a frame alignment from point pairs and save it")
    p.add_argument("--points", required=True, metavar="FILE",
                   help="point pairs (.yaml/.yml with from/to or pairs, or .csv)")
    p.add_argument("--from", dest="from_frame", required=True, metavar="FRAME",
                   help="frame the 'from' points are measured in (e.g. camera)")
    p.add_argument("--to", dest="to_frame", required=True, metavar="FRAME",
                   help="frame the 'to' points are measured in (e.g. world)")
    p.add_argument("--scale", action="store_true", help="also fit a uniform scale (Umeyama)")
    p.add_argument("--out", required=True, metavar="FILE", help="calibration YAML to write")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--note", default="", help="free text stored with the calibration")
    p.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from xcontrol.calibration.store import calibrate, load_point_pairs, save_calibration

    pf, pt = load_point_pairs(args.points)
    note = args.note or f"from {args.points}"
    cal = calibrate(pf, pt, args.from_frame, args.to_frame, with_scale=args.scale, note=note)
    path = save_calibration(cal, args.out, overwrite=args.force)
    from xcontrol.control.alignment import Transform

    angle = Transform(cal.rotation, cal.translation, cal.scale).rotation_angle
    t = cal.translation
    sys.stdout.write(
        f"{cal.from_frame} -> {cal.to_frame}: {cal.n_points} point pairs, residual rms "
        f"{cal.rms_m * 1e3:.3f} mm, max {cal.max_m * 1e3:.3f} mm\n"
        f"  rotation {math.degrees(angle):.3f} deg, translation "
        f"[{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] m, scale {cal.scale:.6f}\n"
        f"  written to {path}\n")
    return 0
