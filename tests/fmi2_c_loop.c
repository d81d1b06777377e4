/*
 * fmi2_c_loop.c - a closed loop of two FMI 2.0 co-simulation FMUs in plain C, for tests
 * (no fmpy, no Python: the FMUs bring up their own). Gauss-Seidel as our master does it
 * (orchestrator/cosim/master.py) for a loop where A has direct feedthrough and B has not:
 * at every communication point t_n = n * H, A's inputs are set from B's outputs, A's
 * outputs are read again, B's inputs are set from A's; the row is printed; then A and B
 * step from t_n to t_n + H and their outputs are read.
 *
 *   fmi2_c_loop A_BIN A_GUID A_URI B_BIN B_GUID B_URI N_STEPS H B2A A2B A_REC B_REC
 *
 * B2A, A2B: connections "src_vr:dst_vr,..." (Reals); A_REC, B_REC: "vr,..." printed per
 * row. Output: LOG lines (as fmi2_c_host.c), then "ROW t a... b..." (%.17g) for
 * t_0 .. t_N, then "RSS <kB>", "LIBPYTHON <n>" and "DONE"; a failed call prints "FAIL <what> <status>"
 * and exits 3.
 */
#define _GNU_SOURCE /* dl_iterate_phdr */
#include "fmi2Functions.h"
#include "c_host_common.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    (void)name;
    print_log((int)status, category, message);
}

typedef struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2DoStepTYPE *DoStep;
    fmi2GetRealTYPE *GetReal;
    fmi2SetRealTYPE *SetReal;
    fmi2TerminateTYPE *Terminate;
    fmi2Component c;
} Fmu;

/* "1,2,3" or "1:5,2:6" into `first` (and `second`); the count. */
static size_t parse_list(const char *text, fmi2ValueReference *first,
                         fmi2ValueReference *second, size_t max)
{
    size_t n = 0;
    char *end;
    while (*text && n < max) {
        first[n] = (fmi2ValueReference)strtoul(text, &end, 10);
        text = end;
        if (second != NULL && *text == ':') {
            second[n] = (fmi2ValueReference)strtoul(text + 1, &end, 10);
            text = end;
        }
        ++n;
        if (*text == ',')
            ++text;
        else
            break;
    }
    return n;
}

static int open_fmu(Fmu *f, const char *binary)
{
    void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return -1;
    }
#define LOOP_RESOLVE(name)                                                     \
    f->name = (fmi2##name##TYPE *)dlsym(lib, "fmi2" #name);                    \
    if (f->name == NULL)                                                       \
        return -1;
    LOOP_RESOLVE(Instantiate) LOOP_RESOLVE(FreeInstance) LOOP_RESOLVE(SetupExperiment)
    LOOP_RESOLVE(EnterInitializationMode) LOOP_RESOLVE(ExitInitializationMode)
    LOOP_RESOLVE(DoStep) LOOP_RESOLVE(GetReal) LOOP_RESOLVE(SetReal) LOOP_RESOLVE(Terminate)
#undef LOOP_RESOLVE
    return 0;
}

#define CHECK(what, call)                                                      \
    do {                                                                       \
        fmi2Status st_ = (call);                                               \
        if (st_ != fmi2OK) {                                                   \
            printf("FAIL %s %d\n", what, (int)st_);                            \
            return 3;                                                          \
        }                                                                      \
    } while (0)

#define MAXV 64

/* Set `dst`'s inputs from `src`'s outputs along the connections (read now from src). */
static fmi2Status exchange(Fmu *src, Fmu *dst, const fmi2ValueReference *from,
                           const fmi2ValueReference *to, size_t n)
{
    fmi2Real v[MAXV];
    if (n == 0)
        return fmi2OK;
    fmi2Status st = src->GetReal(src->c, from, n, v);
    return st != fmi2OK ? st : dst->SetReal(dst->c, to, n, v);
}

int main(int argc, char **argv)
{
    if (argc != 13) {
        fprintf(stderr, "usage: %s A_BIN A_GUID A_URI B_BIN B_GUID B_URI N_STEPS H B2A A2B "
                "A_REC B_REC\n", argv[0]);
        return 1;
    }
    Fmu a = {0}, b = {0};
    if (open_fmu(&a, argv[1]) != 0 || open_fmu(&b, argv[4]) != 0)
        return 2;
    int n_steps = atoi(argv[7]);
    double h = strtod(argv[8], NULL);
    fmi2ValueReference b2a_from[MAXV], b2a_to[MAXV], a2b_from[MAXV], a2b_to[MAXV];
    fmi2ValueReference a_rec[MAXV], b_rec[MAXV];
    size_t n_b2a = parse_list(argv[9], b2a_from, b2a_to, MAXV);
    size_t n_a2b = parse_list(argv[10], a2b_from, a2b_to, MAXV);
    size_t n_a = parse_list(argv[11], a_rec, NULL, MAXV);
    size_t n_b = parse_list(argv[12], b_rec, NULL, MAXV);
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

    a.c = a.Instantiate("a", fmi2CoSimulation, argv[2], argv[3], &callbacks, fmi2False,
                        fmi2False);
    b.c = b.Instantiate("b", fmi2CoSimulation, argv[5], argv[6], &callbacks, fmi2False,
                        fmi2False);
    if (a.c == NULL || b.c == NULL) {
        printf("FAIL instantiate -1\n");
        return 3;
    }
    Fmu *both[2] = {&a, &b};
    for (int i = 0; i < 2; ++i) {
        CHECK("setupExperiment",
              both[i]->SetupExperiment(both[i]->c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        CHECK("enterInitializationMode", both[i]->EnterInitializationMode(both[i]->c));
        CHECK("exitInitializationMode", both[i]->ExitInitializationMode(both[i]->c));
    }
    for (int n = 0; n <= n_steps; ++n) {
        double t = n * h;
        CHECK("B->A", exchange(&b, &a, b2a_from, b2a_to, n_b2a));
        CHECK("A->B", exchange(&a, &b, a2b_from, a2b_to, n_a2b));
        fmi2Real va[MAXV], vb[MAXV];
        CHECK("getReal A", a.GetReal(a.c, a_rec, n_a, va));
        CHECK("getReal B", b.GetReal(b.c, b_rec, n_b, vb));
        printf("ROW %.17g", t);
        for (size_t i = 0; i < n_a; ++i)
            printf(" %.17g", va[i]);
        for (size_t i = 0; i < n_b; ++i)
            printf(" %.17g", vb[i]);
        printf("\n");
        if (n == n_steps)
            break;
        CHECK("doStep A", a.DoStep(a.c, t, h, fmi2True));
        CHECK("doStep B", b.DoStep(b.c, t, h, fmi2True));
    }
    for (int i = 0; i < 2; ++i) {
        CHECK("terminate", both[i]->Terminate(both[i]->c));
        both[i]->FreeInstance(both[i]->c);
    }
    print_process_facts();
    printf("DONE\n");
    (void)open_binary; /* c_host_common.h's, for the single-FMU hosts */
    (void)arg;
    return 0;
}
