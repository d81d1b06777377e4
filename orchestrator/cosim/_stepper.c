/* The master's stepping loop between two recording points, in C (optional).
 *
 * orchestrator/cosim/stepper.py compiles this file on first use (plain C, no Python
 * headers) and orchestrator/cosim/master.py calls sr_advance once per chunk of steps
 * instead of making six ctypes calls per step from Python. It makes exactly the FMI
 * calls of Master._loop, in the same order, with the same arguments (the times are
 * computed as the Python loop computes them: start + (double)m * h, no fused
 * multiply-add), so the results are identical; see docs/design.md, section 13.
 *
 * With a recorder (sr_record), it also records the samples that fall inside the chunk
 * as the Python loop does: the recorded-only outputs are read, the row is copied into the
 * recording buffer, and a row with a non-finite value or a value past its bound ends the
 * chunk (Python then names the failure). Left to Python at the chunk boundaries: the
 * progress callback, the wall-time limit, the messages of a failure. A SIGINT is seen
 * between steps through *stop (the C int that holds the master's count of SIGINTs).
 */
#include <math.h>
#include <stddef.h>
#include <stdbool.h>

typedef int (*fmi2_set_real_t)(void *, const unsigned *, size_t, const double *);
typedef int (*fmi2_get_real_t)(void *, const unsigned *, size_t, double *);
typedef int (*fmi2_do_step_t)(void *, double, double, int);
typedef int (*fmi3_set_f64_t)(void *, const unsigned *, size_t, const double *, size_t);
typedef int (*fmi3_get_f64_t)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*fmi3_do_step_t)(void *, double, double, bool, bool *, bool *, bool *, double *);

/* keep in step with stepper.SlaveC */
typedef struct {
    int version;              /* 2: FMI 2.0, 3: FMI 3.0 */
    int multiple;             /* step multiple of the base step */
    int refresh_pull;         /* read the connected outputs after each feed (GS, feedthrough) */
    int pull_after_step;      /* read them after each step */
    void *instance;
    void *set_real, *get_real, *do_step;
    const unsigned *in_vr;
    size_t n_in;
    double *in_buf;
    const unsigned *out_vr;
    size_t n_conn;
    double *out_buf;
    double *const *feed;      /* n_in pointers: the source output of each input */
    int warning;              /* the version's Warning status (higher fails) */
    const unsigned *ex_vr;    /* the outputs that are only recorded */
    size_t n_ex;
    double *ex_buf;
    const volatile int *logged; /* the slave's count of messages logged as Error or Fatal:
                                   non-zero after a call makes that call a failure, whatever
                                   it returned (Slave.check_log) */
} sr_slave;

/* A call of s failed: its status is above Warning, or it logged an error. */
#define FAILED(s, status) ((status) > (s)->warning || *(s)->logged)

/* keep in step with stepper.RecordC */
typedef struct {
    long every;               /* a sample after the feeds of each step m with m % every == 0 */
    long n_rows;              /* rows of the buffer */
    long k;                   /* rows written so far (in and out) */
    int n_cols;
    double *const *cols;      /* the value of each column */
    double *rows;             /* the recording buffer, row-major */
    int n_extra;              /* slaves whose recorded-only outputs are read at a sample, */
    const int *extra;         /* in the Python loop's order (indices into the slaves) */
    int n_bounds;
    const int *bound_col;     /* a sample fails when |value| > limit */
    const double *bound_lim;
} sr_record;

/* keep in step with stepper.FailC */
typedef struct {
    int code;                 /* one of the SR_* below */
    int slave;                /* index into the slaves */
    int status;               /* the FMI status returned */
    double t;                 /* the time the Python loop names in its message */
} sr_fail;

enum { SR_OK = 0, SR_SET = 1, SR_GET = 2, SR_STEP = 3, SR_TERMINATE = 4, SR_STOP = 5,
       SR_ROW = 6, SR_FULL = 7 };

static int set_inputs(sr_slave *s)
{
    if (s->version == 2)
        return ((fmi2_set_real_t)s->set_real)(s->instance, s->in_vr, s->n_in, s->in_buf);
    return ((fmi3_set_f64_t)s->set_real)(s->instance, s->in_vr, s->n_in, s->in_buf, s->n_in);
}

static int get_outputs(sr_slave *s)
{
    if (s->version == 2)
        return ((fmi2_get_real_t)s->get_real)(s->instance, s->out_vr, s->n_conn, s->out_buf);
    return ((fmi3_get_f64_t)s->get_real)(s->instance, s->out_vr, s->n_conn, s->out_buf,
                                         s->n_conn);
}

static int get_extra(sr_slave *s)
{
    if (s->version == 2)
        return ((fmi2_get_real_t)s->get_real)(s->instance, s->ex_vr, s->n_ex, s->ex_buf);
    return ((fmi3_get_f64_t)s->get_real)(s->instance, s->ex_vr, s->n_ex, s->ex_buf, s->n_ex);
}

static int fail(sr_fail *f, int code, int slave, int status, double t)
{
    f->code = code;
    f->slave = slave;
    f->status = status;
    f->t = t;
    return code;
}

/* A sample at time t, as Master._loop takes it: SR_OK, or why the run stops. */
static int sample(sr_slave *slaves, sr_record *r, double t, sr_fail *f)
{
    for (int e = 0; e < r->n_extra; e++) {
        sr_slave *s = &slaves[r->extra[e]];
        int status = get_extra(s);
        if (FAILED(s, status))
            return fail(f, SR_GET, r->extra[e], status, t);
    }
    if (r->k >= r->n_rows)
        return fail(f, SR_FULL, -1, 0, t);
    double *row = r->rows + (size_t)r->k * (size_t)r->n_cols;
    int bad = 0;
    for (int c = 0; c < r->n_cols; c++) {
        row[c] = *r->cols[c];
        bad |= !isfinite(row[c]);
    }
    r->k++;
    for (int b = 0; b < r->n_bounds; b++)
        bad |= fabs(row[r->bound_col[b]]) > r->bound_lim[b];
    return bad ? fail(f, SR_ROW, -1, 0, t) : SR_OK;
}

/* Steps n .. n_stop-1 of the base step h, each followed by the feeds of the next step
 * (Master._loop's order: step the due FMUs, read their outputs, then feed the FMUs due at
 * the next step) and, with a recorder r (else NULL), the sample due after them. Before
 * each step after the first, *stop != 0 ends the chunk (SR_STOP). Returns SR_OK, or the
 * code of the first failure with its details in *f. */
int sr_advance(sr_slave *slaves, int n_slaves, double start, double h, long n, long n_stop,
               const volatile int *stop, sr_record *r, sr_fail *f)
{
    for (long m = n; m < n_stop; m++) {
        double t = start + (double)m * h;
        if (m > n && *stop)
            return fail(f, SR_STOP, -1, 0, t);
        for (int i = 0; i < n_slaves; i++) {
            sr_slave *s = &slaves[i];
            if (m % s->multiple)
                continue;
            double step = (double)s->multiple * h;
            int status;
            if (s->version == 2) {
                status = ((fmi2_do_step_t)s->do_step)(s->instance, t, step, 1);
            } else {
                bool event = false, terminate = false, early = false;
                double last = 0.0;
                status = ((fmi3_do_step_t)s->do_step)(s->instance, t, step, true, &event,
                                                      &terminate, &early, &last);
                if (terminate && !FAILED(s, status))
                    return fail(f, SR_TERMINATE, i, status, t);
            }
            if (FAILED(s, status))
                return fail(f, SR_STEP, i, status, t);
        }
        for (int i = 0; i < n_slaves; i++) {
            sr_slave *s = &slaves[i];
            if (m % s->multiple || !s->pull_after_step || !s->n_conn)
                continue;
            int status = get_outputs(s);
            if (FAILED(s, status))
                return fail(f, SR_GET, i, status, t + (double)s->multiple * h);
        }
        long m1 = m + 1;
        double t1 = start + (double)m1 * h;
        for (int i = 0; i < n_slaves; i++) {
            sr_slave *s = &slaves[i];
            if (m1 % s->multiple || !s->n_in)
                continue;
            for (size_t k = 0; k < s->n_in; k++)
                s->in_buf[k] = *s->feed[k];
            int status = set_inputs(s);
            if (FAILED(s, status))
                return fail(f, SR_SET, i, status, t1);
            if (s->refresh_pull && s->n_conn) {
                status = get_outputs(s);
                if (FAILED(s, status))
                    return fail(f, SR_GET, i, status, t1);
            }
        }
        if (r != NULL && m1 % r->every == 0) {
            int code = sample(slaves, r, t1, f);
            if (code != SR_OK)
                return code;
        }
    }
    return SR_OK;
}
