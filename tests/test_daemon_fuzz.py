"""Hypothesis-fuzzed requests against the real daemon process: nothing a client sends changes
the queue or stops the daemon from answering."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.daemon_helpers import quick_recipe, running

pytestmark = pytest.mark.slow

# Not queue.start or run.resume: they start trials, which change the queue later, on their own.
METHODS = ["status", "queue.add", "queue.list", "queue.get", "queue.remove", "queue.move",
           "queue.clear", "queue.stop", "run.pause", "run.abort", "history.list",
           "recipe.validate", "plan.preview", "no.such.method"]
CHANGING = {"queue.add", "queue.remove", "queue.move", "queue.clear"}
EVERY_STATE = ["queued", "running", "done", "failed", "aborted", "interrupted", "removed"]

json_leaf = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False)
             | st.text(max_size=20))
json_value = st.recursive(json_leaf, lambda inner: st.lists(inner, max_size=4)
                          | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                          max_leaves=15)
bad_recipe = st.fixed_dictionaries({
    "name": st.text(max_size=10), "dt": st.floats() | st.text(max_size=3),
    "s": st.lists(st.floats(), max_size=50), "v": st.lists(st.floats(), max_size=50),
    "a": json_value})

frames = st.one_of(
    st.binary(max_size=200),
    st.builds(lambda m, p, i: json.dumps({"jsonrpc": "2.0", "method": m, "params": p, "id": i}
                                         ).encode(),
              st.sampled_from(METHODS), json_value | st.fixed_dictionaries({"recipe": bad_recipe}),
              st.integers(1, 10**6)),
    st.just(b'{"jsonrpc": "2.0", "method": "queue.add", "params": {"recipe": NaN}, "id": 1}'),
    st.builds(lambda n: json.dumps({"jsonrpc": "2.0", "method": "queue.add", "id": 2,
                                    "params": {"recipes": [[0.5] * n]}}).encode(),
              st.integers(0, 100_000)),
)

def test_fuzzed_requests_never_change_state_or_crash_the_daemon(tmp_path: Path) -> None:
    with running(tmp_path, LABD_SCHEDULER__AUTOSTART="false") as (_, client):
        client.add(recipes=[quick_recipe("kept-1"), quick_recipe("kept-2")], name="fuzz")
        socket = zmq.Context.instance().socket(zmq.DEALER)
        socket.setsockopt(zmq.LINGER, 0)
        socket.connect(_endpoint(tmp_path))

        def snapshot() -> object:
            return client.call("queue.list", {"states": EVERY_STATE})

        @settings(max_examples=60, deadline=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture,
                                         HealthCheck.too_slow])
        @given(frame=frames)
        def one(frame: bytes) -> None:
            before = snapshot()
            socket.send_multipart([b"", frame])
            reply = json.loads(socket.recv_multipart()[-1]) if socket.poll(5000) else None
            if reply is not None:
                assert reply.get("jsonrpc") == "2.0"
                if "error" in reply:
                    assert isinstance(reply["error"]["code"], int) and reply["error"]["message"]
            assert client.call("status")["run"]["state"] in ("idle", "paused")
            if snapshot() != before:  # only a well-formed call that meant it may change things
                assert reply is not None and "result" in reply and _method(frame) in CHANGING

        try:
            one()
        finally:
            socket.close()


def _endpoint(folder: Path) -> str:
    return f"ipc://{folder.resolve() / 'api.sock'}"


def _method(frame: bytes) -> str | None:
    try:
        message = json.loads(frame)
    except ValueError:
        return None
    return message.get("method") if isinstance(message, dict) else None
