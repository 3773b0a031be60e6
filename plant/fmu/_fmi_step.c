/* plant.fmu._fmi_step: FMU robots' ticks without fmpy's per-call wrappers, and the channel
 * between the plant and the process that hosts its FMUs.
 *
 * Stepper: one FMU robot's tick in one call. A tick is three FMI calls: set the two inputs,
 * doStep, get the outputs. Through fmpy each call builds ctypes arrays and goes through its
 * checking wrapper (about 20 us a round); here the three are made from C on arrays made once,
 * with the FMU's own functions (their addresses, from the library fmpy loaded) and the instance
 * fmpy made. The calls and the values are exactly those fmpy makes (noSetFMUStatePriorToCurrent
 * Point true, as fmpy's default), so the trace is the same bit for bit.
 *
 *   s = Stepper(fmi_version, set_addr, do_step_addr, get_addr, instance_addr, vr_in, vr_out)
 *   s.step(u1, u2, t, h) -> tuple of the outputs, or None if a call failed; then
 *   s.failed -> (function name, status)
 *
 * Channel: a request and its answer through shared memory (plant.fmu.host): the plant writes a
 * tick's inputs for the robots it steps and raises the request counter; the host process steps
 * each robot's Stepper and raises the answer counter. The host waits on a futex; the plant, which
 * goes on with its tick meanwhile, spins briefly for the answer, then waits on a futex. The
 * host writes the call it is in before each call, so that a call that never returns or crashes
 * its process can be named by the plant, whose wait gives up at its deadline, when the host's
 * process has ended, when cancelled, or on a signal.
 *
 *   plant: c = Channel(shm, capacity, host_pid); seq = c.begin(t, h, indices, inputs); the
 *          plant goes on with its tick; c.collect(seq, n_out, timeout) -> list of output
 *          tuples, or None and c.failure = (kind, robot, call, status);
 *          c.post(op) (another request: its answer comes by the pipe); c.cancel()
 *   host:  c = Channel(shm, capacity); c.serve(steppers) -> op of a request not a step;
 *          c.mark(robot, call); c.ack()
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdbool.h>
#include <stdint.h>
#include <string.h>
#include <errno.h>
#include <time.h>
#include <signal.h>
#include <unistd.h>
#include <sys/wait.h>
#include <sys/syscall.h>
#include <linux/futex.h>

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

#define CALL_LEN 32

static void mark_call(char *slot, const char *name) {
    if (slot) {
        strncpy(slot, name, CALL_LEN - 1);
        slot[CALL_LEN - 1] = 0;
    }
}

/* The tick's three calls: 0, or the failing status (its call in *call). Before each call its
 * name is written into ``slot`` where one is given (the channel's: see Channel). */
static int stepper_tick(Stepper *self, const double u[2], double t, double h, double *out,
                        const char **call, char *slot) {
    int status;
    /* a status above Warning (1) is a failure, as fmpy has it */
    if (self->version == 2) {
        mark_call(slot, *call = "fmi2SetReal");
        status = ((set2_t)self->set)(self->instance, self->vr_in, 2, u);
        if (status > 1) return status;
        mark_call(slot, *call = "fmi2DoStep");
        status = ((step2_t)self->step)(self->instance, t, h, 1);
        if (status > 1) return status;
        mark_call(slot, *call = "fmi2GetReal");
        status = ((get2_t)self->get)(self->instance, self->vr_out, (size_t)self->n_out, out);
        if (status > 1) return status;
    } else {
        bool event = false, terminate = false, early = false;
        double last = 0.0;
        mark_call(slot, *call = "fmi3SetFloat64");
        status = ((set3_t)self->set)(self->instance, self->vr_in, 2, u, 2);
        if (status > 1) return status;
        mark_call(slot, *call = "fmi3DoStep");
        status = ((step3_t)self->step)(self->instance, t, h, true, &event, &terminate, &early,
                                       &last);
        if (status > 1) return status;
        mark_call(slot, *call = "fmi3GetFloat64");
        status = ((get3_t)self->get)(self->instance, self->vr_out, (size_t)self->n_out, out,
                                     (size_t)self->n_out);
        if (status > 1) return status;
    }
    return 0;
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
    const char *call = "";
    int status = stepper_tick(self, u, t, h, out, &call, NULL);
    if (status) return fail(self, call, status);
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
    .tp_name = "plant.fmu._fmi_step.Stepper",
    .tp_basicsize = sizeof(Stepper),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One FMU robot's tick (set inputs, doStep, get outputs) in one call.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Stepper_init,
    .tp_methods = Stepper_methods,
    .tp_getset = Stepper_getset,
};

/* ------------------------------------------------------------------------ the channel */

enum { OP_STEP = 1, OP_PIPE = 2, OP_QUIT = 3 };
enum { WAIT_OK = 0, WAIT_TIMEOUT = 1, WAIT_DIED = 2, WAIT_CANCELLED = 3, WAIT_SIGNAL = -1 };
#define OUT_SLOTS 8          /* outputs a robot may have on the channel */
#define HEADER 128           /* bytes before the arrays */
#define PLANT_SPIN_S 50e-6   /* the plant spins this long for an answer, then sleeps */
#define SLICE_S 0.02         /* a sleeping wait looks at deadlines, signals and the host this often */
#define EARLY_GAP_S 400e-6   /* requests this close: the host wakes before the next one is due */
#define EARLY_S 25e-6        /* and spins from this long before it to this long after */

typedef struct {
    uint32_t req;     /* raised by the plant for each request (a futex) */
    uint32_t resp;    /* set to the request's number by the host when it is answered (a futex) */
    uint32_t op;      /* what the request is: OP_* */
    int32_t status;   /* 0, or 1: a call failed (robot, fstatus, call) */
    int32_t robot;    /* the robot whose call is in progress (-1: none) */
    int32_t fstatus;  /* the failing call's status */
    uint32_t count;   /* robots in this step */
    uint32_t pad;
    double t, h;
    char call[CALL_LEN];  /* the call in progress (or the one that failed) */
} Header;

typedef struct {
    PyObject_HEAD
    Py_buffer view;
    int has_view;
    Header *hd;
    int32_t *index;
    double *in, *out;
    uint32_t capacity;
    pid_t pid;         /* plant side: the host's process, watched while waiting */
    uint32_t seq;      /* plant: the last request made; host: the last one seen */
    volatile int cancelled;
    double gap_s;      /* host: the usual time from an answer to the next request */
    double done_s;     /* host: when it last answered a step */
    double waited_s;   /* plant: the time its steps waited for the host, in all */
    unsigned long long steps;
    PyObject *failure;
} Channel;

static size_t channel_bytes(uint32_t capacity) {
    size_t index = ((size_t)capacity * 4 + 7) & ~(size_t)7;
    return HEADER + index + (size_t)capacity * 8 * (2 + OUT_SLOTS);
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ __volatile__("yield");
#endif
}

static uint32_t load(uint32_t *p) { return __atomic_load_n(p, __ATOMIC_ACQUIRE); }
static void store(uint32_t *p, uint32_t v) { __atomic_store_n(p, v, __ATOMIC_RELEASE); }

static void futex_wait(uint32_t *p, uint32_t expected, double timeout_s) {
    struct timespec ts, *tsp = NULL;
    if (timeout_s >= 0) {
        ts.tv_sec = (time_t)timeout_s;
        ts.tv_nsec = (long)((timeout_s - (double)ts.tv_sec) * 1e9);
        tsp = &ts;
    }
    syscall(SYS_futex, p, FUTEX_WAIT, expected, tsp, NULL, 0);
}

static void futex_wake(uint32_t *p) { syscall(SYS_futex, p, FUTEX_WAKE, 1, NULL, NULL, 0); }

static int Channel_init(Channel *self, PyObject *args, PyObject *kw) {
    PyObject *buffer;
    unsigned int capacity;
    int pid = 0;
    if (!PyArg_ParseTuple(args, "OI|i", &buffer, &capacity, &pid)) return -1;
    if (PyObject_GetBuffer(buffer, &self->view, PyBUF_WRITABLE) < 0) return -1;
    self->has_view = 1;
    if ((size_t)self->view.len < channel_bytes(capacity)) {
        PyErr_SetString(PyExc_ValueError, "the shared memory is too small for that capacity");
        return -1;
    }
    char *base = (char *)self->view.buf;
    self->hd = (Header *)base;
    self->index = (int32_t *)(base + HEADER);
    self->in = (double *)(base + HEADER + (((size_t)capacity * 4 + 7) & ~(size_t)7));
    self->out = self->in + (size_t)capacity * 2;
    self->capacity = capacity;
    self->pid = (pid_t)pid;
    self->seq = 0;  /* (a fresh channel: a request may already wait for the host) */
    self->cancelled = 0;
    self->gap_s = 1.0;
    self->done_s = 0.0;
    Py_XSETREF(self->failure, Py_NewRef(Py_None));
    return 0;
}

static void Channel_dealloc(Channel *self) {
    if (self->has_view) PyBuffer_Release(&self->view);
    Py_XDECREF(self->failure);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Has the host's process ended? (Not reaped: its parent's Popen still sees its status.) */
static int host_ended(Channel *self, int *how) {
    if (self->pid <= 0) return 0;
    siginfo_t info;
    memset(&info, 0, sizeof info);
    if (waitid(P_PID, (id_t)self->pid, &info, WEXITED | WNOHANG | WNOWAIT) != 0) return 0;
    if (info.si_pid != self->pid) return 0;
    *how = (info.si_code == CLD_EXITED) ? info.si_status : -info.si_status;
    return 1;
}

/* Wait for the answer to request ``seq``: WAIT_* (WAIT_SIGNAL with a Python exception set). */
static int wait_answer(Channel *self, uint32_t seq, double timeout_s, int *how) {
    Header *hd = self->hd;
    double start = now_s(), deadline = start + timeout_s;
    int answered = 0;
    Py_BEGIN_ALLOW_THREADS
    while (!(answered = (load(&hd->resp) == seq)) && now_s() - start < PLANT_SPIN_S) cpu_relax();
    Py_END_ALLOW_THREADS
    while (!answered) {
        if (self->cancelled) return WAIT_CANCELLED;
        if (host_ended(self, how)) {
            if (load(&hd->resp) == seq) break;  /* (it answered, then ended) */
            return WAIT_DIED;
        }
        double now = now_s();
        if (now >= deadline) return WAIT_TIMEOUT;
        if (PyErr_CheckSignals() < 0) return WAIT_SIGNAL;
        double slice = deadline - now < SLICE_S ? deadline - now : SLICE_S;
        Py_BEGIN_ALLOW_THREADS
        uint32_t cur = load(&hd->resp);
        if (cur != seq) futex_wait(&hd->resp, cur, slice);
        answered = load(&hd->resp) == seq;
        Py_END_ALLOW_THREADS
    }
    return WAIT_OK;
}

static const char *WAIT_KINDS[] = {"ok", "timeout", "died", "cancelled"};

static PyObject *failure_tuple(Channel *self, const char *kind, int status) {
    char call[CALL_LEN];
    memcpy(call, self->hd->call, CALL_LEN);
    call[CALL_LEN - 1] = 0;
    return Py_BuildValue("(sisi)", kind, (int)self->hd->robot, call, status);
}

static uint32_t post(Channel *self, uint32_t op) {
    store(&self->hd->op, op);
    uint32_t seq = ++self->seq;
    store(&self->hd->req, seq);
    futex_wake(&self->hd->req);
    return seq;
}

/* plant: write a tick's inputs and ask the host to step them (the answer: Channel_collect) */
static PyObject *Channel_begin(Channel *self, PyObject *args) {
    double t, h;
    PyObject *indices, *inputs;
    if (!PyArg_ParseTuple(args, "ddOO", &t, &h, &indices, &inputs)) return NULL;
    if (!PyList_Check(indices) || !PyList_Check(inputs)) {
        PyErr_SetString(PyExc_TypeError, "begin(t, h, indices, inputs): lists");
        return NULL;
    }
    Py_ssize_t n = PyList_GET_SIZE(indices);
    if (n > (Py_ssize_t)self->capacity || PyList_GET_SIZE(inputs) != 2 * n) {
        PyErr_SetString(PyExc_ValueError, "begin: sizes do not agree with the channel");
        return NULL;
    }
    Header *hd = self->hd;
    hd->t = t;
    hd->h = h;
    hd->count = (uint32_t)n;
    for (Py_ssize_t i = 0; i < n; i++) {
        long idx = PyLong_AsLong(PyList_GET_ITEM(indices, i));
        if (idx < 0 || idx >= (long)self->capacity) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "begin: a bad robot index");
            return NULL;
        }
        self->index[i] = (int32_t)idx;
        self->in[2 * idx] = PyFloat_AsDouble(PyList_GET_ITEM(inputs, 2 * i));
        self->in[2 * idx + 1] = PyFloat_AsDouble(PyList_GET_ITEM(inputs, 2 * i + 1));
    }
    if (PyErr_Occurred()) return NULL;
    return PyLong_FromUnsignedLong(post(self, OP_STEP));
}

/* plant: the outputs of the step ``seq`` began (a list of tuples, n_out[i] values for the i-th
 * robot), or None with ``failure`` set */
static PyObject *Channel_collect(Channel *self, PyObject *args) {
    unsigned int seq;
    PyObject *n_out;
    double timeout;
    if (!PyArg_ParseTuple(args, "IOd", &seq, &n_out, &timeout)) return NULL;
    if (!PyList_Check(n_out) || PyList_GET_SIZE(n_out) != (Py_ssize_t)self->hd->count) {
        PyErr_SetString(PyExc_TypeError, "collect(seq, n_out, timeout): a list of the step's size");
        return NULL;
    }
    Header *hd = self->hd;
    Py_ssize_t n = PyList_GET_SIZE(n_out);
    int how = 0;
    double t0 = now_s();
    int got = wait_answer(self, seq, timeout, &how);
    self->waited_s += now_s() - t0;
    self->steps++;
    if (got == WAIT_SIGNAL) return NULL;
    if (got != WAIT_OK) {
        Py_XSETREF(self->failure, failure_tuple(self, WAIT_KINDS[got], how));
        Py_RETURN_NONE;
    }
    if (hd->status != 0) {
        Py_XSETREF(self->failure, failure_tuple(self, "status", hd->fstatus));
        Py_RETURN_NONE;
    }
    PyObject *result = PyList_New(n);
    if (!result) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        long k = PyLong_AsLong(PyList_GET_ITEM(n_out, i));
        if (k < 0 || k > OUT_SLOTS) k = OUT_SLOTS;
        double *o = self->out + (size_t)self->index[i] * OUT_SLOTS;
        PyObject *tup = PyTuple_New(k);
        if (!tup) { Py_DECREF(result); return NULL; }
        for (long j = 0; j < k; j++) {
            PyObject *f = PyFloat_FromDouble(o[j]);
            if (!f) { Py_DECREF(tup); Py_DECREF(result); return NULL; }
            PyTuple_SET_ITEM(tup, j, f);
        }
        PyList_SET_ITEM(result, i, tup);
    }
    return result;
}

static PyObject *Channel_post(Channel *self, PyObject *arg) {
    long op = PyLong_AsLong(arg);
    if (op == -1 && PyErr_Occurred()) return NULL;
    return PyLong_FromUnsignedLong(post(self, (uint32_t)op));
}

/* plant: wait for the answer to the request ``seq`` made by post (or the host's end) */
static PyObject *Channel_wait(Channel *self, PyObject *args) {
    unsigned int seq;
    double timeout;
    if (!PyArg_ParseTuple(args, "Id", &seq, &timeout)) return NULL;
    int how = 0;
    int got = wait_answer(self, seq, timeout, &how);
    if (got == WAIT_SIGNAL) return NULL;
    if (got != WAIT_OK) {
        Py_XSETREF(self->failure, failure_tuple(self, WAIT_KINDS[got], how));
        Py_RETURN_FALSE;
    }
    Py_RETURN_TRUE;
}

static PyObject *Channel_cancel(Channel *self, PyObject *unused) {
    self->cancelled = 1;
    futex_wake(&self->hd->resp);
    Py_RETURN_NONE;
}

/* host: wait for the next request. Asleep; but where requests come quickly and regularly (a
 * fast run in one process), it sleeps until shortly before the next one is due and spins from
 * then: a sleeping processor takes tens of microseconds to wake (on a virtual machine more), and
 * the plant would wait them out every tick. Where ticks are slower (processes: a millisecond
 * and more) it just sleeps, leaving the cores to the run's processes. */
static uint32_t wait_request(Channel *self) {
    Header *hd = self->hd;
    uint32_t seq;
    double gap = self->gap_s;
    if (self->done_s > 0 && gap < EARLY_GAP_S) {
        double due = self->done_s + gap, now = now_s();
        if (due - EARLY_S > now) futex_wait(&hd->req, self->seq, due - EARLY_S - now);
        double until = due + EARLY_S;
        while ((seq = load(&hd->req)) == self->seq && now_s() < until) cpu_relax();
    }
    while ((seq = load(&hd->req)) == self->seq) futex_wait(&hd->req, self->seq, -1.0);
    if (self->done_s > 0) {
        double since = now_s() - self->done_s;
        self->gap_s = self->gap_s >= 1.0 ? since : 0.875 * self->gap_s + 0.125 * since;
    }
    return seq;
}

static PyObject *Channel_serve(Channel *self, PyObject *list) {
    if (!PyList_Check(list)) {
        PyErr_SetString(PyExc_TypeError, "serve(steppers): a list");
        return NULL;
    }
    Py_ssize_t n = PyList_GET_SIZE(list);
    Stepper **st = PyMem_Calloc(n > 0 ? (size_t)n : 1, sizeof(Stepper *));
    if (!st) return PyErr_NoMemory();
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *o = PyList_GET_ITEM(list, i);
        if (o != Py_None && !PyObject_TypeCheck(o, &StepperType)) {
            PyMem_Free(st);
            PyErr_SetString(PyExc_TypeError, "serve: steppers (or None)");
            return NULL;
        }
        st[i] = o == Py_None ? NULL : (Stepper *)o;
        if (st[i] && st[i]->n_out > OUT_SLOTS) {
            PyMem_Free(st);
            PyErr_SetString(PyExc_ValueError, "serve: a robot with too many outputs");
            return NULL;
        }
    }
    Header *hd = self->hd;
    uint32_t op;
    Py_BEGIN_ALLOW_THREADS
    for (;;) {
        uint32_t seq = wait_request(self);
        self->seq = seq;
        op = load(&hd->op);
        if (op != OP_STEP) break;
        int32_t status = 0;
        for (uint32_t i = 0; i < hd->count && i < self->capacity; i++) {
            int32_t idx = self->index[i];
            hd->robot = idx;
            if (idx < 0 || idx >= n || st[idx] == NULL) {
                mark_call(hd->call, "(no such robot)");
                hd->fstatus = 3;
                status = 1;
                break;
            }
            const char *call = "";
            int code = stepper_tick(st[idx], self->in + 2 * (size_t)idx, hd->t, hd->h,
                                    self->out + (size_t)idx * OUT_SLOTS, &call, hd->call);
            if (code) {
                hd->fstatus = code;
                status = 1;
                break;
            }
        }
        hd->status = status;
        if (!status) {
            hd->robot = -1;
            hd->call[0] = 0;
        }
        self->done_s = now_s();
        store(&hd->resp, seq);
        futex_wake(&hd->resp);
    }
    Py_END_ALLOW_THREADS
    PyMem_Free(st);
    return PyLong_FromUnsignedLong(op);
}

/* host: the call about to be made (robot -1 and "" for none) */
static PyObject *Channel_mark(Channel *self, PyObject *args) {
    int robot;
    const char *call;
    if (!PyArg_ParseTuple(args, "is", &robot, &call)) return NULL;
    self->hd->robot = robot;
    mark_call(self->hd->call, call);
    Py_RETURN_NONE;
}

/* host: the request last served (not a step) is answered */
static PyObject *Channel_ack(Channel *self, PyObject *unused) {
    store(&self->hd->resp, self->seq);
    futex_wake(&self->hd->resp);
    Py_RETURN_NONE;
}

static PyObject *Channel_current(Channel *self, PyObject *unused) {
    return failure_tuple(self, "current", 0);
}

static PyObject *Channel_failure(Channel *self, void *closure) {
    return Py_NewRef(self->failure ? self->failure : Py_None);
}

static PyObject *channel_size(PyObject *module, PyObject *arg) {
    long capacity = PyLong_AsLong(arg);
    if (capacity == -1 && PyErr_Occurred()) return NULL;
    if (capacity < 0) {
        PyErr_SetString(PyExc_ValueError, "capacity >= 0");
        return NULL;
    }
    return PyLong_FromSize_t(channel_bytes((uint32_t)capacity));
}

static PyMethodDef Channel_methods[] = {
    {"begin", (PyCFunction)Channel_begin, METH_VARARGS,
     "begin(t, h, indices, inputs) -> seq: ask the host for the robots' tick (plant side)"},
    {"collect", (PyCFunction)Channel_collect, METH_VARARGS,
     "collect(seq, n_out, timeout_s) -> list of output tuples, or None (plant side)"},
    {"post", (PyCFunction)Channel_post, METH_O, "post(op) -> its number (plant side)"},
    {"wait", (PyCFunction)Channel_wait, METH_VARARGS,
     "wait(seq, timeout_s) -> True once answered, False on failure (plant side)"},
    {"cancel", (PyCFunction)Channel_cancel, METH_NOARGS, "give up the wait in progress"},
    {"serve", (PyCFunction)Channel_serve, METH_O,
     "serve(steppers) -> the op of the first request that is not a step (host side)"},
    {"mark", (PyCFunction)Channel_mark, METH_VARARGS, "mark(robot, call) (host side)"},
    {"ack", (PyCFunction)Channel_ack, METH_NOARGS, "answer the request served (host side)"},
    {"current", (PyCFunction)Channel_current, METH_NOARGS, "(kind, robot, call, status)"},
    {NULL, NULL, 0, NULL},
};

static PyObject *Channel_stats(Channel *self, void *closure) {
    return Py_BuildValue("(Kd)", self->steps, self->waited_s);
}

static PyGetSetDef Channel_getset[] = {
    {"stats", (getter)Channel_stats, NULL, "(steps, seconds the plant waited for them)", NULL},
    {"failure", (getter)Channel_failure, NULL, "(kind, robot, call, status) of a failed wait",
     NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject ChannelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "plant.fmu._fmi_step.Channel",
    .tp_basicsize = sizeof(Channel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Requests and answers between the plant and its FMU host, in shared memory.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Channel_init,
    .tp_dealloc = (destructor)Channel_dealloc,
    .tp_methods = Channel_methods,
    .tp_getset = Channel_getset,
};

static PyMethodDef module_methods[] = {
    {"channel_size", channel_size, METH_O, "bytes of shared memory a channel of N robots needs"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fmi_step", "FMU robots' ticks in one call, and the FMU host's channel.",
    -1, module_methods,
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
    if (PyType_Ready(&ChannelType) < 0) return NULL;
    Py_INCREF(&ChannelType);
    if (PyModule_AddObject(m, "Channel", (PyObject *)&ChannelType) < 0) {
        Py_DECREF(&ChannelType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
