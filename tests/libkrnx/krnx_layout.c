/*
 * Prints the size of each struct labd's ctypes layer declares, and the offset of each field, as
 * the C compiler lays them out from the vendor's krnx.h: "name size" and "name.field offset".
 * Written for labd; compiled by tests/test_kawasaki_libkrnx.py against ../shared's krnx.h.
 */
#include <stddef.h>
#include <stdio.h>
#include "krnx.h"

#define SIZE(type) printf(#type " %zu\n", sizeof(type))
#define FIELD(type, field) printf(#type "." #field " %zu\n", offsetof(type, field))

int main(void)
{
    SIZE(TKrnxRtcInfo);
    FIELD(TKrnxRtcInfo, cyc);
    FIELD(TKrnxRtcInfo, buf);
    FIELD(TKrnxRtcInfo, interpolation);

    SIZE(TKrnxPanelInfo);
    FIELD(TKrnxPanelInfo, error_lamp);
    FIELD(TKrnxPanelInfo, motor_lamp);
    FIELD(TKrnxPanelInfo, cycle_lamp);
    FIELD(TKrnxPanelInfo, repeat_lamp);
    FIELD(TKrnxPanelInfo, run_lamp);
    FIELD(TKrnxPanelInfo, trigger_lamp);
    FIELD(TKrnxPanelInfo, teach_lock_lamp);
    FIELD(TKrnxPanelInfo, emergency);

    SIZE(TKrnxCurMotionDataEx);
    FIELD(TKrnxCurMotionDataEx, ang);
    FIELD(TKrnxCurMotionDataEx, ang_ref);
    FIELD(TKrnxCurMotionDataEx, cur);
    FIELD(TKrnxCurMotionDataEx, enc);
    FIELD(TKrnxCurMotionDataEx, cur_ref);
    FIELD(TKrnxCurMotionDataEx, cur_sat);
    FIELD(TKrnxCurMotionDataEx, cur_sat_ref);
    FIELD(TKrnxCurMotionDataEx, enc_ref);
    FIELD(TKrnxCurMotionDataEx, ang_vel);
    FIELD(TKrnxCurMotionDataEx, ang_vel_ref);
    FIELD(TKrnxCurMotionDataEx, xyzoat);
    FIELD(TKrnxCurMotionDataEx, xyzoat_ref);
    FIELD(TKrnxCurMotionDataEx, xyzoat_vel);
    FIELD(TKrnxCurMotionDataEx, xyzoat_vel_ref);

    printf("KRNX_MAXAXES %d\n", KRNX_MAXAXES);
    printf("KRNX_CYC_KIND_LEGACY %d\n", KRNX_CYC_KIND_LEGACY);
    printf("KRNX_CYC_KIND_XYZOAT %d\n", KRNX_CYC_KIND_XYZOAT);
    printf("KRNX_CYC_KIND_SUPPORTED %d\n", KRNX_CYC_KIND_SUPPORTED);
    return 0;
}
