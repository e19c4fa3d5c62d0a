/*
 * The EKF SLAM covariance work, done with Eigen over caller buffers (extern "C", no heap, noexcept).
 *
 * P is dim x dim, row-major with row stride `stride`; only its lower triangle (row >= column) is read
 * or written: the matrix is symmetric by construction. Landmark j occupies rows/columns j, j+1.
 * `work` must hold at least 6 * dim doubles. The updates return 0 on success and, changing nothing,
 * CS_EKF_SHIM_E_FACTOR when the innovation covariance is not positive definite (its LDL^T fails) or
 * CS_EKF_SHIM_E_VARIANCE when a variance of the updated P would come out negative or not finite.
 */
#ifndef CONESLAM_CS_EKF_SHIM_H
#define CONESLAM_CS_EKF_SHIM_H

#include <stdint.h>

#ifdef __cplusplus
#define CS_SHIM_NOEXCEPT noexcept
extern "C" {
#else
#define CS_SHIM_NOEXCEPT
#endif

/* P := F~ P F~^T + Q~ where F~ = diag(F, I) and Q~ = diag(Q, 0); F and Q are 3x3 row-major. */
void cs_ekf_shim_predict(double *P, uint32_t dim, uint32_t stride, const double F[9],
                         const double Q[9]) CS_SHIM_NOEXCEPT;

/* Innovation covariance S = H P H^T + R of one landmark observation, H = [Hx (2x3) at the pose,
 * Hm (2x2) at landmark j]. S is 2x2 row-major. */
void cs_ekf_shim_innovation(const double *P, uint32_t stride, uint32_t j, const double Hx[6], const double Hm[4],
                            const double R[4], double S[4]) CS_SHIM_NOEXCEPT;

#define CS_EKF_SHIM_E_FACTOR (-1)
#define CS_EKF_SHIM_E_VARIANCE (-2)

/* Kalman update with innovation nu, H as for cs_ekf_shim_innovation: x += K nu and, in Joseph form,
 * P := (I - K H) P (I - K H)^T + K R K^T (symmetric positive semi-definite by construction). */
int cs_ekf_shim_update(double *x, double *P, uint32_t dim, uint32_t stride, uint32_t j, const double Hx[6],
                       const double Hm[4], const double R[4], const double nu[2], double *work) CS_SHIM_NOEXCEPT;

/* The same update for a measurement of the pose only, H = [Hx (2x3), 0]: an observation of a landmark
 * kept outside the joint state, whose own covariance the caller has added to R. */
int cs_ekf_shim_update_pose(double *x, double *P, uint32_t dim, uint32_t stride, const double Hx[6], const double R[4],
                            const double nu[2], double *work) CS_SHIM_NOEXCEPT;

/* Appends a landmark at rows dim, dim+1 with mean m: its covariance rows are Gx * P[0:3, :] and
 * Gx Pxx Gx^T + Gz R Gz^T. With Gx = 0, Gz = I and R = its 2x2 covariance it appends a landmark
 * uncorrelated with the rest of the state (a frozen landmark re-entering). */
void cs_ekf_shim_augment(double *x, double *P, uint32_t dim, uint32_t stride, const double Gx[6], const double Gz[4],
                         const double R[4], const double m[2], double *work) CS_SHIM_NOEXCEPT;

/* Removes landmark j by moving the last landmark into its rows (the caller re-indexes it). */
void cs_ekf_shim_remove(double *x, double *P, uint32_t dim, uint32_t stride, uint32_t j) CS_SHIM_NOEXCEPT;

#ifdef __cplusplus
}
#endif

#endif
