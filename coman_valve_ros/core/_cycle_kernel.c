/*
 * Numeric core of one impedance-planning cycle for both arms (coman_valve_ros.core.impedance):
 *   Eq. (1) / Eq. (5)  joint stiffness  k_i = clip(sum_a kd_a J_ai^2, k_lo_i, k_hi_i)   (K_d diagonal in its frame)
 *   Eqs. (7)-(8)       damping          L^T Lambda^-1 L = W S W^T (L = diag(sqrt(kd)), Lambda^-1 = J M^-1 J^T),
 *                                       V = sqrt(2 xi) L W max(S, s_floor)^-1/4,  D_d = V V^T,
 *                                       d_i = clip(||V^T j_i||^2, d_min, d_max)
 *   realized stiffness (Chen & Kao)     K_c = (J (K_J - K_g)^-1 J^T)^-1, K_g from the external wrench,
 *                                       and its fit error ||K_c - K_d||_F^2 / ||K_d||_F^2.
 *
 * Why C: these are 6x6 / 7x7 matrices, so in numpy the cycle's cost is the ~30 calls, not the flops; here the
 * whole block is one call (~3 us instead of ~70 us), which is what keeps the planner inside the 1 kHz budget.
 * The numpy code in impedance.py is the reference; test_core_cycle_kernel.py checks that both agree.
 *
 * Plain C99 (no Python headers): built by setup.py as a shared library and loaded with ctypes
 * (cycle_kernel.py). All matrices are row-major doubles. Units as in impedance.py.
 */
#include <math.h>
#include <stddef.h>

#define NJ 7 /* joints per arm */
#define NC 6 /* Cartesian dimensions */

/* Cyclic Jacobi eigen-decomposition of the symmetric 6x6 A (overwritten): eigenvalues w, eigenvectors as the
 * columns of V. Exact to rounding for these sizes after 5-8 sweeps; bounded, so NaN input terminates (and
 * propagates into the outputs, where the caller's finiteness check catches it). */
static void jacobi_eigh6(double A[NC][NC], double w[NC], double V[NC][NC])
{
    for (int i = 0; i < NC; ++i)
        for (int j = 0; j < NC; ++j)
            V[i][j] = (i == j) ? 1.0 : 0.0;
    double total = 0.0;
    for (int i = 0; i < NC; ++i)
        for (int j = 0; j < NC; ++j)
            total += A[i][j] * A[i][j];
    for (int sweep = 0; sweep < 30; ++sweep) {
        double off = 0.0;
        for (int p = 0; p < NC; ++p)
            for (int q = p + 1; q < NC; ++q)
                off += A[p][q] * A[p][q];
        if (!(off > 1e-33 * total)) /* converged (also stops on NaN) */
            break;
        for (int p = 0; p < NC; ++p) {
            for (int q = p + 1; q < NC; ++q) {
                double apq = A[p][q];
                if (apq == 0.0)
                    continue;
                double theta = (A[q][q] - A[p][p]) / (2.0 * apq);
                double t = (fabs(theta) > 1e150) ? 0.5 / theta
                                                  : copysign(1.0, theta) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < NC; ++k) { /* A <- A G (columns p, q) */
                    double akp = A[k][p], akq = A[k][q];
                    A[k][p] = c * akp - s * akq;
                    A[k][q] = s * akp + c * akq;
                }
                for (int k = 0; k < NC; ++k) { /* A <- G^T A (rows p, q) */
                    double apk = A[p][k], aqk = A[q][k];
                    A[p][k] = c * apk - s * aqk;
                    A[q][k] = s * apk + c * aqk;
                }
                A[p][q] = A[q][p] = 0.0;
                for (int k = 0; k < NC; ++k) {
                    double vkp = V[k][p], vkq = V[k][q];
                    V[k][p] = c * vkp - s * vkq;
                    V[k][q] = s * vkp + c * vkq;
                }
            }
        }
    }
    for (int i = 0; i < NC; ++i)
        w[i] = A[i][i];
}

/* In-place LU factorisation with partial pivoting of the n x n row-major A (n <= 7); piv[i] = row swapped
 * into i. A zero pivot is left in place: the solves then produce inf/NaN, which the caller reports. */
static void lu_factor(double *A, int n, int *piv)
{
    for (int k = 0; k < n; ++k) {
        int p = k;
        double best = fabs(A[k * n + k]);
        for (int i = k + 1; i < n; ++i)
            if (fabs(A[i * n + k]) > best) {
                best = fabs(A[i * n + k]);
                p = i;
            }
        piv[k] = p;
        if (p != k)
            for (int j = 0; j < n; ++j) {
                double tmp = A[k * n + j];
                A[k * n + j] = A[p * n + j];
                A[p * n + j] = tmp;
            }
        double inv_pivot = 1.0 / A[k * n + k];
        for (int i = k + 1; i < n; ++i) {
            double l = A[i * n + k] *= inv_pivot;
            if (l != 0.0)
                for (int j = k + 1; j < n; ++j)
                    A[i * n + j] -= l * A[k * n + j];
        }
    }
}

/* Solve (LU) X = B in place for m right-hand sides, B n x m row-major. */
static void lu_solve(const double *LU, int n, const int *piv, double *B, int m)
{
    for (int k = 0; k < n; ++k)
        if (piv[k] != k)
            for (int j = 0; j < m; ++j) {
                double tmp = B[k * m + j];
                B[k * m + j] = B[piv[k] * m + j];
                B[piv[k] * m + j] = tmp;
            }
    for (int i = 1; i < n; ++i) /* L y = b (unit lower) */
        for (int k = 0; k < i; ++k) {
            double l = LU[i * n + k];
            if (l != 0.0)
                for (int j = 0; j < m; ++j)
                    B[i * m + j] -= l * B[k * m + j];
        }
    for (int i = n - 1; i >= 0; --i) { /* U x = y */
        for (int k = i + 1; k < n; ++k) {
            double u = LU[i * n + k];
            if (u != 0.0)
                for (int j = 0; j < m; ++j)
                    B[i * m + j] -= u * B[k * m + j];
        }
        double inv_d = 1.0 / LU[i * n + i];
        for (int j = 0; j < m; ++j)
            B[i * m + j] *= inv_d;
    }
}

/* C = A B for row-major A (n x k) and B (k x m). */
static void matmul(const double *A, const double *B, double *C, int n, int k, int m)
{
    for (int r = 0; r < n; ++r)
        for (int c = 0; c < m; ++c) {
            double s = 0.0;
            for (int i = 0; i < k; ++i)
                s += A[r * k + i] * B[i * m + c];
            C[r * m + c] = s;
        }
}

/* out = C^-1 for the 6x6 row-major C (overwritten by its LU factors). */
static void inverse6(double *C, double *out)
{
    int piv[NC];
    for (int r = 0; r < NC; ++r)
        for (int c = 0; c < NC; ++c)
            out[r * NC + c] = (r == c) ? 1.0 : 0.0;
    lu_factor(C, NC, piv);
    lu_solve(C, NC, piv, out, NC);
}

static double clip(double x, double lo, double hi)
{
    return x < lo ? lo : (x > hi ? hi : x); /* NaN passes through */
}

/*
 * One cycle for both arms. Inputs:
 *   J       [2][6][7]  Jacobians in the frame of K_d (torso, or the hand frame during Rotate)
 *   Minv    the arms' inverse inertias: element (a, i, j) at Minv[a * m_bs + i * m_rs + j * m_cs]
 *   kd      [2][6]     diagonal of K_d [N/m x3, Nm/rad x3]
 *   s_floor [2]        floor of the modal stiffnesses S (min kd / max modal mass) [1/s^2]
 *   nrm2    [2]        ||K_d||_F^2
 *   params  [3 + 14]   sqrt(2 xi), d_min, d_max, k_lo[7], k_hi[7]
 *   wrench  [2][6]     external wrench on each hand in the frame of K_d at the hand origin [N, Nm], or NULL
 *   k_in    [2][7]     joint stiffness [Nm/rad] of another mapping, or NULL to compute Eq. (1)/(5)
 * Output `out` (174 doubles): k [2][7], d [2][7], D_des [2][6][6], K_real [2][6][6], err2 [2].
 * Returns 0 when every output is finite, else 1 (NaN input, singular configuration).
 */
int cvr_impedance_cycle(const double *J, const double *Minv, long m_bs, long m_rs, long m_cs, const double *kd,
                        const double *s_floor, const double *nrm2, const double *params, const double *wrench,
                        const double *k_in, double *out)
{
    const double sqrt_2xi = params[0], d_min = params[1], d_max = params[2];
    const double *k_lo = params + 3, *k_hi = params + 3 + NJ;
    double *k_out = out, *d_out = out + 2 * NJ, *D_out = out + 4 * NJ, *K_out = out + 4 * NJ + 2 * NC * NC;
    double *err2_out = out + 4 * NJ + 4 * NC * NC;
    double finite_sum = 0.0;
    for (int a = 0; a < 2; ++a) {
        const double *Ja = J + a * NC * NJ, *kda = kd + a * NC, *Ma = Minv + a * m_bs;
        double *k = k_out + a * NJ, *d = d_out + a * NJ, *D = D_out + a * NC * NC, *K = K_out + a * NC * NC;
        double sq[NC], Js[NC][NJ], A[NC][NC], S[NC], W[NC][NC], Vm[NC][NC], MJ[NJ][NC];
        /* Eq. (1) / (5): diag(J^T K_d J), clipped to the joint bounds (or the other mapping's result). */
        for (int i = 0; i < NJ; ++i) {
            if (k_in) {
                k[i] = k_in[a * NJ + i];
            } else {
                double s = 0.0;
                for (int r = 0; r < NC; ++r)
                    s += kda[r] * Ja[r * NJ + i] * Ja[r * NJ + i];
                k[i] = clip(s, k_lo[i], k_hi[i]);
            }
        }
        /* Eqs. (7)-(8): A = (L^T J) M^-1 (L^T J)^T. */
        for (int r = 0; r < NC; ++r) {
            sq[r] = sqrt(kda[r]);
            for (int i = 0; i < NJ; ++i)
                Js[r][i] = sq[r] * Ja[r * NJ + i];
        }
        for (int i = 0; i < NJ; ++i) /* MJ = M^-1 Js^T */
            for (int r = 0; r < NC; ++r) {
                double s = 0.0;
                for (int j = 0; j < NJ; ++j)
                    s += Ma[i * m_rs + j * m_cs] * Js[r][j];
                MJ[i][r] = s;
            }
        for (int r = 0; r < NC; ++r)
            for (int c = r; c < NC; ++c) {
                double s = 0.0;
                for (int i = 0; i < NJ; ++i)
                    s += Js[r][i] * MJ[i][c];
                A[r][c] = A[c][r] = s;
            }
        jacobi_eigh6(A, S, W);
        /* V = sqrt(2 xi) L W max(S, floor)^-1/4 (the modal mass cap keeps D bounded at singularities) */
        for (int m = 0; m < NC; ++m) {
            double f = pow(S[m] > s_floor[a] ? S[m] : s_floor[a], -0.25);
            if (isnan(S[m]))
                f = S[m];
            for (int r = 0; r < NC; ++r)
                Vm[r][m] = sqrt_2xi * sq[r] * W[r][m] * f;
        }
        for (int r = 0; r < NC; ++r)
            for (int c = r; c < NC; ++c) {
                double s = 0.0;
                for (int m = 0; m < NC; ++m)
                    s += Vm[r][m] * Vm[c][m];
                D[r * NC + c] = D[c * NC + r] = s;
            }
        for (int i = 0; i < NJ; ++i) { /* diag(J^T D J)_i = ||V^T j_i||^2 */
            double s = 0.0;
            for (int m = 0; m < NC; ++m) {
                double v = 0.0;
                for (int r = 0; r < NC; ++r)
                    v += Vm[r][m] * Ja[r * NJ + i];
                s += v * v;
            }
            d[i] = clip(s, d_min, d_max);
            finite_sum += d[i] + k[i];
        }
        /* Realized stiffness: Kq = K_J - K_g (K_g of the wrench (f, m), axes z_j = J[3:, j], linear parts
         * v_i = J[:3, i]): lower triangle (j <= i) -(v_i . (f x z_j) + z_i . (m x z_j)), upper (j > i)
         * -(v_j . (f x z_i)); then K_c = (J Kq^-1 J^T)^-1. */
        double Kq[NJ * NJ], X[NJ * NC], C[NC * NC];
        int piv[NJ];
        for (int i = 0; i < NJ * NJ; ++i)
            Kq[i] = 0.0;
        if (wrench) {
            const double *f = wrench + a * NC, *mo = f + 3;
            double fz[NJ][3], mz[NJ][3];
            for (int j = 0; j < NJ; ++j) {
                double zx = Ja[3 * NJ + j], zy = Ja[4 * NJ + j], zz = Ja[5 * NJ + j];
                fz[j][0] = f[1] * zz - f[2] * zy;
                fz[j][1] = f[2] * zx - f[0] * zz;
                fz[j][2] = f[0] * zy - f[1] * zx;
                mz[j][0] = mo[1] * zz - mo[2] * zy;
                mz[j][1] = mo[2] * zx - mo[0] * zz;
                mz[j][2] = mo[0] * zy - mo[1] * zx;
            }
            for (int i = 0; i < NJ; ++i)
                for (int j = 0; j < NJ; ++j) {
                    if (j <= i) {
                        double s = 0.0;
                        for (int e = 0; e < 3; ++e)
                            s += Ja[e * NJ + i] * fz[j][e] + Ja[(3 + e) * NJ + i] * mz[j][e];
                        Kq[i * NJ + j] = -s;
                    } else {
                        double s = 0.0;
                        for (int e = 0; e < 3; ++e)
                            s += Ja[e * NJ + j] * fz[i][e];
                        Kq[i * NJ + j] = -s;
                    }
                }
        }
        for (int i = 0; i < NJ; ++i)
            Kq[i * NJ + i] += k[i];
        for (int i = 0; i < NJ; ++i)
            for (int r = 0; r < NC; ++r)
                X[i * NC + r] = Ja[r * NJ + i]; /* J^T */
        lu_factor(Kq, NJ, piv);
        lu_solve(Kq, NJ, piv, X, NC); /* X = Kq^-1 J^T */
        matmul(Ja, X, C, NC, NJ, NC);
        inverse6(C, K);
        double e2 = 0.0;
        for (int r = 0; r < NC; ++r)
            for (int c = 0; c < NC; ++c) {
                double v = K[r * NC + c] - (r == c ? kda[r] : 0.0);
                e2 += v * v;
            }
        err2_out[a] = e2 / nrm2[a];
        double dsum = 0.0;
        for (int i = 0; i < NC * NC; ++i)
            dsum += D[i];
        finite_sum += err2_out[a] + dsum;
    }
    return isfinite(finite_sum) ? 0 : 1;
}

/* The realized fit of one arm at compliances ca: K_c, dK, W, lin, f (see cvr_realized_point). Returns
 * 1 at a KKT point of the step QP, 0 if not, -1 if non-finite. */
static int realized_arm(const double *Ja, const double *ca, const double *Ka, double nrm2, const double *c_lo,
                        const double *c_hi, double *Kc, double *dK, double *W, double *lin, double *f_out)
{
    double C[NC * NC], dKW[NC * NJ];
    int kkt = 1;
    for (int r = 0; r < NC; ++r)
        for (int s = r; s < NC; ++s) {
            double v = 0.0;
            for (int i = 0; i < NJ; ++i)
                v += Ja[r * NJ + i] * ca[i] * Ja[s * NJ + i];
            C[r * NC + s] = C[s * NC + r] = v;
        }
    inverse6(C, Kc);
    double f = 0.0;
    for (int i = 0; i < NC * NC; ++i) {
        dK[i] = Kc[i] - Ka[i];
        f += dK[i] * dK[i];
    }
    *f_out = f / nrm2;
    matmul(Kc, Ja, W, NC, NC, NJ);   /* W = K_c J */
    matmul(dK, W, dKW, NC, NC, NJ);
    double finite_sum = *f_out;
    for (int i = 0; i < NJ; ++i) {
        double v = 0.0;
        for (int r = 0; r < NC; ++r)
            v += W[r * NJ + i] * dKW[r * NJ + i];
        lin[i] = v;
        finite_sum += v;
        double lo = c_lo[i] - ca[i], hi = c_hi[i] - ca[i];
        double cl = v < lo ? lo : (v > hi ? hi : v);
        if (cl != 0.0) /* (NaN: != 0, so never a KKT point) */
            kkt = 0;
    }
    return isfinite(finite_sum) ? kkt : -1;
}

/*
 * The realized fit (RealizedStiffnessQP.solve) at joint compliances c [rad/Nm], for n arms:
 *   K_c = (J diag(c) J^T)^-1,  dK = K_c - K_d,  f = ||dK||_F^2 / ||K_d||_F^2,
 *   W = K_c J (columns w_i),   lin_i = w_i^T dK w_i   (the Gauss-Newton step QP's linear term),
 * and whether delta = 0 already satisfies that QP's KKT conditions in the compliance box
 * (clip(lin, c_lo - c, c_hi - c) == 0 for every joint: each joint at a bound it pushes against).
 * Inputs: J [n][6][7], c [n][7], K_d [n][6][6], nrm2 [n], k_lo, k_hi, c_lo, c_hi [7].
 * Output `out` (n * 136 doubles): K_c [n][6][6], dK [n][6][6], W [n][6][7], lin [n][7], f [n], c [n][7] and
 * the joint stiffness of c, k = clip(1 / c, k_lo, k_hi) [n][7].
 * Returns 1 at a KKT point (of every arm), 0 if not, -1 if anything is non-finite (singular at c).
 */
/* The output block of cvr_realized_point / _start (cycle_kernel.realized_point_size): K_c, dK [n][6][6],
 * W [n][6][7], lin [n][7], f [n], c [n][7], k [n][7]. */
typedef struct {
    double *Kc, *dK, *W, *lin, *f, *c, *k;
} RealizedOut;

static RealizedOut realized_out(int n, double *out)
{
    RealizedOut o;
    o.Kc = out;
    o.dK = o.Kc + n * NC * NC;
    o.W = o.dK + n * NC * NC;
    o.lin = o.W + n * NC * NJ;
    o.f = o.lin + n * NJ;
    o.c = o.f + n;
    o.k = o.c + n * NJ;
    return o;
}

/* Arm a's joint stiffness k = clip(1 / c) from its chosen compliances, and its KKT result r (1 / 0 / -1)
 * folded into the call's result: -1 if any arm is non-finite, else 1 only if every arm is at a KKT point. */
static void realized_finish(RealizedOut o, int a, int r, const double *k_lo, const double *k_hi, int *kkt, int *bad)
{
    for (int i = 0; i < NJ; ++i)
        o.k[a * NJ + i] = clip(1.0 / o.c[a * NJ + i], k_lo[i], k_hi[i]);
    if (r < 0)
        *bad = 1;
    else if (r == 0)
        *kkt = 0;
}

int cvr_realized_point(int n, const double *J, const double *c, const double *K_d, const double *nrm2,
                       const double *k_lo, const double *k_hi, const double *c_lo, const double *c_hi, double *out)
{
    RealizedOut o = realized_out(n, out);
    int kkt = 1, bad = 0;
    for (int a = 0; a < n; ++a) {
        int r = realized_arm(J + a * NC * NJ, c + a * NJ, K_d + a * NC * NC, nrm2[a], c_lo, c_hi,
                             o.Kc + a * NC * NC, o.dK + a * NC * NC, o.W + a * NC * NJ, o.lin + a * NJ, o.f + a);
        for (int i = 0; i < NJ; ++i)
            o.c[a * NJ + i] = c[a * NJ + i];
        realized_finish(o, a, r, k_lo, k_hi, &kkt, &bad);
    }
    return bad ? -1 : kkt;
}

/*
 * The realized fit's (re)start: per arm the better (lower f; the paper's on ties and when neither is finite)
 * of the paper's Eq. (1) solution c = 1 / clip(diag(J^T K_d J), k_lo, k_hi) and the previous compliances
 * c_prev (NULL: none), evaluated as in cvr_realized_point, whose output layout it fills (c: the chosen one,
 * k: its joint stiffness).
 * Returns as cvr_realized_point for the chosen compliances.
 */
int cvr_realized_start(int n, const double *J, const double *c_prev, const double *K_d, const double *nrm2,
                       const double *k_lo, const double *k_hi, const double *c_lo, const double *c_hi, double *out)
{
    RealizedOut o = realized_out(n, out);
    double *f = o.f, *c_out = o.c;
    int kkt = 1, bad = 0;
    for (int a = 0; a < n; ++a) {
        const double *Ja = J + a * NC * NJ, *Ka = K_d + a * NC * NC;
        double cp[NJ];
        for (int i = 0; i < NJ; ++i) { /* Eq. (1): diag(J^T K_d J)_i = j_i^T K_d j_i */
            double v = 0.0;
            for (int r = 0; r < NC; ++r) {
                double kj = 0.0;
                for (int s = 0; s < NC; ++s)
                    kj += Ka[r * NC + s] * Ja[s * NJ + i];
                v += Ja[r * NJ + i] * kj;
            }
            cp[i] = 1.0 / clip(v, k_lo[i], k_hi[i]);
        }
        double *Kca = o.Kc + a * NC * NC, *dKa = o.dK + a * NC * NC, *Wa = o.W + a * NC * NJ, *la = o.lin + a * NJ;
        int r = realized_arm(Ja, cp, Ka, nrm2[a], c_lo, c_hi, Kca, dKa, Wa, la, f + a);
        for (int i = 0; i < NJ; ++i)
            c_out[a * NJ + i] = cp[i];
        if (c_prev) {
            double Kc2[NC * NC], dK2[NC * NC], W2[NC * NJ], l2[NJ], f2;
            const double *cq = c_prev + a * NJ;
            int r2 = realized_arm(Ja, cq, Ka, nrm2[a], c_lo, c_hi, Kc2, dK2, W2, l2, &f2);
            double fp = isfinite(f[a]) ? f[a] : INFINITY, fq = isfinite(f2) ? f2 : INFINITY;
            if (fq < fp) {
                for (int i = 0; i < NC * NC; ++i) {
                    Kca[i] = Kc2[i];
                    dKa[i] = dK2[i];
                }
                for (int i = 0; i < NC * NJ; ++i)
                    Wa[i] = W2[i];
                for (int i = 0; i < NJ; ++i) {
                    la[i] = l2[i];
                    c_out[a * NJ + i] = cq[i];
                }
                f[a] = f2;
                r = r2;
            }
        }
        realized_finish(o, a, r, k_lo, k_hi, &kkt, &bad);
    }
    return bad ? -1 : kkt;
}
