"""The ctypes layer against a fake libkrnx compiled here with the system C compiler.

The fake has krnx.h's signatures and struct layouts and fills outputs with known patterns, so a
wrong argtype, a wrong struct field order or size, or a lost pointer shows up as a wrong value.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import pytest

from drivers.kawasaki.faults import KrnxError
from drivers.kawasaki.krnx import CompDataRejectedError, RtcInfo
from drivers.kawasaki.krnx_codes import DRIVER_CYCLIC_KIND, KRNX_MAXAXES, CyclicKind, KrnxCode
from drivers.kawasaki.krnx_ctypes import CtypesKrnx, TKrnxCurMotionDataEx, TKrnxPanelInfo
from drivers.kawasaki.startup import check_controller, restore

SOURCE = Path(__file__).parent / "krnx_fake" / "krnx_fake.c"


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("no C compiler on this machine")
    out = tmp_path_factory.mktemp("krnx") / "libkrnx_fake.so"
    subprocess.run([compiler, "-shared", "-fPIC", "-O1", "-Wall", "-Werror", "-o", str(out),
                    str(SOURCE), "-lm"], check=True, capture_output=True)
    return out


@pytest.fixture
def krnx(library: Path) -> CtypesKrnx:
    k = CtypesKrnx(library, "192.168.0.2", cont_no=1)
    k.open()
    return k


def test_struct_layouts_match_the_c_compiler(library: Path) -> None:
    raw = ctypes.CDLL(str(library))
    assert ctypes.sizeof(TKrnxCurMotionDataEx) == raw.fake_sizeof_motion_data_ex() == \
        10 * KRNX_MAXAXES * 4 + 12 * 4 + 2 * 4
    assert TKrnxCurMotionDataEx.xyzoat.offset == raw.fake_offsetof_xyzoat()
    assert ctypes.sizeof(TKrnxPanelInfo) == 16


def test_open_passes_the_hostname_and_checks_the_controller_number(library: Path) -> None:
    raw = ctypes.CDLL(str(library))
    raw.fake_host.restype = ctypes.c_char_p
    CtypesKrnx(library, "192.168.0.2", cont_no=1).open()
    assert raw.fake_host() == b"192.168.0.2"
    with pytest.raises(KrnxError, match="KRNX_E_CONNECT"):
        CtypesKrnx(library, "unreachable").open()


def test_rtc_setup_reaches_the_library(krnx: CtypesKrnx, library: Path) -> None:
    raw = ctypes.CDLL(str(library))
    krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=3, interpolation=1))
    out = (ctypes.c_short * 3)()
    raw.fake_rtc_info(out)
    assert list(out) == [4, 3, 1]
    krnx.set_rtc_comp_mask(0, 0b111111)
    assert raw.fake_comp_mask() == 0b111111
    with pytest.raises(KrnxError, match="KRNX_E_BADARGS"):
        krnx.set_rtc_comp_mask(1, 1)


def test_prime_and_send_carry_the_sample_and_the_16_bit_seq(krnx: CtypesKrnx,
                                                            library: Path) -> None:
    raw = ctypes.CDLL(str(library))
    krnx.old_comp_clear(0)
    comp = [0.01, -0.02, 0.03, -0.04, 0.05, -0.06]
    krnx.prime_rtc_comp_data(0, comp)
    krnx.send_rtc_comp_data(65535)
    out = (ctypes.c_float * KRNX_MAXAXES)()
    assert raw.fake_last_sent(out) == 65535
    assert list(out[:6]) == pytest.approx(comp, abs=1e-7) and list(out[6:]) == [0.0] * 12
    krnx.prime_rtc_comp_data(0, comp)
    krnx.send_rtc_comp_data(65536)  # wraps to 0
    assert raw.fake_last_sent(out) == 0
    assert krnx.get_rtc_buffer_length(0) == 2


def test_prime_rejection_carries_the_joint_status(krnx: CtypesKrnx) -> None:
    with pytest.raises(CompDataRejectedError) as info:
        krnx.prime_rtc_comp_data(0, [0.0, 2.0, 0.0, 0.0, -1.5, 0.0])
    assert info.value.status == (0, 5, 0, 0, 5, 0)
    assert info.value.code == KrnxCode.E_COMPDATA and "JT2=0x5" in str(info.value)


def test_motion_data_fields_land_in_the_right_places(krnx: CtypesKrnx) -> None:
    md = krnx.get_cur_motion_data_ex(0)
    assert md.ang == pytest.approx([0.1 * (j + 1) for j in range(6)], abs=1e-6)
    assert md.ang_ref == pytest.approx([0.2 * (j + 1) for j in range(6)], abs=1e-6)
    assert md.xyzoat == pytest.approx([100 + i for i in range(6)])
    assert md.xyzoat_ref == pytest.approx([200 + i for i in range(6)])


def test_open_selects_the_tool_pose_in_the_cyclic_data(krnx: CtypesKrnx) -> None:
    assert krnx.get_rt_cyclic_data_kind() == (DRIVER_CYCLIC_KIND, DRIVER_CYCLIC_KIND)
    krnx.set_rt_cyclic_data_kind(CyclicKind.LEGACY)  # the library's default: no pose
    assert krnx.get_cur_motion_data_ex(0).xyzoat == (0.0,) * 6
    assert krnx.get_cur_motion_data_ex(0).ang[0] == pytest.approx(0.1)


def test_a_controller_that_will_not_send_the_pose_fails_the_open(library: Path) -> None:
    raw = ctypes.CDLL(str(library))
    raw.fake_refuse_kind(CyclicKind.XYZOAT)
    try:
        with pytest.raises(KrnxError, match=r"KRNX_E_RT_NOTSUPPORTED.*sends 0x0017.*XYZOAT"):
            CtypesKrnx(library, "192.168.0.2").open()
    finally:
        raw.fake_refuse_kind(0)


def test_the_library_version_is_read(krnx: CtypesKrnx) -> None:
    assert krnx.version == "KRNX fake 0.0.1"


def test_a_singularity_warning_is_a_result_not_an_error(krnx: CtypesKrnx) -> None:
    joints = krnx.xyzoat_to_joint(0, [999, 0, 0, 0, 0, 0], [0] * 6)
    assert joints[0] == pytest.approx(0.999)


def test_state_getters(krnx: CtypesKrnx, library: Path) -> None:
    raw = ctypes.CDLL(str(library))
    assert krnx.get_rtc_switch(0) is False
    krnx.execute(0, "rb_rtc1")
    assert krnx.get_rtc_switch(0) is True
    raw.fake_set_error(6100)
    assert krnx.get_cur_error_info(0) == 6100
    krnx.ereset(0)
    assert krnx.get_cur_error_info(0) == 0
    panel = krnx.get_panel_info(0)
    assert panel.motor and panel.repeat and panel.run and panel.cycle
    assert not (panel.error or panel.emergency or panel.teach_lock or panel.trigger)


def test_kinematics_arrays(krnx: CtypesKrnx) -> None:
    joints = krnx.xyzoat_to_joint(0, [100, 200, 300, 0.5, 0.25, 0.125], [1, 2, 3, 4, 5, 6])
    assert joints == pytest.approx([1.1, 2.2, 3.3, 4.0005, 5.00025, 6.000125], abs=1e-5)
    assert krnx.joint_to_xyzoat(0, [0.1, 0.2, 0.3, 0, 0, 0]) == pytest.approx(
        [100, 200, 300, 0, 0, 0], abs=1e-4)


def test_as_error_codes_are_reported(krnx: CtypesKrnx) -> None:
    with pytest.raises(KrnxError, match="AS error -1002"):
        krnx.execute(0, "rb_rtc1", exec_num=2)
    krnx.execute(0, "rb_rtc1")
    with pytest.raises(KrnxError, match=r"KRNX_E_ASERROR.*AS error -500"):
        krnx.kill(0)  # while RTC is on
    krnx.hold(0)
    krnx.kill(0)
    assert krnx.get_rtc_switch(0) is False


def test_bad_arguments_never_reach_the_library(library: Path) -> None:
    with pytest.raises(ValueError, match="cont_no"):
        CtypesKrnx(library, "host", cont_no=16)  # KRNX_MAX_CONTROLLER
    k = CtypesKrnx(library, "host")
    with pytest.raises(ValueError, match="xyzoat needs 6"):
        k.xyzoat_to_joint(0, [1, 2, 3], [0] * 6)
    with pytest.raises(ValueError, match="program name"):
        k.execute(0, "a_program_name_too_long")


def test_missing_library_is_an_actionable_error(tmp_path: Path) -> None:
    with pytest.raises(KrnxError, match=r"robot\.libkrnx"):
        CtypesKrnx(tmp_path / "nope.so", "host")


def test_start_up_checks_through_the_library(krnx: CtypesKrnx, library: Path) -> None:
    raw = ctypes.CDLL(str(library))
    raw.fake_last_mon_cmd.restype = ctypes.c_char_p
    check = check_controller(krnx)
    assert check.robot_name == "MC004N-A001" and check.axes == 6 and check.modstable_was_on
    assert raw.fake_last_mon_cmd() == b"SW ZDBLREFFLT_MODSTABLE=OFF" and raw.fake_modstable() == 0
    restore(krnx, check)
    assert raw.fake_last_mon_cmd() == b"SW ZDBLREFFLT_MODSTABLE=ON" and raw.fake_modstable() == -1
    with pytest.raises(KrnxError, match="AS error -1"):
        krnx.exec_mon("NO SUCH COMMAND")
