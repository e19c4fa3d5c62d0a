/*
 * SocketCAN probe for the live tests (harness/tests/test_socketcan.py, run on vcan0, in the VM here):
 *
 *   socketcan_probe IFACE N [--timeout-ms T] [--health-ms H] [--silence-ms S] [--rcvbuf BYTES]
 *                   [--hold-ms H] [--err-mask MASK] [--no-yaw-rate]
 *
 * Opens IFACE with the node's CAN ids (cs_can_odom_ids), reads until N frames have been accepted by
 * the socket layer or T ms (default 10000) have passed, decodes each through cs_can_odom and prints
 * JSON lines on stdout, flushed one by one. --hold-ms keeps the socket open but unread for H ms after
 * the "open" line (with a small --rcvbuf, to make the kernel drop frames and count them).
 *   {"event":"open", ...}                       once the socket is bound (send after this line)
 *   {"event":"frame","stamp_us":..,"id":..,"len":..,"data":"hex","result":"..","sample":{..}|null}
 *   {"event":"health","fault":BITS,"faults":[..],"errno":E,"error":".."}   on every change of the fault bits
 *   {"event":"read_error","errno":E,"error":".."}
 *   {"event":"end","frames":n,"complete":bool,"socketcan":{..},"can_odom":{..}}
 * --err-mask asks for error frames of those CAN_ERR_* classes (decimal or 0x hex); they are printed as
 * frames with "error_frame":true. malloc/calloc/realloc/free are interposed and counted from the open
 * line to the end line ("heap_calls" in the end line; -1 when built with a sanitizer, which owns them).
 * Exit status: 0 when N frames were read, 1 on timeout, 2 for a bad command line or a failed open
 * (then {"event":"open_failed","error":".."} and the same text on stderr).
 */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "cs_can_odom.h"
#include "cs_socketcan.h"

/* Heap calls after open: interposed for the whole process, as tests/test_noheap.c does for the core. */
#if defined(__SANITIZE_ADDRESS__)
#define CS_PROBE_COUNT_HEAP 0
#elif defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(memory_sanitizer) || __has_feature(thread_sanitizer)
#define CS_PROBE_COUNT_HEAP 0
#endif
#endif
#ifndef CS_PROBE_COUNT_HEAP
#define CS_PROBE_COUNT_HEAP 1
#endif

static volatile int g_counting;
static volatile long g_heap_calls;
#if CS_PROBE_COUNT_HEAP
extern void *__libc_malloc(size_t n);
extern void *__libc_calloc(size_t n, size_t m);
extern void *__libc_realloc(void *p, size_t n);
extern void __libc_free(void *p);
void *malloc(size_t n) {
    if (g_counting) g_heap_calls++;
    return __libc_malloc(n);
}
void *calloc(size_t n, size_t m) {
    if (g_counting) g_heap_calls++;
    return __libc_calloc(n, m);
}
void *realloc(void *p, size_t n) {
    if (g_counting) g_heap_calls++;
    return __libc_realloc(p, n);
}
void free(void *p) {
    if (g_counting && p != NULL) g_heap_calls++;
    __libc_free(p);
}
#endif

static int64_t mono_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000 + (int64_t)(ts.tv_nsec / 1000);
}

static void json_str(const char *s) {
    putchar('"');
    for (; *s; s++) {
        unsigned char c = (unsigned char)*s;
        if (c == '"' || c == '\\') {
            printf("\\%c", c);
        } else if (c < 0x20) {
            printf("\\u%04x", c);
        } else {
            putchar(c);
        }
    }
    putchar('"');
}

static void print_faults(uint32_t bits) {
    putchar('[');
    bool first = true;
    for (uint32_t b = 1; b != 0 && b <= CS_SOCKETCAN_FAULT_SILENT; b <<= 1) {
        if ((bits & b) != 0) {
            printf("%s\"%s\"", first ? "" : ",", cs_socketcan_fault_name(b));
            first = false;
        }
    }
    putchar(']');
}

static void print_health(const cs_socketcan_t *s) {
    printf("{\"event\":\"health\",\"fault\":%u,\"faults\":", (unsigned)s->fault);
    print_faults(s->fault);
    printf(",\"errno\":%d,\"error\":", s->fault_errno);
    json_str(s->fault_errno != 0 ? strerror(s->fault_errno) : "");
    printf(",\"mono_us\":%lld}\n", (long long)mono_us());
    fflush(stdout);
}

#define U(x) ((unsigned long long)(x))

static void print_end(const cs_socketcan_t *s, const cs_can_odom_t *odom, uint64_t frames, bool complete) {
    const cs_socketcan_counters_t *c = cs_socketcan_counters(s);
    const cs_can_counters_t *o = &odom->counters;
    g_counting = 0;
    printf("{\"event\":\"end\",\"frames\":%llu,\"complete\":%s,\"fault\":%u,\"heap_calls\":%ld,\"fd\":%d,"
           "\"ifindex\":%d,",
           U(frames), complete ? "true" : "false", (unsigned)s->fault, CS_PROBE_COUNT_HEAP ? (long)g_heap_calls : -1L,
           cs_socketcan_fd(s), s->ifindex);
    printf("\"socketcan\":{\"frames\":%llu,\"rx_total\":%llu,\"dropped\":%llu,\"rejected_fd\":%llu,"
           "\"rejected_remote\":%llu,\"rejected_extended\":%llu,\"rejected_malformed\":%llu,\"error_frames\":%llu,"
           "\"error_frames_ignored\":%llu,\"no_kernel_stamp\":%llu,\"read_errors\":%llu,\"faults_raised\":%llu,"
           "\"faults_cleared\":%llu,\"reopens\":%llu,\"reopen_failures\":%llu,\"health_checks\":%llu},",
           U(c->frames), U(c->rx_total), U(c->dropped), U(c->rejected_fd), U(c->rejected_remote),
           U(c->rejected_extended), U(c->rejected_malformed), U(c->error_frames), U(c->error_frames_ignored),
           U(c->no_kernel_stamp), U(c->read_errors), U(c->faults_raised), U(c->faults_cleared), U(c->reopens),
           U(c->reopen_failures), U(c->health_checks));
    printf("\"can_odom\":{\"frames\":%llu,\"speeds\":%llu,\"steers\":%llu,\"yaw_rates\":%llu,\"ignored_id\":%llu,"
           "\"rejected_length\":%llu,\"rejected_range\":%llu,\"rejected_unpack\":%llu,"
           "\"speeds_without_steer\":%llu,\"samples\":%llu}}\n",
           U(o->frames), U(o->speeds), U(o->steers), U(o->yaw_rates), U(o->ignored_id), U(o->rejected_length),
           U(o->rejected_range), U(o->rejected_unpack), U(o->speeds_without_steer), U(o->samples));
    fflush(stdout);
}

/* Which counter a frame moved: the per-frame verdict the test checks. */
static const char *verdict(const cs_can_counters_t *b, const cs_can_counters_t *a, bool sample) {
    if (sample) return "sample";
    if (a->rejected_length != b->rejected_length) return "rejected_length";
    if (a->rejected_range != b->rejected_range) return "rejected_range";
    if (a->rejected_unpack != b->rejected_unpack) return "rejected_unpack";
    if (a->ignored_id != b->ignored_id) return "ignored_id";
    if (a->speeds_without_steer != b->speeds_without_steer) return "speeds_without_steer";
    if (a->steers != b->steers) return "steer";
    if (a->yaw_rates != b->yaw_rates) return "yaw_rate";
    return "other";
}

static bool parse_long(const char *v, long lo, long hi, long *out) {
    if (v == NULL || *v == 0) return false;
    char *end;
    errno = 0;
    long x = strtol(v, &end, 10);
    if (errno != 0 || *end != 0 || x < lo || x > hi) return false;
    *out = x;
    return true;
}

static int usage(void) {
    fprintf(stderr, "usage: socketcan_probe IFACE N [--timeout-ms T] [--health-ms H] [--silence-ms S] "
                    "[--rcvbuf BYTES] [--hold-ms H] [--err-mask MASK] [--no-yaw-rate]\n");
    return 2;
}

static cs_socketcan_t g_can;
static cs_can_odom_t g_odom;

int main(int argc, char **argv) {
    if (argc < 3) return usage();
    const char *ifname = argv[1];
    long n_want = 0, timeout_ms = 10000, health_ms = 100, silence_ms = 0, rcvbuf = 0, hold_ms = 0, err_mask = 0;
    bool use_yaw = true;
    if (!parse_long(argv[2], 0, 1000000000L, &n_want)) return usage();
    for (int i = 3; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        long *dst = NULL;
        if (strcmp(a, "--no-yaw-rate") == 0) {
            use_yaw = false;
            continue;
        } else if (strcmp(a, "--timeout-ms") == 0)
            dst = &timeout_ms;
        else if (strcmp(a, "--health-ms") == 0)
            dst = &health_ms;
        else if (strcmp(a, "--silence-ms") == 0)
            dst = &silence_ms;
        else if (strcmp(a, "--rcvbuf") == 0)
            dst = &rcvbuf;
        else if (strcmp(a, "--hold-ms") == 0)
            dst = &hold_ms;
        else if (strcmp(a, "--err-mask") == 0)
            dst = &err_mask;
        else
            return usage();
        if (dst == &err_mask) {
            char *end;
            errno = 0;
            unsigned long m = v != NULL ? strtoul(v, &end, 0) : 0;
            if (v == NULL || *v == 0 || *end != 0 || errno != 0 || m > 0x1FFFFFFFul) return usage();
            err_mask = (long)m;
        } else if (!parse_long(v, 0, 86400000L, dst)) {
            return usage();
        }
        i++;
    }

    uint32_t ids[CS_SOCKETCAN_MAX_IDS];
    uint32_t n_ids = cs_can_odom_ids(ids, CS_SOCKETCAN_MAX_IDS);
    cs_socketcan_opts_t opts = cs_socketcan_defaults();
    opts.health_period_us = (int64_t)health_ms * 1000;
    opts.silence_timeout_us = (int64_t)silence_ms * 1000;
    opts.rcvbuf_bytes = (int)rcvbuf;
    opts.err_mask = (uint32_t)err_mask;
    char err[256];
    if (cs_socketcan_open_opts(&g_can, ifname, ids, n_ids, &opts, err, sizeof err) != CS_OK) {
        printf("{\"event\":\"open_failed\",\"error\":");
        json_str(err);
        printf("}\n");
        fflush(stdout);
        fprintf(stderr, "socketcan_probe: %s\n", err);
        return 2;
    }
    cs_can_odom_init(&g_odom, use_yaw);
    printf("{\"event\":\"open\",\"iface\":");
    json_str(ifname);
    printf(",\"fd\":%d,\"ifindex\":%d,\"fault\":%u,\"ids\":[", cs_socketcan_fd(&g_can), g_can.ifindex,
           (unsigned)g_can.fault);
    for (uint32_t i = 0; i < n_ids; i++)
        printf("%s%u", i ? "," : "", (unsigned)ids[i]);
    printf("]}\n");
    fflush(stdout);

    g_counting = 1; /* from here to the end line: no heap, in the adapter, the decoder or the probe */
    if (hold_ms > 0) {
        struct timespec hold = {.tv_sec = hold_ms / 1000, .tv_nsec = (hold_ms % 1000) * 1000000L};
        while (nanosleep(&hold, &hold) != 0 && errno == EINTR) {
        }
        printf("{\"event\":\"hold_done\"}\n");
        fflush(stdout);
    }
    uint32_t last_fault = g_can.fault;
    if (last_fault != 0) print_health(&g_can);
    const int64_t deadline = mono_us() + (int64_t)timeout_ms * 1000;
    uint64_t got = 0;
    while (got < (uint64_t)n_want) {
        int64_t now = mono_us();
        if (now >= deadline) break;
        struct pollfd p = {.fd = cs_socketcan_fd(&g_can), .events = POLLIN, .revents = 0};
        int wait_ms = (int)((deadline - now) / 1000);
        if (wait_ms > 10) wait_ms = 10; /* health is polled at least every 10 ms */
        int pr = poll(&p, 1, wait_ms);
        if (pr < 0 && errno != EINTR) {
            perror("socketcan_probe: poll");
            break;
        }
        if (pr > 0) {
            for (;;) { /* drain: POLLIN and POLLERR both mean "read now" */
                cs_can_rx_t rx;
                int r = cs_socketcan_read(&g_can, &rx);
                if (r < 0) {
                    printf("{\"event\":\"read_error\",\"errno\":%d,\"error\":", g_can.fault_errno);
                    json_str(strerror(g_can.fault_errno));
                    printf("}\n");
                    fflush(stdout);
                    break;
                }
                if (r == 0) break;
                got++;
                cs_can_counters_t before = g_odom.counters;
                cs_odom_sample_t smp;
                bool have = !rx.is_error && cs_can_odom_frame(&g_odom, rx.id, rx.data, rx.len, rx.stamp_us, &smp);
                printf("{\"event\":\"frame\",\"stamp_us\":%lld,\"id\":%u,\"len\":%u,\"error_frame\":%s,\"data\":\"",
                       (long long)rx.stamp_us, (unsigned)rx.id, (unsigned)rx.len, rx.is_error ? "true" : "false");
                for (unsigned i = 0; i < rx.len; i++)
                    printf("%02x", rx.data[i]);
                printf("\",\"result\":\"%s\",\"sample\":",
                       rx.is_error ? "error_frame" : verdict(&before, &g_odom.counters, have));
                if (have) {
                    printf("{\"stamp_us\":%lld,\"fl_radps\":%.17g,\"fr_radps\":%.17g,\"rl_radps\":%.17g,"
                           "\"rr_radps\":%.17g,\"steer_rad\":%.17g,\"has_yaw_rate\":%s,\"yaw_rate_radps\":%.17g}",
                           (long long)smp.stamp_us, smp.wheel_fl_radps, smp.wheel_fr_radps, smp.wheel_rl_radps,
                           smp.wheel_rr_radps, smp.steer_rad, smp.has_yaw_rate ? "true" : "false", smp.yaw_rate_radps);
                } else {
                    printf("null");
                }
                printf(",\"steer_rad\":%.17g,\"yaw_rate_radps\":%.17g}\n", g_odom.steer_rad, g_odom.yaw_rate_radps);
                fflush(stdout);
                if (got >= (uint64_t)n_want) break;
            }
        }
        uint32_t f = cs_socketcan_poll_health(&g_can, mono_us());
        if (f != last_fault) {
            last_fault = f;
            print_health(&g_can);
        }
    }
    bool complete = got >= (uint64_t)n_want;
    print_end(&g_can, &g_odom, got, complete);
    cs_socketcan_close(&g_can);
    return complete ? 0 : 1;
}
