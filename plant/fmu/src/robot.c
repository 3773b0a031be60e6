/* The robot models of formation-cosim as FMI 2.0 co-simulation FMUs.
 *
 * Built by plant/fmus.py with gcc, one binary per model: -DMODEL_KINEMATIC ((2.2), inputs v, w),
 * -DMODEL_SINGLE (a point, inputs u_x, u_y) or -DMODEL_DYNAMIC (docs/controllers.md §4.1 / §5.1,
 * inputs tau_r, tau_l). doStep integrates over
 * the step with the inputs held, by RK4 with `substeps` steps, written in the same operation
 * order as the plant's native integrator (plant/native.py, formation/integrate.py), so the two
 * give the same numbers bit for bit (compiled with -ffp-contract=off).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "unicycle_rk4.h"

/* dx, dy, dtheta: a displacement (a scheduled disturbance of the plant) added to the pose at the
 * start of the next doStep, then cleared. */
#if defined(MODEL_KINEMATIC) || defined(MODEL_SINGLE)
enum { VR_D = 0, VR_X0, VR_Y0, VR_TH0, VR_V0, VR_W0, VR_U1, VR_U2, VR_X, VR_Y, VR_TH, VR_V, VR_W, VR_SUB,
       VR_DX = 26, VR_DY, VR_DTH, NVR };
#else
enum { VR_D = 0, VR_X0, VR_Y0, VR_TH0, VR_V0, VR_W0, VR_U1, VR_U2, VR_X, VR_Y, VR_TH, VR_V, VR_W, VR_SUB,
       VR_M, VR_I0, VR_RW, VR_RA, VR_FVV, VR_FVW, VR_FCV, VR_FCW, VR_DV, VR_DVO, VR_DW, VR_DWO, VR_DX, VR_DY, VR_DTH, NVR };
#endif

typedef struct {
    double r[NVR];
    double time;
    int initialized;
    const fmi2CallbackFunctions *cb;
    char name[128];
} Model;

static void logerr(Model *m, const char *msg) {
    if (m && m->cb && m->cb->logger) m->cb->logger(m->cb->componentEnvironment, m->name, fmi2Error, "error", "%s", msg);
}

#ifdef MODEL_SINGLE
/* plant/native.py SingleIntegrator: exact under the hold */
static void step_model(Model *m, double t0, double h) {
    m->r[VR_X] = m->r[VR_X] + h * m->r[VR_U1];
    m->r[VR_Y] = m->r[VR_Y] + h * m->r[VR_U2];
    m->r[VR_V] = m->r[VR_U1]; m->r[VR_W] = m->r[VR_U2];
}
#elif defined(MODEL_KINEMATIC)
static void step_model(Model *m, double t0, double h) {
    unicycle_rk4(&m->r[VR_X], &m->r[VR_Y], &m->r[VR_TH], m->r[VR_U1], m->r[VR_U2], m->r[VR_D], h, (int)m->r[VR_SUB]);
    m->r[VR_V] = m->r[VR_U1]; m->r[VR_W] = m->r[VR_U2];
}
#else
/* plant/dynamics.py dynamic() under formation/integrate.py integrate() */
static void deriv(const Model *m, double t, const double *s, double *out) {
    const double *r = m->r;
    double force = (r[VR_U1] + r[VR_U2]) / r[VR_RW];
    double torque = r[VR_RA] * (r[VR_U1] - r[VR_U2]) / r[VR_RW];
    double th = s[2], v = s[3], w = s[4];
    double fr_v = r[VR_FVV] * v + r[VR_FCV] * tanh(v / 1e-3);
    double fr_w = r[VR_FVW] * w + r[VR_FCW] * tanh(w / 1e-3);
    double dv_ = r[VR_DV] * sin(r[VR_DVO] * t), dw_ = r[VR_DW] * cos(r[VR_DWO] * t);
    double c = cos(th), sn = sin(th), mass = r[VR_M], d = r[VR_D];
    out[0] = v * c - d * w * sn;
    out[1] = v * sn + d * w * c;
    out[2] = w;
    out[3] = (force - fr_v - dv_ + mass * d * w * w) / mass;
    out[4] = (torque - fr_w - dw_ - mass * d * w * v) / r[VR_I0];
}

static void step_model(Model *m, double t0, double h) {
    int sub = (int)m->r[VR_SUB];
    if (sub < 1) sub = 1;
    double step = h / sub;
    double x[5] = {m->r[VR_X], m->r[VR_Y], m->r[VR_TH], m->r[VR_V], m->r[VR_W]};
    double k1[5], k2[5], k3[5], k4[5], tmp[5];
    for (int i = 0; i < sub; i++) {
        double t = t0 + i * step, half = 0.5 * step;
        deriv(m, t, x, k1);
        for (int j = 0; j < 5; j++) tmp[j] = x[j] + half * k1[j];
        deriv(m, t + half, tmp, k2);
        for (int j = 0; j < 5; j++) tmp[j] = x[j] + half * k2[j];
        deriv(m, t + half, tmp, k3);
        for (int j = 0; j < 5; j++) tmp[j] = x[j] + step * k3[j];
        deriv(m, t + step, tmp, k4);
        double sixth = step / 6.0;
        for (int j = 0; j < 5; j++) x[j] = x[j] + sixth * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
    m->r[VR_X] = x[0]; m->r[VR_Y] = x[1]; m->r[VR_TH] = x[2]; m->r[VR_V] = x[3]; m->r[VR_W] = x[4];
}
#endif

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    if (type != fmi2CoSimulation) return NULL;
    Model *m = (Model *)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->cb = cb;
    strncpy(m->name, name ? name : "robot", sizeof(m->name) - 1);
    m->r[VR_D] = 0.2;
    m->r[VR_SUB] = 1;
#ifdef MODEL_DYNAMIC
    m->r[VR_M] = 10.0; m->r[VR_I0] = 5.0; m->r[VR_RW] = 0.05; m->r[VR_RA] = 0.5;
#endif
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    ((Model *)c)->time = start;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Model *m = (Model *)c;
    m->r[VR_X] = m->r[VR_X0]; m->r[VR_Y] = m->r[VR_Y0]; m->r[VR_TH] = m->r[VR_TH0];
    m->r[VR_V] = m->r[VR_V0]; m->r[VR_W] = m->r[VR_W0];
#ifndef MODEL_DYNAMIC
    m->r[VR_U1] = m->r[VR_V0]; m->r[VR_U2] = m->r[VR_W0];
#endif
    m->initialized = 1;
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return fmi2Error; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Model *m = (Model *)c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVR) { logerr(m, "unknown value reference"); return fmi2Error; }
        value[i] = m->r[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    Model *m = (Model *)c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVR) { logerr(m, "unknown value reference"); return fmi2Error; }
        m->r[vr[i]] = value[i];
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { return fmi2Error; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { return fmi2Error; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return fmi2Error; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) { return fmi2Error; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { return fmi2Error; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return fmi2Error; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) { return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) { return fmi2Error; }

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Model *m = (Model *)c;
    if (!m->initialized) { logerr(m, "doStep before initialization"); return fmi2Error; }
    if (!(h > 0.0)) { logerr(m, "communication step size must be > 0"); return fmi2Error; }
    if (m->r[VR_DX] != 0.0 || m->r[VR_DY] != 0.0 || m->r[VR_DTH] != 0.0) {
        m->r[VR_X] += m->r[VR_DX]; m->r[VR_Y] += m->r[VR_DY]; m->r[VR_TH] += m->r[VR_DTH];
        m->r[VR_DX] = m->r[VR_DY] = m->r[VR_DTH] = 0.0;
    }
    step_model(m, t, h);
    for (int j = VR_X; j <= VR_W; j++) {
        if (!isfinite(m->r[j])) { logerr(m, "state is no longer finite"); return fmi2Error; }
    }
    m->time = t + h;
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { return fmi2Error; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) { return fmi2Error; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { return fmi2Error; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) { return fmi2Error; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { return fmi2Error; }
