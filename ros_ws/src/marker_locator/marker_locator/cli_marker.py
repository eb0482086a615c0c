"""`./indoorloc marker ...` and `./indoorloc bench markers`: the marker locator's commands.

This module only builds the argument parsers (it is imported whenever the CLI starts);
the work is imported when a command runs:

    marker photos     simulate a photo session (the paper's data collection)
    marker samples    labelled network samples from recordings with ground truth, or from
                      photos with measured distances (a real camera)
    marker train      fit the distance network to samples
    marker calibrate  fit the covariance model on recordings with ground truth
    marker default-model   rebuild the packaged model and calibration from simulation
    bench markers     the paper's comparison of the three estimators (docs/marker_locator.md)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from indoorloc_core.errors import IndoorlocError


def _params(params_file: str | None) -> dict[str, Any]:
    """marker_locator's parameter values: the package's defaults, overridden by
    `params_file` (a ROS 2 parameters YAML)."""
    from indoorloc_core.graph import SHELL_PARAMS

    from .component import PARAMS

    values = {p.name: p.default for p in PARAMS}
    if params_file:
        from indoorloc_core.component import resolve_params
        from indoorloc_core.params import for_node, load_ros_params

        given = {k: v for k, v in for_node(load_ros_params(params_file), "marker_locator").items()
                 if k not in SHELL_PARAMS}
        values = resolve_params(PARAMS, given)
    return values


def _markers_for(markers: str | None) -> Any:
    from indoorloc_core.mapsrc import load_markers

    def get(bag: str) -> Any:
        path = Path(markers) if markers else Path(bag).resolve().parent / "markers.csv"
        if not path.is_file():
            raise IndoorlocError(f"{path}: markers CSV not found (give --markers)")
        return load_markers(path)

    return get


def cmd_photos(args: argparse.Namespace) -> int:
    from .photosession import SessionParams, write_session

    p = SessionParams(photos=args.photos, distance_m=tuple(args.distance),
                      angle_deg=tuple(args.angle), orientation_sigma_deg=args.orientation_sigma,
                      jpeg_quality=args.jpeg_quality, width=args.size[0], height=args.size[1],
                      fx=args.fx, fy=args.fx)
    summary = write_session(Path(args.out), args.seed, p, overwrite=args.force)
    print(f"marker photos: {summary['photos']} photos of {len(summary['markers'])} tags in "
          f"{args.out}")
    return 0


def cmd_samples(args: argparse.Namespace) -> int:
    from .component import build_locator
    from .samples import load_camera_yaml, samples_from_bag, samples_from_photos, write_samples

    values = _params(args.params)
    values["method"] = "pinhole"  # samples need no network
    markers_for = _markers_for(args.markers)
    out = []
    if args.photos:
        if not (args.labels and args.camera and args.markers):
            raise IndoorlocError("--photos needs --labels, --camera and --markers")
        loc = build_locator(values)
        loc.set_markers(markers_for(""))
        out = samples_from_photos(args.photos, args.labels, load_camera_yaml(args.camera), loc)
        print(f"marker samples: {len(out)} samples from {args.photos}")
    if not args.bag and not args.photos:
        raise IndoorlocError("marker samples needs --bag IN (one or more) or --photos DIR")
    for bag in args.bag or []:
        loc = build_locator(values)
        loc.set_markers(markers_for(bag))
        got = samples_from_bag(bag, loc)
        print(f"marker samples: {len(got)} samples from {bag}")
        out.extend(got)
    if not out:
        raise IndoorlocError("no tag of the marker table was detected: no samples")
    write_samples(args.out, out)
    print(f"marker samples: wrote {len(out)} samples to {args.out}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from .samples import read_samples
    from .train import TrainConfig, train_network

    samples = read_samples(args.samples)
    cfg = TrainConfig(target=args.target, restarts=args.restarts, seed=args.seed,
                      max_epochs=args.epochs)
    net, rep = train_network(samples, cfg, {"samples_files": [str(s) for s in args.samples]})
    net.save(args.out)
    print(f"marker train: {rep.samples} samples ({rep.train} train, {rep.validation} "
          f"validation), {rep.epochs} epochs")
    print(f"marker train: distance RMSE train {rep.train_rmse_m:.3f} m, validation "
          f"{rep.validation_rmse_m:.3f} m (pinhole on the same validation: "
          f"{rep.pinhole_validation_rmse_m:.3f} m)")
    print(f"marker train: wrote {args.out}")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibrate import calibrate, default_make_locator
    from .component import locator_config
    from .estimators import DistanceNet
    from .fixes import CovarianceModel

    values = _params(args.params)
    start = CovarianceModel.load(values["covariance_file"] or None)
    net = DistanceNet.load(args.model or values["model_file"] or None)
    make = default_make_locator(locator_config(values, start), net, _markers_for(args.markers))
    model, report = calibrate(args.bag, make, start,
                              progress=lambda s: print(f"marker calibrate: {s}", flush=True))
    model.save(args.out)
    print("marker calibrate: " + json.dumps(report, indent=1))
    print(f"marker calibrate: wrote {args.out}")
    return 0


def cmd_default_model(args: argparse.Namespace) -> int:
    from .default_model import build_default

    build_default(Path(args.work), Path(args.out) if args.out else None, log=print)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    return run_bench(args)


def add_marker_commands(sp: argparse.ArgumentParser) -> None:
    """The sub-commands of `./indoorloc marker`."""
    sub = sp.add_subparsers(dest="marker_command", metavar="SUBCOMMAND")

    def add(name: str, fn: Any, help_: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(func=fn)
        return p

    p = add("photos", cmd_photos, "simulate a photo session: photos of tags from sampled "
            "distances and angles, a recording with IMU and ground truth")
    p.add_argument("--out", required=True, help="output folder (DIR/input is the recording)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--photos", type=int, default=300, help="number of photos (default 300)")
    p.add_argument("--distance", type=float, nargs=2, default=(1.5, 11.0), metavar=("LO", "HI"),
                   help="camera-to-tag distance range, m (default 1.5 11)")
    p.add_argument("--angle", type=float, nargs=2, default=(0.0, 78.0), metavar=("LO", "HI"),
                   help="viewing angle range from the tag's normal, deg (default 0 78)")
    p.add_argument("--orientation-sigma", type=float, default=None, metavar="DEG",
                   help="also give an IMU orientation with this yaw error sigma")
    p.add_argument("--jpeg-quality", type=int, default=80, help="JPEG quality (default 80)")
    p.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"),
                   help="image size, pixels (default 640 480)")
    p.add_argument("--fx", type=float, default=500.0, help="focal length, pixels (default 500)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")

    p = add("samples", cmd_samples, "labelled samples for the distance network, from "
            "recordings with /ground_truth/pose or from photos with measured distances")
    p.add_argument("--bag", action="append", help="recording with ground truth (repeatable)")
    p.add_argument("--markers", help="markers CSV (default: markers.csv beside each recording)")
    p.add_argument("--photos", help="folder of photos (JPEG/PNG) of a real camera")
    p.add_argument("--labels", help="labels CSV of the photos: file,tag_id,distance_m"
                   "[,pitch_deg][,angle_deg]")
    p.add_argument("--camera", help="camera calibration YAML of the photos (ROS format)")
    p.add_argument("--params", help="ROS 2 parameters YAML for marker_locator (detection)")
    p.add_argument("--out", required=True, help="samples CSV to write")

    p = add("train", cmd_train, "fit the distance network (11-8-1 MLP, SGD) to samples")
    p.add_argument("--samples", action="append", required=True,
                   help="samples CSV (repeatable)")
    p.add_argument("--out", required=True, help="model file to write (JSON)")
    p.add_argument("--target", default="pinhole_log_ratio",
                   choices=("pinhole_log_ratio", "size_ratio"),
                   help="what the network predicts: log(d / d_pinhole) (default) or d / W "
                   "(the paper's direct regression)")
    p.add_argument("--restarts", type=int, default=4, help="random initialisations (default 4)")
    p.add_argument("--epochs", type=int, default=1500, help="maximum epochs (default 1500)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")

    p = add("calibrate", cmd_calibrate, "fit the covariance model of the fixes on recordings "
            "with ground truth")
    p.add_argument("--bag", action="append", required=True, help="recording (repeatable)")
    p.add_argument("--markers", help="markers CSV (default: markers.csv beside each recording)")
    p.add_argument("--model", help="distance network (default: the parameter / packaged)")
    p.add_argument("--params", help="ROS 2 parameters YAML for marker_locator")
    p.add_argument("--out", required=True, help="calibration file to write (JSON)")

    p = add("default-model", cmd_default_model, "rebuild the packaged network and "
            "calibration from simulated recordings and photo sessions (seeds 101-103)")
    p.add_argument("--work", default="results/marker_default_model",
                   help="folder for the simulated data")
    p.add_argument("--out", help="models folder to write (default: the package's)")

    def marker_help(args: argparse.Namespace) -> int:
        sp.print_help()
        return 2

    sp.set_defaults(func=marker_help)


def add_bench_markers(sub: Any, name: str = "markers") -> None:
    """`./indoorloc bench markers` (added to the CLI's `bench` group)."""
    help_ = ("the seed paper's comparison of the marker distance estimators (pinhole, "
             "network, PnP) on held-out simulated frames: RMSE per distance bin, detection "
             "rate, frames per second")
    p = sub.add_parser(name, help=help_, description=help_)
    p.set_defaults(func=cmd_bench)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2],
                   help="photo-session seeds of the held-out frames (default 1 2)")
    p.add_argument("--photos", type=int, default=500, help="photos per session (default 500)")
    p.add_argument("--work", default="results/bench_markers", help="folder for the frames")
    p.add_argument("--model", help="distance network (default: the packaged one)")
    p.add_argument("--walks", action="store_true",
                   help="also score the node's fixes on simulated walks, with and without "
                   "/vio/odom: tuning and held-out seeds reported apart")
    p.add_argument("--walks-only", action="store_true",
                   help="only the walks (and --bag recordings), not the photo sessions")
    p.add_argument("--scenarios", nargs="+", default=["office", "corridor_loop"],
                   help="walk scenarios (default office corridor_loop, one lap)")
    p.add_argument("--tuning-seeds", type=int, nargs="*", default=[0, 1, 2],
                   help="walk seeds the parameters were chosen on (default 0 1 2)")
    p.add_argument("--heldout-seeds", type=int, nargs="*", default=[10, 11, 12, 13, 14],
                   help="walk seeds never used to choose anything (default 10-14)")
    p.add_argument("--bag", action="append", default=[],
                   help="also score a recording folder holding input/ and markers.csv (e.g. "
                   "../shared/samples/corridor_short); repeatable")
    p.add_argument("--json", help="write the figures to this JSON file too")

