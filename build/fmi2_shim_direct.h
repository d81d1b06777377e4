/*
 * fmi2_shim_direct.h - the FMI 2.0 shim's direct calls into the slave's Python. Included by
 * fmi2_status_shim.c (one translation unit), after its checks and forwarders.
 */

/* ---------------------------------------------------------------------------
 * Direct calls: fmi2SetReal, fmi2GetReal and fmi2DoStep without pythonfmu's C++
 *
 * pythonfmu 0.7.0 spends about as long in its bridge as the slave spends in
 * Python on a master's step: per call it builds every argument with
 * Py_BuildValue, looks the method up by name, and builds three attribute names
 * to poll the log queue. For these three calls, the ones a master makes at
 * every step, the shim calls the same Python methods of the same slave object
 * itself, with the same arguments (lists of value references cast to int, as
 * pythonfmu does, and of floats; two floats), and then does what pythonfmu
 * does after the call: it passes the slave's queued messages to the logger in
 * their order and empties the queue; a Python exception becomes fmi2Fatal with
 * pythonfmu's message ("Fatal py exception encountered: [doStep] ..."); a
 * do_step that returns false gives fmi2Discard; it keeps fmi2LastSuccessfulTime
 * and fmi2Terminated, which fmi2GetRealStatus and fmi2GetBooleanStatus answer.
 * The rules of the shim (above) then apply unchanged. docs/design.md, section 9.
 *
 * The slave object comes from the FMU's own package: its __init__ offers itself
 * (pythonfmu_compat.offer_direct_calls) and right after pythonfmu's
 * fmi2Instantiate or fmi2Reset, on the same thread and holding the GIL, the
 * shim takes it (pythonfmu_compat.direct_calls, module SHIM_PY_MODULE, which
 * checks that it is alive and has this instance's name). The
 * Python C API functions are looked up at run time in the process (they are
 * there: pythonfmu runs on them) and only those of the stable ABI are used.
 * Whenever anything of this is missing, or SPACEROBOT_DIRECT_CALLS=0 is set,
 * the calls go through pythonfmu as before, with the same results.
 * ------------------------------------------------------------------------- */

#ifndef SHIM_PY_MODULE
#error "compile with -DSHIM_PY_MODULE='\"<package>.pythonfmu_compat\"'"
#endif

/* The Python C API functions the direct calls use (all of the stable ABI). */
#define SHIM_PY_FUNCTIONS(X)                                                   \
    X(int, Py_IsInitialized, (void))                                           \
    X(int, PyGILState_Ensure, (void))                                          \
    X(void, PyGILState_Release, (int))                                         \
    X(PyObject *, PyImport_ImportModule, (const char *))                       \
    X(PyObject *, PyObject_GetAttrString, (PyObject *, const char *))          \
    X(PyObject *, PyObject_GetAttr, (PyObject *, PyObject *))                  \
    X(PyObject *, PyObject_CallFunctionObjArgs, (PyObject *, ...))             \
    X(int, PyObject_IsTrue, (PyObject *))                                      \
    X(PyObject *, PyObject_Repr, (PyObject *))                                 \
    X(PyObject *, PyTuple_GetItem, (PyObject *, long))                         \
    X(long, PyTuple_Size, (PyObject *))                                        \
    X(PyObject *, PyList_New, (long))                                          \
    X(int, PyList_SetItem, (PyObject *, long, PyObject *))                     \
    X(PyObject *, PyList_GetItem, (PyObject *, long))                          \
    X(long, PyList_Size, (PyObject *))                                         \
    X(int, PyList_SetSlice, (PyObject *, long, long, PyObject *))              \
    X(PyObject *, PyLong_FromLong, (long))                                     \
    X(long, PyLong_AsLong, (PyObject *))                                       \
    X(PyObject *, PyFloat_FromDouble, (double))                                \
    X(double, PyFloat_AsDouble, (PyObject *))                                  \
    X(PyObject *, PyUnicode_AsUTF8String, (PyObject *))                        \
    X(PyObject *, PyUnicode_InternFromString, (const char *))                  \
    X(PyObject *, PyUnicode_FromString, (const char *))                        \
    X(char *, PyBytes_AsString, (PyObject *))                                  \
    X(PyObject *, PyErr_Occurred, (void))                                      \
    X(void, PyErr_Fetch, (PyObject **, PyObject **, PyObject **))              \
    X(void, PyErr_Clear, (void))                                               \
    X(void, Py_IncRef, (PyObject *))                                           \
    X(void, Py_DecRef, (PyObject *))

static struct {
    int ok; /* every function found */
#define SHIM_PY_POINTER(ret, name, args) ret(*name) args;
    SHIM_PY_FUNCTIONS(SHIM_PY_POINTER)
#undef SHIM_PY_POINTER
    PyObject *none;                     /* Py_None, from the slave's log messages */
    PyObject *name_msg, *name_category, *name_status; /* interned, made once */
} py;

static pthread_once_t py_once = PTHREAD_ONCE_INIT;

static void load_python_api(void)
{
#define SHIM_PY_RESOLVE(ret, name, args)                                       \
    *(void **)&py.name = dlsym(RTLD_DEFAULT, #name);                           \
    if (py.name == NULL)                                                       \
        return;
    SHIM_PY_FUNCTIONS(SHIM_PY_RESOLVE)
#undef SHIM_PY_RESOLVE
    py.none = (PyObject *)dlsym(RTLD_DEFAULT, "_Py_NoneStruct");
    if (py.none != NULL)
        py.ok = 1;
}

enum { DIRECT_SET_REAL, DIRECT_GET_REAL, DIRECT_DO_STEP, DIRECT_LOG_QUEUE };

/* Drop the direct calls of `s` (its next calls go through pythonfmu). */
static void direct_release(ShimComponent *s)
{
    if (s->direct[0] == NULL)
        return;
    if (py.Py_IsInitialized()) {
        int gil = py.PyGILState_Ensure();
        for (int i = 0; i < 4; ++i)
            py.Py_DecRef(s->direct[i]);
        py.PyGILState_Release(gil);
    }
    memset(s->direct, 0, sizeof s->direct);
}

/* Take the slave that pythonfmu has just constructed on this thread (see above). */
static void direct_acquire(ShimComponent *s)
{
    direct_release(s);
    const char *wish = getenv("SPACEROBOT_DIRECT_CALLS");
    if (wish != NULL && strcmp(wish, "0") == 0)
        return;
    pthread_once(&py_once, load_python_api);
    if (!py.ok || !py.Py_IsInitialized())
        return;
    int gil = py.PyGILState_Ensure();
    if (py.name_msg == NULL) { /* under the GIL: made once */
        py.name_msg = py.PyUnicode_InternFromString("msg");
        py.name_category = py.PyUnicode_InternFromString("category");
        py.name_status = py.PyUnicode_InternFromString("status");
    }
    PyObject *calls = NULL;
    PyObject *module = py.PyImport_ImportModule(SHIM_PY_MODULE);
    if (module != NULL && py.name_msg != NULL && py.name_category != NULL &&
        py.name_status != NULL) {
        PyObject *take = py.PyObject_GetAttrString(module, "direct_calls");
        PyObject *name = take == NULL ? NULL : py.PyUnicode_FromString(s->instance_name);
        if (name != NULL)
            calls = py.PyObject_CallFunctionObjArgs(take, name, NULL);
        if (name != NULL)
            py.Py_DecRef(name);
        if (take != NULL)
            py.Py_DecRef(take);
    }
    if (module != NULL)
        py.Py_DecRef(module);
    if (calls != NULL && calls != py.none && py.PyTuple_Size(calls) == 4) {
        for (int i = 0; i < 4; ++i) {
            s->direct[i] = py.PyTuple_GetItem(calls, i);
            py.Py_IncRef(s->direct[i]);
        }
    }
    if (calls != NULL)
        py.Py_DecRef(calls);
    if (py.PyErr_Occurred() != NULL)
        py.PyErr_Clear(); /* no direct calls: pythonfmu's path */
    py.PyGILState_Release(gil);
}

/* The end of a direct call that returned `result` (a new reference, or NULL
 * after an exception), under the GIL: what pythonfmu does after its call. */
static fmi2Status direct_finish(ShimComponent *s, PyObject *result, const char *what)
{
    if (result == NULL) { /* PySlaveInstance::handle_py_exception */
        PyObject *type = NULL, *value = NULL, *traceback = NULL;
        py.PyErr_Fetch(&type, &value, &traceback);
        const char *repr_text = "unknown error";
        PyObject *repr = NULL, *bytes = NULL;
        if (value != NULL && (repr = py.PyObject_Repr(value)) != NULL &&
            (bytes = py.PyUnicode_AsUTF8String(repr)) != NULL)
            repr_text = py.PyBytes_AsString(bytes);
        size_t size = strlen(what) + strlen(repr_text) + 64;
        char *text = malloc(size);
        if (text != NULL)
            snprintf(text, size, "Fatal py exception encountered: %s\n%s", what, repr_text);
        shim_logger(s, s->instance_name, fmi2Fatal, NULL,
                    text != NULL ? text : "Fatal py exception encountered");
        free(text);
        PyObject *refs[] = {bytes, repr, type, value, traceback};
        for (size_t i = 0; i < sizeof refs / sizeof refs[0]; ++i)
            if (refs[i] != NULL)
                py.Py_DecRef(refs[i]);
        py.PyErr_Clear();
        return fmi2Fatal;
    }
    py.Py_DecRef(result);
    /* PySlaveInstance::clearLogBuffer */
    PyObject *queue = s->direct[DIRECT_LOG_QUEUE];
    long n = py.PyList_Size(queue);
    for (long i = 0; i < n; ++i) {
        PyObject *msg = py.PyList_GetItem(queue, i);
        PyObject *text = msg == NULL ? NULL : py.PyObject_GetAttr(msg, py.name_msg);
        PyObject *category = msg == NULL ? NULL : py.PyObject_GetAttr(msg, py.name_category);
        PyObject *status = msg == NULL ? NULL : py.PyObject_GetAttr(msg, py.name_status);
        PyObject *text_bytes = text == NULL ? NULL : py.PyUnicode_AsUTF8String(text);
        PyObject *category_bytes = category == NULL || category == py.none
                                       ? NULL : py.PyUnicode_AsUTF8String(category);
        long level = status == NULL ? -1 : py.PyLong_AsLong(status);
        if (text_bytes != NULL && level >= fmi2OK && level <= fmi2Pending)
            shim_logger(s, s->instance_name, (fmi2Status)level,
                        category_bytes == NULL ? NULL : py.PyBytes_AsString(category_bytes),
                        py.PyBytes_AsString(text_bytes));
        else
            shim_logger(s, s->instance_name, fmi2Error, NULL,
                        "fmi2_status_shim: a message the slave logged cannot be read");
        PyObject *refs[] = {text, category, status, text_bytes, category_bytes};
        for (size_t k = 0; k < sizeof refs / sizeof refs[0]; ++k)
            if (refs[k] != NULL)
                py.Py_DecRef(refs[k]);
        if (py.PyErr_Occurred() != NULL)
            py.PyErr_Clear();
    }
    if (n > 0)
        py.PyList_SetSlice(queue, 0, n, NULL);
    if (py.PyErr_Occurred() != NULL)
        py.PyErr_Clear();
    return fmi2OK;
}

/* The value references as a Python list of ints, cast to int as pythonfmu does. */
static PyObject *direct_vr_list(const fmi2ValueReference vr[], size_t n)
{
    PyObject *list = py.PyList_New((long)n);
    for (size_t i = 0; list != NULL && i < n; ++i) {
        PyObject *item = py.PyLong_FromLong((long)(int)vr[i]); /* Py_BuildValue("i") */
        if (item == NULL || py.PyList_SetItem(list, (long)i, item) != 0) {
            py.Py_DecRef(list);
            list = NULL;
        }
    }
    return list;
}

static fmi2Status direct_set_real(ShimComponent *s, const fmi2ValueReference vr[],
                                  size_t nvr, const fmi2Real value[])
{
    int gil = py.PyGILState_Ensure();
    PyObject *result = NULL;
    PyObject *vrs = direct_vr_list(vr, nvr);
    PyObject *values = vrs == NULL ? NULL : py.PyList_New((long)nvr);
    for (size_t i = 0; values != NULL && i < nvr; ++i) {
        PyObject *item = py.PyFloat_FromDouble(value[i]);
        if (item == NULL || py.PyList_SetItem(values, (long)i, item) != 0) {
            py.Py_DecRef(values);
            values = NULL;
        }
    }
    if (values != NULL)
        result = py.PyObject_CallFunctionObjArgs(s->direct[DIRECT_SET_REAL], vrs,
                                                 values, NULL);
    if (vrs != NULL)
        py.Py_DecRef(vrs);
    if (values != NULL)
        py.Py_DecRef(values);
    fmi2Status status = direct_finish(s, result, "[setReal] PyObject_CallMethod");
    py.PyGILState_Release(gil);
    return status;
}

static fmi2Status direct_get_real(ShimComponent *s, const fmi2ValueReference vr[],
                                  size_t nvr, fmi2Real value[])
{
    int gil = py.PyGILState_Ensure();
    PyObject *result = NULL;
    PyObject *vrs = direct_vr_list(vr, nvr);
    if (vrs != NULL) {
        result = py.PyObject_CallFunctionObjArgs(s->direct[DIRECT_GET_REAL], vrs,
                                                 NULL);
        py.Py_DecRef(vrs);
    }
    for (size_t i = 0; result != NULL && i < nvr; ++i) {
        PyObject *item = py.PyList_GetItem(result, (long)i);
        double x = item == NULL ? -1.0 : py.PyFloat_AsDouble(item);
        if (x == -1.0 && py.PyErr_Occurred() != NULL) { /* not a list of nvr numbers */
            py.Py_DecRef(result);
            result = NULL;
        } else {
            value[i] = x;
        }
    }
    fmi2Status status = direct_finish(s, result, "[getReal] PyObject_CallMethod");
    py.PyGILState_Release(gil);
    return status;
}

/* What pythonfmu's fmi2DoStep records of a step from t over h that returned `status`
 * (before the shim's rules): fmi2LastSuccessfulTime and fmi2Terminated. The shim keeps
 * both for direct and forwarded steps alike, so it answers the two inquiries itself. */
static fmi2Status record_step(ShimComponent *s, fmi2Status status, fmi2Real t, fmi2Real h)
{
    if (status == fmi2OK) {
        s->last_successful_time = t + h;
    } else if (status == fmi2Discard) {
        s->last_successful_time = t;
        s->wants_to_terminate = 1;
    }
    return status;
}

static fmi2Status direct_do_step(ShimComponent *s, fmi2Real t, fmi2Real h)
{
    int gil = py.PyGILState_Ensure();
    PyObject *result = NULL;
    PyObject *pt = py.PyFloat_FromDouble(t);
    PyObject *ph = pt == NULL ? NULL : py.PyFloat_FromDouble(h);
    if (ph != NULL)
        result = py.PyObject_CallFunctionObjArgs(s->direct[DIRECT_DO_STEP], pt, ph,
                                                 NULL);
    if (pt != NULL)
        py.Py_DecRef(pt);
    if (ph != NULL)
        py.Py_DecRef(ph);
    int ok = 1;
    if (result != NULL) {
        ok = py.PyObject_IsTrue(result); /* -1: an exception, fmi2Fatal */
        if (ok < 0) {
            py.Py_DecRef(result);
            result = NULL;
        }
    }
    fmi2Status status = direct_finish(s, result, "[doStep] PyObject_CallMethod");
    py.PyGILState_Release(gil);
    if (status != fmi2OK)
        return status;
    return record_step(s, ok ? fmi2OK : fmi2Discard, t, h);
}

/* Like SHIM_FORWARD, with the direct call `call` when the instance has direct calls (neither
 * moves the state machine); an array NULL with nvr > 0 is refused. */
#define FORWARD_DIRECT(name, call, c, vr, nvr, value)                          \
    do {                                                                       \
        BEGIN_LIVE_CALL(s_, c, fmi2##name);                                    \
        if ((nvr) > 0 && ((vr) == NULL || (value) == NULL))                    \
            return null_array(s_, "fmi2" #name);                               \
        if (s_->direct[0] != NULL)                                             \
            return end_call(s_, call(s_, vr, nvr, value));                     \
        return end_call(s_, inner_lib.name(s_->inner, vr, nvr, value));        \
    } while (0)

