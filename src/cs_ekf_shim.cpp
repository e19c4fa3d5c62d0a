// Eigen side of the EKF SLAM covariance work. Caller buffers are mapped, never copied or allocated:
// built with EIGEN_NO_MALLOC, -fno-exceptions, -fno-rtti; every product below is either fixed-size or a
// lazy (coefficient-wise) product, so no GEMM blocking workspace and no temporary is ever needed, and
// the order of operations is fixed (EIGEN_DONT_VECTORIZE: identical bits on SSE/AVX and NEON).
#include "cs_ekf_shim.h"

#include <Eigen/Core>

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
template <typename M>
double sym(const M &p, Eigen::Index r, Eigen::Index c) noexcept {
    return r >= c ? p(r, c) : p(c, r);
}

// Column c of the symmetric matrix, from the lower triangle: row c's head above, column c below.
template <typename M, typename V>
void sym_col(const M &p, Eigen::Index dim, Eigen::Index c, V &&out) noexcept {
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

}  // namespace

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

}  // namespace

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

extern "C" int cs_ekf_shim_update(double *x, double *P, uint32_t dim, uint32_t stride, uint32_t j, const double Hx[6],
                                  const double Hm[4], const double R[4], const double nu[2], double *work) noexcept {
    PMap p = map_p(P, dim, stride);
    const Eigen::Index n = dim;
    Eigen::Index rows[5];
    h_rows(j, rows);
    // C = the five symmetric columns H touches (n x 5). S comes from its rows 0..2, j, j+1; then
    // PHt = C H^T overwrites columns 0..1 and K = PHt S^-1 columns 2..3, row by row.
    WorkMap cols(work, n, 5);
    for (int k = 0; k < 5; ++k) {
        sym_col(p, n, rows[k], cols.col(k));
    }
    const Mat25 h = h_full(Hx, Hm);
    Mat2 s;
    {
        Eigen::Matrix<double, 5, 5> b;
        for (int r = 0; r < 5; ++r) {
            for (int c = 0; c < 5; ++c) {
                b(r, c) = cols(rows[r], c);
            }
        }
        s = h.lazyProduct(b).lazyProduct(h.transpose()) + Eigen::Map<const Mat2>(R);
        s(0, 1) = s(1, 0) = 0.5 * (s(0, 1) + s(1, 0));
    }
    const double det = s(0, 0) * s(1, 1) - s(0, 1) * s(1, 0);
    if (!(det > 0.0) || !(s(0, 0) > 0.0)) {
        return -1;
    }
    Mat2 si;
    si << s(1, 1) / det, -s(0, 1) / det, -s(1, 0) / det, s(0, 0) / det;
    // PHt row by row into columns 0..1 of C's storage (row i of PHt depends only on row i of C).
    for (Eigen::Index i = 0; i < n; ++i) {
        const Eigen::Matrix<double, 1, 5> ci = cols.row(i);
        const Eigen::Matrix<double, 1, 2> v = ci.lazyProduct(h.transpose());
        cols(i, 0) = v(0);
        cols(i, 1) = v(1);
    }
    // K = PHt S^-1 into columns 2..3.
    for (Eigen::Index i = 0; i < n; ++i) {
        const Eigen::Matrix<double, 1, 2> v(cols(i, 0), cols(i, 1));
        const Eigen::Matrix<double, 1, 2> k = v.lazyProduct(si);
        cols(i, 2) = k(0);
        cols(i, 3) = k(1);
    }
    const Eigen::Map<const Eigen::Vector2d> innov(nu);
    Eigen::Map<Eigen::VectorXd> xs(x, n);
    xs.noalias() += cols.middleCols<2>(2).lazyProduct(innov);
    // Lower triangle: P[i, 0..i] -= K[i] PHt[0..i]^T.
    for (Eigen::Index i = 0; i < n; ++i) {
        const Eigen::Matrix<double, 1, 2> ki(cols(i, 2), cols(i, 3));
        p.row(i).head(i + 1).noalias() -= ki.lazyProduct(cols.leftCols<2>().topRows(i + 1).transpose());
        if (p(i, i) < 1e-12) {
            p(i, i) = 1e-12;  // numerical floor: a variance never becomes zero or negative
        }
    }
    return 0;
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
