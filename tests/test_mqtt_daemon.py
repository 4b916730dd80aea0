"""MQTT telemetry through the real daemon (`python -m labd run` in simulation): the broker is
killed mid-campaign and comes back, the campaign completes regardless, telemetry resumes, and
the last will marks the station offline when the daemon itself is killed."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.daemon_helpers import QUICK_POLICY, item_states, quick_recipe, running, wait_for
from tests.mqtt_broker import Broker, Listener, Received, started_broker

pytestmark = pytest.mark.slow

FINAL = {"done", "failed", "aborted", "interrupted"}
STATION = "e2e"
CAMPAIGN_S = 180.0


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    with started_broker(tmp_path / "broker") as broker:
        yield broker


def mqtt_env(broker: Broker) -> dict[str, str]:
    return {"LABD_STATION": STATION, "LABD_MQTT__ENABLED": "true",
            "LABD_MQTT__HOST": "127.0.0.1", "LABD_MQTT__PORT": str(broker.port),
            "LABD_MQTT__KEEPALIVE_S": "2", "LABD_MQTT__RECONNECT_MIN_S": "0.1",
            "LABD_MQTT__RECONNECT_MAX_S": "0.5"}


def trial_event(event: str, item_id: int | None = None):
    def matches(message: Received) -> bool:
        return (message.topic == f"labd/{STATION}/trial" and message.body["event"] == event
                and (item_id is None or message.body["item_id"] == item_id))
    return matches


def test_a_broker_crash_mid_campaign_leaves_the_campaign_alone(
        tmp_path: Path, broker: Broker) -> None:
    recipes = [quick_recipe(f"mqtt-{n}", distance=0.1 if n % 2 else 0.12) for n in range(4)]
    with Listener(broker.port, f"labd/{STATION}/#") as before, \
            running(tmp_path / "daemon", **mqtt_env(broker)) as (daemon, client):
        before.wait(lambda m: m.topic.endswith("/state") and m.body["online"])
        ids = client.add(recipes=recipes, name="mqtt", policy=QUICK_POLICY)["item_ids"]
        before.wait(trial_event("started", ids[0]), timeout_s=60)
        broker.kill()  # mid-trial
        wait_for(lambda: item_states(client, ids)[0] in FINAL, CAMPAIGN_S, "trial 1", daemon)
        not_started = [i for i, state in zip(ids, item_states(client, ids), strict=True)
                       if state == "queued"]
        broker.start()
        with Listener(broker.port, f"labd/{STATION}/#") as after:
            wait_for(lambda: set(item_states(client, ids)) <= FINAL, CAMPAIGN_S,
                     "the campaign", daemon)
            states = item_states(client, ids)
            state = after.wait(lambda m: m.topic.endswith("/state") and m.body["online"])
            finished = [after.wait(trial_event("finished", i)) for i in not_started]
            eta = after.wait(lambda m: m.topic.endswith("/eta"))
            # Killed without a goodbye: the broker publishes the daemon's last will.
            daemon.signal(signal.SIGKILL)
            daemon.wait()
            will = after.wait(lambda m: m.topic.endswith("/state") and not m.body["online"])

    assert states == ["done"] * len(ids), daemon.log_tail()
    assert before.received("/trial")[0].qos == 1
    assert state.body["station"] == STATION and "dropped" in state.body
    assert not_started, "the campaign should still have had queued trials at the restart"
    assert all(m.body["status"] == "done" and m.qos == 1 for m in finished)
    assert eta.qos == 0 and isinstance(eta.body["eta_m"], float)
    assert will.body["state"] == "offline" and will.body["reason"] == "connection lost"


def test_a_stopped_daemon_leaves_a_retained_offline_state(
        tmp_path: Path, broker: Broker) -> None:
    with Listener(broker.port, f"labd/{STATION}/state") as listener:
        with running(tmp_path / "daemon", **mqtt_env(broker)) as (daemon, _):
            listener.wait(lambda m: m.body["online"] and m.body["state"] == "running")
            # SIGTERM: a clean disconnect, which fires no will; the daemon says goodbye itself.
            assert daemon.stop() == 0
        stopped = listener.wait(lambda m: not m.body["online"])
    assert (stopped.body["state"], stopped.body["reason"]) == ("offline", "stopped")
    with Listener(broker.port, f"labd/{STATION}/state") as late:
        retained = late.wait(lambda m: True)
    assert retained.retain and retained.body == stopped.body
