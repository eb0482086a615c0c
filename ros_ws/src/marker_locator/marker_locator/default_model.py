"""Rebuilding the packaged models: `./indoorloc marker default-model [--work DIR]`.

Training data (simulated; seeds 101-103, none of which the benchmark uses: it uses photo
sessions 1-2 and walks with seed 1):

- photo sessions 101, 102, 103: 800 photos each, 1.5-11 m, 0-78 deg from the tag's normal;
- walks: `corridor_loop` seed 101 (one lap), `office` seeds 101 and 102.

Covariance calibration data (issue 13): the simulator's TUNING walks with their per-seed
sensor draws, as `./indoorloc sim` makes them: `office` seeds 0, 1, 2 and `corridor_loop`
seeds 0, 1, 2 (one lap); `bench fusion` and `bench markers` report these seeds as TUNING.

Steps: simulate, `samples` from the six training recordings, `train` the default network
(target pinhole_log_ratio) and the paper's direct regression (size_ratio, for the
benchmark's comparison), then `calibrate` the covariance model on the six calibration walks
with the new default network. Writes models/default_mlp.json, models/direct_mlp.json and
models/covariance.json (the package's, unless `out_dir` is given)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from indoorloc_core.mapsrc import load_markers

from .calibrate import calibrate, default_make_locator
from .component import PARAMS, build_locator, locator_config
from .fixes import CovarianceModel
from .photosession import SessionParams, write_session
from .samples import samples_from_bag, write_samples
from .train import TrainConfig, train_network

PHOTO_SEEDS = (101, 102, 103)
WALKS = (("corridor_loop", 101, 1), ("office", 101, None), ("office", 102, None))
CALIBRATION_WALKS = tuple((name, seed, loops) for seed in (0, 1, 2)
                          for name, loops in (("office", None), ("corridor_loop", 1)))


def build_default(work: Path, out_dir: Path | None = None,
                  log: Callable[[str], object] = print) -> None:
    """Run the whole pipeline of the module doc."""
    from indoorloc_core.sim import scenario

    models = out_dir or Path(__file__).resolve().parent / "models"
    work.mkdir(parents=True, exist_ok=True)
    bags: list[Path] = []
    for seed in PHOTO_SEEDS:
        d = work / f"photos_{seed}"
        if not (d / "input").exists():
            log(f"default-model: photo session {seed}")
            write_session(d, seed, SessionParams(photos=800), overwrite=True)
        bags.append(d / "input")
    for name, seed, loops in WALKS:
        d = work / f"{name}_{seed}"
        if not (d / "input").exists():
            log(f"default-model: simulating {name} seed {seed}")
            scenario.run(name, seed, d, overwrite=True, loops=loops)
        bags.append(d / "input")
    values = {p.name: p.default for p in PARAMS}
    values["method"] = "pinhole"
    samples = []
    for bag in bags:
        loc = build_locator(values)
        loc.set_markers(load_markers(bag.parent / "markers.csv"))
        got = samples_from_bag(bag, loc, source=bag.parent.name)
        log(f"default-model: {len(got)} samples from {bag.parent.name}")
        samples.extend(got)
    write_samples(work / "samples.csv", samples)
    info = {"data": [b.parent.name for b in bags], "made_by": "marker default-model"}
    for target, fname in (("pinhole_log_ratio", "default_mlp.json"),
                          ("size_ratio", "direct_mlp.json")):
        net, rep = train_network(samples, TrainConfig(target=target), info)
        net.save(models / fname)
        log(f"default-model: {fname}: validation RMSE {rep.validation_rmse_m:.3f} m "
            f"(pinhole {rep.pinhole_validation_rmse_m:.3f} m), {rep.samples} samples")
        if fname == "default_mlp.json":
            default_net = net
    calib: list[Path] = []
    for name, seed, loops in CALIBRATION_WALKS:
        d = work / f"calibration_{name}_{seed}"
        if not (d / "input").exists():
            log(f"default-model: simulating {name} seed {seed} (sensor figures drawn)")
            scenario.run(name, seed, d, overwrite=True, loops=loops, sensor_draws=True)
        calib.append(d / "input")
    start = CovarianceModel()
    values["method"] = "mlp"
    make = default_make_locator(locator_config(values, start), default_net,
                                lambda b: load_markers(Path(b).parent / "markers.csv"))
    model, report = calibrate([str(b) for b in calib], make, start,
                              progress=lambda s: log(f"default-model: calibrate: {s}"))
    model = replace(model, info={**model.info, "bags": [b.parent.name for b in calib]})
    model.save(models / "covariance.json")
    log(f"default-model: covariance.json: {report}")
