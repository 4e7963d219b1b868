/* The results CSV's rows as text, in C: cosim.csvformat.format_rows without the
 * Python objects per cell.
 *
 * The writer process formats every row of a run, and at ~350 ns a Real cell in
 * Python (a float's repr, a str, list slots, two joins) it is slower than the
 * compiled stepping loop it runs beside.  Here each cell is written straight
 * into one buffer: a Real with PyOS_double_to_string(x, 'r', 0,
 * Py_DTSF_ADD_DOT_0), exactly what float.__repr__ calls, so the text is the
 * same byte for byte; a Boolean as 1 or 0; an Integer or Enumeration in
 * decimal.  A Real bit for bit equal to the one above it in its column (a
 * held output, a zero force in the swing phase) copies that cell's text.
 * Strings are not handled here (cosim.csvformat keeps them).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdio.h>
#include <string.h>

/* The longest repr of a double ("-2.2250738585072014e-308") and of an int64, with room. */
#define CELL_MAX 32

static int append_real(char **at, double x)
{
    char *text = PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0, NULL);
    size_t n;
    if (text == NULL)
        return -1;
    n = strlen(text);
    if (n > CELL_MAX - 1) {   /* never for a double; refuse rather than overrun */
        PyMem_Free(text);
        PyErr_SetString(PyExc_RuntimeError, "a float's text is longer than expected");
        return -1;
    }
    memcpy(*at, text, n);
    *at += n;
    PyMem_Free(text);
    return 0;
}

PyDoc_STRVAR(format_block_doc,
"format_block(kinds, times, reals, ints) -> bytes\n\n"
"The CSV lines of len(times) // 8 rows, each ending with a newline: the time,\n"
"then one cell per column in the order of `kinds` (bytes: r Real, b Boolean,\n"
"i Integer or Enumeration). `times` holds float64 values; `reals` the Real\n"
"columns one after the other (float64), `ints` the others (int64).");

/* The text of the cell above: where it starts in the buffer and its length. */
typedef struct {
    const char *text;
    size_t n;
} Above;

static int append_real_below(char **at, const double *column, Py_ssize_t i, Above *above)
{
    char *start = *at;
    if (i > 0 && memcmp(&column[i], &column[i - 1], sizeof(double)) == 0) {
        memcpy(*at, above->text, above->n);
        *at += above->n;
    } else if (append_real(at, column[i]) < 0) {
        return -1;
    }
    above->text = start;
    above->n = (size_t)(*at - start);
    return 0;
}

static PyObject *format_block(PyObject *self, PyObject *args)
{
    Py_buffer kinds, times, reals, ints;
    PyObject *result = NULL;
    char *buffer = NULL, *at;
    Above *above = NULL;
    Py_ssize_t n, n_real = 0, n_int = 0, i, j;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*", &kinds, &times, &reals, &ints))
        return NULL;
    n = times.len / 8;
    for (j = 0; j < kinds.len; j++) {
        char kind = ((const char *)kinds.buf)[j];
        if (kind == 'r')
            n_real++;
        else if (kind == 'b' || kind == 'i')
            n_int++;
        else {
            PyErr_Format(PyExc_ValueError, "unknown column kind %c", kind);
            goto done;
        }
    }
    if (times.len % 8 || reals.len != n_real * n * 8 || ints.len != n_int * n * 8) {
        PyErr_SetString(PyExc_ValueError, "the columns do not hold len(times) rows each");
        goto done;
    }
    buffer = PyMem_Malloc((size_t)n * (size_t)(kinds.len + 1) * CELL_MAX + 1);
    above = PyMem_Calloc((size_t)n_real + 1, sizeof(Above));
    if (buffer == NULL || above == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    at = buffer;
    for (i = 0; i < n; i++) {
        const double *time_values = times.buf, *real_values = reals.buf;
        const long long *int_values = ints.buf;
        Py_ssize_t r = 0, k = 0;
        if (append_real(&at, time_values[i]) < 0)
            goto done;
        for (j = 0; j < kinds.len; j++) {
            char kind = ((const char *)kinds.buf)[j];
            *at++ = ',';
            if (kind == 'r') {
                if (append_real_below(&at, real_values + r * n, i, &above[r]) < 0)
                    goto done;
                r++;
            } else if (kind == 'b') {
                *at++ = int_values[k++ * n + i] ? '1' : '0';
            } else {
                at += snprintf(at, CELL_MAX, "%lld", int_values[k++ * n + i]);
            }
        }
        *at++ = '\n';
    }
    result = PyBytes_FromStringAndSize(buffer, at - buffer);
done:
    PyMem_Free(above);
    PyMem_Free(buffer);
    PyBuffer_Release(&kinds);
    PyBuffer_Release(&times);
    PyBuffer_Release(&reals);
    PyBuffer_Release(&ints);
    return result;
}

static PyMethodDef methods[] = {
    {"format_block", format_block, METH_VARARGS, format_block_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "prosthesis_rig_cosim._csvtext",
    "The results CSV's rows as text in C (see cosim.csvformat; its Python is the fallback).",
    -1, methods,
};

PyMODINIT_FUNC PyInit__csvtext(void)
{
    return PyModule_Create(&module);
}
