#define _GNU_SOURCE /* SOCK_NONBLOCK, struct ifreq, CMSG_*, dup3 */
#include "cs_socketcan.h"

#include <errno.h>
#include <fcntl.h>
#include <net/if.h>
#include <net/if_arp.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

#ifndef SO_RXQ_OVFL
#define SO_RXQ_OVFL 40
#endif

_Static_assert(CS_SOCKETCAN_IFNAME_LEN == IFNAMSIZ, "CS_SOCKETCAN_IFNAME_LEN must equal IFNAMSIZ");

/* A control buffer large enough for a nanosecond stamp, a microsecond stamp and the drop counter. */
#define CS_CMSG_LEN \
    (CMSG_SPACE(sizeof(struct timespec)) + CMSG_SPACE(sizeof(struct timeval)) + CMSG_SPACE(sizeof(uint32_t)) + 64u)

cs_socketcan_opts_t cs_socketcan_defaults(void) {
    cs_socketcan_opts_t o;
    memset(&o, 0, sizeof o);
    o.health_period_us = 100000;
    o.silence_timeout_us = 0;
    o.err_mask = 0;
    o.rcvbuf_bytes = 0;
    return o;
}

const char *cs_socketcan_fault_name(uint32_t bit) {
    switch (bit) {
    case CS_SOCKETCAN_FAULT_DOWN: return "down";
    case CS_SOCKETCAN_FAULT_GONE: return "gone";
    case CS_SOCKETCAN_FAULT_SOCKET: return "socket";
    case CS_SOCKETCAN_FAULT_SILENT: return "silent";
    default: return "?";
    }
}

static void set_err(char *err, size_t err_len, const char *fmt_a, const char *a, const char *b) {
    if (err != NULL && err_len > 0) {
        snprintf(err, err_len, fmt_a, a, b);
    }
}

static void raise_fault(cs_socketcan_t *s, uint32_t bits, int err_no) {
    if (s->fault == 0) {
        s->counters.faults_raised++;
    }
    s->fault |= bits;
    if (err_no != 0) {
        s->fault_errno = err_no;
    }
}

static void clear_fault(cs_socketcan_t *s, uint32_t bits) {
    if ((s->fault & bits) == 0) {
        return;
    }
    s->fault &= ~bits;
    if (s->fault == 0) {
        s->counters.faults_cleared++;
        s->fault_errno = 0;
    }
}

static void ifreq_for(struct ifreq *ifr, const char *ifname) {
    memset(ifr, 0, sizeof *ifr);
    memcpy(ifr->ifr_name, ifname, strnlen(ifname, IFNAMSIZ - 1));
}

/* The interface's index, after checking that it exists and is a CAN interface. False with err filled
 * and *err_no set. */
static bool find_interface(const cs_socketcan_t *s, int fd, int *ifindex_out, int *err_no, char *err, size_t err_len) {
    struct ifreq ifr;
    ifreq_for(&ifr, s->ifname);
    if (ioctl(fd, SIOCGIFINDEX, &ifr) < 0) {
        *err_no = errno;
        if (*err_no == ENODEV || *err_no == ENXIO) {
            set_err(err, err_len, "%s: no such interface (%s)", s->ifname, strerror(*err_no));
        } else {
            set_err(err, err_len, "%s: SIOCGIFINDEX failed (%s)", s->ifname, strerror(*err_no));
        }
        return false;
    }
    int ifindex = ifr.ifr_ifindex;
    ifreq_for(&ifr, s->ifname);
    if (ioctl(fd, SIOCGIFHWADDR, &ifr) == 0 && ifr.ifr_hwaddr.sa_family != ARPHRD_CAN) {
        *err_no = ENODEV;
        set_err(err, err_len, "%s: not a CAN interface%s", s->ifname, " (its hardware type is not ARPHRD_CAN)");
        return false;
    }
    *ifindex_out = ifindex;
    return true;
}

/* The id filters, error-frame mask, CAN FD, kernel stamps, the drop counter and the receive buffer.
 * False with err filled and *err_no set. */
static bool set_options(const cs_socketcan_t *s, int fd, int *err_no, char *err, size_t err_len) {
    struct can_filter filters[CS_SOCKETCAN_MAX_IDS];
    for (uint32_t i = 0; i < s->n_ids; i++) {
        /* Exactly this 11-bit id, data frames only: the EFF and RTR flags are part of the match. */
        filters[i].can_id = s->ids[i];
        filters[i].can_mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG;
    }
    const int one = 1;
    can_err_mask_t err_mask = s->opts.err_mask & CAN_ERR_MASK;
    const char *what = NULL;
    if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters, (socklen_t)(s->n_ids * sizeof filters[0])) < 0) {
        what = "CAN_RAW_FILTER";
    } else if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask) < 0) {
        what = "CAN_RAW_ERR_FILTER";
    } else if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &one, sizeof one) < 0) {
        /* A kernel without CAN FD: FD frames cannot arrive at all, nothing to count. Go on. */
        what = NULL;
    }
    if (what == NULL && setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one) < 0 &&
        setsockopt(fd, SOL_SOCKET, SO_TIMESTAMP, &one, sizeof one) < 0) {
        what = "SO_TIMESTAMPNS/SO_TIMESTAMP";
    }
    if (what == NULL && setsockopt(fd, SOL_SOCKET, SO_RXQ_OVFL, &one, sizeof one) < 0) {
        what = "SO_RXQ_OVFL";
    }
    if (what == NULL && s->opts.rcvbuf_bytes > 0 &&
        setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &s->opts.rcvbuf_bytes, sizeof s->opts.rcvbuf_bytes) < 0) {
        what = "SO_RCVBUF";
    }
    if (what != NULL) {
        *err_no = errno;
        if (err != NULL && err_len > 0) {
            snprintf(err, err_len, "%s: setsockopt(%s) failed (%s)", s->ifname, what, strerror(*err_no));
        }
        return false;
    }
    return true;
}

static bool bind_to(const cs_socketcan_t *s, int fd, int ifindex, int *err_no, char *err, size_t err_len) {
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifindex;
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) < 0) {
        *err_no = errno;
        set_err(err, err_len, "%s: bind failed (%s)", s->ifname, strerror(*err_no));
        return false;
    }
    return true;
}

/* Whether the interface is IFF_UP and IFF_RUNNING (false when the flags cannot be read). */
static bool interface_up(const cs_socketcan_t *s, int fd) {
    struct ifreq ifr;
    ifreq_for(&ifr, s->ifname);
    bool up = false;
    if (ioctl(fd, SIOCGIFFLAGS, &ifr) == 0) {
        up = (ifr.ifr_flags & IFF_UP) != 0 && (ifr.ifr_flags & IFF_RUNNING) != 0;
    }
    return up;
}

/* Creates, configures and binds one socket. Returns the descriptor, or -1 with err filled and *err_no
 * set. *ifindex_out gets the interface's index, *up_out whether it is IFF_UP and IFF_RUNNING. */
static int open_socket(const cs_socketcan_t *s, int *ifindex_out, bool *up_out, int *err_no, char *err,
                       size_t err_len) {
    int fd = socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW);
    if (fd < 0) {
        *err_no = errno;
        set_err(err, err_len, "SocketCAN unavailable: socket(PF_CAN, SOCK_RAW, CAN_RAW): %s%s", strerror(*err_no),
                *err_no == EAFNOSUPPORT ? " (this kernel has no CAN support: load the can and can_raw modules, "
                                          "or run inside scripts/vm-run.sh)"
                                        : "");
        return -1;
    }
    int ifindex = 0;
    if (!find_interface(s, fd, &ifindex, err_no, err, err_len) || !set_options(s, fd, err_no, err, err_len) ||
        !bind_to(s, fd, ifindex, err_no, err, err_len)) {
        goto fail;
    }
    *ifindex_out = ifindex;
    *up_out = interface_up(s, fd);
    return fd;
fail:
    close(fd);
    return -1;
}

cs_status_t cs_socketcan_open(cs_socketcan_t *s, const char *ifname, const uint32_t *ids, uint32_t n_ids, char *err,
                              size_t err_len) {
    cs_socketcan_opts_t o = cs_socketcan_defaults();
    return cs_socketcan_open_opts(s, ifname, ids, n_ids, &o, err, err_len);
}

cs_status_t cs_socketcan_open_opts(cs_socketcan_t *s, const char *ifname, const uint32_t *ids, uint32_t n_ids,
                                   const cs_socketcan_opts_t *opts, char *err, size_t err_len) {
    if (err != NULL && err_len > 0) {
        err[0] = 0;
    }
    if (s == NULL) {
        return CS_E_ARG;
    }
    memset(s, 0, sizeof *s);
    s->fd = -1;
    if (ifname == NULL || ifname[0] == 0 || strnlen(ifname, IFNAMSIZ) >= IFNAMSIZ) {
        set_err(err, err_len, "%s: interface name must be 1..15 characters%s", ifname == NULL ? "(null)" : ifname, "");
        return CS_E_ARG;
    }
    memcpy(s->ifname, ifname, strlen(ifname) + 1);
    if (ids == NULL || n_ids == 0 || n_ids > CS_SOCKETCAN_MAX_IDS) {
        if (err != NULL && err_len > 0) {
            snprintf(err, err_len, "%s: %u CAN ids given, expected 1..%u", ifname, (unsigned)n_ids,
                     (unsigned)CS_SOCKETCAN_MAX_IDS);
        }
        return CS_E_ARG;
    }
    for (uint32_t i = 0; i < n_ids; i++) {
        if (ids[i] > CAN_SFF_MASK) {
            if (err != NULL && err_len > 0) {
                snprintf(err, err_len, "%s: CAN id 0x%X is not a standard 11-bit id", ifname, (unsigned)ids[i]);
            }
            return CS_E_ARG;
        }
        s->ids[i] = ids[i];
    }
    s->n_ids = n_ids;
    s->opts = opts != NULL ? *opts : cs_socketcan_defaults();
    if (s->opts.health_period_us < 0 || s->opts.silence_timeout_us < 0) {
        set_err(err, err_len, "%s: negative health period or silence timeout%s", ifname, "");
        return CS_E_ARG;
    }
    int ifindex = 0, err_no = 0;
    bool up = false;
    int fd = open_socket(s, &ifindex, &up, &err_no, err, err_len);
    if (fd < 0) {
        return CS_E_STATE;
    }
    s->fd = fd;
    s->ifindex = ifindex;
    if (!up) {
        raise_fault(s, CS_SOCKETCAN_FAULT_DOWN, ENETDOWN);
    }
    return CS_OK;
}

void cs_socketcan_close(cs_socketcan_t *s) {
    if (s != NULL && s->fd >= 0) {
        close(s->fd);
        s->fd = -1;
    }
}

int cs_socketcan_fd(const cs_socketcan_t *s) {
    return s != NULL ? s->fd : -1;
}

bool cs_socketcan_faulted(const cs_socketcan_t *s) {
    return s == NULL || s->fd < 0 || s->fault != 0;
}

const cs_socketcan_counters_t *cs_socketcan_counters(const cs_socketcan_t *s) {
    return &s->counters;
}

static void read_error(cs_socketcan_t *s, int err_no) {
    s->counters.read_errors++;
    s->check_now = true;
    if (err_no == ENETDOWN) {
        raise_fault(s, CS_SOCKETCAN_FAULT_DOWN, err_no);
    } else if (err_no == ENODEV || err_no == ENXIO) {
        /* The interface was unregistered: the kernel unbound the socket and dropped its filters. */
        s->need_reopen = true;
        raise_fault(s, CS_SOCKETCAN_FAULT_GONE, err_no);
    } else {
        s->need_reopen = true;
        raise_fault(s, CS_SOCKETCAN_FAULT_SOCKET, err_no);
    }
}

static int64_t timespec_us(const struct timespec *ts) {
    return (int64_t)ts->tv_sec * 1000000 + (int64_t)(ts->tv_nsec / 1000);
}

static int64_t realtime_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return timespec_us(&ts);
}

/* One received datagram: the frame, its control messages and the header that points at both. */
typedef struct {
    struct canfd_frame frame;
    _Alignas(struct cmsghdr) char ctrl[CS_CMSG_LEN]; /* aligned as the control messages in it */
    struct iovec iov;
    struct sockaddr_can from;
    struct msghdr msg;
} rx_msg_t;

static void rx_msg_prepare(rx_msg_t *m) {
    m->iov = (struct iovec){.iov_base = &m->frame, .iov_len = sizeof m->frame};
    memset(&m->msg, 0, sizeof m->msg);
    m->msg.msg_name = &m->from;
    m->msg.msg_namelen = sizeof m->from;
    m->msg.msg_iov = &m->iov;
    m->msg.msg_iovlen = 1;
    m->msg.msg_control = m->ctrl;
    m->msg.msg_controllen = sizeof m->ctrl;
}

/* The kernel's receive stamp from the control messages (the clock's now, counted, when it gave none);
 * also counts the frames the kernel dropped since the last datagram. */
static int64_t rx_stamp_us(cs_socketcan_t *s, struct msghdr *msg) {
    int64_t stamp_us = 0;
    bool have_stamp = false;
    for (struct cmsghdr *c = CMSG_FIRSTHDR(msg); c != NULL; c = CMSG_NXTHDR(msg, c)) {
        if (c->cmsg_level != SOL_SOCKET) {
            continue;
        }
        if (c->cmsg_type == SCM_TIMESTAMPNS) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(c), sizeof ts);
            stamp_us = timespec_us(&ts);
            have_stamp = true;
        } else if (c->cmsg_type == SCM_TIMESTAMP) {
            struct timeval tv;
            memcpy(&tv, CMSG_DATA(c), sizeof tv);
            stamp_us = (int64_t)tv.tv_sec * 1000000 + (int64_t)tv.tv_usec;
            have_stamp = true;
        } else if (c->cmsg_type == SO_RXQ_OVFL) {
            uint32_t ovfl;
            memcpy(&ovfl, CMSG_DATA(c), sizeof ovfl);
            if (s->have_ovfl) {
                s->counters.dropped += (uint32_t)(ovfl - s->last_ovfl); /* modulo 2^32, as the kernel's */
            } else {
                s->counters.dropped += ovfl; /* drops before the first frame on this socket */
                s->have_ovfl = true;
            }
            s->last_ovfl = ovfl;
        }
    }
    if (!have_stamp) {
        stamp_us = realtime_us();
        s->counters.no_kernel_stamp++;
    }
    return stamp_us;
}

static void rx_fill(cs_can_rx_t *out, uint32_t id, bool is_error, const struct canfd_frame *frame, int64_t stamp_us) {
    memset(out, 0, sizeof *out);
    out->id = id;
    out->is_error = is_error;
    out->len = frame->len;
    memcpy(out->data, frame->data, frame->len);
    out->stamp_us = stamp_us;
}

/* A datagram of n bytes into *out: 1 when it is a frame the caller takes (a classic data frame, or an
 * error frame when err_mask asks for them), 0 when it is rejected (counted by why). */
static int rx_accept(cs_socketcan_t *s, const rx_msg_t *m, ssize_t n, int64_t stamp_us, cs_can_rx_t *out) {
    const struct canfd_frame *frame = &m->frame;
    if ((size_t)n == CANFD_MTU) {
        s->counters.rejected_fd++;
        return 0;
    }
    if ((size_t)n != CAN_MTU || (m->msg.msg_flags & MSG_TRUNC) != 0 || frame->len > CAN_MAX_DLEN) {
        s->counters.rejected_malformed++;
        return 0;
    }
    if ((frame->can_id & CAN_ERR_FLAG) != 0) {
        if (s->opts.err_mask == 0) {
            s->counters.error_frames_ignored++;
            return 0;
        }
        rx_fill(out, frame->can_id & CAN_ERR_MASK, true, frame, stamp_us);
        s->counters.error_frames++;
        return 1;
    }
    if ((frame->can_id & CAN_RTR_FLAG) != 0) {
        s->counters.rejected_remote++;
        return 0;
    }
    if ((frame->can_id & CAN_EFF_FLAG) != 0) {
        s->counters.rejected_extended++;
        return 0;
    }
    rx_fill(out, frame->can_id & CAN_SFF_MASK, false, frame, stamp_us);
    s->counters.frames++;
    return 1;
}

int cs_socketcan_read(cs_socketcan_t *s, cs_can_rx_t *out) {
    if (s == NULL || out == NULL || s->fd < 0) {
        return CS_E_ARG;
    }
    for (uint32_t burst = 0; burst < CS_SOCKETCAN_READ_BURST; burst++) {
        rx_msg_t m;
        rx_msg_prepare(&m);
        ssize_t n = recvmsg(s->fd, &m.msg, MSG_DONTWAIT);
        if (n < 0) {
            int e = errno;
            if (e == EINTR) {
                continue;
            }
            if (e == EAGAIN || e == EWOULDBLOCK) {
                return 0;
            }
            read_error(s, e);
            return CS_E_STATE;
        }
        s->counters.rx_total++;
        int64_t stamp_us = rx_stamp_us(s, &m.msg);
        if (rx_accept(s, &m, n, stamp_us, out) == 1) {
            return 1;
        }
    }
    return 0; /* a burst of rejected frames: more may be queued, poll() will say so */
}

/* Re-creates the socket on the same descriptor number. Returns true on success. */
static bool reopen(cs_socketcan_t *s) {
    int ifindex = 0, err_no = 0;
    bool up = false;
    int fd = open_socket(s, &ifindex, &up, &err_no, NULL, 0);
    if (fd < 0) {
        s->counters.reopen_failures++;
        raise_fault(s, CS_SOCKETCAN_FAULT_SOCKET, err_no);
        return false;
    }
    if (dup3(fd, s->fd, O_CLOEXEC) < 0) {
        err_no = errno;
        close(fd);
        s->counters.reopen_failures++;
        raise_fault(s, CS_SOCKETCAN_FAULT_SOCKET, err_no);
        return false;
    }
    close(fd);
    s->ifindex = ifindex;
    s->have_ovfl = false; /* a new socket: its drop counter starts again at zero */
    s->need_reopen = false;
    s->counters.reopens++;
    return true;
}

static void check_interface(cs_socketcan_t *s) {
    s->counters.health_checks++;
    struct ifreq ifr;
    ifreq_for(&ifr, s->ifname);
    if (ioctl(s->fd, SIOCGIFINDEX, &ifr) < 0) {
        int e = errno;
        if (e == ENODEV || e == ENXIO) {
            clear_fault(s, CS_SOCKETCAN_FAULT_DOWN);
            raise_fault(s, CS_SOCKETCAN_FAULT_GONE, e);
        } else {
            raise_fault(s, CS_SOCKETCAN_FAULT_SOCKET, e);
        }
        return;
    }
    int ifindex = ifr.ifr_ifindex;
    ifreq_for(&ifr, s->ifname);
    if (ioctl(s->fd, SIOCGIFFLAGS, &ifr) < 0) {
        raise_fault(s, CS_SOCKETCAN_FAULT_SOCKET, errno);
        return;
    }
    if ((ifr.ifr_flags & IFF_UP) == 0 || (ifr.ifr_flags & IFF_RUNNING) == 0) {
        clear_fault(s, CS_SOCKETCAN_FAULT_GONE);
        raise_fault(s, CS_SOCKETCAN_FAULT_DOWN, ENETDOWN);
        return;
    }
    /* Up and running. Is our socket still bound to it? The kernel unbinds on unregister (a deleted and
     * re-created interface has a new index and the old socket lost its filters). */
    struct sockaddr_can bound;
    socklen_t blen = sizeof bound;
    memset(&bound, 0, sizeof bound);
    bool still_bound = getsockname(s->fd, (struct sockaddr *)&bound, &blen) == 0 && bound.can_ifindex == ifindex &&
                       ifindex == s->ifindex;
    if (s->need_reopen || !still_bound) {
        if (!reopen(s)) {
            return;
        }
    }
    clear_fault(s, CS_SOCKETCAN_FAULT_DOWN | CS_SOCKETCAN_FAULT_GONE | CS_SOCKETCAN_FAULT_SOCKET);
}

uint32_t cs_socketcan_poll_health(cs_socketcan_t *s, int64_t now_us) {
    if (s == NULL || s->fd < 0) {
        return CS_SOCKETCAN_FAULT_SOCKET;
    }
    if (!s->health_started) {
        s->health_started = true;
        s->last_traffic_us = now_us;
        s->rx_at_last_traffic = s->counters.rx_total;
        s->check_now = true;
    }
    if (s->counters.rx_total != s->rx_at_last_traffic) {
        s->rx_at_last_traffic = s->counters.rx_total;
        s->last_traffic_us = now_us;
        clear_fault(s, CS_SOCKETCAN_FAULT_SILENT);
    } else if (s->opts.silence_timeout_us > 0 && now_us - s->last_traffic_us >= s->opts.silence_timeout_us) {
        if ((s->fault & CS_SOCKETCAN_FAULT_SILENT) == 0) {
            raise_fault(s, CS_SOCKETCAN_FAULT_SILENT, 0);
        }
    }
    if (s->check_now || now_us - s->last_check_us >= s->opts.health_period_us) {
        s->check_now = false;
        s->last_check_us = now_us;
        check_interface(s);
    }
    return s->fault;
}
