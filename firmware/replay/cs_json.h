/*
 * A small strict JSON reader for the node's input files (cones.jsonl lines, meta.json): parses one
 * text into a caller-provided array of nodes (no heap), with bounded nesting. Strings are not
 * unescaped: a node points into the source text, which must outlive the nodes.
 *
 * Errors are reported with the byte offset and a reason; nothing is asserted on the input.
 */
#ifndef CONESLAM_FW_CS_JSON_H
#define CONESLAM_FW_CS_JSON_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef enum {
    CS_JSON_NULL = 0,
    CS_JSON_BOOL,
    CS_JSON_NUMBER,
    CS_JSON_STRING,
    CS_JSON_ARRAY,
    CS_JSON_OBJECT
} cs_json_type_t;

typedef struct {
    cs_json_type_t type;
    uint32_t start; /* value text: [start, end) in the source; strings without the quotes */
    uint32_t end;
    uint32_t key_start; /* for members of an object: the key, without quotes */
    uint32_t key_end;
    int32_t first_child; /* arrays and objects */
    int32_t next_sibling;
    uint32_t n_children;
    bool bool_value;
} cs_json_node_t;

typedef struct {
    const char *text;
    size_t len;
    cs_json_node_t *nodes;
    uint32_t cap;
    uint32_t n;
    size_t err_offset;
    const char *err; /* static reason, or NULL */
} cs_json_doc_t;

#define CS_JSON_MAX_DEPTH 16

/* Parses text[0..len) as exactly one JSON value (surrounding white space allowed). */
bool cs_json_parse(cs_json_doc_t *doc, const char *text, size_t len, cs_json_node_t *nodes, uint32_t cap);

/* Member of an object node by key, or -1. */
int32_t cs_json_get(const cs_json_doc_t *doc, int32_t object, const char *key);
/* Number value as double (strtod on the token; JSON's grammar was checked already). */
bool cs_json_number(const cs_json_doc_t *doc, int32_t node, double *out);
/* A number as exact integer microseconds from a value in seconds ("1702570000.123456"): decimal
 * arithmetic, no binary rounding of the seconds; digits beyond the sixth decimal are rounded. */
bool cs_json_time_us(const cs_json_doc_t *doc, int32_t node, int64_t *out_us);
/* String node equals s (no escapes in the node). */
bool cs_json_str_eq(const cs_json_doc_t *doc, int32_t node, const char *s);

/* Exact decimal seconds -> microseconds, for any "[-]int[.frac]" text of length len. */
bool cs_parse_seconds_us(const char *s, size_t len, int64_t *out_us);

#endif
