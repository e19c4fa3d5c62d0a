/*
 * A minimal CTest-driven test harness: each test executable registers cases with CS_TEST_CASE and
 * runs them from main() with CS_TEST_MAIN(). A failed CHECK prints file:line and the values, marks the
 * case failed and continues; the executable exits non-zero when any case failed, which ctest reports.
 */
#ifndef CONESLAM_TESTS_CS_TEST_H
#define CONESLAM_TESTS_CS_TEST_H

#include <math.h>
#include <stdio.h>
#include <string.h>

typedef void (*cs_test_fn_t)(void);
extern int cs_test_failures;
extern int cs_test_checks;

#define CS_CHECK(cond)                                                                     \
    do {                                                                                   \
        cs_test_checks++;                                                                  \
        if (!(cond)) {                                                                     \
            cs_test_failures++;                                                            \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond);       \
        }                                                                                  \
    } while (0)

#define CS_CHECK_NEAR(a, b, tol)                                                           \
    do {                                                                                   \
        double cs_a_ = (double)(a), cs_b_ = (double)(b), cs_t_ = (double)(tol);            \
        cs_test_checks++;                                                                  \
        if (!(fabs(cs_a_ - cs_b_) <= cs_t_)) {                                             \
            cs_test_failures++;                                                            \
            fprintf(stderr, "%s:%d: CHECK_NEAR failed: %s = %.17g, %s = %.17g, tol %.3g\n",\
                    __FILE__, __LINE__, #a, cs_a_, #b, cs_b_, cs_t_);                      \
        }                                                                                  \
    } while (0)

#define CS_CHECK_EQ_INT(a, b)                                                              \
    do {                                                                                   \
        long long cs_a_ = (long long)(a), cs_b_ = (long long)(b);                          \
        cs_test_checks++;                                                                  \
        if (cs_a_ != cs_b_) {                                                              \
            cs_test_failures++;                                                            \
            fprintf(stderr, "%s:%d: CHECK_EQ failed: %s = %lld, %s = %lld\n", __FILE__,    \
                    __LINE__, #a, cs_a_, #b, cs_b_);                                       \
        }                                                                                  \
    } while (0)

/* Discards a warn_unused_result status where a test does not care. */
#define CS_IGNORE(expr)            \
    do {                           \
        int cs_ignored_ = (int)(expr); \
        (void)cs_ignored_;         \
    } while (0)

typedef struct {
    const char *name;
    cs_test_fn_t fn;
} cs_test_case_t;

#define CS_TEST_MAIN(...)                                                                  \
    int cs_test_failures = 0;                                                              \
    int cs_test_checks = 0;                                                                \
    int main(void) {                                                                       \
        static const cs_test_case_t cases[] = {__VA_ARGS__};                               \
        int failed_cases = 0;                                                              \
        for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {                      \
            int before = cs_test_failures;                                                 \
            cases[i].fn();                                                                 \
            int bad = cs_test_failures != before;                                          \
            failed_cases += bad;                                                           \
            printf("%s %s\n", bad ? "FAIL" : "ok  ", cases[i].name);                       \
        }                                                                                  \
        printf("%d cases, %d failed, %d checks\n", (int)(sizeof cases / sizeof cases[0]),  \
               failed_cases, cs_test_checks);                                              \
        return failed_cases ? 1 : 0;                                                       \
    }

#define CS_CASE(fn) {#fn, fn}

#endif
