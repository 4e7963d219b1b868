/*
 * The FMI 2.0 co-simulation functions of this project's FMUs, calling the
 * pythonfmu slave (an Fmi2Slave subclass) that resources/slavemodule.txt names.
 *
 * It loads a slave as pythonfmu 0.7.0's own binary does: Py_Initialize when
 * no interpreter runs (program name "./PythonFMU"), resources/ first on
 * sys.path, the module of slavemodule.txt imported and the Fmi2Slave subclass
 * deepest in its class hierarchy instantiated with instance_name, resources
 * and visible; setup_experiment(start, stop or None, tolerance or None) called
 * when initialization mode is entered; the GIL taken around every call, from
 * any host thread; the slave's log queue emptied after every call, each
 * message handed to the host's logger as the printf format the slave escaped
 * ('%' as "%%"); fmi2Discard, and the fmi2Terminated status, when do_step
 * returns False; fmi2Fatal, with the exception's repr, when a method raises;
 * the FMU state a Python object owned by the host.  It differs where speed or
 * FMI 2.0 asks:
 *
 * - the slave's methods are looked up once per instance, and arguments are
 *   built directly (value references as a tuple of ints, values as floats,
 *   ints, bools or strings), with no format string parsed per call;
 * - an empty log queue costs one length check;
 * - a slave that offers a direct path (`_fmi2_direct`, below) has the common
 *   case of a get or set of Reals and Booleans in stepping mode done here,
 *   without a call of its Python; every other case still goes to its methods;
 * - warnings, errors and fatal errors reach the host's logger whatever
 *   loggingOn says (FMI 2.0, section 2.1.3), debug messages only with it on
 *   (and within the categories of fmi2SetDebugLogging, if any);
 * - the resource URI is decoded in full (file:///p, file:/p, file://localhost/p,
 *   every %xx escape);
 * - the interpreter this library started is finalized once, by this library's
 *   ELF destructor on the thread that started it (the library pins itself so
 *   that dlclose does not run it early): there is no shared state to release
 *   twice.
 *
 * Built against Python's stable ABI (Py_LIMITED_API 3.10) and not linked with
 * libpython, like pythonfmu's binary: the host provides the Python symbols.
 */
#define Py_LIMITED_API 0x030A0000
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_types.h"

#define EXPORT __attribute__((visibility("default")))

/* Names this library: the exit guard of the adapter base and the tests look for it. */
EXPORT const char rigFmi2Runtime[] = "rig_fmi2 runtime 1";

/* ---- the slave's methods, looked up once per instance ------------------------ */
enum {
    M_SETUP, M_ENTER, M_EXIT, M_DO_STEP, M_TERMINATE,
    M_GET_REAL, M_GET_INTEGER, M_GET_BOOLEAN, M_GET_STRING,
    M_SET_REAL, M_SET_INTEGER, M_SET_BOOLEAN, M_SET_STRING,
    M_GET_STATE, M_SET_STATE, M_COUNT
};
static const char *const METHOD_NAMES[M_COUNT] = {
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
    "terminate", "get_real", "get_integer", "get_boolean", "get_string",
    "set_real", "set_integer", "set_boolean", "set_string",
    "_get_fmu_state", "_set_fmu_state",
};

/* A master asks for the same lists of value references on every step: the tuple
 * made for one is kept (with a copy of the list) and handed out again while the
 * contents match, so that neither the tuple nor its ints are made anew, and the
 * slave's caches keyed by it find it by identity. */
#define VR_TUPLES 32
#define VR_TUPLE_MAX 64              /* longer lists are not kept */
typedef struct {
    fmi2ValueReference *refs;        /* a copy of the list (NULL: an empty entry) */
    size_t n;
    PyObject *tuple;
} VrTuple;

typedef struct {
    char *name;
    char *resources;                 /* a folder path, decoded from the URI */
    fmi2CallbackFunctions functions;
    int visible;
    int logging_on;
    char **categories;               /* fmi2SetDebugLogging's, NULL-terminated, or NULL */
    PyObject *slave_class;
    PyObject *slave;
    PyObject *log_queue;             /* the slave's list of LogMsg */
    PyObject *methods[M_COUNT];      /* bound methods (NULL where the slave has none) */
    PyObject *strings;               /* keeps the last fmi2GetString's bytes alive */
    double start_time;
    PyObject *stop_time;             /* fmi2SetupExperiment's, or None */
    PyObject *tolerance;             /* likewise */
    double last_successful_time;
    int terminated;                  /* a doStep was discarded: the slave asks to stop */
    VrTuple vr_tuples[VR_TUPLES];    /* the value reference tuples made last (vr_tuple) */
    int vr_next;                     /* the entry the next new tuple replaces */
    PyObject *direct;                /* the slave's _fmi2_direct (see the direct path), or NULL */
    PyObject *direct_values;         /* its parts, borrowed from it */
    PyObject *direct_names;
    PyObject *direct_paths;
    const unsigned char *direct_kinds;
    Py_ssize_t direct_count;
    Py_ssize_t *direct_at;           /* per value reference: where PyDict_Next gives its entry, or -1 */
    PyObject **direct_keys;          /* ... and the key found there (a reference held) */
} Instance;

/* ---- the interpreter ------------------------------------------------------- */
static pthread_mutex_t python_lock = PTHREAD_MUTEX_INITIALIZER;
static int started_python;           /* this library called Py_Initialize */
static pthread_t python_thread;      /* ... on this thread */
static PyThreadState *python_main_state;

static void pin_this_library(void)
{
    Dl_info info;
    if (dladdr((void *)&pin_this_library, &info) && info.dli_fname)
        dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
}

static void start_python(void)
{
    pthread_mutex_lock(&python_lock);
    if (!Py_IsInitialized()) {
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wdeprecated-declarations"
        Py_SetProgramName(L"./PythonFMU");
#pragma GCC diagnostic pop
        Py_Initialize();
        python_main_state = PyEval_SaveThread();
        python_thread = pthread_self();
        started_python = 1;
        pin_this_library();
    }
    pthread_mutex_unlock(&python_lock);
}

__attribute__((destructor)) static void stop_python(void)
{
    if (started_python && Py_IsInitialized() && pthread_equal(python_thread, pthread_self())) {
        PyEval_RestoreThread(python_main_state);
        Py_FinalizeEx();
    }
    started_python = 0;
}

/* ---- messages -------------------------------------------------------------- */
static int category_enabled(const Instance *c, const char *category)
{
    if (!c->categories)
        return 1;
    for (char **k = c->categories; *k; ++k)
        if (category && strcmp(*k, category) == 0)
            return 1;
    return 0;
}

/* `format` is a printf format for the host (the slave escapes '%' in its messages). */
static void send_log(const Instance *c, fmi2Status status, const char *category, const char *format)
{
    int always = status == fmi2Warning || status == fmi2Error || status == fmi2Fatal;
    if (!c->functions.logger || !(always || (c->logging_on && category_enabled(c, category))))
        return;
    c->functions.logger(c->functions.componentEnvironment, c->name, status,
                        category && *category ? category : NULL, format);
}

/* A message of this runtime: any '%' in `text` is escaped for the host. */
static void log_text(const Instance *c, fmi2Status status, const char *text)
{
    size_t n = strlen(text), extra = 0;
    for (size_t i = 0; i < n; ++i)
        extra += text[i] == '%';
    char *escaped = malloc(n + extra + 1);
    if (!escaped)
        return;
    char *out = escaped;
    for (size_t i = 0; i < n; ++i) {
        *out++ = text[i];
        if (text[i] == '%')
            *out++ = '%';
    }
    *out = '\0';
    send_log(c, status, status == fmi2Fatal ? "logStatusFatal" : "logStatusError", escaped);
    free(escaped);
}

static const char *utf8_of(PyObject *text)
{
    return text && PyUnicode_Check(text) ? PyUnicode_AsUTF8AndSize(text, NULL) : NULL;
}

/* Hand every queued LogMsg to the host's logger, then empty the queue. */
static void flush_log(Instance *c)
{
    PyObject *queue = c->log_queue;
    if (!queue)
        return;
    Py_ssize_t size = PyList_Size(queue);
    if (size <= 0) {
        if (size < 0)
            PyErr_Clear();
        return;
    }
    for (Py_ssize_t i = 0; i < size; ++i) {
        PyObject *message = PyList_GetItem(queue, i);   /* borrowed */
        PyObject *status = PyObject_GetAttrString(message, "status");
        PyObject *category = PyObject_GetAttrString(message, "category");
        PyObject *text = PyObject_GetAttrString(message, "msg");
        long level = status ? PyLong_AsLong(status) : fmi2Error;
        const char *format = utf8_of(text);
        if (format)
            send_log(c, (fmi2Status)level, utf8_of(category), format);
        Py_XDECREF(status);
        Py_XDECREF(category);
        Py_XDECREF(text);
        PyErr_Clear();
    }
    PyList_SetSlice(queue, 0, size, NULL);
}

/* A Python exception (set now) as an fmi2Fatal message naming `where`; returns fmi2Fatal. */
static fmi2Status python_failure(Instance *c, const char *where)
{
    PyObject *type, *value, *traceback;
    PyErr_Fetch(&type, &value, &traceback);
    PyObject *repr = value ? PyObject_Repr(value) : NULL;
    const char *text = utf8_of(repr);
    size_t n = strlen(where) + (text ? strlen(text) : 16) + 64;
    char *line = malloc(n);
    if (line) {
        snprintf(line, n, "Fatal py exception encountered: [%s]\n%s", where,
                 text ? text : "unknown error");
        log_text(c, fmi2Fatal, line);
        free(line);
    }
    Py_XDECREF(repr);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(traceback);
    PyErr_Clear();
    flush_log(c);
    return fmi2Fatal;
}

/* ---- loading the slave ----------------------------------------------------- */
static int hex_digit(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* The folder a resource URI names (file:///p, file:/p, file://localhost/p, or a plain path). */
static char *resource_folder(const char *uri)
{
    const char *path = uri ? uri : "";
    if (strncmp(path, "file://localhost/", 17) == 0)
        path += 16;
    else if (strncmp(path, "file:///", 8) == 0)
        path += 7;
    else if (strncmp(path, "file:/", 6) == 0)
        path += 5;
    char *folder = malloc(strlen(path) + 1), *out = folder;
    if (!folder)
        return NULL;
    for (const char *p = path; *p; ++p) {
        int high, low;
        if (p[0] == '%' && (high = hex_digit(p[1])) >= 0 && (low = hex_digit(p[2])) >= 0) {
            *out++ = (char)(high * 16 + low);
            p += 2;
        } else {
            *out++ = *p;
        }
    }
    while (out > folder + 1 && out[-1] == '/')
        --out;
    *out = '\0';
    return folder;
}

static char *first_line(const char *folder, const char *file)
{
    size_t n = strlen(folder) + strlen(file) + 2;
    char *path = malloc(n);
    if (!path)
        return NULL;
    snprintf(path, n, "%s/%s", folder, file);
    FILE *in = fopen(path, "r");
    free(path);
    if (!in)
        return NULL;
    char line[1024];
    char *got = fgets(line, sizeof line, in);
    fclose(in);
    if (!got)
        return NULL;
    line[strcspn(line, "\r\n")] = '\0';
    return strdup(line);
}

/* Position of the class named Fmi2Slave in `cls`'s __mro__, or -1. */
static Py_ssize_t slave_depth(PyObject *cls)
{
    PyObject *mro = PyObject_GetAttrString(cls, "__mro__");
    Py_ssize_t depth = -1, n = mro ? PyTuple_Size(mro) : -1;
    for (Py_ssize_t i = 0; i < n && depth < 0; ++i) {
        PyObject *name = PyObject_GetAttrString(PyTuple_GetItem(mro, i), "__name__");
        const char *text = utf8_of(name);
        if (text && strcmp(text, "Fmi2Slave") == 0)
            depth = i;
        Py_XDECREF(name);
    }
    Py_XDECREF(mro);
    PyErr_Clear();
    return depth;
}

/* The Fmi2Slave subclass of `module` deepest in its hierarchy (new reference), or NULL. */
static PyObject *slave_class_of(PyObject *module)
{
    PyObject *namespace = PyModule_GetDict(module);   /* borrowed */
    PyObject *key, *value, *best = NULL;
    Py_ssize_t position = 0, best_depth = 0;
    while (PyDict_Next(namespace, &position, &key, &value)) {
        if (!PyType_Check(value))
            continue;
        Py_ssize_t depth = slave_depth(value);
        if (depth > best_depth) {
            best = value;
            best_depth = depth;
        }
    }
    Py_XINCREF(best);
    return best;
}

static int insert_resources_on_path(const char *folder)
{
    PyObject *path = PySys_GetObject("path");         /* borrowed */
    PyObject *entry = PyUnicode_FromString(folder);
    int failed = !path || !entry || PyList_Insert(path, 0, entry) != 0;
    Py_XDECREF(entry);
    return failed ? -1 : 0;
}

static int load_class(Instance *c)
{
    if (insert_resources_on_path(c->resources) != 0)
        return -1;
    char *module_name = first_line(c->resources, "slavemodule.txt");
    if (!module_name) {
        PyErr_Format(PyExc_FileNotFoundError, "no slavemodule.txt in %s", c->resources);
        return -1;
    }
    PyObject *module = PyImport_ImportModule(module_name);
    free(module_name);
    if (!module)
        return -1;
    c->slave_class = slave_class_of(module);
    Py_DECREF(module);
    if (!c->slave_class) {
        PyErr_SetString(PyExc_TypeError, "Unable to find class extending Fmi2Slave!");
        return -1;
    }
    return 0;
}

static void clear_vr_tuples(Instance *c);
static void take_direct(Instance *c);
static void drop_direct(Instance *c);

static void drop_slave(Instance *c)
{
    clear_vr_tuples(c);
    drop_direct(c);
    for (int m = 0; m < M_COUNT; ++m)
        Py_CLEAR(c->methods[m]);
    Py_CLEAR(c->log_queue);
    Py_CLEAR(c->slave);
    Py_CLEAR(c->strings);
}

/* Make the slave object (again, for fmi2Reset) and look its methods up. */
static int make_slave(Instance *c)
{
    drop_slave(c);
    PyObject *args = PyTuple_New(0);
    PyObject *kwargs = PyDict_New();
    PyObject *name = PyUnicode_FromString(c->name);
    PyObject *resources = PyUnicode_FromString(c->resources);
    int ok = args && kwargs && name && resources
        && PyDict_SetItemString(kwargs, "instance_name", name) == 0
        && PyDict_SetItemString(kwargs, "resources", resources) == 0
        && PyDict_SetItemString(kwargs, "visible", c->visible ? Py_True : Py_False) == 0;
    if (ok)
        c->slave = PyObject_Call(c->slave_class, args, kwargs);
    Py_XDECREF(args);
    Py_XDECREF(kwargs);
    Py_XDECREF(name);
    Py_XDECREF(resources);
    if (!c->slave)
        return -1;
    c->log_queue = PyObject_CallMethod(c->slave, "_get_log_queue", NULL);
    if (!c->log_queue)
        PyErr_Clear();
    for (int m = 0; m < M_COUNT; ++m) {
        c->methods[m] = PyObject_GetAttrString(c->slave, METHOD_NAMES[m]);
        if (!c->methods[m])
            PyErr_Clear();
    }
    take_direct(c);
    return 0;
}

static void free_instance(Instance *c)
{
    if (!c)
        return;
    if (c->categories) {
        for (char **k = c->categories; *k; ++k)
            free(*k);
        free(c->categories);
    }
    free(c->name);
    free(c->resources);
    free(c);
}

/* ---- calls ----------------------------------------------------------------- */
#define ENTER(c) Instance *c = (Instance *)component; if (!c) return fmi2Error; \
    PyGILState_STATE gil = PyGILState_Ensure()
#define LEAVE(status) do { fmi2Status s_ = (status); PyGILState_Release(gil); return s_; } while (0)

/* The one place where C calls the slave (not inlined: instruction counts split the
 * crossing from the slave's Python here, see cosim/rig/instructions.py). */
__attribute__((noinline)) PyObject *rig_call_slave(PyObject *method, int arity,
                                                   PyObject *first, PyObject *second)
{
    if (arity == 0)
        return PyObject_CallNoArgs(method);
    if (arity == 1)
        return PyObject_CallFunctionObjArgs(method, first, NULL);
    return PyObject_CallFunctionObjArgs(method, first, second, NULL);
}

/* Call method `m` with `arity` (stolen) arguments: NULL on a Python error. */
static PyObject *call(Instance *c, int m, int arity, PyObject *first, PyObject *second)
{
    PyObject *method = c->methods[m], *result = NULL;
    if (!method)
        PyErr_Format(PyExc_AttributeError, "the slave has no method %s", METHOD_NAMES[m]);
    else if ((arity < 1 || first) && (arity < 2 || second))
        result = rig_call_slave(method, arity, first, second);
    Py_XDECREF(first);
    Py_XDECREF(second);
    return result;
}

/* Finish a call whose result is not needed. */
static fmi2Status done(Instance *c, PyObject *result, const char *where)
{
    if (!result)
        return python_failure(c, where);
    Py_DECREF(result);
    flush_log(c);
    return fmi2OK;
}

static PyObject *new_vr_tuple(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *refs = PyTuple_New((Py_ssize_t)nvr);
    for (size_t i = 0; refs && i < nvr; ++i) {
        PyObject *item = PyLong_FromUnsignedLong(vr[i]);
        if (!item || PyTuple_SetItem(refs, (Py_ssize_t)i, item) != 0) {
            Py_CLEAR(refs);
        }
    }
    return refs;
}

static void clear_vr_tuples(Instance *c)
{
    for (int k = 0; k < VR_TUPLES; ++k) {
        free(c->vr_tuples[k].refs);
        c->vr_tuples[k].refs = NULL;
        c->vr_tuples[k].n = 0;
        Py_CLEAR(c->vr_tuples[k].tuple);
    }
    c->vr_next = 0;
}

/* The tuple of `vr` (a new reference): a kept one with the same contents, else a new
 * one, kept in place of the oldest. */
static PyObject *vr_tuple(Instance *c, const fmi2ValueReference vr[], size_t nvr)
{
    size_t bytes = nvr * sizeof(fmi2ValueReference);
    for (int k = 0; k < VR_TUPLES; ++k) {
        VrTuple *e = &c->vr_tuples[k];
        if (e->refs && e->n == nvr && memcmp(e->refs, vr, bytes) == 0) {
            Py_INCREF(e->tuple);
            return e->tuple;
        }
    }
    PyObject *refs = new_vr_tuple(vr, nvr);
    if (!refs || nvr == 0 || nvr > VR_TUPLE_MAX)
        return refs;
    fmi2ValueReference *copy = malloc(bytes);
    if (!copy)
        return refs;   /* not kept: the next call makes it again */
    memcpy(copy, vr, bytes);
    VrTuple *e = &c->vr_tuples[c->vr_next];
    c->vr_next = (c->vr_next + 1) % VR_TUPLES;
    free(e->refs);
    Py_XDECREF(e->tuple);
    e->refs = copy;
    e->n = nvr;
    Py_INCREF(refs);
    e->tuple = refs;
    return refs;
}

typedef PyObject *(*ToPython)(const void *values, size_t i);
static PyObject *real_to_python(const void *v, size_t i) { return PyFloat_FromDouble(((const fmi2Real *)v)[i]); }
static PyObject *integer_to_python(const void *v, size_t i) { return PyLong_FromLong(((const fmi2Integer *)v)[i]); }
static PyObject *boolean_to_python(const void *v, size_t i) { return PyBool_FromLong(((const fmi2Boolean *)v)[i]); }
static PyObject *string_to_python(const void *v, size_t i)
{
    const char *text = ((const fmi2String *)v)[i];
    return PyUnicode_FromString(text ? text : "");
}

static PyObject *value_list(const void *values, size_t nvr, ToPython convert)
{
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list && i < nvr; ++i) {
        PyObject *item = convert(values, i);
        if (!item || PyList_SetItem(list, (Py_ssize_t)i, item) != 0)
            Py_CLEAR(list);
    }
    return list;
}

/* ---- the direct path ------------------------------------------------------- */
/* A slave may offer the attribute `_fmi2_direct`: a tuple (values, names, kinds,
 * paths) where
 *   values  is the dict its variables live in (a pythonfmu slave's __dict__),
 *   names   a tuple with, for each value reference, the variable's key in values,
 *   kinds   a bytes object with, for each value reference, the DIRECT_* flags below,
 *   paths   an object whose attribute `mode` is "stepping" in stepping mode and
 *           whose attribute `dirty_inputs` is true while an input was set since
 *           the outputs that depend on inputs were last computed.
 * In stepping mode a get whose value references are all DIRECT_GET of the type
 * asked for reads values[name] here, unless one of them is DIRECT_FEEDTHROUGH
 * while dirty_inputs is true; a set of finite Reals whose value references are
 * all DIRECT_SET stores them as floats here and sets dirty_inputs where one is
 * DIRECT_MARKS_INPUT.  Either does exactly what the slave's method would do in
 * that case; every other call (another mode, an unknown value reference, a
 * non-finite value, a value that does not convert) goes to the slave's method,
 * which checks and reports it as always.  A slave without the attribute, or with
 * one of another shape, has every call go to its methods. */
enum {
    DIRECT_REAL = 1,             /* a Real variable */
    DIRECT_BOOLEAN = 2,          /* a Boolean variable */
    DIRECT_GET = 4,              /* read here in stepping mode */
    DIRECT_FEEDTHROUGH = 8,      /* ... unless dirty_inputs: it depends on an input */
    DIRECT_SET = 16,             /* stored here in stepping mode (a Real input) */
    DIRECT_MARKS_INPUT = 32      /* ... and dirty_inputs set */
};

static PyObject *direct_mode_name, *direct_dirty_name, *direct_stepping;

/* How many gets and sets the direct path did in this library (for tests and benchmarks). */
EXPORT unsigned long rigFmi2DirectCalls;

static void drop_direct(Instance *c)
{
    for (Py_ssize_t i = 0; c->direct_keys && i < c->direct_count; ++i)
        Py_XDECREF(c->direct_keys[i]);
    PyMem_Free(c->direct_keys);
    PyMem_Free(c->direct_at);
    c->direct_keys = NULL;
    c->direct_at = NULL;
    Py_CLEAR(c->direct);
    c->direct_values = c->direct_names = c->direct_paths = NULL;
    c->direct_kinds = NULL;
    c->direct_count = 0;
}

/* Keep the slave's _fmi2_direct if it has one of the shape described above. */
static void take_direct(Instance *c)
{
    if (!direct_mode_name) {
        direct_mode_name = PyUnicode_InternFromString("mode");
        direct_dirty_name = PyUnicode_InternFromString("dirty_inputs");
        direct_stepping = PyUnicode_InternFromString("stepping");
        if (!direct_mode_name || !direct_dirty_name || !direct_stepping) {
            Py_CLEAR(direct_mode_name);
            PyErr_Clear();
            return;
        }
    }
    PyObject *offer = PyObject_GetAttrString(c->slave, "_fmi2_direct");
    if (!offer) {
        PyErr_Clear();
        return;
    }
    PyObject *values = NULL, *names = NULL, *kinds = NULL;
    int fits = PyTuple_Check(offer) && PyTuple_Size(offer) == 4
        && PyDict_Check(values = PyTuple_GetItem(offer, 0))
        && PyTuple_Check(names = PyTuple_GetItem(offer, 1))
        && PyBytes_Check(kinds = PyTuple_GetItem(offer, 2))
        && PyBytes_Size(kinds) == PyTuple_Size(names);
    for (Py_ssize_t i = 0; fits && i < PyTuple_Size(names); ++i) {
        PyObject *name = PyTuple_GetItem(names, i);
        fits = PyUnicode_Check(name) || name == Py_None;
    }
    if (!fits) {
        Py_DECREF(offer);
        PyErr_Clear();
        return;
    }
    Py_ssize_t count = PyTuple_Size(names);
    c->direct_at = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(count ? count : 1));
    c->direct_keys = PyMem_Calloc((size_t)(count ? count : 1), sizeof(PyObject *));
    if (!c->direct_at || !c->direct_keys) {
        drop_direct(c);
        Py_DECREF(offer);
        PyErr_Clear();
        return;
    }
    for (Py_ssize_t i = 0; i < count; ++i)
        c->direct_at[i] = -1;
    c->direct = offer;
    c->direct_values = values;
    c->direct_names = names;
    c->direct_paths = PyTuple_GetItem(offer, 3);
    c->direct_kinds = (const unsigned char *)PyBytes_AsString(kinds);
    c->direct_count = count;
}

/* The position PyDict_Next goes on from to give the entry of `name` in `values`, with
 * that entry's key; -1 where there is none. */
static Py_ssize_t direct_place(PyObject *values, PyObject *name, PyObject **key_found)
{
    Py_ssize_t at = 0, before = 0;
    PyObject *key, *value;
    while (PyDict_Next(values, &at, &key, &value)) {
        int same = key == name || PyObject_RichCompareBool(key, name, Py_EQ);
        if (same < 0) {
            PyErr_Clear();
            return -1;
        }
        if (same) {
            *key_found = key;
            return before;
        }
        before = at;
    }
    return -1;
}

/* The value of the variable `vr` (a borrowed reference), or NULL with no error set.
 *
 * A dict keeps its entries in place while their values change, so the entry
 * found once is read again from the same position of PyDict_Next, without
 * hashing or probing: the key held from it tells whether the entry it gives is
 * still the variable's (a key is in a dict once, and holding it, no other
 * object can take its address).  Where it is not (entries deleted and the dict
 * packed), the position is looked up again. */
static PyObject *direct_value(Instance *c, fmi2ValueReference vr)
{
    PyObject *key, *value;
    Py_ssize_t at = c->direct_at[vr];
    if (at >= 0 && PyDict_Next(c->direct_values, &at, &key, &value) && key == c->direct_keys[vr])
        return value;
    PyObject *name = PyTuple_GetItem(c->direct_names, vr);
    value = name ? PyDict_GetItemWithError(c->direct_values, name) : NULL;
    if (!value) {
        PyErr_Clear();
        return NULL;
    }
    PyObject *found = NULL;
    Py_ssize_t place = direct_place(c->direct_values, name, &found);
    Py_CLEAR(c->direct_keys[vr]);
    c->direct_at[vr] = place;
    if (place >= 0) {
        Py_INCREF(found);
        c->direct_keys[vr] = found;
    }
    return value;
}

/* The truth of the paths' attribute `name` (-1, with no error set, where it cannot be read). */
static int direct_flag(Instance *c, PyObject *name)
{
    PyObject *value = PyObject_GetAttr(c->direct_paths, name);
    int truth = value ? PyObject_IsTrue(value) : -1;
    Py_XDECREF(value);
    if (truth < 0)
        PyErr_Clear();
    return truth;
}

/* Whether the slave is in stepping mode (no error set either way). */
static int direct_stepping_mode(Instance *c)
{
    PyObject *mode = PyObject_GetAttr(c->direct_paths, direct_mode_name);
    int stepping = mode && (mode == direct_stepping
                            || (PyUnicode_Check(mode)
                                && PyUnicode_CompareWithASCIIString(mode, "stepping") == 0));
    Py_XDECREF(mode);
    PyErr_Clear();
    return stepping;
}

/* Whether every one of `vr` has all the flags `need`; *any_of is set when one has `note`. */
static int direct_all(const Instance *c, const fmi2ValueReference vr[], size_t nvr,
                      unsigned char need, unsigned char note, int *any_of)
{
    *any_of = 0;
    for (size_t i = 0; i < nvr; ++i) {
        if ((Py_ssize_t)vr[i] >= c->direct_count)
            return 0;
        unsigned char kind = c->direct_kinds[vr[i]];
        if ((kind & need) != need)
            return 0;
        *any_of |= (kind & note) != 0;
    }
    return 1;
}

/* A get of Reals (`type` DIRECT_REAL) or Booleans done here: 1, or 0 where the slave's
 * method must do it (nothing is left set then; `values` may have been written). */
static int direct_get(Instance *c, const fmi2ValueReference vr[], size_t nvr, void *values,
                      unsigned char type)
{
    int any_feedthrough;
    if (!c->direct || nvr == 0
        || !direct_all(c, vr, nvr, type | DIRECT_GET, DIRECT_FEEDTHROUGH, &any_feedthrough)
        || !direct_stepping_mode(c)
        || (any_feedthrough && direct_flag(c, direct_dirty_name) != 0))
        return 0;
    for (size_t i = 0; i < nvr; ++i) {
        PyObject *item = direct_value(c, vr[i]);
        if (!item)
            return 0;
        if (type == DIRECT_REAL) {
            double x = PyFloat_AsDouble(item);
            if (x == -1.0 && PyErr_Occurred()) {
                PyErr_Clear();
                return 0;
            }
            ((fmi2Real *)values)[i] = x;
        } else {
            int truth = PyObject_IsTrue(item);
            if (truth < 0) {
                PyErr_Clear();
                return 0;
            }
            ((fmi2Boolean *)values)[i] = truth > 0;
        }
    }
    ++rigFmi2DirectCalls;
    return 1;
}

/* A set of Reals done here: 1, or 0 where the slave's method must do it (then
 * anything stored here is stored again by it). */
static int direct_set(Instance *c, const fmi2ValueReference vr[], size_t nvr,
                      const fmi2Real values[])
{
    int marks_input;
    if (!c->direct || nvr == 0
        || !direct_all(c, vr, nvr, DIRECT_REAL | DIRECT_SET, DIRECT_MARKS_INPUT, &marks_input))
        return 0;
    for (size_t i = 0; i < nvr; ++i)
        if (!isfinite(values[i]))
            return 0;
    if (!direct_stepping_mode(c))
        return 0;
    for (size_t i = 0; i < nvr; ++i) {
        /* the key found by a get, where there was one: the same string, matched by identity */
        PyObject *key = c->direct_keys[vr[i]] ? c->direct_keys[vr[i]]
                                              : PyTuple_GetItem(c->direct_names, vr[i]);
        PyObject *number = PyFloat_FromDouble(values[i]);
        int failed = !number || !key || PyDict_SetItem(c->direct_values, key, number) != 0;
        Py_XDECREF(number);
        if (failed) {
            PyErr_Clear();
            return 0;
        }
    }
    if (marks_input && PyObject_SetAttr(c->direct_paths, direct_dirty_name, Py_True) != 0) {
        PyErr_Clear();
        return 0;
    }
    ++rigFmi2DirectCalls;
    return 1;
}

/* A set by the slave's method `m`; Reals (`direct`) by the direct path where it can. */
static fmi2Status set_values(fmi2Component component, int m, const fmi2ValueReference vr[],
                             size_t nvr, const void *values, ToPython convert, const char *where,
                             int direct)
{
    ENTER(c);
    if (direct && direct_set(c, vr, nvr, (const fmi2Real *)values))
        LEAVE(fmi2OK);
    LEAVE(done(c, call(c, m, 2, vr_tuple(c, vr, nvr), value_list(values, nvr, convert)), where));
}

typedef int (*FromPython)(PyObject *item, void *values, size_t i, Instance *c);
static int real_from_python(PyObject *o, void *v, size_t i, Instance *c)
{
    (void)c;
    ((fmi2Real *)v)[i] = PyFloat_AsDouble(o);
    return PyErr_Occurred() ? -1 : 0;
}
static int integer_from_python(PyObject *o, void *v, size_t i, Instance *c)
{
    (void)c;
    ((fmi2Integer *)v)[i] = (fmi2Integer)PyLong_AsLong(o);
    return PyErr_Occurred() ? -1 : 0;
}
static int boolean_from_python(PyObject *o, void *v, size_t i, Instance *c)
{
    (void)c;
    int truth = PyObject_IsTrue(o);
    ((fmi2Boolean *)v)[i] = truth > 0;
    return truth < 0 ? -1 : 0;
}
static int string_from_python(PyObject *o, void *v, size_t i, Instance *c)
{
    PyObject *bytes = PyUnicode_AsEncodedString(o, "utf-8", NULL);
    if (!bytes || PyList_Append(c->strings, bytes) != 0) {
        Py_XDECREF(bytes);
        return -1;
    }
    ((fmi2String *)v)[i] = PyBytes_AsString(bytes);
    Py_DECREF(bytes);   /* c->strings holds it */
    return 0;
}

/* A get by the slave's method `m`; of a `direct` type (DIRECT_REAL, DIRECT_BOOLEAN; 0:
 * none) by the direct path where it can. */
static fmi2Status get_values(fmi2Component component, int m, const fmi2ValueReference vr[],
                             size_t nvr, void *values, FromPython convert, const char *where,
                             unsigned char direct)
{
    ENTER(c);
    if (direct && direct_get(c, vr, nvr, values, direct))
        LEAVE(fmi2OK);
    PyObject *result = call(c, m, 1, vr_tuple(c, vr, nvr), NULL);
    if (!result)
        LEAVE(python_failure(c, where));
    Py_ssize_t n = PySequence_Size(result);
    if (n != (Py_ssize_t)nvr) {
        Py_DECREF(result);
        if (n >= 0)
            PyErr_Format(PyExc_ValueError, "%zd values returned for %zu value references",
                         n, nvr);
        LEAVE(python_failure(c, where));
    }
    int is_list = PyList_Check(result), is_tuple = PyTuple_Check(result);
    for (size_t i = 0; i < nvr; ++i) {
        PyObject *item = is_list ? PyList_GetItem(result, (Py_ssize_t)i)
            : is_tuple ? PyTuple_GetItem(result, (Py_ssize_t)i) : NULL;
        PyObject *owned = item ? NULL : PySequence_GetItem(result, (Py_ssize_t)i);
        int failed = convert(item ? item : owned, values, i, c) != 0;
        Py_XDECREF(owned);
        if (failed) {
            Py_DECREF(result);
            LEAVE(python_failure(c, where));
        }
    }
    Py_DECREF(result);
    flush_log(c);
    LEAVE(fmi2OK);
}

/* ---- the FMI 2.0 functions -------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)fmuGUID;
    Instance *c = calloc(1, sizeof *c);
    if (!c)
        return NULL;
    c->name = strdup(instanceName ? instanceName : "");
    c->resources = resource_folder(fmuResourceLocation);
    if (functions)
        c->functions = *functions;
    c->visible = visible != 0;
    c->logging_on = loggingOn != 0;
    c->last_successful_time = 0.0;
    if (!c->name || !c->resources) {
        free_instance(c);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        log_text(c, fmi2Error, "this FMU supports co-simulation only");
        free_instance(c);
        return NULL;
    }
    start_python();
    PyGILState_STATE gil = PyGILState_Ensure();
    if (load_class(c) != 0 || make_slave(c) != 0) {
        python_failure(c, "fmi2Instantiate");
        drop_slave(c);
        Py_CLEAR(c->slave_class);
        PyGILState_Release(gil);
        free_instance(c);
        return NULL;
    }
    flush_log(c);
    PyGILState_Release(gil);
    return c;
}

EXPORT void fmi2FreeInstance(fmi2Component component)
{
    Instance *c = (Instance *)component;
    if (!c)
        return;
    PyGILState_STATE gil = PyGILState_Ensure();
    flush_log(c);
    drop_slave(c);
    Py_CLEAR(c->slave_class);
    Py_CLEAR(c->stop_time);
    Py_CLEAR(c->tolerance);
    PyGILState_Release(gil);
    free_instance(c);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[])
{
    Instance *c = (Instance *)component;
    if (!c)
        return fmi2Error;
    if (c->categories) {
        for (char **k = c->categories; *k; ++k)
            free(*k);
        free(c->categories);
        c->categories = NULL;
    }
    c->logging_on = loggingOn != 0;
    if (nCategories > 0 && categories) {
        c->categories = calloc(nCategories + 1, sizeof *c->categories);
        for (size_t i = 0; c->categories && i < nCategories; ++i)
            c->categories[i] = strdup(categories[i] ? categories[i] : "");
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ENTER(c);
    c->start_time = startTime;
    Py_XDECREF(c->stop_time);
    Py_XDECREF(c->tolerance);
    c->stop_time = stopTimeDefined ? PyFloat_FromDouble(stopTime) : (Py_INCREF(Py_None), Py_None);
    c->tolerance = toleranceDefined ? PyFloat_FromDouble(tolerance) : (Py_INCREF(Py_None), Py_None);
    LEAVE(c->stop_time && c->tolerance ? fmi2OK : python_failure(c, "setupExperiment"));
}

/* As pythonfmu 0.7.0: the slave's setup_experiment(start, stop, tolerance) runs when
 * initialization mode is entered (None for what fmi2SetupExperiment did not define). */
static PyObject *setup_experiment(Instance *c)
{
    PyObject *method = c->methods[M_SETUP];
    if (!method) {
        PyErr_SetString(PyExc_AttributeError, "the slave has no method setup_experiment");
        return NULL;
    }
    PyObject *start = PyFloat_FromDouble(c->start_time);
    PyObject *result = start ? PyObject_CallFunctionObjArgs(
        method, start, c->stop_time ? c->stop_time : Py_None,
        c->tolerance ? c->tolerance : Py_None, NULL) : NULL;
    Py_XDECREF(start);
    return result;
}

static fmi2Status call_plain(fmi2Component component, int m, const char *where)
{
    ENTER(c);
    LEAVE(done(c, call(c, m, 0, NULL, NULL), where));
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component component)
{
    ENTER(c);
    fmi2Status status = done(c, setup_experiment(c), "setupExperiment");
    LEAVE(status == fmi2OK ? done(c, call(c, M_ENTER, 0, NULL, NULL), "enterInitializationMode")
                           : status);
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return call_plain(c, M_EXIT, "exitInitializationMode");
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c)
{
    return call_plain(c, M_TERMINATE, "terminate");
}

EXPORT fmi2Status fmi2Reset(fmi2Component component)
{
    ENTER(c);
    LEAVE(make_slave(c) == 0 ? fmi2OK : python_failure(c, "reset"));
}

EXPORT fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER(c);
    PyObject *result = call(c, M_DO_STEP, 2, PyFloat_FromDouble(currentCommunicationPoint),
                            PyFloat_FromDouble(communicationStepSize));
    if (!result)
        LEAVE(python_failure(c, "doStep"));
    int ok = PyObject_IsTrue(result);
    Py_DECREF(result);
    if (ok < 0)
        LEAVE(python_failure(c, "doStep"));
    flush_log(c);
    c->last_successful_time = ok ? currentCommunicationPoint + communicationStepSize
                                 : currentCommunicationPoint;
    c->terminated = !ok;
    LEAVE(ok ? fmi2OK : fmi2Discard);
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    return get_values(c, M_GET_REAL, vr, nvr, value, real_from_python, "getReal", DIRECT_REAL);
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    return get_values(c, M_GET_INTEGER, vr, nvr, value, integer_from_python, "getInteger", 0);
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    return get_values(c, M_GET_BOOLEAN, vr, nvr, value, boolean_from_python, "getBoolean",
                      DIRECT_BOOLEAN);
}

EXPORT fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    Instance *c = (Instance *)component;
    if (!c)
        return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    Py_XDECREF(c->strings);           /* the previous call's strings end here */
    c->strings = PyList_New(0);
    PyGILState_Release(gil);
    if (!c->strings)
        return fmi2Error;
    return get_values(c, M_GET_STRING, vr, nvr, (void *)value, string_from_python, "getString", 0);
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    return set_values(c, M_SET_REAL, vr, nvr, value, real_to_python, "setReal", 1);
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    return set_values(c, M_SET_INTEGER, vr, nvr, value, integer_to_python, "setInteger", 0);
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    return set_values(c, M_SET_BOOLEAN, vr, nvr, value, boolean_to_python, "setBoolean", 0);
}

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    return set_values(c, M_SET_STRING, vr, nvr, value, string_to_python, "setString", 0);
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *state)
{
    ENTER(c);
    PyObject *result = call(c, M_GET_STATE, 0, NULL, NULL);
    if (!result)
        LEAVE(python_failure(c, "_get_fmu_state"));
    *state = result;                  /* owned by the host until fmi2FreeFMUstate */
    flush_log(c);
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate state)
{
    ENTER(c);
    PyObject *saved = (PyObject *)state;
    if (!saved) {
        log_text(c, fmi2Error, "fmi2SetFMUstate: no state");
        LEAVE(fmi2Error);
    }
    Py_INCREF(saved);                 /* call() steals one reference */
    LEAVE(done(c, call(c, M_SET_STATE, 1, saved, NULL), "_set_fmu_state"));
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *state)
{
    ENTER(c);
    if (state) {
        Py_XDECREF((PyObject *)*state);
        *state = NULL;
    }
    LEAVE(fmi2OK);
}

/* The state's bytes by the slave class's _fmu_state_to_bytes (new reference), or NULL. */
static PyObject *state_bytes(Instance *c, fmi2FMUstate state)
{
    PyObject *bytes = PyObject_CallMethod(c->slave_class, "_fmu_state_to_bytes", "(O)",
                                          (PyObject *)state);
    if (bytes && !PyBytes_Check(bytes)) {
        Py_DECREF(bytes);
        PyErr_SetString(PyExc_TypeError, "_fmu_state_to_bytes returned no bytes");
        return NULL;
    }
    return bytes;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate state, size_t *size)
{
    ENTER(c);
    PyObject *bytes = state_bytes(c, state);
    if (!bytes)
        LEAVE(python_failure(c, "SerializedFMUstateSize"));
    *size = (size_t)PyBytes_Size(bytes);
    Py_DECREF(bytes);
    LEAVE(fmi2OK);
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate state,
                                        fmi2Byte serialized[], size_t size)
{
    ENTER(c);
    PyObject *bytes = state_bytes(c, state);
    if (!bytes)
        LEAVE(python_failure(c, "SerializeFMUstate"));
    size_t n = (size_t)PyBytes_Size(bytes);
    memcpy(serialized, PyBytes_AsString(bytes), n < size ? n : size);
    Py_DECREF(bytes);
    LEAVE(n <= size ? fmi2OK : fmi2Error);
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serialized[],
                                          size_t size, fmi2FMUstate *state)
{
    ENTER(c);
    PyObject *bytes = PyBytes_FromStringAndSize(serialized, (Py_ssize_t)size);
    PyObject *result = bytes ? PyObject_CallMethod(c->slave_class, "_fmu_state_from_bytes",
                                                   "(O)", bytes) : NULL;
    Py_XDECREF(bytes);
    if (!result)
        LEAVE(python_failure(c, "DeSerializeFMUstate"));
    *state = result;
    LEAVE(fmi2OK);
}

/* ---- what a co-simulation slave of pythonfmu does not support ---------------- */
static fmi2Status unsupported(fmi2Component component, const char *function)
{
    Instance *c = (Instance *)component;
    if (c) {
        char line[160];
        snprintf(line, sizeof line, "FMI function not supported: %s", function);
        log_text(c, fmi2Error, line);
    }
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference z[], size_t nz,
                                               const fmi2Real du[], fmi2Real dz[])
{
    (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                              const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                               const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    return unsupported(c, "fmi2CancelStep");
}

static fmi2Status invalid_inquiry(fmi2Component c, const char *function)
{
    if (c) {
        char line[96];
        snprintf(line, sizeof line, "Invalid status inquiry for %s", function);
        log_text((Instance *)c, fmi2Error, line);
    }
    return fmi2Error;
}

/* A status inquiry answered for the one `kind` FMI 2.0 gives a value of this type. */
#define STATUS_INQUIRY(function, type, kind, answer)                                       \
    EXPORT fmi2Status function(fmi2Component component, const fmi2StatusKind s, type *value) \
    {                                                                                      \
        Instance *c = (Instance *)component;                                              \
        if (c && s == (kind) && value) {                                                   \
            *value = (answer);                                                             \
            return fmi2OK;                                                                 \
        }                                                                                  \
        return invalid_inquiry(component, #function);                                      \
    }

/* doStep never runs asynchronously; no kind has an Integer or a String status */
STATUS_INQUIRY(fmi2GetStatus, fmi2Status, fmi2DoStepStatus, fmi2OK)
STATUS_INQUIRY(fmi2GetRealStatus, fmi2Real, fmi2LastSuccessfulTime, c->last_successful_time)
STATUS_INQUIRY(fmi2GetBooleanStatus, fmi2Boolean, fmi2Terminated, c->terminated)
STATUS_INQUIRY(fmi2GetIntegerStatus, fmi2Integer, (fmi2StatusKind)-1, 0)
STATUS_INQUIRY(fmi2GetStringStatus, fmi2String, (fmi2StatusKind)-1, NULL)
