/* Duration prediction of a GMR dynamical system: fixed-step RK4 from a state until the rendezvous
 * thresholds, the crossing interpolated linearly between samples.
 *
 * The C twin of seds_opt.timing.rk4_model_time with seds_opt.gmm.gmr_single_state as the field
 * (tested against them). seds_opt.timing compiles it once per shape, the sizes fixed at compile
 * time so that the compiler unrolls the small loops:
 *   NI            state dimension 2 d
 *   NC            number of Gaussian components
 *   SECOND_ORDER  1: the first d outputs are the state's velocity half exactly (A_k = [[0, I], [K_k, D_k]]),
 *                 only the last d rows of the local models are evaluated
 * The arrays are the model's GMR constants (seds_opt.gmm.single_state_arrays), row-major:
 *   whiten (NC NI, NI), shift (NC NI), log_weight (NC), gain (NC NI, NI), offset (NC NI).
 */
#include <math.h>

#if !defined(NI) || !defined(NC) || !defined(SECOND_ORDER)
#error "compile with -DNI=<state dimension> -DNC=<components> -DSECOND_ORDER=<0|1>"
#endif
#define HALF (NI / 2)
#define NEGLIGIBLE (-50.0) /* log of a responsibility ratio left out */
#if SECOND_ORDER
#define ROW0 HALF
#else
#define ROW0 0
#endif

typedef struct {
    const double *whiten, *shift, *log_weight, *gain, *offset;
} terms_t;

/* GMR at one state: log-sum-exp responsibilities and the local models. A component below e^-50 of
 * the largest is left out (numpy clips at e^-700): its share, under 2e-22 of the largest's, is below
 * what a double adds to the sum, and skipping its exp and its local model is most of the speed
 * (measured on the shipped 2-D model: 0.25 ms per prediction, 0.62 ms evaluating every component) */
static void field(const terms_t *t, const double *restrict x, double *restrict out)
{
    double q[NC], qmax = -INFINITY, hsum = 0.0;
    for (int k = 0; k < NC; ++k) {
        const double *w = t->whiten + k * NI * NI, *s = t->shift + k * NI;
        double acc = 0.0;
        for (int i = 0; i < NI; ++i) {
            double z = -s[i];
            for (int j = 0; j < NI; ++j)
                z += w[i * NI + j] * x[j];
            acc += z * z;
        }
        q[k] = t->log_weight[k] - 0.5 * acc;
        qmax = q[k] > qmax ? q[k] : qmax;
    }
    for (int k = 0; k < NC; ++k) {
        q[k] = q[k] - qmax > NEGLIGIBLE ? exp(q[k] - qmax) : 0.0;
        hsum += q[k];
    }
#if SECOND_ORDER
    for (int i = 0; i < HALF; ++i)
        out[i] = x[HALF + i];
#endif
    double y[NI] = {0.0};
    for (int k = 0; k < NC; ++k) {
        if (q[k] == 0.0)
            continue; /* below e^-50 of the largest: its local model adds nothing a double holds */
        for (int r = ROW0; r < NI; ++r) {
            const double *g = t->gain + (k * NI + r) * NI;
            double local = t->offset[k * NI + r];
            for (int j = 0; j < NI; ++j)
                local += g[j] * x[j];
            y[r] += q[k] * local;
        }
    }
    for (int r = ROW0; r < NI; ++r)
        out[r] = y[r] / hsum;
}

static double half_norm(const double *v)
{
    double s = 0.0;
    for (int i = 0; i < HALF; ++i)
        s += v[i] * v[i];
    return sqrt(s);
}

/* where y0 + theta (y1 - y0) < c on theta in [0, 1]: [*lo, *hi] (empty: lo > hi); seds_opt.timing._below_interval */
static void below_interval(double y0, double y1, double c, double *lo, double *hi)
{
    double dy = y1 - y0, cross = dy != 0.0 ? (c - y0) / dy : INFINITY;
    if (y0 < c) {
        *lo = 0.0;
        *hi = dy > 0.0 ? fmin(cross, 1.0) : 1.0;
    } else {
        *lo = dy < 0.0 ? cross : 2.0;
        *hi = dy < 0.0 ? 1.0 : -1.0;
    }
}

/* Model time to |x| < p and lam |f_x| < v along RK4 steps of size h from x0, at most n_steps steps;
 * returns `horizon` if the thresholds are not met (or the path diverges) within them. */
double duration_rk4(const double *whiten, const double *shift, const double *log_weight, const double *gain,
                    const double *offset, const double *x0, double lam, double h, long n_steps, double horizon,
                    double p, double v)
{
    const terms_t t = {whiten, shift, log_weight, gain, offset};
    double x[NI], k1[NI], k2[NI], k3[NI], k4[NI], y[NI];
    double a_prev = 0.0, b_prev = 0.0;
    for (int i = 0; i < NI; ++i)
        x[i] = x0[i];
    for (long n = 0; n <= n_steps; ++n) {
        field(&t, x, k1);
        double a = half_norm(x), b = lam * half_norm(k1);
        if (n == 0) {
            if (a < p && b < v)
                return 0.0;
        } else if (a_prev < p || a < p) { /* the position test fails all through the step otherwise */
            double lo_a, hi_a, lo_b, hi_b;
            below_interval(a_prev, a, p, &lo_a, &hi_a);
            below_interval(b_prev, b, v, &lo_b, &hi_b);
            double lo = fmax(lo_a, lo_b), hi = fmin(hi_a, hi_b);
            if (lo <= hi)
                return ((double)(n - 1) + lo) * h;
        }
        if (!(a <= 1e6)) /* diverged (or not finite): it never arrives */
            return horizon;
        a_prev = a;
        b_prev = b;
        for (int i = 0; i < NI; ++i)
            y[i] = x[i] + 0.5 * h * k1[i];
        field(&t, y, k2);
        for (int i = 0; i < NI; ++i)
            y[i] = x[i] + 0.5 * h * k2[i];
        field(&t, y, k3);
        for (int i = 0; i < NI; ++i)
            y[i] = x[i] + h * k3[i];
        field(&t, y, k4);
        for (int i = 0; i < NI; ++i)
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    return horizon;
}
