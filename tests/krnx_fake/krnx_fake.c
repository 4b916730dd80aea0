/*
 * A stand-in for libkrnx with the signatures of krnx.h (Kawasaki-Robotics/khi_robot), for the
 * ctypes marshalling test only. It keeps a little state so the test can check that every
 * argument arrived where it belongs, and fills every output with a recognisable pattern.
 * Written for labd; no vendor code.
 */
#include <math.h>
#include <stdio.h>
#include <stddef.h>
#include <string.h>

#define KRNX_MAXAXES 18
#define KRNX_E_BADARGS (-0x1000)
#define KRNX_E_COMPDATA (-0x100a)
#define KRNX_E_ASERROR (-0x1020)
#define KRNX_E_CONNECT (-0x2007)
#define KRNX_WARN_SING (-0x1015)
#define KRNX_E_RT_NOTCONNECT (-0x2103)
#define KRNX_CYC_KIND_LEGACY 0x0017
#define KRNX_CYC_KIND_XYZOAT 0x0200

typedef struct { short cyc; short buf; short interpolation; } TKrnxRtcInfo;

typedef struct {
    short error_lamp, motor_lamp, cycle_lamp, repeat_lamp, run_lamp, trigger_lamp,
          teach_lock_lamp, emergency;
} TKrnxPanelInfo;

typedef struct {
    float ang[KRNX_MAXAXES];
    float ang_ref[KRNX_MAXAXES];
    float cur[KRNX_MAXAXES];
    int   enc[KRNX_MAXAXES];
    float cur_ref[KRNX_MAXAXES];
    float cur_sat[KRNX_MAXAXES];
    float cur_sat_ref[KRNX_MAXAXES];
    int   enc_ref[KRNX_MAXAXES];
    float ang_vel[KRNX_MAXAXES];
    float ang_vel_ref[KRNX_MAXAXES];
    float xyzoat[6];
    float xyzoat_ref[6];
    float xyzoat_vel;
    float xyzoat_vel_ref;
} TKrnxCurMotionDataEx;

static int opened = -1;
static char host[64];
static TKrnxRtcInfo rtc_info;
static int comp_mask;
static float primed[KRNX_MAXAXES];
static float sent[KRNX_MAXAXES];
static unsigned short sent_seq;
static int sent_count;
static int rtc_switch;
static int error_code;
static unsigned short cyclic_kind = KRNX_CYC_KIND_LEGACY;
static unsigned short refused_kind;  /* bits the "controller" will not send */
static char last_mon_cmd[128];
static int modstable = -1;

/* --- inspection helpers for the test ---------------------------------------------------- */
int fake_sizeof_motion_data_ex(void) { return (int)sizeof(TKrnxCurMotionDataEx); }
int fake_offsetof_xyzoat(void) { return (int)offsetof(TKrnxCurMotionDataEx, xyzoat); }
void fake_rtc_info(short *out) { out[0] = rtc_info.cyc; out[1] = rtc_info.buf; out[2] = rtc_info.interpolation; }
int fake_comp_mask(void) { return comp_mask; }
const char *fake_host(void) { return host; }
int fake_last_sent(float *comp) { memcpy(comp, sent, sizeof(sent)); return sent_seq; }
void fake_set_error(int code) { error_code = code; }
void fake_refuse_kind(unsigned short kind) { refused_kind = kind; }
const char *fake_last_mon_cmd(void) { return last_mon_cmd; }
int fake_modstable(void) { return modstable; }

/* --- the KRNX functions ------------------------------------------------------------------ */
int krnx_Open(int cont_no, char *hostname)
{
    if (strcmp(hostname, "unreachable") == 0) return KRNX_E_CONNECT;
    strncpy(host, hostname, sizeof(host) - 1);
    opened = cont_no;
    cyclic_kind = KRNX_CYC_KIND_LEGACY;  /* the library's default at every open */
    return cont_no;
}

int krnx_Close(int cont_no) { if (cont_no != opened) return KRNX_E_BADARGS; opened = -1; return 0; }

int krnx_GetKrnxVersion(char *ver_text, int ver_len)
{
    strncpy(ver_text, "KRNX fake 0.0.1", (size_t)ver_len);
    ver_text[ver_len - 1] = 0;
    return 0;
}

int krnx_SetRtCyclicDataKind(int cont_no, unsigned short kind)
{
    if (cont_no != opened) return KRNX_E_BADARGS;
    cyclic_kind = kind;
    return 0;
}

int krnx_GetRtCyclicDataKind(int cont_no, unsigned short *krnx_kind, unsigned short *as_kind)
{
    if (cont_no != opened) return KRNX_E_BADARGS;
    *krnx_kind = cyclic_kind;
    *as_kind = (unsigned short)(cyclic_kind & ~refused_kind);
    return 0;
}

int krnx_GetRobotName(int cont_no, int robot_no, char *robot_name)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    strcpy(robot_name, "MC004N-A001");
    return 0;
}

/* answers the three monitor commands labd sends; records the last one */
int krnx_ExecMon(int cont_no, const char *cmd, char *buffer, int buffer_sz, int *as_err_code)
{
    if (cont_no != opened) return KRNX_E_BADARGS;
    strncpy(last_mon_cmd, cmd, sizeof(last_mon_cmd) - 1);
    *as_err_code = 0;
    if (strcmp(cmd, "TYPE SWITCH(ZDBLREFFLT_MODSTABLE)") == 0) snprintf(buffer, (size_t)buffer_sz, "%d\r\n", modstable);
    else if (strcmp(cmd, "TYPE SYSDATA(ZROB.NOWAXIS,1)") == 0) snprintf(buffer, (size_t)buffer_sz, "6\r\n");
    else if (strcmp(cmd, "SW ZDBLREFFLT_MODSTABLE=OFF") == 0) { modstable = 0; buffer[0] = 0; }
    else if (strcmp(cmd, "SW ZDBLREFFLT_MODSTABLE=ON") == 0) { modstable = -1; buffer[0] = 0; }
    else { *as_err_code = -1; buffer[0] = 0; }
    return 0;
}

int krnx_SetRtcInfo(int cont_no, TKrnxRtcInfo *info)
{
    if (cont_no != opened || info == NULL) return KRNX_E_BADARGS;
    rtc_info = *info;
    return 0;
}

int krnx_SetRtcCompMask(int cont_no, int robot_no, int mask)
{
    if (cont_no != opened || robot_no != 0) return KRNX_E_BADARGS;
    comp_mask = mask;
    return 0;
}

int krnx_OldCompClear(int cont_no, int robot_no)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    memset(sent, 0, sizeof(sent));
    sent_count = 0;
    return 0;
}

/* a joint whose offset is larger than 1.0 gets status 0x5 and the call fails */
int krnx_PrimeRtcCompData(int cont_no, int robot_no, const float *comp, int *status)
{
    int bad = 0;
    if (cont_no != opened || robot_no != 0) return KRNX_E_BADARGS;
    for (int j = 0; j < KRNX_MAXAXES; j++) {
        status[j] = fabsf(comp[j]) > 1.0f ? 0x5 : 0;
        bad |= status[j];
        primed[j] = comp[j];
    }
    return bad ? KRNX_E_COMPDATA : 0;
}

int krnx_SendRtcCompData(int cont_no, unsigned short seq_no)
{
    if (cont_no != opened) return KRNX_E_RT_NOTCONNECT;
    memcpy(sent, primed, sizeof(sent));
    sent_seq = seq_no;
    sent_count++;
    return 0;
}

int krnx_GetRtcBufferLength(int cont_no, int robot_no)
{
    (void)robot_no;
    return cont_no == opened ? sent_count : KRNX_E_RT_NOTCONNECT;
}

int krnx_GetRtcSwitch(int cont_no, int robot_no, int *rtc_sw)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_RT_NOTCONNECT;
    *rtc_sw = rtc_switch;
    return 0;
}

int krnx_GetCurErrorInfo(int cont_no, int robot_no, int *code)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_RT_NOTCONNECT;
    *code = error_code;
    return 0;
}

/* ang[j] = 0.1·(j+1), ang_ref[j] = 0.2·(j+1), enc[j] = 1000 + j, xyzoat[i] = 100 + i, … */
int krnx_GetCurMotionDataEx(int cont_no, int robot_no, TKrnxCurMotionDataEx *md)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_RT_NOTCONNECT;
    for (int j = 0; j < KRNX_MAXAXES; j++) {
        md->ang[j] = 0.1f * (j + 1);
        md->ang_ref[j] = 0.2f * (j + 1);
        md->cur[j] = -1.0f;
        md->enc[j] = 1000 + j;
        md->cur_ref[j] = md->cur_sat[j] = md->cur_sat_ref[j] = -2.0f;
        md->enc_ref[j] = 2000 + j;
        md->ang_vel[j] = md->ang_vel_ref[j] = -3.0f;
    }
    /* like libkrnx: the pose is filled only when the controller sends the XYZOAT kind */
    int pose = (cyclic_kind & ~refused_kind & KRNX_CYC_KIND_XYZOAT) != 0;
    for (int i = 0; i < 6; i++) {
        md->xyzoat[i] = pose ? 100.0f + i : 0.0f;
        md->xyzoat_ref[i] = pose ? 200.0f + i : 0.0f;
    }
    md->xyzoat_vel = 7.0f;
    md->xyzoat_vel_ref = 8.0f;
    return 0;
}

/* lamps: error off, motor on, cycle on, repeat on, run on, trigger off, teach lock off, E-stop off */
int krnx_GetPanelInfo(int cont_no, int robot_no, TKrnxPanelInfo *p)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    p->error_lamp = 0; p->motor_lamp = -1; p->cycle_lamp = -1; p->repeat_lamp = -1;
    p->run_lamp = -1; p->trigger_lamp = 0; p->teach_lock_lamp = 0; p->emergency = 0;
    return 0;
}

/* joint[i] = old_joint[i] + xyzoat[i] / 1000 on the first 6 axes; 0 beyond */
int krnx_XyzoatToJoint(int cont_no, int robot_no, const float *xyzoat, float *joint,
                       const float *old_joint)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    for (int j = 0; j < KRNX_MAXAXES; j++) joint[j] = j < 6 ? old_joint[j] + xyzoat[j] / 1000.0f : 0.0f;
    return xyzoat[0] == 999.0f ? KRNX_WARN_SING : 0;  /* x = 999 mm: "near a singularity" */
}

int krnx_JointToXyzoat(int cont_no, int robot_no, const float *joint, float *xyzoat)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    for (int i = 0; i < 6; i++) xyzoat[i] = joint[i] * 1000.0f;
    return 0;
}

int krnx_Execute(int cont_no, int robot_no, const char *program, int exec_num, int step_num,
                 int *as_err_code)
{
    if (cont_no != opened || robot_no != 0) return KRNX_E_BADARGS;
    if (strcmp(program, "rb_rtc1") != 0 || exec_num != 1 || step_num != 0) {
        *as_err_code = -1000 - exec_num;
        return KRNX_E_ASERROR;
    }
    *as_err_code = 0;
    rtc_switch = 1;
    return 0;
}

int krnx_Ereset(int cont_no, int robot_no, int *as_err_code)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    error_code = 0;
    *as_err_code = 0;
    return 0;
}

int krnx_Hold(int cont_no, int robot_no, int *as_err_code)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    rtc_switch = 0;
    *as_err_code = 0;
    return 0;
}

/* Kill reports an AS error while RTC is on (the program must be held first) */
int krnx_Kill(int cont_no, int robot_no, int *as_err_code)
{
    (void)robot_no;
    if (cont_no != opened) return KRNX_E_BADARGS;
    *as_err_code = rtc_switch ? -500 : 0;
    return 0;
}
