/* A flexlink driver in C: a rigid arm (J = 0.185 kg m^2, B = 0.1 N m s/rad, tip at 0.5 m)
 * on a damped spring 50 mm away (2 kN/m), as crates/driver/examples/fake_hardware.rs; replace
 * the callbacks by your SDK calls. fake_arm [--prefix P] [--lockstep] [--rate HZ] [--priority N] */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "flexlink_driver.h"
typedef struct { double theta, theta_dot, torque, v_pa[FLEXLINK_MAX_CHANNELS]; } Arm;
static double clamp(double x, double lim) { return x > lim ? lim : x < -lim ? -lim : x; }
static double force(const Arm *a) { /* + in compression [N] */
    double y = 0.5 * a->theta - 0.05, f = 2000.0 * y + 25.0 * a->theta_dot;
    return y > 0.0 && f > 0.0 ? f : 0.0;
}

static int32_t apply(void *user, const FlexlinkCommand *cmd) {
    Arm *a = user;
    a->torque = clamp(cmd->torque, 5.0); /* the drive's limit [N m], the amplifiers' [V] */
    for (uint32_t i = 0; i < FLEXLINK_MAX_CHANNELS; i++)
        a->v_pa[i] = i < cmd->channels && i < 4 ? clamp(cmd->v_pa[i], 200.0) : 0.0;
    return 0;
}

static int32_t safe_state(void *user) { /* zero volts, zero torque, now */
    Arm *a = user;
    memset(a->v_pa, 0, sizeof a->v_pa);
    a->torque = 0.0;
    return 0;
}

static int32_t read_sensors(void *user, const FlexlinkTick *tick, FlexlinkMeasurement *m) {
    Arm *a = user;
    double dt = (double)tick->period_ns * 1e-9;
    for (uint64_t k = 0; k < tick->periods; k++) { /* semi-implicit Euler */
        a->theta_dot += (a->torque - 0.1 * a->theta_dot - 0.5 * force(a)) / 0.185 * dt;
        a->theta += a->theta_dot * dt;
    }
    m->theta = a->theta, m->theta_dot = a->theta_dot, m->force = force(a);
    for (int i = 0; i < 4; i++) m->v_ps[i] = 1e-3 * m->force;
    m->readback_torque = a->torque; /* what it applies, read back */
    memcpy(m->readback_v_pa, a->v_pa, sizeof a->v_pa);
    m->status = FLEXLINK_STATUS_SIMULATED | FLEXLINK_STATUS_READBACK_VALID; /* no truth */
    return 0;
}

int main(int argc, char **argv) {
    FlexlinkDriverOptions o = flexlink_driver_default_options();
    o.node_name = "c-fake-arm";
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--lockstep")) o.lockstep = 1;
        else if (i + 1 < argc && !strcmp(argv[i], "--prefix")) o.prefix = argv[++i];
        else if (i + 1 < argc && !strcmp(argv[i], "--rate")) o.rate_hz = atof(argv[++i]);
        else if (i + 1 < argc && !strcmp(argv[i], "--priority"))
            o.rt_priority = atoi(argv[++i]), o.rt_lock_memory = o.rt_priority > 0;
        else { fprintf(stderr, "fake_arm: unknown argument %s\n", argv[i]); return 2; }
    }
    Arm arm = {0};
    FlexlinkDriverCallbacks cb = { read_sensors, apply, safe_state, &arm };
    return flexlink_driver_run(&o, &cb);
}
