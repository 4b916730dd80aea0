"""Running the real daemon in simulation from a test: a child process with its state, data and
sockets in a temporary folder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from labd.api.client import Client, Subscriber
from labd.cli.demo import daemon_environment
from plans.campaign import CampaignPolicy, SettleRule
from plans.profiles.cams import cycloidal
from plans.recipe import Recipe

QUICK_POLICY = CampaignPolicy(
    alternate=True, settle=SettleRule(mode="camera", threshold_m=0.001, hold_s=0.2,
                                      timeout_s=15.0))


def quick_recipe(name: str, distance: float = 0.1, duration: float = 0.6,
                 settle_s: float = 0.4) -> Recipe:
    return cycloidal(distance, duration, name=name, settle_s=settle_s)


class Daemon:
    """`python -m labd run` in simulation, logging to `folder/daemon.log`."""

    def __init__(self, folder: Path, **env: str) -> None:
        self.folder = folder
        self.env = {**daemon_environment(folder), "LABD_LOG__LEVEL": "info", **env}
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def endpoint(self) -> str:
        return self.env["LABD_API__ENDPOINT"]

    @property
    def events_endpoint(self) -> str:
        return self.env["LABD_API__EVENTS_ENDPOINT"]

    @property
    def data_dir(self) -> Path:
        return Path(self.env["LABD_PATHS__DATA_DIR"])

    def start(self) -> Client:
        self.folder.mkdir(parents=True, exist_ok=True)
        log = (self.folder / "daemon.log").open("ab")
        self.process = subprocess.Popen([sys.executable, "-m", "labd", "run"], env=self.env,
                                        stdout=log, stderr=subprocess.STDOUT)
        log.close()
        client = Client(self.endpoint, timeout_s=2.0)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            assert self.process.poll() is None, self.log_tail()
            try:
                client.call("status")
                return client
            except TimeoutError:
                continue
        raise AssertionError("the daemon did not answer within 60 s\n" + self.log_tail())

    def signal(self, sig: int) -> None:
        assert self.process is not None
        self.process.send_signal(sig)

    def wait(self, timeout: float = 30.0) -> int:
        assert self.process is not None
        return self.process.wait(timeout)

    def stop(self) -> int:
        if self.process is None or self.process.poll() is not None:
            return self.process.returncode if self.process else 0
        self.signal(signal.SIGTERM)
        try:  # labd.service gives it TimeoutStopSec=60s; on a quiet machine it takes 1-4 s
            return self.wait(60)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGUSR2)  # the daemon logs where each of its tasks is waiting
            time.sleep(1.0)
            self.signal(signal.SIGABRT)  # and faulthandler prints every thread's stack
            try:
                self.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
            raise AssertionError("the daemon did not stop within 60 s of SIGTERM\n"
                                 + self.log_tail(150)) from None

    def log_tail(self, lines: int = 30) -> str:
        path = self.folder / "daemon.log"
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:]) \
            if path.exists() else ""


@contextmanager
def running(folder: Path, **env: str) -> Iterator[tuple[Daemon, Client]]:
    daemon = Daemon(folder, **env)
    client = daemon.start()
    try:
        yield daemon, client
    finally:
        client.close()
        daemon.stop()


def wait_for(predicate: Callable[[], Any], timeout: float, what: str, daemon: Daemon) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}\n" + daemon.log_tail())


def motion_reached(event_body: dict[str, Any], item_id: int, fraction: float) -> bool:
    """Whether a `trial.progress` event says item `item_id` is `fraction` into its motion."""
    return (event_body.get("item_id") == item_id and event_body.get("phase") == "motion"
            and event_body.get("fraction", 0.0) >= fraction)


def wait_for_motion(events: Subscriber, item_id: int, fraction: float, timeout: float,
                    daemon: Daemon) -> None:
    """Wait, on the daemon's PUB events, until item `item_id` is `fraction` into its motion:
    a condition, not a guess of how long that takes on a loaded machine."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        event = events.receive(timeout_s=0.5)
        if event is not None and motion_reached(event.body, item_id, fraction):
            return
    raise AssertionError(f"item {item_id} did not reach {fraction:.0%} of its motion\n"
                         + daemon.log_tail())


def item_states(client: Client, ids: list[int]) -> list[str]:
    return [client.call("queue.get", {"id": i})["item"]["state"] for i in ids]


def sim_env() -> dict[str, str]:
    return dict(os.environ)
