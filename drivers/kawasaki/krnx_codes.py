"""KRNX return codes (krnx.h, Kawasaki-Robotics/khi_robot) and the sizes the C structs use."""

from __future__ import annotations

from enum import IntEnum, IntFlag

KRNX_MAXAXES = 18  # axes in every KRNX joint array, whatever the arm has
KRNX_MAX_CONTROLLER = 16  # the ROS driver loops cont_no over 0…15
ARM_AXES = 6  # the MC004N


class KrnxCode(IntEnum):
    """Return codes of the KRNX functions. Negative values are errors."""

    NOERROR = 0
    E_BADARGS = -0x1000
    E_INTERNAL = -0x1001
    E_NOTSUPPORTED = -0x1002
    E_TIMEOUT = -0x1003
    E_AUXNOTREADY = -0x1004
    E_FOPENFAIL = -0x1005
    E_FILENOTREADY = -0x1006
    E_MATRIX = -0x1007
    E_OUTOFRANGE = -0x1008
    E_CANNOTCAL = -0x1009
    E_COMPDATA = -0x100A
    E_BADUSRID = -0x100C
    E_NULLRESP = -0x100D
    E_LOSTPROMPT = -0x100E
    E_BUFSND = -0x1010
    E_BUFRCV = -0x1011
    E_BUFTMO = -0x1012
    E_AVOID_SING = -0x1013
    E_NOAVOID_SING = -0x1014
    WARN_SING = -0x1015  # a warning: the pose is near a singularity, the result is valid
    E_ASERROR = -0x1020
    E_NOROBOT = -0x1021
    E_DISABLED = -0x1022
    E_CANTMOVECONFIG = -0x1030
    E_JT5NOT0DEG = -0x1031
    E_ILLCONFIG = -0x1032
    E_SOCK = -0x2000
    E_NOHOST = -0x2001
    E_IOCTLSOCK = -0x2002
    E_SOCKWRITE = -0x2003
    E_SOCKREAD = -0x2004
    E_NODATA = -0x2005
    E_INVALIDPORT = -0x2006
    E_CONNECT = -0x2007
    E_CANTLOGIN = -0x2008
    E_ALREADYOPENED = -0x2009
    E_UNEXPECTED = -0x2010
    E_KINENOTREADY = -0x2011
    E_ASDELAYED = -0x2012
    E_BUFEMPTY = -0x2013
    E_BUFNO = -0x2014
    E_BUFDATANUM = -0x2015
    E_SHMEM_OPEN = -0x2016
    E_RT_INTERNAL = -0x2100
    E_RT_CONNECT = -0x2101
    E_RT_TIMEOUT = -0x2102
    E_RT_NOTCONNECT = -0x2103
    E_RT_SEND = -0x2104
    E_RT_CYCLIC = -0x2105
    E_RT_SW_ON = -0x2106
    E_RT_NOTSUPPORTED = -0x2107
    E_RT_COMP_NOT_CLEARED = -0x2108
    E_RT_SYNCIO_NEED_POSDATA = -0x2109
    E_PCASALREADYRUNNING = -0x2200
    E_TOOMANYPROC = -0x2201
    E_INVALIDFILENAME = -0x2202
    E_ILLCONTNO = -0x2203
    E_MAXNICNO = -0x2300
    E_UNDEF = -0xFFFF


WARNINGS = frozenset({KrnxCode.WARN_SING})
"""Negative codes that are not failures: the call did its work (krnx.h marks them WARN_)."""


class CyclicKind(IntFlag):
    """KRNX_CYC_KIND_…: what the controller puts in the RT cyclic data (krnx_SetRtCyclicDataKind).

    libkrnx fills a field of TKrnxCurMotionDataEx only when its kind is selected; the default is
    LEGACY, which has no XYZOAT."""

    ANGLE = 0x0001
    ANGLE_REF = 0x0002
    CURRENT = 0x0004
    ENCODER = 0x0008
    ERROR = 0x0010
    CURRENT_REF = 0x0020
    CURRENT_SAT = 0x0040
    ENCODER_REF = 0x0080
    ANGLE_VEL = 0x0100
    XYZOAT = 0x0200
    SIG_EXTERNAL = 0x0400
    SIG_INTERNAL = 0x0800
    ROBOT_STATUS = 0x1000
    LEGACY = ANGLE | ANGLE_REF | CURRENT | ERROR
    SUPPORTED = (1 << 13) - 1


DRIVER_CYCLIC_KIND = CyclicKind.LEGACY | CyclicKind.XYZOAT
"""What labd reads every cycle: the joints, the error code and the tool pose."""

LINK_ERRORS = frozenset({
    KrnxCode.E_SOCK, KrnxCode.E_SOCKWRITE, KrnxCode.E_SOCKREAD, KrnxCode.E_CONNECT,
    KrnxCode.E_RT_CONNECT, KrnxCode.E_RT_TIMEOUT, KrnxCode.E_RT_NOTCONNECT, KrnxCode.E_RT_SEND,
    KrnxCode.E_RT_CYCLIC, KrnxCode.E_TIMEOUT,
})


def describe(code: int) -> str:
    """'KRNX_E_RT_NOTCONNECT (-0x2103)' for a known code, the hex value otherwise."""
    sign = "-" if code < 0 else ""
    hex_text = f"{sign}0x{abs(code):X}"
    try:
        return f"KRNX_{KrnxCode(code).name} ({hex_text})"
    except ValueError:
        return f"KRNX code {hex_text}"


def is_warning(code: int) -> bool:
    """True for a negative code that only warns (KRNX_WARN_SING): the result is usable."""
    return code in WARNINGS


def is_link_error(code: int) -> bool:
    """True for the codes that mean the network link to the controller is gone."""
    return code in LINK_ERRORS
