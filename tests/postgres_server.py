"""A real PostgreSQL server for tests: Debian's binaries, a fresh cluster in a temporary folder,
listening only on a unix socket there.

initdb refuses to run as root, so as root (CI, this machine) the cluster belongs to `nobody` and
the server runs as that user through runuser; otherwise it runs as the current user.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

WAIT_S = 30.0
"""Deadline for the server to accept connections (a broken start fails instead of hanging)."""

USER = "labd"
"""The cluster's superuser, and the role the tests connect as (trust auth on the socket)."""


def postgres_bin() -> Path | None:
    """The newest installed PostgreSQL's bin folder, or None (the Makefile installs one)."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"),
                   key=lambda p: int(Path(p).parts[-3]))
    return Path(found[-1]).parent if found else None


class PostgresServer:
    """initdb + postgres on a unix socket in its own folder; `url` is an SQLAlchemy URL."""

    def __init__(self) -> None:
        bin_dir = postgres_bin()
        assert bin_dir is not None, "PostgreSQL is not installed"
        self.bin = bin_dir
        self.folder = Path(tempfile.mkdtemp(prefix="labd-pg-"))
        self.data = self.folder / "data"
        self.port = 5432
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            shutil.chown(self.folder, "nobody")
            self.as_user = ["runuser", "-u", "nobody", "--"]
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"postgresql+psycopg2://{USER}@/postgres?host={self.folder}&port={self.port}"

    def _run(self, *command: str) -> None:
        result = subprocess.run([*self.as_user, *command], capture_output=True, check=False)
        assert result.returncode == 0, result.stderr.decode(errors="replace")

    def start(self) -> None:
        self._run(str(self.bin / "initdb"), "-D", str(self.data), "-U", USER, "--auth=trust",
                  "--no-sync", "-E", "UTF8")
        log = (self.folder / "postgres.log").open("ab")
        # Owned by nobody when run by root: the log is opened here and handed over.
        self.process = subprocess.Popen(
            [*self.as_user, str(self.bin / "postgres"), "-D", str(self.data),
             "-k", str(self.folder), "-c", "listen_addresses=", "-p", str(self.port),
             "-c", "fsync=off"], stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            assert self.process.poll() is None, f"postgres exited: {self.log()}"
            ready = subprocess.run([str(self.bin / "pg_isready"), "-h", str(self.folder),
                                    "-p", str(self.port)], capture_output=True, check=False)
            if ready.returncode == 0:
                return
            time.sleep(0.1)
        raise AssertionError(f"postgres did not start: {self.log()}")

    def log(self) -> str:
        path = self.folder / "postgres.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()  # SIGTERM: postgres's "smart" shutdown
            try:
                self.process.wait(timeout=WAIT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        shutil.rmtree(self.folder, ignore_errors=True)
