"""The KRNX connection and the RT streamer in a child process of their own.

In one process the streamer thread competes for the GIL with everything else (the event loop,
vision, the recorder). `ProcessKrnx` moves the KRNX connection into a child process, which also
runs the stream, so only that process's interpreter serves the 4 ms loop. It is a `KrnxApi`: the
cold calls are forwarded over a pipe; `stream()` runs a `Streamer` in the child and relays its
feedback.

    krnx = ProcessKrnx(functools.partial(CtypesKrnx, "/opt/krnx/libkrnx.so", "192.168.0.2"))

The factory must be picklable (a class and its arguments): the child is started with `spawn`.

The child must not outlive its parent: on a real F60 the stream would go on without its
supervisor. The parent holds the write end of a "lifeline" pipe and never writes to it; the
kernel closes it when the parent dies, however it dies (kill -9 included). A thread in the child
blocks reading the other end, and at EOF sets the streamer's stop flag, so the stream stops at
its next cycle; the child then holds the robot program through KRNX and exits. (PR_SET_PDEATHSIG
was not used: it fires when the parent *thread* that started the child ends, and `open()` runs
in a worker thread of the event loop.)
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import threading
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import structlog

from drivers.kawasaki.faults import KrnxError
from drivers.kawasaki.krnx import KrnxApi, MotionData, PanelInfo, RtcInfo
from drivers.kawasaki.krnx_codes import KrnxCode
from drivers.kawasaki.planning import StreamPlan, plan_stream
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.streamer import Feedback, Streamer, StreamResult
from plans.recipe import Recipe

log = structlog.get_logger(__name__)

KrnxFactory = Callable[[], KrnxApi]
STARTUP_TIMEOUT = 30.0  # s for a fresh interpreter to import numpy & co. and open KRNX
PLAN_TIMEOUT = 300.0  # s for the IK of a long recipe (one KRNX call per sample)


def _watch_lifeline(lifeline: Connection, parent_gone: threading.Event, stop: Any) -> None:
    """Block until the parent's end of the lifeline closes, then stop the stream."""
    with contextlib.suppress(EOFError, OSError):
        while True:
            lifeline.recv()  # the parent never writes; anything read is ignored
    parent_gone.set()
    stop.set()


def _child(factory: KrnxFactory, conn: Connection, stop: Any, lifeline: Connection) -> None:
    """The child's loop: one request, one answer; 'stream' answers with feedback, then done.
    When the parent dies, a stream stops at its next cycle and the robot program is held."""
    parent_gone = threading.Event()
    threading.Thread(target=_watch_lifeline, args=(lifeline, parent_gone, stop),
                     name="kawasaki-rt-lifeline", daemon=True).start()
    krnx = factory()

    def relay(message: tuple[str, Any]) -> None:
        if parent_gone.is_set():
            return
        try:
            conn.send(message)
        except OSError:  # the parent is gone (EPIPE): stop, as the lifeline would
            parent_gone.set()
            stop.set()

    try:
        while not parent_gone.is_set():
            try:
                name, args, kwargs = conn.recv()
            except (EOFError, OSError):
                return
            if name == "exit":
                return
            try:
                if name == "plan":
                    relay(("ok", plan_stream(krnx, *args, **kwargs)))
                elif name == "stream":  # the stop flag is the parent's to clear (new_stream)
                    streamer = Streamer(krnx, *args, stop_event=stop,
                                        on_feedback=lambda fb: relay(("feedback", fb)), **kwargs)
                    result = streamer.run()
                    if parent_gone.is_set():
                        _hold_orphaned(krnx, int(kwargs.get("robot", 0)), result)
                        return
                    relay(("done", result))
                else:
                    relay(("ok", getattr(krnx, name)(*args, **kwargs)))
            except Exception as exc:  # sent to the parent, raised there
                relay(("error", exc))
    finally:
        with contextlib.suppress(Exception):
            krnx.close()


def _hold_orphaned(krnx: KrnxApi, robot: int, result: StreamResult) -> None:
    """The parent died mid-stream: nobody will hold the program, so hold it here."""
    log.error("kawasaki.rt.parent_died", samples_sent=result.samples_sent,
              action="stream stopped, robot program held")
    try:
        krnx.hold(robot)
    except KrnxError as exc:
        log.error("kawasaki.rt.hold_failed", error=str(exc))


class ProcessKrnx(KrnxApi):
    def __init__(self, factory: KrnxFactory, *, timeout: float = 5.0) -> None:
        self.factory = factory
        self.timeout = timeout
        self._context = mp.get_context("spawn")
        self._conn: Connection | None = None
        self._lifeline: Connection | None = None  # write end; closing it stops the child
        self._process: mp.process.BaseProcess | None = None
        self._stop = self._context.Event()
        self._lock = threading.Lock()

    # --- process lifecycle ---------------------------------------------------------------

    def _ensure_process(self, start: bool = False) -> Connection:
        """The pipe to a live child; only `open()` (`start`) spawns a new one."""
        if self._process is not None and not self._process.is_alive():
            self._kill_child()
            if not start:
                raise KrnxError("krnx", KrnxCode.E_RT_NOTCONNECT,
                                "the RT process died; open() starts a new one")
        if self._process is None:
            if not start:
                raise KrnxError("krnx", KrnxCode.E_RT_NOTCONNECT, "not open: call open() first")
            parent, child = self._context.Pipe()
            lifeline_read, lifeline_write = self._context.Pipe(duplex=False)
            self._process = self._context.Process(
                target=_child, args=(self.factory, child, self._stop, lifeline_read),
                name="kawasaki-rt", daemon=True)
            self._process.start()
            child.close()
            lifeline_read.close()
            self._conn, self._lifeline = parent, lifeline_write
        assert self._conn is not None
        return self._conn

    def _receive(self, conn: Connection, what: str,
                 timeout: float | None = None) -> tuple[str, Any]:
        """The child's next message; a silent or dead child is a KRNX link fault."""
        timeout = self.timeout if timeout is None else timeout
        try:
            if conn.poll(timeout):
                return conn.recv()  # type: ignore[no-any-return]
        except (EOFError, OSError) as exc:
            self._kill_child()
            raise KrnxError(what, KrnxCode.E_RT_NOTCONNECT, f"the RT process died: {exc}") \
                from None
        self._kill_child()
        raise KrnxError(what, KrnxCode.E_RT_TIMEOUT,
                        f"the RT process did not answer within {timeout} s")

    def _kill_child(self) -> None:
        if self._process is not None:
            self._process.terminate()
            self._process.join(timeout=2.0)
            self._process = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._lifeline is not None:
            self._lifeline.close()
            self._lifeline = None

    def _call(self, name: str, *args: Any, timeout: float | None = None) -> Any:
        with self._lock:
            conn = self._ensure_process(start=name == "open")
            conn.send((name, args, {}))
            kind, value = self._receive(conn, f"krnx {name}", timeout)
        if kind == "error":
            raise value
        return value

    def open(self) -> None:
        self._call("open", timeout=STARTUP_TIMEOUT)  # the first call also starts the child

    def close(self) -> None:
        """krnx_Close in the child, then end the child."""
        if self._process is None:
            return
        try:
            if self._process.is_alive():
                self._call("close")
        finally:
            with self._lock:
                if self._conn is not None:
                    with contextlib.suppress(OSError):
                        self._conn.send(("exit", (), {}))
                if self._process is not None:
                    self._process.join(timeout=2.0)
                self._kill_child()

    # --- the stream ----------------------------------------------------------------------

    def stream(self, plan: StreamPlan, on_feedback: Callable[[Feedback], None] | None = None,
               **streamer_options: Any) -> StreamResult:
        """Run a `Streamer` over `plan` in the child (blocking); relay feedback as it comes."""
        with self._lock:
            conn = self._ensure_process()
            conn.send(("stream", (plan,), streamer_options))
            while True:
                kind, value = self._receive(conn, "stream")
                if kind == "feedback":
                    if on_feedback is not None:
                        on_feedback(value)
                elif kind == "done":
                    return value
                else:
                    raise value

    def plan(self, recipe: Recipe, start_pose: Pose, axis: Sequence[float],
             base_joints: Sequence[float], robot: int = 0) -> StreamPlan:
        """`plan_stream` run in the child, next to the KRNX connection (its IK calls)."""
        with self._lock:
            conn = self._ensure_process()
            conn.send(("plan", (recipe, start_pose, tuple(axis), tuple(base_joints)),
                       {"robot": robot}))
            kind, value = self._receive(conn, "plan", PLAN_TIMEOUT)
        if kind == "error":
            raise value
        return value  # type: ignore[no-any-return]

    def new_stream(self) -> None:
        """Forget a stop asked for an earlier stream (the flag is shared with the child)."""
        self._stop.clear()

    def stop_stream(self) -> None:
        """Ask the child's streamer for a controlled stop at its next cycle, or at its first if
        it has not started yet."""
        self._stop.set()

    # --- forwarded calls -----------------------------------------------------------------

    def get_robot_name(self, robot: int) -> str:
        return str(self._call("get_robot_name", robot))

    def exec_mon(self, command: str) -> str:
        return str(self._call("exec_mon", command))

    def set_rt_cyclic_data_kind(self, kind: int) -> None:
        self._call("set_rt_cyclic_data_kind", kind)

    def get_rt_cyclic_data_kind(self) -> tuple[int, int]:
        return tuple(self._call("get_rt_cyclic_data_kind"))  # type: ignore[return-value]

    def set_rtc_info(self, info: RtcInfo) -> None:
        self._call("set_rtc_info", info)

    def set_rtc_comp_mask(self, robot: int, mask: int) -> None:
        self._call("set_rtc_comp_mask", robot, mask)

    def old_comp_clear(self, robot: int) -> None:
        self._call("old_comp_clear", robot)

    def prime_rtc_comp_data(self, robot: int, comp: Sequence[float]) -> None:
        self._call("prime_rtc_comp_data", robot, list(comp))

    def send_rtc_comp_data(self, seq: int) -> None:
        self._call("send_rtc_comp_data", seq)

    def get_rtc_buffer_length(self, robot: int) -> int:
        return int(self._call("get_rtc_buffer_length", robot))

    def get_rtc_switch(self, robot: int) -> bool:
        return bool(self._call("get_rtc_switch", robot))

    def get_cur_error_info(self, robot: int) -> int:
        return int(self._call("get_cur_error_info", robot))

    def get_cur_motion_data_ex(self, robot: int) -> MotionData:
        return self._call("get_cur_motion_data_ex", robot)  # type: ignore[no-any-return]

    def get_panel_info(self, robot: int) -> PanelInfo:
        return self._call("get_panel_info", robot)  # type: ignore[no-any-return]

    def xyzoat_to_joint(self, robot: int, xyzoat: Sequence[float],
                        old_joint: Sequence[float]) -> tuple[float, ...]:
        return tuple(self._call("xyzoat_to_joint", robot, list(xyzoat), list(old_joint)))

    def joint_to_xyzoat(self, robot: int, joint: Sequence[float]) -> tuple[float, ...]:
        return tuple(self._call("joint_to_xyzoat", robot, list(joint)))

    def execute(self, robot: int, program: str, exec_num: int = 1, step_num: int = 0) -> None:
        self._call("execute", robot, program, exec_num, step_num)

    def ereset(self, robot: int) -> None:
        self._call("ereset", robot)

    def hold(self, robot: int) -> None:
        self._call("hold", robot)

    def kill(self, robot: int) -> None:
        self._call("kill", robot)
