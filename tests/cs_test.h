/*
 * A minimal CTest-driven test harness: each test executable registers cases with CS_TEST_CASE and
 * runs them from main() with CS_TEST_MAIN(). A failed CHECK prints the case's name, file:line, the
 * expression and its values on stdout (where the "ok"/"FAIL" line of each case goes), marks the case
 * failed and continues; a failed REQUIRE does the same and stops the case. The executable exits
 * non-zero when any case failed, which ctest reports.
 */
#ifndef CONESLAM_TESTS_CS_TEST_H
#define CONESLAM_TESTS_CS_TEST_H

#include <math.h>
#include <stdio.h>
#include <string.h>

typedef void (*cs_test_fn_t)(void);
extern int cs_test_failures;
extern int cs_test_checks;
/* The case now running (its name as registered with CS_CASE), for the failure lines. */
extern const char *cs_test_case_name;

/* Every failure line goes to stdout, the stream of the "ok"/"FAIL" case lines, and names the case,
 * so a log read top to bottom shows which case each failure belongs to:
 *   [case_name] tests/test_x.c:12: CHECK_EQ failed: n = 3, expected = 4 */
#define CS_TEST_REPORT_(...) \
    do { \
        printf("[%s] %s:%d: ", cs_test_case_name ? cs_test_case_name : "?", __FILE__, __LINE__); \
        printf(__VA_ARGS__); \
        fflush(stdout); \
    } while (0)

#define CS_CHECK(cond) \
    do { \
        cs_test_checks++; \
        if (!(cond)) { \
            cs_test_failures++; \
            CS_TEST_REPORT_("CHECK failed: %s\n", #cond); \
        } \
    } while (0)

#define CS_CHECK_NEAR(a, b, tol) \
    do { \
        double cs_a_ = (double)(a), cs_b_ = (double)(b), cs_t_ = (double)(tol); \
        cs_test_checks++; \
        if (!(fabs(cs_a_ - cs_b_) <= cs_t_)) { \
            cs_test_failures++; \
            CS_TEST_REPORT_("CHECK_NEAR failed: %s = %.17g, %s = %.17g, |diff| %.3g > tol %.3g\n", #a, cs_a_, #b, \
                            cs_b_, fabs(cs_a_ - cs_b_), cs_t_); \
        } \
    } while (0)

#define CS_CHECK_EQ_INT(a, b) \
    do { \
        long long cs_a_ = (long long)(a), cs_b_ = (long long)(b); \
        cs_test_checks++; \
        if (cs_a_ != cs_b_) { \
            cs_test_failures++; \
            CS_TEST_REPORT_("CHECK_EQ failed: %s = %lld, %s = %lld\n", #a, cs_a_, #b, cs_b_); \
        } \
    } while (0)

/* A set-up step the rest of the case depends on: on failure it reports like CHECK, then returns from
 * the function it is written in, so later checks do not cascade from the one real failure. Use it in
 * the case function itself or in a void helper whose caller does nothing after the call. */
#define CS_REQUIRE(cond) \
    do { \
        cs_test_checks++; \
        if (!(cond)) { \
            cs_test_failures++; \
            CS_TEST_REPORT_("REQUIRE failed: %s (case stopped)\n", #cond); \
            return; \
        } \
    } while (0)

/* CS_REQUIRE for two integers (a status against CS_OK, a count), printing both values. */
#define CS_REQUIRE_EQ_INT(a, b) \
    do { \
        long long cs_a_ = (long long)(a), cs_b_ = (long long)(b); \
        cs_test_checks++; \
        if (cs_a_ != cs_b_) { \
            cs_test_failures++; \
            CS_TEST_REPORT_("REQUIRE_EQ failed: %s = %lld, %s = %lld (case stopped)\n", #a, cs_a_, #b, cs_b_); \
            return; \
        } \
    } while (0)

/* Discards a warn_unused_result status where a test does not care. */
#define CS_IGNORE(expr) \
    do { \
        int cs_ignored_ = (int)(expr); \
        (void)cs_ignored_; \
    } while (0)

typedef struct {
    const char *name;
    cs_test_fn_t fn;
} cs_test_case_t;

#define CS_TEST_MAIN(...) \
    int cs_test_failures = 0; \
    int cs_test_checks = 0; \
    const char *cs_test_case_name = NULL; \
    int main(void) { \
        static const cs_test_case_t cases[] = {__VA_ARGS__}; \
        int failed_cases = 0; \
        for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) { \
            int before = cs_test_failures; \
            cs_test_case_name = cases[i].name; \
            cases[i].fn(); \
            int bad = cs_test_failures != before; \
            failed_cases += bad; \
            printf("%s %s\n", bad ? "FAIL" : "ok  ", cases[i].name); \
            fflush(stdout); \
        } \
        printf("%d cases, %d failed, %d checks\n", (int)(sizeof cases / sizeof cases[0]), failed_cases, \
               cs_test_checks); \
        return failed_cases ? 1 : 0; \
    }

#define CS_CASE(fn) \
    { #fn, fn }

#endif
