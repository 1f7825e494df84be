/*
 * cases.h - the named cases of the runtime's C unit tests (tests/c/test_panoc*.c):
 * begin("name") opens a case, CHECK records a failure in it, end() prints
 * "ok: NAME" or the failures under "FAIL: NAME". One copy per test program: each
 * includes it once and prints "N passed, M failed" last.
 */
#ifndef TESTS_CASES_H
#define TESTS_CASES_H

#include <stdio.h>

static int passed = 0, failed = 0;
static int cur_failed = 0;
static const char *cur_name = "";

#define CHECK(cond, ...)                                               \
    do {                                                               \
        if (!(cond)) {                                                 \
            if (!cur_failed) printf("FAIL: %s\n", cur_name);           \
            cur_failed = 1;                                            \
            printf("    %s:%d: ", __FILE__, __LINE__);                 \
            printf(__VA_ARGS__);                                       \
            printf("\n");                                              \
        }                                                              \
    } while (0)

static void begin(const char *name)
{
    cur_name = name;
    cur_failed = 0;
}

static void end(void)
{
    if (cur_failed) {
        failed++;
    } else {
        passed++;
        printf("ok: %s\n", cur_name);
    }
}

#endif /* TESTS_CASES_H */
