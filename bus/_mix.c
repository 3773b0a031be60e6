/* The link model's counter-based generator in C: bus/links.py's splitmix64 and uniform01, the
 * same numbers for every input (64-bit unsigned arithmetic modulo 2**64, as the Python masks it).
 *
 * Every message on an impaired link costs a few of these draws (its loss, its delay), and in
 * Python each is a handful of operations on integers past 63 bits, which the compiled message
 * path does as big integers: they were a quarter of a lossy, delayed run's instructions. Where
 * this is not built (no C compiler, FORMATION_PURE_PYTHON=1) bus/links.py uses its own Python
 * functions; tests/property/test_links_mix.py holds the two to each other.
 *
 * splitmix64(x: int) -> int          x modulo 2**64, mixed
 * uniform01(key: int, tick: int, stream: int) -> float   in [0, 1), 53 bits
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>

static inline uint64_t mix(uint64_t x) {
    x += 0x9E3779B97F4A7C15ULL;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
    return x ^ (x >> 31);
}

/* an int modulo 2**64 (a negative one as Python's `& (2**64 - 1)` gives it) */
static int as_u64(PyObject *o, uint64_t *out) {
    if (!PyLong_Check(o)) {
        PyErr_Format(PyExc_TypeError, "an int is needed, not %.100s", Py_TYPE(o)->tp_name);
        return -1;
    }
    *out = (uint64_t)PyLong_AsUnsignedLongLongMask(o);
    return (*out == (uint64_t)-1 && PyErr_Occurred()) ? -1 : 0;
}

static PyObject *splitmix64(PyObject *self, PyObject *arg) {
    uint64_t x;
    if (as_u64(arg, &x) < 0) return NULL;
    return PyLong_FromUnsignedLongLong(mix(x));
}

static PyObject *uniform01(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    uint64_t key, tick, stream;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "uniform01(key, tick, stream) takes 3 arguments");
        return NULL;
    }
    if (as_u64(args[0], &key) < 0 || as_u64(args[1], &tick) < 0 || as_u64(args[2], &stream) < 0)
        return NULL;
    uint64_t u = mix(key ^ mix((tick << 4) | stream)) >> 11;
    return PyFloat_FromDouble((double)u * (1.0 / 9007199254740992.0)); /* 2**-53 */
}

static PyMethodDef methods[] = {
    {"splitmix64", splitmix64, METH_O, "SplitMix64 of x modulo 2**64."},
    {"uniform01", (PyCFunction)(void (*)(void))uniform01, METH_FASTCALL,
     "A uniform number in [0, 1) drawn for (link key, tick, stream)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_mix", NULL, -1, methods};

PyMODINIT_FUNC PyInit__mix(void) { return PyModule_Create(&module); }
