/* The lockstep messages' msgpack, in C: the fast decoder and encoder of the canonical payloads.
 *
 * bus/codec.py encodes and decodes every message; for the five lockstep kinds it first asks
 * this module, which handles exactly the payloads our own senders write (the envelope
 * [schema, kind, run, sender, tick, body, sent_ns] with doubles, short arrays and maps, the
 * smallest unsigned ints) and answers None for anything else, which the codec then checks in
 * Python (decode_checked, naming what is wrong). So the bytes on the wire and the payloads
 * accepted are the codec's; this only does the common case with less work. It is here because
 * every process wakes for one or two messages at a time while others share the cores, and
 * there each step of Python code runs with cold caches: the benchmarks measured it against
 * msgspec and Python (docs/performance.md). tests/property/test_wire.py holds both directions
 * to the codec's Python path, for every kind.
 *
 * encode(header, tick, layout, a, b[, sent_ns]) -> bytes | None
 *     header: the envelope's array marker and first four fields (schema, kind, run, sender)
 *     layout: MEAS  body [a: str, b: tuple of floats]
 *             PAIR  body [a: tuple of floats, b: dict of str -> float]
 *             VEC   body a: tuple of floats
 *             CLOCK body nil
 *     sent_ns: time.monotonic_ns() when not given
 * decode(payload, layout, n, prefix, sender, cls) -> (message, sent_ns) | None
 *     prefix: the envelope's array marker and first three fields (schema, kind, run)
 *     n: the length of the body's float array; sender: the only one allowed, or None for any
 *     cls: the message type, called as cls(robot, tick, state) (MEAS), cls(sender, tick,
 *     floats, named) (PAIR), cls(tick, floats) (VEC), cls(tick) (CLOCK)
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

enum { MEAS = 0, PAIR = 1, VEC = 2, CLOCK = 3 };
#define MAX_FIX 15  /* arrays and maps of up to 15 entries (one-byte headers); longer: the codec */
#define BUF 8192  /* the longest canonical payload: about 4.7 kB (15 entries with 255-byte keys) */

/* ---- encoding --------------------------------------------------------------------------- */
typedef struct { char *p, *end; } Out;

static inline int room(Out *o, Py_ssize_t n) { return o->end - o->p >= n; }

static inline int put_uint(Out *o, uint64_t n) {
    if (!room(o, 9)) return 0;
    char *p = o->p;
    if (n < 128) { *p++ = (char)n; }
    else if (n < 256) { *p++ = (char)0xcc; *p++ = (char)n; }
    else if (n < 65536) { *p++ = (char)0xcd; *p++ = (char)(n >> 8); *p++ = (char)n; }
    else if (n < 4294967296ULL) { *p++ = (char)0xce; for (int s = 24; s >= 0; s -= 8) *p++ = (char)(n >> s); }
    else { *p++ = (char)0xcf; for (int s = 56; s >= 0; s -= 8) *p++ = (char)(n >> s); }
    o->p = p;
    return 1;
}

/* msgpack's numbers are big-endian: on a little-endian host a double's 8 bytes are swapped */
static inline uint64_t big_endian64(uint64_t u) {
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
    return u;
#elif defined(__GNUC__) || defined(__clang__)
    return __builtin_bswap64(u);  /* one instruction */
#else
    uint64_t v = 0;
    for (int i = 0; i < 8; i++, u >>= 8) v = (v << 8) | (u & 0xff);
    return v;
#endif
}
static inline int put_double(Out *o, PyObject *x) {
    if (!PyFloat_CheckExact(x) || !room(o, 9)) return 0;
    double d = PyFloat_AS_DOUBLE(x);
    uint64_t u;
    memcpy(&u, &d, 8);
    u = big_endian64(u);
    *o->p = (char)0xcb;
    memcpy(o->p + 1, &u, 8);
    o->p += 9;
    return 1;
}

static int put_str(Out *o, PyObject *s) {
    if (!PyUnicode_CheckExact(s)) return 0;
    Py_ssize_t n;
    const char *u = PyUnicode_AsUTF8AndSize(s, &n);
    if (u == NULL) { PyErr_Clear(); return 0; }  /* (lone surrogates: the codec says so) */
    if (n >= 256 || !room(o, n + 2)) return 0;
    if (n < 32) { *o->p++ = (char)(0xa0 | n); }
    else { *o->p++ = (char)0xd9; *o->p++ = (char)n; }
    memcpy(o->p, u, n);
    o->p += n;
    return 1;
}

static int put_floats(Out *o, PyObject *t) {
    if (!PyTuple_CheckExact(t)) return 0;
    Py_ssize_t n = PyTuple_GET_SIZE(t);
    if (n > MAX_FIX || !room(o, 1)) return 0;
    *o->p++ = (char)(0x90 | n);
    for (Py_ssize_t i = 0; i < n; i++)
        if (!put_double(o, PyTuple_GET_ITEM(t, i))) return 0;
    return 1;
}

static int put_named(Out *o, PyObject *d) {
    if (!PyDict_CheckExact(d)) return 0;
    Py_ssize_t n = PyDict_GET_SIZE(d);
    if (n > MAX_FIX || !room(o, 1)) return 0;
    *o->p++ = (char)(0x80 | n);
    Py_ssize_t pos = 0;
    PyObject *k, *v;
    while (PyDict_Next(d, &pos, &k, &v))
        if (!put_str(o, k) || !put_double(o, v)) return 0;
    return 1;
}

static PyObject *wire_encode(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5 && nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "encode(header, tick, layout, a, b[, sent_ns])");
        return NULL;
    }
    PyObject *header = args[0], *tick = args[1], *a = args[3], *b = args[4];
    long layout = PyLong_AsLong(args[2]);
    if (layout == -1 && PyErr_Occurred()) return NULL;
    if (!PyBytes_CheckExact(header) || !PyLong_CheckExact(tick)) Py_RETURN_NONE;
    char buf[BUF];
    Out o = {buf, buf + BUF};
    Py_ssize_t hn = PyBytes_GET_SIZE(header);
    if (!room(&o, hn)) Py_RETURN_NONE;
    memcpy(o.p, PyBytes_AS_STRING(header), hn);
    o.p += hn;
    unsigned long long k = PyLong_AsUnsignedLongLong(tick);  /* (negative or past 64 bits: the codec's) */
    if (k == (unsigned long long)-1 && PyErr_Occurred()) { PyErr_Clear(); Py_RETURN_NONE; }
    if (!put_uint(&o, (uint64_t)k)) Py_RETURN_NONE;
    int ok;
    switch (layout) {
    case MEAS: ok = room(&o, 1) && (*o.p++ = (char)0x92, put_str(&o, a) && put_floats(&o, b)); break;
    case PAIR: ok = room(&o, 1) && (*o.p++ = (char)0x92, put_floats(&o, a) && put_named(&o, b)); break;
    case VEC: ok = put_floats(&o, a); break;
    case CLOCK: ok = room(&o, 1) && (*o.p++ = (char)0xc0, 1); break;
    default: ok = 0;
    }
    if (!ok) Py_RETURN_NONE;
    uint64_t sent;
    if (nargs == 6) {
        unsigned long long s = PyLong_AsUnsignedLongLong(args[5]);
        if (s == (unsigned long long)-1 && PyErr_Occurred()) { PyErr_Clear(); Py_RETURN_NONE; }
        sent = s;
    } else {
        struct timespec ts;  /* time.monotonic_ns()'s clock */
        clock_gettime(CLOCK_MONOTONIC, &ts);
        sent = (uint64_t)ts.tv_sec * 1000000000ULL + (uint64_t)ts.tv_nsec;
    }
    if (!put_uint(&o, sent)) Py_RETURN_NONE;
    return PyBytes_FromStringAndSize(buf, o.p - buf);
}

/* ---- decoding --------------------------------------------------------------------------- */
typedef struct { const unsigned char *p, *end; } In;

static inline int get_uint(In *in, uint64_t *n) {  /* the unsigned forms only */
    if (in->p >= in->end) return 0;
    unsigned c = *in->p++;
    int len;
    if (c < 128) { *n = c; return 1; }
    else if (c == 0xcc) len = 1;
    else if (c == 0xcd) len = 2;
    else if (c == 0xce) len = 4;
    else if (c == 0xcf) len = 8;
    else return 0;
    if (in->end - in->p < len) return 0;
    uint64_t v = 0;
    for (int i = 0; i < len; i++) v = (v << 8) | in->p[i];
    in->p += len;
    *n = v;
    return 1;
}

static inline PyObject *get_double(In *in) {  /* a finite double, or NULL (no error set) */
    if (in->end - in->p < 9 || *in->p != 0xcb) return NULL;
    uint64_t u;
    memcpy(&u, in->p + 1, 8);
    u = big_endian64(u);
    double d;
    memcpy(&d, &u, 8);
    if (!isfinite(d)) return NULL;
    in->p += 9;
    return PyFloat_FromDouble(d);
}

static int get_str(In *in, const char **s, Py_ssize_t *n) {
    if (in->p >= in->end) return 0;
    unsigned c = *in->p;
    Py_ssize_t len, skip;
    if ((c & 0xe0) == 0xa0) { len = c & 0x1f; skip = 1; }
    else if (c == 0xd9 && in->end - in->p >= 2) { len = in->p[1]; skip = 2; }
    else return 0;
    if (in->end - in->p < skip + len) return 0;
    *s = (const char *)in->p + skip;
    *n = len;
    in->p += skip + len;
    return 1;
}

/* The strings of a run repeat (robot ids, telemetry names): short ASCII ones are kept in a small
 * table, hashed once, and handed out again (a str is immutable, so a shared one is the same
 * value); only when a slot's string differs is a new one made, and it takes the slot. */
#define CACHE_SLOTS 64
#define CACHE_MAX_LEN 32
static PyObject *cache[CACHE_SLOTS];

static PyObject *new_str(In *in) {  /* NULL, no error set, when not a valid UTF-8 string */
    const char *s;
    Py_ssize_t n;
    if (!get_str(in, &s, &n)) return NULL;
    PyObject **slot = NULL;
    if (n <= CACHE_MAX_LEN) {
        uint32_t h = 2166136261u;  /* FNV-1a of the bytes */
        for (Py_ssize_t i = 0; i < n; i++) h = (h ^ (unsigned char)s[i]) * 16777619u;
        slot = &cache[h % CACHE_SLOTS];
        PyObject *c = *slot;
        if (c != NULL && PyUnicode_GET_LENGTH(c) == n && memcmp(PyUnicode_DATA(c), s, n) == 0) {
            Py_INCREF(c);
            return c;
        }
    }
    PyObject *u = PyUnicode_DecodeUTF8(s, n, "strict");
    if (u == NULL) {
        PyErr_Clear();
        return NULL;
    }
    if (slot != NULL && PyUnicode_IS_COMPACT_ASCII(u)) {  /* (ASCII: its characters are its bytes) */
        if (PyObject_Hash(u) == -1) PyErr_Clear();  /* (cannot fail for a str) */
        Py_INCREF(u);
        Py_XSETREF(*slot, u);
    }
    return u;
}

static PyObject *get_floats(In *in, Py_ssize_t n) {
    if (in->p >= in->end || *in->p != (0x90 | n)) return NULL;
    in->p++;
    PyObject *t = PyTuple_New(n);
    if (t == NULL) { PyErr_Clear(); return NULL; }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *x = get_double(in);
        if (x == NULL) { PyErr_Clear(); Py_DECREF(t); return NULL; }
        PyTuple_SET_ITEM(t, i, x);
    }
    return t;
}

static PyObject *get_named(In *in) {
    if (in->p >= in->end || (*in->p & 0xf0) != 0x80) return NULL;
    int n = *in->p++ & 0x0f;
    PyObject *d = PyDict_New();
    if (d == NULL) { PyErr_Clear(); return NULL; }
    for (int i = 0; i < n; i++) {
        PyObject *k = new_str(in);
        PyObject *v = k ? get_double(in) : NULL;
        if (v == NULL || PyDict_SetItem(d, k, v) < 0) {
            PyErr_Clear();
            Py_XDECREF(k);
            Py_XDECREF(v);
            Py_DECREF(d);
            return NULL;
        }
        Py_DECREF(k);
        Py_DECREF(v);
    }
    return d;
}

static PyObject *wire_decode(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "decode(payload, layout, n, prefix, sender, cls)");
        return NULL;
    }
    PyObject *payload = args[0], *prefix = args[3], *sender = args[4], *cls = args[5];
    long layout = PyLong_AsLong(args[1]);
    Py_ssize_t n = PyLong_AsSsize_t(args[2]);
    if (PyErr_Occurred()) return NULL;
    if (!PyBytes_CheckExact(payload) || !PyBytes_CheckExact(prefix) || n < 0 || n > MAX_FIX) Py_RETURN_NONE;
    In in = {(const unsigned char *)PyBytes_AS_STRING(payload), NULL};
    in.end = in.p + PyBytes_GET_SIZE(payload);
    Py_ssize_t pn = PyBytes_GET_SIZE(prefix);
    if (in.end - in.p < pn || memcmp(in.p, PyBytes_AS_STRING(prefix), pn) != 0) Py_RETURN_NONE;
    in.p += pn;
    PyObject *who = NULL, *a = NULL, *b = NULL, *msg = NULL, *sent = NULL;
    if (sender == Py_None) {
        if ((who = new_str(&in)) == NULL) goto other;
    } else {
        const char *s, *want;
        Py_ssize_t len, wn;
        if (!PyUnicode_CheckExact(sender) || (want = PyUnicode_AsUTF8AndSize(sender, &wn)) == NULL) { PyErr_Clear(); goto other; }
        if (!get_str(&in, &s, &len) || len != wn || memcmp(s, want, len) != 0) goto other;
        Py_INCREF(sender);
        who = sender;
    }
    uint64_t k, ns;
    if (!get_uint(&in, &k)) goto other;
    switch (layout) {
    case MEAS:
        if (in.p >= in.end || *in.p++ != 0x92 || (a = new_str(&in)) == NULL || (b = get_floats(&in, n)) == NULL) goto other;
        break;
    case PAIR:
        if (in.p >= in.end || *in.p++ != 0x92 || (a = get_floats(&in, n)) == NULL || (b = get_named(&in)) == NULL) goto other;
        break;
    case VEC:
        if ((a = get_floats(&in, n)) == NULL) goto other;
        break;
    case CLOCK:
        if (in.p >= in.end || *in.p++ != 0xc0) goto other;
        break;
    default:
        goto other;
    }
    if (!get_uint(&in, &ns) || in.p != in.end) goto other;
    PyObject *tick = PyLong_FromUnsignedLongLong(k);
    if (tick == NULL) goto failed;
    PyObject *argv[4];
    Py_ssize_t argc;
    switch (layout) {
    case MEAS: argv[0] = a; argv[1] = tick; argv[2] = b; argc = 3; break;
    case PAIR: argv[0] = who; argv[1] = tick; argv[2] = a; argv[3] = b; argc = 4; break;
    case VEC: argv[0] = tick; argv[1] = a; argc = 2; break;
    default: argv[0] = tick; argc = 1;
    }
    msg = PyObject_Vectorcall(cls, argv, argc, NULL);
    Py_DECREF(tick);
    if (msg == NULL) goto failed;
    if ((sent = PyLong_FromUnsignedLongLong(ns)) == NULL) goto failed;
    Py_XDECREF(who);
    Py_XDECREF(a);
    Py_XDECREF(b);
    PyObject *out = PyTuple_Pack(2, msg, sent);
    Py_DECREF(msg);
    Py_DECREF(sent);
    return out;
other:  /* not the canonical form: the codec decides */
    Py_XDECREF(who);
    Py_XDECREF(a);
    Py_XDECREF(b);
    Py_RETURN_NONE;
failed:  /* out of memory, or the message type refused its fields: an error, as the codec's */
    Py_XDECREF(who);
    Py_XDECREF(a);
    Py_XDECREF(b);
    Py_XDECREF(msg);
    return NULL;
}

static PyMethodDef methods[] = {
    {"encode", (PyCFunction)(void (*)(void))wire_encode, METH_FASTCALL, "A lockstep payload, or None: the codec's."},
    {"decode", (PyCFunction)(void (*)(void))wire_decode, METH_FASTCALL, "A lockstep message and its send time, or None: the codec's."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "bus._wire", NULL, -1, methods};

PyMODINIT_FUNC PyInit__wire(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    if (PyModule_AddIntConstant(m, "MEAS", MEAS) < 0 || PyModule_AddIntConstant(m, "PAIR", PAIR) < 0
        || PyModule_AddIntConstant(m, "VEC", VEC) < 0 || PyModule_AddIntConstant(m, "CLOCK", CLOCK) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
