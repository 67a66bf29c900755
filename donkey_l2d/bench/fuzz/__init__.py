"""``donkey-l2d bench fuzz``: every decoder of the wire fed hostile bytes, for minutes.

A decoder that raises anything but :class:`~donkey_l2d.protocol.framing.ProtocolError` kills
the thread that called it (the trainer's worker, the car's network thread) instead of rejecting
one message: one bad message bricks the trainer or the car. The properties here say "only the
protocol's own error, and a rejected episode leaves nothing on disk"; the test suite runs them
bounded and derandomized (tests/test_fuzz.py), this bench runs them at random for as long as
asked, so a failure found by one is a failure of the other.

One module per layer: ``valid`` (the valid messages to mutate), ``frames`` (frames and tars
built by hand), ``strategies`` (hypothesis strategies), ``properties`` (the checks, and the
table of decoders), ``runner`` (hypothesis runs and the bench).
"""

from .frames import Member, TarFormat, join_frame, sealed, split_frame, tar_bytes, tub_members
from .properties import (
    DECODERS,
    Decoder,
    Finding,
    check_episode_frame,
    check_manifest,
    check_records,
    check_tub,
    check_unpack,
    check_weights,
)
from .runner import CHUNK, Probe, bench_fuzz, describe, hypothesis_api, run_decoder
from .strategies import Strategies
from .valid import AGENT, CAR_ID, Corpus, corpus

__all__ = [
    "AGENT", "CAR_ID", "CHUNK", "DECODERS", "Corpus", "Decoder", "Finding", "Member", "Probe",
    "Strategies", "TarFormat", "bench_fuzz", "check_episode_frame", "check_manifest",
    "check_records", "check_tub", "check_unpack", "check_weights", "corpus", "describe",
    "hypothesis_api", "join_frame", "run_decoder", "sealed", "split_frame", "tar_bytes",
    "tub_members",
]
