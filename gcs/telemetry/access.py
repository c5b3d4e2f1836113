"""Who may join the zenoh network and what they may do: zenoh's own TLS links (`transport/link/tls`),
user/password authentication (`transport/auth/usrpwd`) and access control (`access_control`), enforced by
`quadstation router`. The service checks nothing that zenoh can enforce.

    quadstation router --listen tls/0.0.0.0:7447 --tls-cert router.pem --tls-key router.key \
        --credentials users.txt --read-only monitor --read-only viewer
    QUADSTATION_ZENOH_TLS_CA=ca.pem QUADSTATION_ZENOH_USER=operator QUADSTATION_ZENOH_PASSWORD_FILE=op.pw \
        quadstation up --zenoh-connect tls/router.example:7447

TLS: the router proves who it is with a certificate (`--tls-cert`, `--tls-key`: PEM files) on its `tls/`
endpoints and everything on those links is encrypted; a joining session trusts the authority in
QUADSTATION_ZENOH_TLS_CA (a PEM file; without it, the system's roots) and checks the router's name against the
certificate. Without TLS, usrpwd still keeps the password off the wire (zenoh answers a challenge), but the
telemetry and the commands cross the network in the clear.

The credentials file is zenoh's dictionary: one `user:password` per line (or `user:<sha256 of the password>`).
Without credentials a session cannot join such a router. A read-only identity may subscribe to everything and
query telemetry, but may not query, serve or answer `quad/*/cmd/**` (it cannot arm a vehicle, nor pose as its
service) and may not put or delete anything under `quad/**` (it cannot forge telemetry). Every other identity in
the file is an operator. A session names its identity with `Credentials` (or, for every command at once, the
environment variables QUADSTATION_ZENOH_USER and QUADSTATION_ZENOH_PASSWORD_FILE: the password is read from a file,
never from the command line).
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

ENV_USER = "QUADSTATION_ZENOH_USER"
ENV_PASSWORD_FILE = "QUADSTATION_ZENOH_PASSWORD_FILE"
ENV_TLS_CA = "QUADSTATION_ZENOH_TLS_CA"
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


def _pem(path: str | Path, marker: str, what: str) -> Path:
    """``path`` resolved, after checking that it is a readable PEM file holding ``marker``; AccessError if not."""
    p = Path(path)
    try:
        text = p.read_text(errors="replace")
    except OSError as exc:
        raise AccessError(f"cannot read the {what} {p}: {exc.strerror}") from None
    if "-----BEGIN " not in text or f"{marker}-----" not in text:     # PRIVATE KEY: PKCS#8, EC or RSA
        raise AccessError(f"{p} is not a PEM {what} (no '-----BEGIN ...{marker}-----' line)")
    return p.resolve()


def is_loopback_host(host: str) -> bool:
    """Whether a host name or address is this machine only (localhost, 127.0.0.0/8, ::1); False for any other
    name, which may resolve anywhere."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def beyond_loopback(endpoint: str) -> bool:
    """Whether a zenoh endpoint (tcp/HOST:PORT, udp/..., tls/...) is reachable from other machines."""
    _, _, rest = endpoint.partition("/")
    return not is_loopback_host(rest.split("#")[0].rsplit(":", 1)[0].strip("[]"))


def tls_ca_from_env(env=os.environ) -> Path | None:
    """The certificate authority of QUADSTATION_ZENOH_TLS_CA that a joining session trusts, or None."""
    path = env.get(ENV_TLS_CA)
    return _pem(path, "CERTIFICATE", f"TLS authority ({ENV_TLS_CA})") if path else None


def client_tls(ca: str | Path) -> dict:
    """transport/link/tls of a session that joins a tls/ endpoint and trusts the authority in ``ca``."""
    return {"root_ca_certificate": str(_pem(ca, "CERTIFICATE", "TLS authority")), "verify_name_on_connect": True}


@dataclass(frozen=True)
class RouterTls:
    """The certificate and key a router serves its tls/ endpoints with (`--tls-cert`, `--tls-key`)."""

    certificate: Path
    private_key: Path

    def __post_init__(self):
        object.__setattr__(self, "certificate", _pem(self.certificate, "CERTIFICATE", "TLS certificate"))
        object.__setattr__(self, "private_key", _pem(self.private_key, "PRIVATE KEY", "TLS private key"))

    def apply(self, cfg) -> None:
        cfg.insert_json5("transport/link/tls", json.dumps({
            "listen_certificate": str(self.certificate), "listen_private_key": str(self.private_key)}))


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
