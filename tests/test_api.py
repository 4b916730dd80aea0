"""The API over real ZeroMQ sockets on loopback: every method, REQ and DEALER clients, events,
the payload cap, and fuzzed requests that must neither change the journal nor stop the server.

The server runs in its own thread and event loop, as in the daemon; the tests are its clients.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zmq
import zmq.asyncio
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labd.api import (
    ApiConfig,
    ApiServer,
    Client,
    ErrorCode,
    EventPublisher,
    Handlers,
    RemoteError,
    Subscriber,
    Topic,
    bound_endpoint,
    open_sockets,
)
from labd.api.client import add_params
from labd.config import Settings
from labd.control import RunStateError
from labd.journal import AsyncJournal, Journal, TrialResult
from plans.campaign import Campaign, CampaignPolicy
from plans.recipe import Recipe

EXAMPLE = Path(__file__).resolve().parents[1] / "recipes" / "examples" / "cycloidal-1200ms.json"
BASE = Recipe.load(EXAMPLE)
CAP = 256 * 1024
SETTINGS = Settings()


def recipe(name: str) -> Recipe:
    return BASE.model_copy(update={"name": name})


def recipe_json(name: str = "r") -> dict[str, Any]:
    return recipe(name).model_dump(mode="json", by_alias=True)


class RecordingControl:
    """A stand-in scheduler: a small state machine that records every call it gets."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.state = "idle"
        self.wakes = 0

    def wake(self) -> None:
        self.wakes += 1

    async def status(self) -> dict[str, Any]:
        return {"state": self.state, "calls": len(self.calls)}

    async def start(self) -> None:
        self.calls.append(("start", None))
        self.state = "running"

    async def stop_after_current(self) -> None:
        self.calls.append(("stop_after_current", None))
        self.state = "stopping"

    async def pause(self, immediate: bool) -> None:
        self.calls.append(("pause", immediate))
        self.state = "paused"

    async def resume(self) -> None:
        if self.state != "paused":
            raise RunStateError(f"cannot resume: the run is {self.state}, not paused")
        self.calls.append(("resume", None))
        self.state = "running"

    async def abort(self) -> None:
        self.calls.append(("abort", None))
        self.state = "idle"


class ServerThread:
    """The API server on an event loop in a background thread, bound to free loopback ports."""

    def __init__(self, state_dir: Path) -> None:
        self.state_dir = state_dir
        self.control = RecordingControl()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=asyncio.run, args=(self._main(),), daemon=True)
        self._thread.start()
        assert self._ready.wait(30), "server did not start"
        self.inspector = Journal.in_state_dir(state_dir, read_only=True)

    async def _main(self) -> None:
        context = zmq.asyncio.Context()
        config = ApiConfig(endpoint="tcp://127.0.0.1:*", events_endpoint="tcp://127.0.0.1:*",
                           max_request_bytes=CAP)
        sockets = open_sockets(context, config)
        router, pub = sockets.router, sockets.pub
        journal = AsyncJournal(Journal.in_state_dir(self.state_dir))
        self.events = EventPublisher(pub)
        handlers = Handlers(journal, self.control, model=SETTINGS.msd_model(),
                            limits=SETTINGS.limits, events=self.events)
        server = ApiServer(handlers, router, max_request_bytes=config.max_request_bytes)
        self.endpoint, self.events_endpoint = bound_endpoint(router), bound_endpoint(pub)
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        serving = asyncio.create_task(server.serve_forever())
        self._ready.set()
        await self._stop.wait()
        serving.cancel()
        await asyncio.gather(serving, return_exceptions=True)
        journal.close()
        router.close()
        pub.close()
        context.term()

    def publish(self, topic: str, body: dict[str, Any]) -> None:
        self.loop.call_soon_threadsafe(self.events.publish, topic, body)

    def stop(self) -> None:
        self.inspector.close()
        self.loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30)
        assert not self._thread.is_alive()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    running = ServerThread(tmp_path_factory.mktemp("state"))
    yield running
    running.stop()


@pytest.fixture
def client(server: ServerThread) -> Iterator[Client]:
    with Client(server.endpoint, timeout_s=30) as c:
        c.call("queue.clear")
        yield c


class Raw:
    """A DEALER that sends arbitrary frames and reads raw replies."""

    def __init__(self, endpoint: str) -> None:
        self.socket = zmq.Context.instance().socket(zmq.DEALER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.connect(endpoint)

    def exchange(self, *frames: bytes) -> dict[str, Any]:
        self.socket.send_multipart([b"", *frames])
        assert self.socket.poll(30_000), "no reply"
        reply = self.socket.recv_multipart()
        assert reply[0] == b""
        return json.loads(reply[-1])

    def send_then_status(self, frames: list[bytes], marker: str) -> list[dict[str, Any]]:
        """Send `frames`, then a status call with id `marker`; return every reply up to and
        including the status reply (a notification gets none)."""
        self.socket.send_multipart(frames)
        status = {"jsonrpc": "2.0", "id": marker, "method": "status"}
        self.socket.send_multipart([b"", json.dumps(status).encode()])
        replies = []
        while True:
            assert self.socket.poll(30_000), "server stopped answering"
            replies.append(json.loads(self.socket.recv_multipart()[-1]))
            if replies[-1].get("id") == marker:
                return replies

    def close(self) -> None:
        self.socket.close()


def request(method: str, params: Any = None, request_id: Any = 1) -> bytes:
    message: dict[str, Any] = {"jsonrpc": "2.0", "id": request_id, "method": method}
    if params is not None:
        message["params"] = params
    return json.dumps(message).encode()


def error_code(call: Any) -> int:
    with pytest.raises(RemoteError) as info:
        call()
    return info.value.code


# -- methods ------------------------------------------------------------------------------------


def test_queue_add_list_get_and_history(server: ServerThread, client: Client) -> None:
    wakes = server.control.wakes
    one = client.add(recipe=recipe("one"))
    assert server.control.wakes == wakes + 1  # queue.add wakes the run engine
    many = client.add(recipes=[recipe("two"), recipe("three")], name="pair",
                      policy=CampaignPolicy(repeat=2))
    campaign = Campaign(name="night", recipes=[recipe("four")])
    night = client.add(campaign=campaign)
    assert len(one["item_ids"]) == 1 and len(many["item_ids"]) == 4
    listed = client.call("queue.list")["items"]
    assert [i["recipe_name"] for i in listed] == ["one", "two", "three", "two", "three", "four"]
    assert [i["position"] for i in listed] == list(range(6))
    assert {i["campaign"] for i in listed} == {"adhoc", "pair", "night"}

    detail = client.call("queue.get", {"id": night["item_ids"][0], "include_recipe": True})
    assert detail["item"]["state"] == "queued" and detail["campaign"]["name"] == "night"
    assert Recipe.model_validate(detail["recipe"]) == recipe("four")
    assert detail["results"] == []

    page = client.call("history.list", {"limit": 2})
    assert [e["event"] for e in page["entries"]] == ["campaign.added", "campaign.added"]
    older = client.call("history.list", {"limit": 100, "before_id": page["next_before_id"]})
    assert all(e["id"] < page["next_before_id"] for e in older["entries"])
    assert server.inspector.counts()["queued"] == 6


def cycloid(duration_s: float, distance_m: float) -> Recipe:
    t = np.arange(round(duration_s / BASE.dt) + 1) * BASE.dt
    w = 2 * np.pi / duration_s
    s = distance_m * (t / duration_s - np.sin(w * t) / (2 * np.pi))
    v = distance_m / duration_s * (1 - np.cos(w * t))
    a = distance_m * w / duration_s * np.sin(w * t)
    return Recipe.from_arrays(f"cycloid-{duration_s:g}s", s, v, a, dt=BASE.dt)


def test_a_large_recipe_below_the_cap_is_queued_intact(client: Client) -> None:
    big = cycloid(8.0, 0.3)
    assert 100_000 < len(big.to_json()) < CAP
    (item_id,) = client.add(recipe=big)["item_ids"]
    stored = client.call("queue.get", {"id": item_id, "include_recipe": True})["recipe"]
    assert Recipe.model_validate(stored) == big


def test_queue_get_shows_results_the_scheduler_recorded(server: ServerThread,
                                                        client: Client) -> None:
    (item_id,) = client.add(recipe=recipe("measured"))["item_ids"]
    with Journal.in_state_dir(server.state_dir) as scheduler_side:
        claimed = scheduler_side.claim_next()
        assert claimed is not None and claimed.item_id == item_id
        scheduler_side.finish(item_id, TrialResult(status="done", peak_eta_measured_m=0.011,
                                                   peak_eta_predicted_m=0.0104))
    detail = client.call("queue.get", {"id": item_id})
    assert detail["item"]["state"] == "done"
    assert detail["results"][0]["peak_eta_measured_m"] == 0.011


def test_move_remove_clear(server: ServerThread, client: Client) -> None:
    ids = client.add(recipes=[recipe(n) for n in "abc"])["item_ids"]
    moved = client.call("queue.move", {"id": ids[2], "position": 0})
    assert moved["position"] == 0
    assert client.call("queue.remove", {"id": ids[0]})["state"] == "removed"
    assert [i["recipe_name"] for i in client.call("queue.list")["items"]] == ["c", "b"]
    assert client.call("queue.clear") == {"removed": 2}
    assert client.call("queue.list")["items"] == []
    assert error_code(lambda: client.call("queue.remove", {"id": ids[0]})) == ErrorCode.CONFLICT
    assert error_code(lambda: client.call("queue.get", {"id": 10**12})) == ErrorCode.NOT_FOUND


def test_run_control_methods_reach_the_scheduler(server: ServerThread, client: Client) -> None:
    server.control.calls.clear()
    assert client.call("queue.start")["state"] == "running"
    assert client.call("run.pause", {"immediate": True})["state"] == "paused"
    assert client.call("run.resume")["state"] == "running"
    assert client.call("run.pause")["state"] == "paused"
    client.call("run.resume")
    client.call("queue.stop")
    client.call("run.abort")
    assert server.control.calls == [("start", None), ("pause", True), ("resume", None),
                                    ("pause", False), ("resume", None),
                                    ("stop_after_current", None), ("abort", None)]
    conflict = pytest.raises(RemoteError, match="not paused")
    with conflict as info:
        client.call("run.resume")
    assert info.value.code == ErrorCode.CONFLICT
    status = client.call("status")
    assert status["run"]["state"] == "idle" and "queue" in status and "campaigns" in status


def test_recipe_validate_reports_the_bad_sample(client: Client) -> None:
    good = client.call("recipe.validate", {"recipe": recipe_json("ok")})
    assert good["valid"] and good["n_samples"] == BASE.n_samples
    assert good["a_peak_m_s2"] == pytest.approx(float(np.abs(BASE.arrays[2]).max()))
    bad = recipe_json("bad")
    bad["a"][40] = 9.0
    report = client.call("recipe.validate", {"recipe": bad})
    assert not report["valid"]
    assert "a[40]" in report["errors"][0]["msg"] and "a_max" in report["errors"][0]["msg"]


def test_plan_preview_matches_the_model(client: Client) -> None:
    preview = client.call("plan.preview", {"recipe": recipe_json(), "points": 50, "tail_s": 2.0})
    model = SETTINGS.msd_model()
    tail = np.zeros(round(2.0 / BASE.dt))
    eta = model.simulate(np.concatenate([BASE.arrays[2], tail]), BASE.dt)
    assert preview["peak_m"] == pytest.approx(np.abs(eta).max(), rel=1e-9)
    assert len(preview["t_s"]) == len(preview["eta_m"]) == 50
    assert preview["t_s"][-1] == pytest.approx((eta.size - 1) * BASE.dt)
    assert preview["eta_m"][-1] == pytest.approx(eta[-1], abs=1e-15)


def test_invalid_params_name_the_field(server: ServerThread, client: Client) -> None:
    client.add(recipes=[recipe("x"), recipe("y")])
    before = server.inspector.dump()
    bad = recipe_json("fast")
    bad["a"][12] = 50.0
    with pytest.raises(RemoteError) as info:
        client.call("queue.add", {"recipe": bad})
    assert info.value.code == ErrorCode.INVALID_PARAMS
    assert "recipe" in info.value.message and "a[12]" in info.value.message
    assert info.value.data[0]["loc"] == "recipe"

    with pytest.raises(RemoteError) as info:
        client.call("queue.move", {"id": 1, "position": "first"})
    assert info.value.code == ErrorCode.INVALID_PARAMS
    assert info.value.data == [{"loc": "position", "msg": "Input should be a valid integer",
                                "type": "int_type"}]

    with pytest.raises(RemoteError, match="exactly one of recipe, recipes or campaign"):
        client.call("queue.add", {"recipe": recipe_json(), "recipes": [recipe_json()]})
    with pytest.raises(RemoteError, match="immediate"):
        client.call("run.pause", {"immediate": "yes"})
    with pytest.raises(RemoteError, match="unknown_key"):
        client.call("status", {"unknown_key": 1})
    assert error_code(lambda: client.call("queue.explode")) == ErrorCode.METHOD_NOT_FOUND
    assert error_code(lambda: client.call("queue.move", {"id": 1, "position": -1})) == \
        ErrorCode.INVALID_PARAMS
    assert error_code(lambda: client.call("queue.get", {"id": 2**70})) == \
        ErrorCode.INVALID_PARAMS
    assert server.inspector.dump() == before


def test_deeply_nested_params_are_refused_cleanly(server: ServerThread, client: Client) -> None:
    before = server.inspector.dump()
    raw = Raw(server.endpoint)
    try:
        for depth in (600, 5000):
            deep = recipe_json("deep")
            deep_meta = '{"k":' * depth + "1" + "}" * depth
            text = json.dumps({"jsonrpc": "2.0", "id": depth, "method": "queue.add",
                               "params": {"recipe": deep}})
            text = text.replace('"meta": {', f'"meta": {{"deep": {deep_meta}, ', 1)
            reply = raw.exchange(text.encode())
            assert reply["error"]["code"] in (ErrorCode.PARSE_ERROR, ErrorCode.INVALID_PARAMS)
            assert len(reply["error"]["message"]) < 1000
    finally:
        raw.close()
    assert server.inspector.dump() == before


# -- transports and framing ---------------------------------------------------------------------


def test_a_req_client_works(server: ServerThread) -> None:
    socket = zmq.Context.instance().socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    socket.connect(server.endpoint)
    try:
        socket.send(request("status", request_id="req-1"))
        assert socket.poll(30_000)
        reply = json.loads(socket.recv())
        assert reply["jsonrpc"] == "2.0" and reply["id"] == "req-1" and "run" in reply["result"]
    finally:
        socket.close()


def test_a_dealer_without_the_empty_delimiter_works(server: ServerThread) -> None:
    raw = Raw(server.endpoint)
    try:
        raw.socket.send(request("status", request_id=7))
        assert raw.socket.poll(30_000)
        (frame,) = raw.socket.recv_multipart()
        assert json.loads(frame)["id"] == 7
    finally:
        raw.close()


def test_framing_and_envelope_errors(server: ServerThread) -> None:
    raw = Raw(server.endpoint)
    try:
        cases = [
            ((b"not json",), ErrorCode.PARSE_ERROR, None),
            ((b"\xff\xfe{}",), ErrorCode.PARSE_ERROR, None),
            ((b'{"jsonrpc":"2.0","id":1,"method":"status","params":{"x":NaN}}',),
             ErrorCode.PARSE_ERROR, None),
            ((b'{"jsonrpc":"2.0","id":1,"method":"queue.move",'
              b'"params":{"id":1,"position":1e999}}',), ErrorCode.PARSE_ERROR, None),
            ((b"[" * 100_000,), ErrorCode.PARSE_ERROR, None),
            ((b"[]",), ErrorCode.INVALID_REQUEST, None),
            ((b"42",), ErrorCode.INVALID_REQUEST, None),
            ((b'{"jsonrpc":"1.0","id":3,"method":"status"}',), ErrorCode.INVALID_REQUEST, 3),
            ((b'{"jsonrpc":"2.0","id":true,"method":"status"}',),
             ErrorCode.INVALID_REQUEST, None),
            ((request("status", [1, 2], request_id="p"),), ErrorCode.INVALID_PARAMS, "p"),
            ((b"{}", b"{}"), ErrorCode.INVALID_REQUEST, None),
            ((), ErrorCode.INVALID_REQUEST, None),
        ]
        for frames, code, request_id in cases:
            reply = raw.exchange(*frames)
            assert reply["error"]["code"] == code, (frames[:1], reply)
            assert reply["id"] == request_id
        assert "batch" in raw.exchange(b"[{}]")["error"]["message"]
    finally:
        raw.close()


def test_the_payload_cap(server: ServerThread, client: Client) -> None:
    before = server.inspector.dump()
    padding = "x" * CAP
    raw = Raw(server.endpoint)
    try:
        reply = raw.exchange(request("queue.add", {"recipe": recipe_json(), "pad": padding}))
        assert reply["error"]["code"] == ErrorCode.PAYLOAD_TOO_LARGE
        assert str(CAP) in reply["error"]["message"]
        assert reply["error"]["data"]["limit"] == CAP
        huge_array = b'{"jsonrpc":"2.0","id":1,"method":"queue.add","params":{"recipes":[' + \
            b"0," * CAP + b"0]}}"
        assert raw.exchange(huge_array)["error"]["code"] == ErrorCode.PAYLOAD_TOO_LARGE
    finally:
        raw.close()
    # Past the hard limit ZeroMQ drops the peer unread; the server carries on for everyone else.
    flood = Raw(server.endpoint)
    try:
        flood.socket.send_multipart([b"", b" " * (5 * CAP)])
        assert not flood.socket.poll(300)
    finally:
        flood.close()
    assert client.call("status")["run"] is not None
    assert server.inspector.dump() == before


def test_events_reach_a_subscriber(server: ServerThread, client: Client) -> None:
    with Subscriber(server.events_endpoint, topics=["trial.", "queue"]) as subscriber:
        # PUB drops what is sent before the subscription arrives: send until one gets through.
        received = None
        for attempt in range(200):
            server.publish(Topic.TRIAL_FINISHED, {"item_id": 5, "peak_eta_m": float("nan"),
                                                  "attempt": attempt})
            received = subscriber.receive(timeout_s=0.05)
            if received is not None:
                break
        assert received is not None
        assert received.topic == "trial.finished"
        assert received.body["item_id"] == 5 and received.body["peak_eta_m"] is None
        assert received.body["topic"] == "trial.finished" and received.body["at"] > 0
        while subscriber.receive(timeout_s=0.2) is not None:
            pass

        server.publish(Topic.ETA, {"eta_m": [0.001]})  # not subscribed: filtered out
        added = client.add(recipe=recipe("announced"))
        event = subscriber.receive(timeout_s=30)
        assert event is not None and event.topic == "queue"
        assert event.body["change"] == "added" and event.body["item_ids"] == added["item_ids"]


# -- fuzzing ------------------------------------------------------------------------------------

METHODS = ["status", "queue.add", "queue.list", "queue.get", "queue.remove", "queue.move",
           "queue.clear", "queue.start", "queue.stop", "run.pause", "run.resume", "run.abort",
           "history.list", "recipe.validate", "plan.preview", "results.list", "results.summary"]
MUTATING = {"queue.add", "queue.remove", "queue.move", "queue.clear"}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                               max_size=5),
    max_leaves=20)


def mangled_recipe() -> st.SearchStrategy[dict[str, Any]]:
    """A real recipe with one field replaced by junk, or one sample set to a bad number."""
    def mangle(key: str, junk: Any) -> dict[str, Any]:
        body = recipe_json("fuzz")
        body[key] = junk
        return body

    keys = st.sampled_from(["s", "v", "a", "dt", "name", "settle_s", "meta", "schema", "extra"])
    return st.builds(mangle, keys, json_values | st.lists(st.floats(), max_size=400))


params_strategy = st.one_of(
    json_values,
    st.dictionaries(st.sampled_from(["id", "position", "recipe", "recipes", "campaign",
                                     "states", "limit", "immediate", "campaign_id", "points"]),
                    json_values | st.integers(min_value=-2**70, max_value=2**70), max_size=3),
    st.fixed_dictionaries({"recipe": mangled_recipe()}),
    st.fixed_dictionaries({"recipes": st.lists(mangled_recipe(), min_size=1, max_size=3)}),
)

requests_strategy = st.fixed_dictionaries(
    {"jsonrpc": st.sampled_from(["2.0", "2.0", "2.0", "1.0", 2])},
    optional={"method": st.sampled_from(METHODS) | st.text(max_size=30),
              "params": params_strategy,
              "id": st.integers() | st.text(max_size=10) | st.none() | st.booleans()
              | st.floats(allow_nan=False)},
)


def encode(message: Any, nan_token: str | None) -> bytes:
    text = json.dumps(message)
    if nan_token and '": ' in text:
        # Put a NaN/Infinity token where a value starts: valid to Python's json, not to JSON.
        head, _, tail = text.partition('": ')
        text = f'{head}": {nan_token}, "_": {tail}'
    return text.encode()


frames_strategy = st.one_of(
    st.binary(max_size=300).map(lambda b: [b"", b]),
    st.builds(encode, requests_strategy, st.sampled_from([None, "NaN", "Infinity", "-Infinity"]))
    .map(lambda b: [b"", b]),
    st.builds(lambda n, method: [b"", request(method, {"id": [0] * n, "recipes": [[1.5] * n]})],
              st.integers(0, 20_000), st.sampled_from(METHODS)),
    st.lists(st.binary(max_size=40), min_size=1, max_size=4),
)


def _is_mutating_notification(frame: bytes) -> bool:
    try:
        message = json.loads(frame)
    except ValueError:
        return False
    return (isinstance(message, dict) and "id" not in message
            and message.get("method") in MUTATING)


@pytest.mark.slow
@settings(max_examples=400, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(frames=frames_strategy)
def test_fuzzed_requests_never_change_state_or_stop_the_server(
        server: ServerThread, frames: list[bytes]) -> None:
    raw = Raw(server.endpoint)
    try:
        with Client(server.endpoint) as setup:
            if not setup.call("queue.list")["items"]:
                setup.add(recipes=[recipe("kept-1"), recipe("kept-2")])
        before = server.inspector.dump()
        replies = raw.send_then_status(frames, marker="fuzz-status")
        assert "result" in replies[-1], replies[-1]
        changed = False
        for reply in replies[:-1]:
            assert reply["jsonrpc"] == "2.0"
            if "error" in reply:
                assert reply["error"]["code"] in set(ErrorCode), reply
                assert isinstance(reply["error"]["message"], str) and reply["error"]["message"]
            else:
                changed = True
        sent = b"".join(frames)
        # A valid notification (no id) gets no reply but is carried out, as JSON-RPC says.
        changed = changed or _is_mutating_notification(frames[-1])
        if not (changed and any(method.encode() in sent for method in MUTATING)):
            assert server.inspector.dump() == before
    finally:
        raw.close()


def test_a_successful_mutation_is_what_the_fuzz_check_would_see(server: ServerThread,
                                                                 client: Client) -> None:
    # The fuzz test's comparison is meaningful: a real change shows up in the dump.
    before = server.inspector.dump()
    client.call("queue.add", add_params(recipe=recipe("changes-state")))
    assert server.inspector.dump() != before


def test_a_call_with_no_daemon_fails_in_time_and_says_so(tmp_path: Path) -> None:
    # Nothing listens there: the request is not queued for later, the call fails within its
    # timeout naming the endpoint (a CLI user sees "is labd running there …").
    endpoint = f"ipc://{tmp_path / 'nobody.sock'}"
    with Client(endpoint, timeout_s=0.2) as client, pytest.raises(TimeoutError) as failed:
        client.call("status")
    assert f"no connection to {endpoint}" in str(failed.value)


def test_a_learning_campaign_is_planned_at_the_door_and_a_bad_learn_table_refused(
        server: ServerThread, client: Client) -> None:
    added = client.call("queue.add", {"campaign": {
        "name": "learn", "policy": {"learn": {"target": "time", "eta_max": 0.005, "trials": 3},
                                    "settle": {"threshold_m": 0.0001}}}})
    assert len(added["item_ids"]) == 3
    recipes = [client.call("queue.get", {"id": i, "include_recipe": True})["recipe"]
               for i in added["item_ids"]]
    assert {r["name"] for r in recipes} == {"learn-1"}  # the first plan, re-planned as it goes
    assert Recipe.model_validate(recipes[0]).duration == pytest.approx(1.272)

    before = server.inspector.dump()
    for learn, field, limit in [({"trials": 500}, "campaign.policy.learn.trials", "50"),
                                ({"eta_max": -1.0}, "campaign.policy.learn.eta_max", "0"),
                                ({"distance": 5.0}, "campaign.policy.learn.distance", "2")]:
        with pytest.raises(RemoteError) as info:
            client.call("queue.add", {"campaign": {"name": "bad", "policy": {
                "learn": learn, "settle": {"threshold_m": 0.0001}}}})
        assert info.value.code == ErrorCode.INVALID_PARAMS
        assert field in info.value.message and limit in info.value.message, info.value.message
    still = {"threshold_m": 0.0001}
    with pytest.raises(RemoteError, match=r"campaign.policy: .*settle.threshold_m = 0.0005 m must "
                       r"be at most 0.000125 m"):
        client.call("queue.add", {"campaign": {"name": "bad", "policy": {
            "learn": {}, "settle": {"threshold_m": 0.0005}}}})
    with pytest.raises(RemoteError, match=r"campaign\.recipes must be empty"):
        client.call("queue.add", {"campaign": {"name": "bad", "recipes": [recipe_json()],
                                               "policy": {"learn": {}, "settle": still}}})
    with pytest.raises(RemoteError, match=r"policy\.learn needs a campaign"):
        client.call("queue.add", {"recipes": [recipe_json()],
                                  "policy": {"learn": {}, "settle": still}})
    with pytest.raises(RemoteError, match="no first plan"):  # 0.6 m in 0.2 s: beyond a_max
        client.call("queue.add", {"campaign": {"name": "bad", "policy": {"learn": {
            "target": "slosh", "duration": 0.2, "trials": 2}, "settle": still}}})
    assert server.inspector.dump() == before


def test_other_clients_are_answered_while_a_learning_campaign_is_planned(
        server: ServerThread, client: Client, monkeypatch: pytest.MonkeyPatch) -> None:
    """The first plan (1–3 s) holds up only the queue's lane: a status, a queue.list and a pause
    from another client are answered while it is being made, and a queue.add validated meanwhile
    lands after the learning campaign, in the order the two were validated."""
    import labd.api.handlers as handlers
    import labd.scheduler.learning as learning

    planning, release, validated = threading.Event(), threading.Event(), threading.Event()
    first_plan, validate = learning.first_plan, handlers.validate_params

    def held_first_plan(*args: Any) -> Recipe:
        planning.set()
        assert release.wait(120), "the test never released the plan"
        return first_plan(*args)

    def noting_validate(model: Any, params: Any, limits: Any) -> Any:
        checked = validate(model, params, limits)
        if isinstance(params, dict) and params.get("name") == "after":
            validated.set()
        return checked

    def add(params: dict[str, Any]) -> Any:
        with Client(server.endpoint, timeout_s=120) as own:
            return own.call("queue.add", params)

    monkeypatch.setattr(learning, "first_plan", held_first_plan)
    monkeypatch.setattr(handlers, "validate_params", noting_validate)
    learn = {"campaign": {"name": "held", "policy": {
        "learn": {"target": "time", "eta_max": 0.005, "trials": 2},
        "settle": {"threshold_m": 0.0001}}}}
    state = server.control.state
    with ThreadPoolExecutor(2) as pool, Client(server.endpoint, timeout_s=30) as other:
        held = pool.submit(add, learn)
        try:
            assert planning.wait(60), "the first plan never started"
            assert other.call("status")["queue"].get("queued", 0) == 0
            assert other.call("queue.list")["items"] == []
            assert other.call("run.pause", {"immediate": False})["state"] == "paused"
            after = pool.submit(add, add_params(recipe=recipe("after"), name="after"))
            assert validated.wait(60), "the second queue.add never reached the handlers"
            assert not held.done()  # all of the above was answered while the plan waited
        finally:
            release.set()
            server.control.state = state
        first, second = held.result(120), after.result(120)
    listed = client.call("queue.list")["items"]
    assert [i["id"] for i in listed] == [*first["item_ids"], *second["item_ids"]]
    assert [i["recipe_name"] for i in listed] == ["held-1", "held-1", "after"]
