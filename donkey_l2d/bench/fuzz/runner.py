"""Running the properties: one hypothesis run of a decoder (the tests' bounded, derandomized
runs and the bench's), and ``bench fuzz``'s rounds over every decoder until the time is up,
each failing example written to a file and reported.

Hypothesis is a test dependency, not a runtime one: only :func:`hypothesis_api` imports it.
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import time
import traceback
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from .properties import DECODERS
from .strategies import Strategies
from .valid import corpus

#: examples per hypothesis run of the bench: small, so the time limit is kept within seconds
CHUNK = 100


def hypothesis_api() -> ModuleType:
    """The hypothesis package, or a one-line error saying how to get it."""
    try:
        import hypothesis
        import hypothesis.strategies  # noqa: F401
    except ImportError:
        raise RuntimeError("bench fuzz needs hypothesis: pip install hypothesis (or the test "
                           "extra: pip install -e '.[test]')") from None
    return hypothesis


@dataclass
class Probe:
    """Counts the examples a run tried and keeps the last one that failed: hypothesis replays
    the shrunk example last, so that is the falsifying one."""

    examples: int = 0
    failing: Any = None


def run_decoder(name: str, max_examples: int, derandomize: bool = False,
                probe: Probe | None = None, quiet: bool = False) -> None:
    """One hypothesis run of a decoder's property; raises its (shrunk) failure. ``quiet``:
    hypothesis prints nothing (the bench reports the failure itself, maybe as JSON)."""
    hypothesis = hypothesis_api()
    decoder = DECODERS[name]
    probe = probe if probe is not None else Probe()

    def prop(data: bytes | dict[str, bytes]) -> None:
        probe.examples += 1
        try:
            decoder.check(data)
        except BaseException:
            probe.failing = data
            raise

    settings = hypothesis.settings(max_examples=max_examples, deadline=None, database=None,
                                   derandomize=derandomize, report_multiple_bugs=False,
                                   verbosity=hypothesis.Verbosity.quiet if quiet else
                                   hypothesis.Verbosity.normal,
                                   suppress_health_check=list(hypothesis.HealthCheck))
    strategy = decoder.strategy(Strategies(hypothesis.strategies, corpus()))
    with warnings.catch_warnings():  # a tub's files make a long repr, and that is fine
        warnings.filterwarnings("ignore", "Generating overly large repr")
        settings(hypothesis.given(strategy)(prop))()


def bench_fuzz(minutes: float, out: str | Path | None = None, only: list[str] | None = None
               ) -> dict:
    """Every decoder (or ``only`` these) in turn, CHUNK examples a run, in rounds until
    ``minutes`` are up (each gets one round at least: the last may overrun by seconds); a
    decoder that fails is reported once, its example written to ``out``, and dropped."""
    hypothesis_api()
    names = only or list(DECODERS)
    unknown = sorted(set(names) - set(DECODERS))
    if unknown:
        raise ValueError(f"unknown decoder {unknown[0]!r}: choose from {', '.join(DECODERS)}")
    if not minutes > 0:
        raise ValueError(f"--minutes must be > 0, got {minutes}")
    out = Path(out or f"runs/fuzz-{time.strftime('%Y%m%d-%H%M%S')}")
    stats: dict[str, dict[str, Any]] = {n: {"examples": 0, "failure": None} for n in names}
    t0 = time.monotonic()
    deadline = t0 + minutes * 60
    live = list(names)
    with _quiet_logs():
        while live and time.monotonic() < deadline:
            for name in list(live):
                probe = Probe()
                try:
                    run_decoder(name, CHUNK, probe=probe, quiet=True)
                except Exception as e:  # the finding: any exception, a Finding or the decoder's
                    stats[name]["failure"] = _write_failure(out, name, probe.failing, e)
                    live.remove(name)
                stats[name]["examples"] += probe.examples
    failures = sum(s["failure"] is not None for s in stats.values())
    return {"bench": "fuzz", "minutes": minutes, "wall_s": round(time.monotonic() - t0, 1),
            "examples": sum(s["examples"] for s in stats.values()), "failures": failures,
            "decoders": stats, "out": str(out) if failures else None}


@contextlib.contextmanager
def _quiet_logs() -> Iterator[None]:
    """donkeycar's tub reader logs an ERROR line for each broken record, and the fuzzer feeds
    it broken records by the thousand (a level set on its logger does not hold: every
    import_donkeycar resets it): logging is off up to ERROR for the run."""
    previous = logging.root.manager.disable
    logging.disable(logging.ERROR)
    try:
        yield
    finally:
        logging.disable(previous)


def _write_failure(out: Path, name: str, example: Any, error: BaseException) -> dict:
    """``<out>/<decoder>.json`` (error, traceback, the example in base64) and, for a bytes
    example, ``<out>/<decoder>.bin`` to feed the decoder as is."""
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(example, bytes):
        (out / f"{name}.bin").write_bytes(example)
        encoded: Any = base64.b64encode(example).decode()
    else:  # a tub's files
        encoded = {k: base64.b64encode(v).decode() for k, v in (example or {}).items()}
    summary = {"decoder": name, "error": f"{type(error).__name__}: {error}"[:500],
               "example_file": str(out / f"{name}.json")}
    (out / f"{name}.json").write_text(json.dumps(
        {**summary, "traceback": "".join(traceback.format_exception(error))[-5000:],
         "example_b64": encoded}, indent=2))
    return summary


def describe(result: dict) -> str:
    """The human-readable report of :func:`bench_fuzz`."""
    lines = []
    for name, s in result["decoders"].items():
        verdict = "ok" if s["failure"] is None else f"FAIL {s['failure']['error']}"
        lines.append(f"{name:>14}: {s['examples']:>7} examples  {verdict}")
    lines.append(f"{result['examples']} examples in {result['wall_s']} s, {result['failures']} "
                 "failing decoder(s)" + (f"; examples in {result['out']}" if result["out"] else ""))
    return "\n".join(lines)
