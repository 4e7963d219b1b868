/* The results CSV's rows as text, in C: cosim.csvformat.format_rows without the
 * Python objects per cell.
 *
 * The writer process formats every row of a run, and at ~350 ns a Real cell in
 * Python (a float's repr, a str, list slots, two joins) it is slower than the
 * compiled stepping loop it runs beside.  Here each cell is written straight
 * into one buffer: a Real as float.__repr__ writes it, byte for byte (below);
 * a Boolean as 1 or 0; an Integer or Enumeration in decimal.  A Real bit for
 * bit equal to the one above it in its column (a held output, a zero force in
 * the swing phase) copies that cell's text.  Strings are not handled here
 * (cosim.csvformat keeps them).
 *
 * A float's repr is its shortest decimal digits that read back as the same
 * double (the nearest such digits where several are as short), laid out by
 * PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0): plain notation for a
 * decimal point position from -3 to 16, else d.ddde+XX.  CPython finds the
 * digits with David Gay's dtoa at ~300 ns a value, more than the writer
 * process can spend on a run's 40 columns when its core is slow.  Where the
 * compiler has 128-bit integers, the digits of a finite, nonzero double are
 * found here by Ulf Adams' Ryu algorithm ("Ryu: fast float-to-string
 * conversion", PLDI 2018), which computes the same shortest, nearest digits
 * with a few 128-bit multiplications; zeros, infinities and NaN, and every
 * value without 128-bit integers, go to PyOS_double_to_string.  The tests
 * compare both ways on millions of doubles.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

/* The longest repr of a double ("-2.2250738585072014e-308") and of an int64, with room. */
#define CELL_MAX 32

#if defined(__SIZEOF_INT128__)
#define HAVE_SHORTEST 1
typedef unsigned __int128 uint128;

/* 5^i and 2^(bits(5^i) - 1 + POW5_BITS) / 5^i + 1, each POW5_BITS (125) bits wide at
 * most, as (low, high) 64-bit words: the multipliers that take a double's
 * binary exponent to a decimal one.  Made at import by make_tables(). */
#define POW5_BITS 125
#define POW5_COUNT 326
#define POW5_INVERSE_COUNT 342
static uint64_t pow5[POW5_COUNT][2];
static uint64_t pow5_inverse[POW5_INVERSE_COUNT][2];

/* ceil(log2(5^e)) (1 for e = 0), for 0 <= e <= 3528. */
static inline int32_t pow5_bits(int32_t e)
{
    return (int32_t)(((uint32_t)e * 1217359u) >> 19) + 1;
}

/* floor(log10(2^e)), for 0 <= e <= 1650. */
static inline uint32_t log10_pow2(int32_t e)
{
    return ((uint32_t)e * 78913u) >> 18;
}

/* floor(log10(5^e)), for 0 <= e <= 2620. */
static inline uint32_t log10_pow5(int32_t e)
{
    return ((uint32_t)e * 732923u) >> 20;
}

static inline int multiple_of_pow5(uint64_t value, uint32_t p)
{
    uint32_t count = 0;
    while (value % 5 == 0) {   /* value > 0 */
        value /= 5;
        count++;
    }
    return count >= p;
}

static inline int multiple_of_pow2(uint64_t value, uint32_t p)
{
    return (value & ((1ull << p) - 1)) == 0;   /* p < 64 */
}

/* (m * multiplier) >> j, for a 125-bit multiplier and j >= 64. */
static inline uint64_t mul_shift(uint64_t m, const uint64_t *multiplier, int32_t j)
{
    uint128 low = (uint128)m * multiplier[0];
    uint128 high = (uint128)m * multiplier[1];
    return (uint64_t)(((low >> 64) + high) >> (j - 64));
}

/* The value (vr) and its bounds (vp, vm) on a decimal scale, while digits are dropped:
 * the last digit dropped from vr, whether every one before it was 0, how many. */
typedef struct {
    uint64_t vr, vp, vm;
    uint32_t last;
    int vr_zeros;
    int removed;
} Scaled;

static inline void drop_digit(Scaled *v)
{
    v->vr_zeros &= v->last == 0;
    v->last = (uint32_t)(v->vr % 10);
    v->vr /= 10;
    v->vp /= 10;
    v->vm /= 10;
    v->removed++;
}

/* The shortest decimal digits of a finite, nonzero, positive double given by its
 * bits: value = *digits * 10^*exponent, *digits without trailing zeros.
 *
 * The double is m2 * 2^e2; every decimal in the open (or, for an even m2,
 * closed) interval halfway to its neighbours reads back as it.  The bounds
 * and the value itself, times 4, go to the decimal scale 10^e10 (vp, vm, vr);
 * digits are then dropped from all three while the bounds still differ, and vr
 * is rounded on the last digit dropped (to even on an exact tie). */
static void shortest_digits(uint64_t bits, uint64_t *digits, int32_t *exponent)
{
    const uint64_t fraction = bits & ((1ull << 52) - 1);
    const uint32_t biased = (uint32_t)(bits >> 52) & 0x7ffu;
    int32_t e2, e10;
    uint64_t m2, vr, vp, vm, output;
    int vm_trailing_zeros = 0, vr_trailing_zeros = 0;
    if (biased == 0) {
        e2 = 1 - 1023 - 52 - 2;
        m2 = fraction;
    } else {
        e2 = (int32_t)biased - 1023 - 52 - 2;
        m2 = (1ull << 52) | fraction;
    }
    const int accept_bounds = (m2 & 1) == 0;
    const uint64_t mv = 4 * m2;
    const uint32_t mm_shift = fraction != 0 || biased <= 1;   /* the lower gap is halved at 2^k */
    if (e2 >= 0) {
        const uint32_t q = log10_pow2(e2) - (e2 > 3);
        const int32_t i = -e2 + (int32_t)q + POW5_BITS + pow5_bits((int32_t)q) - 1;
        e10 = (int32_t)q;
        vr = mul_shift(mv, pow5_inverse[q], i);
        vp = mul_shift(mv + 2, pow5_inverse[q], i);
        vm = mul_shift(mv - 1 - mm_shift, pow5_inverse[q], i);
        if (q <= 21) {   /* exact: at most one of mv, mp, mm is a multiple of 5 */
            if (mv % 5 == 0)
                vr_trailing_zeros = multiple_of_pow5(mv, q);
            else if (accept_bounds)
                vm_trailing_zeros = multiple_of_pow5(mv - 1 - mm_shift, q);
            else
                vp -= multiple_of_pow5(mv + 2, q);
        }
    } else {
        const uint32_t q = log10_pow5(-e2) - (-e2 > 1);
        const int32_t i = -e2 - (int32_t)q;
        const int32_t j = (int32_t)q - (pow5_bits(i) - POW5_BITS);
        e10 = (int32_t)q + e2;
        vr = mul_shift(mv, pow5[i], j);
        vp = mul_shift(mv + 2, pow5[i], j);
        vm = mul_shift(mv - 1 - mm_shift, pow5[i], j);
        if (q <= 1) {
            vr_trailing_zeros = 1;
            if (accept_bounds)
                vm_trailing_zeros = mm_shift == 1;
            else
                --vp;
        } else if (q < 63) {
            vr_trailing_zeros = multiple_of_pow2(mv, q);
        }
    }
    Scaled v = {vr, vp, vm, 0, vr_trailing_zeros, 0};
    if (vm_trailing_zeros || vr_trailing_zeros) {   /* an exact bound or value: rare */
        while (v.vp / 10 > v.vm / 10) {
            vm_trailing_zeros &= v.vm % 10 == 0;
            drop_digit(&v);
        }
        while (vm_trailing_zeros && v.vm % 10 == 0)
            drop_digit(&v);
        if (v.vr_zeros && v.last == 5 && v.vr % 2 == 0)
            v.last = 4;   /* exactly halfway: round to even */
        output = v.vr + ((v.vr == v.vm && (!accept_bounds || !vm_trailing_zeros)) || v.last >= 5);
    } else {
        while (v.vp / 10 > v.vm / 10)
            drop_digit(&v);
        output = v.vr + (v.vr == v.vm || v.last >= 5);
    }
    e10 += v.removed;
    while (output % 10 == 0) {   /* a round-up can leave a trailing zero */
        output /= 10;
        e10++;
    }
    *digits = output;
    *exponent = e10;
}

/* repr(x) of a finite, nonzero double into `out` (CELL_MAX bytes); its length. */
static size_t shortest_repr(double x, char *out)
{
    uint64_t bits, digits;
    int32_t exponent, point, i;
    char text[20];
    int n = 0, k;
    char *at = out;
    memcpy(&bits, &x, sizeof bits);
    if (bits >> 63)
        *at++ = '-';
    shortest_digits(bits & ~(1ull << 63), &digits, &exponent);
    do {
        text[19 - n++] = (char)('0' + digits % 10);
        digits /= 10;
    } while (digits);
    const char *d = text + 20 - n;
    point = exponent + n;   /* the decimal point's place after the first digit's left */
    if (point <= -4 || point > 16) {
        int e = point - 1;
        *at++ = d[0];
        if (n > 1) {
            *at++ = '.';
            memcpy(at, d + 1, (size_t)(n - 1));
            at += n - 1;
        }
        *at++ = 'e';
        *at++ = e < 0 ? '-' : '+';
        if (e < 0)
            e = -e;
        if (e >= 100) {
            *at++ = (char)('0' + e / 100);
            e %= 100;
        }
        *at++ = (char)('0' + e / 10);
        *at++ = (char)('0' + e % 10);
    } else if (point <= 0) {
        *at++ = '0';
        *at++ = '.';
        for (i = 0; i < -point; i++)
            *at++ = '0';
        memcpy(at, d, (size_t)n);
        at += n;
    } else if (point >= n) {
        memcpy(at, d, (size_t)n);
        at += n;
        for (k = n; k < point; k++)
            *at++ = '0';
        *at++ = '.';
        *at++ = '0';
    } else {
        memcpy(at, d, (size_t)point);
        at += point;
        *at++ = '.';
        memcpy(at, d + point, (size_t)(n - point));
        at += n - point;
    }
    return (size_t)(at - out);
}

/* The low and high 64-bit words of a Python int below 2^128. */
static int split_words(PyObject *value, uint64_t words[2])
{
    PyObject *shift = PyLong_FromLong(64), *high = NULL;
    int status = -1;
    if (shift != NULL && (high = PyNumber_Rshift(value, shift)) != NULL) {
        words[0] = PyLong_AsUnsignedLongLongMask(value);
        words[1] = PyLong_AsUnsignedLongLong(high);
        status = PyErr_Occurred() ? -1 : 0;
    }
    Py_XDECREF(shift);
    Py_XDECREF(high);
    return status;
}

/* pow5 and pow5_inverse from Python's exact integers (once, at import: the module
 * does not load without them). */
static int make_tables(void)
{
    PyObject *power = PyLong_FromLong(1), *five = PyLong_FromLong(5), *one = PyLong_FromLong(1);
    int status = -1;
    if (power == NULL || five == NULL || one == NULL)
        goto done;
    for (int i = 0; i < POW5_INVERSE_COUNT; i++) {
        PyObject *length = PyObject_CallMethod(power, "bit_length", NULL), *next;
        long bits = length ? PyLong_AsLong(length) : -1;
        Py_XDECREF(length);
        if (bits < 0)
            goto done;
        if (i < POW5_COUNT) {   /* 5^i cut or widened to POW5_BITS bits */
            PyObject *by = PyLong_FromLong(bits >= POW5_BITS ? bits - POW5_BITS : POW5_BITS - bits);
            PyObject *scaled = by == NULL ? NULL
                : bits >= POW5_BITS ? PyNumber_Rshift(power, by) : PyNumber_Lshift(power, by);
            int failed = scaled == NULL || split_words(scaled, pow5[i]) < 0;
            Py_XDECREF(by);
            Py_XDECREF(scaled);
            if (failed)
                goto done;
        }
        {   /* 2^(bits - 1 + POW5_BITS) // 5^i + 1 */
            PyObject *by = PyLong_FromLong(bits - 1 + POW5_BITS);
            PyObject *top = by ? PyNumber_Lshift(one, by) : NULL;
            PyObject *quotient = top ? PyNumber_FloorDivide(top, power) : NULL;
            PyObject *inverse = quotient ? PyNumber_Add(quotient, one) : NULL;
            int failed = inverse == NULL || split_words(inverse, pow5_inverse[i]) < 0;
            Py_XDECREF(by);
            Py_XDECREF(top);
            Py_XDECREF(quotient);
            Py_XDECREF(inverse);
            if (failed)
                goto done;
        }
        next = PyNumber_Multiply(power, five);
        Py_DECREF(power);
        power = next;
        if (power == NULL)
            goto done;
    }
    status = 0;
done:
    Py_XDECREF(power);
    Py_XDECREF(five);
    Py_XDECREF(one);
    return status;
}
#endif

static int append_real(char **at, double x)
{
    char *text;
    size_t n;
#ifdef HAVE_SHORTEST
    if (x != 0.0 && x - x == 0.0) {   /* finite and nonzero */
        *at += shortest_repr(x, *at);
        return 0;
    }
#endif
    text = PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0, NULL);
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
    PyObject *made = PyModule_Create(&module);
#ifdef HAVE_SHORTEST
    const int shortest = 1;
    if (made != NULL && make_tables() < 0) {
        Py_DECREF(made);
        return NULL;
    }
#else
    const int shortest = 0;
#endif
    if (made != NULL && PyModule_AddIntConstant(made, "SHORTEST", shortest) < 0) {
        Py_DECREF(made);
        return NULL;
    }
    return made;
}
