// The condensed QP of a linear-quadratic OCP (jaxmpc.ocp.condense) as one CPU kernel.
//
// The same quantities as the JAX version, from the same recursions; only the summation order
// differs (results agree to rounding, tests/test_native.py):
//   X_free_k = A_k X_free_{k-1} + c_k (X_free_{-1} = x0),  S_kj = A_k S_{k-1,j},  S_jj = B_j;
//   Pt_{N-1} = W_{N-1},  Pt_j = W_j + A_{j+1}' Pt_{j+1} A_{j+1}  (W = Q.., P);
//   H_ij = 2 S_ji' Pt_j B_j (i < j; i > j by symmetry),  H_ii = 2 (sym(B_i' Pt_i B_i) + R);
//   lam_j = W_j dx_j + A_{j+1}' lam_{j+1},  g_j = 2 (B_j' lam_j - R u_ref_j);
//   C = S on the rows `state_rows`, l, u = the state bounds minus X_free on those rows.
// Shapes (row-major, any leading batch dimensions shared by every operand): A (N, nx, nx),
// B (N, nx, nu), c (N, nx), x0 (nx), Q, P (nx, nx), R (nu, nu), x_ref (N + 1, nx),
// u_ref (N, nu), x_lower, x_upper (N, nx); results H (n, n), g (n), C (N r, n), l, u (N r)
// with n = N nu and r = len(state_rows). Q, R, P are symmetrized here. Any dimension may be 0
// (no division by one: nu = 0 gives the empty QP's H, g, C and the state rows' l, u).

#include <cstdint>
#include <vector>

#include "thread_pool.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// The fewest problems a task of the thread pool takes (thread_pool.h).
constexpr int64_t kMinChunk = 4;

template <typename T>
void condense_one(int64_t N, int64_t nx, int64_t nu, const T* A, const T* B, const T* c,
                  const T* x0, const T* Q_in, const T* R_in, const T* P_in, const T* x_ref,
                  const T* u_ref, const T* x_lower, const T* x_upper,
                  const int64_t* rows, int64_t r, T* H, T* g, T* C, T* l, T* u) {
  const int64_t n = N * nu, xx = nx * nx, xu = nx * nu;
  std::vector<T> Q(xx), P(xx), R(nu * nu);
  for (int64_t i = 0; i < nx; ++i)
    for (int64_t j = 0; j < nx; ++j) {
      Q[i * nx + j] = T(0.5) * (Q_in[i * nx + j] + Q_in[j * nx + i]);
      P[i * nx + j] = T(0.5) * (P_in[i * nx + j] + P_in[j * nx + i]);
    }
  for (int64_t a = 0; a < nu; ++a)
    for (int64_t b = 0; b < nu; ++b) R[a * nu + b] = T(0.5) * (R_in[a * nu + b] + R_in[b * nu + a]);
  auto W = [&](int64_t k) { return k == N - 1 ? P.data() : Q.data(); };

  // X_free (N, nx).
  std::vector<T> X(N * nx);
  for (int64_t k = 0; k < N; ++k) {
    const T* prev = k == 0 ? x0 : X.data() + (k - 1) * nx;
    const T* Ak = A + k * xx;
    for (int64_t i = 0; i < nx; ++i) {
      T s = c[k * nx + i];
      for (int64_t j = 0; j < nx; ++j) s += Ak[i * nx + j] * prev[j];
      X[k * nx + i] = s;
    }
  }
  // Backward: Pt_j and lam_j, then PtB_j = Pt_j B_j.
  std::vector<T> Pt(xx), Pn(xx), tmp(xx), PtB(N * xu), lam(nx), lam_next(nx);
  for (int64_t j = N - 1; j >= 0; --j) {
    const T* Wj = W(j);
    const T* dxr = x_ref + (j + 1) * nx;
    for (int64_t i = 0; i < nx; ++i) {
      T s = 0;
      for (int64_t q = 0; q < nx; ++q) s += Wj[i * nx + q] * (X[j * nx + q] - dxr[q]);
      lam[i] = s;
    }
    if (j == N - 1) {
      for (int64_t e = 0; e < xx; ++e) Pt[e] = Wj[e];
    } else {
      const T* An = A + (j + 1) * xx;
      for (int64_t i = 0; i < nx; ++i)  // tmp = A_{j+1}' Pt_{j+1}
        for (int64_t q = 0; q < nx; ++q) {
          T s = 0;
          for (int64_t p = 0; p < nx; ++p) s += An[p * nx + i] * Pn[p * nx + q];
          tmp[i * nx + q] = s;
        }
      for (int64_t i = 0; i < nx; ++i)
        for (int64_t q = 0; q < nx; ++q) {
          T s = Wj[i * nx + q];
          for (int64_t p = 0; p < nx; ++p) s += tmp[i * nx + p] * An[p * nx + q];
          Pt[i * nx + q] = s;
        }
      for (int64_t i = 0; i < nx; ++i) {
        T s = 0;
        for (int64_t p = 0; p < nx; ++p) s += An[p * nx + i] * lam_next[p];
        lam[i] += s;
      }
    }
    const T* Bj = B + j * xu;
    for (int64_t i = 0; i < nx; ++i)
      for (int64_t b = 0; b < nu; ++b) {
        T s = 0;
        for (int64_t q = 0; q < nx; ++q) s += Pt[i * nx + q] * Bj[q * nu + b];
        PtB[j * xu + i * nu + b] = s;
      }
    for (int64_t a = 0; a < nu; ++a) {
      T s = 0, rr = 0;
      for (int64_t i = 0; i < nx; ++i) s += Bj[i * nu + a] * lam[i];
      for (int64_t b = 0; b < nu; ++b) rr += u_ref[j * nu + b] * R[a * nu + b];
      g[j * nu + a] = T(2) * (s - rr);
    }
    Pn.swap(Pt);
    lam_next.swap(lam);
  }
  // Stage by stage, the block row S_k = (S_k0 .. S_kk): (nx, (k + 1) nu), row-major, from
  // S_k = A_k S_{k-1} with B_k appended; its rows give C's rows and the Hessian's block row
  // k of the lower triangle, (PtB_k' S_k)[b, j nu + a] = H[k nu + b, j nu + a] / 2 (j <= k).
  // The long dimension (k + 1) nu is innermost: every loop over it is a contiguous axpy.
  std::vector<T> Sk(nx * n, T(0)), Sprev(nx * n, T(0));
  for (int64_t k = 0; k < N; ++k) {
    const int64_t len = k * nu;  // columns of S_{k-1}
    const T* Ak = A + k * xx;
    for (int64_t i = 0; i < nx; ++i) {
      T* __restrict out = Sk.data() + i * n;
      for (int64_t e = 0; e < len; ++e) out[e] = 0;
      for (int64_t q = 0; q < nx; ++q) {
        const T f = Ak[i * nx + q];
        const T* __restrict in = Sprev.data() + q * n;
        for (int64_t e = 0; e < len; ++e) out[e] += f * in[e];
      }
      for (int64_t a = 0; a < nu; ++a) out[len + a] = B[k * xu + i * nu + a];
    }
    const int64_t width = len + nu;
    for (int64_t ii = 0; ii < r; ++ii) {
      T* __restrict Crow = C + (k * r + ii) * n;
      const T* __restrict src = Sk.data() + rows[ii] * n;
      for (int64_t e = 0; e < width; ++e) Crow[e] = src[e];
      for (int64_t e = width; e < n; ++e) Crow[e] = T(0);
    }
    const T* PB = PtB.data() + k * xu;
    for (int64_t b = 0; b < nu; ++b) {
      T* __restrict Hrow = H + (k * nu + b) * n;
      for (int64_t e = 0; e < width; ++e) Hrow[e] = 0;
      for (int64_t q = 0; q < nx; ++q) {
        const T f = T(2) * PB[q * nu + b];
        const T* __restrict in = Sk.data() + q * n;
        for (int64_t e = 0; e < width; ++e) Hrow[e] += f * in[e];
      }
    }
    Sk.swap(Sprev);
  }
  // The strict upper triangle (block columns beyond each block row) by symmetry.
  for (int64_t i = 0; i < n; ++i)  // n > 0 here: nu > 0
    for (int64_t j = (i / nu + 1) * nu; j < n; ++j) H[i * n + j] = H[j * n + i];
  // Diagonal blocks: symmetrized (they are only up to rounding), plus 2 R.
  for (int64_t i = 0; i < N; ++i)
    for (int64_t a = 0; a < nu; ++a)
      for (int64_t b = a; b < nu; ++b) {
        T* hab = H + (i * nu + a) * n + i * nu + b;
        T* hba = H + (i * nu + b) * n + i * nu + a;
        const T v = T(0.5) * (*hab + *hba) + T(2) * R[a * nu + b];
        *hab = v;
        *hba = v;
      }
  // State bounds on the rows.
  for (int64_t k = 0; k < N; ++k)
    for (int64_t ii = 0; ii < r; ++ii) {
      const int64_t row = k * r + ii, x = rows[ii];
      l[row] = x_lower[k * nx + x] - X[k * nx + x];
      u[row] = x_upper[k * nx + x] - X[k * nx + x];
    }
}

template <ffi::DataType DT>
ffi::Error condense_impl(ffi::Buffer<DT> A, ffi::Buffer<DT> B, ffi::Buffer<DT> c,
                         ffi::Buffer<DT> x0, ffi::Buffer<DT> Q, ffi::Buffer<DT> R,
                         ffi::Buffer<DT> P, ffi::Buffer<DT> x_ref, ffi::Buffer<DT> u_ref,
                         ffi::Buffer<DT> x_lower, ffi::Buffer<DT> x_upper,
                         ffi::Span<const int64_t> rows, ffi::ResultBuffer<DT> H,
                         ffi::ResultBuffer<DT> g, ffi::ResultBuffer<DT> C,
                         ffi::ResultBuffer<DT> l, ffi::ResultBuffer<DT> u) {
  auto dims = B.dimensions();
  const int64_t rank = static_cast<int64_t>(dims.size());
  if (rank < 3) return ffi::Error::InvalidArgument("condense: B must have rank >= 3");
  const int64_t N = dims[rank - 3], nx = dims[rank - 2], nu = dims[rank - 1];
  const int64_t r = static_cast<int64_t>(rows.size());
  for (int64_t x : rows)
    if (x < 0 || x >= nx) return ffi::Error::InvalidArgument("condense: state row out of range");
  const int64_t n = N * nu;
  // The batch from the leading dimensions, never element_count / (N nx nu): any of N, nx, nu
  // may be 0 (nu = 0: an empty QP, H (0, 0), g (0,), C (N r, 0), and l, u of the state rows).
  int64_t batch = 1;
  for (int64_t k = 0; k + 3 < rank; ++k) batch *= dims[k];
  // Problems independent of each other (the batch spread over the threads of thread_pool.h).
  auto condense_range = [&](int64_t begin, int64_t end) {
    for (int64_t s = begin; s < end; ++s)
      condense_one(N, nx, nu, A.typed_data() + s * N * nx * nx, B.typed_data() + s * N * nx * nu,
                   c.typed_data() + s * N * nx, x0.typed_data() + s * nx,
                   Q.typed_data() + s * nx * nx, R.typed_data() + s * nu * nu,
                   P.typed_data() + s * nx * nx, x_ref.typed_data() + s * (N + 1) * nx,
                   u_ref.typed_data() + s * N * nu, x_lower.typed_data() + s * N * nx,
                   x_upper.typed_data() + s * N * nx, rows.begin(), r,
                   H->typed_data() + s * n * n, g->typed_data() + s * n,
                   C->typed_data() + s * N * r * n, l->typed_data() + s * N * r,
                   u->typed_data() + s * N * r);
  };
  if (!jaxmpc::parallel_for(batch, kMinChunk, condense_range))
    return ffi::Error::Internal("condense: out of memory");
  return ffi::Error::Success();
}

template <ffi::DataType DT>
constexpr auto condense_binding() {
  return ffi::Ffi::Bind()
      .template Arg<ffi::Buffer<DT>>()  // A
      .template Arg<ffi::Buffer<DT>>()  // B
      .template Arg<ffi::Buffer<DT>>()  // c
      .template Arg<ffi::Buffer<DT>>()  // x0
      .template Arg<ffi::Buffer<DT>>()  // Q
      .template Arg<ffi::Buffer<DT>>()  // R
      .template Arg<ffi::Buffer<DT>>()  // P
      .template Arg<ffi::Buffer<DT>>()  // x_ref
      .template Arg<ffi::Buffer<DT>>()  // u_ref
      .template Arg<ffi::Buffer<DT>>()  // x_lower
      .template Arg<ffi::Buffer<DT>>()  // x_upper
      .template Attr<ffi::Span<const int64_t>>("state_rows")
      .template Ret<ffi::Buffer<DT>>()  // H
      .template Ret<ffi::Buffer<DT>>()  // g
      .template Ret<ffi::Buffer<DT>>()  // C
      .template Ret<ffi::Buffer<DT>>()  // l
      .template Ret<ffi::Buffer<DT>>();  // u
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_condense_f64, condense_impl<ffi::F64>,
                              condense_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxmpc_condense_f32, condense_impl<ffi::F32>,
                              condense_binding<ffi::F32>());
