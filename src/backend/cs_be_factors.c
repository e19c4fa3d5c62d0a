/* The smoother's factors, each residual with its Jacobian (tests/test_backend.c checks every one
 * against numerical differentiation).
 *
 * Between (odometry) factor, keyframe i -> j, odometry z = (dx, dy, dyaw) over dist and dt, and the
 * calibration residuals cal = (b gyro bias rad/s, k curvature rad/m, s speed scale, q slip 1/(m/s^2)):
 *   e = [ R(-yaw_i) (p_j - p_i) - (1 + s) (dx, dy) + q dE u ;  wrap(yaw_j - yaw_i - (dyaw - b t + k dist)) ]
 * with dE the change of v^2/2 over the stretch and u its unit direction,
 * where t is the stretch's time while moving (cs_be_moving_s). 
 * Range-bearing factor, keyframe x, cone m, detection o in the vehicle frame:
 *   e = R(-yaw) (m - p) - o, with the detection's range-bearing noise carried to the vehicle frame. */
#include "cs_be.h"
#include "cs_assoc.h"
#include "cs_math.h"
#include "cs_motion.h"

double cs_be_moving_s(const cs_motion_t *z) {
    /* The online calibration learns the gyro bias exactly while standing; the residual is what driving
     * leaves. A stretch slower than 1 m/s on average (a start from standstill) carries none of it. */
    return z->dist_m >= 1.0 * z->dt_s ? z->dt_s : 0.0;
}

cs_motion_t cs_be_odometry(const cs_be_t *be, uint32_t k) {
    cs_motion_t z = be->kf[k].odo;
    double fix = be->kf[k].dyaw_fix_rad;
    if (fix != 0.0) {
        /* The heading error grew over the stretch: its end point turns by half of it. */
        double s, c;
        cs_sincos(0.5 * fix, &s, &c);
        double dx = z.dx_m;
        z.dx_m = c * dx - s * z.dy_m;
        z.dy_m = s * dx + c * z.dy_m;
        z.dyaw_rad = cs_wrap_pi(z.dyaw_rad + fix);
    }
    return z;
}

void cs_be_between(const cs_pose_t *xi, const cs_pose_t *xj, const cs_motion_t *z, double dke_m2ps2,
                   const double cal[CS_BE_CAL_N], double e[3], double ji[3][3], double jj[3][3],
                   double jc[3][CS_BE_CAL_N]) {
    double s, c;
    cs_sincos(xi->yaw_rad, &s, &c);
    double dx = xj->x_m - xi->x_m, dy = xj->y_m - xi->y_m;
    double scale = 1.0 + cal[2];
    /* Slip: the wheels over-read the distance by cal[3] per unit of kinetic-energy change, along the
     * direction driven. */
    double len = z->dist_m > 1e-9 ? z->dist_m : 1e-9;
    double ux = z->dx_m / len, uy = z->dy_m / len;
    e[0] = c * dx + s * dy - scale * z->dx_m + cal[3] * dke_m2ps2 * ux;
    e[1] = -s * dx + c * dy - scale * z->dy_m + cal[3] * dke_m2ps2 * uy;
    e[2] = cs_wrap_pi(xj->yaw_rad - xi->yaw_rad - (z->dyaw_rad - cal[0] * cs_be_moving_s(z) + cal[1] * z->dist_m));
    double jin[3][3] = {{-c, -s, -s * dx + c * dy}, {s, -c, -c * dx - s * dy}, {0.0, 0.0, -1.0}};
    double jjn[3][3] = {{c, s, 0.0}, {-s, c, 0.0}, {0.0, 0.0, 1.0}};
    double jcn[3][CS_BE_CAL_N] = {{0.0, 0.0, -z->dx_m, dke_m2ps2 * ux},
                                  {0.0, 0.0, -z->dy_m, dke_m2ps2 * uy},
                                  {cs_be_moving_s(z), -z->dist_m, 0.0, 0.0}};
    for (int a = 0; a < 3; a++) {
        for (int b = 0; b < 3; b++) {
            ji[a][b] = jin[a][b];
            jj[a][b] = jjn[a][b];
        }
        for (int b = 0; b < CS_BE_CAL_N; b++) {
            jc[a][b] = jcn[a][b];
        }
    }
}

void cs_be_rangebearing(const cs_pose_t *x, double mx_m, double my_m, const cs_be_obs_t *z, double e[2],
                        double jx[2][3], double jm[2][2]) {
    double s, c;
    cs_sincos(x->yaw_rad, &s, &c);
    double dx = mx_m - x->x_m, dy = my_m - x->y_m;
    e[0] = c * dx + s * dy - z->x_m;
    e[1] = -s * dx + c * dy - z->y_m;
    jx[0][0] = -c;
    jx[0][1] = -s;
    jx[0][2] = -s * dx + c * dy;
    jx[1][0] = s;
    jx[1][1] = -c;
    jx[1][2] = -c * dx - s * dy;
    jm[0][0] = c;
    jm[0][1] = s;
    jm[1][0] = -s;
    jm[1][1] = c;
}

static bool inverse3(double a[3][3], double out[3][3]) {
    double c00 = a[1][1] * a[2][2] - a[1][2] * a[2][1];
    double c01 = a[1][2] * a[2][0] - a[1][0] * a[2][2];
    double c02 = a[1][0] * a[2][1] - a[1][1] * a[2][0];
    double det = a[0][0] * c00 + a[0][1] * c01 + a[0][2] * c02;
    if (!(det > 0.0)) {
        return false;
    }
    out[0][0] = c00 / det;
    out[0][1] = (a[0][2] * a[2][1] - a[0][1] * a[2][2]) / det;
    out[0][2] = (a[0][1] * a[1][2] - a[0][2] * a[1][1]) / det;
    out[1][0] = c01 / det;
    out[1][1] = (a[0][0] * a[2][2] - a[0][2] * a[2][0]) / det;
    out[1][2] = (a[0][2] * a[1][0] - a[0][0] * a[1][2]) / det;
    out[2][0] = c02 / det;
    out[2][1] = (a[0][1] * a[2][0] - a[0][0] * a[2][1]) / det;
    out[2][2] = (a[0][0] * a[1][1] - a[0][1] * a[1][0]) / det;
    return true;
}

void cs_be_between_info(const cs_params_t *p, const cs_motion_t *z, double w[3][3]) {
    double q[3][3];
    cs_motion_t white = *z;
    if (p->be_heading_fix) {
        /* The calibration's unlearnt error is one slowly walking bias, not noise drawn afresh each
         * stretch; as white noise it made the first seconds (bias still unsure) the most flexible part of
         * the lap, and a closure's heading correction went there, turning the lap about the start. With
         * the heading fix the bias is re-estimated instead (cs_be_odometry), so only the motion's own
         * noise is left here. */
        white.yaw_var_rad2 = 0.0;
    }
    cs_motion_covariance(p, &white, 0.0, q);
    /* Floors: a stretch spent standing still still has a pose variable to pin. */
    q[0][0] += 1e-6;
    q[1][1] += 1e-6;
    q[2][2] += 1e-8;
    if (!inverse3(q, w)) {
        for (int a = 0; a < 3; a++) {
            for (int b = 0; b < 3; b++) {
                w[a][b] = a == b ? (a == 2 ? 1e8 : 1e6) : 0.0;
            }
        }
    }
    for (int a = 0; a < 3; a++) {
        for (int b = 0; b < 3; b++) {
            w[a][b] /= p->be_odom_var_scale;
        }
    }
    w[0][1] = w[1][0] = 0.5 * (w[0][1] + w[1][0]);
    w[0][2] = w[2][0] = 0.5 * (w[0][2] + w[2][0]);
    w[1][2] = w[2][1] = 0.5 * (w[1][2] + w[2][1]);
}

void cs_be_rangebearing_info(const cs_params_t *p, const cs_be_obs_t *z, double w[2][2]) {
    double r[2][2];
    cs_obs_noise(p, z->range_m, r);
    double range = z->range_m > 1e-3 ? z->range_m : 1e-3;
    double sb, cb;
    cs_sincos(z->bearing_rad, &sb, &cb);
    /* J = d(x, y)/d(range, bearing) = [[cb, -range sb], [sb, range cb]]; cov = J r J^T. */
    double j[2][2] = {{cb, -range * sb}, {sb, range * cb}};
    double jr[2][2];
    for (int a = 0; a < 2; a++) {
        for (int b = 0; b < 2; b++) {
            jr[a][b] = j[a][0] * r[0][b] + j[a][1] * r[1][b];
        }
    }
    double cov[2][2];
    for (int a = 0; a < 2; a++) {
        for (int b = 0; b < 2; b++) {
            cov[a][b] = jr[a][0] * j[b][0] + jr[a][1] * j[b][1];
        }
    }
    cov[0][0] += 1e-6;
    cov[1][1] += 1e-6;
    double det = cov[0][0] * cov[1][1] - cov[0][1] * cov[1][0];
    w[0][0] = cov[1][1] / det;
    w[1][1] = cov[0][0] / det;
    w[0][1] = w[1][0] = -0.5 * (cov[0][1] + cov[1][0]) / det;
}
