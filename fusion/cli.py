"""The ``skyfix`` command line: thin argument parsing over library functions.

Each command builds its configuration and calls one function of ``fusion.pipeline`` (or of the
module that owns the job), which a test or a notebook can call too. A known error
(:class:`fusion.core.errors.SkyfixError`) prints one line and exits 1; ``--debug`` shows the
traceback.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from fusion.core.errors import SkyfixError, os_error_message

EXAMPLES = {
    "demo": "skyfix demo --out demo-out",
    "simulate": "skyfix simulate /tmp/seq --preset set-like --seed 3",
    "localize": "skyfix localize /tmp/seq --out /tmp/run --debug-images",
    "smooth": "skyfix smooth /tmp/seq --out /tmp/run",
    "filter": "skyfix filter /tmp/seq --out /tmp/run-online --estimator ekf",
    "evaluate": "skyfix evaluate /tmp/run/trajectory.csv /tmp/seq/reference.csv --align none --json",
    "fuse": "skyfix fuse --frames seq/frames.csv --gps seq/gps.csv --odometry run/odometry.csv "
            "--fixes run/fixes.csv --reference seq/reference.csv --out /tmp/fused",
    "export": "skyfix export /tmp/run --format kml --out /tmp/run.kml",
    "import": "skyfix import ride.mp4 --track ride.gpx --aerial ortho.tif --out /tmp/seq --rate 2 "
              "--hfov 120 --height 1.9",
    "import-kitti": "skyfix import-kitti 2011_09_26/2011_09_26_drive_0001_sync --aerial ortho.tif --out /tmp/kitti01",
    "bench": "skyfix bench --quick --json bench.json",
    "config": "skyfix config show demo",
    "check": "skyfix check /tmp/seq",
}


FORCE_HELP = ("replace the output folder if it is a previous skyfix output (it carries .skyfix-output); a "
              "folder skyfix did not write is never replaced")


class UsageError(SkyfixError):
    """A command line argparse refuses (an unknown option, a missing or malformed value)."""


class _Parser(argparse.ArgumentParser):
    """argparse, whose refusals are one line and exit 1 like every other (argparse itself prints the
    usage block and exits 2, the code skyfix keeps for its own internal errors)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)")


def _cmd(sub: argparse._SubParsersAction, name: str, help_text: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_text, description=help_text, epilog=f"example:\n  {EXAMPLES[name]}",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    return p


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", default=None,
                   help="preset name in configs/ or a YAML file (default: the sequence's kind, else default)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value, e.g. --set matcher.name=orb (repeatable)")


def _add_evaluate(sub: Any) -> None:
    """``skyfix evaluate``: its file, frame and alignment options."""
    p = _cmd(sub, "evaluate", "ATE / RPE of any trajectory against a reference")
    p.add_argument("est", type=Path)
    p.add_argument("ref", type=Path)
    p.add_argument("--align", choices=["none", "se2", "se3", "sim3"], default="none")
    p.add_argument("--max-dt", type=float, default=0.05, help="max time difference for association (s)")
    p.add_argument("--est-format", default="auto")
    p.add_argument("--ref-format", default="auto")
    p.add_argument("--crs", default=None, help="working CRS for lat/lon files (default: from the sequence/UTM)")
    p.add_argument("--dims", type=int, choices=[2, 3], default=2,
                   help="2-D errors on the ground plane (default) or 3-D errors")
    p.add_argument("--frame", choices=["body", "camera", "auto"], default="auto",
                   help="the reference's poses: body (ground x-y: ENU, map, TUM/EuRoC ground truth) or camera "
                        "(x right, y down, z forward; ground x-z: KITTI, ORB-SLAM); default auto, told from its "
                        "motion, KITTI files camera")
    p.add_argument("--interpolate", action="store_true",
                   help="interpolate the reference at the estimate's times instead of nearest-time pairing")
    p.add_argument("--max-gap", type=float, default=1.0, help="with --interpolate: largest reference gap (s)")
    p.add_argument("--rpe-delta", type=float, default=1.0, help="RPE step (default 1)")
    p.add_argument("--rpe-unit", choices=["frames", "m"], default="frames", help="RPE step unit")
    p.add_argument("--json", action="store_true", help="print every figure as JSON")


def _add_fuse(sub: Any) -> None:
    """``skyfix fuse``: the back end alone on measurement files."""
    p = _cmd(sub, "fuse", "the back end alone, on measurements you already have")
    p.add_argument("--frames", type=Path, required=True, help="frames.csv (frame,t)")
    p.add_argument("--gps", type=Path, required=True, help="gps.csv (t,lat,lon[,sigma_h])")
    p.add_argument("--odometry", type=Path, default=None, help="odometry.csv, or a TUM / KITTI pose file")
    p.add_argument("--fixes", type=Path, default=None, help="fixes.csv")
    p.add_argument("--crs", default=None, help="working CRS (default: UTM zone of the first GPS fix)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--online", action="store_true", help="causal estimate instead of batch smoothing")
    p.add_argument("--estimator", choices=["isam2", "ekf"], default=None)
    p.add_argument("--frame", choices=["auto", "body", "camera"], default=None,
                   help="the frame of a TUM/KITTI pose file given as --odometry: body (x forward, z up), camera "
                        "(x right, y down, z forward) or auto (from its motion; the default)")
    p.add_argument("--reference", type=Path, default=None,
                   help="ground truth to evaluate against: reference.csv or any trajectory file "
                        "(metrics.json, report.md and plots as skyfix smooth writes them)")
    _add_config_args(p)


def _add_imports(sub: Any) -> None:
    """``skyfix import`` (a video) and ``skyfix import-kitti`` (a KITTI raw drive)."""
    p = _cmd(sub, "import", "an action-camera video, a GPX/NMEA track and an orthophoto -> a sequence")
    p.add_argument("video", type=Path)
    p.add_argument("--track", type=Path, required=True, help="GPX or NMEA file")
    p.add_argument("--aerial", type=Path, required=True, help="GeoTIFF, or PNG/JPEG with a .json georeference")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--rate", type=float, default=2.0, help="frames per second to sample (default 2)")
    p.add_argument("--hfov", type=float, default=None, help="horizontal field of view, degrees")
    p.add_argument("--intrinsics", type=float, nargs=4, default=None, metavar=("FX", "FY", "CX", "CY"),
                   help="pinhole intrinsics in pixels of the video frames (instead of --hfov)")
    p.add_argument("--max-width", type=int, default=None, help="downscale wider frames to this width (px)")
    p.add_argument("--start-time", default=None,
                   help="video start on the track's clock (s, or ISO 8601); default: the track's first time")
    p.add_argument("--height", type=float, default=2.0, help="camera height above the ground, m")
    p.add_argument("--time-offset", type=float, default=0.0, help="video start minus track start, s")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)

    p = _cmd(sub, "import-kitti", "a KITTI raw drive (OXTS as reference, a simulated consumer GPS) -> a sequence")
    p.add_argument("drive", type=Path, help="the drive folder (..._sync) with oxts/, image_02/, velodyne_points/")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--aerial", type=Path, default=None, help="an orthophoto of the drive's area (copied)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated consumer-GPS errors")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--no-lidar", action="store_true", help="do not copy the velodyne scans")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="skyfix", description="Correct a ground vehicle's GNSS track with its camera "
                                 "and an aerial orthophoto.")
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    ap.add_argument("--version", action="store_true", help="print the version and exit")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    p = _cmd(sub, "demo", "simulate the embedded demo world, run everything, print the table")
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder (default: demo-out)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="demo", help="simulator preset (default: demo)")
    p.add_argument("--frames", type=int, default=None, help="frames to simulate (default: the preset's)")

    p = _cmd(sub, "simulate", "write a synthetic sequence folder with ground truth")
    from fusion.sim.presets import PRESETS

    w = max(len(k) for k in PRESETS) + 1
    p.epilog = "presets:\n" + "\n".join(f"  {k:<{w}} {v.about}" for k, v in PRESETS.items()) + "\n\n" + (p.epilog or "")
    p.add_argument("out", type=Path)
    p.add_argument("--preset", default="demo", metavar="NAME", help="the world, camera and GNSS (below; default: demo)")
    p.add_argument("--seed", type=int, default=0)
    n = p.add_mutually_exclusive_group()
    n.add_argument("--frames", type=int, default=None, help="frames to simulate (default: the preset's, drawn per seed)")
    n.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="or the drive's length in seconds (frames = seconds x the preset's frame rate)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--kitti-raw", type=Path, default=None, metavar="DIR",
                   help="also write the sequence as a KITTI raw drive under DIR (DIR/<date>/<date>_drive_0001_sync, "
                        "the day's calibration beside it), for import-kitti and other KITTI tools")

    p = _cmd(sub, "localize", "front end only: visual fixes and odometry to files")
    p.add_argument("seq", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--debug-images", action="store_true", help="write BEV, matches and overlay per frame")
    _add_config_args(p)

    for name, text in (("smooth", "offline: the whole pipeline with batch smoothing"),
                       ("filter", "online: frame by frame, causal, latency reported")):
        p = _cmd(sub, name, text)
        p.add_argument("seq", type=Path)
        p.add_argument("--out", type=Path, required=True)
        if name == "filter":
            p.add_argument("--estimator", choices=["isam2", "ekf"], default=None)
        _add_config_args(p)

    _add_evaluate(sub)
    _add_fuse(sub)

    p = _cmd(sub, "export", "a run's trajectory as GPX, KML, GeoJSON, TUM, KITTI or CSV")
    p.add_argument("run", type=Path, help="a run folder (written by smooth, filter or fuse)")
    p.add_argument("--format", "-f", dest="fmt", default=None, metavar="FORMAT",
                   help="gpx, kml, geojson, tum, kitti or csv (default: from the suffix of --out)")
    p.add_argument("--out", type=Path, required=True, help="the file to write")
    p.add_argument("--crs", default=None, help="the run's working CRS, where the run cannot tell it")
    p.add_argument("--epoch", default=None, metavar="TIME",
                   help="Unix seconds or ISO 8601 time of t = 0, for GPX/KML time stamps of a relative clock")

    _add_imports(sub)

    p = _cmd(sub, "check", "validate a sequence folder against the format page, without running anything")
    p.add_argument("seq", type=Path)

    p = _cmd(sub, "bench", "speed, memory and accuracy figures, as JSON too")
    p.add_argument("--quick", action="store_true", help="the two-minute version (bench_memory left out)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--only", nargs="*", default=None, metavar="NAME",
                   help="run only the benchmarks whose file name contains NAME (e.g. backend memory)")

    p = _cmd(sub, "config", "show the resolved configuration")
    p.add_argument("action", choices=["show", "list"])
    p.add_argument("preset", nargs="?", default=None)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="show the config with this value overridden, as --set does for a run (repeatable)")
    return ap


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["matcher.name=orb", "ipm.gsd_m=0.1"]`` -> nested dict; values parsed as YAML scalars."""
    import yaml

    from fusion.core.yamlload import yaml_problem

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise SkyfixError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        key, val = item.split("=", 1)
        parts = [p.strip() for p in key.strip().split(".")]
        if not all(parts):
            raise SkyfixError(f"--set {item!r}: {key!r} has an empty name; expected SECTION.KEY=VALUE")
        try:
            value = yaml.safe_load(val)
        except yaml.YAMLError as e:
            raise SkyfixError(f"--set {item!r}: the value is not valid YAML ({yaml_problem(e)[0]})") from None
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
            if not isinstance(d, dict):  # `--set ipm=5 --set ipm.gsd_m=0.1`: ipm is no longer a section
                raise SkyfixError(f"--set {item!r}: an earlier --set gave {p!r} a value, not a section")
        d[parts[-1]] = value
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except UsageError as e:
        print(e, file=sys.stderr)
        return 1
    if args.version:
        from fusion import __version__

        print(f"skyfix {__version__}")
        return 0
    if not args.command:
        ap.print_help()
        return 1
    try:
        rc = int(_dispatch(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers, not at interpreter exit
        return rc
    except SkyfixError as e:
        if args.debug:
            traceback.print_exc()
        print(f"skyfix {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"skyfix {args.command}: interrupted; finished outputs are intact", file=sys.stderr)
        return 130
    except OSError as e:  # the file system's refusal (missing, a folder, read-only, full): the user's to fix
        msg = os_error_message(e)
        if msg is None:
            return _internal_error(args, e)
        if args.debug:
            traceback.print_exc()
        if isinstance(e, BrokenPipeError) or e.errno == errno.EPIPE:
            _silence_stdout()
        print(f"skyfix {args.command}: error: {msg}", file=sys.stderr)
        return 1
    except Exception as e:  # an unexpected failure: still one line unless --debug
        return _internal_error(args, e)


def _internal_error(args: argparse.Namespace, e: BaseException) -> int:
    if args.debug:
        traceback.print_exc()
    print(f"skyfix {args.command}: internal error: {type(e).__name__}: {e} (rerun with --debug for the "
          "traceback)", file=sys.stderr)
    return 2


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that flushing it at exit does not raise the broken pipe again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):
        pass


def _check_crs_arg(crs: str | None) -> None:
    """``--crs`` must name a projected CRS in metres, the working CRS (refused here, by the argument's name)."""
    if crs is None:
        return
    from fusion.core.geodesy import WorkingFrame

    try:
        WorkingFrame(crs)
    except ValueError as e:
        raise SkyfixError(f"--crs {crs!r}: {' '.join(str(e).split())}") from None


def _with_estimator(args: argparse.Namespace, overrides: dict[str, Any]) -> dict[str, Any]:
    if getattr(args, "estimator", None):
        return {**overrides, "online": {**overrides.get("online", {}), "estimator": args.estimator}}
    return overrides


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    return _with_estimator(args, parse_overrides(getattr(args, "overrides", []) or []))


def _cmd_config(args: argparse.Namespace) -> int:
    from fusion.core.config import available_presets, config_to_yaml, load_config

    if args.action == "list":
        print("\n".join(available_presets()))
    else:
        print(config_to_yaml(load_config(args.preset, parse_overrides(args.overrides) or None)), end="")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from fusion.check import check_sequence

    rep = check_sequence(args.seq)
    print(rep.text())
    return 0 if rep.ok else 1


def _cmd_run(args: argparse.Namespace) -> int:
    """localize, smooth, filter: the pipeline on a sequence folder; prints its summary."""
    from fusion import pipeline

    kw: dict[str, Any] = {"preset": args.config, "overrides": _overrides(args)}
    if args.command == "localize":
        summary = pipeline.localize_sequence(args.seq, args.out, debug_images=args.debug_images, **kw)
    elif args.command == "smooth":
        summary = pipeline.smooth_sequence(args.seq, args.out, **kw)
    else:
        summary = pipeline.filter_sequence(args.seq, args.out, **kw)
    print(summary.summary())
    return 0


def _cmd_fuse(args: argparse.Namespace) -> int:
    from fusion import fuse

    print(fuse.fuse_files(frames=args.frames, gps=args.gps, odometry=args.odometry, fixes=args.fixes,
                          crs=args.crs, out=args.out, online=args.online, preset=args.config,
                          overrides=_overrides(args), reference=args.reference, frame=args.frame).summary())
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from fusion.export import export_run, parse_epoch

    notes: list[str] = []
    path = export_run(args.run, args.fmt, args.out, crs=args.crs, epoch_s=parse_epoch(args.epoch), notes=notes)
    print(f"wrote {path}")
    for n in notes:
        print(f"  note: {n}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from fusion.evaluate import evaluate_files

    ev = evaluate_files(args.est, args.ref, align=args.align, max_dt_s=args.max_dt,
                        est_format=args.est_format, ref_format=args.ref_format, crs=args.crs,
                        dims=args.dims, rpe_delta=args.rpe_delta, rpe_unit=args.rpe_unit,
                        interpolate=args.interpolate, max_gap_s=args.max_gap, frame=args.frame)
    if args.json:
        import json

        print(json.dumps(ev.to_json(), indent=2))
    else:
        print(ev.to_text())
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    from fusion.importer import import_video

    cam: dict[str, Any] = {"height_m": args.height}
    if args.hfov is not None and args.intrinsics is not None:
        raise SkyfixError("give either --hfov or --intrinsics, not both")
    if args.hfov is not None:
        cam["hfov_deg"] = args.hfov
    elif args.intrinsics is not None:
        cam.update(zip(("fx", "fy", "cx", "cy"), args.intrinsics, strict=True))
    else:
        raise SkyfixError("the camera needs --hfov DEG or --intrinsics FX FY CX CY")
    start: float | str | None = args.start_time
    if start is not None:
        try:
            start = float(start)
        except ValueError:
            pass
    p = import_video(args.video, args.track, args.aerial, args.out, rate_hz=args.rate, camera=cam,
                     time_offset_s=args.time_offset, start_time=start, max_width=args.max_width,
                     force=args.force)
    print(f"wrote sequence {p}")
    return 0


def _cmd_import_kitti(args: argparse.Namespace) -> int:
    from fusion.io.kitti import convert_kitti_raw

    p = convert_kitti_raw(args.drive, args.out, aerial=args.aerial, seed=args.seed, lidar=not args.no_lidar,
                          max_frames=args.max_frames, force=args.force)
    print(f"wrote sequence {p}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from fusion import demo

    print(demo.simulate_cmd(args.out, preset=args.preset, seed=args.seed, force=args.force,
                            n_frames=args.frames, duration_s=args.duration))
    if args.kitti_raw is not None:
        from fusion.sim.kitti_raw import write_kitti_raw

        print(f"wrote KITTI raw drive {write_kitti_raw(args.out, args.kitti_raw)}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from fusion import demo

    return demo.run_demo(args.out, seed=args.seed, preset=args.preset, n_frames=args.frames)


def _cmd_bench(args: argparse.Namespace) -> int:
    from fusion.bench import run_bench

    return run_bench(quick=args.quick, json_path=args.json, only=args.only or None)


COMMANDS = {"config": _cmd_config, "simulate": _cmd_simulate, "check": _cmd_check, "demo": _cmd_demo,
            "localize": _cmd_run, "smooth": _cmd_run, "filter": _cmd_run, "fuse": _cmd_fuse,
            "export": _cmd_export, "evaluate": _cmd_evaluate, "import": _cmd_import,
            "import-kitti": _cmd_import_kitti, "bench": _cmd_bench}


def _dispatch(args: argparse.Namespace) -> int:
    _check_crs_arg(getattr(args, "crs", None))
    handler = COMMANDS.get(args.command)
    if handler is None:
        raise SkyfixError(f"unknown command {args.command!r}")
    return handler(args)
