/*
 * CS_ASSERT: a check of our own invariants (a block's refcount, a cursor inside its table), never of
 * input. Bad input from a bus, a sensor, a file or a caller is a status or a counted rejection
 * (include/coneslam/cs_types.h); an assert states what the code itself guarantees.
 *
 * When it is compiled in
 * - Checked builds: CS_ASSERTS defined to 1 (tests/CMakeLists.txt builds a checked core for
 *   test_contract), or any AddressSanitizer build (CS_SANITIZE=ON: GCC's __SANITIZE_ADDRESS__, clang's
 *   address_sanitizer feature). A failed assert prints "file:line: CS_ASSERT(expr) failed" on stderr and
 *   aborts, so ctest and the sanitizer runs stop at the first broken invariant.
 * - Release builds (the node, the benchmark, the golden replays): compiled out, the expression is not
 *   evaluated (so it must have no side effect), and the code costs nothing on the loop's path.
 *
 * Release-build policy
 * - Where a broken invariant can be survived, the code after the assert survives it and counts it (the
 *   block pool's "no free block" is counted in pool_exhausted and the write skipped; a change cursor
 *   outside the slot table is reduced modulo the table): a release build degrades by a counted skip, and
 *   the checked build fails loudly at the same place instead.
 * - Where it cannot (a refcount that would wrap), the assert is the only guard: such invariants are
 *   exercised by the checked test core and the sanitizer runs (scripts/test.sh), which drive the same
 *   paths the node does. An assert never replaces the handling of bad input.
 * - Define CS_ASSERTS=0 to force asserts off in a sanitizer build, CS_ASSERTS=1 to force them on in any.
 *
 * The core does no I/O: the stderr line is the only exception, and only in checked builds, on the way
 * to abort().
 */
#ifndef CONESLAM_CS_ASSERT_H
#define CONESLAM_CS_ASSERT_H

#ifndef CS_ASSERTS
#if defined(__SANITIZE_ADDRESS__)
#define CS_ASSERTS 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define CS_ASSERTS 1
#endif
#endif
#endif
#ifndef CS_ASSERTS
#define CS_ASSERTS 0
#endif

#if CS_ASSERTS
#include <stdio.h>
#include <stdlib.h>

#define CS_ASSERT(expr) \
    do { \
        if (!(expr)) { \
            fprintf(stderr, "%s:%d: CS_ASSERT(%s) failed\n", __FILE__, __LINE__, #expr); \
            abort(); \
        } \
    } while (0)
#else
/* sizeof: the expression is type-checked (it cannot rot) but never evaluated. */
#define CS_ASSERT(expr) ((void)sizeof((expr) ? 1 : 0))
#endif

#endif
