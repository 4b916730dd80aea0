"""CURVE for the API: key files, the client allow-lists, the ZAP handler and per-request roles.

CURVE encrypts every connection and proves that each client holds the secret half of a public key.
Which public keys may connect is the ZAP handler's decision: here, the keys in two allow-list
directories of `*.key` files (the public certificates `labd keys generate` writes). Keys in
`control_keys_dir` may call every method; keys in `readonly_keys_dir` only `READ_ONLY_METHODS`,
which change nothing. The handler names each connection's user by its public key (the ZAP
User-Id, z85), ZeroMQ attaches that name to every message, and the server looks the key up again
for each request: a key file removed from its directory stops working at that client's next
request, even on a connection that is already open, and a key moved between the directories
changes role the same way.
"""

from __future__ import annotations

import contextlib
import os
import stat
import time
from collections.abc import Iterator
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import structlog
import zmq
import zmq.asyncio
import zmq.auth
from pydantic import BaseModel, ConfigDict, field_validator
from zmq.auth.asyncio import AsyncioAuthenticator

log = structlog.get_logger("labd.api.curve")

ZAP_DOMAIN = "labd"

REFUSAL_LOG_INTERVAL_S = 60.0
"""A refused client reconnects every 100 ms by default; its key is logged once a minute."""

READ_ONLY_METHODS = frozenset({
    "status", "queue.list", "queue.get", "history.list", "recipe.validate", "plan.preview",
    "results.list", "results.summary",
})
"""What a read-only key may call: nothing here queues, moves, pauses or removes anything. A method
missing from this list is refused to read-only keys, so a new method is closed until listed."""


class Role(StrEnum):
    READ_ONLY = "read-only"
    CONTROL = "control"


def may_call(role: Role | None, method: str) -> bool:
    """Whether a client with `role` (None: a key no longer on either list) may call `method`."""
    return role is Role.CONTROL or (role is Role.READ_ONLY and method in READ_ONLY_METHODS)


class CurveConfig(BaseModel):
    """The server side (`api.curve`): its key pair and the two allow-list directories.

    `secret_key`: the server's `.key_secret` file (holds both halves; not world-readable);
    `control_keys_dir`: public keys allowed every method; `readonly_keys_dir`: public keys allowed
    only the read-only methods (status, lists, validation, previews)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    secret_key: Path
    control_keys_dir: Path
    readonly_keys_dir: Path | None = None


class CurveClientConfig(BaseModel):
    """The client side (`api.curve_client`): `server_key`, the server's public `.key` file;
    `secret_key`, this client's `.key_secret` file. A leading `~` is the user's home."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    server_key: Path
    secret_key: Path

    @field_validator("server_key", "secret_key")
    @classmethod
    def _home(cls, path: Path) -> Path:
        return path.expanduser()


@dataclass(frozen=True)
class KeyPair:
    """A CURVE key pair, both halves z85-encoded (40 characters each)."""

    public: bytes
    secret: bytes


def load_public_key(path: Path) -> bytes:
    """The z85 public key in a certificate file (either kind)."""
    try:
        public, _ = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read a CURVE public key from {path}: {exc}") from None
    return public


def load_key_pair(path: Path) -> KeyPair:
    """The key pair in a `.key_secret` file; refuses a file that anyone on the machine can read."""
    try:
        mode = path.stat().st_mode
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read a CURVE key pair from {path}: {exc}") from None
    if secret is None:
        raise ValueError(f"{path} holds only a public key; give the .key_secret file")
    if mode & stat.S_IROTH:
        raise ValueError(f"{path} is readable by every user; a secret key must not be "
                         f"(chmod o-r {path})")
    return KeyPair(public=public, secret=secret)


@contextlib.contextmanager
def _private_umask() -> Iterator[None]:
    previous = os.umask(0o077)
    try:
        yield
    finally:
        os.umask(previous)


def generate_key_pair(directory: Path, name: str) -> tuple[Path, Path]:
    """Write `NAME.key` (public) and `NAME.key_secret` (owner-only) into `directory`.

    Refuses to overwrite: a replaced server or client key locks out whoever holds the old one."""
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"key name {name!r} must be a plain file name")
    public_path, secret_path = directory / f"{name}.key", directory / f"{name}.key_secret"
    for path in (public_path, secret_path):
        if path.exists():
            raise ValueError(f"{path} exists already; remove it first or pick another name")
    directory.mkdir(parents=True, exist_ok=True)
    # pyzmq writes with the process umask; the secret file must never exist world-readable.
    with _private_umask():
        public, secret = zmq.auth.create_certificates(directory, name)
    os.chmod(public, 0o644)
    return Path(public), Path(secret)


class KeyRing:
    """The two allow-lists, read again whenever a directory's list of key files changes."""

    def __init__(self, control_dir: Path, readonly_dir: Path | None) -> None:
        self._dirs = {Role.CONTROL: control_dir}
        if readonly_dir is not None:
            self._dirs[Role.READ_ONLY] = readonly_dir
        for role, directory in self._dirs.items():
            if not directory.is_dir():
                raise ValueError(f"the {role} key directory {directory} does not exist")
        self._signature: tuple[tuple[str, int, int], ...] = ()
        self._roles: dict[bytes, Role] = {}
        self._refusals_logged: dict[bytes, float] = {}
        self.refresh()

    def _listing(self) -> tuple[tuple[str, int, int], ...]:
        # Name, mtime and size of every key file: a copy, a removal or an edit all change it.
        entries = []
        for directory in self._dirs.values():
            with contextlib.suppress(OSError), os.scandir(directory) as scan:
                for entry in scan:
                    if entry.name.endswith(".key"):
                        info = entry.stat()
                        entries.append((entry.path, info.st_mtime_ns, info.st_size))
        return tuple(sorted(entries))

    def refresh(self) -> None:
        listing = self._listing()
        if listing == self._signature:
            return
        roles: dict[bytes, Role] = {}
        # Read-only first, so a key in both directories gets the wider role.
        for role in (Role.READ_ONLY, Role.CONTROL):
            if (directory := self._dirs.get(role)) is None:
                continue
            for path in sorted(directory.glob("*.key")):
                try:
                    roles[load_public_key(path)] = role
                except ValueError as exc:
                    log.warning("api.key_unreadable", path=str(path), error=str(exc))
        self._signature, self._roles = listing, roles
        log.info("api.keys_loaded", control=sum(r is Role.CONTROL for r in roles.values()),
                 read_only=sum(r is Role.READ_ONLY for r in roles.values()))

    def role_of(self, public_key: bytes) -> Role | None:
        """The role of a z85 public key now, or None if it is on neither list."""
        self.refresh()
        return self._roles.get(public_key)

    def callback(self, domain: str, key: bytes) -> bool:
        """pyzmq's credentials-provider hook: called once per connection with the z85 key."""
        role = self.role_of(key)
        if role is None:
            self._log_refusal(key)
        else:
            log.info("api.key_accepted", client_key=key.decode(), role=str(role))
        return role is not None

    def _log_refusal(self, key: bytes) -> None:
        now = time.monotonic()
        if now - self._refusals_logged.get(key, -REFUSAL_LOG_INTERVAL_S) < REFUSAL_LOG_INTERVAL_S:
            return
        if len(self._refusals_logged) >= 1024:  # many keys: someone is trying; bound the memory
            self._refusals_logged.clear()
        self._refusals_logged[key] = now
        log.warning("api.key_refused", client_key=key.decode())


class CurveGuard:
    """The server's CURVE set-up: secures sockets, runs the ZAP handler, tells each request's role.

    Start it (on the running event loop) before binding, so that no connection is ever accepted
    without the handler's say; `ZAP_ENFORCE_DOMAIN` refuses connections if it is not running."""

    def __init__(self, context: zmq.asyncio.Context, config: CurveConfig) -> None:
        self.keys = load_key_pair(config.secret_key)
        self.ring = KeyRing(config.control_keys_dir, config.readonly_keys_dir)
        self._authenticator = AsyncioAuthenticator(context)
        self._authenticator.configure_curve_callback(ZAP_DOMAIN, self.ring)

    def start(self) -> None:
        self._authenticator.start()

    def stop(self) -> None:
        self._authenticator.stop()

    def secure(self, socket: zmq.Socket) -> None:
        """Make `socket` a CURVE server under this guard (before it binds)."""
        socket.curve_secretkey = self.keys.secret
        socket.curve_publickey = self.keys.public
        socket.curve_server = True
        socket.zap_domain = ZAP_DOMAIN.encode()
        socket.setsockopt(zmq.ZAP_ENFORCE_DOMAIN, 1)

    def role_of(self, frame: zmq.Frame) -> Role | None:
        """The role of the client that sent `frame` (received with `copy=False`)."""
        user_id = frame.get("User-Id")
        return self.ring.role_of(user_id.encode()) if user_id else None


@dataclass(frozen=True)
class ClientKeys:
    """What a CURVE client needs: the server's public key and its own key pair (z85)."""

    server_public: bytes
    pair: KeyPair

    def secure(self, socket: zmq.Socket) -> None:
        """Make `socket` a CURVE client of that server (before it connects)."""
        socket.curve_serverkey = self.server_public
        socket.curve_publickey = self.pair.public
        socket.curve_secretkey = self.pair.secret


def load_client_keys(config: CurveClientConfig | None) -> ClientKeys | None:
    """The client keys `config` names, or None for a plaintext client."""
    if config is None:
        return None
    return ClientKeys(server_public=load_public_key(config.server_key),
                      pair=load_key_pair(config.secret_key))
