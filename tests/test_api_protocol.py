"""The API's pieces without sockets: request parsing, params, replies, preview physics, binds."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zmq
import zmq.asyncio
from hypothesis import given
from hypothesis import strategies as st

from labd.api import ApiConfig, ApiServer, Handlers, InsecureBindError, open_sockets
from labd.api.preview import preview, residual_amplitudes
from labd.api.protocol import ErrorCode, Request, RpcError, dumps, location, parse_request
from labd.api.sockets import is_local
from labd.config import Settings
from labd.journal import AsyncJournal, Journal
from plans.models import EXAMPLE_TANK, MSDModel
from plans.recipe import Recipe

EXAMPLE = Path(__file__).resolve().parents[1] / "recipes" / "examples" / "cycloidal-1200ms.json"
BASE = Recipe.load(EXAMPLE)
LIMIT = 1 << 20


@given(st.binary(max_size=500))
def test_any_bytes_parse_or_give_a_json_rpc_error(raw: bytes) -> None:
    try:
        request = parse_request(raw, LIMIT)
    except RpcError as error:
        assert error.code in set(ErrorCode)
        json.loads(dumps(error.to_json()))
    else:
        assert isinstance(request, Request) and request.method


json_scalars = (st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.text(max_size=10)
                | st.floats(allow_nan=False, allow_infinity=False))
params = st.dictionaries(st.text(max_size=10), json_scalars, max_size=5)


@given(method=st.text(min_size=1, max_size=100), params=params,
       request_id=st.integers(-2**63, 2**63) | st.text(max_size=20) | st.none())
def test_a_valid_request_round_trips(method: str, params: dict[str, Any],
                                     request_id: int | str | None) -> None:
    raw = dumps({"jsonrpc": "2.0", "method": method, "params": params, "id": request_id})
    assert parse_request(raw, LIMIT) == Request(method=method, params=params, id=request_id)


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e400", "-1e999"])
def test_non_finite_numbers_are_refused(token: str) -> None:
    raw = f'{{"jsonrpc":"2.0","id":1,"method":"m","params":{{"x":{token}}}}}'.encode()
    with pytest.raises(RpcError) as info:
        parse_request(raw, LIMIT)
    assert info.value.code == ErrorCode.PARSE_ERROR


def test_a_notification_has_no_id() -> None:
    request = parse_request(b'{"jsonrpc":"2.0","method":"status"}', LIMIT)
    assert request.is_notification and request.id is None
    assert not parse_request(b'{"jsonrpc":"2.0","method":"status","id":null}',
                             LIMIT).is_notification


def test_the_size_is_checked_before_decoding() -> None:
    with pytest.raises(RpcError) as info:
        parse_request(b"\xff" * 101, 100)
    assert info.value.code == ErrorCode.PAYLOAD_TOO_LARGE


def test_locations_read_like_paths() -> None:
    assert location(("recipe", "a", 12)) == "recipe.a[12]"
    assert location(("recipes", 0, "meta", "k")) == "recipes[0].meta.k"
    assert location(()) == "params"


def test_replies_never_carry_nan() -> None:
    assert json.loads(dumps({"x": [1.0, math.nan, {"y": -math.inf}]})) == {"x": [1.0, None,
                                                                               {"y": None}]}


# -- binds --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("endpoint", "local"), [
    ("tcp://127.0.0.1:5555", True), ("tcp://127.0.0.2:*", True), ("tcp://[::1]:5555", True),
    ("tcp://localhost:5555", True), ("ipc:///run/labd/api", True), ("inproc://api", True),
    ("tcp://0.0.0.0:5555", False), ("tcp://*:5555", False), ("tcp://192.168.1.20:5555", False),
    ("tcp://eth0:5555", False), ("tcp://[::]:5555", False), ("tcp://lab-pc.local:5555", False),
])
def test_only_loopback_counts_as_local(endpoint: str, local: bool) -> None:
    assert is_local(endpoint) is local


def test_a_non_loopback_bind_is_refused_before_anything_binds() -> None:
    context = zmq.asyncio.Context()
    try:
        config = ApiConfig(endpoint="tcp://127.0.0.1:*", events_endpoint="tcp://0.0.0.0:5556")
        with pytest.raises(InsecureBindError, match=r"tcp://0\.0\.0\.0:5556.*CURVE"):
            open_sockets(context, config)
    finally:
        context.term()


def test_the_config_names_a_bad_endpoint() -> None:
    with pytest.raises(ValueError, match="endpoint"):
        ApiConfig(endpoint="http://127.0.0.1:5555")
    with pytest.raises(ValueError, match="max_request_bytes"):
        ApiConfig(max_request_bytes=10)


# -- plan.preview physics -----------------------------------------------------------------------


def test_preview_residual_is_the_free_oscillation_envelope() -> None:
    model = MSDModel(tank=EXAMPLE_TANK, n_modes=1)
    result = preview(model, BASE, points=100, tail_s=0.0)
    _, state = model.simulate(BASE.arrays[2], BASE.dt, return_state=True)
    # After the motion η(t) = A·e^{-ζωt}·cos(ω_d t − φ): its maximum over one period is A to
    # within the decay in that period.
    period = 2 * math.pi / model.omega[0]
    tail = model.simulate(np.zeros(round(period / 1e-4) + 1), 1e-4, initial_state=state)
    decay = math.exp(-model.zeta[0] * model.omega[0] * period)
    assert result["residual_m"] * decay <= np.abs(tail).max() <= result["residual_m"] * (1 + 1e-9)
    assert result["residual_m"] == pytest.approx(residual_amplitudes(model, state).sum())


def test_preview_peak_and_series_come_from_the_full_rate_simulation() -> None:
    model = Settings().msd_model()
    result = preview(model, BASE, points=7)
    motion, state = model.simulate(BASE.arrays[2], BASE.dt, return_state=True)
    rest = model.simulate(np.zeros(round(BASE.settle_s / BASE.dt) + 1), BASE.dt,
                          initial_state=state)
    full = np.concatenate([motion, rest[1:]])
    assert result["peak_m"] == pytest.approx(np.abs(full).max())
    assert result["t_s"][0] == 0 and result["t_s"][-1] == pytest.approx(BASE.duration + 1.0)
    assert result["eta_m"][-1] == pytest.approx(full[-1])
    assert len(result["eta_m"]) == 7
    assert result["residual_m"] >= np.abs(rest).max()


# -- the server core without sockets ------------------------------------------------------------


class BrokenControl:
    async def status(self) -> dict[str, Any]:
        raise RuntimeError("scheduler bug")


async def test_an_internal_failure_is_an_error_reply_not_a_crash(tmp_path: Path) -> None:
    settings = Settings()
    journal = AsyncJournal(Journal.in_state_dir(tmp_path))
    context = zmq.asyncio.Context()
    router = context.socket(zmq.ROUTER)
    try:
        handlers = Handlers(journal, BrokenControl(),  # type: ignore[arg-type]
                            model=settings.msd_model(), limits=settings.limits)
        server = ApiServer(handlers, router, max_request_bytes=LIMIT)
        reply = json.loads(await server.answer(b'{"jsonrpc":"2.0","id":9,"method":"status"}'))
        assert reply["id"] == 9 and reply["error"]["code"] == ErrorCode.INTERNAL_ERROR
        assert "status" in reply["error"]["message"]
        reply = json.loads(await server.answer(
            b'{"jsonrpc":"2.0","id":10,"method":"queue.list"}'))
        assert reply["result"] == {"items": []}
        assert await server.answer(b'{"jsonrpc":"2.0","method":"status"}') is None
    finally:
        router.close()
        context.term()
        journal.close()
