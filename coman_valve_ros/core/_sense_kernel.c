/*
 * What the impedance planner measures each cycle, for both arms in one call
 * (manipulation.impedance_loop.ImpedanceLoop.cycle, the compiled path):
 *   - hand poses and Jacobians from the arm chains (the frame of K_d: torso, or the hand frame during Rotate,
 *     eJ = blockdiag(R^T, R^T) J of Eqs. (3)-(4));
 *   - the forearm F/T reading re-expressed in torso about the hand origin, [Rs f ; Rs m + r x Rs f] with
 *     r = p_sensor - p_hand (core.kinematics.DualArmKinematics.sensor_wrenches_to_hands), and the force in
 *     the hand frame, R_hand^T Rs f;
 *   - the wrist force check of the safety layer: |f| along hand y and z through a running median of the last
 *     `window` samples, then a first-order low-pass (gain alpha), its running peak, and the limit test;
 *   - the joint effort check: the largest |effort| / effort limit.
 *
 * Why C: the same work in numpy and Pinocchio is ~50 small calls (about 110 us per cycle on the 2-core
 * machine, a third of the planner's budget at 1 kHz); here it is one call. The numpy/Pinocchio code of
 * ImpedanceLoop (backend 'numpy') is the reference; test_impedance_sense_kernel.py compares both.
 * Row-major doubles; forces [N], moments [Nm], lengths [m]. Built into the same library as _cycle_kernel.c.
 */
#include "_chain.h"

#define SENSE_MAX_WINDOW 64
/* doubles per arm in the F/T frame block: parent joint index (0..6), rotation [3][3] and origin [3] in the
 * parent joint's frame */
#define FT_SIZE 13

/* Median of n values (n <= SENSE_MAX_WINDOW): the middle one, for an even count the lower of the two middle
 * ones (a spike among two samples must not pass at half its size; as the numpy path of impedance_loop.py). */
static double median(const double *x, int n)
{
    double s[SENSE_MAX_WINDOW];
    for (int i = 0; i < n; ++i) {
        double v = x[i];
        int j = i;
        for (; j > 0 && s[j - 1] > v; --j)
            s[j] = s[j - 1];
        s[j] = v;
    }
    return s[(n - 1) / 2];
}

/*
 * In:
 *   chains [2][CHAIN_SIZE], q [14] [rad] (left arm then right, shoulder -> wrist), local (0: J in torso,
 *   1: in each hand frame);
 *   ft [2][FT_SIZE] and W [2][6] the sensor-frame wrenches (W may be NULL: no wrench this cycle);
 *   force filter: hist [window][2][2] (ring buffer of |f_y|, |f_z| per arm), window (1..SENSE_MAX_WINDOW),
 *   count (samples taken before this one), alpha (low-pass gain of this cycle, 0..1), limit [N];
 *   effort [14] [Nm] (may be NULL), effort_limit [14] [Nm].
 * Out:
 *   J [2][6][7];
 *   out [2][3] p, [2][3][3] R (hands in torso), [2][6] hand wrench, [2][3] hand-frame force, then the largest
 *   effort ratio and its joint index (as a double);
 *   hist, filt [2][2], peak [2][2] updated in place when W is finite.
 * Returns a bit mask: bits 0-3 the filtered force of (left y, left z, right y, right z) above limit; bit 4 the
 * wrench was not finite (nothing filtered, out's wrench fields NaN); bit 5 the effort was not finite (no
 * effort ratio, NaN).
 */
int cvr_planner_sense(const double *chains, const double *q, int local, const double *ft, const double *W,
                      double *hist, int window, long count, double alpha, double limit, double *filt, double *peak,
                      const double *effort, const double *effort_limit, double *J, double *out)
{
    double *p = out, *R = out + 6, *hw = out + 24, *fh = out + 36, *eff = out + 42;
    double fR[2][NJ * 9], fo[2][NJ * 3];   /* joint frames in torso, for the F/T frames */
    int flags = 0;
    for (int a = 0; a < 2; ++a) {
        double *Ja = J + 42 * a, *Ra = R + 9 * a;
        chain_fk_frames(chains + CHAIN_SIZE * a, q + 7 * a, p + 3 * a, Ra, Ja, fR[a], fo[a]);
        if (local) {
            for (int c = 0; c < NJ; ++c)
                for (int half = 0; half < 2; ++half) {
                    double *col = Ja + 21 * half + c, v0 = col[0], v1 = col[NJ], v2 = col[2 * NJ];
                    col[0] = Ra[0] * v0 + Ra[3] * v1 + Ra[6] * v2;
                    col[NJ] = Ra[1] * v0 + Ra[4] * v1 + Ra[7] * v2;
                    col[2 * NJ] = Ra[2] * v0 + Ra[5] * v1 + Ra[8] * v2;
                }
        }
    }
    int finite = W != NULL;
    for (int i = 0; finite && i < 12; ++i)
        finite = isfinite(W[i]);
    if (!finite) {
        flags |= 16;
        for (int i = 0; i < 18; ++i)
            hw[i] = NAN;
    } else {
        for (int a = 0; a < 2; ++a) {
            const double *f = ft + FT_SIZE * a, *w = W + 6 * a, *Ra = R + 9 * a;
            int k = (int)f[0];
            double Rs[9], ps[3], r[3], fs[3], ms[3];
            mat3_mul(fR[a] + 9 * k, f + 1, Rs);
            mat3_vec(fR[a] + 9 * k, f + 10, ps);
            for (int i = 0; i < 3; ++i) {
                ps[i] += fo[a][3 * k + i];
                r[i] = ps[i] - p[3 * a + i];
            }
            mat3_vec(Rs, w, fs);
            mat3_vec(Rs, w + 3, ms);
            double *o = hw + 6 * a;
            o[0] = fs[0]; o[1] = fs[1]; o[2] = fs[2];
            o[3] = ms[0] + r[1] * fs[2] - r[2] * fs[1];
            o[4] = ms[1] + r[2] * fs[0] - r[0] * fs[2];
            o[5] = ms[2] + r[0] * fs[1] - r[1] * fs[0];
            for (int i = 0; i < 3; ++i)  /* R_hand^T f */
                fh[3 * a + i] = Ra[i] * fs[0] + Ra[3 + i] * fs[1] + Ra[6 + i] * fs[2];
        }
        double *slot = hist + 4 * (count % window);
        slot[0] = fabs(fh[1]); slot[1] = fabs(fh[2]); slot[2] = fabs(fh[4]); slot[3] = fabs(fh[5]);
        int n = count + 1 < window ? (int)(count + 1) : window;
        for (int c = 0; c < 4; ++c) {
            double x[SENSE_MAX_WINDOW];
            for (int i = 0; i < n; ++i)
                x[i] = hist[4 * i + c];
            filt[c] += alpha * (median(x, n) - filt[c]);
            if (filt[c] > peak[c])
                peak[c] = filt[c];
            if (filt[c] > limit)
                flags |= 1 << c;
        }
    }
    eff[0] = NAN;
    eff[1] = -1.0;
    int eff_ok = effort != NULL;
    for (int i = 0; eff_ok && i < 14; ++i)
        eff_ok = isfinite(effort[i]);
    if (!eff_ok) {
        flags |= effort != NULL ? 32 : 0;
    } else {
        eff[0] = -1.0;
        for (int i = 0; i < 14; ++i) {
            double ratio = fabs(effort[i]) / effort_limit[i];
            if (ratio > eff[0]) {
                eff[0] = ratio;
                eff[1] = i;
            }
        }
    }
    return flags;
}
