"""Every decoder of the wire fuzzed with the properties of ``donkey-l2d bench fuzz``
(donkey_l2d/bench/fuzz/), bounded and derandomized here so that a run repeats; then what the
fuzzer found, each as a plain regression test, and the bench's own behaviour."""

import base64
import json
import struct
import subprocess
import sys
import tarfile

import pytest

from donkey_l2d import cli
from donkey_l2d.bench import fuzz
from donkey_l2d.protocol.episode_archive import read_episode_header, unpack_episode
from donkey_l2d.protocol.framing import EPISODE_MAGIC, WEIGHTS_MAGIC, ProtocolError
from donkey_l2d.protocol.messages import Ack
from donkey_l2d.protocol.weights import read_weights_header, unpack_weights

#: every decoder but the trainer's tub reader (tubs.load_episode, donkeycar's Tub): see below
PROTOCOL_DECODERS = [name for name in fuzz.DECODERS if name != "records"]


@pytest.mark.parametrize("name", PROTOCOL_DECODERS)
def test_a_decoder_raises_nothing_but_protocol_error(name):
    fuzz.run_decoder(name, max_examples=200, derandomize=True)


def test_the_trainer_tub_reader_raises_only_value_errors():
    fuzz.run_decoder("records", max_examples=200, derandomize=True)


# --- findings -----------------------------------------------------------------------------------
def _frame(magic, header: bytes, payload: bytes = b"") -> bytes:
    return struct.pack(">4sI", magic, len(header)) + header + payload


@pytest.mark.parametrize("decode, magic", [(read_episode_header, EPISODE_MAGIC),
                                           (read_weights_header, WEIGHTS_MAGIC),
                                           (unpack_weights, WEIGHTS_MAGIC)])
def test_an_integer_past_pythons_digit_limit_is_not_json(decode, magic):
    """json.loads raises a bare ValueError for an integer of over 4300 digits: it used to
    escape the decoders and kill the trainer's worker (an episode) or the car's network thread
    (weights), from a 5 KB header."""
    with pytest.raises(ProtocolError) as e:
        decode(_frame(magic, b'{"protocol": 1, "kind": "x", "steps": ' + b"9" * 5000 + b"}"))
    assert e.value.reason == "header is not JSON"


def _tub_message(**files) -> bytes:
    """The corpus episode with some of its tub's files replaced, behind a correct sha256."""
    c = fuzz.corpus()
    tub = {**c.tub_files, **files}
    return fuzz.sealed(c.episode, fuzz.tar_bytes(fuzz.tub_members(c.tub_name, tub)))


def test_a_long_name_member_of_2_63_bytes_is_not_a_valid_tar(tmp_path):
    """tarfile reads a GNU long-name member's data with read(size): a size of 2**63 (base-256
    in the header) raised OverflowError out of unpack_episode, past the trainer's handler."""
    c = fuzz.corpus()
    member = fuzz.Member(f"{c.tub_name}/x", tarfile.GNUTYPE_LONGNAME, b"name", size=2**63)
    with pytest.raises(ProtocolError) as e:
        unpack_episode(fuzz.sealed(c.episode, fuzz.tar_bytes([member], tarfile.GNU_FORMAT)),
                       tmp_path)
    assert e.value.reason == "payload is not a valid tar" and list(tmp_path.iterdir()) == []


#: run in a child process, as the trainer and the car run: with donkeycar imported
_DEEP_JSON = r"""
import json, sys, tempfile
from pathlib import Path
from donkey_l2d._donkeycar import import_donkeycar
import_donkeycar()
assert sys.getrecursionlimit() >= 100_000, sys.getrecursionlimit()
from donkey_l2d.protocol.episode_archive import read_episode_header, unpack_episode
from donkey_l2d.protocol.framing import EPISODE_MAGIC, ProtocolError
from donkey_l2d.tubs import episode_id_of, policy_version_of
from donkey_l2d.bench import fuzz

c, deep, reasons = fuzz.corpus(), b"[" * 200_000, []
def refused(fn, *args):
    try:
        fn(*args)
    except ProtocolError as e:
        reasons.append(e.reason)
for name in ("manifest.json", "catalog_0.catalog", "catalog_0.catalog_manifest"):
    files = {**c.tub_files, name: deep}
    msg = fuzz.sealed(c.episode, fuzz.tar_bytes(fuzz.tub_members(c.tub_name, files)))
    refused(unpack_episode, msg, tempfile.mkdtemp())
for name, reader in (("manifest.json", episode_id_of), ("catalog_0.catalog",
                                                        policy_version_of)):
    tub = Path(tempfile.mkdtemp())
    for path, data in {**c.tub_files, name: deep}.items():
        (tub / path).parent.mkdir(parents=True, exist_ok=True)
        (tub / path).write_bytes(data)
    refused(reader, tub)
refused(read_episode_header, fuzz.join_frame(EPISODE_MAGIC, b"[" * 65_000, b""))
print(json.dumps(reasons))
"""


def test_json_nested_past_the_c_stack_is_refused_not_a_crash():
    """donkeycar raises the recursion limit to 100000 at import, more than the C stack holds:
    200000 nested arrays in a tub's manifest segfaulted the trainer inside unpack_episode; in
    a catalog or its .catalog_manifest the tub was stored and donkeycar's reader segfaulted it
    (on every restart: the car re-sends an episode never acked). Every JSON the protocol or
    donkeycar's reader parses has its nesting counted first."""
    child = subprocess.run([sys.executable, "-c", _DEEP_JSON], capture_output=True, text=True,
                           timeout=120)
    assert child.returncode == 0, (child.returncode, child.stderr[-2000:])
    reasons = json.loads(child.stdout.splitlines()[-1])
    assert len(reasons) == 6, reasons
    assert reasons[4].startswith("no policy version in the first record of")  # its own reason
    assert all("nests deeper than 32 levels" in r for r in reasons[:4] + reasons[5:]), reasons


def test_brackets_in_strings_do_not_count_but_an_open_quote_ends_with_its_line(tmp_path):
    """donkeycar skips a catalog line it cannot parse and reads the next: a quote left open on
    one line must not hide the next line's nesting."""
    reason = "[" * 40 + " bad frame"  # an Ack's reason may quote a refused value
    assert Ack.decode(Ack("", "rejected", reason).encode()).reason == reason
    lines = fuzz.corpus().tub_files["catalog_0.catalog"].splitlines()
    catalog = b'{"x": "\n' + b"[" * 40 + b"\n" + lines[1] + b"\n"
    dest = tmp_path / "episodes"
    dest.mkdir()
    with pytest.raises(ProtocolError, match="catalog_0.catalog' nests deeper than 32"):
        unpack_episode(_tub_message(**{"catalog_0.catalog": catalog}), dest)
    assert list(dest.iterdir()) == []


# --- the bench ----------------------------------------------------------------------------------
def test_bench_fuzz_reports_examples_per_decoder(tmp_path, capsys):
    out = tmp_path / "failures"
    argv = ["bench", "fuzz", "--minutes", "0.005", "--only", "ack,status", "--out", str(out),
            "--json"]
    assert cli.main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["decoders"]) == {"ack", "status"} and result["failures"] == 0
    assert all(d["examples"] >= fuzz.CHUNK and d["failure"] is None
               for d in result["decoders"].values())
    assert not out.exists()


def test_bench_fuzz_writes_the_falsifying_example_and_exits_1(tmp_path, monkeypatch, capsys):
    """Three inputs, two failing: whichever hypothesis draws first, it shrinks to the shorter
    (sampled_from shrinks towards the first), so neither its seed nor the load decides what
    is written. The ack strategy's shrink can stop at a long local minimum (a deep JSON)."""
    def fragile(data: bytes) -> None:
        if len(data) > 3:
            raise KeyError("long input")

    inputs = [b"ok", b"long", b"a longer input"]
    monkeypatch.setitem(fuzz.DECODERS, "ack", fuzz.Decoder(
        "ack", "test", lambda s: s.st.sampled_from(inputs), fragile))
    out = tmp_path / "failures"
    assert cli.main(["bench", "fuzz", "--minutes", "0.005", "--only", "ack", "--out", str(out),
                     "--json"]) == 1
    failure = json.loads(capsys.readouterr().out)["decoders"]["ack"]["failure"]
    assert failure["error"] == "KeyError: 'long input'"
    example = (out / "ack.bin").read_bytes()
    assert example == b"long"  # the shrunk example, not the first that failed
    saved = json.loads((out / "ack.json").read_text())
    assert base64.b64decode(saved["example_b64"]) == example and "KeyError" in saved["traceback"]


def test_bench_fuzz_without_hypothesis_says_how_to_get_it(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "hypothesis", None)  # import hypothesis -> ImportError
    assert cli.main(["bench", "fuzz", "--minutes", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install hypothesis" in err
