/* The node's config file: the shipped file is the defaults, and every way of getting it wrong gets a
 * message that names the line, the key and the value. */
#define _POSIX_C_SOURCE 200809L /* mkstemp, write, unlink */

#include "cs_config_file.h"

#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "cs_test.h"

#ifndef CS_CONFIG_INI_PATH
#define CS_CONFIG_INI_PATH "config/coneslam.ini" /* run from the repository root */
#endif

static char g_err[CS_CONFIG_ERR_LEN];

static cs_status_t load(const char *text, cs_node_config_t *out) {
    return cs_config_load_string(text, out, g_err, sizeof g_err);
}

/* Loads text expecting CS_E_PARAM and an error message containing want (and, if want2, that too). */
static int fails_with(const char *text, const char *want, const char *want2) {
    cs_node_config_t cfg;
    cs_status_t st = load(text, &cfg);
    int ok = st == CS_E_PARAM && strstr(g_err, want) != NULL && (want2 == NULL || strstr(g_err, want2) != NULL);
    if (!ok) {
        fprintf(stderr, "  text:  %s\n  status %d, message: %s\n  wanted: %s%s%s\n", text, (int)st, g_err, want,
                want2 != NULL ? " ... " : "", want2 != NULL ? want2 : "");
    }
    return ok;
}

static int fails_exactly(const char *text, const char *want) {
    cs_node_config_t cfg;
    cs_status_t st = load(text, &cfg);
    int ok = st == CS_E_PARAM && strcmp(g_err, want) == 0;
    if (!ok) {
        fprintf(stderr, "  text:  %s\n  status %d, message: %s\n  wanted: %s\n", text, (int)st, g_err, want);
    }
    return ok;
}

/* Field-by-field through both tables: padding never matters, and doubles must match bit for bit. */
static int configs_equal(const cs_node_config_t *a, const cs_node_config_t *b) {
    uint32_t n = 0;
    const cs_param_info_t *core = cs_params_table(&n);
    int equal = 1;
    for (uint32_t i = 0; i < n; i++) {
        double va = cs_params_get(&a->slam, &core[i]);
        double vb = cs_params_get(&b->slam, &core[i]);
        if (memcmp(&va, &vb, sizeof va) != 0) {
            fprintf(stderr, "  %s.%s: %.17g != %.17g\n", core[i].section, core[i].name, va, vb);
            equal = 0;
        }
    }
    const cs_node_key_info_t *node = cs_node_keys_table(&n);
    for (uint32_t i = 0; i < n; i++) {
        const unsigned char *fa = (const unsigned char *)a + node[i].offset;
        const unsigned char *fb = (const unsigned char *)b + node[i].offset;
        int same = node[i].type == CS_NODE_KEY_STRING ? strcmp((const char *)fa, (const char *)fb) == 0
                                                      : memcmp(fa, fb, node[i].size) == 0;
        if (!same) {
            fprintf(stderr, "  %s.%s differs\n", node[i].section, node[i].name);
            equal = 0;
        }
    }
    return equal;
}

/* Bounded copy that always terminates (the file's names are short; longer ones are cut). */
static void copy_str(char *dst, size_t cap, const char *src) {
    size_t n = strlen(src);
    if (n >= cap) {
        n = cap - 1;
    }
    memcpy(dst, src, n);
    dst[n] = '\0';
}

static char *read_whole(const char *path) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        return NULL;
    }
    static char buf[1 << 16];
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = '\0';
    return buf;
}

/* ---- the shipped file ---------------------------------------------------------------------------- */

static void shipped_file_is_the_defaults(void) {
    cs_node_config_t loaded;
    memset(&loaded, 0x5a, sizeof loaded);
    cs_status_t st = cs_config_load_file(CS_CONFIG_INI_PATH, &loaded, g_err, sizeof g_err);
    if (st != CS_OK) {
        printf("  %s\n", g_err);
    }
    CS_REQUIRE_EQ_INT(st, CS_OK); /* nothing below means anything for a file that did not load */
    CS_CHECK(g_err[0] == '\0');
    cs_node_config_t def;
    cs_node_config_default(&def);
    CS_CHECK(configs_equal(&loaded, &def));
}

typedef struct {
    char section[64];
    char name[64];
    char comment[1024]; /* the comment lines right above the key, joined */
    int count;
} file_key_t;

/* An independent, simple reading of the file (not the loader), to see what it shows and documents. */
static int scan_file(const char *text, file_key_t *keys, int max_keys) {
    int n = 0;
    char section[64] = "";
    char comment[1024] = "";
    const char *p = text;
    while (*p != '\0') {
        const char *eol = strchr(p, '\n');
        size_t len = eol != NULL ? (size_t)(eol - p) : strlen(p);
        char line[512];
        if (len >= sizeof line) {
            len = sizeof line - 1;
        }
        memcpy(line, p, len);
        line[len] = '\0';
        p = eol != NULL ? eol + 1 : p + len;

        if (line[0] == '#' || line[0] == ';') {
            if (strlen(comment) + len + 2 < sizeof comment) {
                strcat(comment, line);
                strcat(comment, "\n");
            }
        } else if (line[0] == '[') {
            char *close = strchr(line, ']');
            if (close != NULL) {
                *close = '\0';
                copy_str(section, sizeof section, line + 1);
            }
            comment[0] = '\0';
        } else if (line[0] == '\0') {
            comment[0] = '\0';
        } else {
            char *eq = strchr(line, '=');
            if (eq != NULL && n < max_keys) {
                char *end = eq;
                while (end > line && end[-1] == ' ') {
                    end--;
                }
                *end = '\0';
                copy_str(keys[n].section, sizeof keys[n].section, section);
                copy_str(keys[n].name, sizeof keys[n].name, line);
                copy_str(keys[n].comment, sizeof keys[n].comment, comment);
                keys[n].count = 1;
                for (int i = 0; i < n; i++) {
                    if (strcmp(keys[i].name, keys[n].name) == 0) {
                        keys[i].count++;
                    }
                }
                n++;
            }
            comment[0] = '\0';
        }
    }
    return n;
}

static const file_key_t *file_key(const file_key_t *keys, int n, const char *section, const char *name) {
    for (int i = 0; i < n; i++) {
        if (strcmp(keys[i].section, section) == 0 && strcmp(keys[i].name, name) == 0) {
            return &keys[i];
        }
    }
    return NULL;
}

static void shipped_file_lists_and_documents_every_key(void) {
    const char *text = read_whole(CS_CONFIG_INI_PATH);
    CS_CHECK(text != NULL);
    if (text == NULL) {
        return;
    }
    static file_key_t keys[256];
    int n_file = scan_file(text, keys, 256);
    uint32_t n_core = 0;
    uint32_t n_node = 0;
    const cs_param_info_t *core = cs_params_table(&n_core);
    const cs_node_key_info_t *node = cs_node_keys_table(&n_node);
    CS_CHECK_EQ_INT(n_file, (int)(n_core + n_node)); /* every key once, and nothing else */

    char want[128];
    for (uint32_t i = 0; i < n_core; i++) {
        const file_key_t *k = file_key(keys, n_file, core[i].section, core[i].name);
        if (k == NULL) {
            fprintf(stderr, "  %s.%s is missing from %s\n", core[i].section, core[i].name, CS_CONFIG_INI_PATH);
        }
        CS_CHECK(k != NULL);
        if (k == NULL) {
            continue;
        }
        CS_CHECK_EQ_INT(k->count, 1);
        CS_CHECK(strstr(k->comment, core[i].doc) != NULL);
        snprintf(want, sizeof want, "unit: %s;", core[i].unit);
        CS_CHECK(strstr(k->comment, want) != NULL);
        CS_CHECK(strstr(k->comment, core[i].type == CS_PARAM_DOUBLE ? "range [" : "integer in [") != NULL);
    }
    for (uint32_t i = 0; i < n_node; i++) {
        const file_key_t *k = file_key(keys, n_file, node[i].section, node[i].name);
        if (k == NULL) {
            fprintf(stderr, "  %s.%s is missing from %s\n", node[i].section, node[i].name, CS_CONFIG_INI_PATH);
        }
        CS_CHECK(k != NULL);
        if (k == NULL) {
            continue;
        }
        CS_CHECK_EQ_INT(k->count, 1);
        CS_CHECK(strstr(k->comment, node[i].doc) != NULL);
    }
}

/* The tables themselves: node defaults parse, names are unique across both tables. */
static void tables_are_consistent(void) {
    uint32_t n_core = 0;
    uint32_t n_node = 0;
    const cs_param_info_t *core = cs_params_table(&n_core);
    const cs_node_key_info_t *node = cs_node_keys_table(&n_node);
    cs_node_config_t cfg;
    cs_node_config_default(&cfg);
    for (uint32_t i = 0; i < n_node; i++) {
        cs_status_t st = cs_node_key_parse(&node[i], node[i].def, &cfg, g_err, sizeof g_err);
        if (st != CS_OK) {
            fprintf(stderr, "  default of %s.%s: %s\n", node[i].section, node[i].name, g_err);
        }
        CS_CHECK_EQ_INT(st, CS_OK);
        CS_CHECK(cs_node_key_find(node[i].name) == &node[i]);
        CS_CHECK(node[i].doc != NULL && node[i].doc[0] != '\0');
        for (uint32_t j = 0; j < n_core; j++) {
            CS_CHECK(strcmp(node[i].name, core[j].name) != 0);
        }
        for (uint32_t j = i + 1; j < n_node; j++) {
            CS_CHECK(strcmp(node[i].name, node[j].name) != 0);
        }
    }
    CS_CHECK(cs_node_key_find("no_such_key") == NULL);
    CS_CHECK(cs_node_key_find(NULL) == NULL);
    const cs_param_info_t *bad = NULL;
    CS_CHECK_EQ_INT(cs_params_check(&cfg.slam, &bad, NULL, 0), CS_OK);
    CS_CHECK_EQ_INT(cfg.algorithm, CS_ALGO_FASTSLAM2);
    CS_CHECK_EQ_INT(cfg.seed, 1);
}

/* ---- what a file may say ------------------------------------------------------------------------- */

static void empty_file_gives_defaults(void) {
    cs_node_config_t def;
    cs_node_config_default(&def);
    const char *texts[] = {
        "",
        "\n\n   \n",
        "# only a comment\n; and another\n",
        "[vehicle]\n[motion]\n",
        "\xEF\xBB\xBF# a BOM first\r\n[vehicle]\r\n",
    };
    for (size_t i = 0; i < sizeof texts / sizeof texts[0]; i++) {
        cs_node_config_t cfg;
        memset(&cfg, 0x33, sizeof cfg);
        cs_status_t st = load(texts[i], &cfg);
        if (st != CS_OK) {
            fprintf(stderr, "  text %zu: %s\n", i, g_err);
        }
        CS_CHECK_EQ_INT(st, CS_OK);
        CS_CHECK(configs_equal(&cfg, &def));
    }
}

static void values_are_applied_and_the_rest_kept(void) {
    cs_node_config_t cfg;
    cs_status_t st = load("[vehicle]\n"
                          "wheelbase_m = 1.6\n"
                          "   \n"
                          "  # indented comment is fine\n"
                          "wheel_radius_m: 0.26 ; inline comment after a space and ';'\n"
                          "[fastslam]\r\n"
                          "  n_particles = 200\r\n" /* indented, but the first key of its section */
                          "[vehicle]\n"
                          "track_width_m=1.25\n",
                          &cfg);
    if (st != CS_OK) {
        fprintf(stderr, "  %s\n", g_err);
    }
    CS_CHECK_EQ_INT(st, CS_OK);
    CS_CHECK(cfg.slam.wheelbase_m == 1.6);
    CS_CHECK(cfg.slam.wheel_radius_m == 0.26);
    CS_CHECK(cfg.slam.track_width_m == 1.25);
    CS_CHECK_EQ_INT(cfg.slam.n_particles, 200);
    cs_node_config_t def;
    cs_node_config_default(&def);
    def.slam.wheelbase_m = 1.6;
    def.slam.wheel_radius_m = 0.26;
    def.slam.track_width_m = 1.25;
    def.slam.n_particles = 200;
    CS_CHECK(configs_equal(&cfg, &def));

    /* range ends are inclusive; integers and doubles reach the struct exactly */
    CS_CHECK_EQ_INT(load("[vehicle]\nwheelbase_m = 5\n[sync]\nsync_max_extrapolation_us = 2000000\n"
                         "[fastslam]\nn_particles = 512\nnew_landmark_log_weight = -1e3\n",
                         &cfg),
                    CS_OK);
    CS_CHECK(cfg.slam.wheelbase_m == 5.0);
    CS_CHECK_EQ_INT(cfg.slam.sync_max_extrapolation_us, 2000000);
    CS_CHECK_EQ_INT(cfg.slam.n_particles, 512);
    CS_CHECK(cfg.slam.new_landmark_log_weight == -1000.0);
}

static void unknown_section_or_key(void) {
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase = 2\n",
                           "<string>:2: unknown key 'wheelbase' in section [vehicle]; did you mean 'wheelbase_m'?"));
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m = 1.5\nfrobnicate = 1\n",
                           "<string>:3: unknown key 'frobnicate' in section [vehicle]"));
    CS_CHECK(fails_exactly("[vehicle]\nn_particle = 2\n",
                           "<string>:2: unknown key 'n_particle' in section [vehicle]; did you mean 'n_particles' in "
                           "[fastslam]?"));
    CS_CHECK(fails_exactly("# x\n[vehicel]\nwheelbase_m = 2\n",
                           "<string>:2: unknown section [vehicel]; did you mean [vehicle]?"));
    CS_CHECK(fails_exactly("[lidar]\n", "<string>:1: unknown section [lidar]")); /* even with no keys */
    CS_CHECK(fails_with("[ vehicle ]\n", ":1: unknown section [ vehicle ]", NULL));
    CS_CHECK(fails_with("[Vehicle]\nwheelbase_m = 2\n", ":1: unknown section [Vehicle]", "[vehicle]"));
    CS_CHECK(fails_with("frobnicate = 1\n", ":1: unknown key 'frobnicate' outside any section", NULL));
}

static void key_in_wrong_section(void) {
    CS_CHECK(fails_exactly("[vehicle]\nn_particles = 50\n",
                           "<string>:2: key 'n_particles' belongs in section [fastslam], not [vehicle]"));
    CS_CHECK(fails_exactly("[node]\nalgorithm = ekf\n[ekf]\nseed = 3\n",
                           "<string>:4: key 'seed' belongs in section [node], not [ekf]"));
    CS_CHECK(fails_exactly("wheelbase_m = 1.5\n[vehicle]\n",
                           "<string>:1: key 'wheelbase_m' is outside any section; it belongs in [vehicle]"));
}

static void bad_numbers_name_key_and_value(void) {
    CS_CHECK(
        fails_exactly("[vehicle]\nwheelbase_m = 1.5x\n", "<string>:2: vehicle.wheelbase_m = '1.5x' is not a number"));
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m =\n",
                           "<string>:2: vehicle.wheelbase_m has no value (remove the line to keep the default)"));
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m = nan\n",
                           "<string>:2: vehicle.wheelbase_m = 'nan' is not a finite number"));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = inf\n", "vehicle.wheelbase_m = 'inf' is not a finite number", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = -infinity\n", "'-infinity' is not a finite number", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = 1e999\n", "'1e999' is not a finite number", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = abc\n", "'abc' is not a number", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = 1,5\n", "'1,5' is not a number", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = 1.5 # note\n", "'1.5 # note' is not a number", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = 1.5;note\n", "'1.5;note' is not a number", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = 1 .5\n", "'1 .5' is not a number", NULL));
    CS_CHECK(fails_with("[fastslam]\nn_particles = 1O0\n", "fastslam.n_particles = '1O0' is not a number", NULL));
    CS_CHECK(fails_with("[fastslam]\nn_particles =\n", "fastslam.n_particles has no value", NULL));
    CS_CHECK(fails_with("[vehicle]\nwheelbase_m = 1.5 = 2\n", "'1.5 = 2' is not a number", NULL));
}

static void out_of_range_names_value_and_range(void) {
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m = 9\n",
                           "<string>:2: vehicle.wheelbase_m = 9 is out of range [0.5, 5] m"));
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m = 0.4999\n",
                           "<string>:2: vehicle.wheelbase_m = 0.4999 is out of range [0.5, 5] m"));
    CS_CHECK(fails_exactly("[motion]\nsteer_sigma_rad = 0\n",
                           "<string>:2: motion.steer_sigma_rad = 0 is out of range [1e-5, 0.5] rad"));
    CS_CHECK(fails_exactly("[fastslam]\nn_particles = 0\n",
                           "<string>:2: fastslam.n_particles = 0 is out of range [1, 512]"));
    CS_CHECK(fails_with("[fastslam]\nn_particles = 513\n", "n_particles = 513 is out of range [1, 512]", NULL));
    CS_CHECK(fails_with("[fastslam]\nn_particles = -1\n", "n_particles = -1 is out of range [1, 512]", NULL));
    CS_CHECK(fails_with("[fastslam]\nn_particles = 99999999999999999999999\n",
                        "n_particles = 99999999999999999999999 is out of range [1, 512]", NULL));
    CS_CHECK(fails_exactly("[sync]\nsync_max_extrapolation_us = 2000001\n",
                           "<string>:2: sync.sync_max_extrapolation_us = 2000001 is out of range [0, 2000000] us"));
    CS_CHECK(fails_with("[perception]\nobs_fov_rad = 7\n",
                        "perception.obs_fov_rad = 7 is out of range [0.1, 6.2832] rad", NULL));
}

static void duplicate_key_is_an_error(void) {
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m = 1.5\nwheelbase_m = 1.6\n",
                           "<string>:3: duplicate key vehicle.wheelbase_m (first set on line 2)"));
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m = 1.5\n[motion]\n[vehicle]\nwheelbase_m = 1.5\n",
                           "<string>:5: duplicate key vehicle.wheelbase_m (first set on line 2)"));
    CS_CHECK(
        fails_exactly("[node]\nseed = 1\nseed = 1\n", "<string>:3: duplicate key node.seed (first set on line 2)"));
}

static void integers_must_be_integral(void) {
    CS_CHECK(fails_exactly("[lifecycle]\nlm_confirm_obs = 3.5\n",
                           "<string>:2: lifecycle.lm_confirm_obs = '3.5' is not an integer (write digits only: no "
                           "fraction, no exponent)"));
    CS_CHECK(fails_with("[lifecycle]\nlm_confirm_obs = 3.0\n", "'3.0' is not an integer", NULL));
    CS_CHECK(fails_with("[sync]\nsync_max_extrapolation_us = 1e5\n", "'1e5' is not an integer", NULL));
    CS_CHECK(fails_with("[node]\nseed = 2.5\n", "node.seed = '2.5' is not an integer", NULL));
    CS_CHECK(fails_with("[fastslam]\nn_particles = nan\n", "n_particles = 'nan' is not a finite number", NULL));
    cs_node_config_t cfg;
    CS_CHECK_EQ_INT(load("[lifecycle]\nlm_confirm_obs = +7\nlm_tentative_max_misses = 007\n", &cfg), CS_OK);
    CS_CHECK_EQ_INT(cfg.slam.lm_confirm_obs, 7);
    CS_CHECK_EQ_INT(cfg.slam.lm_tentative_max_misses, 7);
}

static void cross_field_rules_after_parsing(void) {
    CS_CHECK(
        fails_exactly("[association]\nnew_landmark_chi2 = 5\n",
                      "<string>: association.new_landmark_chi2 = 5 must be >= association.assoc_gate_chi2 = 9.21"));
    CS_CHECK(fails_with("[perception]\nobs_min_range_m = 5\nobs_max_range_m = 4\n",
                        "<string>: perception.obs_max_range_m = 4 must be > perception.obs_min_range_m = 5", NULL));
    /* the order of the keys in the file does not matter: the rule is checked once all are in */
    cs_node_config_t cfg;
    CS_CHECK_EQ_INT(load("[association]\nnew_landmark_chi2 = 5\nassoc_gate_chi2 = 4\n", &cfg), CS_OK);
    CS_CHECK(cfg.slam.new_landmark_chi2 == 5.0 && cfg.slam.assoc_gate_chi2 == 4.0);
}

static void algorithm_names(void) {
    cs_node_config_t cfg;
    CS_CHECK_EQ_INT(load("[node]\nalgorithm = ekf\n", &cfg), CS_OK);
    CS_CHECK_EQ_INT(cfg.algorithm, CS_ALGO_EKF);
    CS_CHECK_EQ_INT(load("[node]\nalgorithm = fastslam2\n", &cfg), CS_OK);
    CS_CHECK_EQ_INT(cfg.algorithm, CS_ALGO_FASTSLAM2);
    CS_CHECK_EQ_INT(load("[vehicle]\n", &cfg), CS_OK);
    CS_CHECK_EQ_INT(cfg.algorithm, CS_ALGO_FASTSLAM2);
    CS_CHECK(
        fails_exactly("[node]\nalgorithm = EKF\n", "<string>:2: node.algorithm = 'EKF' is not one of: fastslam2, ekf"));
    CS_CHECK(fails_with("[node]\nalgorithm = fastslam\n", "'fastslam' is not one of: fastslam2, ekf", NULL));
    CS_CHECK(fails_with("[node]\nalgorithm = \n", "node.algorithm has no value", NULL));
}

static void seed_parsing(void) {
    cs_node_config_t cfg;
    CS_CHECK_EQ_INT(load("[node]\nseed = 0\n", &cfg), CS_OK);
    CS_CHECK(cfg.seed == 0u);
    CS_CHECK_EQ_INT(load("[node]\nseed = 18446744073709551615\n", &cfg), CS_OK);
    CS_CHECK(cfg.seed == UINT64_MAX);
    CS_CHECK_EQ_INT(load("[node]\nseed = 9007199254740993\n", &cfg), CS_OK); /* 2^53 + 1: not via a double */
    CS_CHECK(cfg.seed == 9007199254740993ull);
    CS_CHECK(fails_exactly("[node]\nseed = 18446744073709551616\n",
                           "<string>:2: node.seed = 18446744073709551616 is out of range [0, 18446744073709551615]"));
    CS_CHECK(fails_with("[node]\nseed = -1\n", "node.seed = -1 is out of range [0, 18446744073709551615]", NULL));
    CS_CHECK(fails_with("[node]\nseed = 0x10\n", "node.seed = '0x10' is not an integer", NULL));
    CS_CHECK(fails_with("[node]\nseed = forty-two\n", "node.seed = 'forty-two' is not a number", NULL));
    CS_CHECK_EQ_INT(load("[node]\nseed = -0\n", &cfg), CS_OK);
    CS_CHECK(cfg.seed == 0u);
}

static void syntax_problems_are_named(void) {
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m 1.5\n",
                           "<string>:2: 'wheelbase_m 1.5' is neither a [section], a key = value pair nor a comment"));
    CS_CHECK(fails_exactly("[vehicle\n", "<string>:1: section header '[vehicle' has no closing ']'"));
    CS_CHECK(fails_exactly("[vehicle] x\n", "<string>:1: unexpected text 'x' after the section header"));
    CS_CHECK_EQ_INT(load("[vehicle] ; comment\n[motion]   # comment\n", &(cs_node_config_t){0}), CS_OK);
    /* inih would glue this onto wheelbase_m's value */
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m = 1.5\n  wheel_radius_m = 0.3\n",
                           "<string>:3: indented line would continue the value of 'wheelbase_m' (values are one line; "
                           "remove the indentation)"));
    CS_CHECK(fails_with("[vehicle]\n = 1.5\n", "<string>:2: missing key name before '='", NULL));
    /* a line inih itself rejects (an inline comment hides the '=') */
    CS_CHECK(fails_exactly("[vehicle]\nwheelbase_m ; = 1.5\n",
                           "<string>:2: syntax error (expected [section], key = value, or a comment)"));
    /* too long for inih's line buffer: an error, not a line silently cut in two */
    static char text[1024];
    memset(text, 0, sizeof text);
    strcpy(text, "[vehicle]\n# ");
    memset(text + strlen(text), 'x', 400);
    strcat(text, "\nwheelbase_m = 1.5\n");
    CS_CHECK(fails_with(text, "<string>:2: line is longer than", " characters"));
}

static void failure_leaves_output_untouched(void) {
    cs_node_config_t cfg;
    cs_node_config_t before;
    memset(&cfg, 0x77, sizeof cfg);
    memcpy(&before, &cfg, sizeof cfg);
    CS_CHECK_EQ_INT(load("[vehicle]\nwheelbase_m = 2\nwheel_radius_m = 99\n", &cfg), CS_E_PARAM);
    CS_CHECK(memcmp(&cfg, &before, sizeof cfg) == 0);
    /* NULL and tiny error buffers are fine */
    CS_CHECK_EQ_INT(cs_config_load_string("[x]\n", &cfg, NULL, 0), CS_E_PARAM);
    char tiny[8];
    CS_CHECK_EQ_INT(cs_config_load_string("[x]\n", &cfg, tiny, sizeof tiny), CS_E_PARAM);
    CS_CHECK(strlen(tiny) == sizeof tiny - 1);
    CS_CHECK_EQ_INT(cs_config_load_string(NULL, &cfg, g_err, sizeof g_err), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_config_load_string("", NULL, g_err, sizeof g_err), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_config_load_file(NULL, &cfg, g_err, sizeof g_err), CS_E_ARG);
}

static void missing_or_unreadable_file(void) {
    cs_node_config_t cfg;
    const char *path = "/nonexistent-dir/coneslam.ini";
    CS_CHECK_EQ_INT(cs_config_load_file(path, &cfg, g_err, sizeof g_err), CS_E_PARAM);
    char want[256];
    snprintf(want, sizeof want, "%s: cannot open config file: %s", path, strerror(ENOENT));
    CS_CHECK(strcmp(g_err, want) == 0);
    if (strcmp(g_err, want) != 0) {
        fprintf(stderr, "  got %s\n", g_err);
    }
    /* a directory opens but does not read */
    CS_CHECK_EQ_INT(cs_config_load_file("/", &cfg, g_err, sizeof g_err), CS_E_PARAM);
    snprintf(want, sizeof want, "/: cannot read: %s", strerror(EISDIR));
    CS_CHECK(strcmp(g_err, want) == 0);
    if (strcmp(g_err, want) != 0) {
        fprintf(stderr, "  got %s\n", g_err);
    }
}

static void file_errors_carry_the_path_and_nul_bytes_are_caught(void) {
    char path[] = "/tmp/cs_config_test_XXXXXX";
    int fd = mkstemp(path);
    CS_CHECK(fd >= 0);
    if (fd < 0) {
        return;
    }
    static const char body[] = "[vehicle]\nwheelbase_m = 1.5\0junk\n";
    CS_CHECK(write(fd, body, sizeof body - 1) == (ssize_t)(sizeof body - 1));
    close(fd);
    cs_node_config_t cfg;
    CS_CHECK_EQ_INT(cs_config_load_file(path, &cfg, g_err, sizeof g_err), CS_E_PARAM);
    char want[128];
    snprintf(want, sizeof want, "%s:2: NUL byte in line", path);
    CS_CHECK(strcmp(g_err, want) == 0);
    if (strcmp(g_err, want) != 0) {
        fprintf(stderr, "  got %s\n", g_err);
    }
    FILE *f = fopen(path, "w");
    CS_CHECK(f != NULL);
    if (f != NULL) {
        fputs("[vehicle]\n\nwheelbase_m = 7\n", f);
        fclose(f);
        CS_CHECK_EQ_INT(cs_config_load_file(path, &cfg, g_err, sizeof g_err), CS_E_PARAM);
        snprintf(want, sizeof want, "%s:3: vehicle.wheelbase_m = 7 is out of range [0.5, 5] m", path);
        CS_CHECK(strcmp(g_err, want) == 0);
    }
    unlink(path);
}

/* ---- every value type a node key can have, through rows of our own ------------------------------- */

typedef struct {
    char iface[8];
    bool enabled;
    int32_t period_us;
    int64_t offset_us;
    uint32_t can_id;
    double gain;
    int mode;
} types_t;

static const cs_node_choice_t k_modes[] = {{"off", 0}, {"on", 7}, {NULL, 0}};

#define ROW(field, type, unit, def, lo, hi, ch) \
    { #field, "t", unit, "doc", type, offsetof(types_t, field), sizeof(((types_t *)0)->field), def, lo, hi, ch }
static const cs_node_key_info_t k_rows[] = {
    ROW(iface, CS_NODE_KEY_STRING, "", "can0", NULL, NULL, NULL),
    ROW(enabled, CS_NODE_KEY_BOOL, "", "true", NULL, NULL, NULL),
    ROW(period_us, CS_NODE_KEY_INT, "us", "1000", "100", "100000", NULL),
    ROW(offset_us, CS_NODE_KEY_INT, "us", "0", NULL, NULL, NULL),
    ROW(can_id, CS_NODE_KEY_UINT, "", "1317", NULL, "2047", NULL),
    ROW(gain, CS_NODE_KEY_DOUBLE, "1", "0.5", "0", "1", NULL),
    ROW(mode, CS_NODE_KEY_CHOICE, "", "off", NULL, NULL, k_modes),
};

static int row_fails_with(int row, const char *text, const char *want) {
    types_t t;
    memset(&t, 0x11, sizeof t);
    types_t before = t;
    cs_status_t st = cs_node_key_parse(&k_rows[row], text, &t, g_err, sizeof g_err);
    int ok = st == CS_E_PARAM && strcmp(g_err, want) == 0 && memcmp(&t, &before, sizeof t) == 0;
    if (!ok) {
        fprintf(stderr, "  '%s': status %d, message: %s\n  wanted: %s\n", text, (int)st, g_err, want);
    }
    return ok;
}

static void node_key_types(void) {
    types_t t;
    memset(&t, 0, sizeof t);
    for (size_t i = 0; i < sizeof k_rows / sizeof k_rows[0]; i++) {
        CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[i], k_rows[i].def, &t, g_err, sizeof g_err), CS_OK);
    }
    CS_CHECK(strcmp(t.iface, "can0") == 0);
    CS_CHECK(t.enabled);
    CS_CHECK_EQ_INT(t.period_us, 1000);
    CS_CHECK_EQ_INT(t.offset_us, 0);
    CS_CHECK_EQ_INT(t.can_id, 1317);
    CS_CHECK(t.gain == 0.5);
    CS_CHECK_EQ_INT(t.mode, 0);

    CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[0], "vcan0xx", &t, g_err, sizeof g_err), CS_OK); /* 7 + NUL fits */
    CS_CHECK(strcmp(t.iface, "vcan0xx") == 0);
    CS_CHECK(row_fails_with(0, "vcan0xxx", "t.iface = 'vcan0xxx' is too long (at most 7 characters)"));
    CS_CHECK(row_fails_with(0, "\"can0\"", "t.iface = '\"can0\"' contains a '\"' (write strings without quotes)"));
    CS_CHECK(row_fails_with(0, "", "t.iface has no value (remove the line to keep the default)"));

    CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[1], "false", &t, g_err, sizeof g_err), CS_OK);
    CS_CHECK(!t.enabled);
    CS_CHECK(row_fails_with(1, "yes", "t.enabled = 'yes' is not true or false"));
    CS_CHECK(row_fails_with(1, "True", "t.enabled = 'True' is not true or false"));

    CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[2], "100000", &t, g_err, sizeof g_err), CS_OK);
    CS_CHECK_EQ_INT(t.period_us, 100000);
    CS_CHECK(row_fails_with(2, "99", "t.period_us = 99 is out of range [100, 100000] us"));
    CS_CHECK(row_fails_with(2, "1.5",
                            "t.period_us = '1.5' is not an integer (write digits only: no fraction, no "
                            "exponent)"));

    CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[3], "-9223372036854775808", &t, g_err, sizeof g_err), CS_OK);
    CS_CHECK(t.offset_us == INT64_MIN);
    CS_CHECK(row_fails_with(3, "9223372036854775808",
                            "t.offset_us = 9223372036854775808 is out of range [-9223372036854775808, "
                            "9223372036854775807] us"));

    CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[4], "2047", &t, g_err, sizeof g_err), CS_OK);
    CS_CHECK_EQ_INT(t.can_id, 2047);
    CS_CHECK(row_fails_with(4, "2048", "t.can_id = 2048 is out of range [0, 2047]"));
    CS_CHECK(row_fails_with(4, "-3", "t.can_id = -3 is out of range [0, 2047]"));

    CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[5], "1", &t, g_err, sizeof g_err), CS_OK);
    CS_CHECK(t.gain == 1.0);
    CS_CHECK(row_fails_with(5, "1.0000001", "t.gain = 1.0000001 is out of range [0, 1]"));
    CS_CHECK(row_fails_with(5, "-nan", "t.gain = '-nan' is not a finite number"));
    CS_CHECK(row_fails_with(5, "0.5m", "t.gain = '0.5m' is not a number"));

    CS_CHECK_EQ_INT(cs_node_key_parse(&k_rows[6], "on", &t, g_err, sizeof g_err), CS_OK);
    CS_CHECK_EQ_INT(t.mode, 7);
    CS_CHECK(row_fails_with(6, "auto", "t.mode = 'auto' is not one of: off, on"));

    /* a broken row is our bug, reported as such rather than trusted */
    cs_node_key_info_t broken = k_rows[2];
    broken.min = "lots";
    CS_CHECK_EQ_INT(cs_node_key_parse(&broken, "1000", &t, g_err, sizeof g_err), CS_E_ARG);
    CS_CHECK(strstr(g_err, "internal") != NULL);
    broken = k_rows[4];
    broken.size = 2;
    CS_CHECK_EQ_INT(cs_node_key_parse(&broken, "1", &t, g_err, sizeof g_err), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_node_key_parse(NULL, "1", &t, g_err, sizeof g_err), CS_E_ARG);
}

/* ---- hostile input: a cheap in-test fuzz over mutations of the shipped file ----------------------- */

static uint64_t g_rng = 0x9e3779b97f4a7c15ull;
static uint32_t rnd(void) {
    g_rng ^= g_rng << 13;
    g_rng ^= g_rng >> 7;
    g_rng ^= g_rng << 17;
    return (uint32_t)(g_rng >> 32);
}

static void survives_mutated_input(void) {
    const char *shipped = read_whole(CS_CONFIG_INI_PATH);
    CS_CHECK(shipped != NULL);
    if (shipped == NULL) {
        return;
    }
    static char base[1 << 16];
    static char text[1 << 16];
    snprintf(base, sizeof base, "%s", shipped);
    size_t base_len = strlen(base);
    static const char alphabet[] = "[]=:;# \t\r\n\\\"'.-+e0123456789abcxyz_\x01\xEF\xBB\xBF\x7f\xff";
    int ok = 0;
    int failed = 0;
    int well_formed = 1;
    for (int iter = 0; iter < 3000; iter++) {
        memcpy(text, base, base_len + 1);
        size_t len = base_len;
        int edits = 1 + (int)(rnd() % 8u);
        for (int e = 0; e < edits && len > 0; e++) {
            size_t at = rnd() % len;
            uint32_t op = rnd() % 4u;
            char c = alphabet[rnd() % (sizeof alphabet - 1)];
            if (op == 0) {
                text[at] = c; /* overwrite */
            } else if (op == 1 && len + 1 < sizeof text) {
                memmove(text + at + 1, text + at, len - at + 1); /* insert */
                text[at] = c;
                len++;
            } else if (op == 2) {
                memmove(text + at, text + at + 1, len - at); /* delete */
                len--;
            } else {
                text[at] = '\0'; /* truncate */
                len = at;
            }
        }
        cs_node_config_t cfg;
        char err[96]; /* smaller than most messages: truncation must be safe */
        memset(err, 'Z', sizeof err);
        cs_status_t st = cs_config_load_string(text, &cfg, err, sizeof err);
        if (st == CS_OK) {
            ok++;
            well_formed &= err[0] == '\0';
            well_formed &= cs_params_check(&cfg.slam, NULL, NULL, 0) == CS_OK;
        } else {
            failed++;
            well_formed &= st == CS_E_PARAM && memchr(err, '\0', sizeof err) != NULL &&
                           strncmp(err, "<string>", 8) == 0;
        }
    }
    CS_CHECK(well_formed);
    CS_CHECK(ok > 0 && failed > 0); /* the mutations reach both outcomes */
    printf("     mutated inputs: %d loaded, %d rejected\n", ok, failed);
}

CS_TEST_MAIN(CS_CASE(shipped_file_is_the_defaults), CS_CASE(shipped_file_lists_and_documents_every_key),
             CS_CASE(tables_are_consistent), CS_CASE(empty_file_gives_defaults),
             CS_CASE(values_are_applied_and_the_rest_kept), CS_CASE(unknown_section_or_key),
             CS_CASE(key_in_wrong_section), CS_CASE(bad_numbers_name_key_and_value),
             CS_CASE(out_of_range_names_value_and_range), CS_CASE(duplicate_key_is_an_error),
             CS_CASE(integers_must_be_integral), CS_CASE(cross_field_rules_after_parsing), CS_CASE(algorithm_names),
             CS_CASE(seed_parsing), CS_CASE(syntax_problems_are_named), CS_CASE(failure_leaves_output_untouched),
             CS_CASE(missing_or_unreadable_file), CS_CASE(file_errors_carry_the_path_and_nul_bytes_are_caught),
             CS_CASE(node_key_types), CS_CASE(survives_mutated_input))
