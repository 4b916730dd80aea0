"""What hostile testing found (issue 12), through the real daemon process and its socket: each
request here once crashed the daemon, or was accepted and failed later where it could not be
helped. Each is now refused at the door or fails only its own trial."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

import pytest
import zmq

from labd.api.client import RemoteError
from labd.api.protocol import ErrorCode
from labd.journal import Journal
from plans.campaign import CampaignPolicy, RetryPolicy
from tests.daemon_helpers import QUICK_POLICY, quick_recipe, running, wait_for

pytestmark = pytest.mark.slow


def refusal(call: Any) -> RemoteError:
    with pytest.raises(RemoteError) as info:
        call()
    return info.value


def raw_call(endpoint: str, request: dict[str, Any]) -> dict[str, Any]:
    """One request exactly as given (the Client would not send a malformed one)."""
    with zmq.Context.instance().socket(zmq.REQ) as socket:
        socket.setsockopt(zmq.LINGER, 0)
        socket.connect(endpoint)
        socket.send(json.dumps(request).encode())
        assert socket.poll(30_000), "no reply"
        return json.loads(socket.recv())


def without_schema(recipe_json: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in recipe_json.items() if k != "schema"}


def test_requests_that_would_fail_later_are_refused_at_the_door(tmp_path: Path) -> None:
    recipe = quick_recipe("fine")
    # 0.7 m fits the limits (0.8 m from the start pose) but not the ±0.31 m workspace.
    too_long = quick_recipe("too-long", distance=0.7, duration=2.0)
    with running(tmp_path, LABD_SCHEDULER__AUTOSTART="false") as (daemon, client):
        for name in ("..", ".", "-", "._-"):
            error = refusal(lambda n=name: client.add(recipe=recipe, name=n))
            assert error.code == ErrorCode.INVALID_PARAMS
            assert "name" in error.message and "letter or digit" in error.message

        error = refusal(lambda: client.add(recipe=too_long, policy=QUICK_POLICY))
        assert error.code == ErrorCode.INVALID_PARAMS
        assert "spans 0.700 m" in error.message and "0.620 m long" in error.message
        assert error.data[0]["loc"] == "recipe"
        error = refusal(lambda: client.add(recipes=[recipe, too_long]))
        assert error.data[0]["loc"] == "recipes[1]"
        verdict = client.call("recipe.validate", {"recipe": json.loads(too_long.to_json())})
        assert not verdict["valid"] and "spans 0.700 m" in verdict["errors"][0]["msg"]

        # params: null is not "no params", and a recipe must say what format it is.
        reply = raw_call(daemon.endpoint, {"jsonrpc": "2.0", "id": 1, "method": "status",
                                           "params": None})
        assert reply["error"]["code"] == ErrorCode.INVALID_PARAMS
        assert "params" in reply["error"]["message"] and "null" in reply["error"]["message"]
        bare = without_schema(json.loads(recipe.to_json()))
        for method, params in (("queue.add", {"recipe": bare}), ("plan.preview", {"recipe": bare})):
            error = refusal(lambda m=method, p=params: client.call(m, p))
            assert error.code == ErrorCode.INVALID_PARAMS and "schema" in error.message, method
        verdict = client.call("recipe.validate", {"recipe": bare})
        assert not verdict["valid"] and "labd.recipe/1" in verdict["errors"][0]["msg"]

        assert client.call("queue.list")["items"] == []  # nothing refused was queued
        assert daemon.process is not None and daemon.process.poll() is None


def test_a_trial_that_cannot_be_named_fails_alone_and_the_daemon_stays_up(
        tmp_path: Path) -> None:
    # A journal written before names were checked at the door holds a campaign called "..":
    # its trial cannot get a file, which once made the daemon exit at every start (a crash
    # loop under Restart=on-failure). Now that trial fails, is not retried, and the next runs.
    state = tmp_path / "state"
    state.mkdir(parents=True)
    policy = CampaignPolicy(alternate=True, settle=QUICK_POLICY.settle,
                            retry=RetryPolicy(max_attempts=3, backoff_s=0))
    with Journal.in_state_dir(state) as journal:
        bad = journal.add_recipe(quick_recipe("bad-folder"), name="old", policy=policy)
        good = journal.add_recipe(quick_recipe("good"), name="new", policy=policy)
    with sqlite3.connect(state / "labd.db") as db:
        db.execute("UPDATE campaigns SET name = '..' WHERE id = ?", (bad.campaign_id,))

    with running(tmp_path) as (daemon, client):
        def state_of(item_id: int) -> str:
            return client.call("queue.get", {"id": item_id})["item"]["state"]

        wait_for(lambda: state_of(good.item_ids[0]) == "done", 90, "the good trial", daemon)
        detail = client.call("queue.get", {"id": bad.item_ids[0]})
        assert detail["item"]["state"] == "failed"
        assert len(detail["results"]) == 1, "a failure that would repeat is not retried"
        assert "cannot record the trial" in detail["results"][0]["error"]
        status = client.call("status")
        assert status["run"]["state"] == "running", status["run"]
        assert daemon.process is not None and daemon.process.poll() is None


def test_an_oversized_request_is_answered_up_to_the_documented_size(tmp_path: Path) -> None:
    limit = 64 * 1024
    with running(tmp_path, LABD_API__MAX_REQUEST_BYTES=str(limit),
                 LABD_SCHEDULER__AUTOSTART="false") as (daemon, client):
        padding = "x" * (2 * limit)
        request = {"jsonrpc": "2.0", "id": 7, "method": "status", "params": {"pad": padding}}
        reply = raw_call(daemon.endpoint, request)
        assert reply["error"]["code"] == ErrorCode.PAYLOAD_TOO_LARGE
        assert f"limit of {limit} bytes" in reply["error"]["message"]
        # Past 4 × the limit ZeroMQ drops the frame and the connection unread (README): no
        # reply, and the daemon carries on for everyone else.
        with zmq.Context.instance().socket(zmq.REQ) as socket:
            socket.setsockopt(zmq.LINGER, 0)
            socket.connect(daemon.endpoint)
            socket.send(b"x" * (4 * limit + 1))
            assert not socket.poll(1000)
        assert client.call("status")["run"]["state"] == "idle"


def test_a_good_name_with_no_usable_characters_still_records(tmp_path: Path) -> None:
    # The recipe name is free text: "---" sanitises to nothing, so the file takes a fallback.
    with running(tmp_path) as (daemon, client):
        added = client.add(recipe=quick_recipe("---"), name="dashes", policy=QUICK_POLICY)
        item = added["item_ids"][0]
        wait_for(lambda: client.call("queue.get", {"id": item})["item"]["state"] == "done", 90,
                 "the trial", daemon)
        path = Path(client.call("queue.get", {"id": item})["results"][-1]["file_path"])
        assert path.exists() and path.name.endswith("_recipe.mcap")
        assert path.parent == daemon.data_dir / "dashes"
