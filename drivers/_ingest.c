/* The per-frame work of the ingest, in C: receive, decode, check, store.
 *
 * Through python-can and the Python ingest, each sensor frame costs the cycle ~26 us: ~16 us
 * to receive it through python-can (select, recvmsg, a can.Message) and ~10 us to decode it
 * and write it into the store (drivers.ingest.FrameIngest.handle) -- six frames per 1 kHz
 * tick for the reference arm, and the newest frame's share of that is latency.  This module
 * does the same work per frame in one pass without Python objects:
 *
 *   IngestKernel.handle(...)    one frame given by its fields (any python-can bus)
 *   IngestKernel.drain(...)     every frame waiting on a socket, non-blocking
 *   IngestKernel.wait_for(...)  frames as they arrive until every joint has a new one
 *   IngestKernel.set_log(...)   the frames read from the socket also packed for a recorder
 *
 * The sockets are a SocketCAN raw socket (python-can's socketcan bus: struct can_frame or
 * canfd_frame, the kernel's SO_TIMESTAMPNS stamp) or the Unix datagram link of
 * drivers.dgram_bus (its 22-byte record).  drivers.ingest.FrameIngest keeps the Python
 * implementation as the reference (it runs where this module was not built, or with
 * PROPRIO_NO_KERNELS=1); tests/test_ingest_kernel.py, tests/test_properties.py and
 * tests/test_codec_property.py check that both give the same store and counters, frame by frame.
 *
 * The decode follows drivers.dbc's plan (the one codec of every path): per signal, its raw
 * bits at any position of a frame of 0..64 bytes, Intel or Motorola, read as a two's
 * complement integer of 1..64 bits or an IEEE float32/float64, then raw * scale + offset; a
 * value that is not finite is a decode error, as in Python.  A message whose layout the plan
 * lacks (multiplexed; an integer conversion exact only in Python's integers) has no plans
 * but a Python decoder (drivers.dbc.MessageCodec.decode) that this module calls for each of
 * its frames; the rest of the frame's work stays here.  That call allocates; nothing else
 * per frame does.
 *
 * The build compiles in this file's SHA-256 (setup.py: PROPRIO_SOURCE_SHA256), exported as
 * SOURCE_SHA256: drivers/kernel.py does not use a module built from another source.
 *
 * Only the Python C API and the buffer protocol are used (no numpy headers).  The store's
 * arrays and the counters are bound at construction and held for the kernel's life; nothing
 * is allocated per frame, and nothing raises for any frame: a frame that is not used is
 * counted by its reason; a socket error, or a datagram that is no frame, is counted as a bus
 * error (-1), as in Python.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <errno.h>
#include <math.h>
#include <poll.h>
#include <sched.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <time.h>

/* the counters, in drivers.ingest.COUNTER_NAMES' order */
enum {
    C_FRAMES_RECEIVED, C_FRAMES_DECODED, C_UNKNOWN_ID, C_WRONG_LENGTH, C_DUPLICATE, C_COUNTER_JUMPS,
    C_FRAMES_LOST, C_ERROR_FRAMES, C_REMOTE_FRAMES, C_DECODE_ERRORS, C_BUS_ERRORS, C_BUS_OFF_EVENTS, N_COUNTERS
};

/* wire formats */
enum { FMT_SOCKETCAN = 0, FMT_DGRAM = 1 };

/* linux/can.h, linux/can/error.h */
#define CAN_EFF_FLAG 0x80000000U
#define CAN_RTR_FLAG 0x40000000U
#define CAN_ERR_FLAG 0x20000000U
#define CAN_EFF_MASK 0x1FFFFFFFU
#define CAN_SFF_MASK 0x000007FFU
#define CAN_MTU 16
#define CANFD_MTU 72
#define CAN_ERR_BUSOFF 0x40U
#define CAN_ERR_RESTARTED 0x100U
/* drivers.dgram_bus: "<dIBB8s" (timestamp, id, flags: bit 0 extended, bit 1 error, dlc, data) */
#define DGRAM_SIZE 22
#define DGRAM_EXTENDED 1
#define DGRAM_ERROR 2

#define MAX_SIGNALS 8
#define MAX_DATA 64

/* how a signal's raw bits are read (drivers.dbc.INT, FLOAT32, FLOAT64) */
enum { K_INT = 0, K_FLOAT32 = 1, K_FLOAT64 = 2 };

/* One signal: its raw bits are (word >> shift) & mask, word the frame read as one integer,
 * little-endian (Intel) or big-endian (big: Motorola).  A frame of at most 8 bytes is read
 * into both words once; a longer one per signal: nbytes bytes from data[first], stepping by
 * step (+1 Intel, -1 Motorola), the least significant first, shifted right by bit. */
typedef struct {
    int shift, big, first, step, nbytes, bit, kind;
    uint64_t mask, sign_bit;
    double scale, offset;
} Plan;

typedef struct {
    uint32_t frame_id;
    int is_extended, length, joint, has_pressures, has_current, has_counter, has_status, n_plans, needs_be, all_int, check_finite;
    int64_t counter_modulo;
    PyObject *decode; /* NULL: the plans decode; else the Python decoder called per frame */
    Plan plans[MAX_SIGNALS];
} Spec;

typedef struct {
    double timestamp_s;
    uint32_t id;
    int is_extended, is_error, is_remote, length, dlc; /* dlc as python-can's Message.dlc */
    unsigned char data[MAX_DATA];
} Frame;

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "the frame log's records are little-endian, written as the host's numbers"
#endif
/* the frame log's record (recording.pipe.FRAME, drivers.ingest.FRAME_RECORD): "<dIBBB" --
 * timestamp s, id, flags (1 extended, 2 error, 4 remote), dlc, data length; then the data */
#define LOG_RECORD 15

typedef struct {
    PyObject_HEAD
    Py_ssize_t n_specs, n_joints, history;
    Spec *specs;
    char *waiting; /* wait_for's scratch, one per joint */
    Py_buffer hist, p_a, p_b, cur, rx_time, counter, frames, status, counts, state;
    int bound;
    PyObject *log_buf; /* a bytearray, or NULL: every frame read from a socket is appended */
    Py_buffer log_meta; /* int64[3]: bytes used, frames, frames not logged (no room) */
} IngestKernel;

/* ------------------------------------------------------------------ buffers */

static int get_buf(PyObject *obj, Py_buffer *b, char kind, int ndim, Py_ssize_t d0, const char *what)
{
    if (PyObject_GetBuffer(obj, b, PyBUF_STRIDES | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    const char *f = b->format ? b->format : "B";
    size_t fl = strlen(f);
    char c = fl ? f[fl - 1] : 0;
    int ok_prefix = fl == 1 || (fl == 2 && (f[0] == '<' || f[0] == '=' || f[0] == '@'));
    int ok_kind = kind == 'd' ? c == 'd' : (c == 'q' || c == 'l'); /* int64: 'l' on LP64 */
    if (b->itemsize != 8 || !ok_prefix || !ok_kind) {
        PyErr_Format(PyExc_TypeError, "%s: expected %s, got format '%s'", what, kind == 'd' ? "float64" : "int64", f);
        goto fail;
    }
    if (b->ndim != ndim || b->shape[0] != d0) {
        PyErr_Format(PyExc_ValueError, "%s: expected %d dimension(s) of first length %zd", what, ndim, d0);
        goto fail;
    }
    return 0;
fail:
    PyBuffer_Release(b);
    return -1;
}

#define F1(b, i) (*(double *)((char *)(b).buf + (i) * (b).strides[0]))
#define F2(b, i, j) (*(double *)((char *)(b).buf + (i) * (b).strides[0] + (j) * (b).strides[1]))
#define I1(b, i) (*(int64_t *)((char *)(b).buf + (i) * (b).strides[0]))

/* ------------------------------------------------------------------ one frame */

static inline void count(IngestKernel *k, int which, int64_t by) { I1(k->counts, which) += by; }

static inline int64_t py_mod(int64_t a, int64_t m)
{
    int64_t r = a % m;
    return r < 0 ? r + m : r;
}

/* a signal's raw bits in a frame longer than 8 bytes (drivers.dbc.MessageCodec.decode's
 * (word >> shift) & mask, the word wider than 64 bits) */
static inline uint64_t plan_bits(const Plan *p, const unsigned char *data)
{
    const unsigned char *b = data + p->first;
    int m = p->nbytes < 8 ? p->nbytes : 8;
    uint64_t u = 0;
    for (int i = 0; i < m; i++)
        u |= (uint64_t)b[i * p->step] << (8 * i);
    u >>= p->bit;
    if (p->nbytes > 8) /* a 9th byte: bit >= 1 here, since the signal has at most 64 bits */
        u |= (uint64_t)b[8 * p->step] << (64 - p->bit);
    return u & p->mask;
}

/* the physical value of a signal whose raw bits are u */
static inline double plan_value(const Plan *p, uint64_t u)
{
    double raw;
    if (p->kind == K_FLOAT32) {
        uint32_t w = (uint32_t)u;
        float x;
        memcpy(&x, &w, sizeof x);
        raw = (double)x;
    } else if (p->kind == K_FLOAT64) {
        memcpy(&raw, &u, sizeof raw);
    } else if (p->sign_bit && (u & p->sign_bit)) {
        raw = (double)(int64_t)(u | ~p->mask); /* negative: sign-extended from the signal's width */
    } else {
        raw = (double)u;
    }
    return raw * p->scale + p->offset; /* no fused multiply-add (-ffp-contract=off): Python's two roundings */
}

/* The values of a message without plans, by its Python decoder: 0, -1 a decode error
 * (counted by the caller), -2 the decoder raised what is no Exception (KeyboardInterrupt,
 * SystemExit: left set, to propagate as the Python ingest would). */
static int decode_in_python(const Spec *s, const Frame *f, double *vals)
{
    PyObject *data = PyBytes_FromStringAndSize((const char *)f->data, f->length);
    PyObject *r = data != NULL ? PyObject_CallOneArg(s->decode, data) : NULL;
    Py_XDECREF(data);
    PyObject *seq = r != NULL ? PySequence_Fast(r, "decode") : NULL;
    Py_XDECREF(r);
    int ok = seq != NULL && PySequence_Fast_GET_SIZE(seq) == s->n_plans;
    for (int i = 0; ok && i < s->n_plans; i++) {
        vals[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        ok = !(vals[i] == -1.0 && PyErr_Occurred());
    }
    Py_XDECREF(seq);
    if (ok)
        return 0;
    if (PyErr_Occurred() && !PyErr_ExceptionMatches(PyExc_Exception))
        return -2;
    PyErr_Clear();
    return -1;
}

/* drivers.ingest.FrameIngest.handle, step for step: the joint updated, or -1 (counted: why),
 * or -2 (a Python error set: see decode_in_python) */
static int handle_frame(IngestKernel *k, const Frame *f)
{
    count(k, C_FRAMES_RECEIVED, 1);
    if (f->is_error) {
        count(k, C_ERROR_FRAMES, 1);
        if (f->id & CAN_ERR_BUSOFF) {
            I1(k->state, 0) = 1;
            count(k, C_BUS_OFF_EVENTS, 1);
        } else if (f->id & CAN_ERR_RESTARTED) {
            I1(k->state, 0) = 0;
        }
        return -1;
    }
    if (f->is_remote) {
        count(k, C_REMOTE_FRAMES, 1);
        return -1;
    }
    const Spec *s = NULL;
    for (Py_ssize_t i = 0; i < k->n_specs; i++)
        if (k->specs[i].frame_id == f->id) {
            s = &k->specs[i];
            break;
        }
    if (s == NULL || f->is_extended != s->is_extended) {
        count(k, C_UNKNOWN_ID, 1);
        return -1;
    }
    if (f->length != s->length) {
        count(k, C_WRONG_LENGTH, 1);
        return -1;
    }
    double vals[MAX_SIGNALS];
    if (s->decode != NULL) {
        int r = decode_in_python(s, f, vals);
        if (r == -2)
            return -2;
        if (r < 0) {
            count(k, C_DECODE_ERRORS, 1);
            return -1;
        }
    } else if (s->length <= 8) { /* the frame as one integer, both byte orders */
        uint64_t le = 0, be = 0;
        for (int i = s->length - 1; i >= 0; i--)
            le = (le << 8) | f->data[i];
        if (s->needs_be)
            for (int i = 0; i < s->length; i++)
                be = (be << 8) | f->data[i];
        if (s->all_int) /* the common case, without the kind's branches */
            for (int i = 0; i < s->n_plans; i++) {
                const Plan *p = &s->plans[i];
                uint64_t u = ((p->big ? be : le) >> p->shift) & p->mask;
                double raw = (p->sign_bit && (u & p->sign_bit)) ? (double)(int64_t)(u | ~p->mask) : (double)u;
                vals[i] = raw * p->scale + p->offset;
            }
        else
            for (int i = 0; i < s->n_plans; i++) {
                const Plan *p = &s->plans[i];
                vals[i] = plan_value(p, ((p->big ? be : le) >> p->shift) & p->mask); /* shift + width <= 64: checked at construction */
            }
    } else {
        for (int i = 0; i < s->n_plans; i++) /* every byte read lies in the frame: checked at construction */
            vals[i] = plan_value(&s->plans[i], plan_bits(&s->plans[i], f->data));
    }
    if (s->check_finite) /* a float signal, a conversion that may pass a double's range, or the Python decoder's */
        for (int i = 0; i < s->n_plans; i++)
            if (!isfinite(vals[i])) { /* NaN or ±inf: never stored */
                count(k, C_DECODE_ERRORS, 1);
                return -1;
            }
    Py_ssize_t j = s->joint;
    int at = 1;
    double pa = 0.0, pb = 0.0, current = 0.0;
    if (s->has_pressures) {
        pa = vals[1];
        pb = vals[2];
        at = 3;
    }
    if (s->has_current)
        current = vals[at++];
    if (s->has_counter) {
        int64_t ctr = (int64_t)vals[at++]; /* int(): toward zero */
        int64_t last = I1(k->counter, j);
        if (last >= 0) {
            int64_t gap = py_mod(ctr - last, s->counter_modulo);
            if (gap == 0) {
                count(k, C_DUPLICATE, 1);
                return -1;
            }
            if (gap != 1) {
                count(k, C_COUNTER_JUMPS, 1);
                count(k, C_FRAMES_LOST, gap - 1);
            }
        }
        I1(k->counter, j) = ctr;
    }
    if (s->has_status)
        I1(k->status, j) = (int64_t)vals[at];
    /* JointSampleStore.put_position: the first sample fills the history, then shift in */
    Py_ssize_t h = k->history;
    if (I1(k->frames, j) == 0) {
        for (Py_ssize_t i = 0; i < h; i++)
            F2(k->hist, j, i) = vals[0];
    } else {
        for (Py_ssize_t i = 0; i + 1 < h; i++)
            F2(k->hist, j, i) = F2(k->hist, j, i + 1);
        F2(k->hist, j, h - 1) = vals[0];
    }
    if (s->has_pressures) {
        F1(k->p_a, j) = pa;
        F1(k->p_b, j) = pb;
    }
    if (s->has_current)
        F1(k->cur, j) = current;
    F1(k->rx_time, j) = f->timestamp_s;
    I1(k->frames, j) += 1;
    count(k, C_FRAMES_DECODED, 1);
    I1(k->state, 0) = 0; /* data flows again: the controller has recovered */
    return (int)j;
}

/* ------------------------------------------------------------------ sockets */

static double wall_now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static int64_t monotonic_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* a datagram that is not a frame of the socket's kind (a broken peer) is a receive error, as
 * in python-can and drivers.dgram_bus: a bus error */
enum { RX_FRAME = 1, RX_NONE = 0, RX_ERROR = -1, RX_INTR = -2 };

/* One datagram, non-blocking.  The stamp is the kernel's (SO_TIMESTAMPNS, as python-can and
 * drivers.dgram_bus read it: seconds + nanoseconds * 1e-9); a SocketCAN frame without one
 * (not asked for) gets the wall clock at its read, a datagram record its sender's time. */
static int recv_frame(int fd, int fmt, Frame *f)
{
    unsigned char buf[CANFD_MTU];
    union {
        char c[CMSG_SPACE(sizeof(struct timespec)) + 64];
        struct cmsghdr align;
    } ctl;
    struct iovec iov = {buf, sizeof buf};
    struct msghdr mh;
    memset(&mh, 0, sizeof mh);
    mh.msg_iov = &iov;
    mh.msg_iovlen = 1;
    mh.msg_control = ctl.c;
    mh.msg_controllen = sizeof ctl.c;
    ssize_t n = recvmsg(fd, &mh, MSG_DONTWAIT);
    if (n < 0) {
        if (errno == EAGAIN || errno == EWOULDBLOCK)
            return RX_NONE;
        return errno == EINTR ? RX_INTR : RX_ERROR;
    }
    int stamped = 0;
    double stamp_s = 0.0;
    for (struct cmsghdr *c = CMSG_FIRSTHDR(&mh); c != NULL; c = CMSG_NXTHDR(&mh, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS && c->cmsg_len >= CMSG_LEN(sizeof(struct timespec))) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(c), sizeof ts);
            if (ts.tv_nsec < 0 || ts.tv_nsec >= 1000000000L)
                return RX_ERROR; /* python-can raises CanOperationError for it: a bus error */
            stamp_s = (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
            stamped = 1;
        }
    }
    if (fmt == FMT_SOCKETCAN) {
        if (n != CAN_MTU && n != CANFD_MTU)
            return RX_ERROR;
        uint32_t can_id;
        memcpy(&can_id, buf, 4);
        int len = buf[4];
        int room = (int)n - 8;
        f->length = len < room ? len : room;
        f->is_extended = (can_id & CAN_EFF_FLAG) != 0;
        f->is_remote = (can_id & CAN_RTR_FLAG) != 0;
        f->is_error = (can_id & CAN_ERR_FLAG) != 0;
        f->id = can_id & (f->is_extended ? CAN_EFF_MASK : CAN_SFF_MASK);
        f->dlc = (n == CAN_MTU && len == 8 && buf[7] > 8 && buf[7] <= 15) ? buf[7] : len; /* len8_dlc */
        memcpy(f->data, buf + 8, (size_t)f->length);
        f->timestamp_s = stamped ? stamp_s : wall_now_s();
    } else {
        if (n != DGRAM_SIZE)
            return RX_ERROR;
        double sent_s;
        uint32_t id;
        memcpy(&sent_s, buf, 8);
        memcpy(&id, buf + 8, 4);
        int flags = buf[12], dlc = buf[13];
        f->id = id;
        f->is_extended = (flags & DGRAM_EXTENDED) != 0;
        f->is_error = (flags & DGRAM_ERROR) != 0;
        f->is_remote = 0;
        f->length = dlc < 8 ? dlc : 8;
        f->dlc = dlc;
        memcpy(f->data, buf + 14, (size_t)f->length);
        f->timestamp_s = stamped ? stamp_s : sent_s;
    }
    return RX_FRAME;
}

/* Append one frame to the log (a recorder's raw frames); grows the bytearray when full, or
 * counts the frame as not logged if it cannot (a view of it is held). */
static void log_frame(IngestKernel *k, const Frame *f)
{
    if (k->log_buf == NULL)
        return;
    int64_t used = I1(k->log_meta, 0);
    Py_ssize_t need = LOG_RECORD + f->length;
    Py_ssize_t cap = PyByteArray_GET_SIZE(k->log_buf);
    if (used + need > cap) {
        Py_ssize_t grown = 2 * cap > used + need ? 2 * cap : (Py_ssize_t)used + need + 4096;
        if (PyByteArray_Resize(k->log_buf, grown) < 0) {
            PyErr_Clear();
            I1(k->log_meta, 2) += 1;
            return;
        }
    }
    unsigned char *p = (unsigned char *)PyByteArray_AS_STRING(k->log_buf) + used;
    memcpy(p, &f->timestamp_s, 8);
    memcpy(p + 8, &f->id, 4);
    p[12] = (unsigned char)((f->is_extended ? 1 : 0) | (f->is_error ? 2 : 0) | (f->is_remote ? 4 : 0));
    p[13] = (unsigned char)f->dlc;
    p[14] = (unsigned char)f->length;
    memcpy(p + LOG_RECORD, f->data, (size_t)f->length);
    I1(k->log_meta, 0) = used + need;
    I1(k->log_meta, 1) += 1;
}

/* ------------------------------------------------------------------ the type */

static void ik_release_log(IngestKernel *k)
{
    if (k->log_buf != NULL) {
        PyBuffer_Release(&k->log_meta);
        Py_CLEAR(k->log_buf);
    }
}

static void ik_release(IngestKernel *k)
{
    ik_release_log(k);
    if (k->bound) {
        Py_buffer *bs[] = {&k->hist, &k->p_a, &k->p_b, &k->cur, &k->rx_time, &k->counter, &k->frames, &k->status, &k->counts, &k->state};
        for (size_t i = 0; i < sizeof bs / sizeof bs[0]; i++)
            PyBuffer_Release(bs[i]);
        k->bound = 0;
    }
}

static void free_specs(IngestKernel *k)
{
    if (k->specs != NULL)
        for (Py_ssize_t i = 0; i < k->n_specs; i++)
            Py_CLEAR(k->specs[i].decode);
    PyMem_Free(k->specs);
    k->specs = NULL;
    k->n_specs = 0;
}

static void ik_dealloc(IngestKernel *self)
{
    ik_release(self);
    free_specs(self);
    PyMem_Free(self->waiting);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int parse_long(PyObject *seq, Py_ssize_t i, long long *out)
{
    PyObject *o = PySequence_Fast_GET_ITEM(seq, i);
    *out = PyLong_AsLongLong(o);
    return (*out == -1 && PyErr_Occurred()) ? -1 : 0;
}

/* one plan: (shift, mask, sign_bit, scale, offset, big_endian[, kind]) -- drivers.dbc.SignalPlan's
 * fields, the shift and mask over the frame of `length` bytes read as one integer */
static int parse_plan(PyObject *obj, Plan *q, const Spec *s)
{
    PyObject *p = PySequence_Fast(obj, "plan");
    if (p == NULL)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(p);
    int rc = -1;
    long long shift = 0, big = 0, kind = K_INT;
    if (n != 6 && n != 7) {
        PyErr_SetString(PyExc_ValueError, "plan: expected 6 or 7 fields");
        goto done;
    }
    if (parse_long(p, 0, &shift) < 0 || parse_long(p, 5, &big) < 0 || (n == 7 && parse_long(p, 6, &kind) < 0))
        goto done;
    q->mask = PyLong_AsUnsignedLongLong(PySequence_Fast_GET_ITEM(p, 1));
    q->sign_bit = PyErr_Occurred() ? 0 : PyLong_AsUnsignedLongLong(PySequence_Fast_GET_ITEM(p, 2));
    q->scale = PyErr_Occurred() ? 0 : PyFloat_AsDouble(PySequence_Fast_GET_ITEM(p, 3));
    q->offset = PyErr_Occurred() ? 0 : PyFloat_AsDouble(PySequence_Fast_GET_ITEM(p, 4));
    if (PyErr_Occurred())
        goto done;
    int width = 0;
    while (width < 64 && (q->mask >> width) & 1)
        width++;
    if (width == 0 || (width < 64 && (q->mask >> width) != 0)) {
        PyErr_Format(PyExc_ValueError, "spec for id 0x%x: mask 0x%llx is not 1..64 low bits", s->frame_id, (unsigned long long)q->mask);
        goto done;
    }
    if (shift < 0 || shift + width > 8LL * s->length) {
        PyErr_Format(PyExc_ValueError, "spec for id 0x%x: a %d-bit signal at shift %lld is outside the %d-byte frame", s->frame_id, width, shift, s->length);
        goto done;
    }
    if (kind != K_INT && kind != K_FLOAT32 && kind != K_FLOAT64) {
        PyErr_Format(PyExc_ValueError, "spec for id 0x%x: unknown signal kind %lld", s->frame_id, kind);
        goto done;
    }
    if ((kind == K_FLOAT32 && width != 32) || (kind == K_FLOAT64 && width != 64) || (kind != K_INT && q->sign_bit)) {
        PyErr_Format(PyExc_ValueError, "spec for id 0x%x: a float signal is an unsigned 32 or 64 bits", s->frame_id);
        goto done;
    }
    if (q->sign_bit != 0 && q->sign_bit != (1ULL << (width - 1))) {
        PyErr_Format(PyExc_ValueError, "spec for id 0x%x: sign bit 0x%llx is not the signal's top bit", s->frame_id, (unsigned long long)q->sign_bit);
        goto done;
    }
    int b0 = (int)(shift >> 3);
    q->bit = (int)(shift & 7);
    q->nbytes = (q->bit + width + 7) / 8;
    q->step = big ? -1 : 1;
    q->first = big ? s->length - 1 - b0 : b0;
    q->shift = (int)shift;
    q->big = big != 0;
    q->kind = (int)kind;
    rc = 0;
done:
    Py_DECREF(p);
    return rc;
}

/* one spec: (frame_id, is_extended, length, joint, has_pressures, has_current, has_counter,
 * has_status, counter_modulo, plans[, decode]): plans, one per signal (parse_plan); or decode,
 * a Python callable (bytes -> the signals' values, raising for a frame it cannot decode), and
 * no plans */
static int parse_spec(PyObject *obj, Spec *s, Py_ssize_t n_joints)
{
    PyObject *t = PySequence_Fast(obj, "spec");
    if (t == NULL)
        return -1;
    int rc = -1;
    long long v[9];
    Py_ssize_t nf = PySequence_Fast_GET_SIZE(t);
    if (nf != 10 && nf != 11) {
        PyErr_SetString(PyExc_ValueError, "spec: expected 10 or 11 fields");
        goto done;
    }
    for (int i = 0; i < 9; i++)
        if (parse_long(t, i, &v[i]) < 0)
            goto done;
    s->frame_id = (uint32_t)v[0];
    s->is_extended = v[1] != 0;
    s->length = (int)v[2];
    s->joint = (int)v[3];
    s->has_pressures = v[4] != 0;
    s->has_current = v[5] != 0;
    s->has_counter = v[6] != 0;
    s->has_status = v[7] != 0;
    s->counter_modulo = v[8];
    if (v[2] < 0 || v[2] > MAX_DATA || v[3] < 0 || v[3] >= n_joints || s->counter_modulo < 1) {
        PyErr_Format(PyExc_ValueError, "spec for id 0x%x: length 0..%d, joint in range and counter modulo >= 1 needed", s->frame_id, MAX_DATA);
        goto done;
    }
    PyObject *decode = nf == 11 ? PySequence_Fast_GET_ITEM(t, 10) : Py_None;
    if (decode != Py_None && !PyCallable_Check(decode)) {
        PyErr_Format(PyExc_TypeError, "spec for id 0x%x: decode must be callable or None", s->frame_id);
        goto done;
    }
    PyObject *plans = PySequence_Fast(PySequence_Fast_GET_ITEM(t, 9), "plans");
    if (plans == NULL)
        goto done;
    Py_ssize_t np_ = PySequence_Fast_GET_SIZE(plans);
    int needed = 1 + (s->has_pressures ? 2 : 0) + s->has_current + s->has_counter + s->has_status;
    if (np_ > MAX_SIGNALS || (decode == Py_None ? np_ != needed : np_ != 0)) {
        PyErr_Format(PyExc_ValueError, "spec for id 0x%x: %zd signal plans, %d expected", s->frame_id, np_, decode == Py_None ? needed : 0);
        Py_DECREF(plans);
        goto done;
    }
    s->n_plans = needed;
    s->needs_be = 0;
    s->all_int = 1;
    s->check_finite = decode != Py_None;
    for (Py_ssize_t i = 0; i < np_; i++) {
        if (parse_plan(PySequence_Fast_GET_ITEM(plans, i), &s->plans[i], s) < 0) {
            Py_DECREF(plans);
            goto done;
        }
        s->needs_be |= s->plans[i].big;
        const Plan *q = &s->plans[i];
        s->all_int &= q->kind == K_INT;
        double top = q->sign_bit ? (double)q->sign_bit : (double)q->mask; /* the largest |raw| */
        s->check_finite |= q->kind != K_INT || !(top * fabs(q->scale) + fabs(q->offset) < 1e308); /* drivers.dbc's value_bound */
    }
    Py_DECREF(plans);
    if (decode != Py_None) {
        Py_INCREF(decode);
        s->decode = decode;
    }
    rc = 0;
done:
    Py_DECREF(t);
    return rc;
}

/* IngestKernel(specs, position_history, p_a_pa, p_b_pa, current_a, rx_time_s, counter, frames,
 * status_bits, counts, state) -- the store's arrays (float64, int64), the counters (int64,
 * N_COUNTERS) and state[0] (bus off) are bound here and written by every call. */
static int ik_init(IngestKernel *self, PyObject *args, PyObject *kw)
{
    PyObject *specs, *hist, *pa, *pb, *cur, *rx, *ctr, *frames, *status, *counts, *state;
    if (self->bound) {
        PyErr_SetString(PyExc_TypeError, "already initialized");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOO", &specs, &hist, &pa, &pb, &cur, &rx, &ctr, &frames, &status, &counts, &state))
        return -1;
    if (PyObject_GetBuffer(hist, &self->hist, PyBUF_STRIDES | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    if (self->hist.ndim != 2 || self->hist.itemsize != 8 || self->hist.shape[1] < 1) {
        PyBuffer_Release(&self->hist);
        PyErr_SetString(PyExc_ValueError, "position_history: a float64 (joints x history) array expected");
        return -1;
    }
    Py_ssize_t n = self->hist.shape[0];
    self->n_joints = n;
    self->history = self->hist.shape[1];
    PyBuffer_Release(&self->hist);
    if (get_buf(hist, &self->hist, 'd', 2, n, "position_history") < 0)
        return -1;
    struct {
        PyObject *o;
        Py_buffer *b;
        char kind;
        Py_ssize_t len;
        const char *what;
    } arrays[] = {
        {pa, &self->p_a, 'd', n, "p_a_pa"}, {pb, &self->p_b, 'd', n, "p_b_pa"}, {cur, &self->cur, 'd', n, "current_a"},
        {rx, &self->rx_time, 'd', n, "rx_time_s"}, {ctr, &self->counter, 'q', n, "counter"}, {frames, &self->frames, 'q', n, "frames"},
        {status, &self->status, 'q', n, "status_bits"}, {counts, &self->counts, 'q', N_COUNTERS, "counts"}, {state, &self->state, 'q', 1, "state"},
    };
    size_t got = 0;
    for (; got < sizeof arrays / sizeof arrays[0]; got++)
        if (get_buf(arrays[got].o, arrays[got].b, arrays[got].kind, 1, arrays[got].len, arrays[got].what) < 0)
            break;
    if (got < sizeof arrays / sizeof arrays[0]) {
        PyBuffer_Release(&self->hist);
        for (size_t i = 0; i < got; i++)
            PyBuffer_Release(arrays[i].b);
        return -1;
    }
    self->bound = 1;
    PyObject *sf = PySequence_Fast(specs, "specs");
    if (sf == NULL)
        goto fail;
    free_specs(self); /* a failed __init__ before: start over */
    PyMem_Free(self->waiting);
    self->n_specs = PySequence_Fast_GET_SIZE(sf);
    self->specs = PyMem_Calloc((size_t)(self->n_specs > 0 ? self->n_specs : 1), sizeof(Spec));
    self->waiting = PyMem_Calloc((size_t)(n > 0 ? n : 1), 1);
    if (self->specs == NULL || self->waiting == NULL) {
        Py_DECREF(sf);
        PyErr_NoMemory();
        goto fail;
    }
    for (Py_ssize_t i = 0; i < self->n_specs; i++)
        if (parse_spec(PySequence_Fast_GET_ITEM(sf, i), &self->specs[i], n) < 0) {
            Py_DECREF(sf);
            goto fail;
        }
    Py_DECREF(sf);
    return 0;
fail:
    ik_release(self);
    free_specs(self);
    return -1;
}

static int not_bound(IngestKernel *k)
{
    if (k->bound)
        return 0;
    PyErr_SetString(PyExc_TypeError, "IngestKernel not initialized");
    return 1;
}

/* handle(timestamp_s, arbitration_id, is_extended, is_error, is_remote, data) -> joint or -1 */
static PyObject *ik_handle(IngestKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (not_bound(self))
        return NULL;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "handle(timestamp_s, arbitration_id, is_extended, is_error, is_remote, data)");
        return NULL;
    }
    Frame f;
    f.timestamp_s = PyFloat_AsDouble(args[0]);
    if (f.timestamp_s == -1.0 && PyErr_Occurred())
        return NULL;
    unsigned long long id = PyLong_AsUnsignedLongLongMask(args[1]);
    if (id == (unsigned long long)-1 && PyErr_Occurred())
        return NULL;
    f.id = (uint32_t)id;
    int ext = PyObject_IsTrue(args[2]), err = PyObject_IsTrue(args[3]), rtr = PyObject_IsTrue(args[4]);
    if (ext < 0 || err < 0 || rtr < 0)
        return NULL;
    f.is_extended = ext;
    f.is_error = err;
    f.is_remote = rtr;
    if ((unsigned long long)f.id != id) /* an id wider than 32 bits matches no spec */
        f.id = 0xFFFFFFFFU;
    Py_buffer d;
    if (PyObject_GetBuffer(args[5], &d, PyBUF_SIMPLE) < 0)
        return NULL;
    f.length = d.len > MAX_DATA ? MAX_DATA + 1 : (int)d.len; /* longer than any spec: wrong length */
    f.dlc = f.length;
    memcpy(f.data, d.buf, (size_t)(d.len < MAX_DATA ? d.len : MAX_DATA));
    PyBuffer_Release(&d);
    int j = handle_frame(self, &f);
    return j == -2 ? NULL : PyLong_FromLong(j);
}

/* a socket call's leading arguments (fd, fmt) after its count; -1 with the error set */
static int socket_args(IngestKernel *self, PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want, const char *usage, int *fd, int *fmt)
{
    if (not_bound(self))
        return -1;
    if (nargs != want) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    *fd = PyLong_AsLong(args[0]);
    if (*fd == -1 && PyErr_Occurred())
        return -1;
    *fmt = PyLong_AsLong(args[1]);
    if (*fmt == -1 && PyErr_Occurred())
        return -1;
    if (*fmt != FMT_SOCKETCAN && *fmt != FMT_DGRAM) {
        PyErr_Format(PyExc_ValueError, "unknown frame format %d", *fmt);
        return -1;
    }
    return 0;
}

/* The next frame from the socket, logged: RX_FRAME, RX_NONE, RX_ERROR (a bus error, counted),
 * or RX_INTR when a signal handler raised (the Python error is set). */
static int next_frame(IngestKernel *self, int fd, int fmt, Frame *f)
{
    for (;;) {
        int r = recv_frame(fd, fmt, f);
        if (r == RX_INTR) {
            if (PyErr_CheckSignals() < 0)
                return RX_INTR;
            continue;
        }
        if (r == RX_ERROR)
            count(self, C_BUS_ERRORS, 1);
        else if (r == RX_FRAME)
            log_frame(self, f);
        return r;
    }
}

/* drain(fd, fmt, max_frames) -> frames read, or -1 (a bus error, counted) */
static PyObject *ik_drain(IngestKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    int fd, fmt;
    if (socket_args(self, args, nargs, 3, "drain(fd, fmt, max_frames)", &fd, &fmt) < 0)
        return NULL;
    long max_frames = PyLong_AsLong(args[2]);
    if (max_frames == -1 && PyErr_Occurred())
        return NULL;
    long n = 0;
    Frame f;
    while (n < max_frames) {
        int r = next_frame(self, fd, fmt, &f);
        if (r == RX_NONE)
            break;
        if (r == RX_INTR)
            return NULL;
        if (r == RX_ERROR)
            return PyLong_FromLong(-1);
        if (handle_frame(self, &f) == -2)
            return NULL;
        n++;
    }
    return PyLong_FromLong(n);
}

/* wait_for(fd, fmt, until_ns, frames_before, busy, max_frames) -> 1 every joint has a frame
 * newer than frames_before, 0 until_ns (time.monotonic_ns) came or max_frames were read,
 * -1 a bus error (counted).  Asleep (busy false) in ppoll, the GIL released; busy: polls,
 * sched_yield between polls with the GIL released (another thread may take it). */
static PyObject *ik_wait_for(IngestKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    int fd, fmt;
    if (socket_args(self, args, nargs, 6, "wait_for(fd, fmt, until_ns, frames_before, busy, max_frames)", &fd, &fmt) < 0)
        return NULL;
    long long until_ns = PyLong_AsLongLong(args[2]);
    if (until_ns == -1 && PyErr_Occurred())
        return NULL;
    Py_buffer before;
    if (get_buf(args[3], &before, 'q', 1, self->n_joints, "frames_before") < 0)
        return NULL;
    int missing = 0;
    for (Py_ssize_t j = 0; j < self->n_joints; j++) {
        self->waiting[j] = I1(self->frames, j) <= I1(before, j);
        missing += self->waiting[j];
    }
    PyBuffer_Release(&before);
    int busy = PyObject_IsTrue(args[4]);
    long max_frames = PyLong_AsLong(args[5]);
    if (busy < 0 || (max_frames == -1 && PyErr_Occurred()))
        return NULL;
    long n = 0;
    Frame f;
    while (n < max_frames) {
        if (missing == 0)
            return PyLong_FromLong(1);
        int64_t left_ns = until_ns - monotonic_ns();
        if (left_ns <= 0)
            return PyLong_FromLong(0);
        int r = next_frame(self, fd, fmt, &f);
        if (r == RX_NONE) {
            if (busy) {
                Py_BEGIN_ALLOW_THREADS
                sched_yield();
                Py_END_ALLOW_THREADS
                continue;
            }
            struct pollfd pfd = {fd, POLLIN, 0};
            struct timespec to = {(time_t)(left_ns / 1000000000LL), (long)(left_ns % 1000000000LL)};
            int pr;
            Py_BEGIN_ALLOW_THREADS
            pr = ppoll(&pfd, 1, &to, NULL);
            Py_END_ALLOW_THREADS
            if (pr == 0)
                return PyLong_FromLong(0);
            if (pr < 0 && errno == EINTR) {
                if (PyErr_CheckSignals() < 0)
                    return NULL;
                continue;
            }
            if (pr < 0 || (pfd.revents & POLLNVAL)) {
                count(self, C_BUS_ERRORS, 1);
                return PyLong_FromLong(-1);
            }
            continue; /* readable (or an error the next receive reports) */
        }
        if (r == RX_INTR)
            return NULL;
        if (r == RX_ERROR)
            return PyLong_FromLong(-1);
        int j = handle_frame(self, &f);
        if (j == -2)
            return NULL;
        if (j >= 0 && self->waiting[j]) {
            self->waiting[j] = 0;
            missing--;
        }
        n++;
    }
    return PyLong_FromLong(0);
}

/* set_log(bytearray, meta int64[3]) or set_log(None): log every frame read from a socket */
static PyObject *ik_set_log(IngestKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (not_bound(self))
        return NULL;
    if (nargs == 1 && args[0] == Py_None) {
        ik_release_log(self);
        Py_RETURN_NONE;
    }
    if (nargs != 2 || !PyByteArray_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "set_log(bytearray, meta) or set_log(None)");
        return NULL;
    }
    Py_buffer meta;
    if (get_buf(args[1], &meta, 'q', 1, 3, "log meta") < 0)
        return NULL;
    ik_release_log(self);
    self->log_meta = meta;
    Py_INCREF(args[0]);
    self->log_buf = args[0];
    Py_RETURN_NONE;
}

static PyMethodDef ik_methods[] = {
    {"set_log", (PyCFunction)(void (*)(void))ik_set_log, METH_FASTCALL, "Log every frame read from a socket into a bytearray (None: stop)."},
    {"handle", (PyCFunction)(void (*)(void))ik_handle, METH_FASTCALL, "Decode one frame (its fields) into the store; the joint, or -1."},
    {"drain", (PyCFunction)(void (*)(void))ik_drain, METH_FASTCALL, "Every frame waiting on the socket; how many, or -1."},
    {"wait_for", (PyCFunction)(void (*)(void))ik_wait_for, METH_FASTCALL, "Frames as they come until every joint has a new one (1), the deadline (0), or a bus error (-1)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject IngestKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "drivers._ingest.IngestKernel",
    .tp_basicsize = sizeof(IngestKernel),
    .tp_dealloc = (destructor)ik_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The ingest's per-frame work (see drivers.ingest.FrameIngest).",
    .tp_methods = ik_methods,
    .tp_init = (initproc)ik_init,
    .tp_new = PyType_GenericNew,
};

static struct PyModuleDef ingest_module = {
    PyModuleDef_HEAD_INIT, "drivers._ingest", "The ingest's per-frame work in C (see drivers.ingest).", -1, NULL,
};

PyMODINIT_FUNC PyInit__ingest(void)
{
    if (PyType_Ready(&IngestKernelType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&ingest_module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&IngestKernelType);
    if (PyModule_AddObject(m, "IngestKernel", (PyObject *)&IngestKernelType) < 0 || PyModule_AddIntConstant(m, "FMT_SOCKETCAN", FMT_SOCKETCAN) < 0 ||
        PyModule_AddIntConstant(m, "FMT_DGRAM", FMT_DGRAM) < 0 || PyModule_AddIntConstant(m, "N_COUNTERS", N_COUNTERS) < 0) {
        Py_DECREF(&IngestKernelType);
        Py_DECREF(m);
        return NULL;
    }
#ifdef PROPRIO_SOURCE_SHA256 /* the digest of this file at build time (setup.py), checked by drivers/kernel.py */
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", PROPRIO_SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
#endif
    return m;
}
