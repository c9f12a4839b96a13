/*
 * Numeric core of one streaming CLIK step of both arms (coman_valve_ros.manipulation.motion, paper Sec. III-A):
 *   forward kinematics and geometric Jacobian of each 7-joint arm chain in torso (core.kinematics.ArmChain.fk),
 *   e = [p_d - p ; log(R_d R^T)],  xdot = twist_ff + [k_pos e_p ; k_rot e_r],
 *   qdot = J# xdot + N qdot_0,  qdot_0 = clip(-k_null grad H(q) + k_posture (q_pref - q), +-null_max)
 *                               (Chan & Dubey, and a preferred posture)
 *   J# = V diag(s / (s^2 + lambda^2)) U^T, lambda^2 = (1 - (s/eps)^2) lambda_max^2 for s < eps  (Chiaverini)
 *   N  = I - V_r V_r^T (exact projector onto the null space of J),
 *   joint clamping: a joint that would leave its limit within one step is removed from J (up to 3 passes),
 *   then qdot is zeroed outward at a limit, scaled uniformly into the velocity limits, and integrated:
 *   q_next = clip(q + dt qdot, lo, hi).
 *
 * Why C: at 7 joints numpy's cost is its ~60 calls per step (~300-500 us with the trajectory samples), not the
 * flops; this is one call of a few microseconds, which is what lets manipulation_node stream at 1 kHz. The
 * numpy code (motion.clamped_clik_velocity_both, kinematics.ArmChain.fk) is the reference;
 * test_core_cycle_kernel.py checks that both agree.
 *
 * The SVD is a one-sided (Hestenes) Jacobi on J^T: J^T W = B with orthogonal columns b_i, so that
 * s_i = |b_i|, u_i = W e_i, v_i = b_i / s_i, and J# = sum_i b_i u_i^T / (s_i^2 + lambda_i^2) needs no division
 * by a small s_i. Plain C99, no Python headers; built into the same library as _cycle_kernel.c.
 * All matrices are row-major doubles; units as in motion.py.
 *
 * cvr_sample_targets samples the two kinds of hand timeline the phase motions stream (core.trajectories'
 * CartesianQuintic pairs, holds included, and motion._RigidArc) into the step's target block, so a 1 kHz tick
 * needs no Python trajectory code either; the Python samplers are its reference.
 */
#include "_chain.h"

/* Rotation vector (axis * angle, angle in [0, pi]) of the 3x3 rotation M; exact also near pi, where the axis
 * comes from the symmetric part (M + M^T)/2 - cos(angle) I = (1 - cos(angle)) a a^T. */
static void rotation_log(const double *M, double *out)
{
    double w[3] = {0.5 * (M[7] - M[5]), 0.5 * (M[2] - M[6]), 0.5 * (M[3] - M[1])};
    double s = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    double c = 0.5 * (M[0] + M[4] + M[8] - 1.0);
    double ang = atan2(s, c);
    if (ang < 2.5) { /* sin(angle) > 0.6: the skew part is well conditioned */
        double f = s > 1e-12 ? ang / s : 1.0 + s * s / 6.0; /* angle / sin(angle) */
        for (int i = 0; i < 3; ++i)
            out[i] = f * w[i];
        return;
    }
    double S[9];
    for (int r = 0; r < 3; ++r)
        for (int col = 0; col < 3; ++col)
            S[3 * r + col] = 0.5 * (M[3 * r + col] + M[3 * col + r]) - (r == col ? c : 0.0);
    int k = 0;
    for (int i = 1; i < 3; ++i)
        if (S[4 * i] > S[4 * k])
            k = i;
    double ak = sqrt(S[4 * k] * (1.0 - c)); /* = (1 - c) |a_k| */
    double a[3] = {S[k] / ak, S[3 + k] / ak, S[6 + k] / ak};
    double sign = (a[0] * w[0] + a[1] * w[1] + a[2] * w[2]) < 0.0 ? -1.0 : 1.0;
    for (int i = 0; i < 3; ++i)
        out[i] = sign * ang * a[i];
}

/* The singularity-robust inverse Jp [7x6] and null-space projector N [7x7] of the 6x7 J (see the file doc). */
static void sr_inverse(const double *J, double sigma_eps, double lambda_max, double rank_tol, double *Jp,
                       double *N)
{
    double B[NC][NJ], W[NC][NC]; /* B = columns of J^T, i.e. the rows of J; W accumulates the rotations */
    double total = 0.0;
    for (int i = 0; i < NC; ++i)
        for (int j = 0; j < NJ; ++j) {
            B[i][j] = J[i * NJ + j];
            total += B[i][j] * B[i][j];
        }
    for (int i = 0; i < NC; ++i)
        for (int j = 0; j < NC; ++j)
            W[i][j] = (i == j) ? 1.0 : 0.0;
    for (int sweep = 0; sweep < 40; ++sweep) {
        int rotated = 0;
        for (int i = 0; i < NC - 1; ++i)
            for (int j = i + 1; j < NC; ++j) {
                double alpha = 0.0, beta = 0.0, gamma = 0.0;
                for (int r = 0; r < NJ; ++r) {
                    alpha += B[i][r] * B[i][r];
                    beta += B[j][r] * B[j][r];
                    gamma += B[i][r] * B[j][r];
                }
                /* orthogonal to rounding (or a zero column); !(...) also stops on NaN */
                if (!(fabs(gamma) > 1e-15 * sqrt(alpha * beta)) || !(fabs(gamma) > 1e-300 * total))
                    continue;
                double zeta = (beta - alpha) / (2.0 * gamma);
                double t = (fabs(zeta) > 1e150) ? 0.5 / zeta
                                                 : copysign(1.0, zeta) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                double cs = 1.0 / sqrt(1.0 + t * t), sn = cs * t;
                for (int r = 0; r < NJ; ++r) {
                    double bi = B[i][r], bj = B[j][r];
                    B[i][r] = cs * bi - sn * bj;
                    B[j][r] = sn * bi + cs * bj;
                }
                for (int r = 0; r < NC; ++r) {
                    double wi = W[r][i], wj = W[r][j];
                    W[r][i] = cs * wi - sn * wj;
                    W[r][j] = sn * wi + cs * wj;
                }
                rotated = 1;
            }
        if (!rotated)
            break;
    }
    double gain[NC], proj[NC];
    for (int i = 0; i < NC; ++i) {
        double s2 = 0.0;
        for (int r = 0; r < NJ; ++r)
            s2 += B[i][r] * B[i][r];
        double s = sqrt(s2), lam2 = 0.0;
        if (s < sigma_eps) {
            double u = s / sigma_eps;
            lam2 = (1.0 - u * u) * lambda_max * lambda_max;
        }
        gain[i] = 1.0 / (s2 + lam2 + 1e-300); /* s/(s^2+lam^2) on v_i = b_i/s */
        proj[i] = s > rank_tol ? 1.0 / s2 : 0.0;
    }
    for (int r = 0; r < NJ; ++r)
        for (int c = 0; c < NC; ++c) {
            double acc = 0.0;
            for (int i = 0; i < NC; ++i)
                acc += gain[i] * B[i][r] * W[c][i];
            Jp[r * NC + c] = acc;
        }
    for (int r = 0; r < NJ; ++r)
        for (int c = 0; c < NJ; ++c) {
            double acc = (r == c) ? 1.0 : 0.0;
            for (int i = 0; i < NC; ++i)
                acc -= proj[i] * B[i][r] * B[i][c];
            N[r * NJ + c] = acc;
        }
}

/* Chan & Dubey gradient of H(q) = sum (u - l)^2 / (4 (u - q)(q - l)) for one joint [1/rad]. */
static double chan_dubey(double q, double lo, double hi)
{
    double rng = hi - lo, a = fmax(hi - q, 1e-6), b = fmax(q - lo, 1e-6);
    return rng * rng * (2.0 * q - hi - lo) / (4.0 * a * a * b * b);
}

/* Clamped CLIK velocity of one arm (motion.clamped_clik_velocity), fk given. */
static void clik_arm(const double *g, const double *q, const double *p, const double *R, const double *J,
                     const double *target, double dt, const double *lo, const double *hi, const double *qd_max,
                     const double *posture, double *qdot)
{
    const double k_pos = g[0], k_rot = g[1], k_null = g[2], null_max = g[3], sigma_eps = g[4],
                 lambda_max = g[5], velocity_scale = g[6], k_posture = g[7];
    const double *p_d = target, *R_d = target + 3, *twist = target + 12; /* v [3], w [3] */
    double M[9], e_r[3], xdot[NC], qd0[NJ], free_[NJ], Jf[NC * NJ], Jp[NJ * NC], N[NJ * NJ];
    /* M = R_d R^T */
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c)
            M[3 * r + c] = R_d[3 * r] * R[3 * c] + R_d[3 * r + 1] * R[3 * c + 1] + R_d[3 * r + 2] * R[3 * c + 2];
    rotation_log(M, e_r);
    for (int i = 0; i < 3; ++i) {
        xdot[i] = twist[i] + k_pos * (p_d[i] - p[i]);
        xdot[3 + i] = twist[3 + i] + k_rot * e_r[i];
    }
    for (int j = 0; j < NJ; ++j) {
        double v = -k_null * chan_dubey(q[j], lo[j], hi[j]);
        if (k_posture > 0.0)
            v += k_posture * (posture[j] - q[j]);
        qd0[j] = v < -null_max ? -null_max : (v > null_max ? null_max : v);
        free_[j] = 1.0;
    }
    double margin = dt > 1e-3 ? dt : 1e-3;
    for (int pass = 0; pass < 3; ++pass) {
        for (int i = 0; i < NC; ++i)
            for (int j = 0; j < NJ; ++j)
                Jf[i * NJ + j] = J[i * NJ + j] * free_[j];
        sr_inverse(Jf, sigma_eps, lambda_max, 1e-6, Jp, N);
        for (int r = 0; r < NJ; ++r) {
            double acc = 0.0;
            for (int c = 0; c < NC; ++c)
                acc += Jp[r * NC + c] * xdot[c];
            for (int c = 0; c < NJ; ++c)
                acc += N[r * NJ + c] * qd0[c];
            qdot[r] = acc;
        }
        int changed = 0;
        for (int j = 0; j < NJ; ++j) {
            double nxt = q[j] + margin * qdot[j];
            if (free_[j] > 0.0 && ((nxt < lo[j] && qdot[j] < 0.0) || (nxt > hi[j] && qdot[j] > 0.0))) {
                free_[j] = 0.0;
                changed = 1;
            }
        }
        if (!changed)
            break;
    }
    double ratio = 0.0;
    for (int j = 0; j < NJ; ++j) {
        if ((q[j] <= lo[j] + 1e-9 && qdot[j] < 0.0) || (q[j] >= hi[j] - 1e-9 && qdot[j] > 0.0))
            qdot[j] = 0.0;
        double lim = velocity_scale * qd_max[j];
        double r = fabs(qdot[j]) / (lim > 1e-9 ? lim : 1e-9);
        if (r > ratio)
            ratio = r;
    }
    if (ratio > 1.0)
        for (int j = 0; j < NJ; ++j)
            qdot[j] /= ratio;
}

/*
 * One streaming CLIK step of both arms. Inputs:
 *   chains  [2][CHAIN_SIZE]  the arm chains (ArmChain: rot0 [7][3][3], pos0 [7][3], axes [7][3], hand_rot [3][3],
 *                            hand_pos [3]), 0 = left, 1 = right
 *   gains   [8]              k_pos, k_rot [1/s], k_null [rad^2/s], null_max [rad/s], sigma_eps, lambda_max,
 *                            velocity_scale, k_posture [1/s] (0: no posture term)
 *   q       [2][7]           current joint set-point [rad]
 *   targets [2][18]          per hand p_d [3] [m], R_d [3][3], v [3] [m/s], w [3] [rad/s] (torso)
 *   dt                       integration step [s] (>= 0)
 *   limits  [4][2][7]        lower, upper [rad], |qdot| max [rad/s], the preferred posture [rad] (read when
 *                            k_posture > 0: the null-space motion adds k_posture (posture - q))
 * Output `out` (2 * 14 + 2 * 12 doubles): q_next [2][7], qdot [2][7], then the hand poses at q (p [3], R [3][3])
 * per arm, for callers that report the tracking error.
 * Returns 0 when every output is finite, else 1.
 */
int cvr_clik_step(const double *chains, const double *gains, const double *q, const double *targets, double dt,
                  const double *limits, double *out)
{
    const double *lo = limits, *hi = limits + 14, *qd_max = limits + 28, *posture = limits + 42;
    double J[NC * NJ];
    for (int a = 0; a < 2; ++a) {
        double *q_next = out + 7 * a, *qdot = out + 14 + 7 * a, *p = out + 28 + 12 * a, *R = p + 3;
        const double *qa = q + 7 * a;
        chain_fk(chains + CHAIN_SIZE * a, qa, p, R, J);
        clik_arm(gains, qa, p, R, J, targets + 18 * a, dt, lo + 7 * a, hi + 7 * a, qd_max + 7 * a, posture + 7 * a,
                 qdot);
        for (int j = 0; j < NJ; ++j) {
            double v = qa[j] + dt * qdot[j];
            q_next[j] = v < lo[7 * a + j] ? lo[7 * a + j] : (v > hi[7 * a + j] ? hi[7 * a + j] : v);
        }
    }
    for (int i = 0; i < 52; ++i)
        if (!isfinite(out[i]))
            return 1;
    return 0;
}

/* Forward kinematics of both chains alone: out = p [3], R [3][3], J [6][7] per arm (54 doubles each). */
void cvr_chain_fk(const double *chains, const double *q, double *out)
{
    for (int a = 0; a < 2; ++a)
        chain_fk(chains + CHAIN_SIZE * a, q + 7 * a, out + 54 * a, out + 54 * a + 3, out + 54 * a + 12);
}

/* Quintic time scaling s(t/T) and its derivative [1/s], tau clamped to [0, 1] (trajectories.quintic_profile). */
static void quintic(double t, double T, double *s, double *sd)
{
    double tau = t / T;
    tau = tau < 0.0 ? 0.0 : (tau > 1.0 ? 1.0 : tau);
    double u = 1.0 - tau;
    *s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
    *sd = 30.0 * tau * tau * u * u / T;
}

/* Rotation matrix of the rotation vector v (pin.exp3). */
static void exp3(const double *v, double *Rr)
{
    double th = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (th < 1e-12) {
        Rr[0] = 1.0;   Rr[1] = -v[2]; Rr[2] = v[1];
        Rr[3] = v[2];  Rr[4] = 1.0;   Rr[5] = -v[0];
        Rr[6] = -v[1]; Rr[7] = v[0];  Rr[8] = 1.0;
        return;
    }
    double a[3] = {v[0] / th, v[1] / th, v[2] / th};
    axis_angle(a, th, Rr);
}

/*
 * Hand targets of both arms at local time t [s] of a timeline segment, into targets [2][18] (p, R, v, w per
 * hand, the layout of cvr_clik_step). blk:
 *   kind 1, quintic pair (a hold: dp = aa = 0): per arm T [s], p0 [3] [m], dp = p1 - p0 [3], R0 [3][3],
 *           aa = log(R0^T R1) [3]: p = p0 + s dp, v = sd dp, R = R0 exp(s aa), w = R0 aa sd
 *   kind 2, rigid arc: T [s], rotation [rad], centre c [3] [m], unit axis n [3], per arm r0 = p0 - c [3],
 *           R0 [3][3]: theta = rotation s, Rz = exp(n theta), p = c + Rz r0, R = Rz R0, w = n rotation sd,
 *           v = w x (p - c)
 * Returns 0, or 1 for an unknown kind.
 */
int cvr_sample_targets(const double *blk, double t, double *targets)
{
    int kind = (int)blk[0];
    if (kind == 1) {
        for (int a = 0; a < 2; ++a) {
            const double *b = blk + 1 + 19 * a, *p0 = b + 1, *dp = b + 4, *R0 = b + 7, *aa = b + 16;
            double *out = targets + 18 * a, s, sd, v[3], E[9];
            quintic(t, b[0], &s, &sd);
            for (int i = 0; i < 3; ++i) {
                out[i] = p0[i] + s * dp[i];
                out[12 + i] = sd * dp[i];
                v[i] = s * aa[i];
            }
            exp3(v, E);
            mat3_mul(R0, E, out + 3);
            double wa[3] = {aa[0] * sd, aa[1] * sd, aa[2] * sd};
            mat3_vec(R0, wa, out + 15);
        }
        return 0;
    }
    if (kind == 2) {
        const double T = blk[1], rotation = blk[2], *c = blk + 3, *n = blk + 6;
        double s, sd, Rz[9];
        quintic(t, T, &s, &sd);
        axis_angle(n, rotation * s, Rz);
        double w[3] = {n[0] * rotation * sd, n[1] * rotation * sd, n[2] * rotation * sd};
        for (int a = 0; a < 2; ++a) {
            const double *r0 = blk + 9 + 12 * a, *R0 = r0 + 3;
            double *out = targets + 18 * a, r[3];
            mat3_vec(Rz, r0, r);
            for (int i = 0; i < 3; ++i)
                out[i] = c[i] + r[i];
            mat3_mul(Rz, R0, out + 3);
            out[12] = w[1] * r[2] - w[2] * r[1];
            out[13] = w[2] * r[0] - w[0] * r[2];
            out[14] = w[0] * r[1] - w[1] * r[0];
            out[15] = w[0]; out[16] = w[1]; out[17] = w[2];
        }
        return 0;
    }
    return 1;
}
