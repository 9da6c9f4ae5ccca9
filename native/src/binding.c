/*
 * binding.c - the CPython module shgrad_native: the only file that knows
 * Python. Limited API (abi3, 3.11+) so one wheel serves every Blender from
 * 4.2 (Python 3.11) to 5.x (3.13); arrays come in through the buffer
 * protocol, so no numpy headers are needed. Every buffer is checked (format,
 * dimensions, shape, contiguity) before C sees it; the GIL is released while
 * the kernel runs.
 */
#define Py_LIMITED_API 0x030B0000
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "shgrad.h"

#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------ buffers */

typedef struct {
    Py_buffer view;
    int held;
} held_buffer;

static void release(held_buffer *b) {
    if (b->held) PyBuffer_Release(&b->view);
    b->held = 0;
}

/* Accepts native-order formats of the given kind ('d' double, 'i' int32,
 * 'B'/'?' byte). */
static int format_ok(const char *fmt, char kind, Py_ssize_t itemsize) {
    if (!fmt) fmt = "B";
    if (*fmt == '@' || *fmt == '=' || *fmt == '<') fmt++;
    if (kind == 'd') return strcmp(fmt, "d") == 0 && itemsize == 8;
    if (kind == 'i') return (strcmp(fmt, "i") == 0 || strcmp(fmt, "l") == 0) && itemsize == 4;
    if (kind == 'B') return (strcmp(fmt, "B") == 0 || strcmp(fmt, "?") == 0 || strcmp(fmt, "b") == 0) && itemsize == 1;
    if (kind == 'q') return (strcmp(fmt, "q") == 0 || strcmp(fmt, "l") == 0) && itemsize == 8;
    if (kind == 'f') return strcmp(fmt, "f") == 0 && itemsize == 4;
    return 0;
}

static const char *kind_name(char kind) {
    return kind == 'd' ? "float64" : kind == 'f' ? "float32" : kind == 'i' ? "int32" : kind == 'q' ? "int64"
                                                                                     : "uint8/bool";
}

/* Gets a C-contiguous buffer of `ndim` dimensions; shape[k] < 0 means any
 * extent, otherwise it must match. Raises TypeError/ValueError naming `name`. */
static int get_array(PyObject *obj, const char *name, char kind, int ndim, const Py_ssize_t *shape,
                     int writable, held_buffer *out) {
    out->held = 0;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &out->view, flags) != 0) {
        PyErr_Clear();
        /* Distinguish "not an array at all" from "wrong layout". */
        Py_buffer probe;
        if (PyObject_GetBuffer(obj, &probe, PyBUF_RECORDS_RO) == 0) {
            PyBuffer_Release(&probe);
            PyErr_Format(PyExc_ValueError, "%s must be a C-contiguous%s array", name, writable ? ", writable" : "");
        } else {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError, "%s must be a %s array supporting the buffer protocol, not %R", name,
                         kind_name(kind), (PyObject *)Py_TYPE(obj));
        }
        return -1;
    }
    out->held = 1;
    if (!format_ok(out->view.format, kind, out->view.itemsize)) {
        PyErr_Format(PyExc_TypeError, "%s must have dtype %s (got format '%s')", name, kind_name(kind),
                     out->view.format ? out->view.format : "B");
        release(out);
        return -1;
    }
    if (out->view.ndim != ndim) {
        PyErr_Format(PyExc_ValueError, "%s must have %d dimension(s), got %d", name, ndim, out->view.ndim);
        release(out);
        return -1;
    }
    for (int k = 0; k < ndim; k++) {
        if (shape[k] >= 0 && out->view.shape[k] != shape[k]) {
            PyErr_Format(PyExc_ValueError, "%s has extent %zd along axis %d, expected %zd", name,
                         out->view.shape[k], k, shape[k]);
            release(out);
            return -1;
        }
    }
    return 0;
}

static int get_array(PyObject *obj, const char *name, char kind, int ndim, const Py_ssize_t *shape,
                     int writable, held_buffer *out);

/* A colour-factor mix (3, n_mix), 1 <= n_mix <= 3 (0, or -1 with a ValueError set). */
static int get_mix(PyObject *obj, held_buffer *out) {
    const Py_ssize_t smix[2] = {3, -1};
    if (get_array(obj, "mix", 'd', 2, smix, 0, out)) return -1;
    if (out->view.shape[1] < 1 || out->view.shape[1] > 3) {
        PyErr_Format(PyExc_ValueError, "mix must have shape (3, 1..3), got (3, %zd)", out->view.shape[1]);
        return -1;
    }
    return 0;
}

static PyObject *raise_status(shg_status st) {
    PyObject *type = PyExc_RuntimeError;
    if (st == SHG_ERR_INVALID_ARGUMENT || st == SHG_ERR_INVALID_POLYGON || st == SHG_ERR_INVALID_SPHERE ||
        st == SHG_ERR_UNSUPPORTED_ISA)
        type = PyExc_ValueError;
    else if (st == SHG_ERR_OUT_OF_MEMORY)
        type = PyExc_MemoryError;
    else if (st == SHG_ERR_CANCELLED) {
        PyObject *mod = PyImport_ImportModule("shgrad_native");
        PyObject *cancelled = mod ? PyObject_GetAttrString(mod, "Cancelled") : NULL;
        Py_XDECREF(mod);
        if (cancelled) {
            PyErr_SetString(cancelled, "evaluation cancelled");
            Py_DECREF(cancelled);
            return NULL;
        }
        PyErr_Clear();
    }
    PyErr_SetString(type, shg_last_error_message());
    return NULL;
}

/* ---------------------------------------------------------------- Job */

typedef struct {
    PyObject_HEAD
    shg_job job;
} JobObject;

static PyObject *job_new(PyTypeObject *type, PyObject *args, PyObject *kw) {
    (void)args; (void)kw;
    allocfunc alloc = (allocfunc)PyType_GetSlot(type, Py_tp_alloc);
    JobObject *self = (JobObject *)alloc(type, 0);
    if (self) shg_job_init(&self->job);
    return (PyObject *)self;
}

static void job_dealloc(PyObject *self) {
    PyTypeObject *type = Py_TYPE(self);
    freefunc tp_free = (freefunc)PyType_GetSlot(type, Py_tp_free);
    tp_free(self);
    Py_DECREF(type);
}

static PyObject *job_cancel(PyObject *self, PyObject *unused) {
    (void)unused;
    shg_job_cancel(&((JobObject *)self)->job);
    Py_RETURN_NONE;
}

static PyObject *job_get_progress(PyObject *self, void *c) {
    (void)c;
    return PyLong_FromLongLong(shg_job_progress(&((JobObject *)self)->job));
}
static PyObject *job_get_total(PyObject *self, void *c) {
    (void)c;
    return PyLong_FromLongLong(((JobObject *)self)->job.total);
}
static PyObject *job_get_cancelled(PyObject *self, void *c) {
    (void)c;
    return PyBool_FromLong(((JobObject *)self)->job.cancel != 0);
}

static PyMethodDef job_methods[] = {
    {"cancel", job_cancel, METH_NOARGS, "Ask the running evaluation to stop (safe from any thread)."},
    {NULL, NULL, 0, NULL}};
static PyGetSetDef job_getset[] = {
    {"progress", job_get_progress, NULL, "points finished so far", NULL},
    {"total", job_get_total, NULL, "points in the evaluation", NULL},
    {"cancelled", job_get_cancelled, NULL, "whether cancel() was called", NULL},
    {NULL, NULL, NULL, NULL, NULL}};
static PyType_Slot job_slots[] = {
    {Py_tp_doc, "Progress counter and cancel flag shared with a running evaluation."},
    {Py_tp_new, job_new},
    {Py_tp_dealloc, job_dealloc},
    {Py_tp_methods, job_methods},
    {Py_tp_getset, job_getset},
    {0, NULL}};
static PyType_Spec job_spec = {"shgrad_native.Job", sizeof(JobObject), 0, Py_TPFLAGS_DEFAULT, job_slots};
static PyObject *g_job_type; /* owned by the module */

/* ------------------------------------------------------------- lights */

static const char *LIGHTSET_CAPSULE = "shgrad_native.lightset";

static void lightset_capsule_free(PyObject *cap) {
    shg_lightset_destroy(PyCapsule_GetPointer(cap, LIGHTSET_CAPSULE));
}

static PyObject *py_lightset_create(PyObject *mod, PyObject *args) {
    (void)mod;
    PyObject *ov, *oc, *orad, *otwo;
    if (!PyArg_ParseTuple(args, "OOOO:lightset_create", &ov, &oc, &orad, &otwo)) return NULL;
    held_buffer v = {0}, c = {0}, r = {0}, t = {0};
    const Py_ssize_t sv[2] = {-1, 3}, sc[1] = {-1};
    PyObject *result = NULL;
    if (get_array(ov, "vertices", 'd', 2, sv, 0, &v) || get_array(oc, "counts", 'i', 1, sc, 0, &c)) goto done;
    const Py_ssize_t P = c.view.shape[0];
    const Py_ssize_t sr[2] = {P, 3}, st[1] = {P};
    if (get_array(orad, "radiance", 'd', 2, sr, 0, &r)) goto done;
    if (otwo != Py_None && get_array(otwo, "two_sided", 'B', 1, st, 0, &t)) goto done;
    shg_lightset *ls = NULL;
    shg_status status = shg_lightset_create(v.view.buf, (size_t)v.view.shape[0], c.view.buf, (size_t)P, r.view.buf,
                                            t.held ? t.view.buf : NULL, &ls);
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = PyCapsule_New(ls, LIGHTSET_CAPSULE, lightset_capsule_free);
    if (!result) shg_lightset_destroy(ls);
done:
    release(&v); release(&c); release(&r); release(&t);
    return result;
}

/* lightset_add_spheres(lights, centres (S,3) f8, radii (S,) f8, radiance (S,3) f8, soft (S,) u1 or None,
 * cones=None or (S,11) f8): appends sphere (and spot) lights to a set just made by lightset_create
 * (before it is used). */
static PyObject *py_lightset_add_spheres(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"lights", "centres", "radii", "radiance", "soft", "cones", NULL};
    PyObject *ocap, *oc, *orr, *orad, *osoft, *ocones = Py_None;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOOO|O:lightset_add_spheres", kwlist, &ocap, &oc, &orr, &orad,
                                     &osoft, &ocones))
        return NULL;
    shg_lightset *ls = PyCapsule_GetPointer(ocap, LIGHTSET_CAPSULE);
    if (!ls) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "lights must be a light set made by lightset_create");
        return NULL;
    }
    held_buffer c = {0}, r = {0}, e = {0}, t = {0}, k = {0};
    PyObject *result = NULL;
    const Py_ssize_t sc[2] = {-1, 3};
    if (get_array(oc, "centres", 'd', 2, sc, 0, &c)) goto done;
    const Py_ssize_t S = c.view.shape[0];
    const Py_ssize_t sr[1] = {S}, se[2] = {S, 3};
    if (get_array(orr, "radii", 'd', 1, sr, 0, &r) || get_array(orad, "radiance", 'd', 2, se, 0, &e)) goto done;
    if (osoft != Py_None && get_array(osoft, "soft", 'B', 1, sr, 0, &t)) goto done;
    const Py_ssize_t sk[2] = {S, 11};
    if (ocones != Py_None && get_array(ocones, "cones", 'd', 2, sk, 0, &k)) goto done;
    const shg_status status = shg_lightset_add_spheres(ls, c.view.buf, r.view.buf, e.view.buf,
                                                       t.held ? t.view.buf : NULL, (size_t)S,
                                                       k.held ? k.view.buf : NULL);
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = Py_NewRef(Py_None);
done:
    release(&c); release(&r); release(&e); release(&t); release(&k);
    return result;
}

static PyObject *py_lightset_counts(PyObject *mod, PyObject *ocap, int spheres) {
    (void)mod;
    const shg_lightset *ls = PyCapsule_GetPointer(ocap, LIGHTSET_CAPSULE);
    if (!ls) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "lights must be a light set made by lightset_create");
        return NULL;
    }
    return PyLong_FromSize_t(spheres ? shg_lightset_sphere_count(ls) : shg_lightset_polygon_count(ls));
}
static PyObject *py_lightset_sphere_count(PyObject *mod, PyObject *ocap) { return py_lightset_counts(mod, ocap, 1); }
static PyObject *py_lightset_polygon_count(PyObject *mod, PyObject *ocap) { return py_lightset_counts(mod, ocap, 0); }

/* --------------------------------------------------------------- eval */

static int parse_isa(PyObject *obj, shg_isa *isa) {
    if (obj == Py_None) {
        *isa = SHG_ISA_AUTO;
        return 0;
    }
    const char *name = PyUnicode_Check(obj) ? PyUnicode_AsUTF8AndSize(obj, NULL) : NULL;
    if (!name) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "isa must be None or one of 'scalar', 'avx2', 'avx512'");
        return -1;
    }
    for (int i = 0; i < SHG_ISA_COUNT; i++)
        if (strcmp(name, shg_isa_name((shg_isa)i)) == 0) {
            *isa = (shg_isa)i;
            return 0;
        }
    PyErr_Format(PyExc_ValueError, "isa '%s' is unknown: use one of 'scalar', 'avx2', 'avx512'", name);
    return -1;
}

static int parse_job(PyObject *obj, shg_job **job) {
    *job = NULL;
    if (obj == Py_None) return 0;
    if (!PyObject_TypeCheck(obj, (PyTypeObject *)g_job_type)) {
        PyErr_SetString(PyExc_TypeError, "job must be None or a shgrad_native.Job");
        return -1;
    }
    *job = &((JobObject *)obj)->job;
    return 0;
}

/* The arguments eval and eval_nodes share: the light set capsule, the order, the ISA
 * and the job. Returns 0, or -1 with the Python error set. */
static int parse_eval_common(PyObject *ocap, int order, PyObject *oisa, PyObject *ojob, shg_lightset **ls,
                             shg_isa *isa, shg_job **job) {
    *ls = PyCapsule_GetPointer(ocap, LIGHTSET_CAPSULE);
    if (!*ls) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "lights must be a light set made by lightset_create");
        return -1;
    }
    if (order < 1 || order > SHG_MAX_BANDS) {
        PyErr_Format(PyExc_ValueError, "order must be the number of SH bands, 1..%d (got %d)", SHG_MAX_BANDS, order);
        return -1;
    }
    return (parse_isa(oisa, isa) || parse_job(ojob, job)) ? -1 : 0;
}

static PyObject *py_eval(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"lights", "points", "order", "coeffs", "grads", "threads", "isa", "job", NULL};
    PyObject *ocap, *opts, *ocoef, *ograd = Py_None, *oisa = Py_None, *ojob = Py_None;
    int order, threads = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOiO|OiOO:eval", kwlist, &ocap, &opts, &order, &ocoef, &ograd,
                                     &threads, &oisa, &ojob))
        return NULL;
    shg_lightset *ls;
    shg_isa isa;
    shg_job *job;
    if (parse_eval_common(ocap, order, oisa, ojob, &ls, &isa, &job)) return NULL;
    held_buffer p = {0}, c = {0}, g = {0};
    PyObject *result = NULL;
    const Py_ssize_t sp[2] = {-1, 3};
    if (get_array(opts, "points", 'd', 2, sp, 0, &p)) goto done;
    const Py_ssize_t M = p.view.shape[0], nc = (Py_ssize_t)order * order;
    const Py_ssize_t scf[3] = {M, nc, 3}, sgr[4] = {M, nc, 3, 3};
    if (get_array(ocoef, "coeffs", 'd', 3, scf, 1, &c)) goto done;
    if (ograd != Py_None && get_array(ograd, "grads", 'd', 4, sgr, 1, &g)) goto done;
    shg_status status;
    Py_BEGIN_ALLOW_THREADS
    status = shg_eval(ls, p.view.buf, (size_t)M, order, c.view.buf, g.held ? g.view.buf : NULL, threads, isa, job);
    Py_END_ALLOW_THREADS
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = Py_NewRef(Py_None);
done:
    release(&p); release(&c); release(&g);
    return result;
}

/* eval_nodes(lights, points, order, nodes, grads=True, accumulate=False, ...):
 * the lights at `points` (K, 3) into blocks 0 (and 1..3) of nodes (K, B, S)
 * float64, stored or added; returns (max |old|, max |value|, max |new|) of
 * the block-0 entries written. */
static PyObject *py_eval_nodes(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"lights", "points", "order", "nodes", "grads", "accumulate", "threads", "isa", "job",
                             "sq_norms", "factor_nodes", "mix", NULL};
    PyObject *ocap, *opts, *onodes, *oisa = Py_None, *ojob = Py_None, *osq = Py_None, *ofac = Py_None,
             *omix = Py_None;
    int order, grads = 1, accumulate = 0, threads = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOiO|ppiOOOOO:eval_nodes", kwlist, &ocap, &opts, &order, &onodes,
                                     &grads, &accumulate, &threads, &oisa, &ojob, &osq, &ofac, &omix))
        return NULL;
    shg_lightset *ls;
    shg_isa isa;
    shg_job *job;
    if (parse_eval_common(ocap, order, oisa, ojob, &ls, &isa, &job)) return NULL;
    held_buffer p = {0}, n = {0}, q = {0}, f = {0}, mx = {0};
    PyObject *result = NULL;
    const Py_ssize_t sp[2] = {-1, 3};
    if (get_array(opts, "points", 'd', 2, sp, 0, &p)) goto done;
    const Py_ssize_t M = p.view.shape[0], nc = (Py_ssize_t)order * order;
    const Py_ssize_t sn[3] = {M, -1, -1};
    if (get_array(onodes, "nodes", 'd', 3, sn, 1, &n)) goto done;
    if (n.view.shape[2] < 3 * nc || n.view.shape[1] < (grads ? 4 : 1)) {
        PyErr_Format(PyExc_ValueError, "nodes (K, %zd, %zd) needs >= %d blocks of >= 3*N*N = %zd values", n.view.shape[1],
                     n.view.shape[2], grads ? 4 : 1, 3 * nc);
        goto done;
    }
    if (osq != Py_None) {
        const Py_ssize_t sq[4] = {M, 4, 3, order};
        if (!grads) {
            PyErr_SetString(PyExc_ValueError, "sq_norms (K, 4, 3, N) covers the gradient blocks: needs grads=True");
            goto done;
        }
        if (get_array(osq, "sq_norms", 'd', 4, sq, 1, &q)) goto done;
    }
    if ((ofac == Py_None) != (omix == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "give both factor_nodes and mix, or neither");
        goto done;
    }
    if (ofac != Py_None) {
        /* factor_nodes (K, >= 4, S) with the nodes' S; mix (3, n_fac) */
        const Py_ssize_t sf[3] = {M, -1, n.view.shape[2]};
        if (!grads) {
            PyErr_SetString(PyExc_ValueError, "factor_nodes holds the gradient blocks: needs grads=True");
            goto done;
        }
        if (get_array(ofac, "factor_nodes", 'd', 3, sf, 1, &f) || get_mix(omix, &mx)) goto done;
        if (f.view.shape[1] < 4) {
            PyErr_Format(PyExc_ValueError, "need factor_nodes (K, >= 4, S), got %zd blocks", f.view.shape[1]);
            goto done;
        }
    }
    double stats[3] = {0.0, 0.0, 0.0};
    shg_status status;
    Py_BEGIN_ALLOW_THREADS
    if (f.held)
        status = shg_eval_nodes_factored(ls, p.view.buf, (size_t)M, order, n.view.buf,
                                         (size_t)(n.view.shape[1] * n.view.shape[2]), (size_t)n.view.shape[2], grads,
                                         accumulate, stats, q.held ? q.view.buf : NULL, f.view.buf,
                                         (size_t)(f.view.shape[1] * f.view.shape[2]), mx.view.buf,
                                         (int)mx.view.shape[1], threads, isa, job);
    else
        status = shg_eval_nodes(ls, p.view.buf, (size_t)M, order, n.view.buf,
                                (size_t)(n.view.shape[1] * n.view.shape[2]), (size_t)n.view.shape[2], grads,
                                accumulate, stats, q.held ? q.view.buf : NULL, threads, isa, job);
    Py_END_ALLOW_THREADS
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = Py_BuildValue("(ddd)", stats[0], stats[1], stats[2]);
done:
    release(&p); release(&n); release(&q); release(&f); release(&mx);
    return result;
}

/* ------------------------------------------------------------ Context */

/* A shg_context (threads, SIMD path, scratch reused by every call made with it). One
 * thread at a time: a call made while another thread's call holds it is refused. */
typedef struct {
    PyObject_HEAD
    shg_context *ctx;
    int busy; /* a call holds it (changed only with the GIL held) */
} ContextObject;

static PyObject *g_context_type; /* owned by the module */

static PyObject *context_new(PyTypeObject *type, PyObject *args, PyObject *kw) {
    static char *kwlist[] = {"threads", "isa", NULL};
    int threads = 0;
    PyObject *oisa = Py_None;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "|iO:Context", kwlist, &threads, &oisa)) return NULL;
    shg_isa isa;
    if (parse_isa(oisa, &isa)) return NULL;
    shg_context *ctx = NULL;
    const shg_status st = shg_context_create(threads, isa, &ctx);
    if (st != SHG_OK) return raise_status(st);
    allocfunc alloc = (allocfunc)PyType_GetSlot(type, Py_tp_alloc);
    ContextObject *self = (ContextObject *)alloc(type, 0);
    if (!self) {
        shg_context_destroy(ctx);
        return NULL;
    }
    self->ctx = ctx;
    self->busy = 0;
    return (PyObject *)self;
}

static void context_dealloc(PyObject *self) {
    PyTypeObject *type = Py_TYPE(self);
    shg_context_destroy(((ContextObject *)self)->ctx);
    freefunc tp_free = (freefunc)PyType_GetSlot(type, Py_tp_free);
    tp_free(self);
    Py_DECREF(type);
}

static PyObject *context_get_threads(PyObject *self, void *c) {
    (void)c;
    return PyLong_FromLong(shg_context_threads(((ContextObject *)self)->ctx));
}
static PyObject *context_get_isa(PyObject *self, void *c) {
    (void)c;
    return PyUnicode_FromString(shg_isa_name(shg_context_isa(((ContextObject *)self)->ctx)));
}

static PyGetSetDef context_getset[] = {
    {"threads", context_get_threads, NULL, "workers per call as asked (0: one per CPU)", NULL},
    {"isa", context_get_isa, NULL, "the SIMD path the calls run on", NULL},
    {NULL, NULL, NULL, NULL, NULL}};
static PyType_Slot context_slots[] = {
    {Py_tp_doc, "Context(threads=0, isa=None): workers, SIMD path and reused scratch of grid interpolation "
                "(interp_*). Use one from one thread at a time."},
    {Py_tp_new, context_new},
    {Py_tp_dealloc, context_dealloc},
    {Py_tp_getset, context_getset},
    {0, NULL}};
static PyType_Spec context_spec = {"shgrad_native.Context", sizeof(ContextObject), 0, Py_TPFLAGS_DEFAULT,
                                   context_slots};

static ContextObject *get_context(PyObject *obj) {
    if (!PyObject_TypeCheck(obj, (PyTypeObject *)g_context_type)) {
        PyErr_Format(PyExc_TypeError, "ctx must be a shgrad_native.Context, not %R", (PyObject *)Py_TYPE(obj));
        return NULL;
    }
    return (ContextObject *)obj;
}

/* -------------------------------------------------------------- interp */

/* The grid descriptor over checked buffers (lo, spacing, node_slot, nodes);
 * -1 with a ValueError set when node_slot is too large for int32 shapes. */
static int grid_desc_of(shg_grid_desc *g, const held_buffer *lo, const held_buffer *sp, const held_buffer *slot,
                        const held_buffer *nodes, int n_bands) {
    memset(g, 0, sizeof *g);
    for (int k = 0; k < 3; k++) {
        g->lo[k] = ((const double *)lo->view.buf)[k];
        g->spacing[k] = ((const double *)sp->view.buf)[k];
        if (slot->view.shape[k] > 0x7fffffff) {
            PyErr_SetString(PyExc_ValueError, "node_slot is too large");
            return -1;
        }
        g->shape[k] = (int32_t)slot->view.shape[k];
    }
    g->node_slot = slot->view.buf;
    g->nodes = nodes->view.buf;
    g->n_nodes = (size_t)nodes->view.shape[0];
    g->n_bands = n_bands;
    g->blocks = (int)nodes->view.shape[1];
    g->block_stride = (size_t)nodes->view.shape[2];
    return 0;
}

/* A float32 copy of blocks 0..3 (shg_grid_desc.nodes_f32), (K, min(B, 4), S32) f4, into g
 * (None: none). */
static int attach_nodes_f32(shg_grid_desc *g, PyObject *of32, held_buffer *n32) {
    if (of32 == Py_None) return 0;
    const Py_ssize_t s32[3] = {(Py_ssize_t)g->n_nodes, g->blocks < 4 ? g->blocks : 4, -1};
    if (get_array(of32, "nodes_f32", 'f', 3, s32, 0, n32)) return -1;
    g->nodes_f32 = n32->view.buf;
    g->block_stride_f32 = (size_t)n32->view.shape[2];
    return 0;
}

/* What every interp_* takes first: the context, the grid (lo, spacing, node_slot, nodes,
 * order; nodes_f32 where the kind reads it), the points (M, 3) and the method. */
typedef struct {
    ContextObject *cx;
    held_buffer lo, sp, slot, nodes, pts, n32;
    shg_grid_desc g;
    shg_interp_method method;
    Py_ssize_t M, nc;
    int N;
} interp_args;

static void release_interp_args(interp_args *a) {
    release(&a->lo); release(&a->sp); release(&a->slot); release(&a->nodes); release(&a->pts); release(&a->n32);
}

/* Returns 0, or -1 with the Python error set (release_interp_args either way). */
static int get_interp_args(PyObject *octx, PyObject *olo, PyObject *osp, PyObject *oslot, PyObject *onodes, int order,
                           PyObject *opts, int method, PyObject *of32, interp_args *a) {
    memset(a, 0, sizeof *a);
    if (!(a->cx = get_context(octx))) return -1;
    const Py_ssize_t s3[1] = {3}, sslot[3] = {-1, -1, -1}, snodes[3] = {-1, -1, -1}, spts[2] = {-1, 3};
    if (get_array(olo, "lo", 'd', 1, s3, 0, &a->lo) || get_array(osp, "spacing", 'd', 1, s3, 0, &a->sp) ||
        get_array(oslot, "node_slot", 'i', 3, sslot, 0, &a->slot) ||
        get_array(onodes, "nodes", 'd', 3, snodes, 0, &a->nodes) || get_array(opts, "points", 'd', 2, spts, 0, &a->pts))
        return -1;
    if (order < 1 || order > SHG_MAX_BANDS) {
        PyErr_Format(PyExc_ValueError, "order must be 1..%d (got %d)", SHG_MAX_BANDS, order);
        return -1;
    }
    a->N = order;
    a->nc = (Py_ssize_t)order * order;
    a->M = a->pts.view.shape[0];
    a->method = (shg_interp_method)method;
    if (a->nodes.view.shape[2] < 3 * a->nc) {
        PyErr_Format(PyExc_ValueError, "nodes axis 2 holds %zd values per block, fewer than 3*N*N = %zd",
                     a->nodes.view.shape[2], 3 * a->nc);
        return -1;
    }
    return grid_desc_of(&a->g, &a->lo, &a->sp, &a->slot, &a->nodes, order) || attach_nodes_f32(&a->g, of32, &a->n32)
               ? -1
               : 0;
}

/* shg_interp_sample on the context, with `job` set into it for this call (the GIL released). */
static PyObject *run_interp(interp_args *a, PyObject *ojob, const shg_interp_output *out) {
    shg_job *job;
    if (parse_job(ojob, &job)) return NULL;
    if (a->cx->busy) {
        PyErr_SetString(PyExc_RuntimeError,
                        "this Context is in use by a call on another thread: give each thread its own Context");
        return NULL;
    }
    a->cx->busy = 1;
    shg_context *ctx = a->cx->ctx;
    shg_context_set_job(ctx, job);
    shg_status status;
    Py_BEGIN_ALLOW_THREADS
    status = shg_interp_sample(ctx, &a->g, a->pts.view.buf, (size_t)a->M, a->method, out);
    Py_END_ALLOW_THREADS
    shg_context_set_job(ctx, NULL);
    a->cx->busy = 0;
    if (status != SHG_OK) return raise_status(status);
    return Py_NewRef(Py_None);
}

/* ranges (R, 2) int64 [start, end), or None. */
static int get_ranges(PyObject *orng, held_buffer *rg) {
    const Py_ssize_t srng[2] = {-1, 2};
    return orng != Py_None && get_array(orng, "ranges", 'q', 2, srng, 0, rg);
}

/* interp_coeffs(ctx, lo, spacing, node_slot, nodes, order, points, method, coeffs, job=None) */
static PyObject *py_interp_coeffs(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"ctx", "lo", "spacing", "node_slot", "nodes", "order", "points", "method", "coeffs",
                             "job", NULL};
    PyObject *octx, *olo, *osp, *oslot, *onodes, *opts, *ocoef, *ojob = Py_None;
    int order, method;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOOOiOiO|O:interp_coeffs", kwlist, &octx, &olo, &osp, &oslot,
                                     &onodes, &order, &opts, &method, &ocoef, &ojob))
        return NULL;
    interp_args a;
    held_buffer c = {0};
    PyObject *result = NULL;
    if (get_interp_args(octx, olo, osp, oslot, onodes, order, opts, method, Py_None, &a)) goto done;
    const Py_ssize_t sc[3] = {a.M, a.nc, 3};
    if (get_array(ocoef, "coeffs", 'd', 3, sc, 1, &c)) goto done;
    shg_interp_output out;
    memset(&out, 0, sizeof out);
    out.kind = SHG_OUT_COEFFS;
    out.as.coeffs.coeffs = c.view.buf;
    result = run_interp(&a, ojob, &out);
done:
    release_interp_args(&a);
    release(&c);
    return result;
}

/* The fused outputs' transfer: transfer (M, Nt*Nt) rows or (ceil(M/8), Nt*Nt, 8) interleaved
 * (its shape says which, and Nt), or normals (M, 3) with band_weights (N,). */
typedef struct {
    held_buffer t, n, bw;
} transfer_args;

static void release_transfer_args(transfer_args *t) { release(&t->t); release(&t->n); release(&t->bw); }

static int get_transfer(const interp_args *a, PyObject *otr, PyObject *onrm, PyObject *obw, transfer_args *ta,
                        shg_transfer *tr) {
    memset(ta, 0, sizeof *ta);
    memset(tr, 0, sizeof *tr);
    if ((otr == Py_None) == (onrm == Py_None) || (onrm == Py_None) != (obw == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "give transfer, or normals and band_weights");
        return -1;
    }
    if (onrm != Py_None) {
        const Py_ssize_t sn[2] = {a->M, 3}, sbw[1] = {a->N};
        if (get_array(onrm, "normals", 'd', 2, sn, 0, &ta->n) || get_array(obw, "band_weights", 'd', 1, sbw, 0, &ta->bw))
            return -1;
        tr->kind = SHG_TRANSFER_NORMALS;
        tr->normals = ta->n.view.buf;
        tr->band_weights = ta->bw.view.buf;
        return 0;
    }
    /* the coefficients per point (axis 1 of either form): Nt*Nt, Nt <= N (not an array: the
     * checks of get_array name the problem) */
    Py_ssize_t ntr = a->nc, ndim = 2;
    Py_buffer view;
    if (PyObject_GetBuffer(otr, &view, PyBUF_STRIDES | PyBUF_FORMAT) == 0) {
        ndim = view.ndim == 3 ? 3 : 2;
        if (view.ndim >= 2) ntr = view.shape[1];
        PyBuffer_Release(&view);
    } else {
        PyErr_Clear();
    }
    Py_ssize_t k = 1;
    while ((k + 1) * (k + 1) <= ntr) k++;
    if (ntr < 1 || k * k != ntr || ntr > a->nc) {
        PyErr_Format(PyExc_ValueError, "transfer rows hold %zd coefficients: need Nt*Nt <= N*N = %zd", ntr, a->nc);
        return -1;
    }
    const Py_ssize_t L = SHG_TRANSFER_LANES;
    const Py_ssize_t srows[2] = {a->M, ntr}, slanes[3] = {(a->M + L - 1) / L, ntr, L};
    if (ndim == 3 ? get_array(otr, "transfer", 'd', 3, slanes, 0, &ta->t) : get_array(otr, "transfer", 'd', 2, srows, 0, &ta->t))
        return -1;
    tr->kind = ndim == 3 ? SHG_TRANSFER_INTERLEAVED : SHG_TRANSFER_ROWS;
    tr->bands = ntr == a->nc ? 0 : (int)k;
    tr->data = ta->t.view.buf;
    return 0;
}

/* albedo (M, 3), radiance (M, 3) writable, rows (M,) int64 or None */
static int get_radiance(const interp_args *a, PyObject *oalb, PyObject *orad, PyObject *orows, held_buffer *alb,
                        held_buffer *rad, held_buffer *rows) {
    const Py_ssize_t sa[2] = {a->M, 3}, srow[1] = {a->M};
    return get_array(oalb, "albedo", 'd', 2, sa, 0, alb) || get_array(orad, "radiance", 'd', 2, sa, 1, rad) ||
           (orows != Py_None && get_array(orows, "rows", 'q', 1, srow, 0, rows));
}

/* interp_fused(ctx, lo, spacing, node_slot, nodes, order, points, method, albedo, radiance, transfer=None,
 * normals=None, band_weights=None, rows=None, accumulate=False, ranges=None, job=None) */
static PyObject *py_interp_fused(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"ctx", "lo", "spacing", "node_slot", "nodes", "order", "points", "method", "albedo",
                             "radiance", "transfer", "normals", "band_weights", "rows", "accumulate", "ranges",
                             "job", NULL};
    PyObject *octx, *olo, *osp, *oslot, *onodes, *opts, *oalb, *orad, *otr = Py_None, *onrm = Py_None,
             *obw = Py_None, *orows = Py_None, *orng = Py_None, *ojob = Py_None;
    int order, method, accumulate = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOOOiOiOO|OOOOpOO:interp_fused", kwlist, &octx, &olo, &osp, &oslot,
                                     &onodes, &order, &opts, &method, &oalb, &orad, &otr, &onrm, &obw, &orows,
                                     &accumulate, &orng, &ojob))
        return NULL;
    interp_args a;
    transfer_args ta = {0};
    held_buffer alb = {0}, rad = {0}, rows = {0}, rg = {0};
    PyObject *result = NULL;
    shg_interp_output out;
    memset(&out, 0, sizeof out);
    out.kind = SHG_OUT_RADIANCE;
    shg_out_radiance *r = &out.as.radiance;
    if (get_interp_args(octx, olo, osp, oslot, onodes, order, opts, method, Py_None, &a) ||
        get_transfer(&a, otr, onrm, obw, &ta, &r->transfer) || get_radiance(&a, oalb, orad, orows, &alb, &rad, &rows) ||
        get_ranges(orng, &rg))
        goto done;
    r->albedo = alb.view.buf;
    r->radiance = rad.view.buf;
    r->rows = rows.held ? rows.view.buf : NULL;
    r->accumulate = accumulate;
    r->ranges = rg.held ? rg.view.buf : NULL;
    r->n_ranges = rg.held ? (size_t)rg.view.shape[0] : 0;
    result = run_interp(&a, ojob, &out);
done:
    release_interp_args(&a);
    release_transfer_args(&ta);
    release(&alb); release(&rad); release(&rows); release(&rg);
    return result;
}

/* interp_fused_change(ctx, lo, spacing, node_slot, nodes, order, points, method, albedo, radiance, rows, ranges,
 * mix, transfer=None, normals=None, band_weights=None, nodes_f32=None, job=None) */
static PyObject *py_interp_fused_change(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"ctx", "lo", "spacing", "node_slot", "nodes", "order", "points", "method", "albedo",
                             "radiance", "rows", "ranges", "mix", "transfer", "normals", "band_weights",
                             "nodes_f32", "job", NULL};
    PyObject *octx, *olo, *osp, *oslot, *onodes, *opts, *oalb, *orad, *orows, *orng, *omix, *otr = Py_None,
             *onrm = Py_None, *obw = Py_None, *of32 = Py_None, *ojob = Py_None;
    int order, method;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOOOiOiOOOOO|OOOOO:interp_fused_change", kwlist, &octx, &olo, &osp,
                                     &oslot, &onodes, &order, &opts, &method, &oalb, &orad, &orows, &orng, &omix,
                                     &otr, &onrm, &obw, &of32, &ojob))
        return NULL;
    if (orng == Py_None) {
        PyErr_SetString(PyExc_ValueError, "ranges is None: a change (mix) is added to the points of ranges only");
        return NULL;
    }
    interp_args a;
    transfer_args ta = {0};
    held_buffer alb = {0}, rad = {0}, rows = {0}, rg = {0}, mx = {0};
    PyObject *result = NULL;
    shg_interp_output out;
    memset(&out, 0, sizeof out);
    out.kind = SHG_OUT_RADIANCE_CHANGE;
    shg_out_radiance_change *r = &out.as.radiance_change;
    if (get_interp_args(octx, olo, osp, oslot, onodes, order, opts, method, of32, &a) ||
        get_transfer(&a, otr, onrm, obw, &ta, &r->transfer) || get_radiance(&a, oalb, orad, Py_None, &alb, &rad, &rows))
        goto done;
    {
        const Py_ssize_t sr[1] = {a.M};
        if (get_array(orows, "rows", 'q', 1, sr, 0, &rows) || get_ranges(orng, &rg) || get_mix(omix, &mx)) goto done;
    }
    r->albedo = alb.view.buf;
    r->radiance = rad.view.buf;
    r->rows = rows.view.buf;
    r->ranges = rg.view.buf;
    r->n_ranges = (size_t)rg.view.shape[0];
    r->mix = mx.view.buf;
    r->n_mix = (int)mx.view.shape[1];
    result = run_interp(&a, ojob, &out);
done:
    release_interp_args(&a);
    release_transfer_args(&ta);
    release(&alb); release(&rad); release(&rows); release(&rg); release(&mx);
    return result;
}

/* The float32 outputs' layout into a flat caller's array (a GPU texture's texels): point p's
 * coefficient i of channel ch at out[offset + p * point_stride + ch * chan_stride + i],
 * i < n_coeffs. Sets *dst to out + offset (out itself when there are no points). */
static int get_f32_layout(const interp_args *a, PyObject *oout, Py_ssize_t offset, Py_ssize_t pstride,
                          Py_ssize_t cstride, Py_ssize_t ncoef, held_buffer *o, float **dst) {
    const Py_ssize_t sout[1] = {-1}, M = a->M, nc = a->nc;
    if (get_array(oout, "out", 'f', 1, sout, 1, o)) return -1;
    const Py_ssize_t len = o->view.shape[0];
    if (offset < 0 || pstride < 0 || cstride < 0 || ncoef < 1 || ncoef > nc) {
        PyErr_Format(PyExc_ValueError, "need offset, point_stride, chan_stride >= 0 and 1 <= n_coeffs <= %zd", nc);
        return -1;
    }
    if (cstride < ncoef || pstride < 2 * cstride + ncoef) {
        PyErr_SetString(PyExc_ValueError, "need chan_stride >= n_coeffs and point_stride >= 2*chan_stride + n_coeffs");
        return -1;
    }
    /* the last point's last value must lie inside out (no overflow: each term is below len) */
    if (M > 0 && (offset > len || (M - 1 > 0 && pstride > (len - offset) / (M - 1)) ||
                  (M - 1) * pstride + 2 * cstride + ncoef > len - offset)) {
        PyErr_Format(PyExc_ValueError, "out holds %zd floats, too few for %zd points at offset %zd, point_stride %zd",
                     len, M, offset, pstride);
        return -1;
    }
    *dst = (float *)o->view.buf + (M > 0 ? offset : 0);
    return 0;
}

/* row_sumsq (M,) float64 writable, or None */
static int get_row_sumsq(const interp_args *a, PyObject *osq, held_buffer *sq) {
    const Py_ssize_t ssq[1] = {a->M};
    return osq != Py_None && get_array(osq, "row_sumsq", 'd', 1, ssq, 1, sq);
}

/* interp_coeffs_f32(ctx, lo, spacing, node_slot, nodes, order, points, method, out, offset, point_stride,
 * chan_stride, n_coeffs, add_rows=None, addend=None, ranges=None, row_sumsq=None, nodes_f32=None, job=None) */
static PyObject *py_interp_coeffs_f32(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"ctx", "lo", "spacing", "node_slot", "nodes", "order", "points", "method", "out",
                             "offset", "point_stride", "chan_stride", "n_coeffs", "add_rows", "addend", "ranges",
                             "row_sumsq", "nodes_f32", "job", NULL};
    PyObject *octx, *olo, *osp, *oslot, *onodes, *opts, *oout, *orows = Py_None, *oadd = Py_None, *orng = Py_None,
             *osq = Py_None, *of32 = Py_None, *ojob = Py_None;
    int order, method;
    Py_ssize_t offset, pstride, cstride, ncoef;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOOOiOiOnnnn|OOOOOO:interp_coeffs_f32", kwlist, &octx, &olo, &osp,
                                     &oslot, &onodes, &order, &opts, &method, &oout, &offset, &pstride, &cstride,
                                     &ncoef, &orows, &oadd, &orng, &osq, &of32, &ojob))
        return NULL;
    interp_args a;
    held_buffer o = {0}, ar = {0}, ad = {0}, rg = {0}, sq = {0};
    PyObject *result = NULL;
    shg_interp_output out;
    memset(&out, 0, sizeof out);
    out.kind = SHG_OUT_COEFFS_F32;
    shg_out_coeffs_f32 *f = &out.as.coeffs_f32;
    if (get_interp_args(octx, olo, osp, oslot, onodes, order, opts, method, of32, &a) ||
        get_f32_layout(&a, oout, offset, pstride, cstride, ncoef, &o, &f->out))
        goto done;
    if ((orows == Py_None) != (oadd == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "give both add_rows and addend, or neither");
        goto done;
    }
    if (orows != Py_None) {
        const Py_ssize_t srows[1] = {-1}, sadd[3] = {a.M, a.nc, 3};
        if (get_array(orows, "add_rows", 'q', 1, srows, 0, &ar) || get_array(oadd, "addend", 'd', 3, sadd, 0, &ad))
            goto done;
    }
    if (get_ranges(orng, &rg) || get_row_sumsq(&a, osq, &sq)) goto done;
    f->point_stride = (size_t)pstride;
    f->chan_stride = (size_t)cstride;
    f->n_coeffs = (size_t)ncoef;
    f->add_rows = ar.held ? ar.view.buf : NULL;
    f->n_add_rows = ar.held ? (size_t)ar.view.shape[0] : 0;
    f->addend = ad.held ? ad.view.buf : NULL;
    f->ranges = rg.held ? rg.view.buf : NULL;
    f->n_ranges = rg.held ? (size_t)rg.view.shape[0] : 0;
    f->row_sumsq = sq.held ? sq.view.buf : NULL;
    result = run_interp(&a, ojob, &out);
done:
    release_interp_args(&a);
    release(&o); release(&ar); release(&ad); release(&rg); release(&sq);
    return result;
}

/* interp_coeffs_f32_change(ctx, lo, spacing, node_slot, nodes, order, points, method, out, offset, point_stride,
 * chan_stride, n_coeffs, mix, ranges=None, row_sumsq=None, nodes_f32=None, job=None) */
static PyObject *py_interp_coeffs_f32_change(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"ctx", "lo", "spacing", "node_slot", "nodes", "order", "points", "method", "out",
                             "offset", "point_stride", "chan_stride", "n_coeffs", "mix", "ranges", "row_sumsq",
                             "nodes_f32", "job", NULL};
    PyObject *octx, *olo, *osp, *oslot, *onodes, *opts, *oout, *omix, *orng = Py_None, *osq = Py_None,
             *of32 = Py_None, *ojob = Py_None;
    int order, method;
    Py_ssize_t offset, pstride, cstride, ncoef;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOOOiOiOnnnnO|OOOO:interp_coeffs_f32_change", kwlist, &octx, &olo,
                                     &osp, &oslot, &onodes, &order, &opts, &method, &oout, &offset, &pstride,
                                     &cstride, &ncoef, &omix, &orng, &osq, &of32, &ojob))
        return NULL;
    interp_args a;
    held_buffer o = {0}, rg = {0}, sq = {0}, mx = {0};
    PyObject *result = NULL;
    shg_interp_output out;
    memset(&out, 0, sizeof out);
    out.kind = SHG_OUT_COEFFS_F32_CHANGE;
    shg_out_coeffs_f32_change *f = &out.as.coeffs_f32_change;
    if (get_interp_args(octx, olo, osp, oslot, onodes, order, opts, method, of32, &a) ||
        get_f32_layout(&a, oout, offset, pstride, cstride, ncoef, &o, &f->out) || get_ranges(orng, &rg) ||
        get_row_sumsq(&a, osq, &sq) || get_mix(omix, &mx))
        goto done;
    f->point_stride = (size_t)pstride;
    f->chan_stride = (size_t)cstride;
    f->n_coeffs = (size_t)ncoef;
    f->mix = mx.view.buf;
    f->n_mix = (int)mx.view.shape[1];
    f->ranges = rg.held ? rg.view.buf : NULL;
    f->n_ranges = rg.held ? (size_t)rg.view.shape[0] : 0;
    f->row_sumsq = sq.held ? sq.view.buf : NULL;
    result = run_interp(&a, ojob, &out);
done:
    release_interp_args(&a);
    release(&o); release(&rg); release(&sq); release(&mx);
    return result;
}

/* ----------------------------------------------------------- occlusion */

static const char *SCENE_CAPSULE = "shgrad_native.scene";

static void scene_capsule_free(PyObject *cap) { shg_scene_destroy(PyCapsule_GetPointer(cap, SCENE_CAPSULE)); }

static shg_scene *get_scene(PyObject *cap) {
    shg_scene *s = PyCapsule_GetPointer(cap, SCENE_CAPSULE);
    if (!s) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "scene must be an occlusion scene made by scene_create");
    }
    return s;
}

static PyObject *py_scene_create(PyObject *mod, PyObject *args) {
    (void)mod;
    PyObject *ov, *ot;
    if (!PyArg_ParseTuple(args, "OO:scene_create", &ov, &ot)) return NULL;
    held_buffer v = {0}, t = {0};
    const Py_ssize_t s3[2] = {-1, 3};
    PyObject *result = NULL;
    if (get_array(ov, "vertices", 'd', 2, s3, 0, &v) || get_array(ot, "triangles", 'i', 2, s3, 0, &t)) goto done;
    shg_scene *scene = NULL;
    shg_status status;
    Py_BEGIN_ALLOW_THREADS
    status = shg_scene_create(v.view.buf, (size_t)v.view.shape[0], t.view.buf, (size_t)t.view.shape[0], &scene);
    Py_END_ALLOW_THREADS
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = PyCapsule_New(scene, SCENE_CAPSULE, scene_capsule_free);
    if (!result) shg_scene_destroy(scene);
done:
    release(&v); release(&t);
    return result;
}

static PyObject *py_scene_info(PyObject *mod, PyObject *cap) {
    (void)mod;
    shg_scene *s = get_scene(cap);
    if (!s) return NULL;
    double lo[3], hi[3], c[3];
    size_t nodes, leaves;
    int depth;
    shg_scene_info(s, lo, hi, c, &nodes, &leaves, &depth);
    return Py_BuildValue("{s:n,s:(ddd),s:(ddd),s:(ddd),s:n,s:n,s:i}", "triangles",
                         (Py_ssize_t)shg_scene_triangle_count(s), "lo", lo[0], lo[1], lo[2], "hi", hi[0], hi[1],
                         hi[2], "centre", c[0], c[1], c[2], "nodes", (Py_ssize_t)nodes, "leaves",
                         (Py_ssize_t)leaves, "depth", depth);
}

static PyObject *py_occluded(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"scene", "origins", "directions", "hits", "tnear", "tfar", "threads", "job", NULL};
    PyObject *ocap, *oo, *od, *oh, *otn = Py_None, *otf = Py_None, *ojob = Py_None;
    int threads = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOO|OOiO:occluded", kwlist, &ocap, &oo, &od, &oh, &otn, &otf,
                                     &threads, &ojob))
        return NULL;
    shg_scene *scene = get_scene(ocap);
    shg_job *job;
    if (!scene || parse_job(ojob, &job)) return NULL;
    held_buffer o = {0}, d = {0}, h = {0}, tn = {0}, tf = {0};
    PyObject *result = NULL;
    const Py_ssize_t s3[2] = {-1, 3};
    if (get_array(oo, "origins", 'd', 2, s3, 0, &o)) goto done;
    const Py_ssize_t M = o.view.shape[0];
    const Py_ssize_t sd[2] = {M, 3}, s1[1] = {M};
    if (get_array(od, "directions", 'd', 2, sd, 0, &d) || get_array(oh, "hits", 'B', 1, s1, 1, &h) ||
        (otn != Py_None && get_array(otn, "tnear", 'd', 1, s1, 0, &tn)) ||
        (otf != Py_None && get_array(otf, "tfar", 'd', 1, s1, 0, &tf)))
        goto done;
    shg_status status;
    Py_BEGIN_ALLOW_THREADS
    status = shg_occluded(scene, o.view.buf, d.view.buf, tn.held ? tn.view.buf : NULL, tf.held ? tf.view.buf : NULL,
                          (size_t)M, h.view.buf, threads, job);
    Py_END_ALLOW_THREADS
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = Py_NewRef(Py_None);
done:
    release(&o); release(&d); release(&h); release(&tn); release(&tf);
    return result;
}

static PyObject *py_shadowed_transfer(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"scene", "positions", "normals", "order", "rays", "seed", "offset_scale", "transfer",
                             "threads", "job", "surfaces", "mounts", "mount_backs", "emitters", "through", "codes",
                             "boxes", "changed", NULL};
    PyObject *ocap, *op, *on, *ot, *ojob = Py_None, *oends[4] = {Py_None, Py_None, Py_None, Py_None};
    PyObject *othrough = Py_None, *ocodes = Py_None, *oboxes = Py_None, *ochanged = Py_None;
    int order, rays, threads = 0;
    unsigned long long seed;
    double offset_scale;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOOiiKdO|iOOOOOOOOO:shadowed_transfer", kwlist, &ocap, &op,
                                     &on, &order, &rays, &seed, &offset_scale, &ot, &threads, &ojob, &oends[0],
                                     &oends[1], &oends[2], &oends[3], &othrough, &ocodes, &oboxes, &ochanged))
        return NULL;
    shg_scene *scene = get_scene(ocap);
    shg_job *job;
    if (!scene || parse_job(ojob, &job)) return NULL;
    const shg_scene *endscenes[4] = {NULL, NULL, NULL, NULL};
    for (int k = 0; k < 4; k++)
        if (oends[k] != Py_None && !(endscenes[k] = get_scene(oends[k]))) return NULL;
    const shg_light_ends ends = {endscenes[0], endscenes[1], endscenes[2], endscenes[3]};
    if (order < 1 || order > SHG_MAX_BANDS) {
        PyErr_Format(PyExc_ValueError, "order must be the number of SH bands, 1..%d (got %d)", SHG_MAX_BANDS, order);
        return NULL;
    }
    if (rays < 1) { /* (the native call checks the upper bound) */
        PyErr_Format(PyExc_ValueError, "rays must be at least 1 (got %d)", rays);
        return NULL;
    }
    /* changed given: an update (shg_shadowed_transfer_update) of transfer, through and codes */
    const int update = ochanged != Py_None;
    if (update && (ocodes == Py_None || oboxes == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "an update (changed=) needs codes= and boxes=");
        return NULL;
    }
    held_buffer p = {0}, n = {0}, t = {0}, c = {0}, k = {0}, b = {0}, ch = {0};
    PyObject *result = NULL;
    const Py_ssize_t s3[2] = {-1, 3}, s6[2] = {-1, 6};
    if (get_array(op, "positions", 'd', 2, s3, 0, &p)) goto done;
    const Py_ssize_t M = p.view.shape[0];
    const Py_ssize_t sn[2] = {M, 3}, st[2] = {M, (Py_ssize_t)order * order}, sk[2] = {M, ((Py_ssize_t)rays + 3) / 4};
    const Py_ssize_t s1[1] = {M};
    if (get_array(on, "normals", 'd', 2, sn, 0, &n) || get_array(ot, "transfer", 'd', 2, st, 1, &t) ||
        (othrough != Py_None && get_array(othrough, "through", 'd', 2, st, 1, &c)) ||
        (ocodes != Py_None && get_array(ocodes, "codes", 'B', 2, sk, 1, &k)) ||
        (update && (get_array(oboxes, "boxes", 'd', 2, s6, 0, &b) || get_array(ochanged, "changed", 'B', 1, s1, 1, &ch))))
        goto done;
    shg_status status;
    Py_BEGIN_ALLOW_THREADS
    if (update)
        status = shg_shadowed_transfer_update(scene, &ends, p.view.buf, n.view.buf, (size_t)M, order, rays,
                                              (uint64_t)seed, offset_scale, b.view.buf, (size_t)b.view.shape[0],
                                              t.view.buf, c.held ? c.view.buf : NULL, k.view.buf, ch.view.buf,
                                              threads, job);
    else
        status = shg_shadowed_transfer(scene, &ends, p.view.buf, n.view.buf, (size_t)M, order, rays, (uint64_t)seed,
                                       offset_scale, t.view.buf, c.held ? c.view.buf : NULL,
                                       k.held ? k.view.buf : NULL, threads, job);
    Py_END_ALLOW_THREADS
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = Py_NewRef(Py_None);
done:
    release(&p); release(&n); release(&t); release(&c); release(&k); release(&b); release(&ch);
    return result;
}

static PyObject *py_transfer_rays_meet_boxes(PyObject *mod, PyObject *args, PyObject *kw) {
    (void)mod;
    static char *kwlist[] = {"positions", "normals", "rays", "seed", "boxes", "mask", "threads", "job", NULL};
    PyObject *op, *on, *ob, *om, *ojob = Py_None;
    int rays, threads = 0;
    unsigned long long seed;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOiKOO|iO:transfer_rays_meet_boxes", kwlist, &op, &on, &rays, &seed,
                                     &ob, &om, &threads, &ojob))
        return NULL;
    shg_job *job;
    if (parse_job(ojob, &job)) return NULL;
    held_buffer p = {0}, n = {0}, b = {0}, m = {0};
    PyObject *result = NULL;
    const Py_ssize_t s3[2] = {-1, 3}, s6[2] = {-1, 6};
    if (get_array(op, "positions", 'd', 2, s3, 0, &p)) goto done;
    const Py_ssize_t M = p.view.shape[0];
    const Py_ssize_t sn[2] = {M, 3}, sm[1] = {M};
    if (get_array(on, "normals", 'd', 2, sn, 0, &n) || get_array(ob, "boxes", 'd', 2, s6, 0, &b) ||
        get_array(om, "mask", 'B', 1, sm, 1, &m))
        goto done;
    shg_status status;
    Py_BEGIN_ALLOW_THREADS
    status = shg_transfer_rays_meet_boxes(p.view.buf, n.view.buf, (size_t)M, rays, (uint64_t)seed, b.view.buf,
                                          (size_t)b.view.shape[0], m.view.buf, threads, job);
    Py_END_ALLOW_THREADS
    if (status != SHG_OK) {
        raise_status(status);
        goto done;
    }
    result = Py_NewRef(Py_None);
done:
    release(&p); release(&n); release(&b); release(&m);
    return result;
}

/* ------------------------------------------------------- information */

static PyObject *py_default_isa(PyObject *mod, PyObject *unused) {
    (void)mod; (void)unused;
    return PyUnicode_FromString(shg_isa_name(shg_isa_default()));
}

static PyObject *py_available_isas(PyObject *mod, PyObject *unused) {
    (void)mod; (void)unused;
    PyObject *list = PyList_New(0);
    for (int i = 0; list && i < SHG_ISA_COUNT; i++) {
        if (!shg_isa_supported((shg_isa)i)) continue;
        PyObject *s = PyUnicode_FromString(shg_isa_name((shg_isa)i));
        if (!s || PyList_Append(list, s)) {
            Py_XDECREF(s);
            Py_DECREF(list);
            return NULL;
        }
        Py_DECREF(s);
    }
    return list;
}

static PyObject *floats_to_list(const double *v, size_t n) {
    PyObject *list = PyList_New((Py_ssize_t)n);
    for (size_t i = 0; list && i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SetItem(list, (Py_ssize_t)i, f);
    }
    return list;
}

static PyObject *py_lobe_directions(PyObject *mod, PyObject *unused) {
    (void)mod; (void)unused;
    double dirs[3 * (2 * SHG_MAX_BANDS - 1)];
    shg_lobe_directions(dirs);
    return floats_to_list(dirs, 3 * shg_lobe_count());
}

static PyObject *py_zh2sh_matrix(PyObject *mod, PyObject *arg) {
    (void)mod;
    int band = (int)PyLong_AsLong(arg);
    if (band == -1 && PyErr_Occurred()) return NULL;
    double m[(2 * SHG_MAX_BANDS - 1) * (2 * SHG_MAX_BANDS - 1)];
    shg_status st = shg_zh2sh_matrix(band, m, sizeof m / sizeof m[0]);
    if (st != SHG_OK) return raise_status(st);
    return floats_to_list(m, (size_t)(2 * band + 1) * (size_t)(2 * band + 1));
}

static PyMethodDef methods[] = {
    {"lightset_create", py_lightset_create, METH_VARARGS,
     "lightset_create(vertices (V,3) f8, counts (P,) i4, radiance (P,3) f8, two_sided (P,) u1 or None) -> capsule"},
    {"lightset_add_spheres", (PyCFunction)(void (*)(void))py_lightset_add_spheres, METH_VARARGS | METH_KEYWORDS,
     "lightset_add_spheres(lights, centres (S,3) f8, radii (S,) f8, radiance (S,3) f8, soft (S,) u1 or None, "
     "cones=None or (S,11) f8 [M row-major (9), cos_half, smooth]): appends sphere lights (soft: Cycles' Soft "
     "Falloff; cones: spot lights, Cycles' spot attenuation; cos_half <= -1: no cone) to a set just made, "
     "before it is used"},
    {"lightset_sphere_count", py_lightset_sphere_count, METH_O, "lightset_sphere_count(lights) -> spheres in the set"},
    {"lightset_polygon_count", py_lightset_polygon_count, METH_O, "lightset_polygon_count(lights) -> polygons in the set"},
    {"eval", (PyCFunction)(void (*)(void))py_eval, METH_VARARGS | METH_KEYWORDS,
     "eval(lights, points (M,3) f8, order, coeffs (M,N*N,3) f8 out, grads (M,N*N,3,3) f8 out or None, "
     "threads=0, isa=None, job=None)"},
    {"eval_nodes", (PyCFunction)(void (*)(void))py_eval_nodes, METH_VARARGS | METH_KEYWORDS,
     "eval_nodes(lights, points, order, nodes, grads=True, accumulate=False, threads=0, isa=None, job=None, "
     "sq_norms=None) -> (max |old|, max |value|, max |new|): the lights into grid node blocks (K, B, S), stored or "
     "added; sq_norms (K, 4, 3, N) gets each block's, channel's and band's sum of squares added."},
    {"interp_coeffs", (PyCFunction)(void (*)(void))py_interp_coeffs, METH_VARARGS | METH_KEYWORDS,
     "interp_coeffs(ctx, lo (3,), spacing (3,), node_slot (nx,ny,nz) i4, nodes (K,blocks,stride >= 3*N*N), order, "
     "points (M,3), method, coeffs (M,N*N,3) f8 out, job=None): the interpolated coefficients (SHG_OUT_COEFFS)"},
    {"interp_fused", (PyCFunction)(void (*)(void))py_interp_fused, METH_VARARGS | METH_KEYWORDS,
     "interp_fused(ctx, lo, spacing, node_slot, nodes, order, points, method, albedo (M,3), radiance (M,3) out, "
     "transfer=None (M,Nt*Nt) rows or (ceil(M/8),Nt*Nt,8) interleaved | normals=None (M,3) + band_weights=None (N,), "
     "rows=None (M,) i8, accumulate=False, ranges=None (R,2) i8 [start, end), job=None): fused PRT radiance, "
     "stored or added (SHG_OUT_RADIANCE)"},
    {"interp_fused_change", (PyCFunction)(void (*)(void))py_interp_fused_change, METH_VARARGS | METH_KEYWORDS,
     "interp_fused_change(ctx, lo, spacing, node_slot, nodes, order, points, method, albedo, radiance out, rows, "
     "ranges, mix (3,n_mix), transfer=None | normals=None + band_weights=None, nodes_f32=None, job=None): a change "
     "of colour factors shaded, mixed and added to radiance (SHG_OUT_RADIANCE_CHANGE)"},
    {"interp_coeffs_f32", (PyCFunction)(void (*)(void))py_interp_coeffs_f32, METH_VARARGS | METH_KEYWORDS,
     "interp_coeffs_f32(ctx, lo, spacing, node_slot, nodes, order, points, method, out (L,) f4 flat, offset, "
     "point_stride, chan_stride, n_coeffs, add_rows=None, addend=None, ranges=None, row_sumsq=None, nodes_f32=None, "
     "job=None): float32 coefficients into out's layout (SHG_OUT_COEFFS_F32; nodes_f32 (K, min(B, 4), S32) f4, S32 "
     "a multiple of 16: accumulate in float32 from that copy of the nodes)"},
    {"interp_coeffs_f32_change", (PyCFunction)(void (*)(void))py_interp_coeffs_f32_change, METH_VARARGS | METH_KEYWORDS,
     "interp_coeffs_f32_change(ctx, lo, spacing, node_slot, nodes, order, points, method, out, offset, point_stride, "
     "chan_stride, n_coeffs, mix (3,n_mix), ranges=None, row_sumsq=None, nodes_f32=None, job=None): a change of "
     "colour factors mixed and added to the float32 values in out (SHG_OUT_COEFFS_F32_CHANGE)"},
    {"default_isa", py_default_isa, METH_NOARGS, "The SIMD path used when none is asked for."},
    {"available_isas", py_available_isas, METH_NOARGS, "SIMD paths this CPU can run."},
    {"lobe_directions", py_lobe_directions, METH_NOARGS, "The nested lobe directions, flat xyz list."},
    {"zh2sh_matrix", py_zh2sh_matrix, METH_O, "A_l for band l, flat row-major (2l+1)^2 list."},
    {"scene_create", py_scene_create, METH_VARARGS,
     "scene_create(vertices (V,3) f8, triangles (T,3) i4) -> capsule (occlusion BVH)"},
    {"scene_info", py_scene_info, METH_O, "scene_info(scene) -> dict(triangles, lo, hi, centre, nodes, leaves, depth)"},
    {"occluded", (PyCFunction)(void (*)(void))py_occluded, METH_VARARGS | METH_KEYWORDS,
     "occluded(scene, origins (M,3) f8, directions (M,3) f8, hits (M,) u1 out, tnear=None (M,), tfar=None (M,), "
     "threads=0, job=None)"},
    {"shadowed_transfer", (PyCFunction)(void (*)(void))py_shadowed_transfer, METH_VARARGS | METH_KEYWORDS,
     "shadowed_transfer(scene, positions (M,3), normals (M,3), order, rays, seed, offset_scale, transfer (M,N*N) out, "
     "threads=0, job=None)"},
    {"transfer_rays_meet_boxes", (PyCFunction)(void (*)(void))py_transfer_rays_meet_boxes, METH_VARARGS | METH_KEYWORDS,
     "transfer_rays_meet_boxes(positions (M,3), normals (M,3), rays, seed, boxes (B,6), mask (M,) u1 out, threads=0, "
     "job=None)"},
    {NULL, NULL, 0, NULL}};

static int module_exec(PyObject *m) {
    g_job_type = PyType_FromSpec(&job_spec);
    if (!g_job_type || PyModule_AddObjectRef(m, "Job", g_job_type) < 0) return -1;
    g_context_type = PyType_FromSpec(&context_spec);
    if (!g_context_type || PyModule_AddObjectRef(m, "Context", g_context_type) < 0) return -1;
    PyObject *cancelled = PyErr_NewException("shgrad_native.Cancelled", PyExc_RuntimeError, NULL);
    if (!cancelled || PyModule_AddObject(m, "Cancelled", cancelled) < 0) return -1;
    if (PyModule_AddStringConstant(m, "__version__", SHG_VERSION_STRING) < 0) return -1;
    if (PyModule_AddIntConstant(m, "MAX_ORDER", SHG_MAX_BANDS) < 0) return -1;
    if (PyModule_AddIntConstant(m, "INTERP_TRILINEAR", SHG_INTERP_TRILINEAR) < 0 ||
        PyModule_AddIntConstant(m, "INTERP_HERMITE", SHG_INTERP_HERMITE) < 0 ||
        PyModule_AddIntConstant(m, "INTERP_HERMITE_FD", SHG_INTERP_HERMITE_FD) < 0)
        return -1;
    const char *forced = getenv("SHGRAD_ISA");
    if (PyModule_AddStringConstant(m, "forced_isa", forced ? forced : "") < 0) return -1;
    return 0;
}

static PyModuleDef_Slot slots[] = {{Py_mod_exec, module_exec}, {0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "shgrad_native",
                                       "Analytic SH lighting coefficients and gradients of polygonal lights.", 0,
                                       methods, slots, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit_shgrad_native(void) { return PyModuleDef_Init(&moduledef); }
