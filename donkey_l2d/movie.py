"""``donkey-l2d movie``: a tub as an MP4 with what the car did drawn over each frame.

donkeycar's own ``donkey makemovie`` imports TensorFlow at its first line (for its saliency
overlay), which this install has no use for, so the same job without it: the same options
(``--tub``, ``--out``, ``--scale``, ``--start``, ``--end``), bars for the commanded steering
and throttle (``user/*``, green, as donkeycar draws them) and the policy's steering
(``pilot/angle``, blue), and a line with the step, speed, set-point and return so far. Reads
any donkeycar tub: an l2d episode, a ``--manual`` session, a tub from donkeycar's templates.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import channels as ch
from .tubs import read_tub, require_tub

GREEN, BLUE, WHITE, GREY = (0, 200, 0), (255, 120, 0), (255, 255, 255), (90, 90, 90)  # BGR
HUD_H = 44  #: pixels of text and bars under the frame, at any scale


def make_movie(tub: str | Path, out: str | Path | None = None, scale: int = 4, start: int = 0,
               end: int | None = None, fps: float = 20.0, progress: bool = True) -> dict:
    """Write the movie (default: ``<tub name>.mp4`` here); returns ``{"out", "frames",
    "seconds"}``. Raises ValueError with one line for a folder that is not a tub, an empty
    range or an unwritable output."""
    import cv2
    from tqdm import tqdm

    tub = Path(tub)
    records, meta = _records(tub)
    end = len(records) if end is None else min(end, len(records))
    if scale < 1 or fps <= 0 or not 0 <= start < end:
        raise ValueError(f"--scale must be >= 1, --fps > 0 and 0 <= --start < --end <= "
                         f"{len(records)} (the tub's records); got scale {scale}, fps {fps}, "
                         f"start {start}, end {end}")
    out = Path(out) if out else Path(f"{tub.resolve().name}.mp4")  # not in the tub: it is sent
    first = _frame(tub, records[start])
    h, w = first.shape[0] * scale, first.shape[1] * scale
    # VideoWriter_fourcc exists at runtime (every OpenCV 4 build) but not in its stubs
    fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]
    writer = cv2.VideoWriter(str(out), fourcc, fps, (w, h + HUD_H))
    if not writer.isOpened():
        raise ValueError(f"--out {out}: cannot write a video there (does its folder exist?)")
    total = sum(_num(r.get(ch.REWARD)) for r in records[:start])
    try:
        for i in tqdm(range(start, end), desc=f"movie {tub.name}", unit="frame",
                      disable=not progress):
            r = records[i]
            total += _num(r.get(ch.REWARD))
            img = cv2.resize(_frame(tub, r), (w, h), interpolation=cv2.INTER_NEAREST)
            canvas = np.zeros((h + HUD_H, w, 3), np.uint8)
            canvas[:h] = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
            _hud(canvas, h, r, total, i == len(records) - 1, meta)
            writer.write(canvas)
    finally:
        writer.release()
    return {"out": str(out), "frames": end - start, "seconds": round((end - start) / fps, 2)}


def _records(tub: Path) -> tuple[list[dict], dict]:
    require_tub(tub, f"--tub {tub}")
    records, meta = read_tub(tub)
    if not records:
        raise ValueError(f"--tub {tub}: the tub holds no records")
    if ch.CAM_IMAGE not in records[0]:
        raise ValueError(f"--tub {tub}: its records have no {ch.CAM_IMAGE}")
    return records, meta


def _frame(tub: Path, record: dict) -> np.ndarray:
    from PIL import Image

    with Image.open(tub / "images" / record[ch.CAM_IMAGE]) as im:
        return np.asarray(im.convert("RGB"))


def _num(value: object) -> float:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else 0.0


def _hud(canvas: np.ndarray, top: int, r: dict, total: float, last: bool, meta: dict) -> None:
    """Bars from the centre (steering: right is +) and one line of numbers under them."""
    import cv2

    w = canvas.shape[1]
    mid, half = w // 2, w // 2 - 4
    cv2.line(canvas, (mid, top + 2), (mid, top + 18), GREY, 1)
    for value, colour, y in ((r.get(ch.USER_ANGLE), GREEN, top + 4),
                             (r.get(ch.PILOT_ANGLE), BLUE, top + 10),
                             (r.get(ch.USER_THROTTLE), WHITE, top + 16)):
        if isinstance(value, (int, float)) and math.isfinite(value):
            x = mid + int(max(-1.0, min(1.0, value)) * half)
            cv2.rectangle(canvas, (min(mid, x), y), (max(mid, x), y + 3), colour, -1)
    parts = [f"step {r.get(ch.EPISODE_STEP, r.get('_index', ''))}"]
    if ch.SPEED in r:
        parts.append(f"{_num(r[ch.SPEED]):.2f} m/s")
    if ch.PILOT_SPEED in r:
        parts.append(f"set {_num(r[ch.PILOT_SPEED]):.2f}")
    if ch.REWARD in r:
        parts.append(f"return {total:.0f}")
    if ch.USER_MODE in r:
        parts.append(str(r[ch.USER_MODE]))
    if last and meta.get("end_reason"):
        parts.append(f"end: {meta['end_reason']}")
    cv2.putText(canvas, "  ".join(parts), (4, top + 36), cv2.FONT_HERSHEY_SIMPLEX,
                0.4 if w < 400 else 0.5, WHITE, 1, cv2.LINE_AA)
