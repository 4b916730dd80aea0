"""`labd run`: the daemon. It owns the station, the journal, the recorder and the API.

Start-up order matters for "nothing is lost": the journal records any trial a crash interrupted
(and requeues it) and the recorder turns every `.part` file into a readable one, attached to that
trial's result, before the API accepts a request or the arm moves. SIGTERM and SIGINT stop the
current trial under control (it is requeued), then everything is flushed and closed.
"""

from __future__ import annotations

import asyncio
import faulthandler
import io
import re
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog
import zmq
import zmq.asyncio

from drivers.ids.source import Frame
from labd.api.events import EventPublisher
from labd.api.handlers import Handlers
from labd.api.server import ApiServer
from labd.api.sockets import open_sockets
from labd.config import Settings
from labd.journal import AsyncJournal, Journal
from labd.logs import configure_logging
from labd.recorder import Recorder
from labd.recorder.naming import PART_SUFFIX, RECOVERED_SUFFIX
from labd.recorder.topics import ModelEta
from labd.report.hook import CampaignReports
from labd.scheduler.disk import DiskBudget, MiB
from labd.scheduler.engine import RunEngine
from labd.scheduler.frames import FramePump
from labd.scheduler.settle import SettleMonitor
from labd.scheduler.trial import Publish, TrialContext
from labd.sdnotify import Notifier, reporting
from labd.station import Station, open_station
from labd.telemetry import Telemetry
from labd.telemetry.events import FanOutPublisher
from labd.telemetry.live import LiveView
from labd.vision.fit import SurfaceFit

if TYPE_CHECKING:  # onnxruntime loads only when a learned model is configured
    from plans.models.learned import LearnedModel

log = structlog.get_logger("labd.daemon")

GIL_SWITCH_INTERVAL_S = 2e-4
"""How long a Python thread may hold the GIL while another waits. CPython's 5 ms default would let
the vision, recorder or emulator threads delay the 4 ms stream by more than a cycle."""

ETA_EVENT_EVERY = 9
"""Frames between live η events on PUB (20 Hz at 180 fps)."""

_SEQ_IN_NAME = re.compile(r"^\d{8}T\d{6}\.\d{3}Z_(\d+)_")


class EtaPublisher:
    """A frame listener that publishes every n-th trusted η on the `eta` topic."""

    def __init__(self, publish: EventPublisher, every: int = ETA_EVENT_EVERY) -> None:
        self._publish, self._every, self._count = publish, every, 0

    def __call__(self, frame: Frame, fit: SurfaceFit) -> None:
        self._count += 1
        if fit.ok and self._count % self._every == 0:
            self._publish.publish("eta", {"frame_id": frame.frame_id, "eta_m": fit.eta_m,
                                          "t_monotonic_ns": frame.host_time_ns})


async def _recover(journal: AsyncJournal, recorder: Recorder) -> None:
    """Record interrupted trials and recover their partial files, attaching each to its run."""
    recovered = await journal.run(Journal.recover)
    files = await asyncio.to_thread(recorder.recover)
    by_item: dict[int, Path] = {}
    for path in files:
        if match := _SEQ_IN_NAME.match(path.name):
            by_item[int(match.group(1))] = path
        # A trial whose disk filled up was recorded failed with its .part as its file.
        part = path.with_name(path.name.removesuffix(RECOVERED_SUFFIX) + PART_SUFFIX)
        for result_id in await journal.run(Journal.results_with_file, str(part)):
            await journal.run(Journal.set_result_file, result_id, str(path))
    for item in recovered:
        log.warning("trial.interrupted", item_id=item.item_id, requeued=item.requeued)
        if (path := by_item.get(item.item_id)) is not None:
            await journal.run(Journal.set_result_file, item.result_id, str(path))
    for path in files:
        log.warning("recording.recovered", path=str(path))


def load_learned_model(settings: Settings) -> LearnedModel | None:
    """The configured `model.learned`, checked against the station's tank, fluid and controller
    dt; None when there is none. Its name becomes its `/model/eta` field."""
    if settings.model.learned is None:
        return None
    from plans.models.learned import LearnedModel, ModelCardError

    model = LearnedModel.load(settings.model.learned, tank=settings.tank, fluid=settings.fluid,
                              dt=settings.limits.dt)
    if model.name in ModelEta.model_fields:
        raise ModelCardError(f"{settings.model.learned}: a learned model may not be named "
                             f"{model.name!r}, a field /model/eta already has")
    return model


def _trial_context(settings: Settings, station: Station, recorder: Recorder,
                   publish: Publish, monitor: SettleMonitor | None,
                   pump: FramePump | None, learned: LearnedModel | None) -> TrialContext:
    return TrialContext(
        robot=station.robot, recorder=recorder, model=settings.msd_model(),
        limits=settings.limits, geometry=station.geometry,
        workspace=settings.scheduler.workspace, reposition=settings.scheduler.reposition,
        publish=publish, config_snapshot=settings.model_dump(mode="json"),
        pump=pump, settle_monitor=monitor, disk=_disk_budget(settings),
        images=settings.recorder.images, vision_roi_offset=_vision_offset(settings),
        learned=learned, simulated=settings.simulated,
        actuation_delay_s=settings.actuation_delay(),
        calibration=(station.extractor.calibration.model_dump(mode="json")
                     if station.extractor.calibration is not None else None))


def _vision_offset(settings: Settings) -> tuple[int, int]:
    roi = settings.vision.roi
    return (0, 0) if roi is None else (roi.x, roi.y)


def _disk_budget(settings: Settings) -> DiskBudget:
    roi = settings.camera.roi
    stored = settings.recorder.images.stored_fraction(roi.height)
    return DiskBudget(settings.paths.data_dir,
                      image_bytes_per_s=roi.width * roi.height * settings.camera.frame_rate
                      * stored,
                      margin_bytes=settings.recorder.min_free_mib * MiB)


async def run_daemon(settings: Settings, *, install_signals: bool = True,
                     stop: asyncio.Event | None = None,
                     started: asyncio.Future[Station] | None = None) -> int:
    """Run until SIGTERM/SIGINT (or `stop` is set); returns the process exit code.

    `started`, if given, receives the station once the daemon is ready, for embedding the daemon
    in a program (or a test) that needs the emulator's fault injection."""
    # First: a TLS file that cannot be read stops the start here, before anything is opened.
    telemetry = Telemetry(settings.mqtt, settings.station) if settings.mqtt.enabled else None
    # So does a learned model made for another tank, fluid or dt.
    learned = load_learned_model(settings)
    notifier = Notifier()
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    if install_signals:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        loop.add_signal_handler(signal.SIGUSR2, _log_tasks)
    settings.paths.state_dir.mkdir(parents=True, exist_ok=True)
    settings.paths.data_dir.mkdir(parents=True, exist_ok=True)

    journal = AsyncJournal(Journal.in_state_dir(settings.paths.state_dir, limits=settings.limits))
    live = _live_view(settings)
    recorder = Recorder(settings.paths.data_dir,
                        flush_interval_s=settings.recorder.flush_interval_s,
                        queue_bytes=settings.recorder.queue_mib * 2**20,
                        tap=None if live is None else live.offer)
    context = zmq.asyncio.Context()
    tasks: list[asyncio.Task[Any]] = []
    try:
        await _recover(journal, recorder)
        sockets = open_sockets(context, settings.api)
        router = sockets.router
        events = (EventPublisher(sockets.pub) if telemetry is None
                  else FanOutPublisher(sockets.pub, telemetry))
        async with open_station(settings) as station:
            monitor = SettleMonitor() if station.camera is not None else None
            pump = None
            if station.camera is not None:
                pump = FramePump(station.camera, station.extractor)
                pump.attach(monitor)  # type: ignore[arg-type]
                pump.attach(EtaPublisher(events))
            publish = reporting(notifier, events.publish)
            ctx = _trial_context(settings, station, recorder, publish, monitor, pump, learned)
            reports = (CampaignReports(settings.paths.state_dir, settings.paths.data_dir)
                       if settings.report.on_campaign_end else None)
            engine = RunEngine(journal, ctx, publish, on_campaign_end=reports)
            handlers = Handlers(journal, engine, model=ctx.model, limits=settings.limits,
                                workspace=settings.scheduler.workspace, events=events)
            server = ApiServer(handlers, router, guard=sockets.guard,
                               max_request_bytes=settings.api.max_request_bytes)
            tasks = [asyncio.create_task(server.serve_forever(), name="api"),
                     asyncio.create_task(engine.run_forever(), name="engine")]
            if notifier.watchdog_interval_s is not None:
                tasks.append(asyncio.create_task(notifier.watchdog(), name="watchdog"))
            if pump is not None:
                tasks.append(asyncio.create_task(pump.run(), name="frames"))
            if telemetry is not None:
                telemetry.publish_state({"state": engine.state, "reason": engine.reason})
                tasks.append(asyncio.create_task(telemetry.run(), name="mqtt"))
            if settings.scheduler.autostart:
                await engine.start()
            notifier.ready()
            if started is not None:
                started.set_result(station)
            log.info("daemon.ready", api=settings.api.endpoint,
                     events=settings.api.events_endpoint, simulated=settings.simulated)
            stopped = asyncio.create_task(stop.wait())
            done, _ = await asyncio.wait([stopped, *tasks], return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                if task is not stopped and task.exception() is not None:
                    raise task.exception()  # type: ignore[misc]
            notifier.stopping()
            log.info("daemon.stopping")
            await engine.shutdown("daemon stopping")
            if telemetry is not None:
                await telemetry.close()
            # A task that failed while the daemon stopped (the engine concluding the aborted trial,
            # say) is reported, and the exit code says so: systemd and the operator must see it.
            failures = await _cancel(tasks)
            for name, error in failures:
                log.error("daemon.task_failed", task=name, error=repr(error), exc_info=error)
            if pump is not None:
                pump.close()
            if reports is not None:
                await reports.wait()
        await recorder.shutdown()
        sockets.close()
        return 1 if failures else 0
    finally:
        await _cancel(tasks)
        # destroy, not term: after a failure the API's sockets are still open, and term() would
        # wait for them forever (the process would hang instead of exiting for systemd).
        context.destroy(linger=0)
        journal.close()
        if live is not None:
            live.close()
        notifier.close()


def _live_view(settings: Settings) -> LiveView | None:
    """The Foxglove live view, serving from now on, if `live.enabled`."""
    if not settings.live.enabled:
        return None
    live = LiveView(settings.live, name=f"labd {settings.station}")
    live.start()
    log.info("live.serving", host=settings.live.host, port=live.port,
             image_rate_hz=settings.live.image_rate_hz)
    return live


def _log_tasks() -> None:
    """SIGUSR2: log where every asyncio task is waiting (for a daemon that seems stuck)."""
    for task in asyncio.all_tasks():
        stack = io.StringIO()
        task.print_stack(limit=8, file=stack)
        log.warning("daemon.task", task=task.get_name(), stack=stack.getvalue())


async def _cancel(tasks: list[asyncio.Task[Any]]) -> list[tuple[str, Exception]]:
    """Cancel `tasks` and wait for them; returns those that had failed, by name."""
    for task in tasks:
        task.cancel()
    if not tasks:
        return []
    # wait() leaves a cancellation of the caller itself to propagate, where awaiting each task
    # and catching CancelledError could not tell it from the task's own.
    await asyncio.wait(tasks)
    return [(task.get_name(), error) for task in tasks
            if not task.cancelled() and isinstance(error := task.exception(), Exception)]


def main(settings: Settings) -> int:
    configure_logging(settings.log.level, json=settings.log.json_lines)
    # systemd's watchdog kills a hung daemon with SIGABRT: the journal then shows every
    # thread's stack, i.e. where it hung.
    faulthandler.enable()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    return asyncio.run(run_daemon(settings))
