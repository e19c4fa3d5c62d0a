// Eigen side of the EKF SLAM covariance work. Caller buffers are mapped, never copied or allocated:
// built with EIGEN_NO_MALLOC, -fno-exceptions, -fno-rtti; every product below is either fixed-size or a
// lazy (coefficient-wise) product, so no GEMM blocking workspace and no temporary is ever needed, and
// the order of operations is fixed (EIGEN_DONT_VECTORIZE: identical bits on SSE/AVX and NEON).
#include "cs_ekf_shim.h"

#include <Eigen/Core>
#include <cmath>

namespace {

using RowMajorX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using PMap = Eigen::Map<RowMajorX, Eigen::Unaligned, Eigen::OuterStride<>>;
using CPMap = Eigen::Map<const RowMajorX, Eigen::Unaligned, Eigen::OuterStride<>>;
using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Mat2 = Eigen::Matrix<double, 2, 2, Eigen::RowMajor>;
using Mat23 = Eigen::Matrix<double, 2, 3, Eigen::RowMajor>;
using Mat25 = Eigen::Matrix<double, 2, 5, Eigen::RowMajor>;
using WorkMap = Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>>;

PMap map_p(double *P, uint32_t dim, uint32_t stride) noexcept {
    return PMap(P, dim, dim, Eigen::OuterStride<>(stride));
}

// Symmetric element from lower-triangle storage.
template <typename M> double sym(const M &p, Eigen::Index r, Eigen::Index c) noexcept {
    return r >= c ? p(r, c) : p(c, r);
}

// Column c of the symmetric matrix, from the lower triangle: row c's head above, column c below.
template <typename M, typename V> void sym_col(const M &p, Eigen::Index dim, Eigen::Index c, V &&out) noexcept {
    out.head(c) = p.row(c).head(c).transpose();
    out.tail(dim - c) = p.col(c).segment(c, dim - c);
}

Mat3 sym3(const PMap &p) noexcept {
    Mat3 m;
    for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) {
            m(r, c) = sym(p, r, c);
        }
    }
    return m;
}

} // namespace

extern "C" void cs_ekf_shim_predict(double *P, uint32_t dim, uint32_t stride, const double F[9],
                                    const double Q[9]) noexcept {
    PMap p = map_p(P, dim, stride);
    const Eigen::Map<const Mat3> f(F);
    const Eigen::Map<const Mat3> q(Q);
    // Landmark-pose cross terms: rows r >= 3, columns 0..2 become P[r, 0:3] F^T.
    for (Eigen::Index r = 3; r < dim; ++r) {
        const Eigen::Matrix<double, 1, 3> row = p.row(r).head<3>();
        p.row(r).head<3>() = row.lazyProduct(f.transpose());
    }
    const Mat3 pxx = sym3(p);
    const Mat3 tmp = f.lazyProduct(pxx);
    const Mat3 nxx = tmp.lazyProduct(f.transpose()) + q;
    for (int r = 0; r < 3; ++r) {
        for (int c = 0; c <= r; ++c) {
            p(r, c) = 0.5 * (nxx(r, c) + nxx(c, r));
        }
    }
}

namespace {

// Rows of the state that H touches: pose 0..2 and landmark j, j+1.
void h_rows(uint32_t j, Eigen::Index rows[5]) noexcept {
    rows[0] = 0;
    rows[1] = 1;
    rows[2] = 2;
    rows[3] = j;
    rows[4] = static_cast<Eigen::Index>(j) + 1;
}

Mat25 h_full(const double Hx[6], const double Hm[4]) noexcept {
    Mat25 h;
    h.leftCols<3>() = Eigen::Map<const Mat23>(Hx);
    h.rightCols<2>() = Eigen::Map<const Mat2>(Hm);
    return h;
}

} // namespace

extern "C" void cs_ekf_shim_innovation(const double *P, uint32_t stride, uint32_t j, const double Hx[6],
                                       const double Hm[4], const double R[4], double S[4]) noexcept {
    const CPMap p(P, static_cast<Eigen::Index>(j) + 2, static_cast<Eigen::Index>(j) + 2, Eigen::OuterStride<>(stride));
    Eigen::Index rows[5];
    h_rows(j, rows);
    Eigen::Matrix<double, 5, 5> b;
    for (int r = 0; r < 5; ++r) {
        for (int c = 0; c < 5; ++c) {
            b(r, c) = sym(p, rows[r], rows[c]);
        }
    }
    const Mat25 h = h_full(Hx, Hm);
    const Eigen::Matrix<double, 2, 5> hb = h.lazyProduct(b);
    Mat2 s = hb.lazyProduct(h.transpose()) + Eigen::Map<const Mat2>(R);
    Eigen::Map<Mat2> out(S);
    out(0, 0) = s(0, 0);
    out(1, 1) = s(1, 1);
    out(0, 1) = out(1, 0) = 0.5 * (s(0, 1) + s(1, 0));
}

namespace {

// Kalman update over the NC state rows that H touches (rows[]: the pose's three, and a landmark's two
// when NC == 5), in Joseph form: P+ = (I - K H) P (I - K H)^T + K R K^T. With C = P H^T (n x 2) and
// S = H P H^T + R this is, exactly and for any gain K, P - K C^T - C K^T + K S K^T = P - K C^T - D K^T
// with D = C - K S: four products per element instead of forming I - K H, and, unlike P - K S K^T, an
// error in K (S^-1 rounded) changes P+ only to second order. Only the lower triangle is written. S is
// factorised (2x2 LDL^T); when it is not positive definite, or when a variance of P+ would come out
// negative or not finite, nothing is changed and a negative status is returned.
template <int NC>
int joseph_update(double *x, double *P, uint32_t dim, uint32_t stride, const Eigen::Index rows[NC],
                  const Eigen::Matrix<double, 2, NC, Eigen::RowMajor> &h, const double R[4], const double nu[2],
                  double *work) noexcept {
    PMap p = map_p(P, dim, stride);
    const Eigen::Index n = dim;
    // Columns 0..NC-1: the symmetric columns H touches; then row by row PHt over columns 0..1, K over
    // 2..3 and D over 4..5 (row i of each depends only on row i of the columns before).
    WorkMap cols(work, n, 6);
    for (int k = 0; k < NC; ++k) {
        sym_col(p, n, rows[k], cols.col(k));
    }
    Eigen::Matrix<double, NC, NC> b;
    for (int r = 0; r < NC; ++r) {
        for (int c = 0; c < NC; ++c) {
            b(r, c) = cols(rows[r], c);
        }
    }
    Mat2 s = h.lazyProduct(b).lazyProduct(h.transpose()) + Eigen::Map<const Mat2>(R);
    s(0, 1) = s(1, 0) = 0.5 * (s(0, 1) + s(1, 0));
    // LDL^T of S (no square root): S = [1 0; l 1] diag(d0, d1) [1 l; 0 1], and S^-1 from it.
    const double d0 = s(0, 0);
    if (!(d0 > 0.0) || !std::isfinite(d0)) {
        return CS_EKF_SHIM_E_FACTOR;
    }
    const double l = s(1, 0) / d0, d1 = s(1, 1) - l * s(1, 0);
    if (!(d1 > 0.0) || !std::isfinite(d1)) {
        return CS_EKF_SHIM_E_FACTOR;
    }
    Mat2 si;
    si(1, 1) = 1.0 / d1;
    si(0, 1) = si(1, 0) = -l * si(1, 1);
    si(0, 0) = 1.0 / d0 + l * l * si(1, 1);
    for (Eigen::Index i = 0; i < n; ++i) {
        const Eigen::Matrix<double, 1, NC> ci = cols.row(i).template head<NC>();
        const Eigen::Matrix<double, 1, 2> c = ci.lazyProduct(h.transpose());
        const Eigen::Matrix<double, 1, 2> k = c.lazyProduct(si);
        const Eigen::Matrix<double, 1, 2> d = c - k.lazyProduct(s);
        cols(i, 0) = c(0);
        cols(i, 1) = c(1);
        cols(i, 2) = k(0);
        cols(i, 3) = k(1);
        cols(i, 4) = d(0);
        cols(i, 5) = d(1);
    }
    // Every variance of P+ first: a factorisation that went wrong shows here, before anything changed.
    for (Eigen::Index i = 0; i < n; ++i) {
        const double v = p(i, i) - cols(i, 2) * cols(i, 0) - cols(i, 3) * cols(i, 1) - cols(i, 4) * cols(i, 2) -
                         cols(i, 5) * cols(i, 3);
        if (!(v >= 0.0) || !std::isfinite(v)) {
            return CS_EKF_SHIM_E_VARIANCE;
        }
    }
    const Eigen::Map<const Eigen::Vector2d> innov(nu);
    Eigen::Map<Eigen::VectorXd> xs(x, n);
    xs.noalias() += cols.middleCols<2>(2).lazyProduct(innov);
    // Lower triangle: P[i, 0..i] -= K[i] C[0..i]^T + D[i] K[0..i]^T.
    for (Eigen::Index i = 0; i < n; ++i) {
        const Eigen::Matrix<double, 1, 2> ki(cols(i, 2), cols(i, 3));
        const Eigen::Matrix<double, 1, 2> di(cols(i, 4), cols(i, 5));
        p.row(i).head(i + 1).noalias() -= ki.lazyProduct(cols.leftCols<2>().topRows(i + 1).transpose());
        p.row(i).head(i + 1).noalias() -= di.lazyProduct(cols.middleCols<2>(2).topRows(i + 1).transpose());
    }
    return 0;
}

} // namespace

extern "C" int cs_ekf_shim_update(double *x, double *P, uint32_t dim, uint32_t stride, uint32_t j, const double Hx[6],
                                  const double Hm[4], const double R[4], const double nu[2], double *work) noexcept {
    Eigen::Index rows[5];
    h_rows(j, rows);
    return joseph_update<5>(x, P, dim, stride, rows, h_full(Hx, Hm), R, nu, work);
}

extern "C" int cs_ekf_shim_update_pose(double *x, double *P, uint32_t dim, uint32_t stride, const double Hx[6],
                                       const double R[4], const double nu[2], double *work) noexcept {
    const Eigen::Index rows[3] = {0, 1, 2};
    return joseph_update<3>(x, P, dim, stride, rows, Eigen::Map<const Mat23>(Hx), R, nu, work);
}

extern "C" void cs_ekf_shim_augment(double *x, double *P, uint32_t dim, uint32_t stride, const double Gx[6],
                                    const double Gz[4], const double R[4], const double m[2], double *work) noexcept {
    PMap p = map_p(P, dim + 2, stride);
    const Eigen::Index n = dim;
    const Eigen::Map<const Mat23> gx(Gx);
    const Eigen::Map<const Mat2> gz(Gz);
    const Eigen::Map<const Mat2> r(R);
    WorkMap c3(work, n, 3);
    for (int k = 0; k < 3; ++k) {
        sym_col(p, n, k, c3.col(k));
    }
    // New rows: Gx * (columns 0..2)^T over the existing state.
    for (int a = 0; a < 2; ++a) {
        p.row(n + a).head(n).noalias() = gx.row(a).lazyProduct(c3.transpose());
    }
    const Mat3 pxx = sym3(p);
    const Mat2 block = gx.lazyProduct(pxx).lazyProduct(gx.transpose()) + gz.lazyProduct(r).lazyProduct(gz.transpose());
    p(n, n) = block(0, 0);
    p(n + 1, n) = 0.5 * (block(1, 0) + block(0, 1));
    p(n + 1, n + 1) = block(1, 1);
    x[n] = m[0];
    x[n + 1] = m[1];
}

extern "C" void cs_ekf_shim_remove(double *x, double *P, uint32_t dim, uint32_t stride, uint32_t j) noexcept {
    const Eigen::Index last = static_cast<Eigen::Index>(dim) - 2;
    const Eigen::Index jj = j;
    if (jj == last) {
        return;
    }
    PMap p = map_p(P, dim, stride);
    for (int a = 0; a < 2; ++a) {
        const Eigen::Index t = jj + a, s = last + a;
        p.row(t).head(jj) = p.row(s).head(jj);
        const Eigen::Index len = last - (jj + 2);
        if (len > 0) {
            p.col(t).segment(jj + 2, len) = p.row(s).segment(jj + 2, len).transpose();
        }
    }
    p(jj, jj) = p(last, last);
    p(jj + 1, jj) = p(last + 1, last);
    p(jj + 1, jj + 1) = p(last + 1, last + 1);
    x[jj] = x[last];
    x[jj + 1] = x[last + 1];
}
