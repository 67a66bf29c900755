"""The car's steering map with its delay, and its speed response, from commands and poses.

Why these models: they are the sim car's (``sim/car.py``), so a fitted value drops into
``CarParams`` as it is.
- Steering (Hammerstein): the path curvature during a step is an FIR over the recent commands
  of the static map ``c - A tanh((u - u0) / w)``; the delay is the FIR's centroid. The
  curvature comes from the poses, not the yaw: the T265 logs hold no orientation, and at the
  camera point the direction of travel is what the calibration measured.
- Speed: ``dv/dt = gain (throttle - deadband) - v / lag`` (the deadband holds the ESC's and
  the rolling resistance's share), fitted to the measured speed by simulating it from the
  logged throttle (output error: the speed's noise does not bias it, as a regression of its
  differences would), over the first seconds of every drive that starts at rest.
- Uncertainties: delete-a-group jackknife over five blocks of the data (whole drives where
  there are five): neighbouring steps are correlated, so per-step errors would be too small.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .drives import Drive

#: commands in the steering FIR (the sim uses 4; the calibration saw lobes to 8)
STEER_LAGS = 6
#: below this speed (m/s) the path curvature of 20 Hz poses is noise
MIN_STEER_SPEED = 0.3
#: records of each drive's start the speed response is fitted to (8 s at 20 Hz)
SPEED_WINDOW = 160
#: a drive whose first measured speed is above this (m/s) does not start at rest
AT_REST_MPS = 0.05
JACKKNIFE_GROUPS = 5
#: steering commands the fitted map is also reported at
KNOTS = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: the fewest samples a fit is made from
MIN_STEER_SAMPLES = 200


def path_curvature(xy: np.ndarray) -> np.ndarray:
    """Curvature (1/m, + = left) during each record's period, from the poses: the change of
    the chord direction across three steps, centred on the period (NaN at the ends)."""
    chord = np.full_like(xy, np.nan)
    chord[1:-1] = xy[2:] - xy[:-2]  # direction of travel at each pose
    heading = np.arctan2(chord[:, 1], chord[:, 0])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    k = np.full(len(xy), np.nan)
    turn = np.angle(np.exp(1j * (heading[3:] - heading[:-3])))
    span = s[3:] - s[:-3]
    with np.errstate(divide="ignore", invalid="ignore"):
        k[1:-2] = np.where(span > 0.04, turn / span, np.nan)
    return k


def _steer_rows(drives: list[Drive]) -> tuple[np.ndarray, np.ndarray]:
    """(lagged commands (n, STEER_LAGS), curvature (n,)) of the moving steps of all drives."""
    lags, ks = [], []
    for d in drives:
        k = path_curvature(d.xy)
        u = d.steering
        n = len(u)
        if n <= STEER_LAGS:
            continue
        lagged = np.column_stack([u[STEER_LAGS - 1 - j: n - j] for j in range(STEER_LAGS)])
        kk, v = k[STEER_LAGS - 1:], d.speed[STEER_LAGS - 1:]
        ok = np.isfinite(kk) & np.isfinite(lagged).all(axis=1) & (v > MIN_STEER_SPEED)
        lags.append(lagged[ok])
        ks.append(kk[ok])
    if not lags:
        return np.zeros((0, STEER_LAGS)), np.zeros(0)
    return np.vstack(lags), np.concatenate(ks)


def _steer_lstsq(u: np.ndarray, k: np.ndarray, u0: float, w: float
                 ) -> tuple[float, np.ndarray]:
    """(residual sum of squares, [c, b_0..b_L-1]) of the FIR for a given static-map shape."""
    x = np.column_stack([np.ones(len(u)), np.tanh((u - u0) / w)])
    coef = np.linalg.solve(x.T @ x, x.T @ k)
    r = k - x @ coef
    return float(r @ r), coef


def _refine(loss: Callable[[float, float], float], u0: float, w: float, du: float, dw: float,
            rounds: int) -> tuple[float, float]:
    """Shrinking 5x5 grid search around (u0, w); w on a log scale."""
    for _ in range(rounds):
        cand = [(a, b) for a in u0 + du * np.linspace(-1, 1, 5)
                for b in w * np.exp(dw * np.linspace(-1, 1, 5))]
        u0, w = min(cand, key=lambda p: loss(*p))
        du, dw = du / 2.5, dw / 2.5
    return float(u0), float(w)


def _steer_params(u: np.ndarray, k: np.ndarray, start: tuple[float, float] | None
                  ) -> dict[str, Any]:
    def loss(a: float, b: float) -> float:
        return _steer_lstsq(u, k, a, b)[0]

    if start is None:
        few = slice(None, None, 4)  # the coarse grid only needs to find the basin

        def coarse(a: float, b: float) -> float:
            return _steer_lstsq(u[few], k[few], a, b)[0]

        grid = [(a, b) for a in np.linspace(-0.5, 0.5, 11) for b in np.geomspace(0.15, 2.0, 9)]
        u0, w = _refine(loss, *min(grid, key=lambda p: coarse(*p)), 0.1, 0.3, 5)
    else:
        u0, w = _refine(loss, *start, 0.02, 0.06, 2)
    rss, coef = _steer_lstsq(u, k, u0, w)
    gain = float(coef[1:].sum())
    fir = coef[1:] / gain
    return {"c": float(coef[0]), "A": -gain, "u0": u0, "w": w, "fir": fir,
            "delay_steps": _lead_centroid(fir),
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
    x = np.array([v[key] for v in values], dtype=np.float64)
    g = len(x)
    return float(math.sqrt((g - 1) / g * ((x - x.mean(axis=0)) ** 2).sum()))


def fit_steering(drives: list[Drive]) -> dict[str, Any]:
    """The steering map, FIR and delay (see the module's docstring), with uncertainties."""
    u, k = _steer_rows(drives)
    if len(k) < MIN_STEER_SAMPLES:
        raise ValueError(f"{len(k)} moving steps with poses: a steering fit needs at least "
                         f"{MIN_STEER_SAMPLES} (drive a few laps, or the steering sweep)")
    best = _steer_params(u, k, None)
    blocks = np.array_split(np.arange(len(k)), JACKKNIFE_GROUPS)
    jack = []
    for b in blocks:
        keep = np.ones(len(k), bool)
        keep[b] = False
        jack.append(_steer_params(u[keep], k[keep], (best["u0"], best["w"])))
    for p in (best, *jack):
        p.update({f"kappa_at_{x:+.2f}": p["c"] - p["A"] * math.tanh((x - p["u0"]) / p["w"])
                  for x in KNOTS})
    dt = float(np.median(np.concatenate([np.diff(d.t) for d in drives])))
    out: dict[str, Any] = {key: {"value": _round(best[key]), "se": _round(_jackknife(jack, key))}
           for key in ("c", "A", "u0", "w", "delay_steps", *(f"kappa_at_{x:+.2f}" for x in KNOTS))}
    out["delay_s"] = {"value": _round(best["delay_steps"] * dt),
                      "se": _round(out["delay_steps"]["se"] * dt)}
    out["fir"] = [_round(h) for h in best["fir"]]
    return {"formula": "kappa = c - A*tanh((u - u0)/w), applied through the FIR over the last "
                       f"{STEER_LAGS} commands; curvature in 1/m at the odometry point, "
                       "+ = left; u + = right",
            **out, "r2": _round(best["r2"]), "n_steps": int(len(k)),
            "n_drives": len(drives), "control_period_s": _round(dt),
            "delay_definition": "centroid of the FIR's leading positive lobe (steps from a "
                                "command to the curvature of its own control period)",
            "data": f"moving steps (speed > {MIN_STEER_SPEED} m/s) of every drive: actuated "
                    "steering vs the path curvature of the poses"}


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


def _simulate(params: np.ndarray, data: tuple[np.ndarray, ...]) -> np.ndarray:
    """Squared speed error summed over the valid steps, per parameter row, of the
    first-order model for P rows (steady gain = gain x lag, deadband, lag), each drive
    started from its first measured speed: the exact step of the linear ODE, floored at 0."""
    th, dt, meas, valid = data
    steady, dead, lag = (params[:, i, None] for i in range(3))
    v = np.broadcast_to(meas[:, 0], (len(params), len(meas))).copy()
    loss = np.zeros(len(params))
    for t in range(th.shape[1]):
        loss += (((v - meas[None, :, t]) ** 2) * valid[None, :, t]).sum(axis=1)
        target = steady * (th[None, :, t] - dead)  # the speed this throttle holds
        stuck = (v <= 1e-6) & (target <= 0.0)
        decay = np.exp(-dt[None, :, t] / lag)
        v = np.where(stuck, 0.0, np.maximum(0.0, target + (v - target) * decay))
    return loss


def _speed_params(data: tuple[np.ndarray, ...], start: np.ndarray | None) -> np.ndarray:
    """(steady gain, deadband, lag) by a coarse grid, then a 3x3x3 neighbourhood search whose
    step halves when no neighbour is better (gains and lag on a log scale). The steady gain
    (m/s per unit throttle) rather than the gain is searched: the data pin it, and the two
    trade off along a ridge the axis-aligned search could not follow."""
    if start is None:
        grid = np.array([(g, d, lag) for g in np.geomspace(0.5, 100, 10)
                         for d in np.linspace(0.0, 0.4, 17) for lag in np.geomspace(0.05, 5, 8)])
        best, step = grid[np.argmin(_simulate(grid, data))], np.array([0.25, 0.0125, 0.33])
    else:
        best, step = start, np.array([0.05, 0.003, 0.05])
    offs = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)])
    for _ in range(14 if start is None else 6):
        cand = np.column_stack([best[0] * np.exp(offs[:, 0] * step[0]),
                                best[1] + offs[:, 1] * step[1],
                                best[2] * np.exp(offs[:, 2] * step[2])])
        nxt = cand[np.argmin(_simulate(cand, data))]
        if np.allclose(nxt, best):
            step = step / 2.0
        best = nxt
    return best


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
