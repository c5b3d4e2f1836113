"""Who may join the zenoh network and what they may do: zenoh's own user/password authentication
(`transport/auth/usrpwd`) and access control (`access_control`), enforced by `quadstation router`. The service
checks nothing that zenoh can enforce.

    quadstation router --credentials users.txt --read-only monitor --read-only viewer
    QUADSTATION_ZENOH_USER=operator QUADSTATION_ZENOH_PASSWORD_FILE=op.pw quadstation up --zenoh-connect tcp/...

The credentials file is zenoh's dictionary: one `user:password` per line (or `user:<sha256 of the password>`).
Without credentials a session cannot join such a router. A read-only identity may subscribe to everything and
query telemetry, but may not query, serve or answer `quad/*/cmd/**` (it cannot arm a vehicle, nor pose as its
service) and may not put or delete anything under `quad/**` (it cannot forge telemetry). Every other identity in
the file is an operator. A session names its identity with `Credentials` (or, for every command at once, the
environment variables QUADSTATION_ZENOH_USER and QUADSTATION_ZENOH_PASSWORD_FILE: the password is read from a file,
never from the command line).
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

ENV_USER = "QUADSTATION_ZENOH_USER"
ENV_PASSWORD_FILE = "QUADSTATION_ZENOH_PASSWORD_FILE"
COMMANDS = "quad/*/cmd/**"
EVERYTHING = "quad/**"


class AccessError(ValueError):
    pass


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str = field(repr=False)

    def __post_init__(self):
        if not self.user or ":" in self.user or not self.password:
            raise AccessError("zenoh credentials need a user (without ':') and a password")

    def config(self) -> dict:
        return {"user": self.user, "password": self.password}


def credentials_from_env(env=os.environ) -> Credentials | None:
    """The identity of QUADSTATION_ZENOH_USER and the password in QUADSTATION_ZENOH_PASSWORD_FILE, or None."""
    user = env.get(ENV_USER)
    if not user:
        return None
    path = env.get(ENV_PASSWORD_FILE)
    if not path:
        raise AccessError(f"{ENV_USER} is set but {ENV_PASSWORD_FILE} (the file with its password) is not")
    try:
        password = Path(path).read_text().strip()
    except OSError as exc:
        raise AccessError(f"cannot read the zenoh password file {path}: {exc.strerror}") from None
    return Credentials(user, password)


def read_users(path: str | Path) -> list[str]:
    """The user names of a zenoh credentials dictionary (`user:password` lines); AccessError if malformed."""
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except OSError as exc:
        raise AccessError(f"cannot read the credentials file {p}: {exc.strerror}") from None
    users = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        user, sep, password = line.strip().partition(":")
        if not (sep and user and password):
            raise AccessError(f"{p}:{n}: a credentials line is user:password")
        users.append(user)
    if not users:
        raise AccessError(f"{p}: no credentials")
    return users


@dataclass(frozen=True)
class RouterAccess:
    """What `quadstation router --credentials FILE --read-only USER ...` enforces (see the module doc)."""

    credentials_file: Path
    read_only: tuple[str, ...] = ()

    def __post_init__(self):
        users = read_users(self.credentials_file)
        unknown = sorted(set(self.read_only) - set(users))
        if unknown:
            raise AccessError(f"--read-only {', '.join(unknown)}: not in {self.credentials_file}")

    def apply(self, cfg) -> None:
        """Put the authentication and the access-control list into a router's zenoh.Config."""
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({
            "user": "quadstation-router", "password": secrets.token_hex(16),   # used only if it joins others
            "dictionary_file": str(Path(self.credentials_file).resolve())}))
        if not self.read_only:
            return
        cfg.insert_json5("access_control", json.dumps({
            "enabled": True,
            "default_permission": "allow",
            "rules": [
                {"id": "no-commands", "permission": "deny", "flows": ["ingress", "egress"],
                 "messages": ["query", "declare_queryable", "reply"], "key_exprs": [COMMANDS]},
                {"id": "no-writes", "permission": "deny", "flows": ["ingress"],
                 "messages": ["put", "delete"], "key_exprs": [EVERYTHING]},
            ],
            "subjects": [{"id": "read-only", "usernames": list(self.read_only)}],
            "policies": [{"rules": ["no-commands", "no-writes"], "subjects": ["read-only"]}],
        }))
