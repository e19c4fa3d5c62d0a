/* Heap calls counted while g_counting: malloc, calloc, realloc and free interposed for the whole
 * process (glibc's __libc_* do the work). Include in exactly one file of a test executable, and not in a
 * sanitizer build (the sanitizers own the allocator). */
#ifndef CS_HEAPCOUNT_H
#define CS_HEAPCOUNT_H

#include <stddef.h>

extern void *__libc_malloc(size_t n);
extern void *__libc_calloc(size_t n, size_t m);
extern void *__libc_realloc(void *p, size_t n);
extern void __libc_free(void *p);

static volatile int g_counting;
static volatile unsigned long g_calls;

void *malloc(size_t n) {
    if (g_counting) {
        g_calls++;
    }
    return __libc_malloc(n);
}

void *calloc(size_t n, size_t m) {
    if (g_counting) {
        g_calls++;
    }
    return __libc_calloc(n, m);
}

void *realloc(void *p, size_t n) {
    if (g_counting) {
        g_calls++;
    }
    return __libc_realloc(p, n);
}

void free(void *p) {
    if (g_counting && p != NULL) {
        g_calls++;
    }
    __libc_free(p);
}

#endif
