"""The ctypes layer against the vendor's own libkrnx 2.7.2 and krnx.h (../shared/vendor/khi_robot).

No controller is needed: the symbols and the version come from the library itself, the struct
layouts from a C program compiled against the header, and the open / RTC set-up / close sequence
runs against a loopback listener that stands in for the F60 and records what the library sends.
The library opens sockets and threads of its own, so anything that calls into its network code
runs in a child process with a timeout: a hang or a crash there fails the test, not the run.
"""

from __future__ import annotations

import ctypes
import json
import os
import random
import re
import shutil
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from drivers.kawasaki.krnx_codes import DRIVER_CYCLIC_KIND, KRNX_MAXAXES, CyclicKind, KrnxCode
from drivers.kawasaki.krnx_ctypes import (
    SIGNATURES,
    TKrnxCurMotionDataEx,
    TKrnxPanelInfo,
    TKrnxRtcInfo,
    library_version,
    load_library,
)

REPO = Path(__file__).resolve().parent.parent
VENDOR = REPO.parent / "shared" / "vendor" / "khi_robot"
LIBRARY = VENDOR / "libkrnx-x86_64.so.2.7.2"
HERE = Path(__file__).parent / "libkrnx"
AS_TELNET_PORT = 23  # the library's AUX API login (its default port table)
UDP_PORTS = range(9100, 9110)  # the AS API and RT API datagrams go to 9101 and 9103
CHILD_TIMEOUT = 60.0  # s; an open that fails takes about 3.5 s

pytestmark = pytest.mark.skipif(not LIBRARY.is_file(),
                                reason=f"the vendor's libkrnx is not at {LIBRARY}")


def test_every_declared_symbol_resolves_in_the_vendor_library() -> None:
    library = load_library(LIBRARY)  # raises KrnxError naming the first missing one
    for name in SIGNATURES:
        assert getattr(library, name).restype is ctypes.c_int


def test_the_version_string_is_read() -> None:
    version = library_version(load_library(LIBRARY))
    assert version.startswith("KRNX Linux-x86_64 DEV 2.7.2 2023/04/26")


def test_the_library_keeps_the_requested_cyclic_kind_and_reports_the_controllers() -> None:
    """What krnx_GetRtCyclicDataKind returns: (the kind asked for, the kind the controller
    sends). With no controller the second stays at the default (LEGACY) after a set, which is
    why `select_cyclic_kind` waits for the controller before it fails. Run in a child process:
    it touches the library's state for controller 0."""
    probe = ("import ctypes, sys; lib = ctypes.CDLL(sys.argv[1]); a, b = ctypes.c_ushort(),"
             " ctypes.c_ushort(); k = lambda: (lib.krnx_GetRtCyclicDataKind(0, ctypes.byref(a),"
             " ctypes.byref(b)), a.value, b.value); before = k();"
             " s = lib.krnx_SetRtCyclicDataKind(0, ctypes.c_ushort(int(sys.argv[2])));"
             " print(before, s, k())")
    out = subprocess.run([sys.executable, "-c", probe, str(LIBRARY), str(DRIVER_CYCLIC_KIND)],
                         capture_output=True, text=True, timeout=CHILD_TIMEOUT, check=True)
    legacy = int(CyclicKind.LEGACY)
    assert out.stdout.split("\n")[-2] == \
        f"(0, {legacy}, {legacy}) 0 (0, {int(DRIVER_CYCLIC_KIND)}, {legacy})"


@pytest.fixture(scope="module")
def header_layout(tmp_path_factory: pytest.TempPathFactory) -> dict[str, int]:
    """sizeof / offsetof / constants as gcc lays them out from the vendor's krnx.h."""
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("no C compiler on this machine (the Makefile installs gcc)")
    program = tmp_path_factory.mktemp("layout") / "krnx_layout"
    subprocess.run([compiler, "-Wall", "-Werror", "-I", str(VENDOR), "-o", str(program),
                    str(HERE / "krnx_layout.c")], check=True, capture_output=True, timeout=60)
    lines = subprocess.run([str(program)], check=True, capture_output=True, text=True,
                           timeout=10).stdout.splitlines()
    return {name: int(value) for name, value in (line.split() for line in lines)}


@pytest.mark.parametrize("struct", [TKrnxRtcInfo, TKrnxPanelInfo, TKrnxCurMotionDataEx])
def test_struct_sizes_and_offsets_match_the_header(struct: type[ctypes.Structure],
                                                   header_layout: dict[str, int]) -> None:
    name = struct.__name__
    assert ctypes.sizeof(struct) == header_layout[name]
    fields = [f[0] for f in struct._fields_]  # type: ignore[misc]
    assert {k.split(".")[1] for k in header_layout if k.startswith(name + ".")} == set(fields)
    for field_name in fields:
        assert getattr(struct, field_name).offset == header_layout[f"{name}.{field_name}"], \
            field_name


def test_constants_match_the_header(header_layout: dict[str, int]) -> None:
    assert header_layout["KRNX_MAXAXES"] == KRNX_MAXAXES
    assert header_layout["KRNX_CYC_KIND_LEGACY"] == CyclicKind.LEGACY
    assert header_layout["KRNX_CYC_KIND_XYZOAT"] == CyclicKind.XYZOAT
    assert header_layout["KRNX_CYC_KIND_SUPPORTED"] == CyclicKind.SUPPORTED
    assert DRIVER_CYCLIC_KIND & CyclicKind.XYZOAT


@dataclass
class FakeController:
    """TCP 23 and UDP 9100…9109 on a loopback address of its own: it accepts, answers nothing,
    and records every connection and datagram."""

    host: str
    tcp: list[bytes] = field(default_factory=list)
    udp: list[tuple[int, bytes]] = field(default_factory=list)
    sockets: list[socket.socket] = field(default_factory=list)

    def start(self) -> None:
        server = socket.socket()
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((self.host, AS_TELNET_PORT))
        server.listen(8)
        self.sockets.append(server)
        threading.Thread(target=self._accept, args=(server,), daemon=True).start()
        for port in UDP_PORTS:
            datagrams = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            datagrams.bind((self.host, port))
            self.sockets.append(datagrams)
            threading.Thread(target=self._receive, args=(datagrams, port), daemon=True).start()

    def _accept(self, server: socket.socket) -> None:
        while True:
            try:
                client, _ = server.accept()
            except OSError:
                return
            client.settimeout(5.0)
            data = b""
            try:
                while chunk := client.recv(4096):
                    data += chunk
            except OSError:
                pass
            self.tcp.append(data)
            client.close()

    def _receive(self, sock: socket.socket, port: int) -> None:
        while True:
            try:
                data, _ = sock.recvfrom(65536)
            except OSError:
                return
            self.udp.append((port, data))

    def close(self) -> None:
        for sock in self.sockets:
            sock.close()


@pytest.fixture
def controller() -> Iterator[FakeController]:
    # an address of its own in 127/8, so parallel runs never share the fixed port 23
    fake = FakeController(f"127.{random.randint(20, 250)}.{random.randint(1, 250)}.14")
    try:
        fake.start()
    except PermissionError:
        fake.close()
        pytest.skip("binding TCP port 23 (libkrnx's fixed AS port) needs root or"
                    " CAP_NET_BIND_SERVICE")
    except OSError as exc:
        fake.close()
        pytest.skip(f"cannot listen on {fake.host}: {exc}")
    yield fake
    fake.close()


def run_sequence(host: str) -> dict[str, object]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.run([sys.executable, str(HERE / "open_sequence.py"), str(LIBRARY), host],
                           capture_output=True, text=True, timeout=CHILD_TIMEOUT, env=env,
                           cwd=HERE)  # libkrnx looks for ./port_ref.tbl; there is none here
    assert child.returncode == 0, f"the child crashed (rc {child.returncode}): {child.stderr}"
    return json.loads(child.stdout.splitlines()[-1])  # type: ignore[no-any-return]


@pytest.mark.slow
def test_a_controller_that_does_not_answer_is_a_clear_error_with_no_crash_and_no_hang(
        controller: FakeController) -> None:
    report = run_sequence(controller.host)
    steps = report["steps"]
    assert isinstance(steps, dict)
    opened = steps["open"]
    assert opened["ok"] is False
    assert opened["code"] in (KrnxCode.E_TIMEOUT, KrnxCode.E_CANTLOGIN, KrnxCode.E_CONNECT)
    assert f"cannot connect to the controller at {controller.host}" in opened["message"]
    assert "krnx_Open returned KRNX_E_" in opened["message"]
    # after a failed open, every RT call fails cleanly (a code, not a crash), and so does close
    for name in ("get_robot_name", "exec_mon", "set_rtc_info", "old_comp_clear", "get_rtc_switch",
                 "get_rtc_buffer_length", "get_cur_motion_data_ex", "close"):
        assert steps[name]["ok"] is False and steps[name]["code"] < 0, name
    # what the library sent the stand-in: the AUX login connection on TCP 23, then the AS API
    # "connect" datagram on UDP 9101 and the RT API's on 9103
    assert len(controller.tcp) >= 1
    ports = {port for port, _ in controller.udp}
    assert {9101, 9103} <= ports
    as_api = next(data for port, data in controller.udp if port == 9101)
    assert as_api.startswith(b"\x02") and b"connect" in as_api and as_api.endswith(b"\x03")


@pytest.mark.slow
def test_nobody_listening_is_a_clear_error_too() -> None:
    host = f"127.{random.randint(20, 250)}.{random.randint(1, 250)}.15"
    steps = run_sequence(host)["steps"]
    assert isinstance(steps, dict)
    assert steps["open"]["ok"] is False and steps["open"]["code"] == KrnxCode.E_SOCK
    assert f"cannot connect to the controller at {host}" in steps["open"]["message"]


def test_every_return_code_of_the_header_is_a_krnx_code() -> None:
    """krnx.h's KRNX_NOERROR, KRNX_E_* and KRNX_WARN_* defines, value for value."""
    text = (VENDOR / "krnx.h").read_bytes().decode("latin-1")  # its comments are Shift-JIS
    defined = {name: int(value, 16) * (-1 if sign else 1) for name, sign, value in re.findall(
        r"#define\s+KRNX_((?:E|WARN)_\w+)\s+\((-?)0x([0-9a-fA-F]+)\)", text)}
    assert len(defined) > 40
    assert {name: int(KrnxCode[name]) for name in defined if name in KrnxCode.__members__} \
        == defined
    assert KrnxCode.NOERROR == 0
