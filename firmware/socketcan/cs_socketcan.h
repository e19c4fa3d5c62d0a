/*
 * SocketCAN adapter: one raw CAN socket (PF_CAN, SOCK_RAW, CAN_RAW) bound to one interface, with
 * kernel filters for exactly the standard ids the node decodes, kernel receive timestamps and the
 * kernel's drop counter. Frames come out as cs_can_rx_t; decoding is cs_can_odom's job.
 *
 * Contract
 * - Open fails with a clear message in err ("can0: no such interface (No such device)", "SocketCAN
 *   unavailable: socket(PF_CAN, SOCK_RAW, CAN_RAW): Address family not supported by protocol", ...).
 *   An interface that exists but is down at open is NOT an error: open succeeds with the DOWN fault
 *   raised, and it clears when the interface comes up (the car's can0 may come up after the node).
 * - Reads never block. cs_socketcan_read() returns 1 (a classic data frame in *out), 0 (nothing queued)
 *   or a negative cs_status_t (a socket error: the fault bits say which; keep calling
 *   cs_socketcan_poll_health()). CAN FD frames are read (CAN_RAW_FD_FRAMES is on, so they are not
 *   silently dropped by the kernel), rejected and counted; remote and extended frames are filtered by
 *   the kernel and counted if one slips through. Error frames are filtered by the kernel unless
 *   cs_socketcan_opts_t.err_mask asks for them; then they are returned with is_error set.
 * - Stamps are the kernel's receive time (SO_TIMESTAMPNS, CLOCK_REALTIME) in microseconds, the clock
 *   docs/formats.md ("Stamps and clocks") gives for live CAN. A frame without a kernel stamp (should not happen) is stamped with
 *   clock_gettime(CLOCK_REALTIME) and counted in no_kernel_stamp.
 * - The kernel's cumulative drop count (SO_RXQ_OVFL) arrives with each frame; the growth since the last
 *   frame is added to counters.dropped (frames lost because the socket's queue was full).
 * - Health: a read error ENETDOWN (interface went down), ENODEV/ENXIO (interface went away) or any other
 *   error raises a fault bit at once. cs_socketcan_poll_health() re-checks the interface (SIOCGIFINDEX,
 *   SIOCGIFFLAGS: IFF_UP and IFF_RUNNING) every health_period_us (at once after a read error), raises
 *   DOWN/GONE, and when the interface is back clears them, re-opening the socket when the kernel has
 *   unbound it (interface deleted and re-created). A re-open keeps the same descriptor number (dup2),
 *   so a poll() set built from cs_socketcan_fd() stays valid. With silence_timeout_us > 0, no frame at
 *   all for that long raises SILENT; the next frame clears it.
 * - Not thread-safe: one thread owns a cs_socketcan_t. No heap: open, read and health use only the
 *   caller's struct and the stack. Linux only (it compiles everywhere glibc/musl has <linux/can.h>).
 */
#ifndef CONESLAM_FW_CS_SOCKETCAN_H
#define CONESLAM_FW_CS_SOCKETCAN_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "coneslam/cs_types.h"

#ifndef CS_SOCKETCAN_MAX_IDS
#define CS_SOCKETCAN_MAX_IDS 32u /* kernel filters per socket */
#endif
_Static_assert(CS_SOCKETCAN_MAX_IDS >= 1u && CS_SOCKETCAN_MAX_IDS <= 512u, "CS_SOCKETCAN_MAX_IDS out of range");

#define CS_SOCKETCAN_IFNAME_LEN 16u /* IFNAMSIZ, including the terminating NUL */
#define CS_SOCKETCAN_READ_BURST 64u /* rejected frames skipped per read call before it returns 0 */

/* Fault bits (cs_socketcan_t.fault). Zero: healthy. */
enum {
    CS_SOCKETCAN_FAULT_DOWN = 1u << 0,   /* interface exists but is not IFF_UP and IFF_RUNNING (or ENETDOWN) */
    CS_SOCKETCAN_FAULT_GONE = 1u << 1,   /* interface does not exist (ENODEV / ENXIO) */
    CS_SOCKETCAN_FAULT_SOCKET = 1u << 2, /* another socket error, or a failed re-open */
    CS_SOCKETCAN_FAULT_SILENT = 1u << 3  /* no frame for silence_timeout_us */
};

typedef struct {
    uint32_t id;   /* 11-bit id; for an error frame the CAN_ERR_* class bits (without CAN_ERR_FLAG) */
    uint8_t len;   /* 0..8 */
    bool is_error; /* an error frame (only when opts.err_mask asked for them) */
    uint8_t data[8];
    int64_t stamp_us; /* kernel receive time, CLOCK_REALTIME, microseconds */
} cs_can_rx_t;

typedef struct {
    int64_t health_period_us;   /* interface re-check period in cs_socketcan_poll_health; default 100 ms */
    int64_t silence_timeout_us; /* no frame for this long -> SILENT; 0 (default) disables */
    uint32_t err_mask;          /* CAN_ERR_* classes to receive as error frames; 0 (default): none */
    int rcvbuf_bytes;           /* SO_RCVBUF; 0 (default): the kernel's default */
} cs_socketcan_opts_t;

typedef struct {
    uint64_t frames;               /* classic data frames returned by cs_socketcan_read */
    uint64_t rx_total;             /* everything the socket delivered, accepted or not */
    uint64_t dropped;              /* lost in the kernel: receive queue full (SO_RXQ_OVFL deltas) */
    uint64_t rejected_fd;          /* CAN FD frames */
    uint64_t rejected_remote;      /* RTR frames (the kernel filter should keep them out) */
    uint64_t rejected_extended;    /* 29-bit ids (the kernel filter should keep them out) */
    uint64_t rejected_malformed;   /* a read that is not a whole CAN frame, or a DLC over 8 */
    uint64_t error_frames;         /* error frames returned (err_mask set) */
    uint64_t error_frames_ignored; /* error frames that arrived without being asked for */
    uint64_t no_kernel_stamp;      /* stamped in user space instead */
    uint64_t read_errors;          /* recvmsg failures other than EAGAIN/EINTR */
    uint64_t faults_raised;        /* transitions healthy -> faulted */
    uint64_t faults_cleared;       /* transitions faulted -> healthy */
    uint64_t reopens;              /* socket re-created after the kernel unbound it */
    uint64_t reopen_failures;
    uint64_t health_checks; /* interface flag checks done */
} cs_socketcan_counters_t;

typedef struct {
    int fd;      /* -1 when closed */
    int ifindex; /* the index the socket was bound to */
    char ifname[CS_SOCKETCAN_IFNAME_LEN];
    uint32_t ids[CS_SOCKETCAN_MAX_IDS];
    uint32_t n_ids;
    cs_socketcan_opts_t opts;
    uint32_t fault;   /* CS_SOCKETCAN_FAULT_* bits */
    int fault_errno;  /* the errno behind the newest fault bit (0 when none) */
    bool check_now;   /* a read error asks poll_health to re-check at once */
    bool need_reopen; /* the kernel unbound the socket: re-create it when the interface is back */
    bool have_ovfl;
    uint32_t last_ovfl;      /* the kernel's cumulative drop count at the last frame */
    int64_t last_check_us;   /* poll_health's clock */
    int64_t last_traffic_us; /* poll_health's clock, when rx_total last grew */
    uint64_t rx_at_last_traffic;
    bool health_started;
    cs_socketcan_counters_t counters;
} cs_socketcan_t;

/* Defaults as documented on cs_socketcan_opts_t. */
cs_socketcan_opts_t cs_socketcan_defaults(void);

/* Opens, filters and binds with the default options. ids: standard (11-bit) ids, 1..CS_SOCKETCAN_MAX_IDS
 * of them. On failure *s is closed (fd -1), err holds a one-line reason, and the status is CS_E_ARG (bad
 * arguments) or CS_E_STATE (the system refused: no AF_CAN, no such interface, not a CAN interface, ...). */
CS_NODISCARD cs_status_t cs_socketcan_open(cs_socketcan_t *s, const char *ifname, const uint32_t *ids, uint32_t n_ids,
                                           char *err, size_t err_len);
CS_NODISCARD cs_status_t cs_socketcan_open_opts(cs_socketcan_t *s, const char *ifname, const uint32_t *ids,
                                                uint32_t n_ids, const cs_socketcan_opts_t *opts, char *err,
                                                size_t err_len);
void cs_socketcan_close(cs_socketcan_t *s);

/* 1: a frame in *out; 0: nothing queued; negative cs_status_t: socket error (see s->fault). */
CS_NODISCARD int cs_socketcan_read(cs_socketcan_t *s, cs_can_rx_t *out);

/* The descriptor to poll() for POLLIN (stable across re-opens: a re-open dup2s onto it), or -1 when
 * closed. POLLERR on it means "call cs_socketcan_read": it returns the pending error and raises the fault. */
int cs_socketcan_fd(const cs_socketcan_t *s);

/* Re-checks the interface when due and updates the fault bits; returns them. now_us: any monotonic
 * microsecond clock (CLOCK_MONOTONIC recommended), the same one on every call. */
uint32_t cs_socketcan_poll_health(cs_socketcan_t *s, int64_t now_us);
bool cs_socketcan_faulted(const cs_socketcan_t *s);
const cs_socketcan_counters_t *cs_socketcan_counters(const cs_socketcan_t *s);
/* Short static name of one fault bit ("down", "gone", "socket", "silent"), or "?". */
const char *cs_socketcan_fault_name(uint32_t bit);

#endif
