/*
 * fmi3_c_host.c - a minimal FMI 3.0 co-simulation host in plain C, for tests.
 *
 * The FMI 3.0 twin of fmi2_c_host.c: it loads an FMU's binary with dlopen (no
 * fmpy, no Python importer) and, for each resource path given, instantiates,
 * initialises, steps and frees one instance, printing what happened:
 *
 *   fmi3_c_host BINARY TOKEN NAME N_STEPS VR PATH [PATH ...]
 *
 * NAME and PATH may be "(null)" for a NULL pointer. PATH is the absolute path
 * of the unzipped resources folder (FMI 3.0 passes a path, not a URI). Step
 * size 1e-3 s. VR is the value reference of a Float64 read after the steps.
 * Output, one line each, in the format of fmi2_c_host.c:
 *
 *   BEGIN <path>
 *   LOG <status> <category> <message>    (every logged message)
 *   INSTANTIATED | NULL                  (result of fmi3InstantiateCoSimulation)
 *   STATUS <function> <status>           (every other call)
 *   VALUE <number>                       (%.17g of the Float64 read)
 *   END
 *   RSS <kB> and LIBPYTHON <n>           (memory, libpythons loaded; after each END)
 *
 * Exit code 0 unless the binary cannot be loaded (2) or the usage is wrong (1);
 * a crash of the FMU shows as a signal exit of this process.
 */
#define _GNU_SOURCE /* dl_iterate_phdr */
#include "fmi3Functions.h"
#include "c_host_common.h"

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message)
{
    (void)env;
    print_log((int)status, category, message);
}

#define RESOLVE(name) RESOLVE_FROM(lib, fmi3, name)

int main(int argc, char **argv)
{
    int exit_code = 0;
    void *lib = open_binary(argc, argv, "BINARY TOKEN NAME N_STEPS VR PATH [PATH ...]", &exit_code);
    if (lib == NULL)
        return exit_code;
    RESOLVE(InstantiateCoSimulation) RESOLVE(FreeInstance)
    RESOLVE(EnterInitializationMode) RESOLVE(ExitInitializationMode)
    RESOLVE(DoStep) RESOLVE(GetFloat64) RESOLVE(Terminate)

    const char *token = arg(argv[2]), *name = arg(argv[3]);
    int n_steps = atoi(argv[4]);
    fmi3ValueReference vr = (fmi3ValueReference)strtoul(argv[5], NULL, 10);

    for (int i = 6; i < argc; ++i) {
        printf("BEGIN %s\n", argv[i]);
        fflush(stdout);
        fmi3Instance c = InstantiateCoSimulation(name, token, arg(argv[i]), fmi3False,
                                                 fmi3False, fmi3False, fmi3False, NULL, 0,
                                                 NULL, logger, NULL);
        printf("%s\n", c != NULL ? "INSTANTIATED" : "NULL");
        if (c != NULL) {
            printf("STATUS enterInitializationMode %d\n",
                   (int)EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0));
            printf("STATUS exitInitializationMode %d\n", (int)ExitInitializationMode(c));
            fmi3Status worst = fmi3OK;
            for (int k = 0; k < n_steps; ++k) {
                fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
                fmi3Float64 last = 0.0;
                fmi3Status st = DoStep(c, k * 1e-3, 1e-3, fmi3True, &event, &terminate,
                                       &early, &last);
                if (st > worst)
                    worst = st;
            }
            printf("STATUS doStep %d\n", (int)worst);
            fmi3Float64 value = 0.0;
            printf("STATUS getFloat64 %d\n", (int)GetFloat64(c, &vr, 1, &value, 1));
            printf("VALUE %.17g\n", value);
            printf("STATUS terminate %d\n", (int)Terminate(c));
            FreeInstance(c);
        }
        printf("END\n");
        print_process_facts();
    }
    return 0;
}
