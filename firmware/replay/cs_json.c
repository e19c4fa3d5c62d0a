#include "cs_json.h"

#include <stdlib.h>
#include <string.h>

typedef struct {
    cs_json_doc_t *doc;
    size_t pos;
} parser_t;

static bool fail(parser_t *p, const char *why) {
    if (p->doc->err == NULL) {
        p->doc->err = why;
        p->doc->err_offset = p->pos;
    }
    return false;
}

static void skip_ws(parser_t *p) {
    const char *t = p->doc->text;
    while (p->pos < p->doc->len && (t[p->pos] == ' ' || t[p->pos] == '\t' || t[p->pos] == '\n' || t[p->pos] == '\r')) {
        p->pos++;
    }
}

static int32_t new_node(parser_t *p, cs_json_type_t type) {
    if (p->doc->n >= p->doc->cap) {
        fail(p, "too many values");
        return -1;
    }
    int32_t i = (int32_t)p->doc->n++;
    cs_json_node_t *n = &p->doc->nodes[i];
    memset(n, 0, sizeof *n);
    n->type = type;
    n->first_child = -1;
    n->next_sibling = -1;
    return i;
}

/* A string body starting after the opening quote; on success pos is past the closing quote. */
static bool parse_string_body(parser_t *p, uint32_t *start, uint32_t *end) {
    const char *t = p->doc->text;
    *start = (uint32_t)p->pos;
    while (p->pos < p->doc->len) {
        unsigned char c = (unsigned char)t[p->pos];
        if (c == '"') {
            *end = (uint32_t)p->pos;
            p->pos++;
            return true;
        }
        if (c < 0x20) {
            return fail(p, "control character in string");
        }
        if (c == '\\') {
            p->pos++;
            if (p->pos >= p->doc->len) {
                break;
            }
            char e = t[p->pos];
            if (e == 'u') {
                for (int k = 0; k < 4; k++) {
                    p->pos++;
                    if (p->pos >= p->doc->len || !strchr("0123456789abcdefABCDEF", t[p->pos]) || t[p->pos] == 0) {
                        return fail(p, "bad \\u escape");
                    }
                }
            } else if (!strchr("\"\\/bfnrt", e) || e == 0) {
                return fail(p, "bad escape");
            }
        }
        p->pos++;
    }
    return fail(p, "unterminated string");
}

/* Past a run of decimal digits; returns how many there were. */
static size_t skip_digits(parser_t *p) {
    const char *t = p->doc->text;
    size_t n = p->doc->len;
    size_t start = p->pos;
    while (p->pos < n && t[p->pos] >= '0' && t[p->pos] <= '9') {
        p->pos++;
    }
    return p->pos - start;
}

static bool parse_number(parser_t *p) {
    const char *t = p->doc->text;
    size_t n = p->doc->len;
    if (p->pos < n && t[p->pos] == '-') {
        p->pos++;
    }
    if (p->pos >= n) {
        return fail(p, "bad number");
    }
    if (t[p->pos] == '0') {
        p->pos++;
    } else if (t[p->pos] >= '1' && t[p->pos] <= '9') {
        (void)skip_digits(p);
    } else {
        return fail(p, "bad number");
    }
    if (p->pos < n && t[p->pos] == '.') {
        p->pos++;
        if (skip_digits(p) == 0) {
            return fail(p, "bad number");
        }
    }
    if (p->pos < n && (t[p->pos] == 'e' || t[p->pos] == 'E')) {
        p->pos++;
        if (p->pos < n && (t[p->pos] == '+' || t[p->pos] == '-')) {
            p->pos++;
        }
        if (skip_digits(p) == 0) {
            return fail(p, "bad number");
        }
    }
    return true;
}

static int32_t parse_value(parser_t *p, int depth);

static bool parse_container(parser_t *p, int32_t self, bool object, int depth) {
    const char *t = p->doc->text;
    char close = object ? '}' : ']';
    p->pos++; /* the opening bracket */
    skip_ws(p);
    int32_t last = -1;
    if (p->pos < p->doc->len && t[p->pos] == close) {
        p->pos++;
        return true;
    }
    for (;;) {
        uint32_t ks = 0, ke = 0;
        if (object) {
            skip_ws(p);
            if (p->pos >= p->doc->len || t[p->pos] != '"') {
                return fail(p, "expected a key");
            }
            p->pos++;
            if (!parse_string_body(p, &ks, &ke)) {
                return false;
            }
            skip_ws(p);
            if (p->pos >= p->doc->len || t[p->pos] != ':') {
                return fail(p, "expected ':'");
            }
            p->pos++;
        }
        int32_t child = parse_value(p, depth + 1);
        if (child < 0) {
            return false;
        }
        p->doc->nodes[child].key_start = ks;
        p->doc->nodes[child].key_end = ke;
        if (last < 0) {
            p->doc->nodes[self].first_child = child;
        } else {
            p->doc->nodes[last].next_sibling = child;
        }
        last = child;
        p->doc->nodes[self].n_children++;
        skip_ws(p);
        if (p->pos >= p->doc->len) {
            return fail(p, object ? "unterminated object" : "unterminated array");
        }
        if (t[p->pos] == ',') {
            p->pos++;
            continue;
        }
        if (t[p->pos] == close) {
            p->pos++;
            return true;
        }
        return fail(p, object ? "expected ',' or '}'" : "expected ',' or ']'");
    }
}

static bool literal(parser_t *p, const char *word) {
    size_t k = strlen(word);
    if (p->pos + k > p->doc->len || memcmp(p->doc->text + p->pos, word, k) != 0) {
        return fail(p, "unexpected character");
    }
    p->pos += k;
    return true;
}

static int32_t parse_value(parser_t *p, int depth) {
    if (depth > CS_JSON_MAX_DEPTH) {
        fail(p, "nested too deep");
        return -1;
    }
    skip_ws(p);
    if (p->pos >= p->doc->len) {
        fail(p, "expected a value");
        return -1;
    }
    char c = p->doc->text[p->pos];
    int32_t i;
    switch (c) {
    case '{':
    case '[':
        i = new_node(p, c == '{' ? CS_JSON_OBJECT : CS_JSON_ARRAY);
        if (i < 0) {
            return -1;
        }
        p->doc->nodes[i].start = (uint32_t)p->pos;
        if (!parse_container(p, i, c == '{', depth)) {
            return -1;
        }
        p->doc->nodes[i].end = (uint32_t)p->pos;
        return i;
    case '"': {
        i = new_node(p, CS_JSON_STRING);
        if (i < 0) {
            return -1;
        }
        p->pos++;
        uint32_t s = 0, e = 0; /* set by parse_string_body when it returns true */
        if (!parse_string_body(p, &s, &e)) {
            return -1;
        }
        p->doc->nodes[i].start = s;
        p->doc->nodes[i].end = e;
        return i;
    }
    case 't':
    case 'f':
    case 'n':
        i = new_node(p, c == 'n' ? CS_JSON_NULL : CS_JSON_BOOL);
        if (i < 0) {
            return -1;
        }
        p->doc->nodes[i].start = (uint32_t)p->pos;
        if (!literal(p, c == 't' ? "true" : c == 'f' ? "false" : "null")) {
            return -1;
        }
        p->doc->nodes[i].bool_value = c == 't';
        p->doc->nodes[i].end = (uint32_t)p->pos;
        return i;
    default:
        if (c == '-' || (c >= '0' && c <= '9')) {
            i = new_node(p, CS_JSON_NUMBER);
            if (i < 0) {
                return -1;
            }
            p->doc->nodes[i].start = (uint32_t)p->pos;
            if (!parse_number(p)) {
                return -1;
            }
            p->doc->nodes[i].end = (uint32_t)p->pos;
            return i;
        }
        fail(p, "unexpected character");
        return -1;
    }
}

bool cs_json_parse(cs_json_doc_t *doc, const char *text, size_t len, cs_json_node_t *nodes, uint32_t cap) {
    memset(doc, 0, sizeof *doc);
    doc->text = text;
    doc->len = len;
    doc->nodes = nodes;
    doc->cap = cap;
    if (len > UINT32_MAX) {
        doc->err = "text too long";
        return false;
    }
    parser_t p = {doc, 0};
    if (parse_value(&p, 0) < 0) {
        return false;
    }
    skip_ws(&p);
    if (p.pos != len) {
        return fail(&p, "trailing characters after the value");
    }
    return true;
}

int32_t cs_json_get(const cs_json_doc_t *doc, int32_t object, const char *key) {
    if (object < 0 || doc->nodes[object].type != CS_JSON_OBJECT) {
        return -1;
    }
    size_t k = strlen(key);
    for (int32_t c = doc->nodes[object].first_child; c >= 0; c = doc->nodes[c].next_sibling) {
        const cs_json_node_t *n = &doc->nodes[c];
        if (n->key_end - n->key_start == k && memcmp(doc->text + n->key_start, key, k) == 0) {
            return c;
        }
    }
    return -1;
}

bool cs_json_number(const cs_json_doc_t *doc, int32_t node, double *out) {
    if (node < 0 || doc->nodes[node].type != CS_JSON_NUMBER) {
        return false;
    }
    char buf[64];
    size_t n = doc->nodes[node].end - doc->nodes[node].start;
    if (n == 0 || n >= sizeof buf) {
        return false;
    }
    memcpy(buf, doc->text + doc->nodes[node].start, n);
    buf[n] = 0;
    char *end;
    double v = strtod(buf, &end);
    if (*end != 0 || !(v == v) || v - v != 0.0) {
        return false; /* overflow to inf is not a usable number */
    }
    *out = v;
    return true;
}

bool cs_parse_seconds_us(const char *s, size_t len, int64_t *out_us) {
    size_t i = 0;
    bool neg = false;
    if (i < len && s[i] == '-') {
        neg = true;
        i++;
    }
    int64_t whole = 0;
    size_t digits = 0;
    while (i < len && s[i] >= '0' && s[i] <= '9') {
        if (whole > (INT64_MAX / 1000000 - 9) / 10) {
            return false; /* beyond what microseconds in int64 can hold */
        }
        whole = whole * 10 + (s[i] - '0');
        i++;
        digits++;
    }
    if (digits == 0) {
        return false;
    }
    int64_t frac = 0;
    int nfrac = 0;
    bool round_up = false;
    if (i < len && s[i] == '.') {
        i++;
        size_t d0 = i;
        while (i < len && s[i] >= '0' && s[i] <= '9') {
            if (nfrac < 6) {
                frac = frac * 10 + (s[i] - '0');
                nfrac++;
            } else if (nfrac == 6) {
                round_up = s[i] >= '5';
                nfrac = 7;
            }
            i++;
        }
        if (i == d0) {
            return false;
        }
    }
    if (i != len) {
        return false; /* exponents and junk are not seconds stamps */
    }
    while (nfrac < 6) {
        frac *= 10;
        nfrac++;
    }
    int64_t us = whole * 1000000 + frac + (round_up ? 1 : 0);
    *out_us = neg ? -us : us;
    return true;
}

bool cs_json_time_us(const cs_json_doc_t *doc, int32_t node, int64_t *out_us) {
    if (node < 0 || doc->nodes[node].type != CS_JSON_NUMBER) {
        return false;
    }
    const cs_json_node_t *n = &doc->nodes[node];
    return cs_parse_seconds_us(doc->text + n->start, n->end - n->start, out_us);
}

bool cs_json_str_eq(const cs_json_doc_t *doc, int32_t node, const char *s) {
    if (node < 0 || doc->nodes[node].type != CS_JSON_STRING) {
        return false;
    }
    size_t k = strlen(s);
    const cs_json_node_t *n = &doc->nodes[node];
    return n->end - n->start == k && memcmp(doc->text + n->start, s, k) == 0;
}
