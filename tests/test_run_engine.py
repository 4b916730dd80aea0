"""The run engine's transitions and trial outcomes, with a fake robot and no emulator (after
bluesky's tests/test_run_engine.py): start, wake, pause (deferred and immediate), resume, abort,
stop, shutdown, and each way a trial can end: done, robot fault, failure before motion, a recipe
that cannot fit, a crash in the trial's code, a disk short of space, and a disk that fails.

The journal (SQLite) and the recorder (MCAP files) are real; only the arm is fake."""

from __future__ import annotations

import asyncio
import errno
import sqlite3
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any, Self, cast

import numpy as np
import pytest
from mcap.reader import make_reader

from drivers.kawasaki.faults import KawasakiError, LinkLostError
from drivers.kawasaki.planning import StreamPlan
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.robot import RunResult
from drivers.kawasaki.streamer import SEQ_MASK, Feedback, StreamStatus
from drivers.kawasaki.timing import TimingStats
from labd.config import Settings
from labd.control import RunStateError
from labd.journal import AsyncJournal, Journal
from labd.recorder import Recorder
from labd.recorder.mcap_file import TrialFile
from labd.scheduler import engine as engine_module
from labd.scheduler.disk import DiskBudget
from labd.scheduler.engine import RunEngine
from labd.scheduler.placement import RepositionConfig, Workspace
from labd.scheduler.trial import StationGeometry, TrialContext
from plans.campaign import CampaignPolicy, RetryPolicy, SettleRule
from plans.profiles.cams import cycloidal
from plans.recipe import Recipe

HOME = Pose.from_xyzoat_mm_deg([333.0, 0.0, 275.0, 0.0, 180.0, 0.0])
AXIS = np.array([0.0, 1.0, 0.0])
POLICY = CampaignPolicy(alternate=True, settle=SettleRule(mode="model", model_cycles=0.01),
                        retry=RetryPolicy(max_attempts=2, backoff_s=0.0))
SETTINGS = Settings()


def recipe(name: str = "r", distance: float = 0.05, duration: float = 0.4) -> Recipe:
    return cycloidal(distance, duration, name=name, settle_s=0.0)


class FakeRun:
    """A motion that "streams" one sample per loop turn and moves the fake arm with it."""

    def __init__(self, robot: FakeRobot, recipe: Recipe, start: Pose) -> None:
        self.robot, self.recipe, self.start = robot, recipe, start
        self.result: RunResult | None = None
        self._aborted = False
        self._generator = self._generate()

    def __aiter__(self) -> AsyncIterator[Feedback]:
        return self._generator

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.abort()
        await self._generator.aclose()

    def abort(self) -> None:
        self._aborted = True
        self.robot.release.set()

    async def wait(self) -> RunResult:
        async for _ in self:
            pass
        assert self.result is not None
        return self.result

    async def _generate(self) -> AsyncIterator[Feedback]:
        s, _, _ = self.recipe.arrays
        robot, sent, times = self.robot, 0, []
        fault: KawasakiError | None = None
        while sent < s.size and not self._aborted:
            if sent == robot.hold_at:
                robot.holding.set()
                await robot.release.wait()
                continue
            if sent == robot.fault_at:
                fault = LinkLostError(f"link lost after {sent} samples (fake)")
                break
            sent += 1
            times.append(time.monotonic_ns())
            robot.position = self.start.translated(s[sent - 1] * AXIS)
            yield Feedback(t_ns=times[-1], sent=sent, seq=(sent - 1) & SEQ_MASK,
                           buffer_length=1, rtc_switch=True, error_code=0,
                           actual_pose=robot.position, actual_joints=(0.0,) * 6,
                           index=sent - 1, target=robot.position)
            await asyncio.sleep(0)
        robot.runs.append(self.recipe.name)
        completed = sent == s.size and fault is None
        self.result = RunResult(
            status=StreamStatus.COMPLETED if completed else StreamStatus.ABORTED, fault=fault,
            samples_sent=sent, samples_total=int(s.size),
            timing=TimingStats(sent, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0),
            send_times_ns=np.asarray(times, dtype=np.int64), seqs=np.arange(sent),
            start_pose=self.start, end_pose=robot.position)


class FakeRobot:
    """`hold_at`: the sample a run waits at until aborted (or `release`d); `fault_at`: the
    sample where the link "drops"; `pose_error`: raised by `pose()`; `reset_error`: by reset."""

    def __init__(self) -> None:
        self.position = HOME
        self.hold_at: int | None = None
        self.fault_at: int | None = None
        self.pose_error: Exception | None = None
        self.reset_error: KawasakiError | None = None
        self.holding = asyncio.Event()
        self.release = asyncio.Event()
        self.runs: list[str] = []
        self.resets = 0

    async def connect(self) -> None:
        pass

    async def close(self) -> None:
        pass

    async def reset(self) -> None:
        if self.reset_error is not None:
            raise self.reset_error
        self.resets += 1

    async def pose(self) -> Pose:
        if self.pose_error is not None:
            raise self.pose_error
        return self.position

    async def plan(self, recipe: Recipe, start_pose: Pose) -> StreamPlan:
        return cast(StreamPlan, None)  # the fake run never reads it

    def run(self, recipe: Recipe, start_pose: Pose, plan: StreamPlan | None = None) -> FakeRun:
        return FakeRun(self, recipe, start_pose)


class Station:
    """An engine over a real journal and recorder in `folder`, with a fake arm, running."""

    def __init__(self, folder: Path, *, disk: DiskBudget | None = None) -> None:
        self.robot = FakeRobot()
        self.events: list[tuple[str, dict[str, Any]]] = []
        self.sync = Journal.in_state_dir(folder / "state")
        self.journal = AsyncJournal(self.sync)
        self.recorder = Recorder(folder / "data")
        geometry = StationGeometry(axis=AXIS, home=HOME, position_tolerance_m=1e-3,
                                   orientation_tolerance_rad=0.01)
        self.ctx = TrialContext(
            robot=self.robot, recorder=self.recorder, model=SETTINGS.msd_model(),
            limits=SETTINGS.limits, geometry=geometry, workspace=Workspace(),
            reposition=RepositionConfig(), publish=self.publish, config_snapshot={}, disk=disk)
        self.engine = RunEngine(self.journal, self.ctx, self.publish)
        self.task: asyncio.Task[None] | None = None

    def publish(self, topic: str, body: dict[str, Any]) -> None:
        self.events.append((topic, body))

    async def __aenter__(self) -> Self:
        self.task = asyncio.create_task(self.engine.run_forever())
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.engine.shutdown("test over")
        assert self.task is not None
        assert not self.task.done() or self.task.cancelled(), \
            "the engine loop ended: a trial took the daemon down"
        self.task.cancel()
        await asyncio.gather(self.task, return_exceptions=True)
        await self.recorder.shutdown()
        self.journal.close()

    def add(self, *recipes: Recipe, name: str = "c",
            policy: CampaignPolicy = POLICY) -> list[int]:
        added = self.sync.add_recipes(list(recipes), name=name, policy=policy)
        self.engine.wake()
        return list(added.item_ids)

    def state(self, item_id: int) -> str:
        return self.sync.item(item_id).item.state

    def results(self, item_id: int) -> list[Any]:
        return self.sync.item(item_id).results

    def campaign_state(self, item_id: int) -> tuple[str, str | None]:
        detail = self.sync.item(item_id)
        return detail.campaign.state, detail.campaign.reason


async def until(predicate: Callable[[], Any], what: str, timeout: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        await asyncio.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(autouse=True)
def no_idle_poll(monkeypatch: pytest.MonkeyPatch) -> None:
    # An hour-long poll: an item that runs at all was started by a wake-up.
    monkeypatch.setattr(engine_module, "IDLE_POLL_S", 3600.0)


# -- transitions ------------------------------------------------------------------------------


async def test_idle_until_started_then_a_queue_add_wakes_the_engine(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        (first,) = st.add(recipe("a"))
        await asyncio.sleep(0.05)
        assert st.state(first) == "queued" and st.engine.state == "idle"
        await st.engine.start()
        await until(lambda: st.state(first) == "done", "the first trial")
        (second,) = st.add(recipe("b"))  # the engine sleeps now; only wake() can start it
        await until(lambda: st.state(second) == "done", "the woken trial")
        assert st.robot.runs == ["a", "b"] and st.engine.trials_run == 2
        assert ("state", {"state": "running", "reason": None}) in st.events


async def test_a_done_trial_has_its_file_and_its_result(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(lambda: st.state(item) == "done", "the trial")
        (result,) = st.results(item)
        assert result.status == "done" and result.error is None
        with open(result.file_path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()}
        assert counts["/robot/setpoint"] == recipe("a").n_samples
        assert st.engine.last_result is not None and st.engine.last_result["status"] == "done"


async def test_a_deferred_pause_finishes_the_trial_then_holds(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.hold_at = 10
        await st.engine.start()
        first, second = st.add(recipe("a"), recipe("b"))
        await until(st.robot.holding.is_set, "the trial to be mid-motion")
        await st.engine.pause(immediate=False)
        assert st.engine.state == "pausing"
        st.robot.hold_at = None
        st.robot.release.set()
        await until(lambda: st.engine.state == "paused", "the pause")
        assert st.state(first) == "done" and st.state(second) == "queued"
        await st.engine.resume()
        await until(lambda: st.state(second) == "done", "the next trial")


async def test_an_immediate_pause_aborts_and_requeues_and_resume_reruns(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.hold_at = 10
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(st.robot.holding.is_set, "the trial to be mid-motion")
        await st.engine.pause(immediate=True)
        await until(lambda: st.results(item), "the aborted run's result")
        assert st.engine.state == "paused" and st.state(item) == "queued"
        assert st.results(item)[0].status == "aborted"
        st.robot.hold_at = None
        await st.engine.resume()
        await until(lambda: st.state(item) == "done", "the rerun")
        assert st.robot.resets == 1  # resume resets the controller
        assert [r.status for r in st.results(item)] == ["aborted", "done"]


async def test_abort_stops_the_trial_for_good_and_pauses(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.hold_at = 10
        await st.engine.start()
        first, second = st.add(recipe("a"), recipe("b"))
        await until(st.robot.holding.is_set, "the trial to be mid-motion")
        await st.engine.abort()
        await until(lambda: st.state(first) == "aborted", "the abort")
        assert st.engine.state == "paused" and st.engine.reason == "aborted by operator"
        assert st.state(second) == "queued"


async def test_stop_after_current_finishes_the_trial_then_idles(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.hold_at = 10
        await st.engine.start()
        first, second = st.add(recipe("a"), recipe("b"))
        await until(st.robot.holding.is_set, "the trial to be mid-motion")
        await st.engine.stop_after_current()
        assert st.engine.state == "stopping"
        st.robot.hold_at = None
        st.robot.release.set()
        await until(lambda: st.engine.state == "idle", "the stop")
        assert st.state(first) == "done" and st.state(second) == "queued"


async def test_shutdown_aborts_and_requeues_the_current_trial(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.hold_at = 10
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(st.robot.holding.is_set, "the trial to be mid-motion")
        await st.engine.shutdown("daemon stopping")
        # What the daemon does next: cancel the loop. The result must already be recorded (a
        # result row missing here was the SIGTERM test's TypeError: unpacking no row).
        assert st.task is not None
        st.task.cancel()
        await asyncio.gather(st.task, return_exceptions=True)
        assert st.state(item) == "queued" and st.results(item)[0].status == "aborted"
        assert st.engine.state == "idle"


async def test_requests_that_make_no_sense_now_are_refused(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        with pytest.raises(RunStateError, match="nothing to pause"):
            await st.engine.pause(immediate=False)
        with pytest.raises(RunStateError, match="nothing to resume"):
            await st.engine.resume()
        with pytest.raises(RunStateError, match="no trial is running"):
            await st.engine.abort()
        await st.engine.start()
        await st.engine.pause(immediate=False)  # nothing running: paused at once
        assert st.engine.state == "paused"
        with pytest.raises(RunStateError, match=r"use run\.resume"):
            await st.engine.start()
        st.robot.reset_error = KawasakiError("E-stop still pressed")
        with pytest.raises(RunStateError, match="refuses a reset"):
            await st.engine.resume()
        assert st.engine.state == "paused"


# -- outcomes ---------------------------------------------------------------------------------


async def test_a_robot_fault_fails_the_trial_pauses_and_resume_retries(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.fault_at = 20
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(lambda: st.engine.state == "paused", "the fault pause")
        assert "link lost after 20 samples" in (st.engine.reason or "")
        assert st.state(item) == "queued" and st.results(item)[0].status == "failed"
        assert st.campaign_state(item)[0] == "paused"
        st.robot.fault_at = None
        await st.engine.resume()
        await until(lambda: st.state(item) == "done", "the retry")


async def test_a_fault_before_motion_fails_the_trial_and_pauses(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.pose_error = KawasakiError("controller not answering")
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(lambda: st.engine.state == "paused", "the fault pause")
        assert st.results(item)[0].error == "controller not answering"
        assert st.robot.runs == []


async def test_a_recipe_that_cannot_fit_fails_once_and_the_campaign_goes_on(
        tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        await st.engine.start()
        # Admitted by the limits (0.8 m) but not by the ±0.31 m workspace: never retried.
        wide, fine = st.add(recipe("wide", distance=0.7, duration=2.0), recipe("fine"))
        await until(lambda: st.state(fine) == "done", "the next trial")
        assert st.state(wide) == "failed" and len(st.results(wide)) == 1
        assert "spans 0.700 m" in (st.results(wide)[0].error or "")
        assert st.engine.state == "running"


async def test_a_crash_in_the_trial_fails_it_and_pauses_never_the_engine(
        tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        st.robot.pose_error = RuntimeError("a bug nobody planned for")
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(lambda: st.engine.state == "paused", "the pause")
        assert "internal error" in (st.results(item)[0].error or "")
        assert st.task is not None and not st.task.done()


async def test_a_name_no_file_can_take_fails_alone(tmp_path: Path) -> None:
    async with Station(tmp_path) as st:
        await st.engine.start()
        (bad,) = st.add(recipe("a"), name="old")
        with sqlite3.connect(st.sync.path) as db:  # as a journal from before the check held it
            db.execute("UPDATE campaigns SET name = '..'")
        st.engine.wake()
        await until(lambda: st.state(bad) == "failed", "the failed trial")
        assert "cannot record the trial" in (st.results(bad)[0].error or "")
        (good,) = st.add(recipe("b"))
        await until(lambda: st.state(good) == "done", "the next trial")


async def test_a_disk_short_of_space_pauses_before_anything_moves(tmp_path: Path) -> None:
    free = {"bytes": 10 * 2**20}
    budget = DiskBudget(tmp_path, image_bytes_per_s=46e6, margin_bytes=0,
                        free_bytes=lambda _: free["bytes"])
    async with Station(tmp_path, disk=budget) as st:
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(lambda: st.engine.state == "paused", "the disk pause")
        assert (st.engine.reason or "").startswith("disk: 10 MiB free")
        assert st.state(item) == "queued" and st.results(item) == []
        assert st.sync.item(item).item.attempts == 0 and st.robot.runs == []
        assert st.campaign_state(item) == ("paused", st.engine.reason)
        free["bytes"] = 2**40
        await st.engine.resume()
        await until(lambda: st.state(item) == "done", "the trial after space was freed")


async def test_a_disk_that_fails_mid_trial_fails_it_and_pauses(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk_full = True
    flush = TrialFile.flush

    def flush_or_fail(self: TrialFile) -> int:
        if disk_full:
            raise OSError(errno.ENOSPC, "No space left on device")
        return flush(self)

    async with Station(tmp_path) as st:
        monkeypatch.setattr(TrialFile, "flush", flush_or_fail)
        await st.engine.start()
        (item,) = st.add(recipe("a"))
        await until(lambda: st.engine.state == "paused", "the disk pause")
        assert (st.engine.reason or "").startswith("disk: the data disk is full")
        (result,) = st.results(item)
        assert result.status == "failed" and result.file_path is not None
        assert st.state(item) == "queued"  # a retry is left, for once space is freed
        disk_full = False
        await st.engine.resume()
        await until(lambda: st.state(item) == "done", "the retry")
