/* The smoother: Levenberg-Marquardt over the record's variables (keyframe poses, cones, three
 * calibration residuals), linearise -> solve -> update, the normal equations in profile storage
 * under a reverse Cuthill-McKee order (the pose chain is banded; the loop closure and the
 * calibration add a second front and a dense border, both of which the profile holds exactly).
 * Every phase is resumable so that a frame spends at most be_work_per_frame multiply-adds here. */
#include <math.h>
#include <string.h>

#include "cs_assoc.h"
#include "cs_be.h"
#include "cs_math.h"
#include "cs_sky.h"

#define NO_NODE UINT32_MAX
#define CAL_N ((uint32_t)CS_BE_CAL_N)
#define MAX_COLS (6u + CAL_N)

static uint32_t cal_var(const cs_be_t *be) {
    return be->n_var - CAL_N;
}

/* The solved cone of an observation, or NO_NODE. */
static uint32_t obs_node(const cs_be_t *be, const cs_be_obs_t *z) {
    return be->node_of_lm[cs_be_root(be, z->lm)];
}

static double huber(const cs_params_t *p, double m2, double *weight) {
    double k = p->be_huber_k;
    if (m2 <= k * k) {
        *weight = 1.0;
        return m2;
    }
    double m = cs_sqrt(m2);
    *weight = k / m;
    return 2.0 * k * m - k * k;
}

/* ---- cost ------------------------------------------------------------------------------------ */

static double quad3(double w[3][3], const double e[3], uint32_t n) {
    double s = 0.0;
    for (uint32_t a = 0; a < n; a++) {
        for (uint32_t b = 0; b < n; b++) {
            s += e[a] * w[a][b] * e[b];
        }
    }
    return s;
}

double cs_be_dke(const cs_be_t *be, uint32_t k) {
    double v0 = be->kf[k - 1].speed_mps, v1 = be->kf[k].speed_mps;
    return 0.5 * (v1 * v1 - v0 * v0);
}

static void prior_pose_residual(const cs_be_t *be, double e[3]) {
    e[0] = be->kf[0].pose.x_m - be->start.x_m;
    e[1] = be->kf[0].pose.y_m - be->start.y_m;
    e[2] = cs_wrap_pi(be->kf[0].pose.yaw_rad - be->start.yaw_rad);
}

static void cal_sigmas(const cs_params_t *p, double sig[CS_BE_CAL_N]) {
    sig[0] = p->be_gyro_bias_sigma_radps;
    sig[1] = p->be_curvature_sigma_radpm;
    sig[2] = p->be_speed_scale_sigma;
    sig[3] = p->be_slip_sigma_pmps2;
}

/* The priors' cost. */
static double prior_cost(const cs_slam_t *slam) {
    const cs_be_t *be = &slam->be;
    double e[3], w[3][3] = {{1e6, 0, 0}, {0, 1e6, 0}, {0, 0, 1e8}}, sig[CS_BE_CAL_N];
    prior_pose_residual(be, e);
    double cost = quad3(w, e, 3);
    cal_sigmas(&slam->params, sig);
    for (uint32_t i = 0; i < CAL_N; i++) {
        cost += be->calib[i] * be->calib[i] / (sig[i] * sig[i]);
    }
    return cost;
}

/* Factors are numbered: 0 .. n_kf - 2 the between factors (keyframe f -> f + 1), then the
 * range-bearing factors in record order. */
static uint32_t n_factors(const cs_be_t *be) {
    return be->s_kf - 1u + be->s_obs;
}

/* One factor's robust cost at the current estimate (0 for a detection of an unsolved cone). */
static double factor_cost(const cs_slam_t *slam, uint32_t f) {
    const cs_be_t *be = &slam->be;
    const cs_params_t *p = &slam->params;
    double e[3], w[3][3];
    if (f + 1u < be->s_kf) {
        uint32_t k = f + 1u;
        double j1[3][3], j2[3][3], j3[3][CS_BE_CAL_N];
        cs_motion_t z = cs_be_odometry(be, k);
        cs_be_between(&be->kf[k - 1].pose, &be->kf[k].pose, &z, cs_be_dke(be, k), be->calib, e, j1, j2, j3);
        cs_be_between_info(p, &be->kf[k].odo, w);
        return quad3(w, e, 3);
    }
    const cs_be_obs_t *z = &be->obs[f - (be->s_kf - 1u)];
    if (obs_node(be, z) == NO_NODE) {
        return 0.0;
    }
    const cs_be_lm_t *m = &be->lm[cs_be_root(be, z->lm)];
    double jx[2][3], jm[2][2], w2[2][2], weight;
    cs_be_rangebearing(&be->kf[z->kf].pose, m->x_m, m->y_m, z, e, jx, jm);
    cs_be_rangebearing_info(p, z, w2);
    double m2 = e[0] * (w2[0][0] * e[0] + w2[0][1] * e[1]) + e[1] * (w2[1][0] * e[0] + w2[1][1] * e[1]);
    return huber(p, m2, &weight);
}

double cs_be_cost(const cs_slam_t *slam) {
    double cost = prior_cost(slam);
    for (uint32_t f = 0; f < n_factors(&slam->be); f++) {
        cost += factor_cost(slam, f);
    }
    return cost;
}

/* Work units (about a nanosecond each on this class of CPU, see docs/backend.md): what evaluating and
 * linearising one factor cost, next to one multiply-add of the factorisation. */
#define WORK_COST_FACTOR 250.0
#define WORK_LINEARISE_FACTOR 500.0

/* Sums the cost from factor be->fcursor on within the budget, in factor order (so the sum has the
 * same bits however it is sliced); true when all were summed into be->eval_cost. */
static bool evaluate_rows(cs_slam_t *slam, double budget, double *work) {
    cs_be_t *be = &slam->be;
    if (be->fcursor == 0) {
        be->eval_cost = prior_cost(slam);
    }
    double spent = 0.0;
    uint32_t n = n_factors(be);
    while (be->fcursor < n && spent < budget) {
        be->eval_cost += factor_cost(slam, be->fcursor++);
        spent += WORK_COST_FACTOR;
    }
    *work += spent;
    return be->fcursor >= n;
}

/* ---- prepare: variables, order, profile ------------------------------------------------------ */

static void number_cones(cs_be_t *be) {
    /* A cone is solved when the detections tied to it and to the cones merged into it now (re-association
     * moves detections) number at least two: a cone left with none would be a variable without a factor. */
    for (uint32_t i = 0; i < be->s_lm; i++) {
        be->node_of_lm[i] = 0;
    }
    for (uint32_t o = 0; o < be->s_obs; o++) {
        be->node_of_lm[cs_be_root(be, be->obs[o].lm)]++;
    }
    be->n_nodes = be->s_kf;
    for (uint32_t i = 0; i < be->s_lm; i++) {
        if (be->lm[i].merged_into == CS_SLOT_NONE && be->node_of_lm[i] >= 2) {
            be->node_lm[be->n_nodes - be->s_kf] = i;
            be->node_of_lm[i] = be->n_nodes++;
        } else {
            be->node_of_lm[i] = NO_NODE;
        }
    }
    for (uint32_t i = 0; i < be->s_lm; i++) {
        if (be->lm[i].merged_into != CS_SLOT_NONE) {
            be->node_of_lm[i] = be->node_of_lm[cs_be_root(be, i)];
        }
    }
    be->node_kf_n = be->s_kf;
}

static void build_graph(cs_be_t *be) {
    uint32_t n = be->n_nodes;
    uint32_t *deg = be->bfs_level; /* scratch */
    for (uint32_t v = 0; v < n; v++) {
        deg[v] = 0;
    }
    for (uint32_t k = 1; k < be->s_kf; k++) {
        deg[k - 1]++;
        deg[k]++;
    }
    for (uint32_t o = 0; o < be->s_obs; o++) {
        uint32_t c = obs_node(be, &be->obs[o]);
        if (c != NO_NODE) {
            deg[be->obs[o].kf]++;
            deg[c]++;
        }
    }
    be->adj_start[0] = 0;
    for (uint32_t v = 0; v < n; v++) {
        be->adj_start[v + 1] = be->adj_start[v] + deg[v];
        deg[v] = be->adj_start[v];
    }
    for (uint32_t k = 1; k < be->s_kf; k++) {
        be->adj[deg[k - 1]++] = k;
        be->adj[deg[k]++] = k - 1;
    }
    for (uint32_t o = 0; o < be->s_obs; o++) {
        uint32_t c = obs_node(be, &be->obs[o]);
        if (c != NO_NODE) {
            be->adj[deg[be->obs[o].kf]++] = c;
            be->adj[deg[c]++] = be->obs[o].kf;
        }
    }
}

static uint32_t node_dim(const cs_be_t *be, uint32_t v) {
    return v < be->node_kf_n ? 3u : 2u;
}

/* Lays out the profile: returns false when it does not fit CS_BE_PROFILE. */
static bool layout(cs_be_t *be) {
    uint32_t n = be->n_nodes;
    cs_sky_order_rcm(n, be->adj_start, be->adj, be->order, be->pos_of, be->bfs_level);
    uint32_t var = 0;
    for (uint32_t p = 0; p < n; p++) {
        be->var_of[be->order[p]] = var;
        var += node_dim(be, be->order[p]);
    }
    be->n_var = var + CAL_N;
    uint32_t cal_first = var;
    for (uint32_t v = 0; v < n; v++) {
        uint32_t first = be->pos_of[v];
        for (uint32_t e = be->adj_start[v]; e < be->adj_start[v + 1]; e++) {
            if (be->pos_of[be->adj[e]] < first) {
                first = be->pos_of[be->adj[e]];
            }
        }
        uint32_t fc = be->var_of[be->order[first]];
        for (uint32_t d = 0; d < node_dim(be, v); d++) {
            be->first_col[be->var_of[v] + d] = fc;
        }
        if (v < be->node_kf_n && be->var_of[v] < cal_first) {
            cal_first = be->var_of[v];
        }
    }
    for (uint32_t d = 0; d < CAL_N; d++) {
        be->first_col[var + d] = cal_first;
    }
    return cs_sky_layout(be->n_var, be->first_col, be->row_ptr, CS_BE_PROFILE) != 0;
}

static void abandon(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    be->status.numeric_failures++;
    be->phase = CS_BE_IDLE;
    be->status.mode = CS_MODE_MAPPING;
}

static void prepare(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    /* The solve works on the record as it is now; recording goes on behind it. */
    be->s_kf = be->n_kf;
    be->s_obs = be->n_obs;
    be->s_lm = be->n_lm;
    number_cones(be);
    build_graph(be);
    if (!layout(be)) {
        abandon(slam);
        return;
    }
    be->status.variables = be->n_var;
    be->status.profile_entries = be->row_ptr[be->n_var];
    be->lambda = 1e-4;
    be->round_iterations = 0;
    be->fcursor = 0;
    be->eval_trial = false;
    be->phase = CS_BE_EVALUATE;
}

/* ---- linearise ------------------------------------------------------------------------------- */

/* Adds one factor's J^T W J and J^T W e. Blocks: nb variables at var[b] of dim[b]; jac is rdim rows
 * of the concatenated columns (at most MAX_COLS). */
static void accumulate(cs_be_t *be, uint32_t rdim, const double *e, const double *w, double weight, uint32_t nb,
                       const uint32_t *var, const uint32_t *dim, double jac[3][MAX_COLS]) {
    uint32_t gcol[MAX_COLS], nc = 0;
    for (uint32_t b = 0; b < nb; b++) {
        for (uint32_t d = 0; d < dim[b]; d++) {
            gcol[nc++] = var[b] + d;
        }
    }
    double jtw[MAX_COLS][3];
    for (uint32_t c = 0; c < nc; c++) {
        for (uint32_t r = 0; r < rdim; r++) {
            double s = 0.0;
            for (uint32_t q = 0; q < rdim; q++) {
                s += jac[q][c] * w[q * rdim + r];
            }
            jtw[c][r] = s * weight;
        }
    }
    for (uint32_t c = 0; c < nc; c++) {
        double gs = 0.0;
        for (uint32_t r = 0; r < rdim; r++) {
            gs += jtw[c][r] * e[r];
        }
        be->g[gcol[c]] += gs;
        for (uint32_t d = 0; d < nc; d++) {
            if (gcol[c] < gcol[d]) {
                continue;
            }
            double hs = 0.0;
            for (uint32_t r = 0; r < rdim; r++) {
                hs += jtw[c][r] * jac[r][d];
            }
            *cs_sky_at(be->h, be->row_ptr, be->first_col, gcol[c], gcol[d]) += hs;
        }
    }
}

static void linearise_between(cs_slam_t *slam, uint32_t k) {
    cs_be_t *be = &slam->be;
    double e[3], ji[3][3], jj[3][3], jc[3][CS_BE_CAL_N], w[3][3], jac[3][MAX_COLS];
    cs_motion_t z = cs_be_odometry(be, k);
    cs_be_between(&be->kf[k - 1].pose, &be->kf[k].pose, &z, cs_be_dke(be, k), be->calib, e, ji, jj, jc);
    cs_be_between_info(&slam->params, &be->kf[k].odo, w);
    for (uint32_t r = 0; r < 3; r++) {
        for (uint32_t c = 0; c < 3; c++) {
            jac[r][c] = ji[r][c];
            jac[r][3 + c] = jj[r][c];
        }
        for (uint32_t c = 0; c < CAL_N; c++) {
            jac[r][6 + c] = jc[r][c];
        }
    }
    uint32_t var[3] = {be->var_of[k - 1], be->var_of[k], cal_var(be)}, dim[3] = {3, 3, CAL_N};
    accumulate(be, 3, e, &w[0][0], 1.0, 3, var, dim, jac);
}

static void linearise_rangebearing(cs_slam_t *slam, const cs_be_obs_t *z) {
    cs_be_t *be = &slam->be;
    uint32_t node = obs_node(be, z);
    if (node == NO_NODE) {
        return;
    }
    const cs_be_lm_t *m = &be->lm[cs_be_root(be, z->lm)];
    double e[3] = {0}, jx[2][3], jm[2][2], w[2][2], weight, jac[3][MAX_COLS];
    cs_be_rangebearing(&be->kf[z->kf].pose, m->x_m, m->y_m, z, e, jx, jm);
    cs_be_rangebearing_info(&slam->params, z, w);
    double m2 = e[0] * (w[0][0] * e[0] + w[0][1] * e[1]) + e[1] * (w[1][0] * e[0] + w[1][1] * e[1]);
    (void)huber(&slam->params, m2, &weight);
    for (uint32_t r = 0; r < 2; r++) {
        for (uint32_t c = 0; c < 3; c++) {
            jac[r][c] = jx[r][c];
        }
        jac[r][3] = jm[r][0];
        jac[r][4] = jm[r][1];
    }
    uint32_t var[2] = {be->var_of[z->kf], be->var_of[node]}, dim[2] = {3, 2};
    accumulate(be, 2, e, &w[0][0], weight, 2, var, dim, jac);
}

static void linearise_priors(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    double e[3], w[3][3] = {{1e6, 0, 0}, {0, 1e6, 0}, {0, 0, 1e8}};
    double jac[3][MAX_COLS] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    prior_pose_residual(be, e);
    uint32_t var[1] = {be->var_of[0]}, dim[1] = {3};
    accumulate(be, 3, e, &w[0][0], 1.0, 1, var, dim, jac);
    double sig[CS_BE_CAL_N];
    cal_sigmas(&slam->params, sig);
    for (uint32_t i = 0; i < CAL_N; i++) {
        uint32_t v = cal_var(be) + i;
        be->g[v] += be->calib[i] / (sig[i] * sig[i]);
        *cs_sky_at(be->h, be->row_ptr, be->first_col, v, v) += 1.0 / (sig[i] * sig[i]);
    }
}

/* Fills H and g from factor be->fcursor on within the budget (the first call clears them and adds the
 * priors); when every factor is in, damps the diagonal and hands over to the factorisation. */
static void linearise_rows(cs_slam_t *slam, double budget, double *work) {
    cs_be_t *be = &slam->be;
    uint32_t entries = be->row_ptr[be->n_var];
    if (be->fcursor == 0) {
        memset(be->h, 0, (size_t)entries * sizeof be->h[0]);
        memset(be->g, 0, (size_t)be->n_var * sizeof be->g[0]);
        linearise_priors(slam);
        *work += 0.25 * (double)entries;
    }
    double spent = 0.0;
    uint32_t n = n_factors(be);
    while (be->fcursor < n && spent < budget) {
        uint32_t f = be->fcursor++;
        if (f + 1u < be->s_kf) {
            linearise_between(slam, f + 1u);
        } else {
            linearise_rangebearing(slam, &be->obs[f - (be->s_kf - 1u)]);
        }
        spent += WORK_LINEARISE_FACTOR;
    }
    *work += spent;
    if (be->fcursor < n) {
        return;
    }
    /* Marquardt damping: scale-free, and the priors keep every diagonal positive. */
    for (uint32_t i = 0; i < be->n_var; i++) {
        *cs_sky_at(be->h, be->row_ptr, be->first_col, i, i) *= 1.0 + be->lambda;
    }
    be->row_cursor = 0;
    be->phase = CS_BE_FACTOR;
}

/* ---- step ------------------------------------------------------------------------------------ */

static void save(cs_be_t *be) {
    for (uint32_t k = 0; k < be->s_kf; k++) {
        be->saved_pose[k] = be->kf[k].pose;
    }
    for (uint32_t i = 0; i < be->s_lm; i++) {
        be->saved_lm[i][0] = be->lm[i].x_m;
        be->saved_lm[i][1] = be->lm[i].y_m;
    }
    memcpy(be->saved_calib, be->calib, sizeof be->calib);
}

static void restore(cs_be_t *be) {
    for (uint32_t k = 0; k < be->s_kf; k++) {
        be->kf[k].pose = be->saved_pose[k];
    }
    for (uint32_t i = 0; i < be->s_lm; i++) {
        be->lm[i].x_m = be->saved_lm[i][0];
        be->lm[i].y_m = be->saved_lm[i][1];
    }
    memcpy(be->calib, be->saved_calib, sizeof be->calib);
}

/* Applies dx; returns the largest position change of a keyframe. */
static double apply(cs_be_t *be) {
    double max_m = 0.0;
    for (uint32_t k = 0; k < be->s_kf; k++) {
        const double *d = &be->dx[be->var_of[k]];
        be->kf[k].pose.x_m += d[0];
        be->kf[k].pose.y_m += d[1];
        be->kf[k].pose.yaw_rad = cs_wrap_pi(be->kf[k].pose.yaw_rad + d[2]);
        double m = d[0] * d[0] + d[1] * d[1];
        max_m = m > max_m ? m : max_m;
    }
    for (uint32_t v = be->node_kf_n; v < be->n_nodes; v++) {
        cs_be_lm_t *m = &be->lm[be->node_lm[v - be->node_kf_n]];
        m->x_m += be->dx[be->var_of[v]];
        m->y_m += be->dx[be->var_of[v] + 1];
    }
    for (uint32_t i = 0; i < CAL_N; i++) {
        be->calib[i] += be->dx[cal_var(be) + i];
    }
    return cs_sqrt(max_m);
}

static void end_iterations(cs_be_t *be) {
    be->round_iterations = 0;
    be->phase = CS_BE_REASSOCIATE;
    be->row_cursor = 0;
    be->merged_n = 0;
}

/* Solves for the step and applies it (the old estimate kept); its cost is evaluated next. */
static void step(cs_slam_t *slam, double *work) {
    cs_be_t *be = &slam->be;
    for (uint32_t i = 0; i < be->n_var; i++) {
        be->dx[i] = -be->g[i];
    }
    cs_sky_solve(be->h, be->row_ptr, be->first_col, be->n_var, be->dx);
    save(be);
    be->step_moved_m = apply(be);
    *work += 2.0 * (double)be->row_ptr[be->n_var] + 10.0 * (double)(be->s_kf + be->s_lm);
    be->fcursor = 0;
    be->eval_trial = true;
    be->phase = CS_BE_EVALUATE;
}

/* Accepts or rejects the step just evaluated (Levenberg-Marquardt), then iterates or ends. */
static void decide(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    double cost = be->eval_cost;
    be->status.iterations++;
    bool converged;
    if (cost < be->cost) {
        /* Converged: no keyframe moved by a millimetre, or the cost fell by less than 1e-4 of itself with
         * no keyframe moving 5 cm (a long step that gains little is a valley being crawled, not the end),
         * or by less than 1e-6 of itself. */
        double drop = be->cost - cost;
        converged = be->step_moved_m < 1e-3 || (drop < 1e-4 * be->cost && be->step_moved_m < 0.05) ||
                    drop < 1e-6 * be->cost;
        be->cost = cost;
        be->lambda = be->lambda * 0.1 > 1e-9 ? be->lambda * 0.1 : 1e-9;
    } else {
        restore(be);
        be->lambda *= 10.0;
        converged = be->lambda > 1e8 || be->step_moved_m < 1e-3;
    }
    if (converged || ++be->round_iterations >= slam->params.be_max_iterations) {
        end_iterations(be);
    } else {
        be->fcursor = 0;
        be->phase = CS_BE_LINEARISE;
    }
}

/* The cost of the estimate: the start of a solve, or a trial step. */
static void evaluate(cs_slam_t *slam, double budget, double *work) {
    cs_be_t *be = &slam->be;
    if (!evaluate_rows(slam, budget, work)) {
        return;
    }
    if (be->eval_trial) {
        decide(slam);
        return;
    }
    be->cost = be->eval_cost;
    if (be->merge_rounds == 0) {
        be->status.cost_initial = be->cost;
    }
    be->fcursor = 0;
    be->phase = CS_BE_LINEARISE;
}

/* ---- merge and finish ------------------------------------------------------------------------ */

/* ---- re-association ------------------------------------------------------------------------- */

#define CELL_N 4096u
#define CELL_M 2.0

static uint32_t cell_of(double x_m, double y_m) {
    int32_t cx = (int32_t)floor(x_m / CELL_M), cy = (int32_t)floor(y_m / CELL_M);
    return ((uint32_t)cx * 73856093u ^ (uint32_t)cy * 19349663u) & (CELL_N - 1u);
}

static void hash_cones(cs_be_t *be) {
    for (uint32_t c = 0; c < CELL_N; c++) {
        be->cell_head[c] = CS_SLOT_NONE;
    }
    for (uint32_t v = be->n_nodes; v-- > be->node_kf_n;) {
        uint32_t i = be->node_lm[v - be->node_kf_n];
        uint32_t c = cell_of(be->lm[i].x_m, be->lm[i].y_m);
        be->cell_next[i] = be->cell_head[c];
        be->cell_head[c] = i;
    }
}

/* The filter's colour rule (unknown matches any): a detection against a solved cone's vote. */
static bool tag_fits(uint8_t obs_tag, const cs_be_lm_t *m) {
    return cs_tag_compatible((cs_tag_t)obs_tag, cs_be_lm_tag(m));
}

/* The detection's Mahalanobis^2 to a cone from its keyframe's solved pose. */
static double obs_d2(const cs_slam_t *slam, const cs_be_obs_t *z, const cs_be_lm_t *m) {
    double e[2], jx[2][3], jm[2][2], w[2][2];
    cs_be_rangebearing(&slam->be.kf[z->kf].pose, m->x_m, m->y_m, z, e, jx, jm);
    cs_be_rangebearing_info(&slam->params, z, w);
    return e[0] * (w[0][0] * e[0] + w[0][1] * e[1]) + e[1] * (w[1][0] * e[0] + w[1][1] * e[1]);
}

/* Moves detections to the solved cone they fit clearly better (the filter's association, a closure's
 * merge or a drifted return can tie a detection to a neighbour), a bounded number per call. Returns
 * false while detections remain. */
static bool reassociate_rows(cs_slam_t *slam, double budget, double *work, uint32_t *moved) {
    cs_be_t *be = &slam->be;
    if (be->row_cursor == 0) {
        hash_cones(be);
        *work += (double)be->s_lm;
    }
    double spent = 0.0;
    while (be->row_cursor < be->s_obs && spent < budget) {
        cs_be_obs_t *z = &be->obs[be->row_cursor++];
        uint32_t cur = cs_be_root(be, z->lm);
        if (be->node_of_lm[cur] == NO_NODE) {
            continue;
        }
        double d2_cur = obs_d2(slam, z, &be->lm[cur]), best_d2 = d2_cur;
        uint32_t best = cur;
        double wx, wy;
        cs_be_obs_world(be, z, &wx, &wy);
        for (int dx = -1; dx <= 1; dx++) {
            for (int dy = -1; dy <= 1; dy++) {
                uint32_t cell = cell_of(wx + dx * CELL_M, wy + dy * CELL_M);
                for (uint32_t i = be->cell_head[cell], guard = 0; i != CS_SLOT_NONE && guard < be->s_lm;
                     i = be->cell_next[i], guard++) {
                    if (i == cur || !tag_fits(z->tag, &be->lm[i])) {
                        continue;
                    }
                    double d2 = obs_d2(slam, z, &be->lm[i]);
                    spent += 30.0;
                    if (d2 < best_d2) {
                        best_d2 = d2;
                        best = i;
                    }
                }
            }
        }
        /* Clearly nearer: the current cone is outside the 99 % gate and the new one explains it four
         * times better, or the current is of another colour. */
        if (best != cur && ((d2_cur > 9.21 && best_d2 < 0.25 * d2_cur) || !tag_fits(z->tag, &be->lm[cur]))) {
            z->lm = best;
            (*moved)++;
        }
        spent += 60.0;
    }
    *work += spent;
    return be->row_cursor >= be->s_obs;
}

/* Merges solved cones the solution put within be_merge_radius_m of each other, a bounded number of
 * rows per call; returns false while rows remain. */
static bool merge_rows(cs_slam_t *slam, double budget, double *work, uint32_t *merged) {
    cs_be_t *be = &slam->be;
    uint32_t n = be->n_nodes - be->node_kf_n;
    double r2 = slam->params.be_merge_radius_m * slam->params.be_merge_radius_m;
    double spent = 0.0;
    while (be->row_cursor < n) {
        cs_be_lm_t *a = &be->lm[be->node_lm[be->row_cursor]];
        for (uint32_t j = be->row_cursor + 1; j < n && a->merged_into == CS_SLOT_NONE; j++) {
            uint32_t bi = be->node_lm[j];
            cs_be_lm_t *b = &be->lm[bi];
            double dx = a->x_m - b->x_m, dy = a->y_m - b->y_m;
            if (b->merged_into == CS_SLOT_NONE && dx * dx + dy * dy < r2 &&
                cs_tag_compatible(cs_be_lm_tag(a), cs_be_lm_tag(b))) {
                /* The later cone joins the earlier (node order is record order). */
                b->merged_into = be->node_lm[be->row_cursor];
                for (uint32_t t = 0; t < 4; t++) {
                    uint32_t v = (uint32_t)a->votes[t] + b->votes[t];
                    a->votes[t] = (uint16_t)(v > UINT16_MAX ? UINT16_MAX : v);
                }
                (*merged)++;
            }
        }
        spent += (double)(n - be->row_cursor) * 6.0;
        be->row_cursor++;
        if (spent >= budget) {
            break;
        }
    }
    *work += spent;
    return be->row_cursor >= n;
}

/* Each solved cone's information from its own factors at the solution: the covariance handed to the
 * filter (conditional on the poses: a lower bound, floored by the filter). */
static void cone_information(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    for (uint32_t i = 0; i < be->s_lm; i++) {
        be->lm[i].info[0] = be->lm[i].info[1] = be->lm[i].info[2] = 0.0;
        be->lm[i].n_total = 0;
    }
    for (uint32_t o = 0; o < be->s_obs; o++) {
        const cs_be_obs_t *z = &be->obs[o];
        if (obs_node(be, z) == NO_NODE) {
            continue;
        }
        cs_be_lm_t *m = &be->lm[cs_be_root(be, z->lm)];
        double e[2], jx[2][3], jm[2][2], w[2][2];
        cs_be_rangebearing(&be->kf[z->kf].pose, m->x_m, m->y_m, z, e, jx, jm);
        cs_be_rangebearing_info(&slam->params, z, w);
        double a[2][2];
        for (int r = 0; r < 2; r++) {
            for (int c = 0; c < 2; c++) {
                a[r][c] = 0.0;
                for (int q = 0; q < 2; q++) {
                    for (int t = 0; t < 2; t++) {
                        a[r][c] += jm[q][r] * w[q][t] * jm[t][c];
                    }
                }
            }
        }
        m->info[0] += a[0][0];
        m->info[1] += a[0][1];
        m->info[2] += a[1][1];
        m->n_total++;
    }
}

static void finish(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    cone_information(slam);
    be->status.cost_final = be->cost;
    be->status.calib_gyro_bias_radps = be->calib[0];
    be->status.calib_curvature_radpm = be->calib[1];
    be->status.calib_speed_scale = be->calib[2];
    be->status.calib_slip_pmps2 = be->calib[3];
    double max_m = 0.0;
    for (uint32_t k = 0; k < be->s_kf; k++) {
        double dx = be->kf[k].pose.x_m - be->kf[k].fe_pose.x_m, dy = be->kf[k].pose.y_m - be->kf[k].fe_pose.y_m;
        double m = dx * dx + dy * dy;
        max_m = m > max_m ? m : max_m;
    }
    be->status.max_correction_m = cs_sqrt(max_m);
    be->phase = CS_BE_DONE;
}

bool cs_be_solve_slice(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    double budget = slam->params.be_work_per_frame, work = 0.0;
    if (be->phase != CS_BE_IDLE && be->phase != CS_BE_DONE) {
        be->status.slices++;
    }
    while (work < budget && be->phase != CS_BE_IDLE && be->phase != CS_BE_DONE) {
        switch (be->phase) {
        case CS_BE_PREPARE:
            prepare(slam);
            work += 20.0 * (double)(be->s_obs + be->s_kf + be->s_lm);
            break;
        case CS_BE_EVALUATE: evaluate(slam, budget - work, &work); break;
        case CS_BE_LINEARISE: linearise_rows(slam, budget - work, &work); break;
        case CS_BE_FACTOR: {
            cs_status_t st = cs_sky_factor(be->h, be->row_ptr, be->first_col, be->n_var, &be->row_cursor, budget - work,
                                           &work);
            if (st == CS_OK) {
                be->phase = CS_BE_STEP;
            } else if (st == CS_E_NUMERIC) {
                /* Not positive definite at this damping: damp more and relinearise. */
                be->lambda *= 10.0;
                be->status.iterations++;
                if (be->lambda > 1e8) {
                    end_iterations(be);
                } else {
                    be->fcursor = 0;
                    be->phase = CS_BE_LINEARISE;
                }
                be->row_cursor = 0;
            }
            break;
        }
        case CS_BE_STEP: step(slam, &work); break;
        case CS_BE_REASSOCIATE:
            if (reassociate_rows(slam, budget - work, &work, &be->merged_n)) {
                be->phase = CS_BE_MERGE;
                be->row_cursor = 0;
            }
            break;
        case CS_BE_MERGE:
            if (merge_rows(slam, budget - work, &work, &be->merged_n)) {
                if (be->merged_n > 0 && be->merge_rounds < 3) {
                    be->merge_rounds++;
                    be->phase = CS_BE_PREPARE;
                } else {
                    finish(slam);
                }
                be->merged_n = 0;
            }
            break;
        case CS_BE_IDLE:
        case CS_BE_DONE: break;
        }
    }
    return be->phase == CS_BE_DONE;
}
