/*
 * shim_glibc.h - glibc 2.34 moved dlopen and friends and pthread_once into libc under new
 * symbol versions; the old ones stay available, and binding to them keeps a shim loadable
 * on glibc 2.17 and later (x86_64; the shims also link libdl.so.2 and libpthread.so.0).
 * Included first by each shim.
 */
#ifndef SHIM_GLIBC_H
#define SHIM_GLIBC_H

#if defined(__GLIBC__) && defined(__x86_64__)
__asm__(".symver dlopen,dlopen@GLIBC_2.2.5");
__asm__(".symver dlclose,dlclose@GLIBC_2.2.5");
__asm__(".symver dlsym,dlsym@GLIBC_2.2.5");
__asm__(".symver dladdr,dladdr@GLIBC_2.2.5");
__asm__(".symver dlerror,dlerror@GLIBC_2.2.5");
__asm__(".symver pthread_once,pthread_once@GLIBC_2.2.5");
#endif

#endif /* SHIM_GLIBC_H */
