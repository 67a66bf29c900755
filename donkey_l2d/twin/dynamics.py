"""The car's steering map with its delay, and its speed response, from commands and poses.

Why these models: they are the sim car's (``sim/car.py``), so a fitted value drops into
``CarParams`` as it is.
- Steering (Hammerstein): the path curvature during a step is an FIR over the recent commands
  of the static map ``c - A tanh((u - u0) / w)``; the delay is the FIR's centroid. It is
  read from the poses' direction of travel, not the yaw: the T265 logs hold no orientation.
  That direction is the odometry point's, which sits ahead of the turning axle and swings by
  lever x curvature when the curvature changes; the model holds that lever arm (fitted), or
  the swing would bend the FIR into a lead and a negative lobe. Fitted from the sweep and
  random-policy drives where there are enough (``drive_kind``): laps are a closed loop.
- Speed: ``dv/dt = gain (throttle - deadband) - v / lag`` (the deadband holds the ESC's and
  the rolling resistance's share), fitted to the measured speed by simulating it from the
  logged throttle (output error: the speed's noise does not bias it, as a regression of its
  differences would), over the first seconds of every drive that starts at rest; a grid
  finds the basin, Levenberg-Marquardt the minimum.
- Uncertainties: delete-a-group jackknife over five blocks of the data (whole drives where
  there are five): neighbouring steps are correlated, so per-step errors would be too small.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .drives import OPEN_LOOP_STEERING, Drive
from .jackknife import jackknife_se

#: commands in the steering FIR (the sim uses 4; the calibration saw lobes to 8)
STEER_LAGS = 6
#: below this speed (m/s) the path curvature of 20 Hz poses is noise
MIN_STEER_SPEED = 0.3
#: periods the direction of travel turns over in one steering sample (3: 7.5 cm at 0.5 m/s)
TURN_WINDOW = 3
#: the lever arms searched (m): odometry point behind (-) or ahead of the turning axle
LEVER_RANGE_M = (-0.2, 0.6)
#: records of each drive's start the speed response is fitted to (8 s at 20 Hz)
SPEED_WINDOW = 160
#: a drive whose first measured speed is above this (m/s) does not start at rest
AT_REST_MPS = 0.05
JACKKNIFE_GROUPS = 5
#: the speed search keeps the deadband in [0, this] (the grid's own range)
MAX_DEADBAND = 0.4
#: steering commands the fitted map is also reported at
KNOTS = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: the fewest samples a fit is made from
MIN_STEER_SAMPLES = 200
#: moving steps of sweep and random drives the steering is fitted from alone (50 s at 20 Hz)
MIN_OPEN_LOOP_STEPS = 1000


@dataclass(frozen=True)
class _SteerRows:
    """Per moving step i of every drive: the turn of the direction of travel from period i
    to period i + TURN_WINDOW, and what the model needs to predict it (see ``_design``)."""

    u: np.ndarray  #: (n, STEER_LAGS + TURN_WINDOW) commands i - STEER_LAGS + 1 .. i + W
    weight: np.ndarray  #: (n, W + 1) trapezoid weight x distance of periods i..i+W, / span
    inv_span: np.ndarray  #: (n,) 1 / the trapezoid distance (m)
    turn: np.ndarray  #: (n,) the turn (rad) / span: a curvature, 1/m

    def __len__(self) -> int:
        return len(self.turn)

    def take(self, keep: np.ndarray | slice) -> _SteerRows:
        return _SteerRows(self.u[keep], self.weight[keep], self.inv_span[keep], self.turn[keep])


def _drive_rows(d: Drive) -> _SteerRows | None:
    """The moving steps of one drive (all speeds of the window above MIN_STEER_SPEED)."""
    step = np.diff(d.xy, axis=0)  # period m: from pose m to pose m + 1, under command m
    ds = np.hypot(*step.T)
    heading = np.arctan2(step[:, 1], step[:, 0])
    lags, win = STEER_LAGS, TURN_WINDOW
    first, n = lags - 1, len(ds) - win  # rows i: every command and period they need exists
    if n <= first:
        return None
    rows = np.arange(first, n)
    periods = rows[:, None] + np.arange(win + 1)
    trap = np.r_[0.5, np.ones(win - 1), 0.5]
    dist = trap * ds[periods]
    span = dist.sum(axis=1)
    u = d.steering[rows[:, None] + np.arange(-lags + 1, win + 1)]
    turn = np.angle(np.exp(1j * (heading[rows + win] - heading[rows])))
    moving = (d.speed[periods] > MIN_STEER_SPEED).all(axis=1)
    ok = moving & np.isfinite(u).all(axis=1) & np.isfinite(dist).all(axis=1) & (span > 0.04)
    ok &= np.isfinite(turn)
    span = np.where(ok, span, 1.0)
    return _SteerRows(u, dist / span[:, None], 1.0 / span, turn / span).take(ok)


def _steer_rows(drives: list[Drive]) -> _SteerRows:
    parts = [r for r in map(_drive_rows, drives) if r is not None]
    if not parts:
        w = TURN_WINDOW
        return _SteerRows(np.zeros((0, STEER_LAGS + w)), np.zeros((0, w + 1)), np.zeros(0),
                          np.zeros(0))
    return _SteerRows(*(np.concatenate([getattr(r, f) for r in parts])
                        for f in ("u", "weight", "inv_span", "turn")))


def _design(rows: _SteerRows, u0: float, w: float) -> np.ndarray:
    """Columns [1, body_0..body_L-1, lever_0..lever_L-1] of the turn per metre. Why: the body
    turns by the trapezoid sum of curvature x distance over the window, kappa_m = c + sum_l
    b_l g(u_(m-l)) with g = tanh((u - u0) / w) (the body columns); and the odometry point
    ahead of the turning axle swings its direction of travel by lever x kappa, so the
    direction changes by lever x sum_l b_l (g(u_(i+W-l)) - g(u_(i-l))) besides (the lever
    columns: zero DC gain, but left out it bends the FIR into a lead and a negative lobe, as
    the calibration saw)."""
    g = np.tanh((rows.u - u0) / w)
    lags, win = STEER_LAGS, TURN_WINDOW
    body = [(rows.weight * g[:, lags - 1 - lag: lags + win - lag]).sum(axis=1)
            for lag in range(lags)]
    lever = [(g[:, win + lags - 1 - lag] - g[:, lags - 1 - lag]) * rows.inv_span
             for lag in range(lags)]
    return np.column_stack([np.ones(len(rows)), *body, *lever])


def _with_lever(gram: np.ndarray, zy: np.ndarray, lever: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """(X'X, X'y) of the design [1, body + lever x lever-columns] from those of ``_design``."""
    lags = STEER_LAGS
    t = np.zeros((1 + 2 * lags, 1 + lags))
    t[0, 0] = 1.0
    t[1: 1 + lags, 1:] = np.eye(lags)
    t[1 + lags:, 1:] = lever * np.eye(lags)
    return t.T @ gram @ t, t.T @ zy


def _steer_lstsq(rows: _SteerRows, u0: float, w: float) -> tuple[float, np.ndarray, float]:
    """(residual sum of squares, [c, b_0..b_L-1], lever arm m) for a static-map shape: the
    lever by a grid and golden section over LEVER_RANGE_M, the rest by least squares. Why
    the lever is one number, not a free FIR of its own: from one point's direction of travel
    a zero-DC change of the FIR and a lever term look alike at a steady speed."""
    z = _design(rows, u0, w)
    gram, zy, yy = z.T @ z, z.T @ rows.turn, float(rows.turn @ rows.turn)

    def rss(lever: float) -> float:
        xx, xy = _with_lever(gram, zy, lever)
        return yy - float(np.linalg.solve(xx, xy) @ xy)

    grid = np.linspace(*LEVER_RANGE_M, 17)
    i = int(np.argmin([rss(x) for x in grid]))
    lever = _golden(rss, grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)])
    xx, xy = _with_lever(gram, zy, lever)
    return rss(lever), np.linalg.solve(xx, xy), lever


def _golden(f: Callable[[float], float], a: float, b: float, iters: int = 30) -> float:
    """The minimum of a unimodal ``f`` on [a, b]."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(iters):
        c, d = b - ratio * (b - a), a + ratio * (b - a)
        a, b = (a, d) if f(c) < f(d) else (c, b)
    return 0.5 * (a + b)


def _refine(loss: Callable[[float, float], float], u0: float, w: float, du: float, dw: float,
            rounds: int) -> tuple[float, float]:
    """Shrinking 5x5 grid search around (u0, w); w on a log scale."""
    for _ in range(rounds):
        cand = [(a, b) for a in u0 + du * np.linspace(-1, 1, 5)
                for b in w * np.exp(dw * np.linspace(-1, 1, 5))]
        u0, w = min(cand, key=lambda p: loss(*p))
        du, dw = du / 2.5, dw / 2.5
    return float(u0), float(w)


def _steer_params(rows: _SteerRows, start: tuple[float, float] | None) -> dict[str, Any]:
    def loss(a: float, b: float) -> float:
        return _steer_lstsq(rows, a, b)[0]

    if start is None:
        few = rows.take(slice(None, None, 4))  # the coarse grid only needs to find the basin

        def coarse(a: float, b: float) -> float:
            return _steer_lstsq(few, a, b)[0]

        grid = [(a, b) for a in np.linspace(-0.5, 0.5, 11) for b in np.geomspace(0.15, 2.0, 9)]
        u0, w = _refine(loss, *min(grid, key=lambda p: coarse(*p)), 0.1, 0.3, 5)
    else:
        u0, w = _refine(loss, *start, 0.02, 0.06, 2)
    rss, coef, lever = _steer_lstsq(rows, u0, w)
    gain = float(coef[1:].sum())
    fir = coef[1:] / gain
    k = rows.turn
    return {"c": float(coef[0]), "A": -gain, "u0": u0, "w": w, "fir": fir,
            "delay_steps": _lead_centroid(fir), "lever_arm_m": lever,
            "r2": 1.0 - rss / float(((k - k.mean()) ** 2).sum())}


def _lead_centroid(fir: np.ndarray) -> float:
    """Centroid (steps) of the FIR's leading positive lobe: the servo's delay. A later
    negative lobe (the calibration's lags 5-8) has no DC gain of its own and comes from the
    camera's lever arm and the policy's closed loop, not from the servo."""
    peak = int(np.argmax(fir))
    after = np.nonzero(fir[peak:] <= 0.0)[0]
    lobe = np.clip(fir[: peak + (int(after[0]) if len(after) else len(fir))], 0.0, None)
    return float(np.arange(len(lobe)) @ lobe / lobe.sum())


def _jackknife(values: list[dict[str, Any]], key: str) -> float:
    return float(jackknife_se(np.array([v[key] for v in values])))


def _steering_data(drives: list[Drive]) -> tuple[list[Drive], _SteerRows, bool]:
    """(drives, their moving steps, open loop?): the sweep and random-policy drives where they
    hold MIN_OPEN_LOOP_STEPS, else every drive. Why: on laps the command answers the car's
    own path (a closed loop), so the curvature's noise and the next commands are correlated
    and the FIR is biased; open-loop commands are not, and they span the whole map, where laps
    use only the bends they need. The L2D runs' five short random episodes hold too few."""
    open_loop = [d for d in drives if d.kind in OPEN_LOOP_STEERING]
    rows = _steer_rows(open_loop)
    if len(rows) >= MIN_OPEN_LOOP_STEPS:
        return open_loop, rows, True
    return drives, _steer_rows(drives), False


def fit_steering(drives: list[Drive]) -> dict[str, Any]:
    """The steering map, FIR and delay (see the module's docstring), with uncertainties."""
    used, rows, open_loop = _steering_data(drives)
    if len(rows) < MIN_STEER_SAMPLES:
        raise ValueError(f"{len(rows)} moving steps with poses: a steering fit needs at least "
                         f"{MIN_STEER_SAMPLES} (drive a few laps, or the steering sweep)")
    best = _steer_params(rows, None)
    jack = []
    for b in np.array_split(np.arange(len(rows)), JACKKNIFE_GROUPS):
        keep = np.ones(len(rows), bool)
        keep[b] = False
        jack.append(_steer_params(rows.take(keep), (best["u0"], best["w"])))
    for p in (best, *jack):
        p.update({f"kappa_at_{x:+.2f}": p["c"] - p["A"] * math.tanh((x - p["u0"]) / p["w"])
                  for x in KNOTS})
    dt = float(np.median(np.concatenate([np.diff(d.t) for d in used])))
    keys = ("c", "A", "u0", "w", "delay_steps", "lever_arm_m",
            *(f"kappa_at_{x:+.2f}" for x in KNOTS))
    out: dict[str, Any] = {key: {"value": _round(best[key]), "se": _round(_jackknife(jack, key))}
                           for key in keys}
    out["delay_s"] = {"value": _round(best["delay_steps"] * dt),
                      "se": _round(out["delay_steps"]["se"] * dt)}
    out["fir"] = [_round(h) for h in best["fir"]]
    return {"formula": "kappa = c - A*tanh((u - u0)/w), applied through the FIR over the last "
                       f"{STEER_LAGS} commands; curvature in 1/m at the odometry point, "
                       "+ = left; u + = right",
            **out, "r2": _round(best["r2"]), "n_steps": len(rows),
            "n_drives": len(used), "open_loop": open_loop, "control_period_s": _round(dt),
            "delay_definition": "centroid of the FIR's leading positive lobe (steps from a "
                                "command to the curvature of its own control period)",
            "lever_arm_definition": "how far ahead of the turning axle the odometry point "
                                    "swings (m), from the direction's jump at a steering step",
            "data": f"moving steps (speed > {MIN_STEER_SPEED} m/s) of "
                    + (f"the {' and '.join(OPEN_LOOP_STEERING)} drives (drive_kind in the "
                       "tubs' metadata)" if open_loop else "every drive (too few moving steps "
                       f"of {' or '.join(OPEN_LOOP_STEERING)} drives, under "
                       f"{MIN_OPEN_LOOP_STEPS})") + ": actuated "
                    f"steering vs the turn of the poses' direction of travel over "
                    f"{TURN_WINDOW} periods"}


# --- speed ------------------------------------------------------------------------------------
def _speed_drives(drives: list[Drive]) -> tuple[list[Drive], bool]:
    """The drives that start at rest with throttle logged, open-loop ones (no set-point: the
    step test, driving by hand) only where there are any, and whether they are open-loop.
    Why: under the PD the throttle answers the speed's own noise and holds one value, so
    gain and deadband trade off along a ridge and the fit is biased; throttle steps are not."""
    rest = [d for d in drives if len(d) > 20 and np.isfinite(d.speed[0])
            and d.speed[0] < AT_REST_MPS and np.isfinite(d.throttle[:20]).all()]
    open_loop = [d for d in rest if np.isnan(d.setpoint).all()]
    return (open_loop, True) if open_loop else (rest, False)


def _speed_windows(rows: list[Drive]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(throttle, dt, measured speed, valid) of each drive's first records, (E, T)."""
    shape = (len(rows), SPEED_WINDOW)
    th, dt, v = np.zeros(shape), np.full(shape, 0.05), np.zeros(shape)
    valid = np.zeros(shape, bool)
    for i, d in enumerate(rows):
        n = min(len(d), SPEED_WINDOW)
        th[i, :n], v[i, :n] = np.nan_to_num(d.throttle[:n]), np.nan_to_num(d.speed[:n])
        dt[i, : n - 1] = np.diff(d.t[:n])
        valid[i, :n] = np.isfinite(d.speed[:n]) & np.isfinite(d.throttle[:n])
    return th, dt, v, valid


def _speed_errors(params: np.ndarray, data: tuple[np.ndarray, ...]) -> np.ndarray:
    """Speed error at each valid step (0 elsewhere), (P, E, T), of the first-order model for
    P rows (steady gain = gain x lag, deadband, lag), each drive started from its first
    measured speed: the exact step of the linear ODE, floored at 0."""
    th, dt, meas, valid = data
    steady, dead, lag = (params[:, i, None] for i in range(3))
    v = np.broadcast_to(meas[:, 0], (len(params), len(meas))).copy()
    err = np.zeros((len(params), *meas.shape))
    for t in range(th.shape[1]):
        err[:, :, t] = (v - meas[None, :, t]) * valid[None, :, t]
        target = steady * (th[None, :, t] - dead)  # the speed this throttle holds
        stuck = (v <= 1e-6) & (target <= 0.0)
        decay = np.exp(-dt[None, :, t] / lag)
        v = np.where(stuck, 0.0, np.maximum(0.0, target + (v - target) * decay))
    return err


def _simulate(params: np.ndarray, data: tuple[np.ndarray, ...]) -> np.ndarray:
    """Squared speed error summed over the valid steps, per parameter row."""
    return (_speed_errors(params, data) ** 2).sum(axis=(1, 2))


def _natural(z: np.ndarray) -> np.ndarray:
    """(steady gain, deadband, lag) rows of search coordinates (log steady, deadband, log lag)."""
    return np.column_stack([np.exp(z[:, 0]), z[:, 1], np.exp(z[:, 2])])


def _errors_at(z: np.ndarray, data: tuple[np.ndarray, ...]) -> np.ndarray:
    return _speed_errors(_natural(z[None]), data)[0].ravel()


def _levenberg(z: np.ndarray, data: tuple[np.ndarray, ...], iters: int = 40) -> np.ndarray:
    """Levenberg-Marquardt on the speed errors from ``z`` (search coordinates), with a
    central-difference Jacobian, the deadband held in [0, MAX_DEADBAND] (PD drives leave a
    ridge that runs off it). Why not a grid alone: the lag is pinned only by the few steps
    after each throttle step, a narrow valley a coarse grid steps over."""
    h = np.array([1e-4, 1e-5, 1e-4])
    damping, r = 1e-3, _errors_at(z, data)
    for _ in range(iters):
        e = _speed_errors(_natural(np.vstack([z + np.diag(h), z - np.diag(h)])), data)
        jac = ((e[:3] - e[3:]).reshape(3, -1) / (2 * h[:, None])).T
        jtj, jtr = jac.T @ jac, jac.T @ r
        while True:
            cand = z - np.linalg.solve(jtj + damping * np.diag(np.diag(jtj) + 1e-12), jtr)
            cand[1] = min(max(cand[1], 0.0), MAX_DEADBAND)
            rc = _errors_at(cand, data)
            if rc @ rc < r @ r or damping > 1e8:
                break
            damping *= 4.0
        if not rc @ rc < (1.0 - 1e-10) * (r @ r):
            break  # converged, or no step downhill
        z, r, damping = cand, rc, max(damping / 3.0, 1e-9)
    return z


def _speed_params(data: tuple[np.ndarray, ...], start: np.ndarray | None) -> np.ndarray:
    """(steady gain, deadband, lag): a coarse grid finds the basin, Levenberg-Marquardt the
    minimum. The steady gain (m/s per unit throttle) rather than the gain is searched: the
    data pin it, and the two trade off along a ridge."""
    if start is None:
        grid = np.array([(g, d, lag) for g in np.geomspace(0.5, 100, 10)
                         for d in np.linspace(0.0, 0.4, 17) for lag in np.geomspace(0.05, 5, 8)])
        start = grid[np.argmin(_simulate(grid, data))]
    z = np.array([math.log(start[0]), start[1], math.log(start[2])])
    return _natural(_levenberg(z, data)[None])[0]


def fit_speed(drives: list[Drive]) -> dict[str, Any] | None:
    """The speed response, or None when no drive starts at rest with throttle logged."""
    rows, open_loop = _speed_drives(drives)
    if not rows:
        return None
    data = _speed_windows(rows)
    best = _speed_params(data, None)
    best[0] /= best[2]  # gain = steady gain / lag
    e = len(data[0])
    groups = np.array_split(np.arange(e), min(JACKKNIFE_GROUPS, e)) if e >= 2 else []
    start = best * [best[2], 1.0, 1.0]
    jack = [_speed_params(tuple(a[~np.isin(np.arange(e), g)] for a in data), start)
            for g in groups]
    for j in jack:
        j[0] /= j[2]
    names = ("gain", "deadband", "lag_s")
    se = {n: None if not jack else _round(_jackknife([dict(zip(names, j)) for j in jack], n))
          for n in names}
    loss = _simulate(start[None], data)
    rms = math.sqrt(float(loss[0]) / max(1, int(data[3].sum())))
    return {"formula": "dv/dt = gain*(throttle - deadband) - v/lag (v >= 0; a car at rest "
                       "stays there while throttle <= deadband)",
            **{n: {"value": _round(x), "se": se[n]} for n, x in zip(names, best)},
            "rms_speed_error_mps": _round(rms), "n_drives": e,
            "n_steps": int(data[3].sum()),
            "open_loop": open_loop,
            "data": f"the first {SPEED_WINDOW} records of each "
                    + ("open-loop drive (no set-point) " if open_loop else
                       "PD drive (no open-loop one: gain and deadband trade off, see "
                       "open_loop) ") + "that starts at rest: logged throttle vs measured speed"}


def _round(x: float) -> float:
    return round(float(x), 5)
