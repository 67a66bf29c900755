"""Who may log in to the broker: the user-name rule and the users file of ``name:password``
lines, shared by ``donkey-l2d broker-config`` (mosquitto), the embedded broker and
``donkey-l2d-trainer --broker-users``, so that a name one of them accepts the others accept.

A car's MQTT user name is its car id: the per-car ACL (``%u`` in mosquitto's, ``allowed`` in
the embedded broker's) reads it as the car's topic level. The trainer's name is held to the
same characters, which also keeps ``:``, spaces and line breaks out of the password and ACL
files. Nothing here imports paho or a broker, so the car and both broker tools may use it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from .protocol.framing import ProtocolError, show
from .protocol.topics import CAR_ID_RULE, check_car_id


def check_user_name(name: object, what: str = "user name") -> str:
    """Return ``name`` if it may log in; else a ValueError that starts with ``what`` (the
    option or file line the name came from), so the user knows which name to fix."""
    try:
        return check_car_id(name)
    except ProtocolError:
        raise ValueError(f"{what} {show(name)}: use {CAR_ID_RULE}") from None


def check_password(name: str, password: object, where: str = "") -> str:
    """Return ``password`` if a password file can hold it (one line, not empty). The error
    names the user, never the password."""
    if not isinstance(password, str) or not password or "\n" in password:
        raise ValueError(f"{where}user {name!r} needs a non-empty one-line password string")
    return password


def check_users(users: Mapping[str, str], trainer_user: str) -> None:
    """For a broker given ``users`` ({name: password}): refuse, before any file is written,
    the names and passwords that would lock a client out or break the per-car ACL."""
    if not users:
        raise ValueError("users must be None (open broker) or a non-empty {name: password}")
    check_user_name(trainer_user, "trainer user")
    for name, password in users.items():
        check_password(check_user_name(name), password)


def read_users_file(path: str | Path, setting: str) -> dict[str, str]:
    """{name: password} from a file of ``name:password`` lines (blank lines and ``#``
    comments skipped; spaces around either part dropped). A bad line, or a file that cannot
    be read or names nobody, is one ValueError naming ``setting``, the file and the line,
    and never a password."""
    where = f"{setting} {path}"
    try:
        text = Path(path).expanduser().read_text()
    except OSError as e:
        raise ValueError(f"{where}: cannot read it ({e.strerror or type(e).__name__})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not a text file") from None
    users: dict[str, str] = {}
    lines: dict[str, int] = {}
    for n, line in enumerate(text.splitlines(), 1):
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        at = f"{where}:{n}:"
        name, sep, password = (part.strip() for part in entry.partition(":"))
        if not sep or not name or not password:
            raise ValueError(f"{at} expected name:password")
        check_user_name(name, f"{at} user name")
        if name in users:
            raise ValueError(f"{at} user {name} is also on line {lines[name]}: name each user "
                             "once")
        users[name], lines[name] = password, n
    if not users:
        raise ValueError(f"{where}: no name:password line in it")
    return users
