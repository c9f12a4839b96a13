/*
 * Kinematics of one 7-joint arm chain in torso (core.kinematics.ArmChain), shared by the two kernels that need
 * it: the CLIK step (_clik_kernel.c) and the impedance planner's sensing (_sense_kernel.c). A chain is
 * CHAIN_SIZE doubles: rot0 [7][3][3], pos0 [7][3] (joint k's frame in joint k-1's at q = 0), axes [7][3] (in
 * their own frames), hand_rot [3][3], hand_pos [3] (the hand frame in the last joint's). Row-major, [m], [rad].
 * Static functions only: each kernel file compiles its own copy.
 */
#ifndef CVR_CHAIN_H
#define CVR_CHAIN_H

#include <math.h>
#include <stddef.h>

#define NJ 7
#define NC 6
#define CHAIN_SIZE (7 * 9 + 7 * 3 + 7 * 3 + 9 + 3) /* rot0, pos0, axes, hand_rot, hand_pos */

/* C = A B for 3x3 row-major matrices (C may not alias A or B). */
static void mat3_mul(const double *A, const double *B, double *C)
{
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c)
            C[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}

static void mat3_vec(const double *A, const double *v, double *out)
{
    for (int r = 0; r < 3; ++r)
        out[r] = A[3 * r] * v[0] + A[3 * r + 1] * v[1] + A[3 * r + 2] * v[2];
}

/* Rodrigues: rotation about the unit axis a by angle th. */
static void axis_angle(const double *a, double th, double *Rr)
{
    double s = sin(th), c = cos(th), v = 1.0 - c;
    double x = a[0], y = a[1], z = a[2];
    Rr[0] = c + v * x * x;     Rr[1] = v * x * y - s * z; Rr[2] = v * x * z + s * y;
    Rr[3] = v * x * y + s * z; Rr[4] = c + v * y * y;     Rr[5] = v * y * z - s * x;
    Rr[6] = v * x * z - s * y; Rr[7] = v * y * z + s * x; Rr[8] = c + v * z * z;
}

/* Hand pose (p [3], R [3x3]) and Jacobian J [6x7] (linear rows first, both in torso) of one arm chain; with
 * frames_R / frames_o not NULL also every joint's frame in torso after its motion (Pinocchio's oMi: R [7][3][3],
 * origin [7][3]), for frames fixed on an inner link (the forearm F/T sensor). */
static void chain_fk_frames(const double *chain, const double *q, double *p_out, double *R_out, double *J,
                            double *frames_R, double *frames_o)
{
    const double *rot0 = chain, *pos0 = chain + 63, *axes = chain + 84, *hand_rot = chain + 105,
                 *hand_pos = chain + 114;
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, T[9], Q[9], p[3] = {0, 0, 0}, d[3], z[NJ][3], o[NJ][3];
    for (int k = 0; k < NJ; ++k) {
        mat3_vec(R, pos0 + 3 * k, d);
        p[0] += d[0]; p[1] += d[1]; p[2] += d[2];
        mat3_mul(R, rot0 + 9 * k, T);
        mat3_vec(T, axes + 3 * k, z[k]);
        o[k][0] = p[0]; o[k][1] = p[1]; o[k][2] = p[2];
        axis_angle(axes + 3 * k, q[k], Q);
        mat3_mul(T, Q, R);
        if (frames_R != NULL) {
            for (int i = 0; i < 9; ++i)
                frames_R[9 * k + i] = R[i];
            for (int i = 0; i < 3; ++i)
                frames_o[3 * k + i] = p[i];
        }
    }
    mat3_vec(R, hand_pos, d);
    for (int i = 0; i < 3; ++i)
        p_out[i] = p[i] + d[i];
    mat3_mul(R, hand_rot, R_out);
    for (int k = 0; k < NJ; ++k) {
        double r0 = p_out[0] - o[k][0], r1 = p_out[1] - o[k][1], r2 = p_out[2] - o[k][2];
        J[0 * NJ + k] = z[k][1] * r2 - z[k][2] * r1;
        J[1 * NJ + k] = z[k][2] * r0 - z[k][0] * r2;
        J[2 * NJ + k] = z[k][0] * r1 - z[k][1] * r0;
        J[3 * NJ + k] = z[k][0];
        J[4 * NJ + k] = z[k][1];
        J[5 * NJ + k] = z[k][2];
    }
}

/* chain_fk_frames without the joint frames. */
static inline void chain_fk(const double *chain, const double *q, double *p_out, double *R_out, double *J)
{
    chain_fk_frames(chain, q, p_out, R_out, J, NULL, NULL);
}

#endif
