"""Run labd's KRNX call sequence for opening, RTC set-up and closing through `CtypesKrnx` over the
vendor's libkrnx, and print one JSON object: for each step, "ok" or the KrnxError's code and text.

    python open_sequence.py LIBKRNX HOST

Run by tests/test_kawasaki_libkrnx.py in a child process with a timeout: the library opens its
own sockets and threads, and a fault in it must not take the test process with it.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable

from drivers.kawasaki.faults import KrnxError
from drivers.kawasaki.krnx import RtcInfo
from drivers.kawasaki.krnx_ctypes import CtypesKrnx


def main(library: str, host: str) -> None:
    krnx = CtypesKrnx(library, host)
    steps: list[tuple[str, Callable[[], object]]] = [
        ("open", krnx.open),
        ("get_robot_name", lambda: krnx.get_robot_name(0)),
        ("exec_mon", lambda: krnx.exec_mon("TYPE SWITCH(ZDBLREFFLT_MODSTABLE)")),
        ("set_rtc_info", lambda: krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=4))),
        ("set_rtc_comp_mask", lambda: krnx.set_rtc_comp_mask(0, 0b111111)),
        ("old_comp_clear", lambda: krnx.old_comp_clear(0)),
        ("get_rtc_switch", lambda: krnx.get_rtc_switch(0)),
        ("get_rtc_buffer_length", lambda: krnx.get_rtc_buffer_length(0)),
        ("get_cur_motion_data_ex", lambda: krnx.get_cur_motion_data_ex(0)),
        ("close", krnx.close),
    ]
    report: dict[str, dict[str, object]] = {}
    for name, step in steps:
        try:
            step()
            report[name] = {"ok": True}
        except KrnxError as exc:
            report[name] = {"ok": False, "code": exc.code, "message": str(exc)}
    print(json.dumps({"version": krnx.version, "steps": report}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
