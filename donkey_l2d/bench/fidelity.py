"""``donkey-l2d bench fidelity``: the simulator measured against policy-free real-car evidence.

Learning curves say little about the sim's fidelity: they mix the agent with the world. This
bench compares the sim with real-car numbers that no policy shaped:

* **the camera view**: one sim frame per look at a pose like the real frame's (on the track,
  along it, the wall ~1.75 m ahead) against ``sim/data/real_onboard_frame.png``: grey row-mean
  profiles, the wall-floor line, mean colours of three bands, the detector strip's darkness;
* **random-policy episode lengths** per track against ``sim/data/real_early_episodes.json``
  (the real Dreamer runs' random seed episodes): track geometry, start pose, dynamics and
  detector together, driven through the car's own step (``vehicle.add_car_step``);
* **the car's responses** (speed step with the paper's PD, static steering map and steering
  lag) against ``sim/data/car_calibration.json``; these do not depend on the look.

The reference files are measurements to compare with, never textures (``REFERENCE.md``).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable, Iterator
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..agents.base import Action
from ..car_io import sim_world
from ..config import L2DSettings
from ..parts.disengagement import DisengagementDetector, dark_fraction
from ..parts.pilot import PilotPart
from ..preprocess import Preprocess
from ..safe_stop import new_safe_vehicle
from ..sim.car_response import held_curvature, speed_step_response, steering_lag_xcorr
from ..sim.tracks import Pose
from ..sim.world import LOOKS, SimConfig, SimWorld
from ..tasks import get_task
from ..vehicle import add_car_step

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

    from matplotlib.axes import Axes

REAL_FRAME = "real_onboard_frame.png"
REAL_EPISODES = "real_early_episodes.json"
CALIBRATION = "car_calibration.json"
TRACKS = ("1", "2", "3")
#: the real frame's wall (a baseboard about 1.5-2 m ahead, L2D_FACTS): the pose to match
TARGET_WALL_M = 1.75
#: pose search: centerline spacing and lateral offsets (m, + = left) tried at each point
POSE_STEP_M = 0.02
POSE_LATERALS_M = (0.0, -0.05, 0.05, -0.1, 0.1)
#: rows searched for the wall-floor line (the real line is at rows 46-50 of 120)
EDGE_ROWS = (30, 75)
#: the wall-floor line is the peak of the first drop of at least this share of the largest
#: one: in the real frame the near edge of the track sheet (row ~57) drops twice as much as
#: the baseboard (row ~46), and the floor's own gradient stays under a third of it
WALL_DROP_SHARE = 1.0 / 3.0
#: mean-RGB bands, [first, last) rows: wall and far room, floor up to the sheet, detector strip
BANDS = {"top_40": (0, 40), "rows_52_70": (52, 71), "bottom_20": (100, 120)}
SPEED_SETPOINT = 0.5  #: m/s, Task 1 and the real random episodes
STEER_KNOTS = ("-1.00", "-0.75", "-0.50", "-0.25", "+0.00", "+0.25", "+0.50", "+0.75",
               "+1.00")


# --- reference data ------------------------------------------------------------------------
def _data(name: str) -> Traversable:
    return resources.files("donkey_l2d.sim").joinpath("data", name)


def load_real_frame() -> np.ndarray:
    """The real car's own camera frame, (120, 160, 3) uint8 RGB."""
    raw = np.frombuffer(_data(REAL_FRAME).read_bytes(), np.uint8)
    return cv2.cvtColor(cv2.imdecode(raw, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def load_json(name: str) -> dict:
    return json.loads(_data(name).read_text())


# --- frame statistics ----------------------------------------------------------------------
def row_profile(frame: np.ndarray) -> np.ndarray:
    """Grey (mean of R, G, B) mean of each row, DN: the vertical layout of a view (wall,
    baseboard, floor, sheet) in 120 numbers, insensitive to texture and noise."""
    return frame.astype(np.float64).mean(axis=2).mean(axis=1)


def edge_rows(profile: np.ndarray) -> dict:
    """Rows in EDGE_ROWS where the 3-row-smoothed profile drops most (``largest_drop_row``)
    and the peak of its first drop of at least ``WALL_DROP_SHARE`` of that
    (``wall_floor_row``: going down the frame, the wall ends before the track sheet begins).
    Row r's drop is smoothed row r-1 minus row r (a step blurs over 3 rows: +-1 row). None
    for a profile that never drops there."""
    s = np.convolve(profile, np.ones(3) / 3.0, mode="same")
    rows = np.arange(EDGE_ROWS[0], EDGE_ROWS[1] + 1)
    drop = s[rows - 1] - s[rows]
    if drop.max() <= 0.0:
        return {"wall_floor_row": None, "largest_drop_row": None, "largest_drop_dn": 0.0}
    i = int(np.argmax(drop >= WALL_DROP_SHARE * drop.max()))
    while i + 1 < len(drop) and drop[i + 1] > drop[i]:
        i += 1
    return {"wall_floor_row": int(rows[i]), "largest_drop_row": int(rows[np.argmax(drop)]),
            "largest_drop_dn": round(float(drop.max()), 2)}


def frame_stats(frame: np.ndarray, detector: DisengagementDetector) -> dict:
    """What the fidelity comparison reads off one frame (JSON-friendly)."""
    profile = row_profile(frame)
    return {"shape": list(frame.shape),
            "row_profile": [round(float(v), 1) for v in profile],
            **edge_rows(profile),
            "mean_rgb": {k: [round(float(c), 1) for c in frame[a:b].reshape(-1, 3).mean(0)]
                         for k, (a, b) in BANDS.items()},
            "strip_dark_fraction": round(dark_fraction(frame, detector.roi,
                                                       detector.dark_level), 4)}


def profile_rms(a: list[float], b: list[float]) -> float:
    return round(float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2))), 2)


# --- a pose like the real frame's ----------------------------------------------------------
def _candidates(world: SimWorld) -> Iterator[tuple[Pose, float, float]]:
    """(pose, arclength, lateral) on and near the centerline, heading along the track."""
    track = world.track
    for s in np.arange(0.0, track.length, POSE_STEP_M):
        p = track.point_at(float(s))
        c, sn = math.cos(p.heading), math.sin(p.heading)
        for lat in POSE_LATERALS_M:
            yield Pose(p.x - lat * sn, p.y + lat * c, p.heading), float(s), lat


def comparable_pose(worlds: dict[str, SimWorld]) -> dict:
    """The pose (over all tracks) whose wall straight ahead is nearest TARGET_WALL_M, the
    centerline preferred within a centimetre; a look whose wall distance never changes has
    nothing to match, so it takes Track 1's start pose, the pose every episode starts from."""
    best: tuple | None = None  # (key, track key, pose, arclength, lateral, wall distance)
    dists: list[float] = []
    for name, world in worlds.items():
        for pose, s, lat in _candidates(world):
            d = float(world.renderer.wall_distance(pose.x, pose.y, pose.heading))
            dists.append(d)
            key = (round(abs(d - TARGET_WALL_M), 2), abs(lat))
            if best is None or key < best[0]:
                best = (key, name, pose, s, lat, d)
    constant = float(np.ptp(dists)) < 1e-9
    if constant:
        world = worlds[TRACKS[0]]
        pose = world.track.start
        proj = world.track.project(pose.x, pose.y)
        d = float(world.renderer.wall_distance(pose.x, pose.y, pose.heading))
        best = (None, TRACKS[0], pose, proj.s, proj.lateral, d)
    assert best is not None  # worlds is never empty: np.ptp raises on no distances
    _, name, pose, s, lat, d = best
    return {"track": worlds[name].track.name, "track_key": name, "x": round(pose.x, 4),
            "y": round(pose.y, 4), "heading": round(pose.heading, 4), "s_m": round(s, 3),
            "lateral_m": round(lat, 3), "wall_distance_m": round(d, 3),
            "wall_distance_constant": constant, "target_wall_m": TARGET_WALL_M}


def sim_frame(look: str, seed: int) -> tuple[np.ndarray, dict]:
    """One frame of ``look`` at :func:`comparable_pose`, in nominal lighting (an average
    session, not a random draw) with sensor noise, as the real frame has."""
    worlds = {t: SimWorld(SimConfig(track=t, seed=seed, look=look, lighting_variation=False))
              for t in TRACKS}
    pose = comparable_pose(worlds)
    world = worlds[pose["track_key"]]
    frame = world.renderer.render(pose["x"], pose["y"], pose["heading"],
                                  rng=np.random.default_rng(seed))
    return frame, pose


# --- random-policy episodes ----------------------------------------------------------------
class _SeedSteering:
    """Policy: N(0, 1) steering every step (the car's pilot clips it to [-1, 1]) and the
    task's set-point, as the real runs' random seed episodes drove (``REFERENCE.md``)."""

    name = "seed-steering"
    version = 0

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def initial_state(self) -> None:
        return None

    def act(self, image: np.ndarray, speed: float, state: None) -> tuple[Action, None]:
        return (float(self.rng.standard_normal()), 0.0), None


def random_episodes(track: str, look: str, episodes: int, seed: int) -> list[dict]:
    """``episodes`` random-policy episodes through the car's own step
    (``vehicle.add_car_step`` with the L2DSettings defaults: warm-up, start check, debounced
    detector, time limit); the EpisodeManager's summaries, whose ``steps`` are driving steps
    as the real file counts them."""
    s = L2DSettings(SIM=True, SIM_TRACK=track, SIM_SEED=seed, SIM_LOOK=look)
    task = get_task(s.L2D_TASK)
    policy = _SeedSteering(np.random.default_rng([seed, TRACKS.index(track)]))
    car = add_car_step(new_safe_vehicle(), s, None, PilotPart(policy, task), task,
                       world=sim_world(s), episodes=episodes)
    while not car.manager.done:
        car.vehicle.update_parts()
    return car.manager.history


def length_stats(steps: list[int]) -> dict:
    """Median and p10-p90 of driving steps, one percentile method for sim and real alike
    (numpy's linear one; the real file's own p10/p90 may differ by a step)."""
    a = np.asarray(steps, dtype=np.float64)
    return {"n": int(a.size), "median": round(float(np.median(a)), 1),
            "p10": round(float(np.percentile(a, 10)), 1),
            "p90": round(float(np.percentile(a, 90)), 1),
            "steps": [int(v) for v in steps]}


def _real_lengths() -> dict[str, dict]:
    tracks = load_json(REAL_EPISODES)["tracks"]
    return {f"Track {t}": length_stats(tracks[f"Track {t}"]["steps"]) for t in TRACKS}


def episode_lengths(look: str, episodes: int, seed: int, real: dict[str, dict]) -> dict:
    """Per track: sim length stats beside the real ones, the ratio of medians, end reasons."""
    out = {}
    for t in TRACKS:
        hist = random_episodes(t, look, episodes, seed)
        sim = length_stats([h["steps"] for h in hist])
        ref = real[f"Track {t}"]
        reasons: dict[str, int] = {}
        for h in hist:
            reasons[h["end_reason"]] = reasons.get(h["end_reason"], 0) + 1
        out[f"Track {t}"] = {**sim, "end_reasons": reasons, "real_median": ref["median"],
                             "real_p10": ref["p10"], "real_p90": ref["p90"],
                             "ratio_median": round(sim["median"] / ref["median"], 3)}
    return out


# --- the car's responses (sim/car_response.py) against the calibration ---------------------
def _speed_comparison(cal: dict) -> dict:
    ref = cal["speed_response_target_0p5"]
    steady = ref["steady_state_from_60_steps_after_start"]
    real = {"steps_to_first_motion": ref["steps_to_first_motion_0p05mps"]["median"],
            "steps_to_50pct": ref["steps_to_50pct"]["median"],
            "steps_to_90pct": ref["steps_from_first_nonzero_target_to_90pct"]["median"],
            "steady_mean_mps": round(steady["mean_mps"], 4),
            "steady_std_mps": round(steady["std_mps"], 4),
            "steady_throttle": round(ref["throttle"]["steady_median"], 4)}
    return {"setpoint_mps": SPEED_SETPOINT, "sim": speed_step_response(), "real": real}


def _steering_comparison(cal: dict) -> dict:
    sc = cal["steering_curvature"]
    ref = sc["nonlinearity"]["static_map"]["all"]["curvature_at_knots_1pm"]
    knots = {k: {"sim": round(held_curvature(float(k)), 3), "real": ref[k]} for k in STEER_KNOTS}
    for v in knots.values():
        v["diff"] = round(v["sim"] - v["real"], 3)
    xc = steering_lag_xcorr()
    return {"static_map_1pm": knots,
            "max_abs_diff_1pm": max(abs(v["diff"]) for v in knots.values()),
            "min_radius_m": {"sim_left": round(1.0 / knots["-1.00"]["sim"], 3),
                             "sim_right": round(-1.0 / knots["+1.00"]["sim"], 3),
                             "real": sc["nonlinearity"]["min_turning_radius_m"]},
            "lag": {"sim_best_steps": min(xc, key=xc.__getitem__),
                    "real_best_steps": sc["lag"]["best_lag_steps_forward_difference"],
                    "sim_xcorr": {str(k): round(v, 3) for k, v in xc.items()},
                    "real_xcorr": {str(k): sc["lag"]["xcorr_forward_difference"][str(k)]
                                   for k in xc}}}


# --- the bench -----------------------------------------------------------------------------
def check_looks(looks: Iterable[str] | None) -> tuple[str, ...]:
    """The looks to measure (all of LOOKS by default); one clear error for an unknown one."""
    looks = tuple(LOOKS) if looks is None else tuple(looks)
    bad = [lk for lk in looks if lk not in LOOKS]
    if bad or not looks:
        what = f"unknown look {', '.join(map(repr, bad))}" if bad else "no look given"
        raise ValueError(f"--looks: {what}; choose from {', '.join(LOOKS)}")
    return looks


def _out_dir(out: str | Path | None) -> Path:
    """The output folder, made before any driving: a bad --out fails in a second, in words."""
    out = Path(out or f"runs/fidelity-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--out {out}: cannot create the folder ({e.strerror})") from None
    return out


def _measure_look(look: str, episodes: int, seed: int, real: dict,
                  det: DisengagementDetector) -> tuple[dict, np.ndarray]:
    frame, pose = sim_frame(look, seed)
    stats = frame_stats(frame, det)
    return {"pose": pose, "frame": stats,
            "profile_rms_dn": profile_rms(stats["row_profile"], real["frame"]["row_profile"]),
            "episode_steps": episode_lengths(look, episodes, seed, real["episode_steps"])}, frame


def bench_fidelity(looks: Iterable[str] | None = None, episodes: int = 30, seed: int = 0,
                   out: str | Path | None = None) -> dict:
    """Per look: frame comparison and random-policy episode lengths vs the real car; once:
    speed and steering responses vs the calibration. Writes ``fidelity.json`` and
    ``fidelity.png`` in ``out`` (default ``runs/fidelity-<time>``). JSON-friendly."""
    looks = check_looks(looks)
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    t0 = time.perf_counter()
    out = _out_dir(out)
    det = DisengagementDetector()
    real_frame, cal = load_real_frame(), load_json(CALIBRATION)
    real = {"frame": frame_stats(real_frame, det), "episode_steps": _real_lengths()}
    per_look, frames = {}, {"real": real_frame}
    for look in looks:
        per_look[look], frames[look] = _measure_look(look, episodes, seed, real, det)
    result = {"bench": "fidelity", "seed": seed, "episodes": episodes, "looks": list(looks),
              "detector": {"roi": list(det.roi), "dark_level": det.dark_level},
              "real": real, "per_look": per_look, "speed_response": _speed_comparison(cal),
              "steering_response": _steering_comparison(cal)}
    result["files"] = {"png": str(out / "fidelity.png"), "json": str(out / "fidelity.json")}
    _plot(result, frames, out / "fidelity.png")
    result["wall_s"] = round(time.perf_counter() - t0, 2)
    (out / "fidelity.json").write_text(json.dumps(result, indent=1))
    return result


# --- figure --------------------------------------------------------------------------------
def _plot(result: dict, frames: dict[str, np.ndarray], path: Path) -> None:
    """Top: each frame raw and as the policy's 40x40 view; below: row profiles overlaid and
    episode lengths per track (box plots, real first)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(frames)
    fig = plt.figure(figsize=(max(10.0, 2.6 * n * 2), 8.0), dpi=100)
    grid = fig.add_gridspec(2, 2 * n, height_ratios=[1.0, 1.6])
    try:
        for i, (name, img) in enumerate(frames.items()):
            _show(fig.add_subplot(grid[0, 2 * i]), img, f"{name} frame")
            _show(fig.add_subplot(grid[0, 2 * i + 1]), Preprocess()(img), f"{name} 40x40",
                  cmap="gray")
        _plot_profiles(fig.add_subplot(grid[1, :n]), result)
        _plot_lengths(fig.add_subplot(grid[1, n:]), result)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def _show(ax: Axes, img: np.ndarray, title: str, cmap: str | None = None) -> None:
    ax.imshow(img, cmap=cmap, vmin=0, vmax=255, interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.set_axis_off()


def _plot_profiles(ax: Axes, result: dict) -> None:
    real = result["real"]["frame"]
    ax.plot(real["row_profile"], color="black", lw=2, label=f"real (wall-floor row "
            f"{real['wall_floor_row']})")
    for look, r in result["per_look"].items():
        ax.plot(r["frame"]["row_profile"], lw=1.2, label=f"{look}: RMS {r['profile_rms_dn']} "
                f"DN, row {r['frame']['wall_floor_row']}, wall {r['pose']['wall_distance_m']} m")
    ax.axvspan(*EDGE_ROWS, color="0.9", zorder=0)
    ax.set_xlabel("image row")
    ax.set_ylabel("grey row mean, DN")
    ax.set_title("row-mean profiles (shaded: wall-floor search rows)", fontsize=9)
    ax.legend(fontsize=7)


def _plot_lengths(ax: Axes, result: dict) -> None:
    series = [("real", result["real"]["episode_steps"])]
    series += [(look, r["episode_steps"]) for look, r in result["per_look"].items()]
    width = 0.8 / len(series)
    for j, (name, per_track) in enumerate(series):
        pos = [i + (j - (len(series) - 1) / 2) * width for i in range(len(TRACKS))]
        box = ax.boxplot([per_track[f"Track {t}"]["steps"] for t in TRACKS], positions=pos,
                         widths=0.9 * width, patch_artist=True, manage_ticks=False,
                         medianprops={"color": "black"})
        for patch in box["boxes"]:
            patch.set_facecolor(f"C{j}" if j else "0.6")
        ax.plot([], [], "s", color=f"C{j}" if j else "0.6", label=name)
    ax.set_xticks(range(len(TRACKS)), [f"Track {t}" for t in TRACKS])
    ax.set_ylabel("driving steps per random-policy episode")
    ax.set_title(f"random-policy episode lengths ({result['episodes']} sim episodes per "
                 "track)", fontsize=9)
    ax.legend(fontsize=7)


# --- summary -------------------------------------------------------------------------------
def describe(result: dict) -> str:
    """A few readable lines per look, the responses, and where the files are."""
    real = result["real"]["frame"]
    lines = [f"real frame: wall-floor row {real['wall_floor_row']}, strip dark "
             f"{real['strip_dark_fraction']:.2f}"]
    for look, r in result["per_look"].items():
        p, f = r["pose"], r["frame"]
        lines.append(f"look {look}: frame on {p['track']} s={p['s_m']} m lateral "
                     f"{p['lateral_m']} m, wall {p['wall_distance_m']} m ahead; row profile RMS "
                     f"{r['profile_rms_dn']} DN; wall-floor row {f['wall_floor_row']} (real "
                     f"{real['wall_floor_row']}); strip dark {f['strip_dark_fraction']:.2f}")
        lines.append("  random episodes, median sim/real (ratio): " + ", ".join(
            f"{t} {e['median']:g}/{e['real_median']:g} ({e['ratio_median']})"
            for t, e in r["episode_steps"].items()))
    sim, ref = result["speed_response"]["sim"], result["speed_response"]["real"]
    lines.append("speed step 0.5 m/s, sim (real): " + ", ".join(
        f"{k} {sim[k]} ({ref[k]})" for k in sim))
    st = result["steering_response"]
    lines.append(f"steering: static map max |sim - real| {st['max_abs_diff_1pm']} 1/m over "
                 f"{len(st['static_map_1pm'])} knots; best lag {st['lag']['sim_best_steps']} "
                 f"steps (real {st['lag']['real_best_steps']})")
    lines.append(f"figure: {result['files']['png']}; json: {result['files']['json']}")
    return "\n".join(lines)
