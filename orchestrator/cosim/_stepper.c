/* The master's stepping loop between two recording points, in C (optional).
 *
 * orchestrator/cosim/stepper.py compiles this file on first use (plain C, no Python
 * headers) and orchestrator/cosim/master.py calls sr_advance once per chunk of steps
 * instead of making six ctypes calls per step from Python. It makes exactly the FMI
 * calls of Master._loop, in the same order, with the same arguments (the times are
 * computed as the Python loop computes them: start + (double)m * h, no fused
 * multiply-add), so the results are identical; see docs/design.md, section 13.
 *
 * What it does not do is left to Python at the chunk boundaries: recording, bounds,
 * progress, the wall-time limit, the messages of a failure. A SIGINT is seen between
 * steps through *stop (the master's interrupt flag mirrors its count there).
 */
#include <stddef.h>
#include <stdbool.h>

typedef int (*fmi2_set_real_t)(void *, const unsigned *, size_t, const double *);
typedef int (*fmi2_get_real_t)(void *, const unsigned *, size_t, double *);
typedef int (*fmi2_do_step_t)(void *, double, double, int);
typedef int (*fmi3_set_f64_t)(void *, const unsigned *, size_t, const double *, size_t);
typedef int (*fmi3_get_f64_t)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*fmi3_do_step_t)(void *, double, double, bool, bool *, bool *, bool *, double *);

/* keep in step with stepper.SLAVE_FIELDS */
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
    int warning, fatal;       /* the version's Warning status (higher fails) */
} sr_slave;

/* keep in step with stepper.FAIL_FIELDS */
typedef struct {
    int code;                 /* one of the SR_* below */
    int slave;                /* index into the slaves */
    int status;               /* the FMI status returned */
    long step;                /* base step at which it happened */
    double t;                 /* the time the Python loop names in its message */
} sr_fail;

enum { SR_OK = 0, SR_SET = 1, SR_GET = 2, SR_STEP = 3, SR_TERMINATE = 4, SR_STOP = 5 };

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

static int fail(sr_fail *f, int code, int slave, int status, long step, double t)
{
    f->code = code;
    f->slave = slave;
    f->status = status;
    f->step = step;
    f->t = t;
    return code;
}

/* Steps n .. n_stop-1 of the base step h, each followed by the feeds of the next step
 * (Master._loop's order: step the due FMUs, read their outputs, then feed the FMUs due at
 * the next step). Before each step after the first, *stop != 0 ends the chunk (SR_STOP).
 * Returns SR_OK, or the code of the first failure with its details in *f. */
int sr_advance(sr_slave *slaves, int n_slaves, double start, double h, long n, long n_stop,
               const volatile int *stop, sr_fail *f)
{
    for (long m = n; m < n_stop; m++) {
        double t = start + (double)m * h;
        if (m > n && *stop)
            return fail(f, SR_STOP, -1, 0, m, t);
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
                if (terminate && status <= s->warning)
                    return fail(f, SR_TERMINATE, i, status, m, t);
            }
            if (status > s->warning)
                return fail(f, SR_STEP, i, status, m, t);
        }
        for (int i = 0; i < n_slaves; i++) {
            sr_slave *s = &slaves[i];
            if (m % s->multiple || !s->pull_after_step || !s->n_conn)
                continue;
            int status = get_outputs(s);
            if (status > s->warning)
                return fail(f, SR_GET, i, status, m, t + (double)s->multiple * h);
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
            if (status > s->warning)
                return fail(f, SR_SET, i, status, m1, t1);
            if (s->refresh_pull && s->n_conn) {
                status = get_outputs(s);
                if (status > s->warning)
                    return fail(f, SR_GET, i, status, m1, t1);
            }
        }
    }
    return SR_OK;
}
