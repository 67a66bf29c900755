"""``donkey-l2d broker-config``: a mosquitto setup in which a login reaches only its own car.

Without ACLs any valid login may publish another car's weights, inject episodes into its
replay, or forge the ``stored`` acks that make it stop resending an episode the trainer never
got. The files written here give mosquitto 2 logins with random passwords and a pattern ACL:
a car, whose MQTT user name must be its car id (``%u`` in the ACL), writes only its episodes
and status and reads only its acks and weights (what ``parts/link.py`` publishes and
subscribes to); the trainer's user reads and writes ``l2d/#``. The embedded broker applies
the same rule (``allowed``) when it is given users.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import os
import pwd
import secrets
from pathlib import Path

from .broker_users import check_user_name
from .protocol.topics import CAR_READS, CAR_WRITES, TOPIC_ROOT

#: mosquitto_passwd's own default; the passwords written here are random (192 bits), so the
#: iteration count is not what keeps them from being guessed
HASH_ITERATIONS = 101
CONF, PASSWD, ACL = "mosquitto.conf", "passwd", "acl"


def allowed(user: str | None, topic: str, write: bool, trainer_user: str) -> bool:
    """May ``user`` publish to (``write``) or subscribe to / receive ``topic`` (a topic or a
    subscription filter)? The trainer: anything under ``l2d/``; a car: its own topics only,
    so a wildcard filter such as ``l2d/+/weights`` is refused to a car."""
    if not user:
        return False
    if user == trainer_user:
        return topic.split("/")[0] == TOPIC_ROOT
    levels = CAR_WRITES if write else CAR_READS
    return topic in {f"{TOPIC_ROOT}/{user}/{level}" for level in levels}


def mosquitto_password_hash(password: str, salt: bytes | None = None,
                            iterations: int = HASH_ITERATIONS) -> str:
    """mosquitto 2's password-file hash, ``$7$<iterations>$<salt b64>$<hash b64>`` (PBKDF2 with
    SHA-512, a 12-byte salt), so no mosquitto_passwd is needed where the files are made."""
    salt = secrets.token_bytes(12) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations)
    b64 = base64.b64encode
    return f"$7${iterations}${b64(salt).decode()}${b64(digest).decode()}"


def acl_text(trainer_user: str) -> str:
    root = TOPIC_ROOT
    lines = ["# a car's MQTT user name is its car id (L2D_BROKER_USERNAME = L2D_CAR_ID)"]
    lines += [f"pattern write {root}/%u/{level}" for level in CAR_WRITES]
    lines += [f"pattern read {root}/%u/{level}" for level in CAR_READS]
    lines += ["", "# the trainer serves every car", f"user {trainer_user}",
              f"topic readwrite {root}/#"]
    return "\n".join(lines) + "\n"


def conf_text(out: Path, port: int, bind: str | None) -> str:
    # as root, mosquitto would switch to user "mosquitto", who cannot read these 0600 files
    owner = pwd.getpwuid(os.getuid()).pw_name
    listener = f"listener {port} {bind}" if bind else f"listener {port}"
    return "\n".join([
        "# written by donkey-l2d broker-config; run: mosquitto -c " + str(out / CONF),
        f"user {owner}", listener, "allow_anonymous false",
        f"password_file {out / PASSWD}", f"acl_file {out / ACL}",
        "persistence true", f"persistence_location {out}/", ""])


def parse_cars(text: str) -> list[str]:
    cars = [c.strip() for c in text.split(",") if c.strip()]
    if not cars:
        raise ValueError("--cars: give the car ids, e.g. --cars car1,car2")
    return cars


def _check_users(cars: list[str], trainer_user: str) -> None:
    """Each error names the option to fix; the name rule itself is ``broker_users``'s."""
    for car in cars:
        check_user_name(car, "--cars: invalid car id")
    check_user_name(trainer_user, "--trainer-user")
    if len(set(cars)) != len(cars) or trainer_user in cars:
        raise ValueError(f"--cars {','.join(cars)} and --trainer-user {trainer_user}: "
                         "name each user once")


def write_broker_config(out: str | Path, cars: list[str], trainer_user: str = "trainer",
                        port: int = 1883, bind: str | None = None,
                        force: bool = False) -> dict[str, Path]:
    """Write the broker files and one ``<user>.password`` per user into ``out``; return
    {user: password file}. Refuses (ValueError) to replace files unless ``force``: new
    passwords lock out every car still holding the old ones."""
    if not 1 <= port <= 65535:
        raise ValueError(f"--port must be 1..65535, got {port}")
    _check_users(cars, trainer_user)
    out = Path(out).expanduser().resolve()
    users = [*cars, trainer_user]
    secret_files = {user: out / f"{user}.password" for user in users}
    names = [out / CONF, out / PASSWD, out / ACL, *secret_files.values()]
    existing = [p.name for p in names if p.exists()]
    if existing and not force:
        raise ValueError(f"{out} already holds {', '.join(existing)}: pass --force to replace "
                         "them (every login gets a new password)")
    out.mkdir(parents=True, exist_ok=True)
    passwords = {user: secrets.token_urlsafe(24) for user in users}
    for user, path in secret_files.items():
        _write_private(path, passwords[user] + "\n")
    _write_private(out / PASSWD, "".join(
        f"{user}:{mosquitto_password_hash(pw)}\n" for user, pw in passwords.items()))
    _write_private(out / ACL, acl_text(trainer_user))
    _write_private(out / CONF, conf_text(out, port, bind))
    return secret_files


def _write_private(path: Path, text: str) -> None:
    """Mode 0600 from the first byte on (and also for a file replaced with --force)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
               ) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "broker-config", allow_abbrev=False,
        help="write a mosquitto config, password file and ACL: each car reaches only its own "
        "topics, the trainer all of l2d/#")
    p.add_argument("--cars", required=True, metavar="IDS",
                   help="comma-separated car ids; each car logs in with its car id as user name")
    p.add_argument("--out", required=True, metavar="DIR", help="the folder to write into")
    p.add_argument("--trainer-user", default="trainer", metavar="NAME",
                   help="the trainer's user name (default: trainer)")
    p.add_argument("--port", type=int, default=1883, help="the listener's port (default 1883)")
    p.add_argument("--bind", default=None, metavar="ADDR",
                   help="the address to listen on (default: every interface, for the cars)")
    p.add_argument("--force", action="store_true",
                   help="replace existing files (new passwords for every user)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    cars = parse_cars(args.cars)
    files = write_broker_config(args.out, cars, args.trainer_user, args.port, args.bind,
                                args.force)
    out = files[args.trainer_user].parent
    url = f"mqtt://<this machine's address>:{args.port}"
    serve = "--all-cars" if len(cars) > 1 else f"--car-id {cars[0]}"
    print(f"broker files in {out} (passwords: <user>.password, mode 0600; keep them private)")
    print(f"run the broker:  mosquitto -c {out / CONF}")
    print(f"run the trainer: donkey-l2d-trainer --agent AGENT --broker {url} {serve} "
          f"--username {args.trainer_user} --password-file {files[args.trainer_user]}")
    for car in cars:
        print(f"car {car}: copy {files[car]} to the car, and in its myconfig.py:")
        print(f'    L2D_CAR_ID = "{car}"\n    L2D_BROKER_URL = "{url}"\n'
              f'    L2D_BROKER_USERNAME = "{car}"  # must be L2D_CAR_ID: the ACL is per car id\n'
              f'    L2D_BROKER_PASSWORD_FILE = "~/{car}.password"')
    return 0
