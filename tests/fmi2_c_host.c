/*
 * fmi2_c_host.c - a minimal FMI 2.0 co-simulation host in plain C, for tests.
 *
 * It loads an FMU's binary with dlopen (no fmpy, no Python importer) and, for
 * each resource location given, instantiates, initialises, steps and frees
 * one instance, printing what happened:
 *
 *   fmi2_c_host BINARY GUID NAME N_STEPS VR URI [URI ...]
 *
 * NAME and URI may be "(null)" for a NULL pointer. Step size 1e-3 s. VR is
 * the value reference of a Real read after the steps. Output, one line each:
 *
 *   BEGIN <uri>
 *   LOG <status> <category> <message>    (every logged message)
 *   INSTANTIATED | NULL                  (result of fmi2Instantiate)
 *   STATUS <function> <status>           (every other call)
 *   VALUE <number>                       (%.17g of the Real read)
 *   END
 *   RSS <kB> and LIBPYTHON <n>           (memory, libpythons loaded; after each END)
 *
 * Exit code 0 unless the binary cannot be loaded (2) or the usage is wrong (1);
 * a crash of the FMU shows as a signal exit of this process.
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

#define RESOLVE(name) RESOLVE_FROM(lib, fmi2, name)

int main(int argc, char **argv)
{
    int exit_code = 0;
    void *lib = open_binary(argc, argv, "BINARY GUID NAME N_STEPS VR URI [URI ...]", &exit_code);
    if (lib == NULL)
        return exit_code;
    RESOLVE(Instantiate) RESOLVE(FreeInstance) RESOLVE(SetupExperiment)
    RESOLVE(EnterInitializationMode) RESOLVE(ExitInitializationMode)
    RESOLVE(DoStep) RESOLVE(GetReal) RESOLVE(Terminate)

    const char *guid = arg(argv[2]), *name = arg(argv[3]);
    int n_steps = atoi(argv[4]);
    fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[5], NULL, 10);
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

    for (int i = 6; i < argc; ++i) {
        printf("BEGIN %s\n", argv[i]);
        fflush(stdout);
        fmi2Component c = Instantiate(name, fmi2CoSimulation, guid, arg(argv[i]),
                                      &callbacks, fmi2False, fmi2False);
        printf("%s\n", c != NULL ? "INSTANTIATED" : "NULL");
        if (c != NULL) {
            printf("STATUS setupExperiment %d\n",
                   (int)SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
            printf("STATUS enterInitializationMode %d\n", (int)EnterInitializationMode(c));
            printf("STATUS exitInitializationMode %d\n", (int)ExitInitializationMode(c));
            fmi2Status worst = fmi2OK;
            for (int k = 0; k < n_steps; ++k) {
                fmi2Status st = DoStep(c, k * 1e-3, 1e-3, fmi2True);
                if (st > worst)
                    worst = st;
            }
            printf("STATUS doStep %d\n", (int)worst);
            fmi2Real value = 0.0;
            printf("STATUS getReal %d\n", (int)GetReal(c, &vr, 1, &value));
            printf("VALUE %.17g\n", value);
            printf("STATUS terminate %d\n", (int)Terminate(c));
            FreeInstance(c);
        }
        printf("END\n");
        print_process_facts();
    }
    return 0;
}
