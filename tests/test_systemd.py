"""The service files, checked by systemd's own tools, and the daemon as systemd runs it.

`systemd-analyze verify` parses the unit as systemd would and checks that ExecStart= names an
executable; it reports unknown directives and bad values on stderr (often with exit code 0), so a
clean unit must produce no output at all. The unit is verified with ExecStart= pointed at this
checkout's `labd`, which exists here, instead of /opt/labd. sysusers and tmpfiles are applied to a
scratch root. The daemon itself runs as a real process in simulation with `NOTIFY_SOCKET` bound by
the test, `WATCHDOG_USEC` set, and the API on 0.0.0.0 under CURVE, as the example config has it.
"""

from __future__ import annotations

import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from labd.api import Client, ClientKeys, CurveClientConfig, ErrorCode, RemoteError
from labd.api.client import add_params
from labd.api.curve import generate_key_pair, load_client_keys
from labd.cli import main as labd
from labd.cli.demo import daemon_environment
from labd.config import load_settings
from plans.profiles.cams import cycloidal

REPO = Path(__file__).resolve().parents[1]
SYSTEMD = REPO / "systemd"
LABD = Path(sys.executable).parent / "labd"
INSTALLED_LABD = "/opt/labd/.venv/bin/labd"
WATCHDOG_USEC = 200_000
NOTIFY_WAIT_S = 60.0


def tool(name: str) -> str:
    path = shutil.which(name)
    assert path is not None, f"{name} is missing: `make test` installs systemd's tools"
    return path


def verify(unit_text: str, folder: Path) -> subprocess.CompletedProcess[str]:
    """`systemd-analyze verify` on a unit with this text; only the unit itself is checked."""
    unit = folder / "labd.service"
    unit.write_text(unit_text.replace(INSTALLED_LABD, str(LABD)))
    return subprocess.run([tool("systemd-analyze"), "verify", "--man=no", "--generators=no",
                           "--recursive-errors=no", str(unit)],
                          capture_output=True, text=True, timeout=60)


UNIT = (SYSTEMD / "labd.service").read_text()


def test_the_unit_verifies_cleanly(tmp_path: Path) -> None:
    assert INSTALLED_LABD in UNIT
    result = verify(UNIT, tmp_path)
    assert (result.returncode, result.stderr, result.stdout) == (0, "", "")


@pytest.mark.parametrize(("good", "typo"), [
    ("WatchdogSec=10s", "WatchdogSecs=10s"),
    ("Type=notify", "Type=notifi"),
    ("ProtectSystem=strict", "ProtectSystem=strikt"),
    ("DeviceAllow=char-usb_device rw", "DeviceAllow=char-usb_device rwz"),
    ("RestrictAddressFamilies=AF_UNIX", "RestrictAddressFamilies=AF_UNIKS"),
])
def test_a_typo_in_the_unit_is_reported_at_its_line(tmp_path: Path, good: str,
                                                    typo: str) -> None:
    line = next(n for n, text in enumerate(UNIT.splitlines(), 1) if text.startswith(good))
    result = verify(UNIT.replace(good, typo), tmp_path)
    assert f"labd.service:{line}:" in result.stderr


def test_a_missing_executable_fails_verification(tmp_path: Path) -> None:
    result = verify(UNIT.replace(INSTALLED_LABD, str(tmp_path / "no-such-labd")), tmp_path)
    assert result.returncode != 0 and "no-such-labd" in result.stderr


def test_the_hardening_holds(tmp_path: Path) -> None:
    unit = tmp_path / "labd.service"
    unit.write_text(UNIT.replace(INSTALLED_LABD, str(LABD)))
    result = subprocess.run([tool("systemd-analyze"), "security", "--offline=yes", "--man=no",
                             str(unit)], capture_output=True, text=True, timeout=60)
    level = re.search(r"Overall exposure level for labd\.service: ([0-9.]+)", result.stdout)
    assert level is not None, result.stdout + result.stderr
    # 10 is an unhardened service; this unit scores about 2.2 ("OK"), the camera, the network
    # and SCHED_FIFO being what it keeps. Dropping a hardening line pushes it up.
    assert float(level.group(1)) <= 3.0, result.stdout


def test_sysusers_and_tmpfiles_make_the_user_and_the_key_folders(tmp_path: Path) -> None:
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    subprocess.run([tool("systemd-sysusers"), f"--root={root}", str(SYSTEMD / "labd.sysusers")],
                   check=True, capture_output=True, timeout=60)
    passwd = {line.split(":")[0]: line.split(":") for line in
              (root / "etc" / "passwd").read_text().splitlines()}
    groups = {line.split(":")[0]: line.split(":") for line in
              (root / "etc" / "group").read_text().splitlines()}
    assert passwd["labd"][5] == "/var/lib/labd"
    assert passwd["labd"][6].endswith("nologin")
    assert "labd" in groups["plugdev"][3].split(",")

    subprocess.run([tool("systemd-tmpfiles"), "--create", f"--root={root}",
                    str(SYSTEMD / "labd.tmpfiles")], check=True, capture_output=True, timeout=60)
    keys = (root / "etc" / "labd" / "keys").stat()
    assert stat.S_IMODE(keys.st_mode) == 0o750 and keys.st_uid == 0
    assert keys.st_gid == int(groups["labd"][2])
    for role in ("control", "read-only"):
        folder = (root / "etc" / "labd" / "clients" / role).stat()
        assert stat.S_IMODE(folder.st_mode) == 0o755 and folder.st_uid == 0


def test_the_example_config_is_the_lab_station(capsys: pytest.CaptureFixture[str]) -> None:
    example = SYSTEMD / "labd.toml"
    assert labd(["config", "check", str(example)]) == 0
    assert "valid" in capsys.readouterr().out
    settings = load_settings(example)
    assert not settings.simulated and settings.robot.driver == "krnx"
    assert settings.robot.motion.buffer_depth == 4
    assert settings.camera.driver == "ids"
    assert (settings.camera.roi.width, settings.camera.roi.height) == (1920, 400)
    assert (settings.camera.exposure_s, settings.camera.frame_rate) == (0.002, 180.0)
    assert settings.vision.pixel_size_m == pytest.approx(0.060 / 1920)
    assert settings.vision.sensor_offset[1] == settings.camera.roi.y
    assert settings.paths.state_dir == Path("/var/lib/labd")
    assert settings.api.curve is not None
    assert settings.api.curve.secret_key.parent == Path("/etc/labd/keys")
    assert settings.mqtt.enabled and settings.mqtt.password is None  # secrets: labd.env
    # The allow-lists are the folders the tmpfiles snippet creates.
    tmpfiles = (SYSTEMD / "labd.tmpfiles").read_text()
    assert str(settings.api.curve.control_keys_dir) in tmpfiles
    assert str(settings.api.curve.readonly_keys_dir) in tmpfiles


def test_the_example_client_config_names_its_keys() -> None:
    api = load_settings(SYSTEMD / "labd-client.toml").api
    assert api.curve is None and api.curve_client is not None
    assert api.curve_client.secret_key == Path.home() / ".config/labd/alice.key_secret"
    assert api.endpoint.startswith("tcp://") and ":5555" in api.endpoint


# -- the daemon as systemd runs it ----------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class NotifySocket:
    """The datagram socket systemd listens on for sd_notify messages."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(str(path))

    def receive(self, timeout_s: float) -> dict[str, str] | None:
        """The next message as {KEY: value}, or None if none comes within `timeout_s`."""
        self._socket.settimeout(timeout_s)
        try:
            data = self._socket.recv(4096)
        except (TimeoutError, BlockingIOError):  # BlockingIOError: nothing waiting, timeout 0
            return None
        return dict(line.split("=", 1) for line in data.decode().splitlines())

    def wait_for(self, key: str, timeout_s: float = NOTIFY_WAIT_S) -> dict[str, str]:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            message = self.receive(left)
            if message is not None and key in message:
                return message
        raise AssertionError(f"no {key} within {timeout_s} s")

    def drain(self) -> None:
        while self.receive(0.0) is not None:
            pass

    def close(self) -> None:
        self._socket.close()


def stopped(pid: int) -> bool:
    # /proc/PID/stat's third field is the state; 'T' once SIGSTOP has taken effect.
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return fields[0] == "T"


class Service:
    """`labd run` with the environment systemd gives it, and its API on all interfaces."""

    def __init__(self, folder: Path, **env: str) -> None:
        self.folder = folder
        self.notify = NotifySocket(folder / "notify.sock")
        self.port, self.events_port = free_port(), free_port()
        self.env = {**daemon_environment(folder), "NOTIFY_SOCKET": str(self.notify.path),
                    "WATCHDOG_USEC": str(WATCHDOG_USEC), "LABD_SCHEDULER__AUTOSTART": "false",
                    "LABD_API__ENDPOINT": f"tcp://0.0.0.0:{self.port}",
                    "LABD_API__EVENTS_ENDPOINT": f"tcp://0.0.0.0:{self.events_port}", **env}
        self.log = folder / "daemon.log"
        with self.log.open("wb") as log:
            self.process = subprocess.Popen([sys.executable, "-m", "labd", "run"],
                                            env=self.env, stdout=log, stderr=subprocess.STDOUT)

    @property
    def endpoint(self) -> str:
        return f"tcp://127.0.0.1:{self.port}"

    def log_tail(self) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-30:])

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGCONT)
            self.process.kill()
            self.process.wait(30)
        self.notify.close()


class ServiceKeys:
    def __init__(self, folder: Path) -> None:
        self.control_dir, self.readonly_dir = folder / "control", folder / "read-only"
        _, self.server_secret = generate_key_pair(folder / "keys", "server")
        for name, allow_list in (("operator", self.control_dir),
                                 ("dashboard", self.readonly_dir)):
            public, _ = generate_key_pair(folder / "keys", name)
            allow_list.mkdir(parents=True, exist_ok=True)
            shutil.copy(public, allow_list)
        self.folder = folder

    def env(self) -> dict[str, str]:
        return {"LABD_API__CURVE__SECRET_KEY": str(self.server_secret),
                "LABD_API__CURVE__CONTROL_KEYS_DIR": str(self.control_dir),
                "LABD_API__CURVE__READONLY_KEYS_DIR": str(self.readonly_dir)}

    def client(self, name: str) -> ClientKeys:
        keys = load_client_keys(CurveClientConfig(
            server_key=self.folder / "keys" / "server.key",
            secret_key=self.folder / "keys" / f"{name}.key_secret"))
        assert keys is not None
        return keys


@pytest.fixture
def service_keys(tmp_path: Path) -> ServiceKeys:
    return ServiceKeys(tmp_path / "curve")


@pytest.fixture
def service(tmp_path: Path, service_keys: ServiceKeys) -> Iterator[Service]:
    running = Service(tmp_path, **service_keys.env())
    yield running
    running.close()


@pytest.mark.slow
def test_the_service_notifies_pings_authenticates_and_stops(service: Service,
                                                            service_keys: ServiceKeys) -> None:
    ready = service.notify.wait_for("READY")
    assert ready["READY"] == "1" and ready["MAINPID"] == str(service.process.pid), \
        service.log_tail()
    for _ in range(3):
        assert service.notify.wait_for("WATCHDOG", timeout_s=10)["WATCHDOG"] == "1"

    # Bound to 0.0.0.0 under CURVE: the operator's key queues, the dashboard's key only reads.
    recipe = cycloidal(0.1, 0.6, name="service-check", settle_s=0.4)
    with Client(service.endpoint, keys=service_keys.client("operator")) as operator, \
            Client(service.endpoint, keys=service_keys.client("dashboard")) as dashboard, \
            Client(service.endpoint, timeout_s=1.0) as plaintext:
        added = operator.call("queue.add", add_params(recipe=recipe))
        assert dashboard.call("status")["queue"]["queued"] == 1
        with pytest.raises(RemoteError) as refused:
            dashboard.call("queue.start")
        assert refused.value.code == ErrorCode.FORBIDDEN
        with pytest.raises(TimeoutError):
            plaintext.call("status")
        assert operator.call("queue.get", {"id": added["item_ids"][0]})["item"]["state"] == \
            "queued"

    # A stalled event loop stops pinging (systemd would restart it); it pings again once it runs.
    service.process.send_signal(signal.SIGSTOP)
    while not stopped(service.process.pid):
        time.sleep(0.01)
    service.notify.drain()
    assert service.notify.receive(timeout_s=5 * WATCHDOG_USEC / 1e6) is None
    service.process.send_signal(signal.SIGCONT)
    assert service.notify.wait_for("WATCHDOG", timeout_s=10)["WATCHDOG"] == "1"

    # `systemctl status` follows the run: the state, then the trial it is on.
    with Client(service.endpoint, keys=service_keys.client("operator")) as operator:
        operator.call("queue.start")
    assert service.notify.wait_for("STATUS")["STATUS"] == "running"
    assert service.notify.wait_for("STATUS")["STATUS"] == "running trial 1: service-check"

    service.process.send_signal(signal.SIGTERM)
    assert service.notify.wait_for("STOPPING")["STOPPING"] == "1"
    assert service.process.wait(60) == 0, service.log_tail()


@pytest.mark.slow
def test_the_service_refuses_all_interfaces_without_curve(tmp_path: Path) -> None:
    service = Service(tmp_path)
    try:
        code = service.process.wait(60)
        assert code != 0
        assert "refusing to bind tcp://0.0.0.0" in service.log.read_text()
        assert service.notify.receive(timeout_s=0.0) is None  # never READY
    finally:
        service.close()

