/*
 * shim_common.h - what fmi2_status_shim.c and fmi3_status_shim.c share: the parts that do
 * not depend on the FMI version (docs/design.md, sections 9 and 11). Included once by each
 * shim (static functions only); the FMI status values are passed as ints (0 OK .. 4 Fatal,
 * the same in FMI 2.0 and 3.0).
 */
#ifndef SHIM_COMMON_H
#define SHIM_COMMON_H

#include <dirent.h>
#include <dlfcn.h>
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define SHIM_PATH_MAX 4096

#include "shim_log.h"
#include "shim_inner.h"
#include "shim_resources.h"
#include "shim_state_frame.h"
#include "shim_state_machine.h"

#endif /* SHIM_COMMON_H */
