/*
 * The map file (docs/persistence.md): a saved map or a checkpoint, as text. `#`-comment header lines
 * (`# coneslam-map v1`, then `# key = value` in a fixed order), the confirmed map as CSV with the columns
 * of the node's map.csv (id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs), and a trailer `# crc32 = xxxxxxxx`: the
 * CRC-32 (IEEE 802.3, zlib's) of every byte before the trailer line. Numbers are %.17g: a double written
 * and read back is the same double, so a round trip is exact.
 *
 * The reader is strict and bounded: lines of at most CS_MAPFILE_MAX_LINE bytes (newline included), at
 * most CS_MAPFILE_MAX_CONES cones, every key in its place exactly once, every number parsed completely
 * and range-checked (finite, within physical bounds, covariances positive semi-definite), ids unique,
 * the cone count and the checksum as declared. Any problem is a status with the line and a message;
 * nothing asserts or crashes on file data, and *out is only valid when the status is CS_MAPFILE_OK.
 *
 * Also here: the harness's track CSV (EUFS layout, docs/formats.md) read as a known map, so a layout such
 * as tracks/skidpad.csv is a start map (cones -> landmarks with a configured variance, car_start -> pose).
 *
 * No heap. No global state except the CRC table (constant). The writer and reader are reentrant; the
 * file helpers do blocking I/O (start-up, end of run, the checkpoint writer thread), never the loop.
 */
#ifndef CONESLAM_FW_CS_MAPFILE_H
#define CONESLAM_FW_CS_MAPFILE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "coneslam/cs_slam.h"

#define CS_MAPFILE_VERSION 1u
#define CS_MAPFILE_MAGIC "# coneslam-map v"
#define CS_MAPFILE_MAX_LINE 256u /* bytes of one line, its newline included */
#define CS_MAPFILE_MAX_CONES CS_MAX_LANDMARKS
#define CS_MAPFILE_MAX_HEADER_LINES 40u /* magic, keys, calibration, the CSV header */
/* The largest file the writer produces (and the reader accepts): every line at its bound. */
#define CS_MAPFILE_MAX_BYTES ((size_t)(CS_MAPFILE_MAX_HEADER_LINES + CS_MAPFILE_MAX_CONES + 1u) * CS_MAPFILE_MAX_LINE)

/* Physical bounds of the values (a file beyond them is corrupt, not a map). */
#define CS_MAPFILE_MAX_COORD_M 1e6 /* |x|, |y| */
#define CS_MAPFILE_MAX_VAR 1e6     /* variances, m^2 or rad^2 */
#define CS_MAPFILE_MAX_CALIB 1e3   /* |calibration value| */

typedef enum {
    CS_MAPFILE_KIND_MAP = 0,        /* --save-map: the map at the end of a run */
    CS_MAPFILE_KIND_CHECKPOINT = 1, /* a checkpoint of a running node */
    CS_MAPFILE_KIND_TRACK = 2       /* read from a track CSV (never written as a map file) */
} cs_mapfile_kind_t;

typedef enum {
    CS_MAPFILE_OK = 0,
    CS_MAPFILE_E_EMPTY = -1,     /* no bytes */
    CS_MAPFILE_E_MAGIC = -2,     /* not a map file (first line) */
    CS_MAPFILE_E_VERSION = -3,   /* a map file of another format version */
    CS_MAPFILE_E_TRUNCATED = -4, /* ends before its trailer (or without a final newline) */
    CS_MAPFILE_E_LINE = -5,      /* a line longer than CS_MAPFILE_MAX_LINE, a NUL or CR byte */
    CS_MAPFILE_E_SYNTAX = -6,    /* a line that is not what belongs there */
    CS_MAPFILE_E_RANGE = -7,     /* a number that does not parse completely or is out of range */
    CS_MAPFILE_E_TOO_MANY = -8,  /* more cones than CS_MAPFILE_MAX_CONES */
    CS_MAPFILE_E_DUPLICATE = -9, /* two cones with one id */
    CS_MAPFILE_E_COUNT = -10,    /* cone rows differ from the declared count */
    CS_MAPFILE_E_CHECKSUM = -11, /* CRC mismatch */
    CS_MAPFILE_E_TRAILING = -12, /* bytes after the trailer */
    CS_MAPFILE_E_TOO_BIG = -13,  /* more than CS_MAPFILE_MAX_BYTES (or the buffer's size) */
    CS_MAPFILE_E_IO = -14,       /* cannot open, read or write the file */
    CS_MAPFILE_E_ARG = -15       /* a null pointer, a buffer too small for the writer */
} cs_mapfile_status_t;

typedef struct {
    cs_mapfile_status_t status;
    uint32_t line; /* 1-based line of the problem (0: the file as a whole) */
    char msg[192];
} cs_mapfile_error_t;

typedef struct {
    cs_mapfile_kind_t kind;
    cs_time_us_t stamp_us; /* the last processed frame's stamp (checkpoint), or the run's end */
    int algorithm;         /* cs_algorithm_t, or -1: none (a track) */
    cs_mode_t mode;        /* the back-end's mode when it was written */
    uint32_t closures;     /* closures accepted (the laps closed) */
    uint32_t adoptions;    /* corrected maps adopted */
    bool have_pose;
    cs_pose_t pose;     /* the car at stamp_us (a track: its car_start) */
    double pose_cov[6]; /* xx, xy, xyaw, yy, yyaw, yawyaw (m^2, m rad, rad^2) */
    bool have_calibration;
    cs_calibration_t calibration;
    uint32_t n_cones;
    uint32_t n_skipped;                        /* writer: landmarks left out for values the reader would refuse */
    cs_landmark_t cones[CS_MAPFILE_MAX_CONES]; /* confirmed, slot order */
} cs_mapfile_t;

const char *cs_mapfile_status_str(cs_mapfile_status_t st);
const char *cs_mapfile_kind_name(cs_mapfile_kind_t kind);

/* CRC-32 (IEEE, reflected, as zlib.crc32): crc = cs_crc32(0, data, n) and chained calls. */
uint32_t cs_crc32(uint32_t crc, const void *data, size_t n);

/* Fills *out from the core: the confirmed map (cs_slam_map_next), the pose, the calibration, the
 * back-end's mode and counts. Work bounded by CS_MAX_LANDMARKS; no I/O (loop thread). */
void cs_mapfile_from_slam(const cs_slam_t *slam, cs_mapfile_kind_t kind, cs_time_us_t stamp_us, cs_mapfile_t *out);

/* Serialises m into buf[0..cap), NUL-terminated. Returns the byte count (without the NUL), or 0 when
 * cap is too small (cap >= CS_MAPFILE_MAX_BYTES always suffices). A cone or a field the reader would
 * refuse (non-finite, out of range) is not written: such cones are skipped (and not counted in the
 * file's cones; cs_mapfile_cone_valid tells them), a bad pose or calibration is written as none. No heap. */
size_t cs_mapfile_write(const cs_mapfile_t *m, char *buf, size_t cap);

/* True when the reader accepts this cone's values (finite, in range, covariance PSD, known tag). */
bool cs_mapfile_cone_valid(const cs_landmark_t *lm);

/* Parses a whole file image. verify_crc false skips only the checksum comparison (fuzzing the body);
 * the trailer must still be there. err may be NULL. */
cs_mapfile_status_t cs_mapfile_parse(const char *buf, size_t len, bool verify_crc, cs_mapfile_t *out,
                                     cs_mapfile_error_t *err);

/* Parses a track CSV (tag,x,y,direction,x_variance,y_variance,xy_covariance; header optional; one optional
 * car_start row; midpoint rows ignored): cones get ids 0..n-1, covariance the file's when it is at least
 * var_floor_m2 on the diagonal, else var_floor_m2 (EUFS tracks carry zeros). Same bounds as the map file. */
cs_mapfile_status_t cs_mapfile_parse_track_csv(const char *buf, size_t len, double var_floor_m2, cs_mapfile_t *out,
                                               cs_mapfile_error_t *err);

/* Reads path into buf (cap bytes) and parses it: a map file when it starts with the magic, else (only
 * when allow_track) a track CSV. */
cs_mapfile_status_t cs_mapfile_read_file(const char *path, char *buf, size_t cap, bool allow_track, double var_floor_m2,
                                         cs_mapfile_t *out, cs_mapfile_error_t *err);

/* Writes buf[0..n) to path atomically: path.tmp in the same directory, write, fsync, rename, fsync of
 * the directory. On failure the old file (if any) is untouched and err says why. Blocking I/O. */
bool cs_mapfile_write_atomic(const char *path, const char *buf, size_t n, char *err, size_t err_len);

/* The known map for cs_slam_load_map over m's cones (pointer into m) with its calibration. */
cs_known_map_t cs_mapfile_known_map(const cs_mapfile_t *m, cs_pose_t hint, double hint_radius_m, double hint_yaw_rad,
                                    bool keep_mapping);

#endif
