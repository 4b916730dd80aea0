"""The command-channel codec: round trips, the 255-byte AS limit, and garbage never parses."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.kawasaki.faults import ProtocolError
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.protocol import (
    MAX_LINE,
    ErrorCode,
    Reply,
    RequestError,
    make_request,
    parse_reply,
    parse_request,
)

tokens = st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E), min_size=1,
                 max_size=20)
seqs = st.integers(0, 9999)


@given(seqs, st.sampled_from(["PING", "STATUS", "WHERE", "RESET", "ERESET", "HOME", "HOLD"]))
def test_request_round_trip_without_arguments(seq: int, command: str) -> None:
    line = make_request(seq, command).encode()
    assert line.endswith(b"\n") and len(line) <= MAX_LINE
    parsed = parse_request(line)
    assert (parsed.seq, parsed.command, parsed.args) == (seq, command, ())


@given(seqs, st.from_regex(r"[a-z][a-z0-9_]{0,14}", fullmatch=True),
       st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_set_round_trip(seq: int, name: str, value: float) -> None:
    parsed = parse_request(make_request(seq, "SET", name, repr(value)).encode())
    assert parsed.args == (name, repr(value))


@given(seqs, st.lists(tokens, max_size=8))
def test_ok_reply_round_trip(seq: int, fields: list[str]) -> None:
    reply = parse_reply(Reply(seq, True, tuple(fields)).encode())
    assert reply.ok and reply.seq == seq and reply.fields == tuple(fields)


@given(seqs, st.sampled_from(list(ErrorCode)), st.lists(tokens, min_size=1, max_size=5))
def test_err_reply_round_trip(seq: int, code: ErrorCode, words: list[str]) -> None:
    reply = parse_reply(Reply(seq, False, code=code, message=" ".join(words)).encode())
    assert not reply.ok and reply.code == code and reply.message == " ".join(words)


@given(st.binary(max_size=300))
def test_garbage_is_a_protocol_error_or_a_valid_reply(data: bytes) -> None:
    try:
        reply = parse_reply(data)
    except ProtocolError:
        return
    assert data.startswith(b"LABD1 ") and 0 <= reply.seq <= 9999


@given(st.binary(max_size=300))
def test_garbage_request_gets_an_error_code(data: bytes) -> None:
    try:
        parse_request(data)
    except RequestError as exc:
        assert exc.code in list(ErrorCode)


def test_request_longer_than_the_as_limit_is_refused() -> None:
    with pytest.raises(ValueError, match="MAX_LINE"):
        make_request(1, "SET", "labd_x", "1" * 300)
    with pytest.raises(RequestError) as info:
        parse_request(b"LABD1 1 PING " + b"x" * 300)
    assert info.value.code == ErrorCode.TOO_LONG


@pytest.mark.parametrize(("line", "code"), [
    (b"LABD2 1 PING", ErrorCode.SYNTAX),
    (b"LABD1 12345 PING", ErrorCode.SYNTAX),
    (b"LABD1 1 FLY", ErrorCode.UNKNOWN_COMMAND),
    (b"LABD1 1 PING extra", ErrorCode.BAD_ARGUMENT),
    (b"LABD1 1 RTC GO", ErrorCode.BAD_ARGUMENT),
    (b"LABD1 1 SET Bad 1", ErrorCode.BAD_ARGUMENT),
    (b"LABD1 1 SET labd_x nan", ErrorCode.BAD_ARGUMENT),
    (b"LABD1 1  PING", ErrorCode.SYNTAX),
])
def test_bad_requests_name_their_error(line: bytes, code: ErrorCode) -> None:
    with pytest.raises(RequestError) as info:
        parse_request(line)
    assert info.value.code == code


@pytest.mark.parametrize("line", [
    b"LABD1 7 MAYBE", b"LABD1 x OK", b"LABD1 7 ERR", b"LABD1 7 ERR x msg", b"OK", b"",
    b"LABD1 7 OK \xff",
])
def test_malformed_replies_are_protocol_errors(line: bytes) -> None:
    with pytest.raises(ProtocolError):
        parse_reply(line)


@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(-500, 500),
       st.floats(-179, 179), st.floats(-179, 179), st.floats(-179, 179))
def test_xyzoat_mm_deg_round_trip(x: float, y: float, z: float, o: float, a: float,
                                  t: float) -> None:
    pose = Pose.from_xyzoat_mm_deg([x, y, z, o, a, t])
    assert pose.x == pytest.approx(x / 1000) and pose.o == pytest.approx(math.radians(o))
    back = pose.to_xyzoat_mm_deg()
    assert back == pytest.approx((x, y, z, o, a, t), abs=1e-9)
    assert Pose.from_krnx(pose.to_krnx()) == pytest.approx(pose)  # type: ignore[comparison-overlap]


@given(st.floats(-3.1, 3.1), st.floats(0.05, 3.09), st.floats(-3.1, 3.1))
def test_oat_matrix_round_trip(o: float, a: float, t: float) -> None:
    pose = Pose(0.1, 0.2, 0.3, o, a, t)
    again = Pose.from_matrix(pose.position, pose.rotation())
    assert again.orientation_error(pose) < 1e-6  # acos near 1 resolves ~1e-8
    assert (again.o, again.a, again.t) == pytest.approx((o, a, t), abs=1e-9)
