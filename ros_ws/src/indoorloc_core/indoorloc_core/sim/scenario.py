"""Simulator scenarios: `run()` writes a recording folder like the conformance sample.

Output layout (all of it appears at once: it is built in a hidden temporary sibling folder
and renamed into place, so a failed or interrupted run leaves nothing half-written):

    DIR/input/        rosbag2 MCAP recording (contract section 1 topics)
    DIR/walls.csv     the building's floor plan (contract section 2)
    DIR/markers.csv   its AprilTag markers
    DIR/truth.csv     t, x, y, z, yaw: the true base_link pose in map at 30 Hz
                      (t in seconds of bag time, yaw in radians)
    DIR/scenario.json scenario, seed, every parameter used, the per-run draws, a summary

Randomness: one generator per model, each derived from the seed and the model's name
(`np.random.SeedSequence(seed, spawn_key=(crc32(name),))`), so adding or changing one
model never changes the others' numbers; the same seed gives byte-identical messages.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import math
import os
import shutil
import tempfile
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import msgs
from ..bagio import BagWriter
from ..errors import ScenarioError
from ..fileio import replace_dir
from ..mapsrc import write_markers, write_walls
from . import figures as fig
from .buildings import BUILDINGS, Building
from .sensors import (
    CameraParams,
    ImuData,
    ImuParams,
    MagData,
    MagParams,
    PlaneDetector,
    PlaneParams,
    PlaneStats,
    PlaneUpdate,
    VioParams,
    VioTrack,
    camera_frame_indices,
    camera_poses,
    imu_samples,
    mag_samples,
    motion_blur_px,
    people_planes,
    vio_errors,
    vio_track,
)
from .trajectory import Poses, Trajectory, WalkParams, generate, quats_from_rpy

FloatArray = NDArray[np.float64]

START_TIME_NS = 1_700_000_000_000_000_000
"""Bag time of the first message (as in the conformance sample)."""
PLANES_NS = "planes"


@dataclass(frozen=True)
class ScenarioSpec:
    """A named scenario: a building, how often it is walked, and the sensor models."""

    name: str
    description: str
    building: str
    loops: int
    camera: CameraParams
    walk: WalkParams = field(default_factory=WalkParams)
    vio: VioParams = field(default_factory=VioParams)
    planes: PlaneParams = field(default_factory=PlaneParams)
    imu: ImuParams = field(default_factory=ImuParams)
    mag: MagParams = field(default_factory=MagParams)
    tag_draws: bool = True
    """With per-seed figure draws, also vary the marker layout (sim/figures.py)."""


_SPECS: dict[str, ScenarioSpec] = {
    s.name: s
    for s in (
        ScenarioSpec(
            "corridor_loop",
            "the seed paper's experiment: three loops of a 107.2 m closed corridor, "
            "32 checkpoints 3.35 m apart, camera 5 Hz",
            "corridor_loop",
            3,
            CameraParams(rate_hz=5.0, jpeg_quality=75),
        ),
        ScenarioSpec(
            "office",
            "one lap of a 101 m lollipop route through an L-shaped office floor with rooms, "
            "wings and an open area with pillars, 17 checkpoints, camera 5 Hz",
            "office",
            1,
            CameraParams(rate_hz=5.0, jpeg_quality=80),
        ),
        ScenarioSpec(
            "corridor_demo",
            "one loop of the corridor, camera 2 Hz, JPEG quality 60: the ~5.5 MB demo recording",
            "corridor_loop",
            1,
            CameraParams(rate_hz=2.0, jpeg_quality=60),
        ),
        ScenarioSpec(
            "corridor_symmetric",
            "two loops of a 100 m closed corridor that is symmetric under a half turn, "
            "32 checkpoints 3.125 m apart, no markers, camera 2 Hz",
            "corridor_symmetric",
            2,
            CameraParams(rate_hz=2.0, jpeg_quality=60),
            tag_draws=False,  # no markers, even with per-seed draws
        ),
    )
}

SCENARIOS: dict[str, str] = {name: spec.description for name, spec in _SPECS.items()}
"""Scenario name -> one-line description."""


def model_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of one model: independent of every other model's."""
    return np.random.default_rng(
        np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),))
    )


def _spec(scenario: str) -> ScenarioSpec:
    spec = _SPECS.get(scenario)
    if spec is None:
        known = ", ".join(sorted(_SPECS))
        raise ScenarioError(f"unknown scenario '{scenario}' (known: {known})")
    return spec


@dataclass
class Simulation:
    """Everything a recording is made of, before it is written."""

    spec: ScenarioSpec
    seed: int
    building: Building
    traj: Trajectory
    t_end: float
    frame_t: FloatArray  # VIO / ground-truth frame times, s from the start
    truth: Poses  # truth at the frame times
    vio: VioTrack
    imu: ImuData
    mag: MagData
    plane_msgs: list[tuple[int, list[PlaneUpdate]]]  # (frame index, changes)
    plane_stats: PlaneStats
    cam_idx: NDArray[np.int64]  # frame indices that carry an image
    camera: CameraParams
    checkpoints: list[tuple[float, tuple[float, float]]]  # (time, surveyed point)
    sensor_draws: bool = False  # the figures were drawn per seed (sim/figures.py)
    figure_draws: dict[str, float] = field(default_factory=dict)  # the drawn values
    tag_draws: dict[str, Any] = field(default_factory=dict)  # the drawn marker layout


def simulate(
    scenario: str,
    seed: int,
    *,
    duration_s: float | None = None,
    loops: int | None = None,
    camera_rate_hz: float | None = None,
    jpeg_quality: int | None = None,
    sensor_draws: bool = False,
) -> Simulation:
    """Compute the truth and every sensor stream of a scenario (no images, nothing written).

    `duration_s` cuts the recording short (the result is a prefix of the full one);
    `loops` changes the number of laps of a closed route; the camera options override the
    scenario's frame rate and JPEG quality. `sensor_draws=True` draws the sensor figures
    (gyro bias, scale errors, VIO drift, phone pitch, plane noise, magnetic disturbance,
    marker layout) per seed from the ranges of `figures.RANGES` instead of the nominal
    ones (`./indoorloc sim` does so unless `--nominal`)."""
    spec = _spec(scenario)
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError(f"seed must be a non-negative integer, got {seed!r}")
    building = BUILDINGS[spec.building]()
    drawn: dict[str, float] = {}
    tags: dict[str, Any] = {}
    if sensor_draws:
        drawn = fig.draw(model_rng(seed, "figures"))
        spec = fig.apply(spec, drawn)
        if spec.tag_draws:
            markers, tags = fig.draw_tags(building, model_rng(seed, "tags"))
            building = dataclasses.replace(building, markers=markers)
    n_loops = spec.loops if loops is None else int(loops)
    if n_loops < 1:
        raise ScenarioError(f"loops must be >= 1, got {loops}")
    if n_loops != 1 and not building.route_closed:
        raise ScenarioError(f"scenario '{scenario}': its route is not a loop, loops must be 1")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise ScenarioError(f"duration_s must be a positive number of seconds, got {duration_s}")
    cam = spec.camera
    if camera_rate_hz is not None:
        if not (math.isfinite(camera_rate_hz) and 0.5 <= camera_rate_hz <= 30.0):
            raise ScenarioError(f"camera_rate_hz must be in [0.5, 30], got {camera_rate_hz}")
        cam = dataclasses.replace(cam, rate_hz=float(camera_rate_hz))
    if jpeg_quality is not None:
        if not 1 <= int(jpeg_quality) <= 100:
            raise ScenarioError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
        cam = dataclasses.replace(cam, jpeg_quality=int(jpeg_quality))

    traj = generate(building, n_loops, spec.walk, model_rng(seed, "walk"))
    t_end = traj.duration_s if duration_s is None else min(traj.duration_s, float(duration_s))
    rate = spec.vio.rate_hz
    n_all = int(math.floor(traj.duration_s * rate + 1e-9)) + 1
    frame_t_all = np.arange(n_all) / rate
    truth_all = traj.at(frame_t_all)
    vio_all = vio_track(truth_all, spec.vio, model_rng(seed, "vio"))
    imu_all = imu_samples(traj, spec.imu, model_rng(seed, "imu"))
    mag_all = mag_samples(traj, building, spec.mag, model_rng(seed, "mag"))

    n = int(np.searchsorted(frame_t_all, t_end + 1e-9))
    frame_t = frame_t_all[:n]
    truth = _cut_poses(truth_all, n)
    vio = _cut_vio(vio_all, n)
    ki = int(np.searchsorted(imu_all.t, t_end, side="right"))
    imu = ImuData(
        imu_all.t[:ki],
        imu_all.accel[:ki],
        imu_all.gyro[:ki],
        imu_all.accel_bias0,
        imu_all.gyro_bias0,
        imu_all.accel_scale_error,
        imu_all.gyro_scale_error,
    )
    km = int(np.searchsorted(mag_all.t, t_end, side="right"))
    mag = MagData(
        mag_all.t[:km], mag_all.field_t[:km], mag_all.true_map_t[:km], mag_all.hard_iron_t
    )

    # planes: checked at eval_rate on VIO frames, published at publish_rate
    prng = model_rng(seed, "planes")
    people, people_t = people_planes(traj, spec.planes, model_rng(seed, "people"))
    det = PlaneDetector(building, people, people_t, spec.planes, prng)
    every = max(1, int(round(rate / spec.planes.eval_rate_hz)))
    pub = max(1, int(round(rate / spec.planes.publish_rate_hz)))
    plane_msgs: list[tuple[int, list[PlaneUpdate]]] = []
    for k in range(n):
        if k % every == 0:
            det.observe(
                float(frame_t[k]),
                truth.pos[k, :2],
                float(truth.rpy[k, 2]),
                float(vio.drift_yaw[k]),
                vio.drift_t[k, :2],
            )
        if k % pub == 0:
            plane_msgs.append((k, det.flush()))

    cam_idx = camera_frame_indices(n, rate, cam.rate_hz)
    cps = [(s.t_mid_s, s.checkpoint_xy) for s in traj.stops if s.t_mid_s <= t_end]
    return Simulation(
        spec,
        int(seed),
        building,
        traj,
        t_end,
        frame_t,
        truth,
        vio,
        imu,
        mag,
        plane_msgs,
        det.stats,
        cam_idx,
        cam,
        cps,
        bool(sensor_draws),
        drawn,
        tags,
    )


def _cut_poses(p: Poses, n: int) -> Poses:
    return Poses(p.t[:n], p.pos[:n], p.rpy[:n], p.vel[:n], p.acc[:n], p.omega_b[:n], p.dist[:n])


def _cut_vio(v: VioTrack, n: int) -> VioTrack:
    return VioTrack(
        v.t[:n],
        v.pos[:n],
        v.rpy[:n],
        v.quat[:n],
        v.pose_sigma[:n],
        v.twist_lin[:n],
        v.twist_ang[:n],
        v.drift_yaw[:n],
        v.drift_t[:n],
        v.draws,
    )


# --------------------------------------------------------------------------- summary
def drift_report(sim: Simulation) -> dict[str, Any]:
    """VIO drift figures: error after each completed lap and at the end (aligned at start)."""
    pos_err, yaw_err = vio_errors(sim.truth, sim.vio)
    laps = []
    for k, t_lap in enumerate(sim.traj.lap_ends_s):
        if t_lap > sim.t_end:
            break
        i = min(int(round(t_lap * sim.spec.vio.rate_hz)), len(sim.frame_t) - 1)
        laps.append(
            {
                "lap": k + 1,
                "t_s": round(float(sim.frame_t[i]), 3),
                "distance_m": round(float(sim.truth.dist[i]), 2),
                "pos_err_m": round(float(pos_err[i]), 3),
                "yaw_err_deg": round(math.degrees(float(yaw_err[i])), 2),
            }
        )
    dist = float(sim.truth.dist[-1])
    return {
        "per_lap": laps,
        "final_pos_err_m": round(float(pos_err[-1]), 3),
        "final_yaw_err_deg": round(math.degrees(float(yaw_err[-1])), 2),
        "max_pos_err_m": round(float(np.max(pos_err)), 3),
        "final_pos_err_pct_of_distance": round(100.0 * float(pos_err[-1]) / dist, 2)
        if dist > 1
        else None,
    }


def effective_figures(sim: Simulation) -> dict[str, float]:
    """The figures of `figures.RANGES` as this run has them (drawn or nominal), by key: the
    same keys either way, so benches can group recordings by them."""
    imu, vio, pl, mag = sim.spec.imu, sim.spec.vio, sim.spec.planes, sim.spec.mag
    out: dict[str, float] = {}
    for k, a in enumerate("xyz"):
        out[f"imu.gyro_bias_{a}_dps"] = math.degrees(float(sim.imu.gyro_bias0[k]))
        out[f"imu.gyro_scale_{a}"] = float(sim.imu.gyro_scale_error[k])
        out[f"imu.accel_scale_{a}"] = float(sim.imu.accel_scale_error[k])
    out["imu.gyro_bias_rw"] = imu.gyro_bias_rw_rps_rt_s
    out["vio.yaw_bias_dps"] = vio.yaw_bias_dps  # its sign: draws.vio.yaw_bias_sign
    out["vio.yaw_turn_scale"] = vio.yaw_turn_scale
    out["vio.scale_error"] = float(sim.vio.draws.get("scale_error", 0.0))
    out["vio.drift_per_m"] = vio.drift_per_m_sigma
    out["walk.pitch_mean_deg"] = float(sim.traj.params["pitch_mean_deg"])
    out["planes.angle_sigma_deg"] = pl.angle_sigma_deg
    out["planes.offset_sigma_m"] = pl.offset_sigma_m
    out["planes.endpoint_sigma_m"] = pl.endpoint_sigma_m
    out["planes.min_length_m"] = pl.min_length_m
    out["planes.p_observe"] = pl.p_observe
    out["planes.range_m"] = pl.range_m
    out["mag.anomaly_scale"] = mag.anomaly_scale
    out["mag.hard_iron_ut"] = mag.hard_iron_ut
    return {k: float(f"{v:.6g}") for k, v in out.items()}


def _counts(sim: Simulation, images: bool) -> dict[str, int]:
    c = {
        "/vio/odom": len(sim.frame_t),
        "/vio/planes": len(sim.plane_msgs),
        "/imu/data": len(sim.imu.t),
        "/imu/mag": len(sim.mag.t),
        "/ground_truth/pose": len(sim.frame_t),
        "/ground_truth/checkpoint": len(sim.checkpoints),
    }
    if images:
        c["/camera/image/compressed"] = len(sim.cam_idx)
        c["/camera/camera_info"] = len(sim.cam_idx)
    return c


def summary(sim: Simulation, images: bool = True) -> dict[str, Any]:
    """The deterministic summary of a simulation (written to scenario.json)."""
    st = sim.plane_stats
    total = st.created_wall + st.created_spurious
    return {
        "duration_s": round(float(sim.frame_t[-1]), 3),
        "path_length_m": round(float(sim.truth.dist[-1]), 2),
        "message_counts": _counts(sim, images),
        "checkpoints": len(sim.checkpoints),
        "steps": int(np.sum(sim.traj.step_times <= sim.t_end)),
        "vio_drift": drift_report(sim),
        "planes": {
            "ids_created": total,
            "from_walls": st.created_wall,
            "spurious": st.created_spurious,
            "spurious_fraction": round(st.created_spurious / total, 3) if total else 0.0,
            "splits": st.splits,
            "merges": st.merges,
            "deletes": st.deletes,
        },
        "figures": {
            "mode": "drawn" if sim.sensor_draws else "nominal",
            "values": effective_figures(sim),
        },
    }


# --------------------------------------------------------------------------- messages
def _stamp(t_s: float) -> int:
    return START_TIME_NS + int(round(t_s * 1e9))


def _diag(sig: FloatArray | list[float]) -> FloatArray:
    return np.diag(np.asarray(sig, float) ** 2)


def _messages(sim: Simulation, images: bool) -> list[Iterator[tuple[int, int, str, Any]]]:
    """One time-ordered generator of (stamp, rank, topic, message) per topic."""
    v, tr = sim.vio, sim.truth
    gt_q = quats_from_rpy(tr.rpy)
    imu_p, mag_p, vio_p = sim.spec.imu, sim.spec.mag, sim.spec.vio
    frame_ns = [_stamp(t) for t in sim.frame_t]

    def vio_gen() -> Iterator[tuple[int, int, str, Any]]:
        tw_cov = _diag([vio_p.cov_twist_lin_mps] * 3 + [vio_p.cov_twist_ang_rps] * 3)
        for k, ns in enumerate(frame_ns):
            yield (
                ns,
                0,
                "/vio/odom",
                msgs.odometry(
                    ns,
                    "odom",
                    "base_link",
                    v.pos[k],
                    v.quat[k],
                    _diag(v.pose_sigma[k]),
                    v.twist_lin[k],
                    v.twist_ang[k],
                    tw_cov,
                ),
            )

    def gt_gen() -> Iterator[tuple[int, int, str, Any]]:
        for k, ns in enumerate(frame_ns):
            yield ns, 6, "/ground_truth/pose", msgs.pose_stamped(ns, "map", tr.pos[k], gt_q[k])

    def imu_gen() -> Iterator[tuple[int, int, str, Any]]:
        a_cov = _diag([imu_p.accel_noise_mps2] * 3)
        g_cov = _diag([imu_p.gyro_noise_rps] * 3)
        for k in range(len(sim.imu.t)):
            ns = _stamp(sim.imu.t[k])
            yield (
                ns,
                2,
                "/imu/data",
                msgs.imu(ns, "base_link", sim.imu.accel[k], sim.imu.gyro[k], a_cov, g_cov),
            )

    def mag_gen() -> Iterator[tuple[int, int, str, Any]]:
        cov = _diag([mag_p.noise_ut * 1e-6] * 3)
        for k in range(len(sim.mag.t)):
            ns = _stamp(sim.mag.t[k])
            yield ns, 3, "/imu/mag", msgs.magnetic_field(ns, "base_link", sim.mag.field_t[k], cov)

    def plane_gen() -> Iterator[tuple[int, int, str, Any]]:
        for k, updates in sim.plane_msgs:
            ns = frame_ns[k]
            markers = [
                msgs.line_marker(ns, "odom", PLANES_NS, u.pid, u.action, [u.segment])
                for u in updates
            ]
            yield ns, 1, "/vio/planes", msgs.marker_array(markers)

    def cp_gen() -> Iterator[tuple[int, int, str, Any]]:
        for t, (x, y) in sim.checkpoints:
            ns = _stamp(t)
            yield ns, 7, "/ground_truth/checkpoint", msgs.point_stamped(ns, "map", (x, y, 0.0))

    gens = [vio_gen(), plane_gen(), imu_gen(), mag_gen(), gt_gen(), cp_gen()]
    if images:
        gens.append(_image_gen(sim, frame_ns))
    return gens


def _image_gen(sim: Simulation, frame_ns: list[int]) -> Iterator[tuple[int, int, str, Any]]:
    from .render import FrameRenderer, encode  # the image side (docs/camera_model.md)

    cam = sim.camera
    b = sim.building
    k = cam.k()
    renderer = FrameRenderer(b.markers, b.walls, k, cam.width, cam.height, seed=b.texture_seed)
    rng = model_rng(sim.seed, "camera")
    idx = sim.cam_idx
    sub = Poses(
        sim.truth.t[idx],
        sim.truth.pos[idx],
        sim.truth.rpy[idx],
        sim.truth.vel[idx],
        sim.truth.acc[idx],
        sim.truth.omega_b[idx],
        sim.truth.dist[idx],
    )
    r_cam, t_cam = camera_poses(sub)
    blur = motion_blur_px(sub, cam)
    for j, i in enumerate(idx):
        ns = frame_ns[int(i)]
        img = renderer.render(r_cam[j], t_cam[j], rng, motion_blur_px=float(blur[j]))
        data = encode(img, "jpeg", cam.jpeg_quality)
        yield ns, 4, "/camera/image/compressed", msgs.compressed_image(ns, "camera", "jpeg", data)
        yield ns, 5, "/camera/camera_info", msgs.camera_info(ns, "camera", cam.width, cam.height, k)


# --------------------------------------------------------------------------- files
def _truth_csv(sim: Simulation) -> str:
    lines = ["t,x,y,z,yaw"]
    yaw = (sim.truth.rpy[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    for k, t in enumerate(sim.frame_t):
        sec, nsec = divmod(_stamp(float(t)), 1_000_000_000)
        x, y, z = sim.truth.pos[k]
        lines.append(f"{sec}.{nsec:09d},{x:.4f},{y:.4f},{z:.4f},{yaw[k]:.5f}")
    return "\n".join(lines) + "\n"


def _scenario_json(sim: Simulation, images: bool, options: dict[str, Any]) -> dict[str, Any]:
    spec = sim.spec
    return {
        "scenario": spec.name,
        "seed": sim.seed,
        "description": spec.description,
        "building": sim.building.name,
        "options": options,
        "start_time_ns": START_TIME_NS,
        "frames": {
            "map": "floor plan: x east, y north (true north), z up, metres",
            "odom": "VIO frame: gravity-aligned, random yaw and origin at session start, drifts",
            "magnetic_north": f"{spec.mag.declination_deg} deg east of map +y (true north)",
            "camera": "optical frame at the base_link origin looking along base_link +x",
        },
        "parameters": {
            "walk": dataclasses.asdict(spec.walk),
            "vio": dataclasses.asdict(spec.vio),
            "planes": dataclasses.asdict(spec.planes),
            "imu": dataclasses.asdict(spec.imu),
            "mag": dataclasses.asdict(spec.mag),
            "camera": dataclasses.asdict(sim.camera) if images else None,
        },
        "draws": {
            "walk": {k: round(v, 6) for k, v in sim.traj.params.items()},
            "vio": {k: round(v, 6) for k, v in sim.vio.draws.items()},
            "imu": {
                "accel_bias0_mps2": [round(float(x), 6) for x in sim.imu.accel_bias0],
                "gyro_bias0_rps": [round(float(x), 7) for x in sim.imu.gyro_bias0],
            },
            "mag": {"hard_iron_t": [float(f"{x:.4e}") for x in sim.mag.hard_iron_t]},
        },
        "figures": {
            "mode": "drawn" if sim.sensor_draws else "nominal",
            "values": effective_figures(sim),
            "markers": len(sim.building.markers),
            "tags": sim.tag_draws,
        },
        "summary": summary(sim, images),
    }


def run(
    scenario: str,
    seed: int,
    out_dir: Path,
    *,
    overwrite: bool = False,
    progress: Callable[[float], object] | None = None,
    duration_s: float | None = None,
    loops: int | None = None,
    images: bool = True,
    camera_rate_hz: float | None = None,
    jpeg_quality: int | None = None,
    sensor_draws: bool = False,
) -> dict[str, Any]:
    """Simulate `scenario` with `seed` and write the recording folder `out_dir`.

    `progress` is called with the fraction done (0..1). `duration_s` / `loops` shorten a
    scenario; `images=False` leaves the camera topics out (fast); `sensor_draws` draws the
    sensor figures per seed (see `simulate`). Returns the summary
    (duration_s, path_length_m, message_counts, vio_drift, planes, ...) plus the wall-clock
    `sim_time_s`, `recording_bytes` and `out_dir`."""
    t_wall = time.perf_counter()
    out = Path(out_dir)
    spec = _spec(scenario)
    if out.exists() and not overwrite:
        raise ScenarioError(f"{out}: output exists (pass --force to replace it)")
    if progress is not None:
        progress(0.0)
    sim = simulate(
        spec.name,
        seed,
        duration_s=duration_s,
        loops=loops,
        camera_rate_hz=camera_rate_hz,
        jpeg_quality=jpeg_quality,
        sensor_draws=sensor_draws,
    )
    options = {
        "duration_s": duration_s,
        "loops": loops,
        "images": images,
        "camera_rate_hz": camera_rate_hz,
        "jpeg_quality": jpeg_quality,
        "sensor_draws": bool(sensor_draws),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)  # mkdtemp makes it private; the result is not
        write_walls(tmp / "walls.csv", sim.building.walls)
        write_markers(tmp / "markers.csv", sim.building.markers)
        (tmp / "truth.csv").write_text(_truth_csv(sim), encoding="utf-8")
        info = _scenario_json(sim, images, options)
        (tmp / "scenario.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        t_span = max(sim.t_end, 1e-9)
        last = -1.0
        with BagWriter(tmp / "input") as writer:
            for ns, _rank, topic, msg in heapq.merge(
                *_messages(sim, images), key=lambda m: (m[0], m[1])
            ):
                writer.write(topic, ns, msg)
                if progress is not None:
                    frac = min(1.0, (ns - START_TIME_NS) / 1e9 / t_span)
                    if frac - last >= 0.01:
                        progress(frac)
                        last = frac
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if progress is not None:
        progress(1.0)
    result = dict(info["summary"])
    result["scenario"] = spec.name
    result["seed"] = int(seed)
    result["out_dir"] = str(out)
    result["recording_bytes"] = sum(f.stat().st_size for f in (out / "input").iterdir())
    result["sim_time_s"] = round(time.perf_counter() - t_wall, 2)
    return result


