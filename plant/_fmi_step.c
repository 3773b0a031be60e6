/* plant._fmi_step: one FMU robot's tick in one call from Python, below fmpy's wrappers.
 *
 * A tick of an FMU robot is three FMI calls: set the two inputs, doStep, get the outputs.
 * Through fmpy each call builds ctypes arrays and goes through its checking wrapper (about
 * 20 us a round); here the three are made from C on arrays made once, with the FMU's own
 * functions (their addresses, from the library fmpy loaded) and the instance fmpy made.
 * The calls and the values are exactly those fmpy makes (noSetFMUStatePriorToCurrentPoint true,
 * as fmpy's default), so the trace is the same bit for bit. plant/fmu.py uses it where it is
 * built and falls back to fmpy otherwise, and for everything but the tick's three calls.
 *
 *   s = Stepper(fmi_version, set_addr, do_step_addr, get_addr, instance_addr, vr_in, vr_out)
 *   s.step(u1, u2, t, h) -> tuple of the outputs, or None if a call failed; then
 *   s.failed -> (function name, status)
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdbool.h>
#include <stdint.h>

typedef int (*set2_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get2_t)(void *, const unsigned int *, size_t, double *);
typedef int (*step2_t)(void *, double, double, int);
typedef int (*set3_t)(void *, const uint32_t *, size_t, const double *, size_t);
typedef int (*get3_t)(void *, const uint32_t *, size_t, double *, size_t);
typedef int (*step3_t)(void *, double, double, bool, bool *, bool *, bool *, double *);

#define MAX_VARS 16

typedef struct {
    PyObject_HEAD
    int version;
    void *set, *step, *get, *instance;
    unsigned int vr_in[2];
    unsigned int vr_out[MAX_VARS];
    Py_ssize_t n_out;
    const char *failed_call;
    int failed_status;
} Stepper;

static int read_refs(PyObject *seq, unsigned int *out, Py_ssize_t max, Py_ssize_t *n) {
    PyObject *fast = PySequence_Fast(seq, "value references must be a sequence");
    if (!fast) return -1;
    Py_ssize_t len = PySequence_Fast_GET_SIZE(fast);
    if (len > max) {
        Py_DECREF(fast);
        PyErr_Format(PyExc_ValueError, "at most %zd value references", max);
        return -1;
    }
    for (Py_ssize_t i = 0; i < len; i++) {
        unsigned long v = PyLong_AsUnsignedLong(PySequence_Fast_GET_ITEM(fast, i));
        if (PyErr_Occurred()) { Py_DECREF(fast); return -1; }
        out[i] = (unsigned int)v;
    }
    Py_DECREF(fast);
    *n = len;
    return 0;
}

static int Stepper_init(Stepper *self, PyObject *args, PyObject *kw) {
    unsigned long long set, step, get, instance;
    PyObject *vr_in, *vr_out;
    Py_ssize_t n_in = 0;
    if (!PyArg_ParseTuple(args, "iKKKKOO", &self->version, &set, &step, &get, &instance, &vr_in,
                          &vr_out))
        return -1;
    if (self->version != 2 && self->version != 3) {
        PyErr_SetString(PyExc_ValueError, "FMI version must be 2 or 3");
        return -1;
    }
    if (!set || !step || !get || !instance) {
        PyErr_SetString(PyExc_ValueError, "a function or the instance is NULL");
        return -1;
    }
    self->set = (void *)(uintptr_t)set;
    self->step = (void *)(uintptr_t)step;
    self->get = (void *)(uintptr_t)get;
    self->instance = (void *)(uintptr_t)instance;
    if (read_refs(vr_in, self->vr_in, 2, &n_in) < 0) return -1;
    if (n_in != 2) {
        PyErr_SetString(PyExc_ValueError, "two inputs");
        return -1;
    }
    if (read_refs(vr_out, self->vr_out, MAX_VARS, &self->n_out) < 0) return -1;
    return 0;
}

static PyObject *fail(Stepper *self, const char *call, int status) {
    self->failed_call = call;
    self->failed_status = status;
    Py_RETURN_NONE;
}

static PyObject *Stepper_step(Stepper *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "step(u1, u2, t, h)");
        return NULL;
    }
    double u[2], t, h, out[MAX_VARS];
    u[0] = PyFloat_AsDouble(args[0]);
    u[1] = PyFloat_AsDouble(args[1]);
    t = PyFloat_AsDouble(args[2]);
    h = PyFloat_AsDouble(args[3]);
    if (PyErr_Occurred()) return NULL;
    int status;
    /* a status above Warning (1) is a failure, as fmpy has it */
    if (self->version == 2) {
        status = ((set2_t)self->set)(self->instance, self->vr_in, 2, u);
        if (status > 1) return fail(self, "fmi2SetReal", status);
        status = ((step2_t)self->step)(self->instance, t, h, 1);
        if (status > 1) return fail(self, "fmi2DoStep", status);
        status = ((get2_t)self->get)(self->instance, self->vr_out, (size_t)self->n_out, out);
        if (status > 1) return fail(self, "fmi2GetReal", status);
    } else {
        bool event = false, terminate = false, early = false;
        double last = 0.0;
        status = ((set3_t)self->set)(self->instance, self->vr_in, 2, u, 2);
        if (status > 1) return fail(self, "fmi3SetFloat64", status);
        status = ((step3_t)self->step)(self->instance, t, h, true, &event, &terminate, &early,
                                       &last);
        if (status > 1) return fail(self, "fmi3DoStep", status);
        status = ((get3_t)self->get)(self->instance, self->vr_out, (size_t)self->n_out, out,
                                     (size_t)self->n_out);
        if (status > 1) return fail(self, "fmi3GetFloat64", status);
    }
    PyObject *result = PyTuple_New(self->n_out);
    if (!result) return NULL;
    for (Py_ssize_t i = 0; i < self->n_out; i++) {
        PyObject *f = PyFloat_FromDouble(out[i]);
        if (!f) { Py_DECREF(result); return NULL; }
        PyTuple_SET_ITEM(result, i, f);
    }
    return result;
}

static PyObject *Stepper_failed(Stepper *self, void *closure) {
    if (!self->failed_call) Py_RETURN_NONE;
    return Py_BuildValue("(si)", self->failed_call, self->failed_status);
}

static PyMethodDef Stepper_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Stepper_step, METH_FASTCALL,
     "step(u1, u2, t, h): set the inputs, doStep, get the outputs (None if a call failed)"},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Stepper_getset[] = {
    {"failed", (getter)Stepper_failed, NULL, "(function, status) of the call that failed", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject StepperType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "plant._fmi_step.Stepper",
    .tp_basicsize = sizeof(Stepper),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One FMU robot's tick (set inputs, doStep, get outputs) in one call.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Stepper_init,
    .tp_methods = Stepper_methods,
    .tp_getset = Stepper_getset,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fmi_step", "An FMU robot's tick in one call.", -1, NULL,
};

PyMODINIT_FUNC PyInit__fmi_step(void) {
    if (PyType_Ready(&StepperType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (!m) return NULL;
    Py_INCREF(&StepperType);
    if (PyModule_AddObject(m, "Stepper", (PyObject *)&StepperType) < 0) {
        Py_DECREF(&StepperType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
